// Tests of MissionRunner (mission/mission.h): a fake policy and a small kinematic loop (a unicycle
// driven by the commands; GPS = true position + noise at 1 Hz; heading from the truth).
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "common/geodesy.h"
#include "common/se2.h"
#include "mission/mission.h"

namespace erz::mission::mission_runner_test {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kTickS = 0.1;

// Predicts 8 waypoints on the straight line to the goal at 0.3 m per step (or a fixed list);
// remembers what it was given.
class FakePolicy : public nav::WaypointPolicy {
 public:
  std::string name() const override { return "fake"; }
  std::string version() const override { return "fake-1"; }
  bool needs_frames() const override { return needs_frames_; }
  std::vector<nav::Waypoint2> Predict(const nav::PolicyInput& input) override {
    inputs.push_back(input);
    for (const auto* f : input.frames) frames_ok = frames_ok && f != nullptr;
    if (!throw_message.empty()) throw std::runtime_error(throw_message);
    if (!fixed.empty()) return fixed;
    const double d = std::hypot(input.goal_x_m, input.goal_y_m);
    std::vector<nav::Waypoint2> out;
    for (int k = 0; k < 8; ++k) {
      const double s = std::min(0.3 * (k + 1) + 0.01 * static_cast<double>(inputs.size() % 3), d);
      out.push_back({input.goal_x_m / d * s, input.goal_y_m / d * s,
                     std::atan2(input.goal_y_m, input.goal_x_m)});
    }
    return out;
  }
  void Prefetch(const nav::Frame96Pixels& frame) override {
    prefetched.push_back(frame[0]);
    if (!prefetch_throw_message.empty()) throw std::runtime_error(prefetch_throw_message);
  }
  void Reset() override { ++resets; }
  bool needs_frames_ = true;
  std::string throw_message, prefetch_throw_message;
  std::vector<std::uint8_t> prefetched;  // first byte of each prefetched frame
  int resets = 0;
  std::vector<nav::Waypoint2> fixed;
  std::vector<nav::PolicyInput> inputs;
  bool frames_ok = true;
};

// The world around a fixed origin, a robot moving by the commands, and its sensors.
class World {
 public:
  explicit World(double gps_noise_m = 0, std::uint64_t seed = 1)
      : noise_(gps_noise_m), rng_(seed) {}
  geo::LatLon At(double e, double n) const { return frame_.ToLatLon({e, n, 0}); }
  MissionWaypoint Wp(double e, double n) const {
    const geo::LatLon p = At(e, n);
    return {p.lat_deg, p.lon_deg, std::nullopt, 0};
  }
  // Sensors now; GPS sampled at 1 Hz (unless frozen), frames at 10 Hz (unless frozen).
  NavSensors Sense() {
    NavSensors s;
    s.now_s = t_;
    if (!gps_frozen_ && t_ - gps_t_ >= 1.0 - 1e-9) {
      std::normal_distribution<double> n(0, noise_);
      // One draw per statement, y first (common/random.h).
      const double noise_y = noise_ > 0 ? n(rng_) : 0;
      const double noise_x = noise_ > 0 ? n(rng_) : 0;
      gps_ = At(truth.x_m + noise_x, truth.y_m + noise_y);
      gps_t_ = t_;
    }
    if (gps_t_ > -1e8) s.gps = gps_;
    s.gps_t_s = gps_t_;
    s.heading_rad = truth.theta_rad;
    if (!frames_frozen) frames.Add(t_, nav::Frame96Pixels{});
    return s;
  }
  // `blocked`: against an obstacle, the robot does not move whatever it is told.
  void Apply(const DriveCommand& c) {
    if (!blocked) truth = IntegrateUnicycle(truth, c.linear, c.angular, kTickS);
    t_ = ++ticks_ * kTickS;
  }
  double t() const { return t_; }
  double gps_t() const { return gps_t_; }
  void FreezeGps(bool frozen) { gps_frozen_ = frozen; }

  Pose2 truth;
  FrameHistory frames;
  bool frames_frozen = false;
  bool blocked = false;

