// Tests for nav/goal_fit.h: the direct fit of 8 actions to a goal through the forward model.
#include "nav/goal_fit.h"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>

#include "nav/dataset.h"
#include "nav/unicycle.h"

namespace erz::nav {
namespace {

constexpr double kDt = 1.0 / 3.0;

// Only the goal terms: what the forward model and the bounds can reach.
GoalFitOptions EndpointOnly(double max_v = 1.2, double max_w = 2.0) {
  GoalFitOptions o;
  o.max_v_mps = max_v;
  o.max_w_rps = max_w;
  o.weights.goal_all = 0;
  o.weights.smooth = 0;
  return o;
}

// Goals that 8 steps inside v in [0, 1.2], w in [-2, 2] can reach exactly (3.2 m at most): a
// straight line, arcs, an S-bend, a sharp turn, a short creep, a near-top-speed run.
std::vector<Pose2> ReachableGoals() {
  return {{2.0, 0.0, 0.0},  {1.0, 0.5, 0.8},  {1.5, -0.3, 0.0}, {1.2, 0.0, 1.0},
          {0.8, -0.6, -1.4}, {0.3, 0.0, 0.0}, {3.0, 0.0, 0.0},  {2.0, 1.0, 0.5}};
}

void ExpectPosesIntegrateActions(const GoalFit& f, double dt) {
  Pose2 p;
  for (int k = 0; k < pipeline::kLabelSteps; ++k) {
    p = p * UnicycleStep(f.action.v_mps[k], f.action.w_rps[k], dt);
    EXPECT_NEAR(f.action.poses[k].x_m, p.x_m, 1e-12);
    EXPECT_NEAR(f.action.poses[k].y_m, p.y_m, 1e-12);
    EXPECT_NEAR(f.action.poses[k].theta_rad, p.theta_rad, 1e-12);
  }
}

TEST(GoalFitTest, DefaultsAreJmblsWeightsAndTheDiagnosticsBounds) {
  const GoalFitOptions o;
  const MbraLossWeights jmbl;
  EXPECT_EQ(o.weights.goal_final, jmbl.goal_final);
  EXPECT_EQ(o.weights.goal_all, jmbl.goal_all);
  EXPECT_EQ(o.weights.smooth, jmbl.smooth);
  EXPECT_EQ(o.weights.translation_scale, jmbl.translation_scale);
  EXPECT_EQ(o.min_v_mps, 0.0);
  EXPECT_EQ(o.max_v_mps, 1.2);
  EXPECT_EQ(o.max_w_rps, 2.0);
  EXPECT_EQ(o.iterations, 300);
  EXPECT_EQ(o.goal, GoalSource::kGoalFrame);
}

TEST(GoalFitTest, ReachableGoalsAreReachedWithinOneCentimetre) {
  const GoalFitOptions o = EndpointOnly();
  const std::vector<Pose2> goals = ReachableGoals();
  const std::vector<GoalFit> fits = FitActions(goals, o);
  ASSERT_EQ(fits.size(), goals.size());
  for (std::size_t i = 0; i < fits.size(); ++i) {
    SCOPED_TRACE(i);
    EXPECT_LT(fits[i].residual_m, 0.01);
    EXPECT_LT(fits[i].residual_heading_rad, 0.01);
    EXPECT_EQ(fits[i].goal.x_m, goals[i].x_m);
    ExpectPosesIntegrateActions(fits[i], kDt);
    for (int k = 0; k < pipeline::kLabelSteps; ++k) {
      EXPECT_GE(fits[i].action.v_mps[k], 0.0);
      EXPECT_LE(fits[i].action.v_mps[k], 1.2);
      EXPECT_LE(std::abs(fits[i].action.w_rps[k]), 2.0);
    }
  }
}

// J_mbl's goal_all term pulls every intermediate pose toward the goal and smoothness resists
// the braking that follows, so its optimum front-loads the speed and stops a few centimetres
// short or wide: this bias is part of what a J_mbl-trained relabeler approaches.
TEST(GoalFitTest, JmblWeightsReachWithinAFewCentimetresAndFrontLoadTheSpeed) {
  const std::vector<GoalFit> fits = FitActions(ReachableGoals(), GoalFitOptions{});
  for (std::size_t i = 0; i < fits.size(); ++i) {
    SCOPED_TRACE(i);
    EXPECT_LT(fits[i].residual_m, 0.05);
    ExpectPosesIntegrateActions(fits[i], kDt);
  }
  const GoalFit& straight = fits[0];  // 2 m ahead: 0.75 m/s constant would reach it exactly
  EXPECT_GT(straight.action.v_mps[0], 1.0);
  EXPECT_LT(straight.action.v_mps[7], 0.5);
  EXPECT_NEAR(straight.action.w_rps[3], 0.0, 1e-9);
}

TEST(GoalFitTest, GoalBeyondTheBoundsSaturatesAtMaxV) {
  for (const GoalFitOptions& o : {EndpointOnly(), GoalFitOptions{}}) {
    const std::vector<GoalFit> fits = FitActions({{5.0, 0.0, 0.0}}, o);
    ASSERT_EQ(fits.size(), 1u);
    for (int k = 0; k < pipeline::kLabelSteps; ++k) {
      EXPECT_GT(fits[0].action.v_mps[k], 0.99 * o.max_v_mps) << k;
      EXPECT_LE(fits[0].action.v_mps[k], o.max_v_mps) << k;
    }
    // As far as the bounds allow: 8 steps at max_v.
    EXPECT_NEAR(fits[0].residual_m, 5.0 - 8 * kDt * o.max_v_mps, 0.01);
  }
}

TEST(GoalFitTest, PaperRangeLeavesALargerResidualThreeMetresAhead) {
  const Pose2 goal{3.0, 0.0, 0.0};  // 3 m in 8/3 s: 1.125 m/s
  const GoalFit wide = FitActions({goal}, GoalFitOptions{})[0];
  GoalFitOptions paper;
  paper.max_v_mps = 0.5;
  paper.max_w_rps = 1.0;
  const GoalFit narrow = FitActions({goal}, paper)[0];
  EXPECT_LT(wide.residual_m, 0.01);
  EXPECT_NEAR(narrow.residual_m, 3.0 - 8 * kDt * 0.5, 0.01);
  EXPECT_GT(narrow.residual_m, wide.residual_m + 1.0);
}

TEST(GoalFitTest, DeterministicAndIndependentOfTheBatch) {
  const std::vector<Pose2> goals = ReachableGoals();
  const std::vector<GoalFit> a = FitActions(goals, GoalFitOptions{});
  const std::vector<GoalFit> b = FitActions(goals, GoalFitOptions{});
  const std::vector<GoalFit> alone = FitActions({goals[2]}, GoalFitOptions{});
  for (std::size_t i = 0; i < goals.size(); ++i) {
    for (int k = 0; k < pipeline::kLabelSteps; ++k) {
      EXPECT_EQ(a[i].action.v_mps[k], b[i].action.v_mps[k]);
      EXPECT_EQ(a[i].action.w_rps[k], b[i].action.w_rps[k]);
    }
  }
  for (int k = 0; k < pipeline::kLabelSteps; ++k) {
    EXPECT_NEAR(alone[0].action.v_mps[k], a[2].action.v_mps[k], 1e-6);
    EXPECT_NEAR(alone[0].action.w_rps[k], a[2].action.w_rps[k], 1e-6);
  }
}

TEST(GoalFitTest, EmptyAndBadInput) {
  EXPECT_TRUE(FitActions({}, GoalFitOptions{}).empty());
  EXPECT_THROW(FitActions({{NAN, 0, 0}}, GoalFitOptions{}), std::invalid_argument);
  GoalFitOptions o;
  o.max_v_mps = 0;
  EXPECT_THROW(o.Validate(), std::invalid_argument);
  o = {};
  o.max_w_rps = 0;
  EXPECT_THROW(o.Validate(), std::invalid_argument);
  o = {};
  o.iterations = 0;
  EXPECT_THROW(FitActions({{1, 0, 0}}, o), std::invalid_argument);
  EXPECT_EQ(ParseGoalSource("frame"), GoalSource::kGoalFrame);
  EXPECT_EQ(ParseGoalSource("horizon"), GoalSource::kHorizon);
  EXPECT_THROW(ParseGoalSource("truth"), std::invalid_argument);
}

// An episode on a circle (0.6 m/s, 0.3 rad/s) with frames at 10 Hz in one segment, the EKF
// pose at each frame, a label at every frame, and one frame-less label.
EpisodeData CircleEpisode() {
  EpisodeData e;
  e.episode_id = "circle";
  const double t0 = 1000.0, v = 0.6, w = 0.3;
  const int frames = 100;  // 10 s
  e.frames = torch::zeros({frames, 3, 96, 96}, torch::kUInt8);
  EpisodeData::Commands c;
  for (int i = 0; i < frames; ++i) {
    const double t = t0 + 0.1 * i;
    e.frame_t.push_back(t);
    e.frame_segment.push_back(0);
    e.frame_pose.push_back(Pose2{1.0, 2.0, 0.5} * UnicycleStep(v, w, t - t0));
    c.t.push_back(t);
    c.v.push_back(v);
    c.w.push_back(w);
  }
  e.commands.push_back(c);
  for (int i = 0; i < frames; ++i) {
    pipeline::Label l;
    l.t_unix_s = e.frame_t[i];
    l.frame_seq = i;
    l.segment = 0;
    for (int k = 0; k < pipeline::kLabelSteps; ++k) {
      l.ekf.poses[k] = UnicycleStep(v, w, (k + 1) * kDt);
      l.raw.poses[k] = l.ekf.poses[k];
    }
    e.labels.push_back(l);
    e.label_frame.push_back(i);
  }
  e.label_frame[5] = -1;  // no frame: no goal frame either
  return e;
}

TEST(GoalFitTest, EpisodeGoalsAreTheEkfPosesAtTheGoalFrame) {
  const EpisodeData e = CircleEpisode();
  const std::vector<std::optional<Pose2>> goals = GoalFitGoals(e, GoalSource::kGoalFrame);
  ASSERT_EQ(goals.size(), e.labels.size());
  EXPECT_FALSE(goals[5]);
  // The goal frame of label 0 is frame 27 (t + 2.7 s, the nearest to t + 8/3 s).
  ASSERT_TRUE(goals[0]);
  const Pose2 expected = UnicycleStep(0.6, 0.3, 2.7);
  EXPECT_NEAR(goals[0]->x_m, expected.x_m, 1e-9);
  EXPECT_NEAR(goals[0]->y_m, expected.y_m, 1e-9);
  EXPECT_NEAR(goals[0]->theta_rad, expected.theta_rad, 1e-9);
  // Near the end no goal frame lies 8/3 s ahead inside the segment.
  EXPECT_FALSE(goals[99]);
  EXPECT_FALSE(goals[80]);
  EXPECT_TRUE(goals[72]);

  const std::vector<std::optional<Pose2>> horizon = GoalFitGoals(e, GoalSource::kHorizon);
  ASSERT_TRUE(horizon[99]);
  EXPECT_NEAR(horizon[99]->x_m, UnicycleStep(0.6, 0.3, 8 * kDt).x_m, 1e-12);
}

TEST(GoalFitTest, EpisodeLabelsReachTheirGoals) {
  const EpisodeData e = CircleEpisode();
  GoalFitOptions o = EndpointOnly();
  o.goal = GoalSource::kHorizon;
  const std::vector<std::optional<pipeline::ActionLabel>> labels = GoalFitLabels(e, o);
  ASSERT_EQ(labels.size(), e.labels.size());
  for (std::size_t i = 0; i < labels.size(); ++i) {
    ASSERT_TRUE(labels[i]) << i;
    const Pose2& p = labels[i]->poses[pipeline::kLabelSteps - 1];
    const Pose2& g = e.labels[i].ekf.poses[pipeline::kLabelSteps - 1];
    EXPECT_LT(std::hypot(p.x_m - g.x_m, p.y_m - g.y_m), 0.01) << i;
  }
  EpisodeData bad = CircleEpisode();
  bad.label_frame.pop_back();
  EXPECT_THROW(GoalFitGoals(bad, GoalSource::kGoalFrame), std::invalid_argument);
}

}  // namespace
}  // namespace erz::nav
