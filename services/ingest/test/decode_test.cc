// Unit tests of ingest/decode.h: record decoding, the /data IMU overlap, JPEG sizes.
#include "ingest/decode.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "edge/chunk.h"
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
  const std::string header = edge::EncodeRecord(edge::RecordType::kChunkHeader, 1.7e9,
                                                R"({"episode_id":"ep","seq":0})");
  for (const char* bad : {R"({"latitude": 1.0)", "[1, 2]", "{\"x\": \"\xff\"}"}) {
    SCOPED_TRACE(bad);
    try {
      DecodeChunk(header + edge::EncodeRecord(edge::RecordType::kTelemetry, 1.7e9 + 1, bad));
      FAIL() << "accepted";
    } catch (const CorruptChunkError& e) {
      EXPECT_NE(std::string(e.what()).find("record 1 (telemetry) is not a JSON object"),
                std::string::npos)
          << e.what();
    }
  }
}

// The fields of /data answers as the SDK writes them, numbers written as strings (old SDK
// versions) and an integer beyond 64 bits (simdjson refuses it, nlohmann::json reads it as a
// double: the record is read through nlohmann::json then, as before simdjson).
TEST(DecodeChunkTest, TelemetryFieldsNumbersAsStringsAndOutOfRangeNumbers) {
  const std::string header = edge::EncodeRecord(edge::RecordType::kChunkHeader, 1.7e9,
                                                R"({"episode_id":"ep","seq":0})");
  const std::string answer = R"({"latitude": "37.5", "longitude": -122.25, "gps_signal": 123456789012345678901234567890,
    "orientation": 90, "accels": [[0.1, "0.2", 0.3, 1700000000.5], [1, 2], "x",
    [0.4, 0.5, 0.6, 1700000000.6, "extra"]], "gyros": [[1, 2, 3, "not a time"]]})";
  const DecodedChunk d =
      DecodeChunk(header + edge::EncodeRecord(edge::RecordType::kTelemetry, 1.7e9 + 1, answer) +
                  edge::EncodeRecord(edge::RecordType::kControl, 1.7e9 + 1.1,
                                     R"({"linear": 0.5, "angular": "-0.25"})"));
  ASSERT_EQ(d.gps.size(), 1u);
  EXPECT_EQ(d.gps[0].lat_deg, 37.5);
  EXPECT_EQ(d.gps[0].lon_deg, -122.25);
  EXPECT_DOUBLE_EQ(d.gps[0].signal, 1.2345678901234568e29);
  std::vector<storage::ImuSample> accels;
  for (const auto& s : d.imu) {
    if (s.kind == "accel") accels.push_back(s);
    EXPECT_NE(s.kind, "gyro") << "a gyro record without a time";
  }
  ASSERT_EQ(accels.size(), 2u);
  EXPECT_EQ(accels[0].t_unix_s, 1700000000.5);
  EXPECT_EQ(accels[0].y, 0.2);
  EXPECT_EQ(accels[1].z, 0.6);
  ASSERT_EQ(d.control.size(), 1u);
  EXPECT_EQ(d.control[0].linear, 0.5);
  EXPECT_EQ(d.control[0].angular, -0.25);
  EXPECT_TRUE(std::isnan(d.control[0].sent_unix_s));
}

}  // namespace
}  // namespace erz::ingest