 private:
  geo::LocalFrame frame_{geo::LatLon{48.8566, 2.3522, 0}};
  double noise_;
  std::mt19937_64 rng_;
  int ticks_ = 0;
  double t_ = 0, gps_t_ = -1e9;
  geo::LatLon gps_;
  bool gps_frozen_ = false;
};

// Fills the history with 2 s of frames before t = 0, as a running camera would have.
void PreRoll(World& w) {
  for (int i = -20; i < 0; ++i) w.frames.Add(i * kTickS, nav::Frame96Pixels{});
}

TEST(MissionRunnerTest, ReachesEveryWaypointAndStops) {
  World w(/*gps_noise_m=*/1.0, 7);
  PreRoll(w);
  FakePolicy policy;
  MissionOptions opt;
  MissionRunner m("m1", {w.Wp(20, 0), w.Wp(20, 20), w.Wp(0, 25)}, opt, &policy);
  EXPECT_EQ(m.progress().phase, MissionPhase::kQueued);
  EXPECT_EQ(m.progress().policy, "fake fake-1");
  std::vector<DriveCommand> cmds;
  int last_index = 0;
  bool moved = false;
  while (!m.finished() && w.t() < 600) {
    const DriveCommand c = m.Step(w.Sense(), w.frames);
    moved = moved || c.linear > 0;
    EXPECT_GE(m.progress().waypoint_index, last_index);
    last_index = m.progress().waypoint_index;
    cmds.push_back(c);
    w.Apply(c);
  }
  ASSERT_EQ(m.progress().phase, MissionPhase::kCompleted) << m.progress().message;
  EXPECT_GT(w.t(), 40 / 0.3);  // 60 m of route less 3 x 5 m switch radius, at most 0.3 m/s
  EXPECT_TRUE(moved);
  EXPECT_TRUE(policy.frames_ok);
  EXPECT_EQ(m.progress().waypoint_index, 2);
  EXPECT_EQ(m.progress().progress, 1.0);
  EXPECT_EQ(m.progress().distance_left_m, 0.0);
  EXPECT_EQ(m.progress().holds, 0);
  EXPECT_FALSE(m.model_failed());
  // Within the switch radius (5 m) plus GPS noise of the last waypoint, by the truth.
  EXPECT_LT(std::hypot(w.truth.x_m - 0, w.truth.y_m - 25), 8.0);
  ASSERT_GE(cmds.size(), static_cast<std::size_t>(opt.stop_ticks));
  for (std::size_t i = cmds.size() - opt.stop_ticks; i < cmds.size(); ++i) {
    EXPECT_TRUE(cmds[i].stop()) << "tick " << i;
  }
  EXPECT_FALSE(cmds[cmds.size() - opt.stop_ticks - 1].stop());  // it drove until then
  // 3 Hz on a 10 Hz tick.
  const double elapsed = m.progress().finished_s - m.progress().started_s;
  EXPECT_NEAR(m.progress().policy_runs / elapsed, 3.0, 0.1);
  EXPECT_EQ(m.Step(w.Sense(), w.frames).stop(), true);  // finished: 0/0
}

TEST(MissionRunnerTest, SubgoalSwitchesAtFiveMetresOrTheWaypointsRadius) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionWaypoint far = w.Wp(30, 30);
  far.radius_m = 8;
  MissionRunner m("m", {w.Wp(30, 0), far, w.Wp(0, 60)}, {}, &policy);
  NavSensors s;
  s.now_s = 0;
  s.gps_t_s = 0;
  const auto at = [&](double e, double n) {
    s.gps = w.At(e, n);
    s.gps_t_s = s.now_s;
    m.Step(s, w.frames);
    s.now_s += kTickS;
    return m.progress().waypoint_index;
  };
  EXPECT_EQ(at(0, 0), 0);
  EXPECT_EQ(at(24.9, 0), 0);   // 5.1 m
  EXPECT_EQ(at(25.1, 0), 1);   // 4.9 m
  EXPECT_EQ(at(30, 21.9), 1);  // 8.1 m from the second: its radius is 8
  EXPECT_EQ(at(30, 22.1), 2);
  EXPECT_EQ(m.progress().phase, MissionPhase::kUnderway);
  // Progress along the route from the start fix (0, 0): 30 + 30 + sqrt(30^2 + 30^2).
  const double total = 60 + std::hypot(30, 30);
  EXPECT_NEAR(m.progress().distance_left_m, std::hypot(30, 37.9), 1e-3);
  EXPECT_NEAR(m.progress().progress, 1 - std::hypot(30, 37.9) / total, 1e-5);
}

