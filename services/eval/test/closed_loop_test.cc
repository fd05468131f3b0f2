// Closed-loop trials in a small generated world (eval/closed_loop.h): the GPS fallback reaches a
// short goal and stops; a policy that drives straight into an obstacle collides; one that never
// moves is stuck; a tight limit times out. Plus the whole Evaluate driver with its result
// files, resuming, and the plot.
#include "eval/closed_loop.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <numbers>
#include <random>

#include "eval/eval.h"
#include "test_worlds.h"

namespace erz::eval {
namespace {

namespace fs = std::filesystem;
using testing::SmallWorld;

// Predicts fixed waypoints: `step_m` per step straight ahead (0: standing still) and `left_m`
// per step to the left (a point beside the robot: it circles). Checks that it got a full frame
// context when it asked for frames.
class StraightPolicy : public nav::WaypointPolicy {
 public:
  StraightPolicy(double step_m, bool frames, double left_m = 0)
      : step_m_(step_m), left_m_(left_m), frames_(frames) {}
  std::string name() const override { return "straight"; }
  std::string version() const override { return "test"; }
  bool needs_frames() const override { return frames_; }
  std::vector<nav::Waypoint2> Predict(const nav::PolicyInput& input) override {
    ++runs;
    for (const auto* f : input.frames) frames_ok = frames_ok && (!frames_ || f != nullptr);
    std::vector<nav::Waypoint2> out;
    for (int k = 1; k <= 8; ++k) out.push_back({step_m_ * k, left_m_ * k, 0});
    return out;
  }
  int runs = 0;
  bool frames_ok = true;

