// Tests of trial generation (eval/trials.h).
#include "eval/trials.h"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>

#include "test_worlds.h"

namespace erz::eval {
namespace {

using testing::SmallWorld;

TrialOptions SmallOptions() {
  TrialOptions o;
  o.goals_per_world = 4;
  o.routes_per_world = 1;
  o.goal_min_m = 15;
  o.goal_max_m = 40;
  o.route_length_m = 120;
  o.subgoal_spacing_m = 40;
  return o;
}

// Distance from p to the nearest path edge's centre line.
double DistanceToNetwork(const sim::World& w, const Eigen::Vector2d& p) {
  double best = 1e9;
  for (const sim::PathEdge& e : w.edges()) {
    const Eigen::Vector2d a = w.nodes()[e.a].p, d = w.nodes()[e.b].p - a;
    const double u = std::clamp((p - a).dot(d) / std::max(d.squaredNorm(), 1e-12), 0.0, 1.0);
    best = std::min(best, (a + u * d - p).norm());
  }
  return best;
}

TEST(TrialsTest, DeterministicAndStable) {
  const TrialOptions o = SmallOptions();
  const std::vector<Trial> a = MakeTrials(SmallWorld(), o);
  const std::vector<Trial> b = MakeTrials(SmallWorld(), o);
  ASSERT_EQ(a.size(), 5u);
  ASSERT_EQ(b.size(), a.size());
  for (std::size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].id, b[i].id);
    EXPECT_EQ(a[i].ToJson(), b[i].ToJson());
    ASSERT_EQ(a[i].path.size(), b[i].path.size());
    for (std::size_t k = 0; k < a[i].path.size(); ++k) EXPECT_EQ(a[i].path[k], b[i].path[k]);
  }
  EXPECT_EQ(a[0].id, "w7-goal-0");
  EXPECT_EQ(a[4].id, "w7-route-0");
  // More trials leave the earlier ones as they were.
  TrialOptions more = o;
  more.goals_per_world = 6;
  const std::vector<Trial> c = MakeTrials(SmallWorld(), more);
  ASSERT_EQ(c.size(), 7u);
  for (int i = 0; i < 4; ++i) EXPECT_EQ(c[i].ToJson(), a[i].ToJson());
  EXPECT_EQ(c[6].ToJson(), a[4].ToJson());
  // Trials differ from each other and across worlds.
  EXPECT_NE(a[0].ToJson()["start"], a[1].ToJson()["start"]);
  EXPECT_NE(a[0].sensor_seed, a[1].sensor_seed);
  const std::vector<Trial> other = MakeTrials(SmallWorld(8), o);
  EXPECT_NE(other[0].ToJson()["start"], a[0].ToJson()["start"]);
}

TEST(TrialsTest, GoalTrialsWithinBoundsOnPaths) {
  const sim::World& w = SmallWorld();
  TrialOptions o = SmallOptions();
  o.goals_per_world = 12;
  o.routes_per_world = 0;
  for (const Trial& t : MakeTrials(w, o)) {
    SCOPED_TRACE(t.id);
    EXPECT_EQ(t.kind, TrialKind::kGoal);
    EXPECT_GE(t.path_length_m, o.goal_min_m);
    EXPECT_LE(t.path_length_m, o.goal_max_m);
    EXPECT_NEAR(t.path_length_m, PolylineLength(t.path), 1e-9);
    // The straight line is never longer than the path.
    EXPECT_LE((t.goals.back() - t.start.translation()).norm(), t.path_length_m + 1e-6);
    ASSERT_GE(t.path.size(), 2u);
    EXPECT_LT((t.path.front() - t.start.translation()).norm(), 1e-9);
    EXPECT_LT((t.path.back() - t.goals.back()).norm(), 1e-9);
    for (const auto& p : t.path) EXPECT_LT(DistanceToNetwork(w, p), 1e-6);
    EXPECT_GE(w.StaticClearance(t.start.translation()), o.start_clearance_m);
    EXPECT_GE(w.StaticClearance(t.goals.back()), o.start_clearance_m);
    EXPECT_DOUBLE_EQ(t.time_limit_s, 3 * t.path_length_m / 0.5);
    ASSERT_EQ(t.waypoints.size(), 1u);
    const geo::Enu g = w.frame().ToEnu({t.waypoints[0].lat_deg, t.waypoints[0].lon_deg, 0});
    EXPECT_NEAR(g.east_m, t.goals[0].x(), 1e-3);
    EXPECT_NEAR(g.north_m, t.goals[0].y(), 1e-3);
    // The geofence: the world's square shrunk by the margin, the start inside.
    ASSERT_EQ(t.geofence.size(), 4u);
    const geo::Enu c = w.frame().ToEnu(t.geofence[2]);
    EXPECT_NEAR(c.east_m, 0.5 * w.options().size_m - o.geofence_margin_m, 1e-3);
  }
}

TEST(TrialsTest, RouteTrialHasSpacedSubgoalsAlongItsPath) {
  const sim::World& w = SmallWorld();
  TrialOptions o = SmallOptions();
  o.goals_per_world = 0;
  o.routes_per_world = 2;
  for (const Trial& t : MakeTrials(w, o)) {
    SCOPED_TRACE(t.id);
    EXPECT_EQ(t.kind, TrialKind::kRoute);
    ASSERT_EQ(t.goals.size(), 3u);  // round(120 / 40)
    EXPECT_EQ(t.waypoints.size(), 3u);
    EXPECT_GE(t.path_length_m, 0.7 * o.route_length_m);
    EXPECT_LE(t.path_length_m, o.route_length_m + 1e-6);
    EXPECT_LT((t.path.back() - t.goals.back()).norm(), 1e-9);
    // Every subgoal is a vertex of the path, in order.
    std::size_t k = 0;
    for (const auto& g : t.goals) {
      while (k < t.path.size() && (t.path[k] - g).norm() > 1e-9) ++k;
      EXPECT_LT(k, t.path.size()) << "subgoal not on the path in order";
    }
  }
}

TEST(TrialsTest, BadOptionsAndImpossibleTrials) {
  TrialOptions o = SmallOptions();
  o.goal_min_m = 50;
  o.goal_max_m = 10;
  EXPECT_THROW(MakeTrials(SmallWorld(), o), std::invalid_argument);
  o = SmallOptions();
  o.goals_per_world = -1;
  EXPECT_THROW(MakeTrials(SmallWorld(), o), std::invalid_argument);
  // Far beyond what a 120 m world holds.
  o = SmallOptions();
  o.goal_min_m = 900;
  o.goal_max_m = 1000;
  try {
    MakeTrials(SmallWorld(), o);
    FAIL() << "no exception";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("world 7"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace erz::eval