TEST(MissionRunnerTest, GoalIsInTheRobotFrameClippedAt30m) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionWaypoint wp = w.Wp(100, 0);
  MissionRunner m("m", {wp}, {}, &policy);
  NavSensors s;
  s.gps = w.At(0, 0);
  s.gps_t_s = 0;
  s.heading_rad = kPi / 2;  // facing north: the waypoint (east) is on the right
  m.Step(s, w.frames);
  ASSERT_EQ(policy.inputs.size(), 1u);
  EXPECT_NEAR(policy.inputs[0].goal_x_m, 0, 1e-3);
  EXPECT_NEAR(policy.inputs[0].goal_y_m, -30, 1e-3);
  EXPECT_NEAR(policy.inputs[0].goal_heading_rad, -kPi / 2, 1e-4);  // bearing east - heading
  // A near goal is not clipped; a waypoint heading becomes the goal heading.
  FakePolicy p2;
  wp = w.Wp(10, 10);
  wp.heading_rad = kPi;  // arrive facing west
  MissionRunner m2("m2", {wp}, {}, &p2);
  s.heading_rad = 0;
  m2.Step(s, w.frames);
  ASSERT_EQ(p2.inputs.size(), 1u);
  EXPECT_NEAR(p2.inputs[0].goal_x_m, 10, 1e-3);
  EXPECT_NEAR(p2.inputs[0].goal_y_m, 10, 1e-3);
  EXPECT_NEAR(std::abs(p2.inputs[0].goal_heading_rad), kPi, 1e-9);
}

TEST(MissionRunnerTest, PolicyRunsAt3HzWithTheGoalRecomputedEachRun) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionRunner m("m", {w.Wp(25, 0)}, {}, &policy);
  NavSensors s;
  std::vector<double> run_t;
  DriveCommand last;
  for (int i = 0; i < 30; ++i) {  // 3 s; a fresh fix each tick, moving (0.5, 0.2) m per tick
    s.now_s = i * kTickS;
    s.gps = w.At(0.5 * i, 0.2 * i);
    s.gps_t_s = s.now_s;
    w.frames.Add(s.now_s, nav::Frame96Pixels{});
    const std::size_t before = policy.inputs.size();
    const DriveCommand c = m.Step(s, w.frames);
    if (policy.inputs.size() > before) {
      run_t.push_back(s.now_s);
      // The goal of this run is from this tick's fix.
      EXPECT_NEAR(policy.inputs.back().goal_x_m, 25 - 0.5 * i, 1e-3) << "t " << s.now_s;
      EXPECT_NEAR(policy.inputs.back().goal_y_m, -0.2 * i, 1e-3) << "t " << s.now_s;
    } else {
      // Between runs the last prediction is reused.
      EXPECT_EQ(c.linear, last.linear);
      EXPECT_EQ(c.angular, last.angular);
    }
    last = c;
  }
  ASSERT_FALSE(run_t.empty());
  EXPECT_EQ(run_t.front(), 0.0);  // at once
  EXPECT_EQ(run_t.size(), 9u);    // 3 s at 3 Hz
  for (std::size_t k = 1; k < run_t.size(); ++k) {
    EXPECT_GE(run_t[k] - run_t[k - 1], 0.3 - 1e-9);
    EXPECT_LE(run_t[k] - run_t[k - 1], 0.4 + 1e-9);
  }
  EXPECT_EQ(m.progress().policy_runs, 9);
}

// The per-frame cache's hooks: a new mission resets the policy; every driving tick hands it the
// newest frame (so that a step 0.4 s after the last finds its frames encoded), holds do not, and
// a policy that fails there fails the mission like a failed Predict.
TEST(MissionRunnerTest, ResetsThePolicyAndPrefetchesTheNewestFrameEachTick) {
  World w;
  FakePolicy policy;
  const auto frame = [](int i) {
    nav::Frame96Pixels f{};
    f[0] = static_cast<std::uint8_t>(i);
    return f;
  };
  for (int i = -20; i < 0; ++i) w.frames.Add(i * kTickS, frame(i + 20));
  MissionRunner m("m", {w.Wp(25, 0)}, {}, &policy);
  EXPECT_EQ(policy.resets, 1);
  NavSensors s;
  s.gps = w.At(0, 0);
  for (int i = 0; i < 10; ++i) {
    s.now_s = i * kTickS;
    s.gps_t_s = s.now_s;
    w.frames.Add(s.now_s, frame(20 + i));
    m.Step(s, w.frames);
  }
  ASSERT_EQ(policy.prefetched.size(), 10u);
  for (int i = 0; i < 10; ++i) EXPECT_EQ(policy.prefetched[i], 20 + i) << "tick " << i;
  // The camera stalls: the newest frame is handed on until the runner holds, then nothing.
  int i = 10;
  for (; i < 30 && !m.progress().holding; ++i) {
    s.now_s = i * kTickS;
    s.gps_t_s = s.now_s;
    m.Step(s, w.frames);
  }
  ASSERT_TRUE(m.progress().holding);
  const std::size_t at_hold = policy.prefetched.size();
  for (std::size_t k = 10; k < at_hold; ++k) EXPECT_EQ(policy.prefetched[k], 29);
  for (int k = 0; k < 3; ++k, ++i) {
    s.now_s = i * kTickS;
    s.gps_t_s = s.now_s;
    m.Step(s, w.frames);
  }
  EXPECT_EQ(policy.prefetched.size(), at_hold);
  MissionRunner next("n", {w.Wp(25, 0)}, {}, &policy);
  EXPECT_EQ(policy.resets, 2);
  policy.prefetch_throw_message = "encoder broke";
  s.now_s = (i + 30) * kTickS;  // the camera is back, with a full context
  s.gps_t_s = s.now_s;
  for (int k = 20; k >= 0; --k) w.frames.Add(s.now_s - k * kTickS, frame(k));
  next.Step(s, w.frames);
  EXPECT_EQ(next.progress().phase, MissionPhase::kFailed);
  EXPECT_NE(next.progress().message.find("encoder broke"), std::string::npos);
  EXPECT_TRUE(next.model_failed());
}

