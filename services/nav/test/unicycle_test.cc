// Tests for nav/unicycle.h: the torch forward model against closed forms and the project's
// non-torch unicycle (common/se2.h), and J_mbl's terms, masking and gradients.
#include "nav/unicycle.h"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "common/se2.h"

namespace erz::nav {
namespace {

constexpr double kDt = 1.0 / 3.0;
const auto kF64 = torch::TensorOptions().dtype(torch::kDouble);

double At(const torch::Tensor& t, int64_t i, int64_t j, int64_t k) {
  return t.index({i, j, k}).item<double>();
}

// Chains erz::IntegrateUnicycle over the commands of one sample.
std::vector<Pose2> ReferenceRollout(const std::vector<double>& v, const std::vector<double>& w) {
  std::vector<Pose2> out;
  Pose2 p;
  for (size_t i = 0; i < v.size(); ++i) {
    p = IntegrateUnicycle(p, v[i], w[i], kDt);
    out.push_back(p);
  }
  return out;
}

std::vector<double> Row(const torch::Tensor& t, int64_t i) {
  const torch::Tensor r = t[i].contiguous().to(torch::kDouble);
  return {r.data_ptr<double>(), r.data_ptr<double>() + r.numel()};
}

// A batch of loss inputs in double with every term active.
MbraLossInputs RandomInputs(int64_t b, uint64_t seed) {
  torch::manual_seed(seed);
  MbraLossInputs in;
  in.v = torch::rand({b, 8}, kF64) * 0.5;
  in.w = torch::rand({b, 8}, kF64) * 2.0 - 1.0;
  in.past_v = torch::rand({b, 6}, kF64) * 0.5;
  in.past_w = torch::rand({b, 6}, kF64) * 2.0 - 1.0;
  in.delay = torch::randint(0, 5, {b}, torch::TensorOptions().dtype(torch::kLong));
  in.goal = torch::stack({torch::rand({b}, kF64) * 3.0 + 0.5, torch::rand({b}, kF64) * 2.0 - 1.0,
                          torch::rand({b}, kF64) * 2.0 - 1.0},
                         1);
  in.mask = torch::ones({b}, kF64);
  in.dist_pred = torch::rand({b, 1}, kF64) * 10.0;
  in.dist_target = torch::randint(0, 20, {b}, kF64);
  in.robot_radius = torch::rand({b}, kF64) * 0.3 + 0.3;
  return in;
}

// Puts a few points near (not on) each sample's rollout so the collision term is active.
void AddPointsNearPath(MbraLossInputs* in) {
  const int64_t b = in->v.size(0);
  const torch::Tensor poses =
      RolloutWithDelay(in->past_v, in->past_w, in->delay, in->v, in->w, kDt).detach();
  std::vector<torch::Tensor> pts;
  for (int k : {7, 9, 11, 13}) {
    const torch::Tensor xy =
        poses.index({torch::indexing::Slice(), k, torch::indexing::Slice(0, 2)}) +
        torch::tensor({0.13, -0.21}, kF64);
    pts.push_back(torch::cat({xy, torch::full({b, 1}, 0.1, kF64)}, 1));
  }
  // One point outside the height band and one far away.
  pts.push_back(torch::tensor({0.3, 0.0, 0.8}, kF64).expand({b, 3}));
  pts.push_back(torch::tensor({50.0, 50.0, 0.1}, kF64).expand({b, 3}));
  in->points = torch::stack(pts, 1);  // [B, 6, 3]
  in->point_weight = torch::rand({b, 6}, kF64) * 1e-3 + 1e-4;
}

TEST(IntegrateUnicycle, StraightLine) {
  const torch::Tensor v = torch::full({2, 5}, 0.4, kF64);
  const torch::Tensor w = torch::zeros({2, 5}, kF64);
  const torch::Tensor p = IntegrateUnicycle(v, w, kDt);
  ASSERT_EQ(p.sizes(), (std::vector<int64_t>{2, 5, 3}));
  for (int k = 0; k < 5; ++k) {
    EXPECT_NEAR(At(p, 1, k, 0), 0.4 * kDt * (k + 1), 1e-12);
    EXPECT_NEAR(At(p, 1, k, 1), 0.0, 1e-12);
    EXPECT_NEAR(At(p, 1, k, 2), 0.0, 1e-12);
  }
}

TEST(IntegrateUnicycle, ConstantCurvatureArc) {
  for (const auto dtype : {torch::kDouble, torch::kFloat}) {
    const double v = 0.45, w = 0.8, radius = v / w;
    const auto opt = torch::TensorOptions().dtype(dtype);
    const torch::Tensor p =
        IntegrateUnicycle(torch::full({1, 10}, v, opt), torch::full({1, 10}, w, opt), kDt);
    EXPECT_EQ(p.scalar_type(), dtype);
    const double tol = dtype == torch::kDouble ? 1e-12 : 1e-5;
    for (int k = 0; k < 10; ++k) {
      const double theta = w * kDt * (k + 1);
      // On the circle of radius v / w centred at (0, radius), left of the start.
      EXPECT_NEAR(At(p, 0, k, 0), radius * std::sin(theta), tol);
      EXPECT_NEAR(At(p, 0, k, 1), radius * (1 - std::cos(theta)), tol);
      EXPECT_NEAR(At(p, 0, k, 2), theta, tol);
      EXPECT_NEAR(std::hypot(At(p, 0, k, 0), At(p, 0, k, 1)), 2 * radius * std::sin(theta / 2),
                  tol);  // the chord
    }
  }
}

TEST(IntegrateUnicycle, MatchesSe2ReferenceForRandomCommands) {
  torch::manual_seed(7);
  const int64_t b = 6, t = 14;
  torch::Tensor v = torch::rand({b, t}, kF64) * 1.0 - 0.25;  // reversing included
  torch::Tensor w = torch::rand({b, t}, kF64) * 4.0 - 2.0;
  w.index_put_({0, torch::indexing::Slice(0, 4)}, torch::tensor({0.0, 1e-9, -3e-5, 0.05}, kF64));
  const torch::Tensor p = IntegrateUnicycle(v, w, kDt);
  for (int64_t i = 0; i < b; ++i) {
    const std::vector<Pose2> ref = ReferenceRollout(Row(v, i), Row(w, i));
    for (int64_t k = 0; k < t; ++k) {
      EXPECT_NEAR(At(p, i, k, 0), ref[k].x_m, 1e-9) << i << "," << k;
      EXPECT_NEAR(At(p, i, k, 1), ref[k].y_m, 1e-9) << i << "," << k;
      EXPECT_NEAR(WrapAngle(At(p, i, k, 2) - ref[k].theta_rad), 0.0, 1e-9) << i << "," << k;
    }
  }
}

TEST(IntegrateUnicycle, ZeroTurnRateHasFiniteExactGradients) {
  for (const auto dtype : {torch::kDouble, torch::kFloat}) {
    const auto opt = torch::TensorOptions().dtype(dtype);
    torch::Tensor v = torch::full({1, 1}, 0.3, opt).requires_grad_();
    torch::Tensor w = torch::zeros({1, 1}, opt).requires_grad_();
    const torch::Tensor p = IntegrateUnicycle(v, w, kDt);
    ASSERT_TRUE(torch::isfinite(p).all().item<bool>());
    // y = v dt sinc(w dt / 2) sin(w dt / 2): dy/dw at w = 0 is v dt^2 / 2, dx/dw is 0.
    p.index({0, 0, 1}).backward();
    ASSERT_TRUE(torch::isfinite(w.grad()).all().item<bool>());
    EXPECT_NEAR(w.grad().item<double>(), 0.3 * kDt * kDt / 2, 1e-6);
    w.grad().zero_();
    v.grad().zero_();
    IntegrateUnicycle(v, w, kDt).index({0, 0, 0}).backward();
    EXPECT_NEAR(w.grad().item<double>(), 0.0, 1e-7);
    EXPECT_NEAR(v.grad().item<double>(), kDt, 1e-6);
  }
}

TEST(IntegrateUnicycle, RejectsBadShapes) {
  const torch::Tensor v = torch::zeros({2, 3}, kF64);
  EXPECT_THROW(IntegrateUnicycle(v, torch::zeros({2, 4}, kF64), kDt), std::invalid_argument);
  EXPECT_THROW(IntegrateUnicycle(torch::zeros({6}, kF64), torch::zeros({6}, kF64), kDt),
               std::invalid_argument);
  EXPECT_THROW(IntegrateUnicycle(torch::zeros({2, 3}, torch::kLong), v, kDt),
               std::invalid_argument);
  EXPECT_THROW(IntegrateUnicycle(v, v, 0.0), std::invalid_argument);
}

TEST(RolloutWithDelay, DelayZeroIgnoresThePast) {
  const MbraLossInputs in = RandomInputs(3, 11);
  const torch::Tensor p =
      RolloutWithDelay(in.past_v, in.past_w, torch::zeros({3}, kF64), in.v, in.w, kDt);
  ASSERT_EQ(p.sizes(), (std::vector<int64_t>{3, 14, 3}));
  using torch::indexing::Slice;
  EXPECT_EQ(p.index({Slice(), Slice(0, 6)}).abs().max().item<double>(), 0.0);
  EXPECT_TRUE(torch::allclose(p.index({Slice(), Slice(6)}), IntegrateUnicycle(in.v, in.w, kDt), 0.0,
                              1e-12));
}

TEST(RolloutWithDelay, DelayKeepsExactlyTheNewestCommands) {
  const MbraLossInputs in = RandomInputs(1, 12);
  for (int k = 0; k <= 6; ++k) {
    const torch::Tensor p =
        RolloutWithDelay(in.past_v, in.past_w, torch::full({1}, k, torch::kInt), in.v, in.w, kDt);
    std::vector<double> v = Row(in.past_v, 0), w = Row(in.past_w, 0);
    for (int i = 0; i < 6 - k; ++i) v[i] = w[i] = 0.0;
    const std::vector<double> nv = Row(in.v, 0), nw = Row(in.w, 0);
    v.insert(v.end(), nv.begin(), nv.end());
    w.insert(w.end(), nw.begin(), nw.end());
    const std::vector<Pose2> ref = ReferenceRollout(v, w);
    for (int j = 0; j < 14; ++j) {
      EXPECT_NEAR(At(p, 0, j, 0), ref[j].x_m, 1e-9) << k << "," << j;
      EXPECT_NEAR(At(p, 0, j, 1), ref[j].y_m, 1e-9) << k << "," << j;
    }
    if (k > 0) {  // The kept commands move the robot, the zeroed older ones do not.
      EXPECT_GT(std::abs(At(p, 0, 5, 0)), 1e-6);
      if (k < 6) {
        EXPECT_EQ(At(p, 0, 5 - k, 0), 0.0);
      }
    }
  }
  // Command 3 (of 0..5, oldest first) is among the newest 3, not among the newest 2.
  torch::Tensor changed = in.past_v.clone();
  changed.index_put_({0, 3}, 5.0);
  const torch::Tensor d2 = torch::full({1}, 2, torch::kLong),
                      d3 = torch::full({1}, 3, torch::kLong);
  EXPECT_TRUE(torch::equal(RolloutWithDelay(changed, in.past_w, d2, in.v, in.w, kDt),
                           RolloutWithDelay(in.past_v, in.past_w, d2, in.v, in.w, kDt)));
  EXPECT_FALSE(torch::allclose(RolloutWithDelay(changed, in.past_w, d3, in.v, in.w, kDt),
                               RolloutWithDelay(in.past_v, in.past_w, d3, in.v, in.w, kDt)));
}

TEST(RolloutWithDelay, RejectsBadInputs) {
  const MbraLossInputs in = RandomInputs(2, 13);
  EXPECT_THROW(RolloutWithDelay(in.past_v, in.past_w, torch::full({2}, 7.0), in.v, in.w, kDt),
               std::invalid_argument);
  EXPECT_THROW(RolloutWithDelay(in.past_v, in.past_w, torch::full({2}, -1.0), in.v, in.w, kDt),
               std::invalid_argument);
  EXPECT_THROW(
      RolloutWithDelay(in.past_v.index({torch::indexing::Slice(), torch::indexing::Slice(0, 5)}),
                       in.past_w, in.delay, in.v, in.w, kDt),
      std::invalid_argument);
}

TEST(PoseMatrices, MatchesPose2Matrix) {
  const torch::Tensor poses = torch::tensor({{1.0, -2.0, 0.7}, {0.0, 0.5, -2.5}}, kF64);
  const torch::Tensor m = PoseMatrices(poses);
  ASSERT_EQ(m.sizes(), (std::vector<int64_t>{2, 3, 3}));
  for (int i = 0; i < 2; ++i) {
    const Pose2 p{poses[i][0].item<double>(), poses[i][1].item<double>(),
                  poses[i][2].item<double>()};
    const Eigen::Matrix3d ref = p.Matrix();
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) EXPECT_NEAR(At(m, i, r, c), ref(r, c), 1e-12);
  }
  EXPECT_THROW(PoseMatrices(torch::zeros({2, 2})), std::invalid_argument);
}

// Central differences of f over every element of x, against the autograd gradient.
void ExpectGradientMatches(const std::function<torch::Tensor()>& f, torch::Tensor& x,
                           const char* name) {
  x.mutable_grad() = torch::Tensor();
  f().backward();
  const torch::Tensor analytic = x.grad().clone();
  torch::NoGradGuard no_grad;
  const double h = 1e-6;
  torch::Tensor flat = x.detach().view({-1});  // shares x's storage
  for (int64_t i = 0; i < flat.numel(); ++i) {
    const double orig = flat[i].item<double>();
    flat[i] = orig + h;
    const double up = f().item<double>();
    flat[i] = orig - h;
    const double down = f().item<double>();
    flat[i] = orig;
    const double numeric = (up - down) / (2 * h);
    const double a = analytic.view({-1})[i].item<double>();
    EXPECT_NEAR(a, numeric, 1e-6 + 1e-5 * std::abs(numeric)) << name << "[" << i << "]";
  }
}

TEST(MbraLoss, GradientMatchesFiniteDifferences) {
  MbraLossInputs in = RandomInputs(3, 21);
  // Turn rates on the series branch of sinc (0 exactly, tiny) and just above it.
  in.w.index_put_({0, torch::indexing::Slice(0, 3)}, torch::tensor({0.0, 1e-3, -0.13}, kF64));
  AddPointsNearPath(&in);
  const MbraLossTerms t0 = MbraLoss(in);
  ASSERT_GT(t0.collision.item<double>(), 0.0);  // the check covers the collision term too
  ASSERT_GT(t0.smooth.item<double>(), 0.0);
  ASSERT_GT(t0.dist.item<double>(), 0.0);
  in.v.requires_grad_();
  in.w.requires_grad_();
  in.goal.requires_grad_();
  const auto f = [&] { return MbraLoss(in).total; };
  ExpectGradientMatches(f, in.v, "v");
  ExpectGradientMatches(f, in.w, "w");
  ExpectGradientMatches(f, in.goal, "goal");
}

TEST(MbraLoss, GoalTermsVanishWhenTheCommandsReachTheGoal) {
  MbraLossInputs in = RandomInputs(2, 31);
  in.goal = RolloutWithDelay(in.past_v, in.past_w, in.delay, in.v, in.w, kDt)
                .index({torch::indexing::Slice(), 13});
  in.v.requires_grad_();
  in.w.requires_grad_();
  const MbraLossTerms t = MbraLoss(in);
  EXPECT_NEAR(t.goal_final.item<double>(), 0.0, 1e-20);
  // A minimum: zero gradient.
  const auto grads = torch::autograd::grad({t.goal_final}, {in.v, in.w});
  EXPECT_LT(grads[0].abs().max().item<double>(), 1e-9);
  EXPECT_LT(grads[1].abs().max().item<double>(), 1e-9);
  // Any perturbation of the commands moves away from the goal.
  torch::NoGradGuard no_grad;
  MbraLossInputs off = in;
  off.v = in.v + 0.01;
  EXPECT_GT(MbraLoss(off).goal_final.item<double>(), 1e-8);

  // Standing still with the goal at the start: every goal term and smoothness are 0.
  MbraLossInputs still = RandomInputs(2, 32);
  still.v = torch::zeros({2, 8}, kF64);
  still.w = torch::zeros({2, 8}, kF64);
  still.delay = torch::zeros({2}, kF64);
  still.goal = torch::zeros({2, 3}, kF64);
  const MbraLossTerms s = MbraLoss(still);
  EXPECT_EQ(s.goal_final.item<double>(), 0.0);
  EXPECT_EQ(s.goal_all.item<double>(), 0.0);
  EXPECT_EQ(s.smooth.item<double>(), 0.0);
}

TEST(MbraLoss, GoalTermMatchesScaledMatrixMse) {
  MbraLossInputs in = RandomInputs(1, 33);
  in.delay = torch::zeros({1}, kF64);
  const std::vector<Pose2> ref = ReferenceRollout(Row(in.v, 0), Row(in.w, 0));
  const Pose2 goal{in.goal[0][0].item<double>(), in.goal[0][1].item<double>(),
                   in.goal[0][2].item<double>()};
  Eigen::Matrix3d scale = Eigen::Matrix3d::Ones();
  scale.col(2) *= 2.0;
  double all = 0.0;
  for (const Pose2& p : ref) {
    all += (p.Matrix() - goal.Matrix()).cwiseProduct(scale).squaredNorm() / 9.0 / 8.0;
  }
  const double final_mse =
      (ref.back().Matrix() - goal.Matrix()).cwiseProduct(scale).squaredNorm() / 9.0;
  const MbraLossTerms t = MbraLoss(in);
  EXPECT_NEAR(t.goal_final.item<double>(), final_mse, 1e-9);
  EXPECT_NEAR(t.goal_all.item<double>(), all, 1e-9);
  double smooth = 0.0;
  const std::vector<double> v = Row(in.v, 0), w = Row(in.w, 0);
  for (int i = 0; i < 7; ++i) {
    smooth += (std::pow(v[i + 1] - v[i], 2) + std::pow(w[i + 1] - w[i], 2)) / 14.0;
  }
  EXPECT_NEAR(t.smooth.item<double>(), smooth, 1e-12);
  const double derr = in.dist_pred[0][0].item<double>() - in.dist_target[0].item<double>();
  EXPECT_NEAR(t.dist.item<double>(), derr * derr, 1e-9);
}

TEST(MbraLoss, MaskedSampleChangesNothing) {
  MbraLossInputs in = RandomInputs(3, 41);
  AddPointsNearPath(&in);
  in.mask = torch::tensor({1.0, 0.0, 1.0}, kF64);
  in.v.requires_grad_();
  in.w.requires_grad_();
  const MbraLossTerms t = MbraLoss(in);
  t.total.backward();
  EXPECT_EQ(in.v.grad()[1].abs().max().item<double>(), 0.0);
  EXPECT_EQ(in.w.grad()[1].abs().max().item<double>(), 0.0);
  EXPECT_GT(in.v.grad()[0].abs().max().item<double>(), 0.0);

  // The same loss as the batch without the sample, whatever the sample holds (NaN included).
  torch::NoGradGuard no_grad;
  const torch::Tensor rows = torch::tensor({0, 2}, torch::kLong);
  MbraLossInputs sub;
  for (auto [dst, src] : std::vector<std::pair<torch::Tensor*, const torch::Tensor*>>{
           {&sub.v, &in.v},
           {&sub.w, &in.w},
           {&sub.past_v, &in.past_v},
           {&sub.past_w, &in.past_w},
           {&sub.delay, &in.delay},
           {&sub.goal, &in.goal},
           {&sub.mask, &in.mask},
           {&sub.dist_pred, &in.dist_pred},
           {&sub.dist_target, &in.dist_target},
           {&sub.robot_radius, &in.robot_radius},
           {&sub.points, &in.points},
           {&sub.point_weight, &in.point_weight}}) {
    *dst = src->index_select(0, rows);
  }
  const MbraLossTerms ts = MbraLoss(sub);
  MbraLossInputs poisoned = in;
  poisoned.goal = in.goal.clone();
  poisoned.goal[1] = std::numeric_limits<double>::quiet_NaN();
  poisoned.dist_target = in.dist_target.clone();
  poisoned.dist_target[1] = std::numeric_limits<double>::infinity();
  poisoned.delay = in.delay.clone();
  poisoned.delay[1] = 99;  // out of range, but masked
  const MbraLossTerms tp = MbraLoss(poisoned);
  for (const auto& [a, b] :
       {std::pair{t.total, ts.total}, std::pair{tp.total, ts.total},
        std::pair{t.collision, ts.collision}, std::pair{t.goal_all, ts.goal_all}}) {
    EXPECT_NEAR(a.item<double>(), b.item<double>(), 1e-12 * (1 + std::abs(b.item<double>())));
  }
  {  // ... and the same gradients, with NaN in the masked sample's commands and goal.
    torch::AutoGradMode enable_grad(true);
    poisoned.past_v = in.past_v.clone();
    poisoned.past_v[1] = std::numeric_limits<double>::quiet_NaN();
    poisoned.v = in.v.detach().clone();
    poisoned.v[1] = std::numeric_limits<double>::quiet_NaN();
    poisoned.v.requires_grad_();
    poisoned.w = in.w.detach().clone().requires_grad_();
    MbraLoss(poisoned).total.backward();
    EXPECT_TRUE(torch::equal(poisoned.v.grad(), in.v.grad()));
    EXPECT_TRUE(torch::equal(poisoned.w.grad(), in.w.grad()));
  }

  MbraLossInputs none = in;
  none.mask = torch::zeros({3}, kF64);
  EXPECT_EQ(MbraLoss(none).total.item<double>(), 0.0);
}

TEST(MbraLoss, CollisionTermFollowsItsFormula) {
  MbraLossInputs in = RandomInputs(1, 51);
  in.v = torch::full({1, 8}, 0.3, kF64);  // straight: pose k at x = 0.1 (k + 1)
  in.w = torch::zeros({1, 8}, kF64);
  in.delay = torch::zeros({1}, kF64);
  in.robot_radius = torch::full({1}, 0.2, kF64);

  const auto collision = [&](double px, double py, double pz, double weight) {
    MbraLossInputs c = in;
    c.points = torch::tensor({px, py, pz}, kF64).reshape({1, 1, 3});
    c.point_weight = torch::full({1, 1}, weight, kF64);
    return MbraLoss(c).collision.item<double>();
  };
  EXPECT_EQ(collision(20.0, 0.0, 0.1, 1e-3), 0.0);    // far away
  EXPECT_EQ(collision(0.35, 0.0, 0.5, 1e-3), 0.0);    // above the band
  EXPECT_EQ(collision(0.35, 0.0, -0.05, 1e-3), 0.0);  // below the ground
  EXPECT_EQ(collision(0.35, 0.0, 0.1, 0.0), 0.0);     // padding
  double expected = 0.0;
  for (int k = 0; k < 8; ++k) {
    const double d = std::hypot(0.1 * (k + 1) - 0.35, 0.05);
    expected += std::pow(std::max(0.0, 0.2 - d), 2) * 1e-3 / 8.0;
  }
  expected *= 2000.0;
  ASSERT_GT(expected, 0.0);
  EXPECT_NEAR(collision(0.35, 0.05, 0.1, 1e-3), expected, 1e-12);

  // A point exactly on the poses (standing still at the origin): finite value and gradient.
  MbraLossInputs on = in;
  on.points = torch::tensor({0.0, 0.0, 0.1}, kF64).reshape({1, 1, 3});
  on.point_weight = torch::full({1, 1}, 1e-3, kF64);
  on.v = torch::zeros({1, 8}, kF64).requires_grad_();
  const MbraLossTerms t = MbraLoss(on);
  EXPECT_GT(t.collision.item<double>(), 0.0);
  t.total.backward();
  EXPECT_TRUE(torch::isfinite(on.v.grad()).all().item<bool>());

  // Without points the term is 0.
  EXPECT_EQ(MbraLoss(in).collision.item<double>(), 0.0);
}

TEST(MbraLoss, TotalIsTheWeightedSum) {
  MbraLossInputs in = RandomInputs(2, 61);
  AddPointsNearPath(&in);
  const MbraLossWeights base;
  const MbraLossTerms t = MbraLoss(in, base);
  const double expected = 4.0 * t.goal_final.item<double>() + 0.4 * t.goal_all.item<double>() +
                          0.5 * t.smooth.item<double>() + 10.0 * t.collision.item<double>() +
                          0.001 * t.dist.item<double>();
  EXPECT_NEAR(t.total.item<double>(), expected, 1e-9 * std::abs(expected));
  struct Case {
    double MbraLossWeights::*weight;
    torch::Tensor MbraLossTerms::*term;
  };
  for (const Case c : {Case{&MbraLossWeights::goal_final, &MbraLossTerms::goal_final},
                       Case{&MbraLossWeights::goal_all, &MbraLossTerms::goal_all},
                       Case{&MbraLossWeights::smooth, &MbraLossTerms::smooth},
                       Case{&MbraLossWeights::collision, &MbraLossTerms::collision},
                       Case{&MbraLossWeights::dist, &MbraLossTerms::dist}}) {
    MbraLossWeights changed = base;
    changed.*c.weight += 1.5;
    const double delta = MbraLoss(in, changed).total.item<double>() - t.total.item<double>();
    const double term = (t.*c.term).item<double>();
    ASSERT_GT(term, 0.0);
    EXPECT_NEAR(delta, 1.5 * term, 1e-9 * (1 + std::abs(t.total.item<double>())));
  }
}

TEST(MbraLoss, FloatInputsGiveFloatLoss) {
  MbraLossInputs in = RandomInputs(2, 71);
  AddPointsNearPath(&in);
  MbraLossInputs f = in;
  for (torch::Tensor* x : {&f.v, &f.w, &f.past_v, &f.past_w, &f.goal, &f.mask, &f.dist_pred,
                           &f.dist_target, &f.robot_radius, &f.points, &f.point_weight}) {
    *x = x->to(torch::kFloat);
  }
  const MbraLossTerms t = MbraLoss(f);
  EXPECT_EQ(t.total.scalar_type(), torch::kFloat);
  EXPECT_NEAR(t.total.item<double>(), MbraLoss(in).total.item<double>(),
              1e-4 * MbraLoss(in).total.item<double>());
}

void ExpectThrowsNaming(const MbraLossInputs& in, const std::string& name) {
  try {
    MbraLoss(in);
    ADD_FAILURE() << "no exception for " << name;
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find(name), std::string::npos) << e.what();
  }
}

