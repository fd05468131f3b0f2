// Tests for batch ride generation: one short ride is generated into a temp dir and read back as
// the FrodoBots-2K importer would (headers, units, rates, HLS video), plus ground truth and resume.
#include "sim/generate.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <opencv2/videoio.hpp>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <vector>

namespace erz::sim {
namespace {

namespace fs = std::filesystem;

struct Csv {
  std::string header;
  std::vector<std::string> lines;
};

Csv ReadCsv(const fs::path& p) {
  std::ifstream in(p);
  EXPECT_TRUE(in.good()) << "missing " << p;
  Csv csv;
  std::getline(in, csv.header);
  for (std::string line; std::getline(in, line);) {
    if (!line.empty()) csv.lines.push_back(line);
  }
  return csv;
}

// Splits a CSV line on commas outside double quotes.
std::vector<std::string> Cells(const std::string& line) {
  std::vector<std::string> cells(1);
  bool quoted = false;
  for (char c : line) {
    if (c == '"') {
      quoted = !quoted;
      cells.back() += c;
    } else if (c == ',' && !quoted) {
      cells.emplace_back();
    } else {
      cells.back() += c;
    }
  }
  return cells;
}

// A CSV cell holding JSON (quotes doubled inside).
nlohmann::json CellJson(std::string cell) {
  EXPECT_GE(cell.size(), 2u);
  cell = cell.substr(1, cell.size() - 2);
  std::string unq;
  for (std::size_t i = 0; i < cell.size(); ++i) {
    unq += cell[i];
    if (cell[i] == '"' && i + 1 < cell.size() && cell[i + 1] == '"') ++i;
  }
  return nlohmann::json::parse(unq);
}

class GenerateTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new fs::path(fs::temp_directory_path() /
                        ("erz_generate_test_" + std::to_string(std::random_device{}())));
    fs::remove_all(*dir_);
    options_ = new GenerateOptions;
    options_->rides = 1;
    options_->seconds = 20;
    options_->seed = 5;
    options_->out_dir = *dir_;
    options_->front_width_px = 160;
    options_->front_height_px = 120;
    options_->rear_width_px = 96;
    options_->rear_height_px = 64;
    options_->progress = false;
    summary_ = new GenerateSummary(GenerateRides(*options_));
  }
  static void TearDownTestSuite() {
    fs::remove_all(*dir_);
    delete summary_;
    delete options_;
    delete dir_;
  }
  static fs::path RideDir() { return *dir_ / "output_rides_0" / RideName(*options_, 0); }
  static std::string Id() {
    const std::string name = RideName(*options_, 0);  // ride_<id>_<stamp>
    return name.substr(5, name.rfind('_') - 5);
  }
  static nlohmann::json Meta() {
    std::ifstream in(*dir_ / "ground_truth" / (RideName(*options_, 0) + ".json"));
    return nlohmann::json::parse(in);
  }

  static fs::path* dir_;
  static GenerateOptions* options_;
  static GenerateSummary* summary_;
};
fs::path* GenerateTest::dir_ = nullptr;
GenerateOptions* GenerateTest::options_ = nullptr;
GenerateSummary* GenerateTest::summary_ = nullptr;

TEST_F(GenerateTest, WritesTheRideFolderLayout) {
  EXPECT_EQ(summary_->generated, 1);
  EXPECT_NEAR(summary_->simulated_s, 20.0, 0.11);
  const std::string name = RideName(*options_, 0);
  EXPECT_EQ(name.rfind("ride_", 0), 0u);
  EXPECT_EQ(name.size() - name.rfind('_') - 1, 14u);  // YYYYMMDDhhmmss
  ASSERT_TRUE(fs::is_directory(RideDir()));
  for (const char* f : {"control_data_", "gps_data_", "imu_data_", "front_camera_timestamps_",
                        "rear_camera_timestamps_"}) {
    EXPECT_TRUE(fs::exists(RideDir() / (f + Id() + ".csv"))) << f;
  }
  int front_m3u8 = 0, rear_m3u8 = 0, ts = 0;
  for (const auto& e : fs::directory_iterator(RideDir() / "recordings")) {
    const std::string n = e.path().filename().string();
    front_m3u8 += n.ends_with("_uid_s_1000__uid_e_video.m3u8");
    rear_m3u8 += n.ends_with("_uid_s_1001__uid_e_video.m3u8");
    ts += e.path().extension() == ".ts" && n.find("_video_") != std::string::npos;
  }
  EXPECT_EQ(front_m3u8, 1);
  EXPECT_EQ(rear_m3u8, 1);
  EXPECT_GE(ts, 2);
  // No temporary leftovers.
  for (const auto& e : fs::directory_iterator(*dir_ / "output_rides_0")) {
    EXPECT_NE(e.path().filename().string()[0], '.') << e.path();
  }
}

