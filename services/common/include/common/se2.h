// SE(2) poses and exact unicycle integration.
//
// Frame convention used everywhere in the project: world frame ENU (x east, y north),
// heading theta counter-clockwise from east in radians; robot frame x forward, y left.
// Conversions from the SDK's compass degrees (clockwise from north) live in geodesy.h and
// happen once, at the SDK boundary.
#pragma once

#include <cmath>
#include <numbers>

#include <Eigen/Core>

namespace erz {

inline constexpr double kPi = std::numbers::pi;

// Wraps an angle to (-pi, pi].
inline double WrapAngle(double a_rad) {
  a_rad = std::remainder(a_rad, 2.0 * std::numbers::pi);
  return a_rad <= -std::numbers::pi ? a_rad + 2.0 * std::numbers::pi : a_rad;
}

// A rigid 2-D transform: the pose of a frame B in a frame A (T_ab).
struct Pose2 {
  double x_m = 0.0;
  double y_m = 0.0;
  double theta_rad = 0.0;

  Eigen::Vector2d translation() const { return {x_m, y_m}; }

  // T_ab * T_bc = T_ac.
  Pose2 operator*(const Pose2& o) const {
    const double c = std::cos(theta_rad), s = std::sin(theta_rad);
    return {x_m + c * o.x_m - s * o.y_m, y_m + s * o.x_m + c * o.y_m,
            WrapAngle(theta_rad + o.theta_rad)};
  }

  // inv(T_ab) = T_ba.
  Pose2 Inverse() const {
    const double c = std::cos(theta_rad), s = std::sin(theta_rad);
    return {-c * x_m - s * y_m, s * x_m - c * y_m, WrapAngle(-theta_rad)};
  }

  // Maps a point given in frame B into frame A.
  Eigen::Vector2d Apply(const Eigen::Vector2d& p_b) const {
    const double c = std::cos(theta_rad), s = std::sin(theta_rad);
    return {x_m + c * p_b.x() - s * p_b.y(), y_m + s * p_b.x() + c * p_b.y()};
  }

  // The homogeneous 3x3 matrix [R t; 0 1].
  Eigen::Matrix3d Matrix() const {
    const double c = std::cos(theta_rad), s = std::sin(theta_rad);
    Eigen::Matrix3d m;
    m << c, -s, x_m, s, c, y_m, 0, 0, 1;
    return m;
  }
};

// Exact unicycle motion over dt_s at constant forward speed v_mps and yaw rate w_rps, expressed
// in the frame of the starting pose. Uses the sinc form, so w -> 0 is exact and stable:
//   dx = v dt sinc(w dt / 2) cos(w dt / 2),  dy = v dt sinc(w dt / 2) sin(w dt / 2),  dtheta = w dt.
inline Pose2 UnicycleStep(double v_mps, double w_rps, double dt_s) {
  const double half = 0.5 * w_rps * dt_s;
  const double sinc = std::abs(half) < 1e-6 ? 1.0 - half * half / 6.0 : std::sin(half) / half;
  const double d = v_mps * dt_s * sinc;
  return {d * std::cos(half), d * std::sin(half), WrapAngle(w_rps * dt_s)};
}

// Integrates the unicycle from `start` (world frame) for dt_s: start * UnicycleStep(...).
inline Pose2 IntegrateUnicycle(const Pose2& start, double v_mps, double w_rps, double dt_s) {
  return start * UnicycleStep(v_mps, w_rps, dt_s);
}

}  // namespace erz
