// Tests for the ride writer: import -> export -> import gives the same samples and frames, and
// the exported folder is in the published layout.
#include "frodobots/ride_writer.h"

#include <gtest/gtest.h>

#include "frodobots/importer.h"
#include "test_rides.h"

namespace erz::frodobots {
namespace {

namespace fs = std::filesystem;

using testing::Rides;
using testing::TempDir;

TEST(RideWriter, RoundTripKeepsSamplesAndFrames) {
  const auto& gen = Rides();
  TempDir a_dir, b_dir, out;
  auto a = storage::OpenStore(a_dir.path());
  auto b = storage::OpenStore(b_dir.path());
  const auto first = ImportRides(*a, a->blobs(), nullptr, {gen.rides[0]});
  ASSERT_EQ(first.imported.size(), 1u);
  const std::string id = first.imported[0];
  const ExportResult r = ExportEpisode(*a, a->blobs(), id, out.path());
  EXPECT_EQ(r.ride_dir, out.path() / id);
  const std::string rid = a->GetEpisode(id)->meta["ride_id"];
  for (const std::string f : {"control_data_", "gps_data_", "imu_data_", "front_camera_timestamps_",
                              "rear_camera_timestamps_"}) {
    EXPECT_TRUE(fs::exists(r.ride_dir / (f + rid + ".csv"))) << f;
  }
  EXPECT_TRUE(fs::exists(r.ride_dir / "recordings" / (rid + "_uid_s_1000__uid_e_video.m3u8")));
  EXPECT_EQ(r.frames_not_exported, 0);

  const auto second = ImportRides(*b, b->blobs(), nullptr, {r.ride_dir});
  ASSERT_EQ(second.imported, std::vector<std::string>{id}) << second.ToJson().dump();
  EXPECT_TRUE(second.report.rows_rejected.empty()) << second.ToJson()["rows_rejected"].dump();

  const auto ca = a->ReadControl(id), cb = b->ReadControl(id);
  ASSERT_EQ(ca.size(), cb.size());
  for (std::size_t i = 0; i < ca.size(); ++i) {
    ASSERT_NEAR(ca[i].t_unix_s, cb[i].t_unix_s, 1e-6) << i;
    ASSERT_DOUBLE_EQ(ca[i].linear, cb[i].linear) << i;
    ASSERT_DOUBLE_EQ(ca[i].angular, cb[i].angular) << i;
    ASSERT_EQ(ca[i].rpm, cb[i].rpm) << i;
  }
  const auto ga = a->ReadGps(id), gb = b->ReadGps(id);
  ASSERT_EQ(ga.size(), gb.size());
  for (std::size_t i = 0; i < ga.size(); ++i) {
    ASSERT_NEAR(ga[i].t_unix_s, gb[i].t_unix_s, 1e-6);
    ASSERT_NEAR(ga[i].lat_deg, gb[i].lat_deg, 1e-9);
    ASSERT_NEAR(ga[i].lon_deg, gb[i].lon_deg, 1e-9);
  }
  const auto ia = a->ReadImu(id), ib = b->ReadImu(id);
  ASSERT_EQ(ia.size(), ib.size());
  for (std::size_t i = 0; i < ia.size(); ++i) {
    ASSERT_EQ(ia[i].kind, ib[i].kind);
    ASSERT_NEAR(ia[i].t_unix_s, ib[i].t_unix_s, 1e-6);
    ASSERT_DOUBLE_EQ(ia[i].x, ib[i].x);
    ASSERT_DOUBLE_EQ(ia[i].z, ib[i].z);
  }
  const auto fa = a->ReadFrames(id), fb = b->ReadFrames(id);
  ASSERT_EQ(fa.size(), fb.size());
  for (std::size_t i = 0; i < fa.size(); ++i) {
    ASSERT_EQ(fa[i].camera, fb[i].camera);
    ASSERT_NEAR(fa[i].t_unix_s, fb[i].t_unix_s, 1e-6);
    ASSERT_EQ(fa[i].blob_sha256, fb[i].blob_sha256);  // segments copied byte for byte
    ASSERT_EQ(fa[i].index_in_blob, fb[i].index_in_blob);
  }
  const auto ea = a->GetEpisode(id), eb = b->GetEpisode(id);
  EXPECT_EQ(ea->n_samples, eb->n_samples);
  EXPECT_EQ(ea->n_frames, eb->n_frames);
  EXPECT_NEAR(ea->distance_m, eb->distance_m, 1e-3);
}

TEST(RideWriter, RefusesUnknownEpisodeAndNonEmptyFolder) {
  const auto& gen = Rides();
  TempDir data, out;
  auto store = storage::OpenStore(data.path());
  EXPECT_THROW(ExportEpisode(*store, store->blobs(), "nope", out.path()), std::invalid_argument);
  const auto s = ImportRides(*store, store->blobs(), nullptr, {gen.rides[0]});
  testing::WriteFile(out.path() / s.imported[0] / "x", "x");
  EXPECT_THROW(ExportEpisode(*store, store->blobs(), s.imported[0], out.path()),
               std::runtime_error);
}

}  // namespace
}  // namespace erz::frodobots