TEST_F(GenerateTest, ControlIsTenHertzInSeconds) {
  const Csv c = ReadCsv(RideDir() / ("control_data_" + Id() + ".csv"));
  EXPECT_EQ(c.header, "linear,angular,rpm_1,rpm_2,rpm_3,rpm_4,timestamp");
  EXPECT_NEAR(static_cast<double>(c.lines.size()), 200.0, 10.0);
  double moving = 0;
  for (const auto& line : c.lines) {
    const auto cells = Cells(line);
    ASSERT_EQ(cells.size(), 7u) << line;
    const double t = std::stod(cells[6]);
    EXPECT_GT(t, 1e9);
    EXPECT_LT(t, 1e10);  // seconds, not milliseconds
    const double linear = std::stod(cells[0]);
    if (!std::isnan(linear)) {
      EXPECT_LE(std::abs(linear), 1.0);
      EXPECT_LE(std::abs(std::stod(cells[1])), 1.0);
      moving += std::abs(std::stod(cells[2])) > 1;
    }
  }
  EXPECT_GT(moving, 20) << "the wheel rpm never moved";
}

TEST_F(GenerateTest, GpsIsOneHertzInMilliseconds) {
  const Csv g = ReadCsv(RideDir() / ("gps_data_" + Id() + ".csv"));
  EXPECT_EQ(g.header, "latitude,longitude,timestamp");
  EXPECT_NEAR(static_cast<double>(g.lines.size()), 20.0, 3.0);
  for (const auto& line : g.lines) {
    const auto cells = Cells(line);
    ASSERT_EQ(cells.size(), 3u);
    const double t = std::stod(cells[2]);
    EXPECT_GT(t, 1e12);
    EXPECT_LT(t, 1e13);  // milliseconds
    const double lat = std::stod(cells[0]);
    EXPECT_TRUE(std::isnan(lat) || lat == 1000 || std::abs(lat) <= 90) << line;
  }
}

TEST_F(GenerateTest, ImuRowsHoldRecordArrays) {
  const Csv imu = ReadCsv(RideDir() / ("imu_data_" + Id() + ".csv"));
  EXPECT_EQ(imu.header, "compass,accelerometer,gyroscope,timestamp");
  EXPECT_NEAR(static_cast<double>(imu.lines.size()), 20.0, 3.0);
  ASSERT_GT(imu.lines.size(), 3u);
  const auto cells = Cells(imu.lines[imu.lines.size() / 2]);
  ASSERT_EQ(cells.size(), 4u);
  const nlohmann::json compass = CellJson(cells[0]);
  const nlohmann::json accel = CellJson(cells[1]);
  const nlohmann::json gyro = CellJson(cells[2]);
  ASSERT_EQ(compass.size(), 1u);
  ASSERT_EQ(compass[0].size(), 4u);
  EXPECT_TRUE(compass[0][0].is_string());  // the dataset's string-valued records
  EXPECT_NEAR(static_cast<double>(accel.size()), 100.0, 25.0);  // ~100 Hz
  ASSERT_EQ(accel[0].size(), 4u);
  EXPECT_GT(accel[0][3].get<double>(), 1e9);  // inner t in seconds
  EXPECT_LT(accel[0][3].get<double>(), 1e10);
  // Gravity shows on the x (up) axis, in g.
  EXPECT_NEAR(std::abs(accel[0][0].get<double>()), 1.0, 0.3);
  EXPECT_EQ(gyro.size(), 1u);
  EXPECT_GT(std::stod(cells[3]), 1e12);  // outer timestamp in ms
}