TEST(MissionRunnerTest, GpsFallbackReachesTheGoal) {
  World w(/*gps_noise_m=*/0.5, 3);
  MissionRunner m("m", {w.Wp(-15, 10), w.Wp(-15, 40)}, {}, nullptr);
  EXPECT_EQ(m.progress().policy, "gps-fallback");
  w.frames_frozen = true;  // the fallback needs no camera
  std::vector<DriveCommand> cmds;
  while (!m.finished() && w.t() < 600) {
    cmds.push_back(m.Step(w.Sense(), w.frames));
    w.Apply(cmds.back());
  }
  ASSERT_EQ(m.progress().phase, MissionPhase::kCompleted) << m.progress().message;
  EXPECT_LT(std::hypot(w.truth.x_m + 15, w.truth.y_m - 40), 7.0);
  EXPECT_EQ(m.progress().policy_runs, 0);
  // The first waypoint is behind-left of a robot facing east: it turned in place, left.
  EXPECT_EQ(cmds.at(0).linear, 0.0);
  EXPECT_GT(cmds.at(0).angular, 0.0);
  EXPECT_TRUE(cmds.back().stop());
}

TEST(MissionRunnerTest, GpsFallbackPursuesALookaheadPoint) {
  World w;
  MissionOptions opt;
  opt.controller.max_command = 1;  // see the pursuit command unscaled
  MissionRunner m("m", {w.Wp(20, 3)}, opt, nullptr);
  NavSensors s;
  s.gps = w.At(0, 0);
  s.gps_t_s = 0;
  const DriveCommand c = m.Step(s, w.frames);
  // Lookahead 3 m along (20, 3): y_L = 3 * 3 / |(20, 3)|; w = v * 2 y_L / L^2.
  const double yl = 3 * 3 / std::hypot(20, 3);
  EXPECT_NEAR(c.linear, 0.3, 1e-9);
  EXPECT_NEAR(c.angular, 0.3 * 2 * yl / 9, 1e-4);
}

// Drives toward a far waypoint for `ticks` ticks; returns the last command.
DriveCommand Drive(World& w, MissionRunner& m, int ticks) {
  DriveCommand c;
  for (int i = 0; i < ticks; ++i) {
    c = m.Step(w.Sense(), w.frames);
    w.Apply(c);
  }
  return c;
}

TEST(MissionRunnerTest, GpsStaleHoldsOnTheTickAndResumes) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionRunner m("m", {w.Wp(200, 0)}, {}, &policy);
  EXPECT_FALSE(Drive(w, m, 51).stop());  // t = 5.1 next; last fix at 5.0
  w.FreezeGps(true);
  ASSERT_NEAR(w.gps_t(), 5.0, 1e-9);
  // gps_stale_s = 3: fresh up to 8.0, stale from 8.1 (the first tick past the threshold).
  while (w.t() - w.gps_t() <= 3.0) EXPECT_FALSE(Drive(w, m, 1).stop()) << w.t();
  EXPECT_FALSE(m.progress().holding);
  EXPECT_NEAR(w.t(), 8.1, 1e-9);
  EXPECT_TRUE(Drive(w, m, 1).stop());  // t = 8.1: age 3.1
  EXPECT_TRUE(m.progress().holding);
  EXPECT_EQ(m.progress().message, "holding: GPS stale 3.1 s");
  EXPECT_EQ(m.progress().holds, 1);
  EXPECT_EQ(m.progress().phase, MissionPhase::kUnderway);
  EXPECT_TRUE(Drive(w, m, 20).stop());
  EXPECT_EQ(m.progress().holds, 1);  // one hold, however long
  w.FreezeGps(false);
  const int runs = m.progress().policy_runs;
  EXPECT_FALSE(Drive(w, m, 1).stop());  // fresh fix: resumes on that tick
  EXPECT_FALSE(m.progress().holding);
  EXPECT_EQ(m.progress().policy_runs, runs + 1);  // with a new prediction
}

