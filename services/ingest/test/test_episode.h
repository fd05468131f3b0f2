// Test helpers: records a synthetic teleop episode into a real edge Spool (the agent's own
// format) and reads its chunks back as IncomingChunks, with what ingest should make of them.
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "edge/spool.h"
#include "ingest/ingestor.h"
#include "storage/blob_store.h"

namespace erz::ingest::testing {

// A fresh directory under the system temp dir, removed with the object.
class TempDir {
 public:
  TempDir() {
    static std::atomic<int> counter{0};
    std::random_device rd;
    path_ = std::filesystem::temp_directory_path() /
            ("erz_ingest_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter++) +
             "_" + std::to_string(rd() % 1000000));
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

// A tiny but well-formed JPEG header (SOI, SOF0 with the size, EOI) plus filler bytes.
inline std::string FakeJpeg(int width, int height, int filler, unsigned char tag) {
  std::string j = {'\xFF',
                   '\xD8',
                   '\xFF',
                   '\xC0',
                   0,
                   11,
                   8,
                   static_cast<char>(height >> 8),
                   static_cast<char>(height & 0xff),
                   static_cast<char>(width >> 8),
                   static_cast<char>(width & 0xff),
                   1,
                   1,
                   0x11,
                   0};
  j.append(static_cast<std::size_t>(filler), static_cast<char>(tag));
  j += "\xFF\xD9";
  return j;
}

struct EpisodeSpec {
  std::string episode_id = "ep-1";
  std::string robot_id = "erz-1";
  int ticks = 200;      // 10 Hz: one control and one /data record per tick
  int frame_every = 3;  // a frame every N ticks
  int frame_filler_bytes = 600;
  double t0_unix_s = 1.7e9;
  std::size_t max_chunk_bytes = 8192;  // small, so that an episode spans many chunks
  bool end = true;                     // false: leave it open (recovered as interrupted)
  int variant = 0;                     // changes values (not counts), for conflicting chunks
};

struct Expected {
  std::int64_t control = 0;
  std::int64_t telemetry = 0;
  std::int64_t frames = 0;
  std::int64_t accel = 0;  // distinct inner accel records
  std::int64_t gyro = 0;
  std::int64_t mag = 0;
  std::int64_t compass = 0;
  std::int64_t no_fix = 0;  // telemetry rows with the 1000/1000 sentinel
};

// Records the episode in a spool at `spool_dir` and returns every chunk, in spool order.
inline std::vector<std::pair<edge::SealedChunk, std::string>> RecordEpisode(
    const std::filesystem::path& spool_dir, const EpisodeSpec& spec, Expected* expected) {
  Expected ex;
  {
    edge::Spool spool(spool_dir, {.max_chunk_bytes = spec.max_chunk_bytes, .sync = false});
    spool.BeginEpisode(spec.episode_id, {{"robot_id", spec.robot_id},
                                         {"session_id", "s-1"},
                                         {"started_unix_s", spec.t0_unix_s},
                                         {"source", "teleop"}});
    std::vector<nlohmann::json> accels, gyros, mags, rpms;
    int accel_i = 0;
    for (int k = 0; k < spec.ticks; ++k) {
      const double t = spec.t0_unix_s + 0.1 * k;
      const double v = 0.5 + 0.01 * spec.variant;
      spool.Append(edge::RecordType::kControl, t + 0.02,
                   nlohmann::json{{"session_id", "s-1"},
                                  {"seq", k},
                                  {"sent_unix_s", t},
                                  {"applied_unix_s", t + 0.02},
                                  {"linear", v},
                                  {"angular", -0.1},
                                  {"lamp", 0}}
                       .dump());
      ++ex.control;
      for (int i = 0; i < 10; ++i, ++accel_i) {  // 100 Hz accelerometer
        accels.push_back({0.01 * i, 0.0, -1.0, spec.t0_unix_s + 0.01 * accel_i});
        ++ex.accel;
      }
      if (accels.size() > 10) accels.erase(accels.begin(), accels.end() - 10);
      if (k % 10 == 0) {  // 1 Hz gyro and magnetometer
        gyros = {{1.0, 2.0, 3.0, t}};
        mags = {{100.0, -50.0, 20.0, t}};
        ++ex.gyro;
        ++ex.mag;
      }
      rpms.push_back({60.0 + k % 7, 61.0, 60.0, 61.0, t});
      if (rpms.size() > 5) rpms.erase(rpms.begin());
      const bool no_fix = k % 37 == 5;
      const double lat = no_fix ? 1000.0 : 48.137 + 1e-5 * (k / 10);  // ~1.1 m north per second
      const double lon = no_fix ? 1000.0 : 11.575;
      ex.no_fix += no_fix ? 1 : 0;
      nlohmann::json data = {{"battery", 90},   {"signal_level", 5}, {"orientation", 90.0 + k % 3},
                             {"lamp", 0},       {"speed", 0.5},      {"gps_signal", 40},
                             {"latitude", lat}, {"longitude", lon},  {"vibration", 0.1},
                             {"timestamp", t},  {"accels", accels},  {"gyros", gyros},
                             {"mags", mags},    {"rpms", rpms}};
      spool.Append(edge::RecordType::kTelemetry, t, data.dump());
      ++ex.telemetry;
      ++ex.compass;
      if (k % spec.frame_every == 0) {
        spool.Append(edge::RecordType::kFrame, t,
                     FakeJpeg(1024, 576, spec.frame_filler_bytes,
                              static_cast<unsigned char>(k + spec.variant)));
        ++ex.frames;
      }
    }
    if (spec.end) spool.EndEpisode({{"records", ex.control + ex.telemetry + ex.frames}});
  }
  if (!spec.end)
    edge::Spool recover(spool_dir, {.max_chunk_bytes = spec.max_chunk_bytes, .sync = false});
  edge::Spool spool(spool_dir, {.max_chunk_bytes = spec.max_chunk_bytes, .sync = false});
  std::vector<std::pair<edge::SealedChunk, std::string>> out;
  for (const edge::SealedChunk& c : spool.Pending()) {
    if (c.episode_id == spec.episode_id) out.emplace_back(c, spool.ReadChunk(c));
  }
  if (expected != nullptr) *expected = ex;
  return out;
}

// The chunk as the agent would send it (payload points into `bytes`).
inline IncomingChunk ToIncoming(const edge::SealedChunk& c, const std::string& bytes,
                                const std::string& robot_id) {
  return {.robot_id = robot_id,
          .episode_id = c.episode_id,
          .seq = c.seq,
          .total_chunks = c.last ? c.seq + 1 : 0,
          .last = c.last,
          .sha256 = storage::Sha256Hex(bytes),
          .payload = bytes};
}

}  // namespace erz::ingest::testing
