// Tests of the rover's noise profiles: clean reproduces the first model bit for bit, and erz
// carries each noise source of real rides (varying longitudinal slip, wheels spinning against an
// obstacle, stale / zero / missing / lagging rpm, heading-dependent and motor-induced compass
// error, wandering latency), while clean carries none of them.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numbers>
#include <vector>

#include "common/geodesy.h"
#include "rover_test_util.h"
#include "sim/rover.h"

namespace erz::sim::rover_noise_test {
namespace {

using test::CompassDelta;
using test::DriveUntil;
using test::kEpochUnixS;
using test::OpenWorld;

constexpr double kPi = std::numbers::pi;




double WheelSpeedMps(const std::array<double, 5>& rpm, const RoverParams& p) {
  return 0.25 * (rpm[0] + rpm[1] + rpm[2] + rpm[3]) * 2 * kPi * p.wheel_radius_m / 60.0;
}

// FNV-1a over the exact bits of every telemetry and truth value of a scripted 60 s ride (in the
// open world, toward its east boundary: one collision for rover 2).
struct RideDigest {
  uint64_t hash = 1469598103934665603ull;
  double x_m = 0, y_m = 0, theta_rad = 0, rpm0 = 0, orientation_deg = 0, speed = 0;
  int collisions = 0;
  void Add(double v) {
    uint64_t bits;
    std::memcpy(&bits, &v, sizeof bits);
    for (int i = 0; i < 8; ++i) {
      hash ^= (bits >> (8 * i)) & 0xff;
      hash *= 1099511628211ull;
    }
  }
};

RideDigest DigestRide(int index, NoiseProfile profile) {
  Rover r(OpenWorld(), index, 3, Pose2{45, 0, 0.1}, kEpochUnixS, profile);
  RideDigest d;
  for (int k = 0; k < 600; ++k) {
    const double t = 0.1 * k;
    const double linear = t < 45 ? 0.7 : -0.6;
    const double angular = t < 45 ? 0.15 * std::sin(0.3 * t) : 0.0;
    r.SetCommand(linear, angular, 0, r.now_s());
    r.Step(0.1);
    const Telemetry& tel = r.telemetry();
    for (double v : {tel.battery_pct, tel.orientation_deg, tel.speed, tel.gps_signal, tel.latitude,
                     tel.longitude, tel.vibration, tel.timestamp_s}) {
      d.Add(v);
    }
    d.Add(tel.signal_level);
    for (const auto* records : {&tel.accels, &tel.gyros, &tel.mags}) {
      for (const auto& a : *records) {
        for (double v : a) d.Add(v);
      }
    }
    for (const auto& a : tel.rpms) {
      for (double v : a) d.Add(v);
    }
    const TruthSample s = r.truth();
    for (double v : {s.pose.x_m, s.pose.y_m, s.pose.theta_rad, s.v_mps, s.w_rps}) d.Add(v);
    d.Add(s.collisions);
  }
  d.x_m = r.truth().pose.x_m;
  d.y_m = r.truth().pose.y_m;
  d.theta_rad = r.truth().pose.theta_rad;
  d.collisions = static_cast<int>(r.collisions().size());
  d.rpm0 = r.telemetry().rpms.empty() ? 0.0 : r.telemetry().rpms.back()[0];
  d.orientation_deg = r.telemetry().orientation_deg;
  d.speed = r.telemetry().speed;
  return d;
}

TEST(NoiseProfile, NamesRoundTrip) {
  EXPECT_STREQ(NoiseProfileName(NoiseProfile::kClean), "clean");
  EXPECT_STREQ(NoiseProfileName(NoiseProfile::kErz), "erz");
  EXPECT_EQ(ParseNoiseProfile("clean"), NoiseProfile::kClean);
  EXPECT_EQ(ParseNoiseProfile("erz"), NoiseProfile::kErz);
  EXPECT_FALSE(ParseNoiseProfile("ERZ").has_value());
  EXPECT_FALSE(ParseNoiseProfile("").has_value());
}

// The figures come from the model before the noise profiles (commit 47ace2b, rover.cc unchanged
// since), run with the same scripted ride; clean must reproduce them bit for bit.
TEST(NoiseProfile, CleanReproducesTheFirstModelBitForBit) {
  const RideDigest a = DigestRide(0, NoiseProfile::kClean);
  EXPECT_EQ(a.hash, 8043728763361320366ull);
  EXPECT_DOUBLE_EQ(a.x_m, 49.309096576430903);
  EXPECT_DOUBLE_EQ(a.y_m, 16.136651703789521);
  EXPECT_DOUBLE_EQ(a.theta_rad, 2.6995627112025327);
  EXPECT_EQ(a.collisions, 0);
  EXPECT_DOUBLE_EQ(a.rpm0, -95.35341410597772);
  EXPECT_DOUBLE_EQ(a.orientation_deg, 294.21050953253848);
  EXPECT_DOUBLE_EQ(a.speed, 0.4982416682328808);
  const RideDigest b = DigestRide(2, NoiseProfile::kClean);
  EXPECT_EQ(b.hash, 9016752537717708180ull);
  EXPECT_DOUBLE_EQ(b.x_m, 52.418933451320925);
  EXPECT_DOUBLE_EQ(b.y_m, 2.8964651188413044);
  EXPECT_DOUBLE_EQ(b.theta_rad, -0.51722315461718305);
  EXPECT_EQ(b.collisions, 1);
  EXPECT_DOUBLE_EQ(b.rpm0, -104.37038950259398);
  EXPECT_DOUBLE_EQ(b.orientation_deg, 106.95503610097541);
  EXPECT_DOUBLE_EQ(b.speed, 0.54737888499161202);
  // And erz is a different ride (the digest can tell them apart), deterministic from the seed.
  const RideDigest e = DigestRide(2, NoiseProfile::kErz);
  EXPECT_NE(e.hash, b.hash);
  EXPECT_EQ(e.hash, DigestRide(2, NoiseProfile::kErz).hash);
}

TEST(NoiseProfile, DrawKeepsTheBaseParamsAndAddsErzOnesInRange) {
  int missing = 0;
  for (int i = 0; i < 400; ++i) {
    const RoverParams c = RoverParams::Draw(11, i, NoiseProfile::kClean);
    const RoverParams e = RoverParams::Draw(11, i, NoiseProfile::kErz);
    EXPECT_EQ(c.latency_s, e.latency_s);
    EXPECT_EQ(c.motor_gain, e.motor_gain);
    EXPECT_EQ(c.compass_bias_deg, e.compass_bias_deg);
    EXPECT_EQ(c.gps_bias_tau_s, e.gps_bias_tau_s);
    EXPECT_EQ(c.profile, NoiseProfile::kClean);
    EXPECT_EQ(e.profile, NoiseProfile::kErz);
    EXPECT_EQ(c.slip_long_base, 0.0);
    EXPECT_EQ(c.compass_soft1_deg, 0.0);
    EXPECT_FALSE(c.rpm_missing);
    EXPECT_GE(e.slip_long_base, 0.02);
    EXPECT_LE(e.slip_long_base, 0.07);
    EXPECT_GE(e.rpm_lag_s, 0.2);
    EXPECT_LE(e.rpm_lag_s, 1.0);
    EXPECT_LE(e.compass_soft1_deg + e.compass_soft2_deg, 18.0);
    EXPECT_GE(e.compass_soft1_deg, 4.0);
    missing += e.rpm_missing ? 1 : 0;
  }
  EXPECT_GT(missing, 8) << "about 6 % of rovers have no rpm";
  EXPECT_LT(missing, 45);
}

// Wheel speed (from rpm) over true speed over a long straight-ish drive.
std::vector<double> SpeedRatios(NoiseProfile profile, int index) {
  Rover r(OpenWorld(), index, 5, Pose2{-50, -50, kPi / 4}, kEpochUnixS, profile);
  DriveUntil(r, 3.0, 0.6, 0.0);
  std::vector<double> ratios;
  // 50 s at a steady command, measured in 2 s windows: rpm (which lags) against truth.
  for (int w = 0; w < 25; ++w) {
    double wheel = 0, truth = 0;
    for (int k = 0; k < 20; ++k) {
      DriveUntil(r, r.now_s() + 0.1, 0.6, 0.0);
      if (r.telemetry().rpms.empty()) return {};
      wheel += WheelSpeedMps(r.telemetry().rpms.back(), r.params());
      truth += r.truth().v_mps;
    }
    if (truth > 1.0) ratios.push_back(wheel / truth);
  }
  return ratios;
}

int RoverWithRpm(uint64_t seed, int from) {
  for (int i = from;; ++i) {
    if (!RoverParams::Draw(seed, i, NoiseProfile::kErz).rpm_missing) return i;
  }
}

TEST(ErzNoise, WheelsReportMoreSpeedThanTheBodyMakesByAVaryingFraction) {
  const int i = RoverWithRpm(5, 0);
  const std::vector<double> erz = SpeedRatios(NoiseProfile::kErz, i);
  ASSERT_GE(erz.size(), 20u);
  // Order statistics: an all-zero or stale rpm stretch spoils a window or two.
  std::vector<double> sorted = erz;
  std::sort(sorted.begin(), sorted.end());
  const double median = sorted[sorted.size() / 2];
  const double p20 = sorted[sorted.size() / 5], p80 = sorted[sorted.size() * 4 / 5];
  EXPECT_GT(median, 1.03) << "the body loses a few percent of the wheels' speed, rover " << i;
  EXPECT_LT(p80, 1.0 / (1.0 - 0.25) + 0.04) << "never more than 25 % slip (plus rpm noise)";
  EXPECT_GT(p80 - p20, 0.01) << "the slip fraction varies over the ride";
  const std::vector<double> clean = SpeedRatios(NoiseProfile::kClean, i);
  ASSERT_GE(clean.size(), 20u);
  for (double x : clean) EXPECT_NEAR(x, 1.0, 0.015) << "clean: wheel speed is exact";
}

TEST(ErzNoise, SlipIsLargerOnGrassThanOnThePath) {
  // The open world is grass except for its paths; find a grass spot and a path spot.
  const World& w = OpenWorld();
  std::optional<Eigen::Vector2d> grass, path;
  for (double x = -40; x <= 40 && !(grass && path); x += 1.0) {
    for (double y = -40; y <= 40 && !(grass && path); y += 1.0) {
      const Surface s = w.SurfaceAt({x, y});
      // Each spot needs 3 m of the same surface ahead (east) of it.
      bool same = true;
      for (double d = 0; d <= 3.0; d += 0.2) same = same && w.SurfaceAt({x + d, y}) == s;
      if (!same) continue;
      if (s == Surface::kGrass && !grass) grass = Eigen::Vector2d(x, y);
      if (s == Surface::kPath && !path) path = Eigen::Vector2d(x, y);
    }
  }
  ASSERT_TRUE(grass && path);
  auto slip = [&](const Eigen::Vector2d& at, int index) {
    Rover r(w, index, 9, Pose2{at.x(), at.y(), 0}, kEpochUnixS, NoiseProfile::kErz);
    // A slow crawl, so that the whole measurement stays on the one surface.
    DriveUntil(r, 2.5, 0.15, 0.0);
    double v = 0, wheel = 0;
    const RoverParams p = r.params();
    for (int k = 0; k < 20; ++k) {
      DriveUntil(r, r.now_s() + 0.1, 0.15, 0.0);
      v += r.truth().v_mps;
      wheel += p.motor_gain * 0.15 * p.max_linear_mps;  // the wheels' settled speed
    }
    return 1.0 - v / wheel;
  };
  double on_grass = 0, on_path = 0;
  for (int i = 0; i < 8; ++i) {
    on_grass += slip(*grass, i) / 8;
    on_path += slip(*path, i) / 8;
  }
  EXPECT_GT(on_grass, on_path + 0.02) << "grass " << on_grass << " path " << on_path;
  EXPECT_GT(on_path, 0.0);
}

TEST(ErzNoise, WheelsKeepSpinningAgainstAWallWhileTheBodyStays) {
  const World& w = OpenWorld();
  const double edge = 0.5 * w.options().size_m;
  const int i = RoverWithRpm(3, 4);
  Rover r(w, i, 3, Pose2{edge - 2.0, 0, 0}, kEpochUnixS, NoiseProfile::kErz);
  DriveUntil(r, 8.0, 0.6, 0.0);
  ASSERT_EQ(r.collisions().size(), 1u) << "the collision is still recorded, once";
  EXPECT_TRUE(r.truth().in_collision);
  const Pose2 stuck = r.truth().pose;
  int spinning = 0, records = 0;
  for (int k = 0; k < 30; ++k) {
    DriveUntil(r, r.now_s() + 0.1, 0.6, 0.0);
    EXPECT_EQ(r.truth().pose.x_m, stuck.x_m);
    EXPECT_EQ(r.truth().pose.y_m, stuck.y_m);
    EXPECT_EQ(r.truth().v_mps, 0.0);
    ++records;
    if (WheelSpeedMps(r.telemetry().rpms.back(), r.params()) > 0.2) ++spinning;
  }
  EXPECT_GT(spinning, records / 2) << "rpm > 0 while pushing (zero or stale stretches aside)";
  EXPECT_EQ(r.collisions().size(), 1u);

  // Under clean the bumper stops the motors.
  Rover c(w, i, 3, Pose2{edge - 2.0, 0, 0}, kEpochUnixS, NoiseProfile::kClean);
  DriveUntil(c, 11.0, 0.6, 0.0);
  EXPECT_TRUE(c.truth().in_collision);
  EXPECT_LT(WheelSpeedMps(c.telemetry().rpms.back(), c.params()), 0.15);
}

TEST(ErzNoise, SomeRidesHaveNoRpmAtAll) {
  int i = 0;
  while (!RoverParams::Draw(3, i, NoiseProfile::kErz).rpm_missing) ++i;
  Rover r(OpenWorld(), i, 3, Pose2{0, 0, 0}, kEpochUnixS, NoiseProfile::kErz);
  EXPECT_TRUE(r.telemetry().rpms.empty());
  DriveUntil(r, 10.0, 0.6, 0.2);
  EXPECT_GT(r.truth().v_mps, 0.2) << "it drives";
  EXPECT_TRUE(r.telemetry().rpms.empty());
  EXPECT_EQ(r.telemetry().speed, 0.0);
  // The same rover under clean has rpm.
  Rover c(OpenWorld(), i, 3, Pose2{0, 0, 0}, kEpochUnixS, NoiseProfile::kClean);
  DriveUntil(c, 2.0, 0.6, 0.2);
  EXPECT_FALSE(c.telemetry().rpms.empty());
}

struct RpmFaults {
  int records = 0, stale = 0, zero_while_moving = 0;
};

// Over a long drive, the rpm records (one per 0.1 s) that repeat the previous one exactly, and
// those all zero while the wheels turn.
RpmFaults CountRpmFaults(NoiseProfile profile, int index) {
  Rover r(OpenWorld(), index, 3, Pose2{-40, -40, kPi / 4}, kEpochUnixS, profile);
  RpmFaults f;
  std::array<double, 5> prev{};
  bool have = false;
  double heading = 1.0;
  while (r.now_s() < 600) {
    // Loops of a turn and a straight, so the rover stays in the world.
    const double phase = std::fmod(r.now_s(), 20.0);
    DriveUntil(r, r.now_s() + 0.1, 0.5, phase < 6 ? 0.6 * heading : 0.0);
    if (std::fmod(r.now_s(), 120.0) < 0.1) heading = -heading;
    const auto& rec = r.telemetry().rpms.back();
    if (r.truth().v_mps > 0.2 && std::abs(r.truth().w_rps) < 0.05) {
      ++f.records;
      if (have && rec[0] == prev[0] && rec[1] == prev[1] && rec[0] != 0.0) ++f.stale;
      if (rec[0] == 0 && rec[1] == 0 && rec[2] == 0 && rec[3] == 0) ++f.zero_while_moving;
    }
    prev = rec;
    have = true;
  }
  return f;
}

TEST(ErzNoise, RpmHasStaleAndZeroStretches) {
  const int i = RoverWithRpm(3, 0);
  const RpmFaults erz = CountRpmFaults(NoiseProfile::kErz, i);
  ASSERT_GT(erz.records, 1000);
  EXPECT_GT(erz.stale, 10) << "stale repeats of the same record";
  EXPECT_LT(erz.stale, erz.records / 5);
  EXPECT_GT(erz.zero_while_moving, 5) << "all-zero stretches while moving";
  const RpmFaults clean = CountRpmFaults(NoiseProfile::kClean, i);
  EXPECT_EQ(clean.stale, 0);
  EXPECT_EQ(clean.zero_while_moving, 0);
}

// Time from the truth's first motion to the first rpm record that shows it.
double RpmLagS(NoiseProfile profile, int index) {
  Rover r(OpenWorld(), index, 3, Pose2{0, 0, 0}, kEpochUnixS, profile);
  r.SetCommand(1.0, 0.0, 0, 0.0);
  double moved_s = -1;
  while (r.now_s() < 4.0) {
    r.Step(0.01);
    if (moved_s < 0 && r.truth().v_mps > 0) moved_s = r.now_s();
    const auto& rpms = r.telemetry().rpms;
    if (moved_s >= 0 && !rpms.empty() && rpms.back()[0] != 0.0) return r.now_s() - moved_s;
  }
  return 1e9;
}

TEST(ErzNoise, RpmLagsTheWheelsWhileItsTimestampSaysNow) {
  int checked = 0;
  for (int i = 0; checked < 6; ++i) {
    const RoverParams p = RoverParams::Draw(3, i, NoiseProfile::kErz);
    if (p.rpm_missing) continue;
    ++checked;
    const double lag = RpmLagS(NoiseProfile::kErz, i);
    // The lag wanders around rpm_lag_s within 0.2-1.0 s; the 10 Hz sampling adds up to 0.1 s.
    EXPECT_GE(lag, 0.2 - 1e-6) << "rover " << i;
    EXPECT_LE(lag, 1.1 + 1e-6) << "rover " << i;
    EXPECT_LE(RpmLagS(NoiseProfile::kClean, i), 0.1 + 1e-6) << "clean has no lag";
  }
  Rover r(OpenWorld(), 1, 3, Pose2{0, 0, 0}, kEpochUnixS, NoiseProfile::kErz);
  DriveUntil(r, 5.0, 0.5, 0.0);
  if (!r.telemetry().rpms.empty()) {
    EXPECT_NEAR(r.telemetry().rpms.back()[4], kEpochUnixS + r.now_s(), 0.1) << "stamped now";
  }
}

// Compass error (reported minus true compass heading) per 30-degree bin of the true heading, while
// turning slowly in place, and the spread of the bin means.
double HeadingDependence(NoiseProfile profile, int index) {
  Rover r(OpenWorld(), index, 3, Pose2{0, 0, 0}, kEpochUnixS, profile);
  std::vector<double> sum(12, 0.0);
  std::vector<int> n(12, 0);
  double last_t = -1;
  while (r.now_s() < 240) {
    // Turn a bit, then stand still for the reading: no motor-induced part, only the heading's.
    DriveUntil(r, r.now_s() + 1.0, 0, 0.25);
    DriveUntil(r, r.now_s() + 2.5, 0, 0);
    const Telemetry& t = r.telemetry();
    if (t.mags.back()[3] == last_t) continue;
    last_t = t.mags.back()[3];
    const double truth_deg = geo::EnuRadToCompassDeg(r.truth().pose.theta_rad);
    const double err = CompassDelta(truth_deg, t.orientation_deg);
    const int bin = std::clamp(static_cast<int>(std::fmod(truth_deg + 360.0, 360.0) / 30.0), 0, 11);
    sum[bin] += err;
    ++n[bin];
  }
  double lo = 1e9, hi = -1e9;
  for (int b = 0; b < 12; ++b) {
    if (n[b] < 2) continue;
    lo = std::min(lo, sum[b] / n[b]);
    hi = std::max(hi, sum[b] / n[b]);
  }
  return hi - lo;
}

TEST(ErzNoise, CompassErrorDependsOnHeading) {
  for (int i = 0; i < 3; ++i) {
    const RoverParams p = RoverParams::Draw(3, i, NoiseProfile::kErz);
    const double erz = HeadingDependence(NoiseProfile::kErz, i);
    EXPECT_GT(erz, 1.2 * p.compass_soft1_deg) << "rover " << i;
    EXPECT_LT(erz, 2.0 * (p.compass_soft1_deg + p.compass_soft2_deg) + 8.0) << "rover " << i;
    // Clean: a constant bias plus white noise (a few degrees in each bin's mean).
    EXPECT_LT(HeadingDependence(NoiseProfile::kClean, i), 7.0) << "rover " << i;
  }
}

TEST(ErzNoise, CompassIsDisturbedByTurning) {
  const int i = 2;
  const RoverParams p = RoverParams::Draw(3, i, NoiseProfile::kErz);
  Rover r(OpenWorld(), i, 3, Pose2{0, 0, 0}, kEpochUnixS, NoiseProfile::kErz);
  // The soft-iron part is known from the parameters here (a test may use them; the EKF cannot),
  // so what is left is the bias, the white noise and the motor disturbance.
  auto residual = [&] {
    const Telemetry& t = r.telemetry();
    const double truth_deg = geo::EnuRadToCompassDeg(r.truth().pose.theta_rad);
    const double psi = truth_deg * kPi / 180.0;
    const double soft = p.compass_soft1_deg * std::sin(psi + p.compass_soft1_phase_rad) +
                        p.compass_soft2_deg * std::sin(2 * psi + p.compass_soft2_phase_rad);
    return CompassDelta(truth_deg + p.compass_bias_deg + soft, t.orientation_deg);
  };
  std::vector<double> still, turning;
  double last_t = -1;
  while (r.now_s() < 400) {
    const bool turn = std::fmod(r.now_s(), 40.0) < 20.0;
    DriveUntil(r, r.now_s() + 0.1, 0, turn ? 1.0 : 0.0);
    const double t = r.telemetry().mags.back()[3];
    if (t == last_t) continue;
    last_t = t;
    const double phase = std::fmod(r.now_s(), 40.0);
    if (phase > 3 && phase < 19) turning.push_back(residual());
    if (phase > 24 && phase < 39) still.push_back(residual());
  }
  auto mean_sq = [](const std::vector<double>& v) {
    double s = 0;
    for (double x : v) s += x * x;
    return std::sqrt(s / static_cast<double>(v.size()));
  };
  ASSERT_GT(still.size(), 50u);
  ASSERT_GT(turning.size(), 50u);
  EXPECT_GT(mean_sq(turning), mean_sq(still) + 2.0)
      << "turning " << mean_sq(turning) << " still " << mean_sq(still);
  EXPECT_LT(mean_sq(still), p.compass_noise_deg * 1.5 + 1.0);
}

// The delay from each command to the motion it starts, over a ride of stop-and-go.
std::vector<double> CommandDelays(NoiseProfile profile, int index) {
  Rover r(OpenWorld(), index, 3, Pose2{-50, 0, 0}, kEpochUnixS, profile);
  std::vector<double> delays;
  for (int trial = 0; trial < 60; ++trial) {
    // Stop long enough for the motors to settle at exactly zero after the longest latency.
    DriveUntil(r, r.now_s() + 4.5, 0.0, 0.0);
    if (r.truth().v_mps != 0.0) continue;
    const double sent = r.now_s();
    r.SetCommand(0.8, 0.0, 0, sent);
    while (r.truth().v_mps == 0.0 && r.now_s() < sent + 2.0) r.Step(0.01);
    delays.push_back(r.now_s() - sent);
    // A short drive, then back, so the rover stays in the world.
    DriveUntil(r, r.now_s() + 0.6, 0.8, 0.0);
    DriveUntil(r, r.now_s() + 4.0, 0.0, 0.0);
    DriveUntil(r, r.now_s() + 0.6, -0.8, 0.0);
  }
  return delays;
}

TEST(ErzNoise, LatencyWandersWithinARideInsideBounds) {
  for (int i = 0; i < 3; ++i) {
    const RoverParams p = RoverParams::Draw(3, i, NoiseProfile::kErz);
    const std::vector<double> erz = CommandDelays(NoiseProfile::kErz, i);
    ASSERT_GE(erz.size(), 40u);
    const auto [lo, hi] = std::minmax_element(erz.begin(), erz.end());
    EXPECT_GE(*lo, 0.3 - 1e-6);
    EXPECT_LE(*hi, 1.3 + 0.02 + 1e-6);
    EXPECT_GT(*hi - *lo, 2 * p.latency_jitter_s + 0.08)
        << "rover " << i << ": more than the jitter alone";
    const std::vector<double> clean = CommandDelays(NoiseProfile::kClean, i);
    const auto [clo, chi] = std::minmax_element(clean.begin(), clean.end());
    EXPECT_LE(*chi - *clo, 2 * p.latency_jitter_s + 0.02) << "clean: constant plus jitter";
  }
}

}  // namespace
}  // namespace erz::sim::rover_noise_test