TEST(MissionRunnerTest, NoFixCameraAndSdkErrorsHoldAndCount) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionRunner m("m", {w.Wp(200, 0)}, {}, &policy);
  Drive(w, m, 20);
  // No fix (the SDK's sentinel).
  NavSensors s = w.Sense();
  s.gps = geo::LatLon{1000, 1000, 0};
  EXPECT_TRUE(m.Step(s, w.frames).stop());
  EXPECT_EQ(m.progress().message, "holding: no GPS fix");
  EXPECT_EQ(m.progress().holds, 1);
  w.Apply({});
  EXPECT_FALSE(Drive(w, m, 1).stop());
  // SDK error.
  s = w.Sense();
  s.sdk_error = "POST /control: timeout";
  EXPECT_TRUE(m.Step(s, w.frames).stop());
  EXPECT_EQ(m.progress().message, "holding: SDK error: POST /control: timeout");
  EXPECT_EQ(m.progress().holds, 2);
  w.Apply({});
  EXPECT_FALSE(Drive(w, m, 1).stop());
  // Camera: the newest frame older than 1 s.
  w.frames_frozen = true;
  const double last_frame = w.t() - kTickS;
  while (w.t() - last_frame <= 1.0) EXPECT_FALSE(Drive(w, m, 1).stop()) << w.t();
  EXPECT_TRUE(Drive(w, m, 1).stop());
  EXPECT_EQ(m.progress().message.rfind("holding: camera stale", 0), 0u) << m.progress().message;
  EXPECT_EQ(m.progress().holds, 3);
  w.frames_frozen = false;
  PreRoll(w);  // (older frames are ignored; the history refills from now)
  Drive(w, m, 1);
  EXPECT_TRUE(m.progress().holding);  // one fresh frame: the context is not there yet
  EXPECT_NE(m.progress().message.find("context"), std::string::npos);
  EXPECT_EQ(m.progress().holds, 3);  // the same hold goes on
  Drive(w, m, 16);
  EXPECT_FALSE(m.progress().holding);
  EXPECT_EQ(m.progress().phase, MissionPhase::kUnderway);
}

TEST(MissionRunnerTest, HoldLongerThanMaxHoldFails) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionOptions opt;
  opt.max_hold_s = 5;
  MissionRunner m("m", {w.Wp(200, 0)}, opt, &policy);
  Drive(w, m, 10);
  w.FreezeGps(true);
  while (!m.finished() && w.t() < 60) Drive(w, m, 1);
  ASSERT_EQ(m.progress().phase, MissionPhase::kFailed);
  EXPECT_NE(m.progress().message.find("hold timeout"), std::string::npos) << m.progress().message;
  EXPECT_NE(m.progress().message.find("GPS stale"), std::string::npos);
  // Hold from t = 3.1 (the fix at 0 past 3 s); failed on the first tick past 5 s more.
  EXPECT_NEAR(m.progress().finished_s, 3.1 + 5.05, 0.06);
  EXPECT_FALSE(m.model_failed());
}

