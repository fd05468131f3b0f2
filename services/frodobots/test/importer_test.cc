// Tests for the importer: generated rides become episodes with the right rows, frames and fault
// counts, in one transaction each; re-import is idempotent; ground truth reaches only the eval
// store; a broken ride is reported and the others still import.
#include "frodobots/importer.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "test_rides.h"

namespace erz::frodobots {
namespace {

namespace fs = std::filesystem;

using testing::CountDataLines;
using testing::Get;
using testing::Rides;
using testing::TempDir;
using testing::WriteFile;

TEST(Importer, GeneratedRidesBecomeEpisodes) {
  const auto& gen = Rides();
  TempDir data;
  auto store = storage::OpenStore(data.path());
  storage::EvalTruthStore truth(data.path());
  ImportOptions options;
  options.ground_truth_dir = gen.truth_dir;
  std::vector<std::string> stages;
  options.progress = [&](const ImportProgress& p) { stages.push_back(p.stage); };
  const ImportSummary s = ImportRides(*store, store->blobs(), &truth, gen.rides, options);
  ASSERT_TRUE(s.report.errors.empty()) << s.report.errors[0].message;
  ASSERT_EQ(s.episodes.size(), 2u);
  EXPECT_EQ(s.imported, s.episodes);
  EXPECT_EQ(std::count(stages.begin(), stages.end(), "done"), 2);
  int64_t control_rows = 0;
  for (int i = 0; i < 2; ++i) {
    const std::string id = gen.rides[i].filename().string();
    EXPECT_EQ(s.episodes[i], id);
    const auto ep = store->GetEpisode(id);
    ASSERT_TRUE(ep);
    const nlohmann::json meta = gen.Meta(i);
    const std::string rid = std::to_string(meta["ride_id"].get<int64_t>());
    control_rows += CountDataLines(gen.rides[i] / ("control_data_" + rid + ".csv"));
    EXPECT_EQ(ep->source, "frodobots");
    EXPECT_EQ(ep->status, "complete");
    EXPECT_EQ(ep->robot_id, "frodobots-" + rid);
    EXPECT_TRUE(store->GetRobot(ep->robot_id));
    const auto control = store->ReadControl(id);
    EXPECT_EQ(static_cast<int64_t>(control.size()), ep->n_samples);
    EXPECT_NEAR(ep->duration_s, control.back().t_unix_s - control.front().t_unix_s, 1e-6);
    EXPECT_NEAR(ep->started_unix_s, meta["epoch_unix_s"].get<double>(), 0.5);
    const auto frames = store->ReadFrames(id);
    EXPECT_EQ(static_cast<int64_t>(frames.size()), ep->n_frames);
    int expect_frames = 0;
    for (const char* cam : {"front", "rear"}) {
      expect_frames += std::min(meta["cameras"][cam]["timestamps"].get<int>(),
                                meta["cameras"][cam]["video_frames"].get<int>());
    }
    EXPECT_EQ(ep->n_frames, expect_frames);
    for (const auto& f : frames) {
      ASSERT_TRUE(store->blobs().Has(f.blob_sha256));
      EXPECT_EQ(f.media, "hls-segment");
      EXPECT_GE(f.t_unix_s, ep->started_unix_s - 1);
      EXPECT_LE(f.t_unix_s, ep->ended_unix_s + 1);
    }
    EXPECT_FALSE(store->ReadGps(id).empty());
    EXPECT_FALSE(store->ReadImu(id).empty());
    for (const auto& g : store->ReadGps(id)) ASSERT_TRUE(std::abs(g.lat_deg) <= 90);
    // Distance from GPS against the true path length (GPS noise and jumps included).
    const auto t = truth.ReadTruth(id);
    ASSERT_EQ(static_cast<int>(t.size()), CountDataLines(gen.truth_dir / (id + ".csv")));
    double true_m = 0;
    for (std::size_t k = 1; k < t.size(); ++k) {
      true_m += std::hypot(t[k].x_m - t[k - 1].x_m, t[k].y_m - t[k - 1].y_m);
    }
    EXPECT_GE(ep->distance_m, 0);
    if (true_m > 15) {
      // geo::GpsPathLengthM reads 0.90-1.12 of the truth on such rides; counting raw hops read
      // up to 2.2x.
      EXPECT_GT(ep->distance_m, 0.7 * true_m) << true_m;
      EXPECT_LT(ep->distance_m, 1.4 * true_m + 5) << true_m;
    }
    EXPECT_EQ(ep->meta["import"]["rows_read"].get<int64_t>() > 0, true);
  }
  EXPECT_EQ(s.report.rows_read > control_rows, true);
  EXPECT_EQ(Get(s.report.rows_rejected, "nan_row"),
            gen.Meta(0)["faults"]["control_nan"].get<int>() +
                gen.Meta(1)["faults"]["control_nan"].get<int>() +
                gen.Meta(0)["faults"]["gps_nan"].get<int>() +
                gen.Meta(1)["faults"]["gps_nan"].get<int>());
  EXPECT_EQ(s.truth_samples, static_cast<int64_t>(truth.ReadTruth(s.episodes[0]).size() +
                                                  truth.ReadTruth(s.episodes[1]).size()));
  const nlohmann::json j = s.ToJson();
  EXPECT_EQ(j["episodes"].size(), 2u);
  EXPECT_EQ(j["rows_read"].get<int64_t>(), s.report.rows_read);
  EXPECT_TRUE(j["rows_rejected"].is_object());
}

TEST(Importer, ReimportIsIdempotentOrReplaces) {
  const auto& gen = Rides();
  TempDir data;
  auto store = storage::OpenStore(data.path());
  const ImportSummary first = ImportRides(*store, store->blobs(), nullptr, gen.rides);
  ASSERT_EQ(first.imported.size(), 2u);
  const auto before = store->ReadControl(first.episodes[0]);
  const ImportSummary again = ImportRides(*store, store->blobs(), nullptr, gen.rides);
  EXPECT_TRUE(again.imported.empty());
  EXPECT_EQ(again.skipped, first.episodes);
  EXPECT_EQ(again.episodes, first.episodes);
  EXPECT_EQ(store->ListEpisodes().size(), 2u);
  EXPECT_EQ(store->ReadControl(first.episodes[0]).size(), before.size());
  ImportOptions replace;
  replace.on_existing = ImportOptions::OnExisting::kReplace;
  const ImportSummary replaced = ImportRides(*store, store->blobs(), nullptr, gen.rides, replace);
  EXPECT_EQ(replaced.imported, first.episodes);
  EXPECT_EQ(store->ListEpisodes().size(), 2u);
  EXPECT_EQ(store->ReadControl(first.episodes[0]).size(), before.size());
  EXPECT_EQ(store->ReadFrames(first.episodes[0]).size(),
            static_cast<std::size_t>(store->GetEpisode(first.episodes[0])->n_frames));
}

TEST(Importer, GroundTruthGoesOnlyToTheEvalStore) {
  const auto& gen = Rides();
  TempDir data;
  auto store = storage::OpenStore(data.path());
  storage::EvalTruthStore truth(data.path());
  ImportOptions options;
  options.ground_truth_dir = gen.truth_dir;
  const auto s = ImportRides(*store, store->blobs(), &truth, {gen.rides[0]}, options);
  ASSERT_EQ(s.imported.size(), 1u);
  EXPECT_EQ(truth.ListTruthEpisodes(), s.imported);
  // Nothing the pipeline reads holds the truth: not the episode, its meta, nor GPS rows
  // (those are the noisy recorded fixes, not the true positions).
  const auto ep = store->GetEpisode(s.imported[0]);
  const std::string meta = ep->meta.dump();
  EXPECT_EQ(meta.find("ground_truth"), std::string::npos);
  EXPECT_EQ(meta.find("x_m"), std::string::npos);
  const auto t = truth.ReadTruth(s.imported[0]);
  const auto gps = store->ReadGps(s.imported[0]);
  ASSERT_FALSE(gps.empty());
  int exact = 0;
  for (const auto& g : gps) {
    for (const auto& ts : t) exact += (g.lat_deg == ts.lat_deg && g.lon_deg == ts.lon_deg);
  }
  EXPECT_EQ(exact, 0);
  // The simulator's ride metadata is the episode's info in the eval store, as erz-sim wrote it.
  const auto info = truth.GetEpisodeInfo(s.imported[0]);
  ASSERT_TRUE(info);
  EXPECT_EQ(*info, gen.Meta(0));
  EXPECT_EQ((*info)["ride"], s.imported[0]);
  EXPECT_EQ(meta.find("world_seed"), std::string::npos);
  // Re-imported with a truth folder that has the CSV but no JSON: the samples are stored again,
  // the stale info is gone, and the missing JSON is a warning, not an error.
  TempDir csv_only;
  fs::copy_file(gen.truth_dir / (s.imported[0] + ".csv"),
                csv_only.path() / (s.imported[0] + ".csv"));
  ImportOptions replace = options;
  replace.ground_truth_dir = csv_only.path();
  replace.on_existing = ImportOptions::OnExisting::kReplace;
  const auto again = ImportRides(*store, store->blobs(), &truth, {gen.rides[0]}, replace);
  ASSERT_TRUE(again.report.errors.empty()) << again.report.errors[0].message;
  EXPECT_EQ(again.imported, s.imported);
  EXPECT_EQ(truth.ReadTruth(s.imported[0]).size(), t.size());
  EXPECT_FALSE(truth.GetEpisodeInfo(s.imported[0]));
  EXPECT_EQ(std::count_if(again.report.warnings.begin(), again.report.warnings.end(),
                          [&](const std::string& w) {
                            return w.find("no ground truth info") != std::string::npos &&
                                   w.find(s.imported[0] + ".json") != std::string::npos;
                          }),
            1);
  // Without an eval store, asking for truth is refused up front.
  EXPECT_THROW(ImportRides(*store, store->blobs(), nullptr, gen.rides, options),
               std::invalid_argument);
}

TEST(Importer, BrokenRideIsReportedAndOthersImport) {
  const auto& gen = Rides();
  TempDir data, rides;
  WriteFile(rides.path() / "ride_5_20240101000000" / "control_data_5.csv", "garbage\n\xff\xfe\n");
  auto store = storage::OpenStore(data.path());
  const auto s =
      ImportRides(*store, store->blobs(), nullptr,
                  {rides.path() / "ride_5_20240101000000", gen.rides[0], rides.path() / "missing"});
  EXPECT_EQ(s.imported.size(), 1u);
  ASSERT_EQ(s.report.errors.size(), 2u);
  EXPECT_EQ(s.report.errors[0].ride, "ride_5_20240101000000");
  EXPECT_EQ(s.report.errors[1].ride, "missing");
  EXPECT_EQ(store->ListEpisodes().size(), 1u);
  EXPECT_EQ(s.ToJson()["errors"].size(), 2u);
}

TEST(Importer, TrackDistanceIgnoresStandingNoise) {
  std::vector<GpsRow> still, line;
  for (int i = 0; i < 100; ++i) {
    still.push_back({i * 1'000'000'000LL, 1.3 + ((i % 2) ? 1e-5 : 0), 103.8});  // +-1.1 m
    line.push_back({i * 1'000'000'000LL, 1.3, 103.8 + i * 1e-5});               // ~1.1 m/step
  }
  EXPECT_EQ(TrackDistanceM(still), 0.0);
  EXPECT_NEAR(TrackDistanceM(line), 99 * 1.113, 5.0);
}

}  // namespace
}  // namespace erz::frodobots
