// Tests of the simulated rover: command latency, deadband, turning sign, dead-man stop,
// collisions, slip, and the sensors' faults (GPS bias, jumps and dropouts).
#include "rover_test_util.h"
#include "sim/rover.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "common/geodesy.h"

namespace erz::sim::rover_test {
namespace {

using test::CompassDelta;
using test::DriveUntil;
using test::kEpochUnixS;
using test::OpenWorld;

constexpr double kPi = std::numbers::pi;




TEST(RoverParams, DrawIsDeterministicAndInRange) {
  for (int i = 0; i < 50; ++i) {
    const RoverParams p = RoverParams::Draw(11, i);
    const RoverParams q = RoverParams::Draw(11, i);
    EXPECT_EQ(p.latency_s, q.latency_s);
    EXPECT_GE(p.latency_s, 0.3);
    EXPECT_LE(p.latency_s, 1.3);
    EXPECT_GE(p.motor_gain, 0.8);
    EXPECT_LE(p.motor_gain, 1.15);
    EXPECT_LE(std::abs(p.steering_bias), 0.06);
    EXPECT_LE(std::abs(p.compass_bias_deg), 25.0);
  }
  EXPECT_NE(RoverParams::Draw(11, 0).latency_s, RoverParams::Draw(11, 1).latency_s);
  EXPECT_NE(RoverParams::Draw(11, 0).latency_s, RoverParams::Draw(12, 0).latency_s);
}

TEST(Rover, AngularPlusOneTurnsLeftAndCompassDecreases) {
  const World& w = OpenWorld();
  Rover r(w, 0, 3, Pose2{0, 0, 0.3}, kEpochUnixS);
  const double theta0 = r.truth().pose.theta_rad;
  const double latency = r.params().latency_s + r.params().latency_jitter_s;
  DriveUntil(r, latency + 0.6, 0, 0.2);  // wait out latency and motor lag
  r.Step(1.2);                           // a fresh compass sample (about 1 Hz)
  const double compass0 = r.telemetry().orientation_deg;
  const double yaw0 = r.truth().pose.theta_rad;
  EXPECT_GT(WrapAngle(yaw0 - theta0), 0.0);
  EXPECT_GT(r.telemetry().gyros.back()[0], 5.0) << "gyro x is yaw, positive CCW";
  DriveUntil(r, r.now_s() + 4.0, 0, 0.2);
  const double yaw1 = r.truth().pose.theta_rad;
  const double compass1 = r.telemetry().orientation_deg;
  EXPECT_GT(WrapAngle(yaw1 - yaw0), 0.3) << "at least 0.15 rad/s for 4 s, CCW";
  EXPECT_LT(CompassDelta(compass0, compass1), -15.0)
      << "compass degrees (clockwise from north) decrease when turning left";
}

TEST(Rover, NoMotionBeforeLatency) {
  const World& w = OpenWorld();
  // The drawn latency is the delay under clean; under erz it wanders around it
  // (rover_noise_test.cc, LatencyWandersWithinARideInsideBounds).
  Rover r(w, 1, 3, Pose2{0, 0, 0}, kEpochUnixS, NoiseProfile::kClean);
  const RoverParams& p = r.params();
  r.SetCommand(1.0, 0.0, 0, 0.0);
  r.Step(p.latency_s - p.latency_jitter_s - 0.02);
  EXPECT_EQ(r.truth().pose.x_m, 0.0);
  EXPECT_EQ(r.truth().v_mps, 0.0);
  r.Step(2 * p.latency_jitter_s + 0.6);
  EXPECT_GT(r.truth().pose.x_m, 0.05);
  EXPECT_GT(r.truth().v_mps, 0.3);
}

TEST(Rover, DeadbandCommandsDoNotMove) {
  const World& w = OpenWorld();
  Rover r(w, 2, 3, Pose2{0, 0, 0}, kEpochUnixS);
  const double small = 0.5 * r.params().deadband;
  DriveUntil(r, 3.0, small, small);
  EXPECT_EQ(r.truth().pose.x_m, 0.0);
  EXPECT_EQ(r.truth().pose.y_m, 0.0);
  for (const auto& rpm : r.telemetry().rpms) {
    for (int k = 0; k < 4; ++k) EXPECT_EQ(rpm[k], 0.0) << "stalled motors read zero rpm";
  }
}

TEST(Rover, DeadManStopsThreeSecondsAfterLastCommand) {
  const World& w = OpenWorld();
  Rover r(w, 3, 3, Pose2{-30, 0, 0}, kEpochUnixS);
  const double latency = r.params().latency_s;
  r.SetCommand(0.5, 0.0, 0, 0.0);
  r.Step(2.9 + latency);
  EXPECT_GT(r.truth().v_mps, 0.2) << "the last command keeps running until the watchdog";
  r.Step(2.0);
  EXPECT_NEAR(r.truth().v_mps, 0.0, 5e-3);
  const Pose2 stopped = r.truth().pose;
  r.Step(3.0);
  EXPECT_NEAR(r.truth().pose.x_m, stopped.x_m, 1e-3);
}

TEST(Rover, CollisionStopsAndIsRecordedOncePerContact) {
  const World& w = OpenWorld();
  const double edge = 0.5 * w.options().size_m;
  // Facing the east boundary, 2 m from it.
  Rover r(w, 4, 3, Pose2{edge - 2.0, 0, 0}, kEpochUnixS);
  const double radius = r.params().radius_m;
  DriveUntil(r, 8.0, 0.6, 0.0);  // keeps pushing for several seconds after the hit
  ASSERT_EQ(r.collisions().size(), 1u) << "one contact, one event";
  EXPECT_EQ(r.collisions()[0].contact.kind, "boundary");
  const TruthSample t = r.truth();
  EXPECT_TRUE(t.in_collision);
  EXPECT_EQ(t.collisions, 1);
  EXPECT_LE(t.pose.x_m + radius, edge + 1e-9) << "the overlapping pose is not taken";
  EXPECT_LT(std::abs(t.v_mps), 0.1);
  // Back off, then hit again: a second event.
  DriveUntil(r, 11.0, -0.6, 0.0);
  EXPECT_FALSE(r.truth().in_collision);
  DriveUntil(r, 18.0, 0.6, 0.0);
  EXPECT_EQ(r.collisions().size(), 2u);
}

TEST(Rover, RpmOverReportsTurningBecauseOfSlip) {
  const World& w = OpenWorld();
  for (const NoiseProfile profile : {NoiseProfile::kClean, NoiseProfile::kErz}) {
    // Rover 5, or under erz the first from 5 on whose ride has rpm at all.
    int index = 5;
    while (RoverParams::Draw(3, index, profile).rpm_missing) ++index;
    Rover r(w, index, 3, Pose2{0, 0, 0}, kEpochUnixS, profile);
    const RoverParams& p = r.params();
    DriveUntil(r, p.latency_s + 1.5, 0.3, 0.8);
    double rpm_w = 0, true_w = 0;
    int n = 0;
    for (int k = 0; k < 30; ++k) {
      DriveUntil(r, r.now_s() + 0.1, 0.3, 0.8);
      const auto& rpm = r.telemetry().rpms.back();
      const double to_mps = 2 * kPi * p.wheel_radius_m / 60.0;
      const double left = 0.5 * (rpm[0] + rpm[2]) * to_mps;
      const double right = 0.5 * (rpm[1] + rpm[3]) * to_mps;
      rpm_w += (right - left) / p.track_m;
      true_w += r.truth().w_rps;
      ++n;
    }
    rpm_w /= n;
    true_w /= n;
    EXPECT_GT(true_w, 0.3) << NoiseProfileName(profile);
    EXPECT_GT(rpm_w, true_w * 1.05)
        << NoiseProfileName(profile) << ": wheel rpm shows the pre-slip yaw rate";
  }
}

TEST(Rover, GpsHasDriftingBiasJumpsAndDropouts) {
  const World& w = OpenWorld();
  Rover r(w, 6, 3, Pose2{10, 5, 1.0}, kEpochUnixS);
  const auto& frame = w.frame();
  int fixes = 0, no_fix = 0, jumps = 0, dropouts = 0;
  bool was_no_fix = false;
  std::vector<double> err;
  for (int s = 0; s < 3000; ++s) {
    r.Step(1.0);
    const Telemetry& t = r.telemetry();
    if (t.latitude == 1000.0 && t.longitude == 1000.0) {
      EXPECT_EQ(t.gps_signal, 0);
      ++no_fix;
      if (!was_no_fix) ++dropouts;
      was_no_fix = true;
      continue;
    }
    was_no_fix = false;
    ++fixes;
    const geo::Enu e = frame.ToEnu({t.latitude, t.longitude, 0});
    const double d = std::hypot(e.east_m - 10.0, e.north_m - 5.0);
    if (d > 10.0)
      ++jumps;
    else
      err.push_back(d);
  }
  ASSERT_GT(err.size(), 1000u);
  std::sort(err.begin(), err.end());
  const double median = err[err.size() / 2];
  EXPECT_GT(median, 1.0) << "a few metres of bias and noise";
  EXPECT_LT(median, 8.0);
  EXPECT_GT(jumps, 0) << "10-50 m jumps occur over a long run";
  EXPECT_GT(dropouts, 0) << "no-fix dropouts occur over a long run";
  EXPECT_LT(no_fix, fixes / 5);
}

TEST(Rover, TelemetryCarriesNoExactTruth) {
  const World& w = OpenWorld();
  Rover r(w, 7, 3, Pose2{0, 0, 0.5}, kEpochUnixS);
  DriveUntil(r, 6.0, 0.5, 0.2);
  const Telemetry& t = r.telemetry();
  const TruthSample truth = r.truth();
  const geo::LatLon ll = w.frame().ToLatLon({truth.pose.x_m, truth.pose.y_m, 0});
  EXPECT_NE(t.latitude, ll.lat_deg);
  EXPECT_NE(t.longitude, ll.lon_deg);
  EXPECT_GT(
      std::abs(CompassDelta(geo::EnuRadToCompassDeg(truth.pose.theta_rad), t.orientation_deg)),
      1e-6);
  EXPECT_NE(t.speed, std::abs(truth.v_mps));
  EXPECT_NEAR(t.timestamp_s, kEpochUnixS + r.now_s(), 1e-6) << "unix seconds";
  ASSERT_FALSE(t.accels.empty());
  EXPECT_LE(t.accels.size(), 12u);
  EXPECT_NEAR(t.accels.back()[0], 1.0, 0.3) << "x up: gravity";
  EXPECT_NEAR(t.accels.back()[3], t.timestamp_s, 0.011);
  ASSERT_EQ(t.mags.size(), 1u);
  ASSERT_FALSE(t.rpms.empty());
}

TEST(Rover, MagnetometerAgreesWithCompass) {
  const World& w = OpenWorld();
  Rover r(w, 8, 3, Pose2{0, 0, 0}, kEpochUnixS);
  // Spin a full turn and more, collecting mags to estimate the hard-iron offset like the
  // paper's pipeline ((max + min) / 2), then compare the corrected heading with the compass.
  std::vector<std::pair<std::array<double, 4>, double>> samples;
  double last = -1;
  while (r.now_s() < 40) {
    DriveUntil(r, r.now_s() + 0.1, 0, 0.4);
    const auto& m = r.telemetry().mags.back();
    if (m[3] != last) samples.push_back({m, r.telemetry().orientation_deg});
    last = m[3];
  }
  double ymin = 1e9, ymax = -1e9, zmin = 1e9, zmax = -1e9;
  for (const auto& [m, c] : samples) {
    ymin = std::min(ymin, m[1]);
    ymax = std::max(ymax, m[1]);
    zmin = std::min(zmin, m[2]);
    zmax = std::max(zmax, m[2]);
  }
  int checked = 0;
  for (const auto& [m, compass] : samples) {
    const double y = m[1] - 0.5 * (ymin + ymax), z = m[2] - 0.5 * (zmin + zmax);
    const double heading = std::atan2(y, -z) * 180.0 / kPi;  // left = sin, forward = -z = cos
    EXPECT_LT(std::abs(CompassDelta(heading, compass)), 12.0);
    ++checked;
  }
  EXPECT_GT(checked, 20);
}

TEST(Rover, LatencyWithJitterStaysWithinBounds) {
  // Rovers whose drawn latency lies within a jitter of 0.3 or 1.3 s: without the clamp some of
  // their commands would arrive outside the bounds.
  const World& w = OpenWorld();
  int near_bound = 0;
  for (int i = 0; i < 400 && near_bound < 40; ++i) {
    const RoverParams p = RoverParams::Draw(3, i);
    if (p.latency_s - p.latency_jitter_s > 0.3 && p.latency_s + p.latency_jitter_s < 1.3) continue;
    ++near_bound;
    Rover r(w, i, 3, Pose2{0, 0, 0}, kEpochUnixS);
    r.SetCommand(1.0, 0.0, 0, 0.0);
    while (r.truth().v_mps == 0.0 && r.now_s() < 2.0) r.Step(0.01);
    // The motors start in the first 10 ms substep after the command is applied.
    EXPECT_GE(r.now_s(), 0.3 + 0.01 - 1e-6) << "rover " << i << " latency " << p.latency_s;
    EXPECT_LE(r.now_s(), 1.3 + 0.02 + 1e-6) << "rover " << i << " latency " << p.latency_s;
  }
  EXPECT_GE(near_bound, 10);
}

TEST(Rover, OtherRoversAreObstacles) {
  const World& w = OpenWorld();
  Rover r(w, 0, 3, Pose2{0, 0, 0}, kEpochUnixS);
  const double radius = r.params().radius_m;
  // Rover 1 is parked 2 m ahead.
  const std::vector<OtherRover> others = {{1, {2.0, 0.0}}};
  while (r.now_s() < 8.0 - 1e-9) {
    r.SetCommand(0.6, 0.0, 0, r.now_s());
    r.Step(0.1, &others);
  }
  ASSERT_EQ(r.collisions().size(), 1u);
  EXPECT_EQ(r.collisions()[0].contact.kind, "rover");
  EXPECT_EQ(r.collisions()[0].contact.index, 1);
  EXPECT_NEAR(r.collisions()[0].contact.point.x(), 2.0 - radius, 0.02);
  // Centre to centre: the steering bias drifts it sideways a little.
  const double gap_m = std::hypot(2.0 - r.truth().pose.x_m, r.truth().pose.y_m);
  EXPECT_GE(gap_m, 2 * radius) << "the overlapping pose is not taken";
  EXPECT_LT(gap_m, 2 * radius + 0.05) << "it drove up to the other rover";
  EXPECT_TRUE(r.truth().in_collision);
  // Without the other rover, the same rover drives on.
  Rover alone(w, 0, 3, Pose2{0, 0, 0}, kEpochUnixS);
  DriveUntil(alone, 8.0, 0.6, 0.0);
  EXPECT_GT(alone.truth().pose.x_m, 2.5);
  EXPECT_TRUE(alone.collisions().empty());
}

TEST(Rover, ParkedRoverHitByAPedestrianRecordsIt) {
  nlohmann::json j = {{"format", "erz-sim-world"},
                      {"version", 1},
                      {"seed", 1},
                      {"options", {{"size_m", 120}, {"raster_m_per_px", 0.2}}},
                      {"anchor", {{"lat_deg", 37.8719}, {"lon_deg", -122.2585}, {"alt_m", 90}}}};
  j["nodes"] = {{-30, 0}, {30, 0}};
  j["edges"] = {{{"a", 0}, {"b", 1}, {"width_m", 3.0}}};
  j["pedestrians"] = {{{"loop", {0, 1}},
                       {"speed_mps", 1.2},
                       {"phase_m", 0.0},
                       {"radius_m", 0.3},
                       {"height_m", 1.7},
                       {"color_bgr", {200, 80, 30}}}};
  const World w = World::FromJson(j);
  // Parked where the pedestrian will be at t = 10 s, far from where it is at t = 0.
  const Eigen::Vector2d spot = w.PedestrianPosition(0, 10.0);
  ASSERT_GT((w.PedestrianPosition(0, 0.0) - spot).norm(), 5.0);
  Rover r(w, 0, 3, Pose2{spot.x(), spot.y(), 0.0}, kEpochUnixS);
  r.Step(15.0);
  ASSERT_GE(r.collisions().size(), 1u) << "no command was ever sent, yet it was hit";
  EXPECT_EQ(r.collisions()[0].contact.kind, "pedestrian");
  EXPECT_NEAR(r.collisions()[0].t_s, 10.0, 0.5);
  EXPECT_EQ(r.truth().pose.x_m, spot.x()) << "a parked rover stays where it is";
}

}  // namespace
}  // namespace erz::sim::rover_test
