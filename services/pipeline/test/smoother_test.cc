// Tests of the EKF/RTS smoother on synthetic ground truth: filter consistency (NEES) on data drawn
// from the filter's own model, GPS gating, smoother vs filter, accuracy on simulator-like data
// (delay, gain error, slip, biased sensors), the analytic Jacobian, the track table, determinism.
#include "pipeline/smoother.h"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <cmath>
#include <cstring>
#include <iostream>
#include <limits>
#include <numbers>
#include <random>
#include <stdexcept>
#include <vector>

#include "common/random.h"

namespace erz::pipeline::smoother_test {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kDt = 0.1;
constexpr double kT0 = 1.7e9;
constexpr double kDeg = kPi / 180.0;

using rnd::Chance;
using rnd::Gauss;
using rnd::MixSeed;
using rnd::Uniform;

// A segment and the truth behind it, in the filter's state layout at every grid sample.
struct Scenario {
  FilteredSegment seg;
  std::vector<State> truth;
  std::vector<Eigen::Vector2d> fix_truth;  // true position at each fix's time
  std::vector<bool> fix_jumped;
  double compass_bias_rad = 0;  // ENU: reading = theta + bias
};

FilteredSegment EmptyGrid(std::size_t n) {
  FilteredSegment s;
  for (std::size_t k = 0; k < n; ++k) s.t_unix_s.push_back(kT0 + kDt * static_cast<double>(k));
  s.linear.assign(n, 0.0);
  s.angular.assign(n, 0.0);
  s.wheel_v_mps.assign(n, std::numeric_limits<double>::quiet_NaN());
  s.wheel_w_rps.assign(n, std::numeric_limits<double>::quiet_NaN());
  return s;
}

// Smooth random driving commands: mostly forward, turns of either sign, a few stops; targets
// change every 2-6 s and the commands ramp toward them.
void SmoothCommands(std::mt19937_64& rng, FilteredSegment& s) {
  double lin = 0, ang = 0, target_lin = 0, target_ang = 0, until = 0;
  for (std::size_t k = 0; k < s.t_unix_s.size(); ++k) {
    const double t = kDt * static_cast<double>(k);
    if (t >= until) {
      target_lin = Chance(rng, 0.1) ? 0.0 : Uniform(rng, 0.4, 1.0);
      target_ang = Chance(rng, 0.4) ? 0.0 : Uniform(rng, -0.7, 0.7);
      until = t + Uniform(rng, 2.0, 6.0);
    }
    lin += std::clamp(target_lin - lin, -0.6 * kDt, 0.6 * kDt);
    ang += std::clamp(target_ang - ang, -1.0 * kDt, 1.0 * kDt);
    s.linear[k] = lin;
    s.angular[k] = ang;
  }
}

// Truth and sensors drawn exactly from the filter's model and noise (GPS and compass at 1 Hz on
// the grid, wheels at 10 Hz, the initial state from the prior).
Scenario ModelScenario(std::uint64_t seed, double duration_s, const SmootherParams& p) {
  std::mt19937_64 cmd(MixSeed(seed, 1, 1)), proc(MixSeed(seed, 1, 2)), meas(MixSeed(seed, 1, 3));
  const auto n = static_cast<std::size_t>(std::lround(duration_s / kDt)) + 1;
  Scenario sc;
  sc.seg = EmptyGrid(n);
  SmoothCommands(cmd, sc.seg);
  State x;
  x << 0, 0, Uniform(proc, -kPi, kPi), Gauss(proc, p.prior_v), Gauss(proc, p.prior_omega),
      Gauss(proc, p.prior_compass_bias_rad), Gauss(proc, p.gps_bias_sigma_m),
      Gauss(proc, p.gps_bias_sigma_m);
  const State q_sigma = internal::ProcessNoise(kDt, p).diagonal().cwiseSqrt();
  for (std::size_t k = 0; k < n; ++k) {
    sc.truth.push_back(x);
    const double t = sc.seg.t_unix_s[k];
    sc.seg.wheel_v_mps[k] = x[kV] + Gauss(meas, p.sigma_wheel_v);
    sc.seg.wheel_w_rps[k] = x[kOmega] + Gauss(meas, p.sigma_wheel_w);
    if (k % 10 == 0) {
      sc.seg.gps.push_back({t, x[kX] + x[kGpsBiasE] + Gauss(meas, p.sigma_gps_m),
                            x[kY] + x[kGpsBiasN] + Gauss(meas, p.sigma_gps_m)});
      sc.fix_truth.emplace_back(x[kX], x[kY]);
      sc.fix_jumped.push_back(false);
      sc.seg.heading.push_back(
          {t, WrapAngle(x[kTheta] + x[kCompassBias] + Gauss(meas, p.sigma_compass_rad))});
    }
    State noise;
    for (int i = 0; i < kStateDim; ++i) noise[i] = Gauss(proc, q_sigma[i]);
    x = internal::ProcessStep(x, sc.seg.linear[k], sc.seg.angular[k], kDt, p) + noise;
    x[kTheta] = WrapAngle(x[kTheta]);
  }
  sc.compass_bias_rad = sc.truth.back()[kCompassBias];
  return sc;
}

struct SimOptions {
  double duration_s = 600;
  double jump_per_s = 0;      // rate of 20-50 m GPS jumps lasting 2-8 s
  double dropout_per_s = 0;   // rate of 3-15 s GPS dropouts
  double gps_start_s = -1;    // first fix; < 0: uniform in [0, 1) s
  double shift_after_s = -1;  // from then on every fix is 30 m east (a re-anchored GPS)
  bool wheels = true;
};

// Simulator-like data (sim/rover.cc): per-rover command latency, deadband, motor gain, steering
// bias, motor lag and slip in turns (the wheels over-report turning); GPS about 1 Hz with white
// noise, a Gauss-Markov bias and optional jumps and dropouts; a biased, noisy compass about 1 Hz
// on its own phase. Physics at 100 Hz, the grid at 10 Hz. Each purpose draws from its own
// stream, so switching jumps on changes nothing else.
Scenario SimScenario(std::uint64_t seed, const SimOptions& opt = {}) {
  std::mt19937_64 rover(MixSeed(seed, 2, 1)), cmd(MixSeed(seed, 2, 2)), gps(MixSeed(seed, 2, 3)),
      jumps(MixSeed(seed, 2, 4)), compass(MixSeed(seed, 2, 5)), wheel(MixSeed(seed, 2, 6));
  const double max_lin = Uniform(rover, 0.8, 1.0), max_ang = Uniform(rover, 1.4, 1.8);
  const double gain = Uniform(rover, 0.8, 1.15), steer_bias = Uniform(rover, -0.06, 0.06);
  const double latency = Uniform(rover, 0.3, 1.3), motor_tau = 0.15, deadband = 0.08;
  const double slip = Uniform(rover, 0.15, 0.35);
  const double compass_bias = Uniform(rover, -25.0, 25.0) * kDeg;
  const double compass_noise = Uniform(rover, 2.0, 4.0) * kDeg;
  const double gps_noise = 1.2, gps_bias_sigma = 3.0, gps_bias_tau = 120.0;

  const auto n = static_cast<std::size_t>(std::lround(opt.duration_s / kDt)) + 1;
  Scenario sc;
  sc.seg = EmptyGrid(n);
  sc.compass_bias_rad = compass_bias;
  SmoothCommands(cmd, sc.seg);

  Pose2 pose{Uniform(rover, -50, 50), Uniform(rover, -50, 50), Uniform(rover, -kPi, kPi)};
  double wheel_v = 0, wheel_w = 0, v = 0, w = 0;
  Eigen::Vector2d bias(rnd::GaussPair(gps, gps_bias_sigma).data());
  Eigen::Vector2d jump(0, 0);
  double jump_until = -1, dropout_until = -1, last_gps = 0;
  double next_gps = opt.gps_start_s >= 0 ? opt.gps_start_s : Uniform(gps, 0.0, 1.0);
  double next_compass = Uniform(compass, 0.3, 1.0);
  constexpr int kSub = 10;
  constexpr double h = kDt / kSub;
  const std::size_t last = (n - 1) * kSub;
  for (std::size_t i = 0; i <= last; ++i) {
    const double t = h * static_cast<double>(i);
    if (i % kSub == 0) {
      const std::size_t k = i / kSub;
      State x;
      x << pose.x_m, pose.y_m, pose.theta_rad, v, w, compass_bias, bias.x(), bias.y();
      sc.truth.push_back(x);
      if (opt.wheels) {
        // One draw per statement (common/random.h): gain, then offset.
        double gain = wheel_v == 0 ? 0 : Gauss(wheel, 0.01);
        sc.seg.wheel_v_mps[k] = wheel_v == 0 ? 0 : wheel_v * (1 + gain) + Gauss(wheel, 0.003);
        gain = wheel_w == 0 ? 0 : Gauss(wheel, 0.01);
        sc.seg.wheel_w_rps[k] = wheel_w == 0 ? 0 : wheel_w * (1 + gain) + Gauss(wheel, 0.02);
      }
    }
    if (t >= next_gps - 1e-9) {
      const double dt = t - last_gps;
      last_gps = t;
      const double decay = std::exp(-dt / gps_bias_tau);
      const double kick = gps_bias_sigma * std::sqrt(1 - decay * decay);
      bias = decay * bias + Eigen::Vector2d(rnd::GaussPair(gps, kick).data());
      if (opt.jump_per_s > 0 && t >= jump_until && Chance(jumps, opt.jump_per_s * dt)) {
        const double r = Uniform(jumps, 20, 50), a = Uniform(jumps, -kPi, kPi);
        jump = {r * std::cos(a), r * std::sin(a)};
        jump_until = t + Uniform(jumps, 2, 8);
      }
      if (opt.dropout_per_s > 0 && t >= dropout_until && Chance(jumps, opt.dropout_per_s * dt)) {
        dropout_until = t + Uniform(jumps, 3, 15);
      }
      const Eigen::Vector2d noise(rnd::GaussPair(gps, gps_noise).data());
      if (t >= dropout_until) {
        Eigen::Vector2d p = pose.translation() + bias + noise;
        const bool jumped = t < jump_until;
        if (jumped) p += jump;
        if (opt.shift_after_s >= 0 && t >= opt.shift_after_s) p.x() += 30;
        sc.seg.gps.push_back({kT0 + t, p.x(), p.y()});
        sc.fix_truth.push_back(pose.translation());
        sc.fix_jumped.push_back(jumped);
      }
      next_gps = t + 1.0 + Uniform(gps, -0.05, 0.05);
    }
    if (t >= next_compass - 1e-9) {
      sc.seg.heading.push_back(
          {kT0 + t, WrapAngle(pose.theta_rad + compass_bias + Gauss(compass, compass_noise))});
      next_compass = t + 1.0 + Uniform(compass, -0.05, 0.05);
    }
    if (i == last) break;
    // Physics over one substep, as the simulator does it.
    const auto j = static_cast<long>(std::floor((t - latency) / kDt + 1e-9));
    const double c_lin = j >= 0 ? sc.seg.linear[static_cast<std::size_t>(j)] : 0.0;
    const double c_ang = j >= 0 ? sc.seg.angular[static_cast<std::size_t>(j)] : 0.0;
    const double lin = std::abs(c_lin) < deadband ? 0.0 : c_lin;
    double ang = std::abs(c_ang) < deadband ? 0.0 : c_ang;
    if (lin != 0.0 || ang != 0.0) ang += steer_bias;
    const double v_target = std::clamp(gain * lin * max_lin, -max_lin, max_lin);
    const double w_target = std::clamp(gain * ang * max_ang, -max_ang, max_ang);
    const double alpha = 1.0 - std::exp(-h / motor_tau);
    wheel_v += alpha * (v_target - wheel_v);
    wheel_w += alpha * (w_target - wheel_w);
    if (v_target == 0.0 && std::abs(wheel_v) < 1e-4) wheel_v = 0.0;
    if (w_target == 0.0 && std::abs(wheel_w) < 1e-4) wheel_w = 0.0;
    const double turn_frac = std::min(1.0, std::abs(wheel_w) / max_ang);
    v = wheel_v;
    w = wheel_w * (1.0 - slip * turn_frac);
    pose = IntegrateUnicycle(pose, v, w, h);
  }
  return sc;
}

double PositionRmse(const Track& track, const Scenario& sc, std::size_t from = 0,
                    std::size_t to = std::numeric_limits<std::size_t>::max()) {
  double sum = 0;
  std::size_t n = 0;
  const std::size_t end = std::min({to, track.samples.size(), sc.truth.size()});
  for (std::size_t k = from; k < end; ++k, ++n) {
    const State& x = track.samples[k].x;
    sum += std::pow(x[kX] - sc.truth[k][kX], 2) + std::pow(x[kY] - sc.truth[k][kY], 2);
  }
  return std::sqrt(sum / static_cast<double>(n));
}

double HeadingRmseDeg(const Track& track, const Scenario& sc, std::size_t from = 0) {
  double sum = 0;
  std::size_t n = 0;
  for (std::size_t k = from; k < track.samples.size(); ++k, ++n) {
    sum += std::pow(WrapAngle(track.samples[k].x[kTheta] - sc.truth[k][kTheta]), 2);
  }
  return std::sqrt(sum / static_cast<double>(n)) / kDeg;
}

// Relative motion as labels use it: the displacement over `steps` samples in the frame of the
// first pose, estimate against truth (RMSE, m). Insensitive to the unobservable GPS bias.
double RelativeRmse(const Track& track, const Scenario& sc, std::size_t steps = 27) {
  double sum = 0;
  std::size_t n = 0;
  for (std::size_t k = 0; k + steps < track.samples.size(); k += 5, ++n) {
    const auto rel = [&](const State& a, const State& b) {
      return Pose2{a[kX], a[kY], a[kTheta]}.Inverse().Apply({b[kX], b[kY]});
    };
    sum += (rel(track.samples[k].x, track.samples[k + steps].x) -
            rel(sc.truth[k], sc.truth[k + steps]))
               .squaredNorm();
  }
  return std::sqrt(sum / static_cast<double>(n));
}

// Raw GPS against the truth at each fix's time (jumps included, as the sensor said).
double RawGpsRmse(const Scenario& sc) {
  double sum = 0;
  for (std::size_t i = 0; i < sc.seg.gps.size(); ++i) {
    sum += (Eigen::Vector2d(sc.seg.gps[i].east_m, sc.seg.gps[i].north_m) - sc.fix_truth[i])
               .squaredNorm();
  }
  return std::sqrt(sum / static_cast<double>(sc.seg.gps.size()));
}

double PoseNees(const TrackSample& s, const State& truth) {
  const Eigen::Vector3d e(s.x[kX] - truth[kX], s.x[kY] - truth[kY],
                          WrapAngle(s.x[kTheta] - truth[kTheta]));
  const Eigen::Matrix3d P = s.P.topLeftCorner<3, 3>();
  return e.dot(P.llt().solve(e));
}

// Chi-square quantile (Wilson-Hilferty; good to a fraction of a percent above 30 dof).
double Chi2Quantile(double dof, double z) {
  const double a = 2.0 / (9.0 * dof);
  return dof * std::pow(1.0 - a + z * std::sqrt(a), 3);
}

// Finite, symmetric, non-negative variances everywhere; positive semi-definite at every 25th
// sample (an eigen-decomposition per sample is slow in unoptimized builds).
void ExpectValidCovariances(const Track& track) {
  for (std::size_t k = 0; k < track.samples.size(); ++k) {
    const TrackSample& s = track.samples[k];
    ASSERT_TRUE(s.x.allFinite()) << k;
    ASSERT_TRUE(s.P.allFinite()) << k;
    ASSERT_EQ(s.P, s.P.transpose()) << k;
    ASSERT_GT(s.P.diagonal().minCoeff(), 0.0) << k;
    if (k % 25 == 0) {
      ASSERT_GT(Eigen::SelfAdjointEigenSolver<StateCov>(s.P).eigenvalues().minCoeff(),
                -1e-12 * s.P.trace())
          << k;
    }
  }
}

// (1) Consistency on data drawn from the filter's own model. NEES averaged over time (every 2 s
// after a warm-up) within each run, then over the runs: the pose (3 dof) and the full state
// (8 dof). The bounds are the 95 % interval of the mean of kRuns chi-square draws: a time average
// within a run varies no more than one draw (its samples are correlated, not independent), so these
// bounds are conservative for a consistent filter, while one over- or under-confident by a factor
// of 1.3 in variance falls outside them.
struct NeesResult {
  double pose[2] = {0, 0}, full[2] = {0, 0};  // forward, smoothed
};

// Mean NEES over `runs` model scenarios drawn with `truth` and estimated with `filter`.
NeesResult MeanNees(const SmootherParams& truth, const SmootherParams& filter, int runs,
                    bool smooth) {
  constexpr double kDuration = 60, kWarmup = 20;
  NeesResult r;
  for (int run = 0; run < runs; ++run) {
    const Scenario sc = ModelScenario(100 + static_cast<std::uint64_t>(run), kDuration, truth);
    const Track tracks[2] = {ForwardFilter(sc.seg, filter),
                             smooth ? SmoothSegment(sc.seg, filter) : Track{}};
    for (int w = 0; w < (smooth ? 2 : 1); ++w) {
      EXPECT_EQ(tracks[w].samples.size(), sc.truth.size());
      double pose = 0, full = 0;
      std::size_t n = 0;
      // Every 2 s: neighbouring samples add little, and each costs two solves.
      for (auto k = static_cast<std::size_t>(kWarmup / kDt); k < sc.truth.size(); k += 20, ++n) {
        const TrackSample& s = tracks[w].samples[k];
        pose += PoseNees(s, sc.truth[k]);
        State e = s.x - sc.truth[k];
        e[kTheta] = WrapAngle(e[kTheta]);
        full += e.dot(s.P.llt().solve(e));
      }
      r.pose[w] += pose / static_cast<double>(n) / runs;
      r.full[w] += full / static_cast<double>(n) / runs;
    }
  }
  return r;
}

TEST(SmootherTest, ForwardAndSmoothedNeesWithinChiSquareBounds) {
  const SmootherParams params;
  constexpr int kRuns = 100;
  const NeesResult r = MeanNees(params, params, kRuns, true);
  for (int w = 0; w < 2; ++w) {
    const char* name = w == 0 ? "forward" : "smoothed";
    for (const double dof : {3.0, 8.0}) {
      const double mean = dof == 3.0 ? r.pose[w] : r.full[w];
      const double lo = Chi2Quantile(dof * kRuns, -1.959964) / kRuns;
      const double hi = Chi2Quantile(dof * kRuns, 1.959964) / kRuns;
      std::cout << name << " NEES (" << dof << " dof) " << mean << ", 95% bounds [" << lo << ", "
                << hi << "]\n";
      RecordProperty(std::string(name) + "_nees_" + std::to_string(static_cast<int>(dof)),
                     std::to_string(mean));
      EXPECT_GT(mean, lo) << name << ", " << dof << " dof";
      EXPECT_LT(mean, hi) << name << ", " << dof << " dof";
    }
  }

  // The check has teeth: a filter that believes every noise twice as large (4x the variance) as
  // it is, or half as large, is far outside the bounds.
  constexpr int kControlRuns = 20;
  const double lo = Chi2Quantile(3.0 * kControlRuns, -1.959964) / kControlRuns;
  const double hi = Chi2Quantile(3.0 * kControlRuns, 1.959964) / kControlRuns;
  for (const double scale : {2.0, 0.5}) {
    SmootherParams mistuned = params;
    for (double* sigma :
         {&mistuned.sigma_accel, &mistuned.sigma_alpha, &mistuned.sigma_pose_walk,
          &mistuned.sigma_compass_bias_walk, &mistuned.gps_bias_sigma_m, &mistuned.sigma_wheel_v,
          &mistuned.sigma_wheel_w, &mistuned.sigma_gps_m, &mistuned.sigma_compass_rad}) {
      *sigma *= scale;
    }
    const double nees = MeanNees(params, mistuned, kControlRuns, false).pose[0];
    std::cout << "forward NEES with every sigma x" << scale << ": " << nees << "\n";
    if (scale > 1) {
      EXPECT_LT(nees, lo);
    } else {
      EXPECT_GT(nees, hi);
    }
  }
}

// (2) Gating: 20-50 m jumps are gated and leave the track as good as without them; with the
// gate off they pull it away.
TEST(SmootherTest, GatesGpsJumps) {
  SimOptions clean_opt, jump_opt;
  jump_opt.jump_per_s = 1.0 / 40;
  const Scenario clean = SimScenario(7, clean_opt);
  const Scenario jumped = SimScenario(7, jump_opt);
  int n_jumped = 0;
  for (bool j : jumped.fix_jumped) n_jumped += j ? 1 : 0;
  ASSERT_GE(n_jumped, 30);

  SmootherParams no_gate;
  no_gate.gate_chi2_gps = std::numeric_limits<double>::infinity();
  const Track ref = SmoothSegment(clean.seg);
  const Track gated = SmoothSegment(jumped.seg);
  const Track ungated = SmoothSegment(jumped.seg, no_gate);
  const double rmse_ref = PositionRmse(ref, clean), rmse_gated = PositionRmse(gated, jumped),
               rmse_ungated = PositionRmse(ungated, jumped);
  std::cout << "jumps: " << n_jumped << " jumped of " << jumped.seg.gps.size() << " fixes, gated "
            << gated.stats.gps_gated << " (clean data: " << ref.stats.gps_gated
            << "); position RMSE clean " << rmse_ref << " m, gated " << rmse_gated
            << " m, gate off " << rmse_ungated << " m, raw GPS " << RawGpsRmse(jumped) << " m\n";
  EXPECT_GE(gated.stats.gps_gated, n_jumped * 9 / 10);
  EXPECT_LE(gated.stats.gps_gated, n_jumped + static_cast<int>(jumped.seg.gps.size()) / 50);
  EXPECT_LE(ref.stats.gps_gated, static_cast<int>(clean.seg.gps.size()) / 50);
  EXPECT_EQ(gated.stats.gps_used + gated.stats.gps_gated, static_cast<int>(jumped.seg.gps.size()));
  EXPECT_EQ(ungated.stats.gps_gated, 0);
  EXPECT_LT(rmse_gated, 1.2 * rmse_ref);
  EXPECT_GT(rmse_ungated, 1.5 * rmse_gated);
}

// A GPS that moves for good (re-anchored) is followed after gate_reset_after gated fixes.
TEST(SmootherTest, ResetsAfterPersistentGpsShift) {
  SimOptions opt;
  opt.duration_s = 240;
  opt.shift_after_s = 120;
  const Scenario sc = SimScenario(11, opt);
  const Track track = ForwardFilter(sc.seg);
  EXPECT_GE(track.stats.gps_resets, 1);
  EXPECT_LE(track.stats.gps_gated, 2 * SmootherParams{}.gate_reset_after);
  // By the end the estimate of position + GPS bias follows the shifted fixes.
  const State& x = track.samples.back().x;
  const State& truth = sc.truth.back();
  const Eigen::Vector2d seen(x[kX] + x[kGpsBiasE], x[kY] + x[kGpsBiasN]);
  const Eigen::Vector2d expected(truth[kX] + truth[kGpsBiasE] + 30, truth[kY] + truth[kGpsBiasN]);
  EXPECT_LT((seen - expected).norm(), 4.0);
  ExpectValidCovariances(track);
}

// (3) The RTS pass beats the forward filter on the same data, model-exact and simulator-like.
// Absolute position is compared pooled over the runs: it is dominated by the GPS bias, which no
// filter can tell from the position, so on a single run the smoother may lose a little there.
TEST(SmootherTest, SmootherBeatsForwardFilter) {
  const SmootherParams params;
  for (bool sim_like : {false, true}) {
    double forward_sq = 0, smooth_sq = 0;
    for (std::uint64_t seed : {31u, 32u, 33u}) {
      const Scenario sc = sim_like ? SimScenario(seed) : ModelScenario(seed, 300, params);
      const Track f = ForwardFilter(sc.seg, params), s = SmoothSegment(sc.seg, params);
      const double fp = PositionRmse(f, sc), sp = PositionRmse(s, sc);
      const double fh = HeadingRmseDeg(f, sc), sh = HeadingRmseDeg(s, sc);
      const double fr = RelativeRmse(f, sc), sr = RelativeRmse(s, sc);
      std::cout << (sim_like ? "sim-like" : "model") << " data seed " << seed
                << ": position RMSE forward " << fp << " m, smoothed " << sp
                << " m; heading RMSE forward " << fh << " deg, smoothed " << sh
                << " deg; 2.7 s displacement RMSE forward " << fr << " m, smoothed " << sr
                << " m\n";
      forward_sq += fp * fp;
      smooth_sq += sp * sp;
      EXPECT_LT(sh, 0.8 * fh);
      EXPECT_LT(sr, 0.8 * fr);
      // The last sample is where both passes agree.
      EXPECT_EQ(s.samples.back().x, f.samples.back().x);
      EXPECT_EQ(s.samples.back().P, f.samples.back().P);
    }
    EXPECT_LT(smooth_sq, forward_sq);
  }
}

// (4) Simulator-like data: the track is closer to the truth than the raw GPS, the heading closer
// than the raw compass, and the compass bias is learned.
TEST(SmootherTest, BeatsRawSensorsAndLearnsCompassBias) {
  for (std::uint64_t seed : {41u, 42u, 43u, 44u}) {
    SimOptions opt;
    opt.dropout_per_s = 1.0 / 400;
    const Scenario sc = SimScenario(seed, opt);
    const Track f = ForwardFilter(sc.seg), s = SmoothSegment(sc.seg);
    ExpectValidCovariances(s);
    const double raw = RawGpsRmse(sc);
    const double fp = PositionRmse(f, sc), sp = PositionRmse(s, sc);
    double compass_sq = 0;
    for (const HeadingReading& h : sc.seg.heading) {
      const auto k = static_cast<std::size_t>(std::lround((h.t_unix_s - kT0) / kDt));
      compass_sq += std::pow(WrapAngle(h.heading_rad - sc.truth[k][kTheta]), 2);
    }
    const double compass_rmse =
        std::sqrt(compass_sq / static_cast<double>(sc.seg.heading.size())) / kDeg;
    const double heading = HeadingRmseDeg(s, sc);
    const double bias_err_f =
        WrapAngle(f.samples.back().x[kCompassBias] - sc.compass_bias_rad) / kDeg;
    const double bias_err_s =
        WrapAngle(s.samples[s.samples.size() / 2].x[kCompassBias] - sc.compass_bias_rad) / kDeg;
    std::cout << "sim-like seed " << seed << ": raw GPS RMSE " << raw << " m, forward " << fp
              << " m, smoothed " << sp << " m; compass RMSE " << compass_rmse
              << " deg, smoothed heading " << heading << " deg; compass bias "
              << sc.compass_bias_rad / kDeg << " deg, error forward (end) " << bias_err_f
              << " deg, smoothed (middle) " << bias_err_s << " deg\n";
    EXPECT_LT(fp, raw);
    EXPECT_LT(sp, raw);
    EXPECT_LT(heading, compass_rmse);
    EXPECT_LT(std::abs(bias_err_f), 5.0);
    EXPECT_LT(std::abs(bias_err_s), 5.0);
  }
}

// The first fix 15 s and the first heading 0.3-1 s after the segment starts: the track still
// covers every sample and is good from the start.
TEST(SmootherTest, LateFirstFixIsCarriedBack) {
  SimOptions opt;
  opt.duration_s = 120;
  opt.gps_start_s = 15;
  const Scenario sc = SimScenario(51, opt);
  ASSERT_GT(sc.seg.gps.front().t_unix_s - kT0, 14.9);
  ASSERT_GT(sc.seg.heading.front().t_unix_s - kT0, 0.25);
  const Track s = SmoothSegment(sc.seg);
  ASSERT_EQ(s.samples.size(), sc.seg.t_unix_s.size());
  ExpectValidCovariances(s);
  const double early = PositionRmse(s, sc, 0, 150);
  const double all = PositionRmse(s, sc);
  std::cout << "late first fix: position RMSE first 15 s " << early << " m, whole " << all
            << " m\n";
  EXPECT_LT(early, 8.0);
  EXPECT_LT(all, RawGpsRmse(sc));

  // Without wheel odometry the commands stand in for dead reckoning.
  opt.wheels = false;
  const Scenario blind = SimScenario(51, opt);
  const Track b = SmoothSegment(blind.seg);
  ASSERT_EQ(b.samples.size(), blind.seg.t_unix_s.size());
  ExpectValidCovariances(b);
  EXPECT_EQ(b.stats.wheel_used, 0);
}

// A textbook EKF + RTS written from smoother.h's documented model with dense Eigen algebra
// (joint updates, Joseph form, RTS with an explicit inverse), for segments whose fixes and
// headings lie on the grid, the first of each at sample 0, and gates off. Without bias states
// (the paper variant) it is the 5-state filter: the bias prior is 0 and the RTS inverse is taken
// of the 5 x 5 pose-and-velocity block only.
struct ReferenceResult {
  std::vector<State> x_filt, x_smooth;
  std::vector<StateCov> P_filt, P_smooth;
};
ReferenceResult ReferenceEkfRts(const FilteredSegment& seg, const SmootherParams& p) {
  const std::size_t n = seg.t_unix_s.size();
  const auto sample_of = [&](double t) {
    return static_cast<std::size_t>(std::lround((t - seg.t_unix_s[0]) / kDt));
  };
  State x = State::Zero();
  x[kX] = seg.gps[0].east_m;
  x[kY] = seg.gps[0].north_m;
  x[kTheta] = seg.heading[0].heading_rad;
  StateCov P = StateCov::Zero();
  const double gb = p.estimate_biases ? p.gps_bias_sigma_m * p.gps_bias_sigma_m : 0.0;
  const double cb = p.estimate_biases ? p.prior_compass_bias_rad * p.prior_compass_bias_rad : 0.0;
  P.diagonal() << p.prior_pos_m * p.prior_pos_m, p.prior_pos_m * p.prior_pos_m,
      p.prior_theta_rad * p.prior_theta_rad, p.prior_v * p.prior_v, p.prior_omega * p.prior_omega,
      cb, gb, gb;
  P(kX, kGpsBiasE) = P(kGpsBiasE, kX) = P(kY, kGpsBiasN) = P(kGpsBiasN, kY) = -gb;
  P(kTheta, kCompassBias) = P(kCompassBias, kTheta) = -cb;

  const auto update = [&](const auto& H, const auto& y, const auto& R) {
    const auto S = (H * P * H.transpose() + R).eval();
    const auto K = (P * H.transpose() * S.inverse()).eval();
    x += K * y;
    x[kTheta] = WrapAngle(x[kTheta]);
    const StateCov A = StateCov::Identity() - K * H;
    P = A * P * A.transpose() + K * R * K.transpose();
  };
  ReferenceResult r;
  std::vector<State> x_pred(n);
  std::vector<StateCov> P_pred(n), F(n);
  std::size_t gi = 1, hi = 1;
  for (std::size_t k = 0; k < n; ++k) {
    x_pred[k] = x;
    P_pred[k] = P;
    Eigen::Matrix<double, 2, kStateDim> Hw = Eigen::Matrix<double, 2, kStateDim>::Zero();
    Hw(0, kV) = Hw(1, kOmega) = 1;
    update(Hw, Eigen::Vector2d(seg.wheel_v_mps[k] - x[kV], seg.wheel_w_rps[k] - x[kOmega]),
           Eigen::Vector2d(p.sigma_wheel_v * p.sigma_wheel_v, p.sigma_wheel_w * p.sigma_wheel_w)
               .asDiagonal()
               .toDenseMatrix());
    for (; gi < seg.gps.size() && sample_of(seg.gps[gi].t_unix_s) == k; ++gi) {
      Eigen::Matrix<double, 2, kStateDim> H = Eigen::Matrix<double, 2, kStateDim>::Zero();
      H(0, kX) = H(0, kGpsBiasE) = H(1, kY) = H(1, kGpsBiasN) = 1;
      update(H,
             Eigen::Vector2d(seg.gps[gi].east_m - x[kX] - x[kGpsBiasE],
                             seg.gps[gi].north_m - x[kY] - x[kGpsBiasN]),
             (p.sigma_gps_m * p.sigma_gps_m * Eigen::Matrix2d::Identity()).eval());
    }
    for (; hi < seg.heading.size() && sample_of(seg.heading[hi].t_unix_s) == k; ++hi) {
      Eigen::Matrix<double, 1, kStateDim> H = Eigen::Matrix<double, 1, kStateDim>::Zero();
      H(0, kTheta) = H(0, kCompassBias) = 1;
      update(H,
             Eigen::Matrix<double, 1, 1>(
                 WrapAngle(seg.heading[hi].heading_rad - x[kTheta] - x[kCompassBias])),
             Eigen::Matrix<double, 1, 1>(p.sigma_compass_rad * p.sigma_compass_rad));
    }
    r.x_filt.push_back(x);
    r.P_filt.push_back(P);
    if (k + 1 == n) break;
    const double dt = seg.t_unix_s[k + 1] - seg.t_unix_s[k];  // not exactly kDt at unix times
    x = internal::ProcessStep(x, seg.linear[k], seg.angular[k], dt, p, &F[k]);
    P = F[k] * P * F[k].transpose() + internal::ProcessNoise(dt, p);
  }
  r.x_smooth = r.x_filt;
  r.P_smooth = r.P_filt;
  for (std::size_t k = n - 1; k-- > 0;) {
    const int m = p.estimate_biases ? kStateDim : kCompassBias;
    StateCov P_inv = StateCov::Zero();
    P_inv.topLeftCorner(m, m) = P_pred[k + 1].topLeftCorner(m, m).inverse();
    const StateCov C = r.P_filt[k] * F[k].transpose() * P_inv;
    State dx = r.x_smooth[k + 1] - x_pred[k + 1];
    dx[kTheta] = WrapAngle(dx[kTheta]);
    r.x_smooth[k] = r.x_filt[k] + C * dx;
    r.x_smooth[k][kTheta] = WrapAngle(r.x_smooth[k][kTheta]);
    r.P_smooth[k] = r.P_filt[k] + C * (r.P_smooth[k + 1] - P_pred[k + 1]) * C.transpose();
  }
  return r;
}

// Max state and relative covariance differences of ForwardFilter/SmoothSegment against the
// textbook filter, on a model scenario drawn with the default parameters.
void ExpectMatchesTextbook(const SmootherParams& p) {
  const Scenario sc = ModelScenario(3, 30, SmootherParams{});
  const ReferenceResult ref = ReferenceEkfRts(sc.seg, p);
  const Track f = ForwardFilter(sc.seg, p), s = SmoothSegment(sc.seg, p);
  ASSERT_EQ(f.samples.size(), ref.x_filt.size());
  ASSERT_EQ(s.samples.size(), ref.x_smooth.size());
  double dx = 0, dP = 0;
  for (std::size_t k = 0; k < ref.x_filt.size(); ++k) {
    for (const auto& [mine, theirs] :
         {std::pair{&f.samples[k], std::pair{&ref.x_filt[k], &ref.P_filt[k]}},
          std::pair{&s.samples[k], std::pair{&ref.x_smooth[k], &ref.P_smooth[k]}}}) {
      State e = mine->x - *theirs.first;
      e[kTheta] = WrapAngle(e[kTheta]);
      dx = std::max(dx, e.cwiseAbs().maxCoeff());
      dP = std::max(dP, (mine->P - *theirs.second).cwiseAbs().maxCoeff() /
                            theirs.second->cwiseAbs().maxCoeff());
    }
  }
  std::cout << "against the textbook EKF/RTS: max state difference " << dx
            << ", max relative covariance difference " << dP << "\n";
  EXPECT_LT(dx, 1e-10);
  EXPECT_LT(dP, 1e-10);
}

TEST(SmootherTest, MatchesTextbookEkfAndRts) {
  SmootherParams p;
  p.gate_chi2_gps = p.gate_chi2_compass = std::numeric_limits<double>::infinity();
  ExpectMatchesTextbook(p);
}

// The paper variant is the plain 5-state EKF + RTS (the pinned bias states drop out exactly,
// the RTS gain included).
TEST(SmootherTest, PaperVariantMatchesTextbookFiveStateEkf) {
  const SmootherParams p = SmootherParams::Paper();
  EXPECT_FALSE(p.estimate_biases);
  EXPECT_FALSE(std::isfinite(p.gate_chi2_gps));
  EXPECT_FALSE(std::isfinite(p.gate_chi2_compass));
  EXPECT_EQ(p.gate_reset_after, 0);
  ExpectMatchesTextbook(p);
}

// The paper variant on simulator-like data with a compass bias: a full, finite track whose bias
// states stay exactly 0, so its heading carries the compass bias that ours estimates and removes.
TEST(SmootherTest, PaperVariantIsFiniteAndKeepsTheCompassBias) {
  SimOptions opt;
  opt.duration_s = 300;
  Scenario sc = SimScenario(42, opt);
  // At least 15 degrees of bias whatever the seed drew: shift every reading further the same way.
  const double extra = (sc.compass_bias_rad >= 0 ? 1 : -1) * 15 * kDeg;
  for (HeadingReading& h : sc.seg.heading) h.heading_rad = WrapAngle(h.heading_rad + extra);
  const double bias = sc.compass_bias_rad + extra;
  ASSERT_GT(std::abs(bias), 15 * kDeg);

  const Track ours = SmoothSegment(sc.seg);
  const Track paper = SmoothSegment(sc.seg, SmootherParams::Paper());
  ASSERT_EQ(paper.samples.size(), sc.truth.size());
  double paper_mean_err = 0;
  for (const TrackSample& s : paper.samples) {
    ASSERT_TRUE(s.x.allFinite());
    ASSERT_TRUE(s.P.allFinite());
    for (int i = kCompassBias; i < kStateDim; ++i) {
      ASSERT_EQ(s.x[i], 0.0) << i;
      ASSERT_EQ(s.P(i, i), 0.0) << i;
    }
    ASSERT_GT((s.P.topLeftCorner<5, 5>().diagonal().minCoeff()), 0.0);
  }
  for (std::size_t k = 0; k < paper.samples.size(); ++k) {
    paper_mean_err += WrapAngle(paper.samples[k].x[kTheta] - sc.truth[k][kTheta]);
  }
  paper_mean_err /= static_cast<double>(paper.samples.size());
  const double ours_rmse = HeadingRmseDeg(ours, sc), paper_rmse = HeadingRmseDeg(paper, sc);
  const double ours_bias_err = WrapAngle(ours.samples[ours.samples.size() / 2].x[kCompassBias] -
                                         bias) / kDeg;
  std::cout << "compass bias " << bias / kDeg << " deg: heading RMSE ours " << ours_rmse
            << " deg (bias error " << ours_bias_err << " deg), paper " << paper_rmse
            << " deg (mean error " << paper_mean_err / kDeg << " deg); position RMSE ours "
            << PositionRmse(ours, sc) << " m, paper " << PositionRmse(paper, sc) << " m\n";
  EXPECT_LT(std::abs(ours_bias_err), 5.0);
  EXPECT_LT(ours_rmse, 5.0);
  // The paper's heading follows the biased compass: off by most of the bias, on average.
  EXPECT_GT(paper_mean_err / bias, 0.7);
  EXPECT_GT(paper_rmse, 0.7 * std::abs(bias) / kDeg);
  EXPECT_GT(paper_rmse, 2 * ours_rmse);
}

// (5) The analytic Jacobian of the process step against central differences, including the
// straight-line (sinc series) branch; and the mean step against se2.h's unicycle.
TEST(SmootherTest, JacobianMatchesNumericDifferentiation) {
  const SmootherParams params;
  std::mt19937_64 rng(5);
  for (int trial = 0; trial < 200; ++trial) {
    State x;
    x << Uniform(rng, -100, 100), Uniform(rng, -100, 100), Uniform(rng, -kPi, kPi),
        Uniform(rng, -1.2, 1.2), Uniform(rng, -2, 2), Uniform(rng, -0.5, 0.5), Uniform(rng, -5, 5),
        Uniform(rng, -5, 5);
    if (trial % 4 == 0) x[kOmega] = 0;
    if (trial % 4 == 1) x[kOmega] = Uniform(rng, -1e-4, 1e-4);
    const double dt = trial % 5 == 0 ? 1.0 : kDt;
    const double lin = Uniform(rng, -1, 1), ang = Uniform(rng, -1, 1);
    StateCov F;
    const State fx = internal::ProcessStep(x, lin, ang, dt, params, &F);

    const Pose2 expected = IntegrateUnicycle({x[kX], x[kY], x[kTheta]}, x[kV], x[kOmega], dt);
    EXPECT_NEAR(fx[kX], expected.x_m, 1e-12);
    EXPECT_NEAR(fx[kY], expected.y_m, 1e-12);
    EXPECT_NEAR(WrapAngle(fx[kTheta] - expected.theta_rad), 0.0, 1e-12);

    for (int j = 0; j < kStateDim; ++j) {
      const double eps = 1e-6;
      State lo = x, hi = x;
      lo[j] -= eps;
      hi[j] += eps;
      State diff = internal::ProcessStep(hi, lin, ang, dt, params) -
                   internal::ProcessStep(lo, lin, ang, dt, params);
      diff[kTheta] = WrapAngle(diff[kTheta]);
      const State numeric = diff / (2 * eps);
      for (int i = 0; i < kStateDim; ++i) {
        EXPECT_NEAR(F(i, j), numeric[i], 1e-6 * (1 + std::abs(numeric[i])))
            << "d f" << i << " / d x" << j << " at trial " << trial;
      }
    }
  }
}

TEST(SmootherTest, StructuredCovariancePropagationMatchesDenseProduct) {
  const SmootherParams params;
  std::mt19937_64 rng(6);
  for (int trial = 0; trial < 20; ++trial) {
    State x;
    for (int i = 0; i < kStateDim; ++i) x[i] = Uniform(rng, -2, 2);
    StateCov F;
    internal::ProcessStep(x, 0.5, -0.3, kDt, params, &F);
    StateCov G;
    for (int i = 0; i < kStateDim * kStateDim; ++i) G.data()[i] = Uniform(rng, -1, 1);
    const StateCov P = G * G.transpose();
    const StateCov dense = F * P * F.transpose();
    EXPECT_LT((internal::PropagateCovariance(F, P) - dense).cwiseAbs().maxCoeff(), 1e-12);
  }
}

TEST(SmootherTest, ProcessNoiseMatchesTheDocumentedModel) {
  SmootherParams p;
  const StateCov Q = internal::ProcessNoise(0.1, p);
  EXPECT_NEAR(Q(kV, kV), p.sigma_accel * p.sigma_accel * 0.1, 1e-15);
  EXPECT_NEAR(Q(kOmega, kOmega), p.sigma_alpha * p.sigma_alpha * 0.1, 1e-15);
  // The Gauss-Markov bias keeps its stationary variance.
  const double decay = std::exp(-0.1 / p.gps_bias_tau_s);
  EXPECT_NEAR(decay * decay * 9.0 + Q(kGpsBiasE, kGpsBiasE), 9.0, 1e-12);
  EXPECT_EQ(Q(kX, kY), 0.0);
}

// (6) The track table: exact columns, values, a round trip through bytes, malformed input.
TEST(SmootherTest, EncodeDecodeTrackRoundTrip) {
  SimOptions opt;
  opt.duration_s = 30;
  const Scenario a = SimScenario(61, opt), b = SimScenario(62, opt);
  FilteredSegment later = b.seg;
  for (double& t : later.t_unix_s) t += 100;
  for (GpsFix& f : later.gps) f.t_unix_s += 100;
  for (HeadingReading& h : later.heading) h.t_unix_s += 100;
  FilteredSegment no_fix = a.seg;
  no_fix.gps.clear();
  const std::vector<Track> tracks = {SmoothSegment(a.seg), SmoothSegment(no_fix),
                                     SmoothSegment(later)};
  ASSERT_TRUE(tracks[1].samples.empty());
  const geo::LatLon origin{37.77, -122.42, 0};
  const Tables tables = DecodeTables(EncodeTables(EncodeTrack(tracks, origin)));

  const std::vector<std::string> expected_columns = {"t",
                                                     "segment",
                                                     "x_m",
                                                     "y_m",
                                                     "heading_rad",
                                                     "v_mps",
                                                     "w_rps",
                                                     "compass_bias_rad",
                                                     "gps_bias_e_m",
                                                     "gps_bias_n_m",
                                                     "lat",
                                                     "lon",
                                                     "heading_cw_deg",
                                                     "var_x",
                                                     "cov_xy",
                                                     "var_y",
                                                     "cov_x_heading",
                                                     "cov_y_heading",
                                                     "var_heading",
                                                     "var_v",
                                                     "var_w",
                                                     "var_compass_bias",
                                                     "var_gps_bias_e",
                                                     "var_gps_bias_n"};
  const Table& track = tables.at("track");
  EXPECT_EQ(track.columns(), expected_columns);
  const std::size_t rows = tracks[0].samples.size() + tracks[2].samples.size();
  ASSERT_EQ(track.rows(), rows);
  EXPECT_EQ(tables.at("origin").Col("lat"), std::vector<double>{37.77});
  EXPECT_EQ(tables.at("origin").Col("lon"), std::vector<double>{-122.42});

  const geo::LocalFrame frame(origin);
  for (std::size_t i = 0; i < rows; ++i) {
    const bool second = i >= tracks[0].samples.size();
    const TrackSample& s =
        second ? tracks[2].samples[i - tracks[0].samples.size()] : tracks[0].samples[i];
    ASSERT_EQ(track.Col("segment")[i], second ? 2.0 : 0.0);
    ASSERT_EQ(track.Col("var_heading")[i], s.P(kTheta, kTheta));
    ASSERT_EQ(track.Col("cov_y_heading")[i], s.P(kY, kTheta));
    ASSERT_EQ(track.Col("gps_bias_n_m")[i], s.x[kGpsBiasN]);
    const geo::Enu enu = frame.ToEnu({track.Col("lat")[i], track.Col("lon")[i], 0});
    ASSERT_NEAR(enu.east_m, s.x[kX], 1e-6);
    ASSERT_NEAR(enu.north_m, s.x[kY], 1e-6);
    const double cw = track.Col("heading_cw_deg")[i];
    ASSERT_GE(cw, 0.0);
    ASSERT_LT(cw, 360.0);
    ASSERT_NEAR(WrapAngle(geo::CompassDegToEnuRad(cw) - s.x[kTheta]), 0.0, 1e-9);
  }

  const std::vector<TrackPoint> points = DecodeTrackPoints(tables);
  ASSERT_EQ(points.size(), rows);
  const TrackSample& s = tracks[2].samples[5];
  const TrackPoint& p = points[tracks[0].samples.size() + 5];
  EXPECT_EQ(p.segment, 2);
  EXPECT_EQ(p.t_unix_s, s.t_unix_s);
  EXPECT_EQ(p.pose.x_m, s.x[kX]);
  EXPECT_EQ(p.pose.y_m, s.x[kY]);
  EXPECT_EQ(p.pose.theta_rad, s.x[kTheta]);
  EXPECT_EQ(p.v_mps, s.x[kV]);
  EXPECT_EQ(p.w_rps, s.x[kOmega]);

  // Empty input: a table with the columns and no rows.
  const Tables empty = EncodeTrack({Track{}}, origin);
  EXPECT_EQ(empty.at("track").rows(), 0u);
  EXPECT_EQ(empty.at("track").columns(), expected_columns);
  EXPECT_TRUE(DecodeTrackPoints(empty).empty());

  // Malformed tables.
  EXPECT_THROW(DecodeTrackPoints(Tables{}), std::invalid_argument);
  const auto without = [&](const std::string& drop) {
    Tables t;
    for (const std::string& c : track.columns()) {
      if (c != drop) t["track"].Add(c) = track.Col(c);
    }
    return t;
  };
  EXPECT_THROW(DecodeTrackPoints(without("heading_rad")), std::invalid_argument);
  EXPECT_NO_THROW(DecodeTrackPoints(without("lat")));  // not needed to read points back
  Tables ragged = without("");
  ragged["track"].Add("x_m").pop_back();
  EXPECT_THROW(DecodeTrackPoints(ragged), std::invalid_argument);
  Tables nan_t = without("");
  nan_t["track"].Add("t")[3] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(DecodeTrackPoints(nan_t), std::invalid_argument);
  Tables bad_segment = without("");
  bad_segment["track"].Add("segment")[0] = 0.5;
  EXPECT_THROW(DecodeTrackPoints(bad_segment), std::invalid_argument);
  Tables backwards = without("");
  std::swap(backwards["track"].Add("t")[1], backwards["track"].Add("t")[2]);
  EXPECT_THROW(DecodeTrackPoints(backwards), std::invalid_argument);
  EXPECT_THROW(EncodeTrack(tracks, geo::LatLon{1000, 1000, 0}), std::invalid_argument);
}

TEST(SmootherTest, EmptyTracksWithoutFixOrHeading) {
  SimOptions opt;
  opt.duration_s = 20;
  const Scenario sc = SimScenario(71, opt);
  FilteredSegment no_fix = sc.seg, no_heading = sc.seg, bad_fixes = sc.seg;
  no_fix.gps.clear();
  no_heading.heading.clear();
  for (GpsFix& f : bad_fixes.gps) f.east_m = std::numeric_limits<double>::quiet_NaN();
  EXPECT_TRUE(ForwardFilter(no_fix).samples.empty());
  EXPECT_TRUE(SmoothSegment(no_fix).samples.empty());
  EXPECT_TRUE(SmoothSegment(no_heading).samples.empty());
  const Track bad = SmoothSegment(bad_fixes);
  EXPECT_TRUE(bad.samples.empty());
  EXPECT_EQ(bad.stats.skipped, static_cast<int>(bad_fixes.gps.size()));
  EXPECT_TRUE(SmoothSegment(FilteredSegment{}).samples.empty());

  // Readings outside the grid are skipped and counted.
  FilteredSegment outside = sc.seg;
  outside.gps.push_back({outside.t_unix_s.back() + 5, 0, 0});
  outside.heading.insert(outside.heading.begin(), {outside.t_unix_s.front() - 1, 0});
  const Track t = SmoothSegment(outside);
  EXPECT_EQ(t.samples.size(), outside.t_unix_s.size());
  EXPECT_EQ(t.stats.skipped, 2);

  // A one-sample segment gives one sample.
  FilteredSegment one = EmptyGrid(1);
  one.gps.push_back({kT0 + 0.02, 3, 4});
  one.heading.push_back({kT0, 1.0});
  const Track single = SmoothSegment(one);
  ASSERT_EQ(single.samples.size(), 1u);
  EXPECT_DOUBLE_EQ(single.samples[0].x[kX], 3);
  EXPECT_DOUBLE_EQ(single.samples[0].x[kTheta], 1.0);
}

TEST(SmootherTest, RejectsBadParamsAndMalformedSegments) {
  SimOptions opt;
  opt.duration_s = 10;
  const Scenario sc = SimScenario(81, opt);
  SmootherParams p;
  p.sigma_gps_m = 0;
  EXPECT_THROW(SmoothSegment(sc.seg, p), std::invalid_argument);
  p = {};
  p.tau_s = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(ForwardFilter(sc.seg, p), std::invalid_argument);
  p = {};
  p.sigma_accel = -1;
  EXPECT_THROW(SmoothSegment(sc.seg, p), std::invalid_argument);
  p = {};
  p.gate_reset_after = -1;
  EXPECT_THROW(SmoothSegment(sc.seg, p), std::invalid_argument);
  p = {};
  p.gate_chi2_compass = std::numeric_limits<double>::infinity();  // gate off is allowed
  EXPECT_NO_THROW(SmoothSegment(sc.seg, p));
  EXPECT_TRUE(p.ToJson()["gate_chi2_compass"].is_null());

  FilteredSegment ragged = sc.seg;
  ragged.wheel_w_rps.pop_back();
  EXPECT_THROW(SmoothSegment(ragged), std::invalid_argument);
  FilteredSegment backwards = sc.seg;
  backwards.t_unix_s[4] = backwards.t_unix_s[3];
  EXPECT_THROW(ForwardFilter(backwards), std::invalid_argument);

  // Bad commands are data, not errors.
  FilteredSegment nan_cmd = sc.seg;
  nan_cmd.linear[3] = std::numeric_limits<double>::quiet_NaN();
  nan_cmd.angular[4] = 7;
  ExpectValidCovariances(SmoothSegment(nan_cmd));
}

TEST(SmootherTest, ParamsAndStatsJson) {
  const SmootherParams p;
  const nlohmann::json j = p.ToJson();
  EXPECT_EQ(j["version"], SmootherParams::kVersion);
  EXPECT_EQ(j["sigma_gps_m"], p.sigma_gps_m);
  EXPECT_EQ(j["gate_reset_after"], p.gate_reset_after);
  EXPECT_EQ(j.size(), 23u);
  EXPECT_EQ(j["estimate_biases"], true);
  EXPECT_EQ(SmootherParams::Paper().ToJson()["estimate_biases"], false);
  EXPECT_TRUE(SmootherParams::Paper().ToJson()["gate_chi2_gps"].is_null());
  SmootherStats s;
  s.gps_gated = 3;
  s.wheel_used = 9;
  const nlohmann::json js = s.ToJson();
  EXPECT_EQ(js["gps_gated"], 3);
  EXPECT_EQ(js["wheel_used"], 9);
  EXPECT_EQ(js["compass_resets"], 0);
}

// (7) Determinism: same input, bit-identical output.
TEST(SmootherTest, Deterministic) {
  SimOptions opt;
  opt.duration_s = 60;
  opt.jump_per_s = 1.0 / 20;
  const Scenario sc = SimScenario(91, opt);
  const Track a = SmoothSegment(sc.seg), b = SmoothSegment(sc.seg);
  ASSERT_EQ(a.samples.size(), b.samples.size());
  for (std::size_t k = 0; k < a.samples.size(); ++k) {
    ASSERT_EQ(std::memcmp(a.samples[k].x.data(), b.samples[k].x.data(), sizeof(State)), 0);
    ASSERT_EQ(std::memcmp(a.samples[k].P.data(), b.samples[k].P.data(), sizeof(StateCov)), 0);
  }
  EXPECT_EQ(a.stats.ToJson(), b.stats.ToJson());
  EXPECT_EQ(EncodeTables(EncodeTrack({a}, {37.0, -122.0, 0})),
            EncodeTables(EncodeTrack({b}, {37.0, -122.0, 0})));
}

}  // namespace
}  // namespace erz::pipeline::smoother_test