TEST_F(GenerateTest, CameraTimestampsAndVideoAgree) {
  const nlohmann::json meta = Meta();
  for (const bool rear : {false, true}) {
    const std::string which = rear ? "rear" : "front";
    const Csv t = ReadCsv(RideDir() / (which + "_camera_timestamps_" + Id() + ".csv"));
    EXPECT_EQ(t.header, "frame_id,timestamp");
    const auto& cam = meta["cameras"][which];
    EXPECT_EQ(t.lines.size(), cam["timestamps"].get<std::size_t>());
    const double fps = rear ? 10.0 : 20.0;
    EXPECT_GT(static_cast<double>(t.lines.size()), fps * (20.0 - 4.0) * 0.6) << which;
    EXPECT_LT(static_cast<double>(t.lines.size()), fps * 20.0 * 1.05) << which;
    for (const auto& line : t.lines) {
      const double ts = std::stod(Cells(line)[1]);
      EXPECT_GT(ts, 1e9);
      EXPECT_LT(ts, 1e10);
    }

    fs::path playlist;
    for (const auto& e : fs::directory_iterator(RideDir() / "recordings")) {
      const std::string n = e.path().filename().string();
      if (n.ends_with(rear ? "1001__uid_e_video.m3u8" : "1000__uid_e_video.m3u8"))
        playlist = e.path();
    }
    cv::VideoCapture cap(playlist.string(), cv::CAP_FFMPEG);
    ASSERT_TRUE(cap.isOpened()) << playlist;
    int frames = 0;
    cv::Mat f;
    while (cap.read(f)) {
      EXPECT_EQ(f.cols, rear ? 96 : 160);
      EXPECT_EQ(f.rows, rear ? 64 : 120);
      ++frames;
    }
    // The video may have lost its tail (a dataset fault) but never has extra frames.
    EXPECT_EQ(frames, cam["video_frames"].get<int>()) << which;
    EXPECT_LE(frames, static_cast<int>(t.lines.size()));
  }
}

TEST_F(GenerateTest, GroundTruthIsTenHertz) {
  const Csv gt = ReadCsv(*dir_ / "ground_truth" / (RideName(*options_, 0) + ".csv"));
  EXPECT_EQ(gt.header, "timestamp,x_m,y_m,theta_rad,lat,lon,v_mps,w_rps,in_collision,collisions");
  ASSERT_EQ(gt.lines.size(), 201u);
  double prev = -1;
  for (const auto& line : gt.lines) {
    const auto cells = Cells(line);
    ASSERT_EQ(cells.size(), 10u);
    const double t = std::stod(cells[0]);
    if (prev > 0) {
      EXPECT_NEAR(t - prev, 0.1, 1e-3);
    }
    prev = t;
  }
  const nlohmann::json meta = Meta();
  for (const char* k : {"world_seed", "start", "rover_params", "collisions", "gamer", "faults"}) {
    EXPECT_TRUE(meta.contains(k)) << k;
  }
  EXPECT_EQ(meta["world_seed"].get<uint64_t>(), 5u);
  EXPECT_TRUE(meta["rover_params"].contains("latency_s"));
}

TEST_F(GenerateTest, RerunSkipsTheFinishedRide) {
  const auto before = fs::last_write_time(RideDir() / ("control_data_" + Id() + ".csv"));
  const GenerateSummary again = GenerateRides(*options_);
  EXPECT_EQ(again.skipped, 1);
  EXPECT_EQ(again.generated, 0);
  EXPECT_EQ(fs::last_write_time(RideDir() / ("control_data_" + Id() + ".csv")), before);
}