TEST(MbraLoss, BadShapesThrowNamingTheInput) {
  const MbraLossInputs good = RandomInputs(2, 81);
  {
    MbraLossInputs in = good;
    in.goal = torch::zeros({2, 2}, kF64);
    ExpectThrowsNaming(in, "goal");
  }
  {
    MbraLossInputs in = good;
    in.w = torch::zeros({3, 8}, kF64);
    ExpectThrowsNaming(in, "w");
  }
  {
    MbraLossInputs in = good;
    in.past_v = torch::zeros({2, 5}, kF64);
    ExpectThrowsNaming(in, "past_v");
  }
  {
    MbraLossInputs in = good;
    in.mask = torch::Tensor();
    ExpectThrowsNaming(in, "mask");
  }
  {
    MbraLossInputs in = good;
    in.dist_pred = torch::zeros({2}, kF64);
    ExpectThrowsNaming(in, "dist_pred");
  }
  {
    MbraLossInputs in = good;
    in.points = torch::zeros({2, 4, 3}, kF64);
    ExpectThrowsNaming(in, "point_weight");
    in.point_weight = torch::zeros({2, 5}, kF64);
    ExpectThrowsNaming(in, "point_weight");
    in.points = torch::zeros({2, 5, 2}, kF64);
    ExpectThrowsNaming(in, "points");
  }
  {
    MbraLossInputs in = good;
    in.v = torch::zeros({2, 8}, torch::kLong);
    ExpectThrowsNaming(in, "v");
  }
}

