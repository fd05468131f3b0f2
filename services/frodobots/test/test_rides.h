// Shared fixtures of the frodobots tests: rides generated once per test binary with erz-sim's
// generator (small video, faults on), and small file helpers.
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <tuple>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <vector>

#include "sim/generate.h"

namespace erz::frodobots::testing {

namespace fs = std::filesystem;

// A fresh temporary folder, removed when the object goes.
class TempDir {
 public:
  TempDir() {
    std::random_device rd;
    path_ = fs::temp_directory_path() /
            ("frodobots_test_" + std::to_string(::getpid()) + "_" + std::to_string(rd()));
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  const fs::path& path() const { return path_; }

 private:
  fs::path path_;
};

struct GeneratedRides {
  fs::path out_dir;  // erz-sim's DIR (generate.json, output_rides_0/, ground_truth/)
  std::vector<fs::path> rides;
  fs::path truth_dir;
  nlohmann::json Meta(int i) const {  // ground_truth/<ride>.json
    std::ifstream in(truth_dir / (rides[i].filename().string() + ".json"));
    return nlohmann::json::parse(in);
  }
};

// Two 20 s rides with faults and 160x120 video, generated on first use (seed `seed`).
inline const GeneratedRides& Rides(uint64_t seed = 7, bool faults = true, double seconds = 20) {
  static std::map<std::tuple<uint64_t, bool, double>, GeneratedRides> made;
  static TempDir dir;
  auto& r = made[{seed, faults, seconds}];
  if (r.rides.empty()) {
    sim::GenerateOptions o;
    o.rides = 2;
    o.seconds = seconds;
    o.seed = seed;
    o.out_dir = dir.path() / ("gen_" + std::to_string(seed) + (faults ? "f" : "n") +
                              std::to_string(static_cast<int>(seconds)));
    o.front_width_px = o.rear_width_px = 160;
    o.front_height_px = o.rear_height_px = 120;
    o.faults = faults;
    o.progress = false;
    o.render_threads = 1;
    const auto s = sim::GenerateRides(o);
    r.out_dir = o.out_dir;
    r.rides = s.ride_dirs;
    r.truth_dir = o.out_dir / "ground_truth";
  }
  return r;
}

inline void WriteFile(const fs::path& p, const std::string& text) {
  fs::create_directories(p.parent_path());
  std::ofstream out(p, std::ios::binary);
  out << text;
  ASSERT_TRUE(out.good()) << p;
}

inline int CountDataLines(const fs::path& csv) {
  std::ifstream in(csv);
  std::string line;
  int n = -1;  // header
  while (std::getline(in, line)) {
    if (!line.empty()) ++n;
  }
  return std::max(n, 0);
}

// A report counter by reason, 0 when the reason never occurred.
inline int64_t Get(const std::map<std::string, int64_t>& m, const std::string& k) {
  const auto it = m.find(k);
  return it == m.end() ? 0 : it->second;
}

}  // namespace erz::frodobots::testing