TEST_F(GenerateTest, RecordsItsOptionsAndRefusesOthersInTheSameDir) {
  std::ifstream in(*dir_ / "generate.json");
  const nlohmann::json record = nlohmann::json::parse(in);
  EXPECT_EQ(record.at("seed").get<uint64_t>(), 5u);
  EXPECT_EQ(record.at("rides").get<int>(), 1);
  EXPECT_EQ(record.at("front").at("width_px").get<int>(), 160);
  for (auto change : std::vector<std::function<void(GenerateOptions&)>>{
           [](GenerateOptions& o) { o.seed = 6; }, [](GenerateOptions& o) { o.seconds = 30; },
           [](GenerateOptions& o) { o.worlds = 2; }, [](GenerateOptions& o) { o.front_fps = 10; },
           [](GenerateOptions& o) { o.rear_width_px = 128; },
           [](GenerateOptions& o) { o.faults = false; }}) {
    GenerateOptions other = *options_;
    change(other);
    EXPECT_THROW(GenerateRides(other), std::invalid_argument);
    EXPECT_EQ(RunGenerate(other), 1);
  }
  int rides = 0;
  for (const auto& e : fs::directory_iterator(*dir_ / "output_rides_0")) {
    rides += e.path().filename().string().starts_with("ride_");
  }
  EXPECT_EQ(rides, 1);  // nothing was added by the refused runs
}

TEST(GenerateIdsTest, IdsAreUniquePerSeedAndRide) {
  auto id = [](uint64_t seed, int i) {
    GenerateOptions o;
    o.seed = seed;
    o.rides = 2000;
    const std::string name = RideName(o, i);
    EXPECT_EQ(name.size() - name.rfind('_') - 1, 14u);  // ..._YYYYMMDDhhmmss
    return std::stoll(name.substr(5, name.rfind('_') - 5));
  };
  // The old scheme, (seed % 1000 + 1) * 100000 + i, gave seeds 5 and 1005 the same ids.
  std::set<long long> ids;
  for (uint64_t seed : {0ull, 1ull, 5ull, 6ull, 1005ull, 899'999'999ull, 900'000'005ull, ~0ull}) {
    for (int i : {0, 1, 999, 1999}) {
      EXPECT_TRUE(ids.insert(id(seed, i)).second) << "seed " << seed << " ride " << i;
      EXPECT_LT(id(seed, i), 1ll << 53);
    }
  }
  EXPECT_EQ(id(5, 7), id(5, 7));
}

TEST(GenerateRerunTest, RideCountMayChangeWhileRidesKeepTheirWorlds) {
  const fs::path dir =
      fs::temp_directory_path() / ("erz_generate_rerun_" + std::to_string(std::random_device{}()));
  GenerateOptions o;
  o.rides = 1;
  o.seconds = 2;
  o.seed = 13;
  o.out_dir = dir;
  o.video = false;
  o.progress = false;
  EXPECT_EQ(GenerateRides(o).generated, 1);
  o.rides = 3;
  const GenerateSummary grown = GenerateRides(o);
  EXPECT_EQ(grown.skipped, 1);
  EXPECT_EQ(grown.generated, 2);
  o.rides = 2;
  EXPECT_EQ(GenerateRides(o).skipped, 2);
  std::ifstream in(dir / "generate.json");
  EXPECT_EQ(nlohmann::json::parse(in).at("rides").get<int>(), 3);

  // With two worlds the blocks move with the count: ride 1 of 2 is in world 1, of 3 in world 0.
  GenerateOptions two = o;
  two.out_dir = dir / "two";
  two.worlds = 2;
  two.rides = 2;
  EXPECT_EQ(GenerateRides(two).generated, 2);
  two.rides = 3;
  EXPECT_THROW(GenerateRides(two), std::invalid_argument);
  two.rides = 4;  // ride 1 of 4 is in world 0 as well: refused
  EXPECT_THROW(GenerateRides(two), std::invalid_argument);
  fs::remove_all(dir);
}

TEST(GenerateRerunTest, RefusesRidesWithoutARecord) {
  const fs::path dir = fs::temp_directory_path() /
                       ("erz_generate_norecord_" + std::to_string(std::random_device{}()));
  fs::create_directories(dir / "output_rides_0" / "ride_123_20240301080000");
  GenerateOptions o;
  o.seconds = 2;
  o.out_dir = dir;
  o.video = false;
  o.progress = false;
  EXPECT_THROW(GenerateRides(o), std::invalid_argument);
  fs::remove_all(dir);
}

