// Tests of the fleet engine: batch stepping, tick hooks, the truth log, the realtime clock and
// cached camera frames.
#include "sim/fleet.h"

#include <gtest/gtest.h>

#include <atomic>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <random>

namespace erz::sim {
namespace {

const World& TestWorld() {
  static const World world = [] {
    WorldOptions o;
    o.size_m = 200;
    o.buildings = 3;
    o.trees = 10;
    o.poles = 5;
    o.benches = 3;
    o.pedestrians = 2;
    return World::Generate(9, o);
  }();
  return world;
}

std::filesystem::path TempDir() {
  const auto dir = std::filesystem::temp_directory_path() /
                   ("fleet_test_" + std::to_string(std::random_device{}()));
  std::filesystem::create_directories(dir);
  return dir;
}

TEST(Fleet, StepAdvancesEveryRoverAndRunsHooks) {
  FleetOptions o;
  o.rovers = 3;
  o.seed = 4;
  Fleet fleet(TestWorld(), o);
  EXPECT_EQ(fleet.size(), 3);
  std::atomic<int> ticks{0};
  double last = -1;
  fleet.AddTickHook([&](double now_s) {
    ++ticks;
    last = now_s;
  });
  fleet.Step(1.0);
  EXPECT_NEAR(fleet.now_s(), 1.0, 1e-9);
  EXPECT_EQ(ticks.load(), 50) << "physics_dt 0.02";
  EXPECT_NEAR(last, 1.0, 1e-9);
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(fleet.Truth(i).t_s, 1.0, 1e-9);
    const Pose2 start = TestWorld().StartPose(i);
    EXPECT_EQ(fleet.Truth(i).pose.x_m, start.x_m) << "no command, no motion";
  }
  EXPECT_NEAR(fleet.UnixTime() - fleet.epoch_unix_s(), 1.0, 1e-9);
  EXPECT_THROW(fleet.Truth(3), std::out_of_range);
}

TEST(Fleet, TruthLogIsWrittenAtTenHertz) {
  const auto dir = TempDir();
  {
    FleetOptions o;
    o.rovers = 2;
    o.truth_dir = dir;
    Fleet fleet(TestWorld(), o);
    fleet.WithRover(0, [](Rover& r) { r.SetCommand(0.5, 0.1, 0, r.now_s()); });
    fleet.Step(2.0);
  }
  for (int i = 0; i < 2; ++i) {
    std::ifstream in(dir / ("truth_rover-" + std::to_string(i) + ".csv"));
    ASSERT_TRUE(in) << i;
    std::string header;
    std::getline(in, header);
    EXPECT_EQ(header.rfind("t_s,unix_s,x_m,y_m,theta_rad", 0), 0u);
    int rows = 0;
    double last_t = -1, first_x = 0, last_x = 0;
    for (std::string line; std::getline(in, line); ++rows) {
      const double t = std::stod(line.substr(0, line.find(',')));
      EXPECT_GT(t, last_t);
      last_t = t;
      std::stringstream ss(line);
      std::string cell;
      for (int c = 0; c < 3; ++c) std::getline(ss, cell, ',');
      (rows == 0 ? first_x : last_x) = std::stod(cell);
    }
    EXPECT_EQ(rows, 21) << "t = 0, 0.1, ..., 2.0";
    EXPECT_NEAR(last_t, 2.0, 1e-6);
    if (i == 0) {
      EXPECT_NE(first_x, last_x) << "rover 0 drove";
    }
  }
  std::filesystem::remove_all(dir);
}

TEST(Fleet, RealtimeClockFollowsWallTime) {
  FleetOptions o;
  o.rovers = 2;
  o.realtime_factor = 4.0;
  Fleet fleet(TestWorld(), o);
  fleet.StartRealtime();
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  fleet.StopRealtime();
  EXPECT_NEAR(fleet.now_s(), 2.0, 0.4);
  EXPECT_LT(fleet.max_lag_s(), 0.5);
  EXPECT_FALSE(fleet.realtime_running());
}

TEST(Fleet, RealtimeClockDropsBacklogInsteadOfSpiralling) {
  FleetOptions o;
  o.rovers = 4;
  o.realtime_factor = 1e6;  // far beyond what any CPU sustains
  o.max_backlog_s = 0.1;
  Fleet fleet(TestWorld(), o);
  const auto t0 = std::chrono::steady_clock::now();
  fleet.StartRealtime();
  std::this_thread::sleep_for(std::chrono::milliseconds(400));
  fleet.StopRealtime();
  const double wall_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_LT(wall_s, 1.0) << "the clock thread stops promptly even when behind";
  EXPECT_GT(fleet.dropped_s(), 0.0) << "the backlog is dropped and recorded";
  EXPECT_GT(fleet.max_lag_s(), 0.0);
  EXPECT_LT(fleet.max_lag_s(), 0.5) << "lag stays bounded near max_backlog_s";
  EXPECT_GT(fleet.now_s(), 1.0) << "it kept stepping";
}

TEST(Fleet, FramesAreJpegOfConfiguredSizeAndCached) {
  FleetOptions o;
  o.rovers = 1;
  o.front.width_px = 192;
  o.front.height_px = 108;
  o.rear.width_px = 96;
  o.rear.height_px = 64;
  o.camera_fps = 10;
  Fleet fleet(TestWorld(), o);
  EXPECT_LT(fleet.FrameAge_s(0, false), 0) << "nothing rendered yet";
  const JpegFrame a = fleet.Front(0);
  const cv::Mat img =
      cv::imdecode(std::vector<uchar>(a.jpeg.begin(), a.jpeg.end()), cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 192);
  EXPECT_EQ(img.rows, 108);
  EXPECT_EQ(fleet.Front(0).timestamp_unix_s, a.timestamp_unix_s) << "cached within 1/fps";
  fleet.Step(0.2);
  EXPECT_GT(fleet.Front(0).timestamp_unix_s, a.timestamp_unix_s) << "re-rendered after 1/fps";
  const JpegFrame rear = fleet.Rear(0);
  const cv::Mat rimg =
      cv::imdecode(std::vector<uchar>(rear.jpeg.begin(), rear.jpeg.end()), cv::IMREAD_COLOR);
  EXPECT_EQ(rimg.cols, 96);
  EXPECT_EQ(rimg.rows, 64);
  EXPECT_GE(fleet.FrameAge_s(0, false), 0);
}

}  // namespace
}  // namespace erz::sim