 private:
  double step_m_, left_m_;
  bool frames_;
};

// These tests check the runner's judging on a rover whose motion they can predict: the clean
// noise profile (under erz an open-loop "straight" drifts off a wall 6 m away, and the GPS
// fallback's short goals depend on the compass's heading-dependent error). The default, erz, is
// what the evaluation runs; ErzRoverDriftsButTheRunnerStillJudges covers it.
RunnerOptions CleanRover() {
  RunnerOptions o;
  o.noise = sim::NoiseProfile::kClean;
  return o;
}

TrialOptions ShortGoals() {
  TrialOptions o;
  o.goals_per_world = 1;
  o.routes_per_world = 0;
  o.goal_min_m = 10;
  o.goal_max_m = 15;
  return o;
}

// A hand-made trial: start 6 m in front of a building's wall, facing it; the goal 12 m ahead
// (inside the building: progress grows while the rover drives at the wall).
Trial FacingAWall(const sim::World& w) {
  for (const sim::Building& b : w.buildings()) {
    const std::size_t n = b.footprint.size();
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector2d a = b.footprint[i], c = b.footprint[(i + 1) % n];
      if ((c - a).norm() < 6) continue;
      const Eigen::Vector2d edge = (c - a).normalized();
      const Eigen::Vector2d outward(edge.y(), -edge.x());  // counter-clockwise footprint
      const Eigen::Vector2d start = 0.5 * (a + c) + 6.0 * outward;
      const double limit = 0.5 * w.options().size_m - 15;
      if (w.StaticClearance(start) < 2.0 || std::abs(start.x()) > limit ||
          std::abs(start.y()) > limit) {
        continue;
      }
      Trial t;
      t.id = "wall";
      t.world_seed = w.seed();
      t.start = {start.x(), start.y(), std::atan2(-outward.y(), -outward.x())};
      const Eigen::Vector2d goal = start - 12.0 * outward;
      t.goals = {goal};
      const geo::LatLon ll = w.frame().ToLatLon({goal.x(), goal.y(), 0});
      t.waypoints = {{ll.lat_deg, ll.lon_deg, std::nullopt, 0}};
      t.path = {start, goal};
      t.path_length_m = 12;
      t.time_limit_s = 72;
      t.sensor_seed = 3;
      return t;
    }
  }
  throw std::runtime_error("no building wall with a clear approach in the test world");
}

TEST(ClosedLoopTest, GpsFallbackReachesShortGoalsAndStops) {
  TrialOptions o = ShortGoals();
  o.goals_per_world = 4;
  const std::vector<Trial> trials = MakeTrials(SmallWorld(), o);
  ASSERT_EQ(trials.size(), 4u);
  int reached = 0;
  for (const Trial& t : trials) {
    SCOPED_TRACE(t.id);
    const TrialResult r = RunTrial(SmallWorld(), t, nullptr, "gps", "", CleanRover());
    // The GPS fallback drives to the GPS estimate of the goal: it stops near it, but the
    // simulated GPS bias (2-4 m per axis) may keep it from ever being within 5 m (missed).
    ASSERT_TRUE(r.outcome == Outcome::kReached || r.outcome == Outcome::kMissed)
        << OutcomeName(r.outcome) << ": " << r.detail;
    EXPECT_LT(r.time_s, t.time_limit_s);
    EXPECT_GT(r.time_s, t.path_length_m / 1.0);  // no faster than 1 m/s
    EXPECT_EQ(r.collisions, 0);
    EXPECT_EQ(r.policy_runs, 0);
    EXPECT_EQ(r.frame_width_px, 0);  // no camera without a policy
    EXPECT_EQ(r.waypoints_passed, 1);
    ASSERT_TRUE(r.gps_error_m);
    // It stopped where its GPS said the goal was (2.5 m), give or take the GPS error.
    EXPECT_LE(r.goal_distance_m, 2.5 + *r.gps_error_m + 1.5);
    ASSERT_GE(r.trajectory.size(), 3u);
    const auto& a = r.trajectory[r.trajectory.size() - 2];
    const auto& b = r.trajectory.back();
    EXPECT_LT(std::hypot(b.x_m - a.x_m, b.y_m - a.y_m), 0.05);
    if (r.reached()) {
      ++reached;
      EXPECT_DOUBLE_EQ(r.coverage, 1.0);
    } else {
      EXPECT_GT(r.coverage, 0.2);
      EXPECT_LT(r.coverage, 1.0);
      EXPECT_GT(*r.gps_error_m, 2.0);  // a miss is the GPS error's doing
    }
  }
  EXPECT_GE(reached, 2);
  // The same trial again gives the same result (deterministic sensors and physics).
  const TrialResult a = RunTrial(SmallWorld(), trials[0], nullptr, "gps", "", CleanRover());
  const TrialResult b = RunTrial(SmallWorld(), trials[0], nullptr, "gps", "", CleanRover());
  EXPECT_EQ(a.outcome, b.outcome);
  EXPECT_EQ(a.time_s, b.time_s);
  EXPECT_EQ(a.progress_m, b.progress_m);
  ASSERT_EQ(a.trajectory.size(), b.trajectory.size());
  EXPECT_EQ(a.trajectory.back().x_m, b.trajectory.back().x_m);
}

TEST(ClosedLoopTest, DrivingIntoAnObstacleIsACollision) {
  const Trial t = FacingAWall(SmallWorld());
  StraightPolicy straight(0.3, /*frames=*/true);
  RunnerOptions o = CleanRover();
  o.camera.width_px = 96;
  o.camera.height_px = 64;
  const TrialResult r = RunTrial(SmallWorld(), t, &straight, "straight", "test", o);
  EXPECT_EQ(r.outcome, Outcome::kCollision) << OutcomeName(r.outcome) << ": " << r.detail;
  EXPECT_EQ(r.detail, "building");
  EXPECT_GE(r.collisions, 1);
  EXPECT_TRUE(r.intervention());
  EXPECT_LT(r.time_s, 60);
  EXPECT_GT(straight.runs, 0);
  EXPECT_TRUE(straight.frames_ok);  // the camera pre-roll filled the context
  EXPECT_EQ(r.frame_width_px, 96);
  EXPECT_GT(r.coverage, 0.3);  // up to the wall, 6 m of the 12
  EXPECT_LT(r.coverage, 0.55);
}

TEST(ClosedLoopTest, ErzRoverDriftsButTheRunnerStillJudges) {
  // The same open-loop "straight" at a wall: with clean noise it hits the wall; with erz it
  // drifts (slip and steering that wander) and is judged stuck once its progress stalls, never
  // left running.
  const Trial t = FacingAWall(SmallWorld());
  RunnerOptions o = CleanRover();
  o.camera.width_px = 96;
  o.camera.height_px = 64;
  StraightPolicy a(0.3, true), b(0.3, true);
  const TrialResult clean = RunTrial(SmallWorld(), t, &a, "straight", "test", o);
  o.noise = sim::NoiseProfile::kErz;
  const TrialResult erz = RunTrial(SmallWorld(), t, &b, "straight", "test", o);
  EXPECT_EQ(clean.outcome, Outcome::kCollision);
  EXPECT_NE(erz.outcome, Outcome::kTimeout) << OutcomeName(erz.outcome) << ": " << erz.detail;
  EXPECT_LT(erz.time_s, t.time_limit_s);
  ASSERT_FALSE(erz.trajectory.empty());
  EXPECT_NE(erz.trajectory.back().x_m, clean.trajectory.back().x_m);
  EXPECT_NE(o.ToJson()["noise"], CleanRover().ToJson()["noise"]);  // part of the run key
}

// Stuck is the robot's own decision (the runner's watchdog), scored as such: a policy that
// circles on the spot drives all the time and gets nowhere.
TEST(ClosedLoopTest, APolicyThatCirclesIsStuck) {
  const std::vector<Trial> trials = MakeTrials(SmallWorld(), ShortGoals());
  StraightPolicy circling(0.0, /*frames=*/false, /*left_m=*/0.3);
  const TrialResult r = RunTrial(SmallWorld(), trials[0], &circling, "circling", "", CleanRover());
  EXPECT_EQ(r.outcome, Outcome::kStuck) << OutcomeName(r.outcome) << ": " << r.detail;
  EXPECT_NE(r.detail.find("failed: stuck:"), std::string::npos) << r.detail;
  // 30 s of driving, and up to the 5 s the runner smooths the GPS over.
  EXPECT_GE(r.time_s, 30 - 0.25);
  EXPECT_LE(r.time_s, 36);
  EXPECT_LT(r.coverage, 0.1);
  EXPECT_TRUE(r.intervention());
  EXPECT_GT(circling.runs, 80);  // 3 Hz for 30 s
}

// A policy that never moves sends 0/0: not "stuck" (the robot commands no motion), but the
// mission's deadline ends it.
TEST(ClosedLoopTest, APolicyThatNeverMovesTimesOut) {
  std::vector<Trial> trials = MakeTrials(SmallWorld(), ShortGoals());
  trials[0].time_limit_s = 40;
  StraightPolicy still(0.0, /*frames=*/false);
  const TrialResult r = RunTrial(SmallWorld(), trials[0], &still, "still", "", CleanRover());
  EXPECT_EQ(r.outcome, Outcome::kTimeout) << OutcomeName(r.outcome) << ": " << r.detail;
  EXPECT_NE(r.detail.find("deadline passed"), std::string::npos) << r.detail;
  EXPECT_NEAR(r.time_s, 40, 0.25);
}

TEST(ClosedLoopTest, TimeLimit) {
  std::vector<Trial> trials = MakeTrials(SmallWorld(), ShortGoals());
  trials[0].time_limit_s = 8;
  const TrialResult r = RunTrial(SmallWorld(), trials[0], nullptr, "gps", "", RunnerOptions{});
  EXPECT_EQ(r.outcome, Outcome::kTimeout) << OutcomeName(r.outcome) << ": " << r.detail;
  EXPECT_EQ(r.detail, "failed: deadline passed: 8.0 s (the mission's own)") << "the robot's";
  EXPECT_NEAR(r.time_s, 8, 0.11);
  EXPECT_GT(r.coverage, 0.0);
  EXPECT_LT(r.coverage, 1.0);
}

TEST(ClosedLoopTest, BadOptions) {
  const std::vector<Trial> trials = MakeTrials(SmallWorld(), ShortGoals());
  RunnerOptions o;
  o.jpeg_quality = 0;
  EXPECT_THROW(RunTrial(SmallWorld(), trials[0], nullptr, "gps", "", o), std::invalid_argument);
  o = RunnerOptions{};
  o.control_dt_s = 0.01;
  EXPECT_THROW(RunTrial(SmallWorld(), trials[0], nullptr, "gps", "", o), std::invalid_argument);
}

class EvaluateTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("eval_test_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  fs::path dir_;
};

TEST_F(EvaluateTest, RunsEveryPolicyOnTheSameTrialsWritesAndResumes) {
  EvalOptions o;
  o.world_seeds = {7};
  o.world = testing::SmallWorldOptions();
  o.trials = ShortGoals();
  o.trials.goals_per_world = 2;
  o.jobs = 2;
  o.out_dir = dir_ / "run";
  o.plots_dir = dir_ / "plots";
  std::atomic<int> made{0};
  std::vector<PolicySpec> policies = {{"gps", "", nullptr},
                                      {"circling", "circling-1", [&made] {
                                         ++made;
                                         return std::make_unique<StraightPolicy>(0.0, false, 0.3);
                                       }}};
  EvalReport report = Evaluate(policies, o);
  ASSERT_EQ(report.trials.size(), 2u);
  ASSERT_EQ(report.results.size(), 4u);
  EXPECT_EQ(report.resumed, 0);
  EXPECT_GE(made.load(), 1);
  EXPECT_LE(made.load(), 2);  // one instance per worker thread at most
  ASSERT_EQ(report.summaries.size(), 2u);
  EXPECT_EQ(report.summaries[0].policy, "gps");
  EXPECT_EQ(report.summaries[0].trials, 2);
  EXPECT_EQ(report.summaries[1].stuck, 2);
  EXPECT_EQ(report.summaries[1].goal_success, 0.0);
  for (const Trial& t : report.trials) {
    EXPECT_TRUE(fs::exists(o.out_dir / "trials" / (t.id + ".gps.json")));
    EXPECT_TRUE(fs::exists(o.out_dir / "trials" / (t.id + ".circling.json")));
    EXPECT_GT(fs::file_size(o.plots_dir / (t.id + ".png")), 1000u);
  }
  const nlohmann::json j = report.ToJson();
  EXPECT_TRUE(j["policies"]["gps"].contains("goal_success"));
  EXPECT_TRUE(j["policies"]["circling"].contains("coverage"));
  EXPECT_EQ(j["trials"].size(), 2u);
  EXPECT_TRUE(j["trials"][0]["results"].contains("gps"));
  EXPECT_EQ(j["seed"], 7);
  EXPECT_EQ(j["worlds"].size(), 1u);
  EXPECT_FALSE(report.run_key.empty());
  EXPECT_EQ(report.run_key, RunKey(o));

  // A rerun loads every result; a new policy runs alone.
  made = 0;
  policies.push_back(
      {"circling2", "c2", [] { return std::make_unique<StraightPolicy>(0.0, false, 0.3); }});
  const EvalReport again = Evaluate(policies, o);
  EXPECT_EQ(again.resumed, 4);
  EXPECT_EQ(made.load(), 0);
  ASSERT_EQ(again.results.size(), 6u);
  EXPECT_EQ(again.results[0].ToJson(), report.results[0].ToJson());
  EXPECT_EQ(again.summaries[2].stuck, 2);

  // Other options are another run key.
  EvalOptions other = o;
  other.trials.goal_max_m = 14;
  EXPECT_NE(RunKey(other), RunKey(o));
}

TEST_F(EvaluateTest, BadPoliciesAndFailingFactories) {
  EvalOptions o;
  o.world_seeds = {7};
  o.world = testing::SmallWorldOptions();
  o.trials = ShortGoals();
  EXPECT_THROW(Evaluate({}, o), std::invalid_argument);
  EXPECT_THROW(Evaluate({{"gps", "", nullptr}, {"gps", "", nullptr}}, o), std::invalid_argument);
  EXPECT_THROW(Evaluate({{"a/b", "", nullptr}}, o), std::invalid_argument);
  EvalOptions none = o;
  none.world_seeds.clear();
  EXPECT_THROW(Evaluate({{"gps", "", nullptr}}, none), std::invalid_argument);
  try {
    Evaluate({{"broken", "m-9",
               []() -> std::unique_ptr<nav::WaypointPolicy> {
                 throw std::invalid_argument("bad weights");
               }}},
             o);
    FAIL() << "no exception";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("broken"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("bad weights"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace erz::eval