TEST(ImitationLoss, IsMaskedMse) {
  torch::manual_seed(91);
  torch::Tensor pred = torch::randn({3, 8, 4}, kF64).requires_grad_();
  const torch::Tensor label = torch::randn({3, 8, 4}, kF64);
  const torch::Tensor mask = torch::tensor({1.0, 0.0, 1.0}, kF64);
  const torch::Tensor loss = ImitationLoss(pred, label, mask);
  const double expected =
      ((pred[0] - label[0]).pow(2).mean() + (pred[2] - label[2]).pow(2).mean()).item<double>() /
      2.0;
  EXPECT_NEAR(loss.item<double>(), expected, 1e-12);
  loss.backward();
  EXPECT_EQ(pred.grad()[1].abs().max().item<double>(), 0.0);
  EXPECT_GT(pred.grad()[0].abs().max().item<double>(), 0.0);
  EXPECT_EQ(ImitationLoss(pred, label, torch::zeros({3})).item<double>(), 0.0);
  EXPECT_THROW(ImitationLoss(pred, label.index({torch::indexing::Slice(0, 2)}), mask),
               std::invalid_argument);
  EXPECT_THROW(ImitationLoss(pred, label, torch::ones({2})), std::invalid_argument);
}

}  // namespace
}  // namespace erz::nav
