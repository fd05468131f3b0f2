// Tests for nav/sim_depth.h: obstacle points from the simulator's ground-truth depth for a small
// generated world, the rover's true pose interpolated from truth samples, and no answer for real
// rides, times outside the truth or a data dir without an eval store.
#include "nav/sim_depth.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "common/se2.h"
#include "sim/camera.h"
#include "sim/world.h"
#include "storage/eval_truth.h"

namespace erz::nav::sim_depth_test {
namespace {

namespace fs = std::filesystem;

constexpr std::uint64_t kSeed = 11;
constexpr double kT0 = 1.7e9;  // the ride's epoch and first truth sample

sim::WorldOptions SmallWorld() {
  sim::WorldOptions o;
  o.size_m = 60;
  o.buildings = 2;
  o.trees = 14;
  o.poles = 8;
  o.benches = 3;
  o.pedestrians = 0;  // every point then lies on a static obstacle (checked below)
  o.raster_m_per_px = 0.5;
  return o;
}

nlohmann::json Info() {
  const sim::WorldOptions o = SmallWorld();
  return {{"world_seed", kSeed},
          {"world_options",
           {{"size_m", o.size_m},
            {"buildings", o.buildings},
            {"trees", o.trees},
            {"poles", o.poles},
            {"benches", o.benches},
            {"pedestrians", o.pedestrians}}},
          {"epoch_unix_s", kT0},
          {"cameras", {{"front", {{"width_px", 160}, {"height_px", 120}}}}}};
}

storage::TruthSample At(double t, const Pose2& p) {
  storage::TruthSample s;
  s.t_unix_s = t;
  s.x_m = p.x_m;
  s.y_m = p.y_m;
  s.theta_rad = p.theta_rad;
  return s;
}

// A pose whose front camera looks straight at a tree trunk or pole about 2 m away with nothing in
// between (sphere tracing with the world's clearance), and the distance from the lens to it.
bool FacingAnObstacle(const sim::World& world, Pose2* pose, double* hit_m) {
  const sim::CameraOptions cam;  // the lens offset the source uses (defaults, as erz-sim)
  for (const sim::Prop& p : world.props()) {
    if (p.kind == sim::PropKind::kBench) continue;
    for (int k = 0; k < 8; ++k) {
      const double a = k * std::numbers::pi / 4;
      const Eigen::Vector2d out(std::cos(a), std::sin(a));
      const Eigen::Vector2d lens = p.center + (p.radius_m + 2.0) * out;
      const Eigen::Vector2d fwd = -out;
      const Eigen::Vector2d origin = lens - cam.forward_m * fwd;
      if (world.StaticClearance(origin) < 0.5) continue;
      double s = 0;
      for (int i = 0; i < 200 && s < 8; ++i) {
        const double c = world.StaticClearance(lens + s * fwd);
        if (c < 1e-3) break;
        s += c;
      }
      if ((lens + s * fwd - p.center).norm() > p.radius_m + 0.01) continue;  // hit something else
      *pose = Pose2{origin.x(), origin.y(), std::atan2(fwd.y(), fwd.x())};
      *hit_m = s;
      return true;
    }
  }
  return false;
}

class SimDepthTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("erz_sim_depth_test_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  fs::path dir_;
};

TEST_F(SimDepthTest, PointsOnTheObstacleAheadAndNothingFromTheGround) {
  const sim::World world = sim::World::Generate(kSeed, SmallWorld());
  Pose2 pose;
  double hit_m = 0;
  ASSERT_TRUE(FacingAnObstacle(world, &pose, &hit_m)) << "no clear view of a trunk or pole";
  {
    storage::EvalTruthStore truth(dir_);
    truth.PutEpisodeInfo("sim_ride", Info());
    truth.AppendTruth("sim_ride", std::vector{At(kT0, pose), At(kT0 + 10, pose)});
  }
  auto source = SimulatorDepth(dir_);
  EXPECT_EQ(source->name(), "sim");
  const auto start = std::chrono::steady_clock::now();
  const auto pts = source->PointsAt("sim_ride", kT0 + 5);
  const double first_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  ASSERT_TRUE(pts.has_value());
  ASSERT_FALSE(pts->empty());
  EXPECT_LE(pts->size(), 256u);

  const double forward_m = sim::CameraOptions{}.forward_m;
  int ahead = 0;
  for (const ObstaclePoint& p : *pts) {
    EXPECT_GE(p.z, 0.0f);
    EXPECT_LE(p.z, 0.3f);
    EXPECT_GT(p.x, forward_m);
    EXPECT_LE(p.x, forward_m + 8.0 + 1e-4);
    EXPECT_GT(p.weight, 0.0f);
    // Every point lies on a static obstacle's surface (the ground is dropped, the pose and the
    // intrinsics are the renderer's): its world position has (almost) no clearance.
    const Eigen::Vector2d q = pose.Apply(Eigen::Vector2d(p.x, p.y));
    EXPECT_LT(world.StaticClearance(q), 0.03) << "point " << p.x << ", " << p.y << ", " << p.z;
    if (std::abs(p.y) < 0.1 && std::abs(p.x - (forward_m + hit_m)) < 0.1) ++ahead;
  }
  EXPECT_GT(ahead, 0) << "no point on the obstacle " << hit_m << " m ahead";

  // Cached world and camera: a second frame costs a render only.
  const auto again = std::chrono::steady_clock::now();
  const auto pts2 = source->PointsAt("sim_ride", kT0 + 6);
  const double render_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - again).count();
  ASSERT_TRUE(pts2.has_value());
  EXPECT_EQ(pts2->size(), pts->size());  // same pose, no pedestrians: the same view
  std::printf(
      "[ sim depth ] first call %.1f ms (world + camera), cached call %.2f ms, %zu points\n",
      first_ms, render_ms, pts->size());
}

TEST_F(SimDepthTest, PoseIsInterpolatedBetweenTruthSamples) {
  const sim::World world = sim::World::Generate(kSeed, SmallWorld());
  Pose2 mid;
  double hit_m = 0;
  ASSERT_TRUE(FacingAnObstacle(world, &mid, &hit_m));
  // Moving 0.4 m sideways and turning 0.2 rad over 2 s, centred on `mid`: at the middle time the
  // view must be the one from `mid` (an episode that stands there).
  const double dx = -0.2 * std::sin(mid.theta_rad), dy = 0.2 * std::cos(mid.theta_rad);  // left
  const Pose2 a{mid.x_m - dx, mid.y_m - dy, mid.theta_rad - 0.1};
  const Pose2 b{mid.x_m + dx, mid.y_m + dy, mid.theta_rad + 0.1};
  {
    storage::EvalTruthStore truth(dir_);
    truth.PutEpisodeInfo("moving", Info());
    truth.AppendTruth("moving", std::vector{At(kT0, a), At(kT0 + 2, b)});
    truth.PutEpisodeInfo("standing", Info());
    truth.AppendTruth("standing", std::vector{At(kT0, mid), At(kT0 + 2, mid)});
  }
  auto source = SimulatorDepth(dir_);
  const auto moving = source->PointsAt("moving", kT0 + 1);
  const auto standing = source->PointsAt("standing", kT0 + 1);
  ASSERT_TRUE(moving && standing);
  ASSERT_FALSE(standing->empty());
  ASSERT_EQ(moving->size(), standing->size());
  for (std::size_t i = 0; i < moving->size(); ++i) {
    EXPECT_NEAR((*moving)[i].x, (*standing)[i].x, 1e-3);
    EXPECT_NEAR((*moving)[i].y, (*standing)[i].y, 1e-3);
    EXPECT_NEAR((*moving)[i].z, (*standing)[i].z, 1e-3);
  }
  // At the ends the view differs from the middle one (the pose really moves).
  const auto at_start = source->PointsAt("moving", kT0);
  ASSERT_TRUE(at_start);
  bool differs = at_start->size() != standing->size();
  for (std::size_t i = 0; !differs && i < at_start->size(); ++i) {
    differs = std::abs((*at_start)[i].y - (*standing)[i].y) > 1e-3;
  }
  EXPECT_TRUE(differs);
}

TEST_F(SimDepthTest, PedestriansAreWhereTheRideTimeSaysTheyAre) {
  // Pedestrians and the hedge only; the info's epoch maps truth times to the world's time.
  sim::WorldOptions o = SmallWorld();
  o.buildings = o.trees = o.poles = o.benches = 0;
  o.pedestrians = 4;
  const sim::World world = sim::World::Generate(kSeed, o);
  ASSERT_EQ(world.pedestrians().size(), 4u);
  const double half = 0.5 * o.size_m;
  auto others_clear = [&](const Eigen::Vector2d& p, double t_s, double d_m, int except) {
    for (int j = 0; j < 4; ++j) {
      if (j != except && (world.PedestrianPosition(j, t_s) - p).norm() < d_m) return false;
    }
    return true;
  };
  // A time t1 and a pose 2.6 m from pedestrian `ped` looking at it, nobody else near, and a
  // later time t2 when everybody is away from where it stood.
  int ped = -1;
  double t1 = 0, t2 = -1;
  Eigen::Vector2d q;
  Pose2 pose;
  for (double t = 5; t < 120 && t2 < 0; t += 5) {
    for (int i = 0; i < 4 && t2 < 0; ++i) {
      q = world.PedestrianPosition(i, t);
      if (!others_clear(q, t, 4.0, i)) continue;
      for (int k = 0; k < 16 && t2 < 0; ++k) {
        const double a = k * std::numbers::pi / 8;
        const Eigen::Vector2d out(std::cos(a), std::sin(a)), origin = q + 2.6 * out;
        if (std::max(std::abs(origin.x()), std::abs(origin.y())) > half - 2) continue;
        if (!others_clear(origin, t, 3.0, i)) continue;
        pose = Pose2{origin.x(), origin.y(), std::atan2(-out.y(), -out.x())};
        for (double later = t + 4; later < t + 120 && t2 < 0; later += 0.5) {
          if (others_clear(q, later, 3.0, -1) && others_clear(origin, later, 3.0, -1)) t2 = later;
        }
        ped = i;
        t1 = t;
      }
    }
  }
  ASSERT_GT(t2, 0) << "no clear view of a lone pedestrian";
  nlohmann::json info = Info();
  info["world_options"]["buildings"] = info["world_options"]["trees"] = 0;
  info["world_options"]["poles"] = info["world_options"]["benches"] = 0;
  info["world_options"]["pedestrians"] = 4;
  {
    storage::EvalTruthStore truth(dir_);
    truth.PutEpisodeInfo("peds", info);
    truth.AppendTruth("peds", std::vector{At(kT0, pose), At(kT0 + 200, pose)});
  }
  auto source = SimulatorDepth(dir_);
  auto near_q = [&](const std::vector<ObstaclePoint>& pts) {
    int n = 0;
    for (const ObstaclePoint& p : pts) {
      n += (pose.Apply(Eigen::Vector2d(p.x, p.y)) - q).norm() <
           world.pedestrians()[ped].radius_m + 0.02;
    }
    return n;
  };
  const auto with = source->PointsAt("peds", kT0 + t1);
  const auto without = source->PointsAt("peds", kT0 + t2);
  ASSERT_TRUE(with && without);
  EXPECT_GT(near_q(*with), 0) << "pedestrian " << ped << " not seen at ride time " << t1 << " s";
  EXPECT_EQ(near_q(*without), 0) << "something near pedestrian " << ped << "'s spot at " << t2
                                 << " s";
}

TEST_F(SimDepthTest, NoAnswerForRealRidesOrTimesOutsideTheTruth) {
  // No eval store at all: nothing, and the file is not created.
  {
    auto source = SimulatorDepth(dir_);
    EXPECT_FALSE(source->PointsAt("any", kT0));
    EXPECT_FALSE(fs::exists(dir_ / "eval_truth.db"));
  }
  const Pose2 pose{0, 0, 0};
  {
    storage::EvalTruthStore truth(dir_);
    truth.AppendTruth("truth_only", std::vector{At(kT0, pose), At(kT0 + 1, pose)});
    truth.PutEpisodeInfo("sim_ride", Info());
    truth.AppendTruth("sim_ride", std::vector{At(kT0, pose), At(kT0 + 1, pose)});
    truth.PutEpisodeInfo("info_only", Info());
    truth.PutEpisodeInfo("broken", {{"cameras", {}}});  // neither "world" nor "world_seed"
    truth.AppendTruth("broken", std::vector{At(kT0, pose)});
  }
  auto source = SimulatorDepth(dir_);
  EXPECT_FALSE(source->PointsAt("real_ride", kT0 + 0.5));   // unknown to the eval store
  EXPECT_FALSE(source->PointsAt("truth_only", kT0 + 0.5));  // no simulator info
  EXPECT_FALSE(source->PointsAt("info_only", kT0 + 0.5));   // no samples
  EXPECT_FALSE(source->PointsAt("sim_ride", kT0 - 0.01));   // before the first sample
  EXPECT_FALSE(source->PointsAt("sim_ride", kT0 + 1.01));   // after the last
  EXPECT_TRUE(source->PointsAt("sim_ride", kT0 + 1.0));     // the last sample itself
  EXPECT_THROW(source->PointsAt("sim_ride", std::nan("")), std::invalid_argument);
  try {
    source->PointsAt("broken", kT0);
    FAIL() << "expected std::runtime_error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("broken"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("world_seed"), std::string::npos) << e.what();
  }
  EXPECT_THROW(source->PointsAt("broken", kT0), std::runtime_error);  // again, from the cache
}

TEST(SimulatorDepth, BadOptionsRejected) {
  const fs::path dir = fs::temp_directory_path() / "erz_sim_depth_never_created";
  auto with = [](auto change) {
    SimDepthOptions o;
    change(o);
    return o;
  };
  EXPECT_THROW(SimulatorDepth(dir, with([](auto& o) { o.render_width_px = 4; })),
               std::invalid_argument);
  EXPECT_THROW(SimulatorDepth(dir, with([](auto& o) { o.z_min_m = 0.5; })), std::invalid_argument);
  EXPECT_THROW(SimulatorDepth(dir, with([](auto& o) { o.max_depth_m = 0; })),
               std::invalid_argument);
  EXPECT_THROW(SimulatorDepth(dir, with([](auto& o) { o.max_points = 0; })), std::invalid_argument);
  EXPECT_THROW(SimulatorDepth(dir, with([](auto& o) { o.max_cached_worlds = 0; })),
               std::invalid_argument);
  EXPECT_FALSE(fs::exists(dir));
}

}  // namespace
}  // namespace erz::nav::sim_depth_test
