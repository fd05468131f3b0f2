// Stage 2, "smooth": a bidirectional EKF (forward EKF + Rauch-Tung-Striebel backward pass) over
// one filtered segment, giving pose and covariance at every 10 Hz sample.
//
// Frames: world = the segment's local ENU frame (x east, y north, metres), heading theta
// counter-clockwise from east (radians, wrapped to (-pi, pi]); body: x forward, y left.
//
// State (8, fixed-size Eigen):
//   [x, y, theta, v, omega, b_c, b_e, b_n]
//   v forward speed (m/s), omega yaw rate (rad/s, CCW +), b_c compass bias (rad: measured
//   heading = theta + b_c), b_e/b_n GPS bias (m: measured position = position + bias).
// Process model over dt (the 10 Hz grid):
//   pose: exact unicycle step (se2.h, sinc form) with v, omega;
//   v, omega: first-order lag toward the command, u_v = linear * max_linear_mps,
//     u_w = angular * max_angular_rps, time constant tau_s; white acceleration noise
//     (sigma_accel, sigma_alpha) covers the unknown gain, delay and bias of each rover;
//   b_c: random walk (sigma_compass_bias_walk); b_e, b_n: first-order Gauss-Markov with
//     stationary sigma gps_bias_sigma_m and correlation time gps_bias_tau_s.
//   Discretely, step k -> k+1 moves the pose with v_k, omega_k, then v, omega lag by
//   1 - exp(-dt / tau_s) toward the command of sample k; the noise is added at the end of the step,
//   diagonal: x, y: sigma_pose_walk^2 dt; v: sigma_accel^2 dt; omega: sigma_alpha^2 dt; b_c:
//   sigma_compass_bias_walk^2 dt; b_e, b_n: gps_bias_sigma_m^2 (1 - exp(-2 dt / gps_bias_tau_s)).
// Measurements:
//   wheel odometry (10 Hz, where known): v_wheel = v + noise (sigma_wheel_v), omega_wheel =
//     omega + noise (sigma_wheel_w, large: rpm over-reports turning when wheels slip);
//   GPS (about 1 Hz): [x + b_e, y + b_n] with sigma_gps_m, Mahalanobis-gated (chi2 2 dof,
//     gate_chi2_gps); a gated fix is counted and not used;
//   compass (about 1 Hz): theta + b_c (angle residual wrapped) with sigma_compass_rad, gated
//     with gate_chi2_compass (1 dof).
// Measurements are applied at the grid sample nearest in time (at most half a step away; others
// are skipped and counted), several at one sample in time order. Robustness: after
// gate_reset_after consecutive gated readings of one sensor the filter assumes it has lost
// track, adds the squared residual to the variance of the position (GPS) or heading (compass)
// and uses the reading (counted as a reset and as used).
// Initial state, at the first grid sample: position from the first fix, heading from the first
// heading reading, v = omega = 0, biases 0, with the prior sigmas below; the position and heading
// priors are correlated with the bias priors as the readings imply (reading = state + bias:
// cov(x, b_e) = cov(y, b_n) = -gps_bias_sigma_m^2, cov(theta, b_c) = -prior_compass_bias_rad^2,
// each capped so that the prior stays positive semi-definite). The two readings are consumed by
// the initialization (not applied again). When the first fix or heading comes after the first
// grid sample (a segment that starts during a GPS gap, a compass on its own phase), it is carried
// back to the first sample by dead-reckoning the wheel odometry (the commands where the wheels
// are unknown), and the prior variance grows with the dead-reckoned turn and distance; so the
// track still has one sample per grid sample.
// Paper variant (SmootherParams::Paper(), estimate_biases = false): the paper's "bidirectional
// EKF to fuse raw actions with wheel speed measurements, GPS location, and compass heading"
// (MBRA/LogoNav, section on data processing) as a plain EKF + RTS: the same state layout, process
// model, noise sigmas and code, but the three bias states are pinned at exactly 0 (zero prior
// variance, zero process noise, so every gain on them is 0: a 5-state EKF over x, y, theta, v,
// omega), and no robustness beyond a plain EKF: no Mahalanobis gates (both gates +infinity), no
// gate resets. Kept alike on purpose, so the two differ only in the bias states and the gating:
// the same filtered input (the filter stage's sentinel and speed-gate repairs come before both),
// the same initialization from the first fix and heading (dead-reckoned back when late), the same
// measurement placement. Its track's bias columns are 0 with variance 0.
// Units are SI throughout. Covariances are kept exactly symmetric positive semi-definite: a
// scalar update is P - (P h')(P h')' / (h P h' + r), applied as P - g g' (the Joseph form's
// result for the optimal gain, without its terms that hold only rounding), and the prediction
// and the RTS covariance are computed on one triangle and mirrored; the RTS gain comes from a
// solve with the prediction's L D L' factors (Cholesky's without the square roots; Eigen's
// pivoting LDLT where the prediction is not numerically positive definite), not an inverse.
// Cost: the per-step code uses fixed-size storage and allocates nothing (each call allocates its
// track and, for SmoothSegment, 152 bytes a step that the RTS pass reads back: the prediction's
// mean and Jacobian; the predicted covariance is recomputed, bit for bit, not stored).
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "common/geodesy.h"
#include "common/se2.h"
#include "pipeline/filter.h"
#include "pipeline/table.h"

