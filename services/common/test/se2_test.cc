// Tests for common/se2.h: Pose2 group identities and exact unicycle integration.
#include "common/se2.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <vector>

namespace erz {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kTol = 1e-12;

void ExpectPoseNear(const Pose2& a, const Pose2& b, double tol = kTol) {
  EXPECT_NEAR(a.x_m, b.x_m, tol);
  EXPECT_NEAR(a.y_m, b.y_m, tol);
  EXPECT_NEAR(WrapAngle(a.theta_rad - b.theta_rad), 0.0, tol);
}

const std::vector<Pose2> kPoses = {
    {0.0, 0.0, 0.0}, {1.0, 2.0, 0.3}, {-3.5, 0.25, -2.9}, {10.0, -7.0, kPi}, {0.1, 0.2, -kPi / 2},
};

TEST(WrapAngle, RangeIsHalfOpen) {
  EXPECT_NEAR(WrapAngle(3 * kPi), kPi, kTol);
  EXPECT_NEAR(WrapAngle(-kPi), kPi, kTol);  // -pi is excluded
  EXPECT_NEAR(WrapAngle(2 * kPi + 0.5), 0.5, kTol);
  EXPECT_NEAR(WrapAngle(-2 * kPi - 0.5), -0.5, kTol);
  for (double a = -20.0; a < 20.0; a += 0.37) {
    const double w = WrapAngle(a);
    EXPECT_GT(w, -kPi);
    EXPECT_LE(w, kPi);
    EXPECT_NEAR(std::remainder(w - a, 2 * kPi), 0.0, 1e-9);
  }
}

TEST(Pose2, IdentityIsNeutral) {
  const Pose2 identity;
  for (const Pose2& p : kPoses) {
    ExpectPoseNear(p * identity, p);
    ExpectPoseNear(identity * p, p);
  }
}

TEST(Pose2, InverseCancels) {
  for (const Pose2& p : kPoses) {
    ExpectPoseNear(p * p.Inverse(), Pose2{});
    ExpectPoseNear(p.Inverse() * p, Pose2{});
    ExpectPoseNear(p.Inverse().Inverse(), p);
  }
}

TEST(Pose2, ComposeIsAssociativeAndMatchesMatrices) {
  for (const Pose2& a : kPoses) {
    for (const Pose2& b : kPoses) {
      const Pose2 ab = a * b;
      EXPECT_LT((ab.Matrix() - a.Matrix() * b.Matrix()).norm(), 1e-12);
      for (const Pose2& c : kPoses) ExpectPoseNear((a * b) * c, a * (b * c), 1e-12);
      // (ab)^-1 = b^-1 a^-1
      ExpectPoseNear(ab.Inverse(), b.Inverse() * a.Inverse(), 1e-12);
    }
  }
}

TEST(Pose2, ComposeByHand) {
  // A robot at (1, 2) facing north; a point 1 m ahead and 2 m to its left is at (-1, 3).
  const Pose2 world_robot{1.0, 2.0, kPi / 2};
  const Eigen::Vector2d p = world_robot.Apply({1.0, 2.0});
  EXPECT_NEAR(p.x(), -1.0, kTol);
  EXPECT_NEAR(p.y(), 3.0, kTol);
  ExpectPoseNear(world_robot * Pose2{1.0, 2.0, kPi / 2}, Pose2{-1.0, 3.0, kPi});
  // Apply agrees with the homogeneous matrix, and Inverse maps the point back.
  const Eigen::Vector3d h = world_robot.Matrix() * Eigen::Vector3d(1.0, 2.0, 1.0);
  EXPECT_NEAR(h.x(), p.x(), kTol);
  EXPECT_NEAR(h.y(), p.y(), kTol);
  const Eigen::Vector2d back = world_robot.Inverse().Apply(p);
  EXPECT_NEAR(back.x(), 1.0, kTol);
  EXPECT_NEAR(back.y(), 2.0, kTol);
}

TEST(Pose2, ComposedHeadingIsWrapped) {
  const Pose2 p = Pose2{0, 0, 3.0} * Pose2{0, 0, 3.0};
  EXPECT_NEAR(p.theta_rad, 6.0 - 2 * kPi, kTol);
}

// On an arc of radius r = v / w starting at the origin facing +x, after time t the heading is
// w t and the position is (r sin(w t), r (1 - cos(w t))): the centre of the circle is (0, r).
Pose2 ArcClosedForm(double v, double w, double t) {
  const double r = v / w;
  return {r * std::sin(w * t), r * (1.0 - std::cos(w * t)), WrapAngle(w * t)};
}

TEST(UnicycleStep, QuarterTurnLeft) {
  // v = 1 m/s, w = pi/2 rad/s for 1 s: a quarter circle of radius 2/pi, ending at (r, r) facing
  // +y.
  const double r = 2.0 / kPi;
  ExpectPoseNear(UnicycleStep(1.0, kPi / 2, 1.0), Pose2{r, r, kPi / 2});
}

TEST(UnicycleStep, HalfTurnLeft) {
  // Radius 1: after pi seconds at w = 1 the robot is at (0, 2) facing -x.
  ExpectPoseNear(UnicycleStep(1.0, 1.0, kPi), Pose2{0.0, 2.0, kPi});
}

TEST(UnicycleStep, TurningRightMirrorsTurningLeft) {
  // Negative w: the arc bends to the right (toward -y), mirror image of the left turn.
  const double r = 2.0 / kPi;
  ExpectPoseNear(UnicycleStep(1.0, -kPi / 2, 1.0), Pose2{r, -r, -kPi / 2});
  for (double t : {0.1, 0.7, 2.0}) {
    const Pose2 left = UnicycleStep(0.8, 0.9, t);
    const Pose2 right = UnicycleStep(0.8, -0.9, t);
    EXPECT_NEAR(right.x_m, left.x_m, kTol);
    EXPECT_NEAR(right.y_m, -left.y_m, kTol);
    EXPECT_NEAR(right.theta_rad, -left.theta_rad, kTol);
  }
}

TEST(UnicycleStep, MatchesCircularArcs) {
  for (double v : {0.2, 1.0, -0.5}) {
    for (double w : {0.3, -1.7, 2.5}) {
      for (double t : {0.01, 0.5, 1.3, 4.0}) {
        ExpectPoseNear(UnicycleStep(v, w, t), ArcClosedForm(v, w, t), 1e-12);
      }
    }
  }
}

TEST(UnicycleStep, StraightLineWhenNotTurning) {
  ExpectPoseNear(UnicycleStep(1.5, 0.0, 2.0), Pose2{3.0, 0.0, 0.0});
  ExpectPoseNear(UnicycleStep(-1.0, 0.0, 0.5), Pose2{-0.5, 0.0, 0.0});
}

TEST(UnicycleStep, ContinuousAsYawRateGoesToZero) {
  // Approaching w = 0 from both sides, across the 1e-6 switch to the series form, the step must
  // converge smoothly to the straight line and agree with the arc closed form where that is
  // still well conditioned.
  const double v = 1.0, t = 1.0;
  for (double w : {1e-3, 1e-5, 2.1e-6, 1.9e-6, 1e-7, 1e-9, -1e-9, -1.9e-6, -1e-4}) {
    const Pose2 step = UnicycleStep(v, w, t);
    // Chord of an arc of length s and angle w t: x = s sinc(wt/2) cos(wt/2), y ~ s * w t / 2.
    EXPECT_NEAR(step.x_m, 1.0, 1e-6 + w * w);
    EXPECT_NEAR(step.y_m, 0.5 * v * w * t * t, 1e-12 + std::abs(w) * w * w);
    EXPECT_NEAR(step.theta_rad, w * t, 1e-15);
    EXPECT_TRUE(std::isfinite(step.x_m) && std::isfinite(step.y_m));
  }
  // Either side of the series/sine switch the step differs only by the tiny change in w.
  const Pose2 below = UnicycleStep(1.0, 1.999e-6, 1.0);
  const Pose2 above = UnicycleStep(1.0, 2.001e-6, 1.0);
  EXPECT_NEAR(below.x_m, above.x_m, 1e-12);
  EXPECT_NEAR(below.y_m, above.y_m, 1.5e-9);  // y ~ w / 2 moves by 1e-9 here
}

TEST(UnicycleStep, FullCircleReturnsToStart) {
  // One full revolution in one step, and in many small steps.
  const double w = 0.8, v = 1.2, period = 2 * kPi / w;
  ExpectPoseNear(UnicycleStep(v, w, period), Pose2{}, 1e-12);
  Pose2 p{3.0, -1.0, 0.4};
  const Pose2 start = p;
  constexpr int kSteps = 1000;
  for (int i = 0; i < kSteps; ++i) p = IntegrateUnicycle(p, v, w, period / kSteps);
  ExpectPoseNear(p, start, 1e-9);
}

TEST(UnicycleStep, SplittingAStepChangesNothing) {
  // The integration is exact, so two half steps equal one full step.
  for (double w : {0.0, 0.6, -2.0}) {
    const Pose2 start{1.0, 2.0, 0.5};
    const Pose2 once = IntegrateUnicycle(start, 0.9, w, 1.5);
    const Pose2 twice = IntegrateUnicycle(IntegrateUnicycle(start, 0.9, w, 0.75), 0.9, w, 0.75);
    ExpectPoseNear(once, twice, 1e-12);
  }
}

TEST(IntegrateUnicycle, StartsFromTheWorldPose) {
  // Facing north (+y) from (5, 5), a quarter turn left of radius 2 ends 2 m north and 2 m west,
  // facing west: the robot-frame arc mapped through the start pose.
  const double r = 2.0;
  const Pose2 end = IntegrateUnicycle({5.0, 5.0, kPi / 2}, r * 0.5, 0.5, kPi);
  ExpectPoseNear(end, Pose2{5.0 - r, 5.0 + r, kPi});
}

}  // namespace
}  // namespace erz
