// Tests of the scoring pieces on synthetic data: path progress (coverage), the stuck rule, the
// telemetry-only sensors, per-policy aggregates, result files.
#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>

#include "common/geodesy.h"
#include "eval/closed_loop.h"
#include "eval/eval.h"

namespace erz::eval {
namespace {

using V = Eigen::Vector2d;

TEST(PathProgressTest, ProjectsAlongTheStraightPath) {
  PathProgress p({V(0, 0), V(10, 0), V(20, 0)}, /*corridor_m=*/3, /*window_m=*/10);
  EXPECT_DOUBLE_EQ(p.length_m(), 20);
  EXPECT_NEAR(p.Update(V(2, 1)), 2, 1e-12);
  EXPECT_NEAR(p.Update(V(7.5, -2)), 7.5, 1e-12);
  // Going back never lowers the best progress.
  EXPECT_NEAR(p.Update(V(3, 0)), 7.5, 1e-12);
  // Outside the corridor: not counted.
  EXPECT_NEAR(p.Update(V(12, 5)), 7.5, 1e-12);
  EXPECT_NEAR(p.Update(V(12, 2.5)), 12, 1e-12);
  // Beyond the end: the length.
  EXPECT_NEAR(p.Update(V(21, 0)), 20, 1e-12);
  EXPECT_THROW(PathProgress({V(0, 0)}), std::invalid_argument);
  EXPECT_THROW(PathProgress({V(0, 0), V(1, 0)}, 0), std::invalid_argument);
}

TEST(PathProgressTest, AHairpinIsFollowedInOrder) {
  // East 20 m, north 4 m, back west 20 m: the last leg passes 4 m beside the first.
  PathProgress p({V(0, 0), V(20, 0), V(20, 4), V(0, 4)}, 5, 10);
  // Near the start, nearer the last leg than the first: the first counts (the last leg is
  // 42 m ahead, more than the window plus the travel).
  EXPECT_NEAR(p.Update(V(2, 2.5)), 2, 1e-12);
  for (double x = 2; x <= 19; x += 1) p.Update(V(x, 0.2));
  EXPECT_NEAR(p.best_m(), 19, 1e-9);
  p.Update(V(20, 2));
  EXPECT_NEAR(p.best_m(), 22, 1e-9);
  for (double x = 19; x >= 5; x -= 1) p.Update(V(x, 3.8));
  EXPECT_NEAR(p.best_m(), 39, 1e-9);
}

TEST(PathProgressTest, ProgressNeverRunsAheadOfTheTravel) {
  // A loop: east 30, north 10, west 30, north 10. Driving 10 m straight north from the start
  // reaches the place the path comes to after 70 m: not progress along the path.
  const std::vector<V> loop = {V(0, 0), V(30, 0), V(30, 10), V(0, 10), V(0, 20)};
  PathProgress p(loop, 3, 10);
  p.Update(V(0, 0));
  for (double y = 1; y <= 10; y += 1) p.Update(V(0.5, y));
  EXPECT_LT(p.best_m(), 31);  // window + 2 x travel at most, not 70
  // A shortcut that leaves the corridor and rejoins the path further on is credited when
  // the rover gets there: an L-shaped path cut along its diagonal.
  PathProgress l({V(0, 0), V(40, 0), V(40, 40)}, 15, 10);
  for (double t = 0; t <= 36; t += 1) l.Update(V(t, t));
  EXPECT_NEAR(l.best_m(), 40 + 36, 1e-9);
  // A far jump in one update counts as far as the rover could have got.
  PathProgress s({V(0, 0), V(100, 0)}, 3, 10);
  s.Update(V(0, 0));
  EXPECT_NEAR(s.Update(V(50, 0)), 50, 1e-12);  // it did travel 50 m
  PathProgress u({V(0, 0), V(30, 0), V(30, 3), V(0, 3)}, 2, 5);
  u.Update(V(1, 0));
  EXPECT_NEAR(u.Update(V(1, 2.5)), 1, 1e-12);  // 2.5 m moved: the leg 58 m on is too far
  PathProgress t({V(0, 0), V(100, 0)}, 3, 10);
  t.Update(V(0, 0));
  EXPECT_NEAR(t.Update(V(5, 0.5)), 5, 1e-12);
}

TEST(TelemetrySensorsTest, GpsSentinelFixTimesAndCompass) {
  TelemetrySensors s;
  sim::Telemetry t;
  t.timestamp_s = 1000.0;
  t.latitude = 37.87;
  t.longitude = -122.25;
  t.orientation_deg = 90;  // east
  mission::NavSensors n = s.Update(t);
  ASSERT_TRUE(n.gps);
  EXPECT_DOUBLE_EQ(n.gps->lat_deg, 37.87);
  EXPECT_DOUBLE_EQ(n.gps_t_s, 1000.0);
  EXPECT_DOUBLE_EQ(n.now_s, 1000.0);
  EXPECT_NEAR(n.heading_rad, 0.0, 1e-12);
  // The same fix later: its time stays when it was first reported.
  t.timestamp_s = 1000.5;
  t.orientation_deg = 0;  // north
  n = s.Update(t);
  EXPECT_DOUBLE_EQ(n.gps_t_s, 1000.0);
  EXPECT_DOUBLE_EQ(n.now_s, 1000.5);
  EXPECT_NEAR(n.heading_rad, geo::CompassDegToEnuRad(0), 1e-12);
  // A new fix.
  t.timestamp_s = 1001.0;
  t.latitude = 37.87001;
  n = s.Update(t);
  EXPECT_DOUBLE_EQ(n.gps_t_s, 1001.0);
  // No fix (the FrodoBots sentinel): no position; the last fix time is kept, so it ages.
  t.timestamp_s = 1002.0;
  t.latitude = t.longitude = 1000;
  n = s.Update(t);
  EXPECT_FALSE(n.gps);
  EXPECT_DOUBLE_EQ(n.gps_t_s, 1001.0);
  EXPECT_TRUE(n.sdk_error.empty());
  EXPECT_FALSE(n.estop);
}

TrialResult Result(const std::string& policy, Outcome o, double coverage, double time_s,
                   int holds = 0) {
  TrialResult r;
  r.trial_id = "w1-goal-0";
  r.policy = policy;
  r.outcome = o;
  r.coverage = coverage;
  r.time_s = time_s;
  r.holds = holds;
  return r;
}

TEST(SummarizeTest, GoalSuccessCoverageAndCounts) {
  const std::vector<TrialResult> results = {
      Result("a", Outcome::kReached, 1.0, 100, 1), Result("a", Outcome::kReached, 1.0, 50),
      Result("a", Outcome::kCollision, 0.5, 20),   Result("a", Outcome::kStuck, 0.25, 40, 2),
      Result("a", Outcome::kMissed, 0.9, 80),      Result("a", Outcome::kTimeout, 0.6, 300),
      Result("a", Outcome::kGeofence, 0.1, 10),    Result("b", Outcome::kReached, 1.0, 10)};
  const PolicySummary s = Summarize("a", "m-1", results);
  EXPECT_EQ(s.trials, 7);
  EXPECT_EQ(s.reached, 2);
  EXPECT_NEAR(s.goal_success, 2.0 / 7, 1e-12);
  EXPECT_NEAR(s.coverage, (1 + 1 + 0.5 + 0.25 + 0.9 + 0.6 + 0.1) / 7, 1e-12);
  EXPECT_EQ(s.collisions, 1);
  EXPECT_EQ(s.stuck, 1);
  EXPECT_EQ(s.missed, 1);
  EXPECT_EQ(s.timeouts, 1);
  EXPECT_EQ(s.geofence, 1);
  EXPECT_EQ(s.interventions, 4);  // collision, stuck, timeout, geofence; not missed
  EXPECT_EQ(s.safety_holds, 3);
  ASSERT_TRUE(s.mean_time_to_goal_s);
  EXPECT_NEAR(*s.mean_time_to_goal_s, 75, 1e-12);
  const nlohmann::json j = s.ToJson();
  EXPECT_EQ(j["model"], "m-1");
  EXPECT_NEAR(j["goal_success"].get<double>(), 2.0 / 7, 1e-12);

  const PolicySummary none = Summarize("c", "", results);
  EXPECT_EQ(none.trials, 0);
  EXPECT_FALSE(none.mean_time_to_goal_s);
  EXPECT_TRUE(none.ToJson()["mean_time_to_goal_s"].is_null());
}

TEST(TrialResultTest, JsonRoundTrip) {
  TrialResult r = Result("mbra", Outcome::kStuck, 0.4, 61.5, 2);
  r.model_id = "logonav-small-abc";
  r.detail = "no progress";
  r.path_length_m = 42;
  r.progress_m = 16.8;
  r.goal_distance_m = 25.5;
  r.gps_error_m = 3.25;
  r.frame_width_px = 160;
  r.frame_height_px = 120;
  r.trajectory = {{0, 1, 2}, {0.5, 1.25, 2.5}};
  const TrialResult back = TrialResult::FromJson(nlohmann::json::parse(r.ToJson().dump()));
  EXPECT_EQ(back.ToJson(), r.ToJson());
  EXPECT_EQ(back.trajectory.size(), 2u);
  EXPECT_TRUE(back.intervention());
  EXPECT_FALSE(r.ToJson(false).contains("trajectory"));
  EXPECT_THROW(OutcomeFromName("flew away"), std::invalid_argument);
  nlohmann::json bad = r.ToJson();
  bad["outcome"] = "flew away";
  EXPECT_THROW(TrialResult::FromJson(bad), std::invalid_argument);
  EXPECT_ANY_THROW(TrialResult::FromJson(nlohmann::json::array()));
}

}  // namespace
}  // namespace erz::eval