namespace erz::pipeline {

inline constexpr int kStateDim = 8;
using State = Eigen::Matrix<double, kStateDim, 1>;
using StateCov = Eigen::Matrix<double, kStateDim, kStateDim>;
enum StateIndex { kX = 0, kY, kTheta, kV, kOmega, kCompassBias, kGpsBiasE, kGpsBiasN };

struct SmootherParams {
  // The smooth stage's version: bump when any default below changes or the stage's output does
  // (2: the stage also writes the paper variant's track, table "track_paper").
  static constexpr int kVersion = 2;
  // Command scale (the ERZ's nominal top speeds; each rover's true gain differs).
  double max_linear_mps = 0.9;
  double max_angular_rps = 1.6;
  double tau_s = 0.5;            // response of v, omega to the command (latency folded in)
  double sigma_accel = 0.8;      // m/s^2, process noise on v
  double sigma_alpha = 2.0;      // rad/s^2, process noise on omega
  double sigma_pose_walk = 0.02;  // m/sqrt(s), small extra noise on x, y (slip, bumps)
  double sigma_compass_bias_walk = 0.002;  // rad/sqrt(s)
  double gps_bias_sigma_m = 3.0;
  double gps_bias_tau_s = 120.0;
  double sigma_wheel_v = 0.05;   // m/s
  double sigma_wheel_w = 0.35;   // rad/s
  double sigma_gps_m = 1.5;
  double sigma_compass_rad = 0.07;  // about 4 degrees
  double gate_chi2_gps = 13.8;      // 99.9 % for 2 dof
  double gate_chi2_compass = 10.8;  // 99.9 % for 1 dof (either gate: +infinity disables it)
  int gate_reset_after = 15;  // consecutive gated readings that trigger a reset; 0: never
  // Prior sigmas.
  double prior_pos_m = 5.0;
  double prior_theta_rad = 0.6;
  double prior_v = 0.5, prior_omega = 0.5;
  double prior_compass_bias_rad = 0.5;  // compasses are off by up to about 25 degrees
  // false: the paper variant's model, biases pinned at 0 (see the file comment); the bias sigmas
  // above are then unused.
  bool estimate_biases = true;
  // The paper variant: these defaults with estimate_biases = false, both gates +infinity and
  // gate_reset_after = 0.
  static SmootherParams Paper();
  // Every field and "version".
  nlohmann::json ToJson() const;
  // Throws std::invalid_argument naming the field: non-finite values, max speeds, time constants,
  // measurement and prior sigmas not > 0, process sigmas < 0, gates not > 0, gate_reset_after < 0.
  void Validate() const;
};

struct TrackSample {
  double t_unix_s = 0;
  State x = State::Zero();
  StateCov P = StateCov::Identity();
};

struct SmootherStats {
  int gps_used = 0, gps_gated = 0, gps_resets = 0;  // the initializing fix counts as used
  int compass_used = 0, compass_gated = 0, compass_resets = 0;
  int wheel_used = 0;  // samples with a wheel speed (v or omega)
  int skipped = 0;     // fixes/readings non-finite or more than half a step from every sample
  nlohmann::json ToJson() const;
};

struct Track {
  std::vector<TrackSample> samples;  // one per grid sample of the segment
  SmootherStats stats;
};

// The forward EKF alone (filtered estimates). A segment without a usable GPS fix or without any
// usable heading reading gives an empty track (stats still count what was skipped). Commands that
// are not finite count as 0; commands are clipped to [-1, 1]. Deterministic. Throws
// std::invalid_argument for bad params or a malformed segment (grid vectors of different lengths,
// times not finite or not strictly increasing).
Track ForwardFilter(const FilteredSegment& segment, const SmootherParams& params = {});
// Forward EKF then RTS backward pass (smoothed estimates); empty and throwing as ForwardFilter.
Track SmoothSegment(const FilteredSegment& segment, const SmootherParams& params = {});

// A track point as later stages read it back.
struct TrackPoint {
  double t_unix_s = 0;
  int segment = 0;
  Pose2 pose;         // local ENU frame
  double v_mps = 0, w_rps = 0;
};

// Stage output: one table "track" (ours), one table "track_paper" (the paper variant's, the same
// columns; kPaperTrackTable) over all segments with columns
//   t (unix s), segment, x_m, y_m, heading_rad, v_mps, w_rps, compass_bias_rad, gps_bias_e_m,
//   gps_bias_n_m, lat, lon, heading_cw_deg (like the SDK's orientation, 0-360),
//   var_x, cov_xy, var_y, cov_x_heading, cov_y_heading, var_heading, var_v, var_w,
//   var_compass_bias, var_gps_bias_e, var_gps_bias_n
// and a table "origin" (lat, lon) of the local frame. `segment` is the index in per_segment (an
// empty track contributes no rows). EncodeTrack writes "track" and "origin"; the stage adds the
// paper variant's table with EncodePaperTrack. Throws std::invalid_argument for an invalid origin.
inline constexpr const char* kPaperTrackTable = "track_paper";
Tables EncodeTrack(const std::vector<Track>& per_segment, const geo::LatLon& origin);
// Adds table kPaperTrackTable (the paper variant's tracks, same columns) to `tables`.
void EncodePaperTrack(const std::vector<Track>& per_segment, const geo::LatLon& origin,
                      Tables& tables);
// The points of table `table` ("track", or kPaperTrackTable), in row order. Throws
// std::invalid_argument when the table or one of the columns t, segment, x_m, y_m, heading_rad,
// v_mps, w_rps is missing, the columns differ in length, a value is not finite, a segment is not
// a non-negative integer, or times within a segment do not strictly increase.
std::vector<TrackPoint> DecodeTrackPoints(const Tables& tables,
                                          const std::string& table = "track");

namespace internal {

// One process-model step over dt_s from x with the normalized commands (already clipped): the
// predicted mean (theta wrapped) and, when F is given, its Jacobian d f / d x (analytic; the
// tests check it against numeric differentiation).
State ProcessStep(const State& x, double linear, double angular, double dt_s,
                  const SmootherParams& params, StateCov* F = nullptr);
// F P F' for a symmetric P and F from ProcessStep, exploiting F's sparsity (the identity but for
// the entries ProcessStep sets); exactly symmetric (one triangle computed, then mirrored).
StateCov PropagateCovariance(const StateCov& F, const StateCov& P);
// The discrete process noise of one step (diagonal).
StateCov ProcessNoise(double dt_s, const SmootherParams& params);

}  // namespace internal

}  // namespace erz::pipeline