// A pause (the caller stops stepping) does not count toward max_hold_s: Resume shifts the hold's
// start by the time paused.
TEST(MissionRunnerTest, PauseDuringAHoldFreezesTheHoldTimer) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionOptions opt;
  opt.max_hold_s = 5;
  MissionRunner m("m", {w.Wp(200, 0)}, opt, &policy);
  Drive(w, m, 10);
  const auto hold_ticks = [&](int n) {
    for (int i = 0; i < n && !m.finished(); ++i) {
      NavSensors s = w.Sense();
      s.sdk_error = "GET /data: timeout";
      EXPECT_TRUE(m.Step(s, w.frames).stop());
      w.Apply({});
    }
  };
  hold_ticks(20);  // 2 s held
  ASSERT_TRUE(m.progress().holding);
  m.Pause(w.t());
  EXPECT_TRUE(m.paused());
  for (int i = 0; i < 100; ++i) w.Apply({});  // 10 s paused, twice max_hold_s
  m.Resume(w.t());
  EXPECT_FALSE(m.paused());
  hold_ticks(20);  // 4 s held in all
  EXPECT_EQ(m.progress().phase, MissionPhase::kUnderway) << m.progress().message;
  EXPECT_TRUE(m.progress().holding);
  EXPECT_EQ(m.progress().holds, 1);
  hold_ticks(20);  // past 5 s held: the timer still runs outside the pause
  EXPECT_EQ(m.progress().phase, MissionPhase::kFailed);
  EXPECT_NE(m.progress().message.find("hold timeout"), std::string::npos) << m.progress().message;
  EXPECT_THROW(m.Pause(NAN), std::invalid_argument);
}

// Without Resume shifting the timer, the same sequence fails at once after the pause.
TEST(MissionRunnerTest, HoldTimerCountsWhenNotPaused) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionOptions opt;
  opt.max_hold_s = 5;
  MissionRunner m("m", {w.Wp(200, 0)}, opt, &policy);
  Drive(w, m, 10);
  NavSensors s = w.Sense();
  s.sdk_error = "x";
  m.Step(s, w.frames);
  for (int i = 0; i < 100; ++i) w.Apply({});
  m.Resume(w.t());  // not paused: a no-op
  s = w.Sense();
  s.sdk_error = "x";
  m.Step(s, w.frames);
  EXPECT_EQ(m.progress().phase, MissionPhase::kFailed);
}

TEST(MissionRunnerTest, GeofenceBreachFails) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionOptions opt;
  for (auto [e, n] : {std::pair{-20.0, -20.0}, {20.0, -20.0}, {20.0, 20.0}, {-20.0, 20.0}}) {
    opt.geofence.polygon.push_back(w.At(e, n));
  }
  MissionRunner m("m", {w.Wp(100, 0)}, opt, &policy);
  while (!m.finished() && w.t() < 300) Drive(w, m, 1);
  ASSERT_EQ(m.progress().phase, MissionPhase::kFailed);
  EXPECT_EQ(m.progress().message, "geofence breach");
  EXPECT_GT(w.truth.x_m, 19.0);
  EXPECT_LT(w.truth.x_m, 22.0);  // failed at once (1 Hz GPS, 0.3 m/s)
}

TEST(MissionRunnerTest, EstopCancelsAndAbortCancels) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionRunner m("m", {w.Wp(100, 0)}, {}, &policy);
  EXPECT_FALSE(Drive(w, m, 5).stop());
  NavSensors s = w.Sense();
  s.estop = true;
  EXPECT_TRUE(m.Step(s, w.frames).stop());
  EXPECT_EQ(m.progress().phase, MissionPhase::kCanceled);
  EXPECT_EQ(m.progress().message, "e-stop");
  EXPECT_TRUE(m.finished());
  s.estop = false;
  EXPECT_TRUE(m.Step(s, w.frames).stop());  // stays canceled

  World w2;
  PreRoll(w2);
  MissionRunner a("a", {w2.Wp(100, 0)}, {}, &policy);
  EXPECT_FALSE(Drive(w2, a, 5).stop());
  a.Abort("operator canceled");
  EXPECT_EQ(a.progress().phase, MissionPhase::kCanceled);
  EXPECT_EQ(a.progress().message, "operator canceled");
  EXPECT_TRUE(Drive(w2, a, 1).stop());
  a.Abort("again");  // no effect once finished
  EXPECT_EQ(a.progress().message, "operator canceled");
}

TEST(MissionRunnerTest, FailingModelFailsTheMission) {
  World w;
  PreRoll(w);
  FakePolicy throws;
  throws.throw_message = "non-finite output";
  MissionRunner m("m", {w.Wp(100, 0)}, {}, &throws);
  EXPECT_TRUE(Drive(w, m, 1).stop());
  EXPECT_EQ(m.progress().phase, MissionPhase::kFailed);
  EXPECT_EQ(m.progress().message, "model failed: non-finite output");
  EXPECT_TRUE(m.model_failed());

  FakePolicy nan;
  nan.fixed.assign(8, {1, std::nan(""), 0});
  MissionRunner m2("m2", {w.Wp(100, 0)}, {}, &nan);
  EXPECT_TRUE(m2.Step(w.Sense(), w.frames).stop());
  EXPECT_EQ(m2.progress().phase, MissionPhase::kFailed);
  EXPECT_TRUE(m2.model_failed());

  FakePolicy few;
  few.fixed.assign(2, {1, 0, 0});  // the controller needs index 2
  MissionRunner m3("m3", {w.Wp(100, 0)}, {}, &few);
  m3.Step(w.Sense(), w.frames);
  EXPECT_EQ(m3.progress().phase, MissionPhase::kFailed);
  EXPECT_TRUE(m3.model_failed());
}

