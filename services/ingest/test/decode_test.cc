// Unit tests of ingest/decode.h: record decoding, the /data IMU overlap, JPEG sizes.
#include "ingest/decode.h"

#include <gtest/gtest.h>

#include "test_episode.h"

namespace erz::ingest {
namespace {

TEST(JpegSizeTest, ReadsTheSofMarkerAndRefusesOtherBytes) {
  EXPECT_EQ(JpegSize(testing::FakeJpeg(640, 480, 10, 1)), std::make_pair(640, 480));
  std::string with_app0 = testing::FakeJpeg(320, 200, 5, 2);
  with_app0.insert(2, std::string("\xFF\xE0\x00\x04\x01\x02", 6));
  EXPECT_EQ(JpegSize(with_app0), std::make_pair(320, 200));
  EXPECT_EQ(JpegSize("not a jpeg"), std::make_pair(0, 0));
  EXPECT_EQ(JpegSize(std::string("\xFF\xD8\xFF", 3)), std::make_pair(0, 0));
}

TEST(DecodeChunkTest, DecodesTheFirstChunkOfASpooledEpisode) {
  testing::TempDir dir;
  testing::Expected ex;
  const auto chunks =
      testing::RecordEpisode(dir.path() / "spool", {.ticks = 5, .max_chunk_bytes = 1 << 20}, &ex);
  ASSERT_EQ(chunks.size(), 1u);
  const DecodedChunk d = DecodeChunk(chunks[0].second);
  EXPECT_EQ(d.episode_id, "ep-1");
  EXPECT_EQ(d.seq, 0u);
  EXPECT_TRUE(d.last);
  EXPECT_EQ(d.meta["robot_id"], "erz-1");
  EXPECT_EQ(static_cast<std::int64_t>(d.control.size()), ex.control);
  EXPECT_EQ(static_cast<std::int64_t>(d.gps.size()), ex.telemetry);
  EXPECT_EQ(static_cast<std::int64_t>(d.frames.size()), ex.frames);
  EXPECT_EQ(d.frames[0].width, 1024);
  std::int64_t accel = 0;
  for (const auto& s : d.imu) accel += s.kind == "accel" ? 1 : 0;
  EXPECT_EQ(accel, ex.accel);  // each inner record once, though /data repeats them
  EXPECT_DOUBLE_EQ(d.control[0].rpm[1], 61.0);
  EXPECT_DOUBLE_EQ(d.imu_extents.min_t[0], 1.7e9);
}

TEST(DecodeChunkTest, TrimRemovesWhatTheNeighboursHold) {
  DecodedChunk d;
  for (double t : {1.0, 2.0, 3.0, 4.0}) d.imu.push_back({.t_unix_s = t, .kind = "accel"});
  d.imu.push_back({.t_unix_s = 1.0, .kind = "compass"});
  ImuExtents prev, next;
  prev.max_t[0] = 1.0;
  next.min_t[0] = 4.0;
  TrimImuOverlap(d, &prev, &next);
  ASSERT_EQ(d.imu.size(), 3u);
  EXPECT_EQ(d.imu[0].t_unix_s, 2.0);
  EXPECT_EQ(d.imu[2].kind, "compass");
}

TEST(DecodeChunkTest, TornBytesAndBadJsonAreCorrupt) {
  EXPECT_THROW(DecodeChunk("garbage"), CorruptChunkError);
  EXPECT_THROW(DecodeChunk(""), CorruptChunkError);
}

}  // namespace
}  // namespace erz::ingest