TEST(GenerateNoFaultsTest, ClocksAreCleanWithoutFaults) {
  const fs::path dir = fs::temp_directory_path() /
                       ("erz_generate_nofault_" + std::to_string(std::random_device{}()));
  GenerateOptions o;
  o.rides = 2;
  o.seconds = 8;
  o.seed = 9;
  o.worlds = 2;
  o.out_dir = dir;
  o.faults = false;
  o.video = false;
  o.progress = false;
  const GenerateSummary s = GenerateRides(o);
  EXPECT_EQ(s.generated, 2);
  EXPECT_NE(RideName(o, 0), RideName(o, 1));
  for (int i = 0; i < 2; ++i) {
    const std::string name = RideName(o, i);
    const std::string id = name.substr(5, name.rfind('_') - 5);
    const Csv c = ReadCsv(dir / "output_rides_0" / name / ("control_data_" + id + ".csv"));
    double prev = 0;
    for (const auto& line : c.lines) {
      EXPECT_EQ(line.find("nan"), std::string::npos);
      const double t = std::stod(Cells(line)[6]);
      EXPECT_GT(t, prev);
      prev = t;
    }
    std::ifstream in(dir / "ground_truth" / (name + ".json"));
    EXPECT_EQ(nlohmann::json::parse(in)["world_seed"].get<uint64_t>(), 9u + i);
  }
  fs::remove_all(dir);
}

std::string FileText(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

int DecodedFrames(const fs::path& recordings, const std::string& suffix) {
  for (const auto& e : fs::directory_iterator(recordings)) {
    if (e.path().filename().string().ends_with(suffix)) {
      cv::VideoCapture cap(e.path().string(), cv::CAP_FFMPEG);
      int n = 0;
      cv::Mat f;
      while (cap.read(f)) ++n;
      return n;
    }
  }
  return -1;
}

TEST(GenerateThreadsTest, RenderWorkersGiveTheSameRideAndStaleTempsAreRedone) {
  const fs::path base = fs::temp_directory_path() /
                        ("erz_generate_threads_" + std::to_string(std::random_device{}()));
  GenerateOptions o;
  o.rides = 1;
  o.seconds = 6;
  o.seed = 21;
  o.front_width_px = 96;
  o.front_height_px = 64;
  o.rear_width_px = 64;
  o.rear_height_px = 48;
  o.progress = false;
  const std::string name = RideName(o, 0);
  const std::string id = name.substr(5, name.rfind('_') - 5);
  std::vector<fs::path> rides;
  for (int threads : {1, 3}) {
    o.render_threads = threads;
    o.out_dir = base / std::to_string(threads);
    // An interrupted earlier run left a partial ride behind.
    fs::create_directories(o.out_dir / "output_rides_0" / (".tmp_" + name));
    std::ofstream(o.out_dir / "output_rides_0" / (".tmp_" + name) / "junk") << "x";
    ASSERT_EQ(GenerateRides(o).generated, 1);
    EXPECT_FALSE(fs::exists(o.out_dir / "output_rides_0" / (".tmp_" + name)));
    rides.push_back(o.out_dir / "output_rides_0" / name);
  }
  for (const char* f : {"control_data_", "front_camera_timestamps_", "gps_data_"}) {
    EXPECT_EQ(FileText(rides[0] / (f + id + ".csv")), FileText(rides[1] / (f + id + ".csv"))) << f;
  }
  const int inline_frames = DecodedFrames(rides[0] / "recordings", "1000__uid_e_video.m3u8");
  EXPECT_GT(inline_frames, 50);
  EXPECT_EQ(DecodedFrames(rides[1] / "recordings", "1000__uid_e_video.m3u8"), inline_frames);
  fs::remove_all(base);
}

TEST(GenerateOptionsTest, RejectsBadOptions) {
  GenerateOptions o;
  o.out_dir = fs::temp_directory_path() / "erz_generate_never";
  o.front_width_px = 161;
  EXPECT_THROW(GenerateRides(o), std::invalid_argument);
  o.front_width_px = 160;
  o.seconds = 0;
  EXPECT_THROW(GenerateRides(o), std::invalid_argument);
  EXPECT_EQ(RunGenerate(o), 1);
}

}  // namespace
}  // namespace erz::sim