TEST(MissionRunnerTest, QueuedUntilAFreshFix) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionRunner m("m", {w.Wp(100, 0)}, {}, &policy);
  NavSensors s;
  s.now_s = 10;
  EXPECT_TRUE(m.Step(s, w.frames).stop());
  EXPECT_EQ(m.progress().phase, MissionPhase::kQueued);
  s.gps = w.At(0, 0);
  s.gps_t_s = 5;  // 5 s old
  EXPECT_TRUE(m.Step(s, w.frames).stop());
  EXPECT_EQ(m.progress().phase, MissionPhase::kQueued);
  EXPECT_EQ(m.progress().holds, 0);
  EXPECT_TRUE(policy.inputs.empty());
  s.gps_t_s = 10;
  for (int i = 0; i <= 16; ++i) w.frames.Add(8.4 + i * 0.1, nav::Frame96Pixels{});
  m.Step(s, w.frames);
  EXPECT_EQ(m.progress().phase, MissionPhase::kUnderway);
  EXPECT_EQ(m.progress().started_s, 10);
}

TEST(MissionRunnerTest, RejectsBadMissions) {
  World w;
  EXPECT_THROW(MissionRunner("m", {}, {}, nullptr), std::invalid_argument);
  EXPECT_THROW(MissionRunner("m", {{1000, 1000, std::nullopt, 0}}, {}, nullptr),
               std::invalid_argument);
  MissionWaypoint bad = w.Wp(1, 1);
  bad.radius_m = -1;
  EXPECT_THROW(MissionRunner("m", {bad}, {}, nullptr), std::invalid_argument);
  MissionOptions opt;
  opt.policy_hz = 0;
  EXPECT_THROW(MissionRunner("m", {w.Wp(1, 1)}, opt, nullptr), std::invalid_argument);
  opt = {};
  opt.geofence.polygon = {w.At(0, 0), w.At(1, 0)};
  EXPECT_THROW(MissionRunner("m", {w.Wp(1, 1)}, opt, nullptr), std::invalid_argument);
  opt = {};
  opt.controller.waypoint_index = 9;
  EXPECT_THROW(MissionRunner("m", {w.Wp(1, 1)}, opt, nullptr), std::invalid_argument);
}

// Against an obstacle (GPS noise 2 m around a rover that does not move) the mission fails
// "stuck" once 30 s of commanded driving gained less than 1 m, and stops; a rover that drives
// on through the same noise is never called stuck.
TEST(MissionRunnerTest, StuckAgainstAnObstacleFailsWithinTheWindowAndStops) {
  World w(/*gps_noise_m=*/2.0, 5);
  PreRoll(w);
  FakePolicy policy;
  MissionRunner m("m", {w.Wp(200, 0)}, {}, &policy);
  Drive(w, m, 50);  // 5 s of driving: 1.5 m on
  w.blocked = true;
  DriveCommand last;
  while (!m.finished() && w.t() < 120) last = Drive(w, m, 1);
  ASSERT_EQ(m.progress().phase, MissionPhase::kFailed);
  EXPECT_NE(m.progress().message.find("stuck: "), std::string::npos) << m.progress().message;
  EXPECT_NE(m.progress().message.find("in the last 30.0 s"), std::string::npos);
  // Blocked at 5 s after 1.5 m: the first full window (30 s of driving) may already show
  // less than 1 m (noise), the one ending at 35 s shows none.
  EXPECT_GE(m.progress().finished_s, 30);
  EXPECT_LT(m.progress().finished_s, 41) << m.progress().message;
  EXPECT_TRUE(last.stop()) << "the tick that calls it stuck sends 0/0";
  EXPECT_TRUE(Drive(w, m, 1).stop());

  World free(/*gps_noise_m=*/2.0, 5);
  PreRoll(free);
  MissionRunner moving("m", {free.Wp(200, 0)}, {}, &policy);
  Drive(free, moving, 1200);  // 120 s at 0.3 m/s
  EXPECT_EQ(moving.progress().phase, MissionPhase::kUnderway) << moving.progress().message;
}

