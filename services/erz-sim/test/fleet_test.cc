// Tests of the fleet engine: batch stepping, tick hooks, the truth log, the realtime clock,
// cached camera frames and their reported age, and rovers in each other's camera view.
#include "sim/fleet.h"

#include <gtest/gtest.h>

#include <atomic>
#include <fstream>
#include <numbers>
#include <opencv2/imgcodecs.hpp>
#include <random>

namespace erz::sim::fleet_test {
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
}

TEST(Fleet, FrameAgeIsWhatARequestWouldSee) {
  FleetOptions o;
  o.front.width_px = 64;
  o.front.height_px = 36;
  o.camera_fps = 10;
  Fleet fleet(TestWorld(), o);
  // Before any request the capture loop is still running: the age is that of its last tick.
  fleet.Step(0.34);
  EXPECT_NEAR(fleet.FrameAge_s(0, false), 0.04, 1e-6);
  EXPECT_NEAR(fleet.FrameAge_s(0, true), 0.04, 1e-6);
  // A fresh frame ages with the clock until the next one is due.
  fleet.Front(0);
  EXPECT_NEAR(fleet.FrameAge_s(0, false), 0.0, 1e-9);
  fleet.Step(0.08);
  EXPECT_NEAR(fleet.FrameAge_s(0, false), 0.08, 1e-6);
  // Then it never grows past 1/fps, however long nobody asks.
  double max_age_s = 0;
  for (int k = 0; k < 200; ++k) {
    fleet.Step(0.02);
    const double age_s = fleet.FrameAge_s(0, false);
    EXPECT_GE(age_s, 0.0);
    max_age_s = std::max(max_age_s, age_s);
  }
  EXPECT_LT(max_age_s, 0.1);
  EXPECT_GT(max_age_s, 0.05);
}

TEST(Fleet, TruthLogIsFlushedWhileRunning) {
  const auto dir = TempDir();
  {
    FleetOptions o;
    o.truth_dir = dir;
    Fleet fleet(TestWorld(), o);
    fleet.Step(2.5);
    std::ifstream in(dir / "truth_rover-0.csv");
    int lines = 0;
    for (std::string line; std::getline(in, line);) ++lines;
    EXPECT_GE(lines, 1 + 21) << "rows up to t = 2 s are on disk before shutdown";
  }
  std::filesystem::remove_all(dir);
}

// An open world (paths only), so that nothing stands between the rovers.
const World& OpenWorld() {
  static const World world = [] {
    WorldOptions o;
    o.size_m = 200;
    o.buildings = 0;
    o.trees = 0;
    o.poles = 0;
    o.benches = 0;
    o.pedestrians = 0;
    return World::Generate(9, o);
  }();
  return world;
}

TEST(Fleet, RoversSeeEachOther) {
  FleetOptions o;
  o.rovers = 8;
  Fleet fleet(OpenWorld(), o);
  // The nearest pair of rovers, and a camera on the first turned to look straight at the other.
  int viewer = 0, other = 1;
  double dist_m = 1e9;
  for (int i = 0; i < fleet.size(); ++i) {
    for (int k = i + 1; k < fleet.size(); ++k) {
      const Pose2 a = fleet.Truth(i).pose, b = fleet.Truth(k).pose;
      const double d = std::hypot(a.x_m - b.x_m, a.y_m - b.y_m);
      if (d < dist_m) dist_m = d, viewer = i, other = k;
    }
  }
  const Pose2 me = fleet.Truth(viewer).pose;
  ASSERT_LT(dist_m, 25.0);
  const Pose2 them = fleet.Truth(other).pose;
  CameraOptions co;
  co.width_px = 1024;
  co.height_px = 576;
  co.yaw_offset_rad = std::atan2(them.y_m - me.y_m, them.x_m - me.x_m) - me.theta_rad;
  const CameraFrame f = fleet.RenderFront(viewer, co);
  // Centre column: the box's near face is between half its width and half its diagonal short
  // of its centre, which is dist - forward_m from the lens.
  const double centre_m = dist_m - co.forward_m;
  const double lo_m = centre_m - 0.5 * std::hypot(kRoverBodyLengthM, kRoverBodyWidthM) - 0.01;
  const double hi_m = centre_m - 0.5 * kRoverBodyWidthM + 0.01;
  auto rows_at_rover_depth = [&](const CameraFrame& frame) {
    int rows = 0;
    for (int v = 0; v < co.height_px; ++v) {
      const float d = frame.depth_m.at<float>(v, co.width_px / 2);
      if (d > lo_m && d < hi_m) ++rows;
    }
    return rows;
  };
  const double focal = 0.5 * co.width_px / std::tan(0.5 * co.hfov_deg * std::numbers::pi / 180);
  EXPECT_GE(rows_at_rover_depth(f), static_cast<int>(kRoverBodyHeightM * focal / hi_m) - 1)
      << "rover " << other << " at " << dist_m << " m";
  // Without the other rovers only a sliver of ground lies at that depth.
  const CameraFrame bare = Camera(OpenWorld(), co).Render(me, fleet.now_s(), true);
  EXPECT_LE(rows_at_rover_depth(bare), 1);
}

TEST(Fleet, RoversCollideWithEachOther) {
  FleetOptions o;
  o.rovers = 8;
  Fleet fleet(OpenWorld(), o);
  int chaser = 0, target = 1;
  double dist_m = 1e9;
  for (int i = 0; i < fleet.size(); ++i) {
    for (int k = i + 1; k < fleet.size(); ++k) {
      const Pose2 a = fleet.Truth(i).pose, b = fleet.Truth(k).pose;
      const double d = std::hypot(a.x_m - b.x_m, a.y_m - b.y_m);
      if (d < dist_m) dist_m = d, chaser = i, target = k;
    }
  }
  const Pose2 parked = fleet.Truth(target).pose;
  // Pursuit on the true pose: turn towards the parked rover, drive when roughly facing it.
  for (int tick = 0; tick < 1200 && fleet.Collisions(chaser).empty(); ++tick) {
    const Pose2 me = fleet.Truth(chaser).pose;
    const double err =
        WrapAngle(std::atan2(parked.y_m - me.y_m, parked.x_m - me.x_m) - me.theta_rad);
    const double turn =
        std::abs(err) < 0.03 ? 0.0 : std::copysign(std::max(0.2, 0.6 * std::abs(err)), err);
    fleet.WithRover(chaser, [&](Rover& r) {
      r.SetCommand(std::abs(err) < 0.3 ? 0.5 : 0.0, std::clamp(turn, -1.0, 1.0), 0, r.now_s());
    });
    fleet.Step(0.1);
  }
  const auto hits = fleet.Collisions(chaser);
  ASSERT_FALSE(hits.empty()) << dist_m << " m apart";
  EXPECT_EQ(hits[0].contact.kind, "rover");
  EXPECT_EQ(hits[0].contact.index, target);
  const Pose2 me = fleet.Truth(chaser).pose;
  const double radius_m = fleet.WithRover(chaser, [](Rover& r) { return r.params().radius_m; });
  EXPECT_GE(std::hypot(me.x_m - parked.x_m, me.y_m - parked.y_m), 2 * radius_m - 1e-9);
  EXPECT_EQ(fleet.Truth(target).pose.x_m, parked.x_m) << "the parked rover was not pushed";
}

}  // namespace
}  // namespace erz::sim::fleet_test