// Safety holds and operator pauses are not driving: a blocked rover holding on a stale GPS for
// 50 s, then paused for 100 s, is not stuck; the window fills only with driving ticks.
TEST(MissionRunnerTest, HoldsAndPausesDoNotCountAsStuck) {
  World w(/*gps_noise_m=*/0.5, 7);
  PreRoll(w);
  FakePolicy policy;
  MissionOptions opt;
  opt.deadline_s = 1000;
  MissionRunner m("m", {w.Wp(200, 0)}, opt, &policy);
  Drive(w, m, 10);
  w.blocked = true;
  Drive(w, m, 100);  // 10 s of driving against the obstacle
  w.FreezeGps(true);
  Drive(w, m, 500);  // holding ("GPS stale") for most of 50 s
  EXPECT_TRUE(m.progress().holding);
  EXPECT_EQ(m.progress().phase, MissionPhase::kUnderway);
  w.FreezeGps(false);
  m.Pause(w.t());
  for (int i = 0; i < 1000; ++i) w.Apply({});
  m.Resume(w.t());
  Drive(w, m, 150);  // 15 s more of driving: 25 s in all
  EXPECT_EQ(m.progress().phase, MissionPhase::kUnderway) << m.progress().message;
  while (!m.finished() && w.t() < 400) Drive(w, m, 1);
  ASSERT_EQ(m.progress().phase, MissionPhase::kFailed);
  EXPECT_NE(m.progress().message.find("stuck"), std::string::npos) << m.progress().message;
}

// Every mission has a deadline: its own (deadline_s), or 3x the route at the nominal speed
// (at least 60 s); reached, the mission fails and stops. Pauses move it on; holds do not.
TEST(MissionRunnerTest, TheDeadlineFailsTheMissionAndStops) {
  World w;
  PreRoll(w);
  FakePolicy policy;
  MissionOptions opt;
  opt.deadline_s = 20;
  MissionRunner m("m", {w.Wp(200, 0)}, opt, &policy);
  EXPECT_EQ(m.elapsed_s(w.t()), 0) << "not started";
  Drive(w, m, 50);
  EXPECT_DOUBLE_EQ(m.progress().deadline_s, 20);
  m.Pause(w.t());
  const double before_pause_s = m.elapsed_s(w.t());
  EXPECT_NEAR(before_pause_s, 5, 0.11);
  for (int i = 0; i < 100; ++i) w.Apply({});  // 10 s paused
  EXPECT_DOUBLE_EQ(m.elapsed_s(w.t()), before_pause_s) << "a pause stops the mission's time";
  m.Resume(w.t());
  EXPECT_NEAR(m.elapsed_s(w.t()), before_pause_s, 1e-9);
  DriveCommand last;
  while (!m.finished() && w.t() < 100) last = Drive(w, m, 1);
  ASSERT_EQ(m.progress().phase, MissionPhase::kFailed);
  EXPECT_EQ(m.progress().message, "deadline passed: 20.0 s (the mission's own)");
  EXPECT_NEAR(m.progress().finished_s, 30, 0.11) << "20 s after the start, plus 10 s paused";
  EXPECT_NEAR(m.elapsed_s(w.t() + 5), 20, 1e-9) << "frozen at the end, pauses excluded";
  EXPECT_TRUE(last.stop());

  // The default: 3 x 200 m at 0.24 m/s = 2500 s; a short route gets the 60 s floor.
  World w2;
  PreRoll(w2);
  MissionRunner long_route("m", {w2.Wp(200, 0)}, {}, &policy);
  Drive(w2, long_route, 1);
  EXPECT_NEAR(long_route.progress().deadline_s, 3 * 200 / 0.24, 1);
  World w3;
  PreRoll(w3);
  MissionRunner short_route("m", {w3.Wp(3, 0)}, {}, &policy);
  Drive(w3, short_route, 1);
  EXPECT_DOUBLE_EQ(short_route.progress().deadline_s, 60);
  MissionOptions bad;
  bad.stuck_window_s = -1;
  EXPECT_THROW(MissionRunner("m", {w3.Wp(3, 0)}, bad, &policy), std::invalid_argument);
  bad = {};
  bad.nominal_speed_mps = 0;
  EXPECT_THROW(MissionRunner("m", {w3.Wp(3, 0)}, bad, &policy), std::invalid_argument);
}

}  // namespace
}  // namespace erz::mission::mission_runner_test
