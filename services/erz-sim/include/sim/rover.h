// One simulated Earth Rover Zero: true dynamics with the real robot's faults, and its sensors as
// the SDK reports them. Two noise profiles (NoiseProfile): `clean`, the first model, kept bit for
// bit so that earlier figures stay reproducible, and `erz` (the default), which adds the label
// noise that real rides carry (docs/ARCHITECTURE.md, "erz noise profile", has the table).
//
// Dynamics (true state, ENU): normalized commands in [-1, 1] are delayed by the command latency
// (0.3-1.3 s; constant per rover under clean, wandering within the ride under erz), pass a
// deadband, are scaled by the per-rover motor gain and steering bias and the max speeds, filtered
// by a first-order motor lag, and lose part of the yaw rate to slip in turns (the wheel rpm still
// reports the wheels' own differential, so rpm over-reports turning). Under erz the body also
// loses part of its forward speed to slip (0-25 %, wandering in time, larger on grass, on rough
// patches of the ground and in turns), so rpm over-reports speed as well.
// A pose that would overlap an obstacle (world obstacles, pedestrians and the fleet's other
// rovers) is not taken: the rover stops and a collision is recorded. Under clean the bumper stops
// the motors; under erz the wheels keep turning as commanded while the body stays put. Overlap is
// checked every step, so a parked rover that a pedestrian walks into records a collision as well.
// The command delay, jitter included, stays within 0.3-1.3 s.
// With no command for 3 s (dead-man), the rover stops. The battery drains with time and motion.
//
// Sensors: GPS about 1 Hz (slowly drifting bias of a few metres, white noise, occasional 10-50 m
// jumps, no-fix dropouts reported as lat = lon = 1000), compass about 1 Hz with a per-rover bias
// (under erz also a heading-dependent soft-iron error and a motor-induced disturbance that grows
// with turning and vibration, in orientation and mags alike), IMU (accelerometer in g, gyroscope
// in deg/s) about 100 Hz, wheel rpm about 10 Hz (under erz lagging the wheels by 0.2-1 s, with
// stale and all-zero stretches, and some rides without any rpm).
//
// Not thread-safe; the fleet engine serializes access.
#pragma once

#include <array>
#include <cstdint>
#include <deque>
#include <optional>
#include <random>
#include <string_view>
#include <utility>
#include <vector>

#include "common/se2.h"
#include "sim/world.h"

namespace erz::sim {

// Which sensor and slip model a rover carries.
enum class NoiseProfile : uint8_t {
  kClean = 0,  // the first model: exact wheel speed (slip on yaw only, a fixed fraction), rpm of
               // the wheels now, constant compass bias plus white noise, constant latency
  kErz = 1,    // kClean plus the noise sources of real ERZ rides (the erz_* fields below)
};
// "clean" or "erz".
const char* NoiseProfileName(NoiseProfile profile);
// The profile named `name` ("clean" or "erz"), nullopt for any other name.
std::optional<NoiseProfile> ParseNoiseProfile(std::string_view name);

// Per-rover constants, drawn from (seed, rover index). None of these is visible through the SDK.
struct RoverParams {
  double max_linear_mps = 0.9;
  double max_angular_rps = 1.6;
  double motor_gain = 1.0;      // multiplies commanded speeds, 0.8-1.15
  double steering_bias = 0.0;   // added to the normalized angular command, +-0.06
  double deadband = 0.08;       // |command| below this does not move the motors
  double latency_s = 0.6;       // command latency, 0.3-1.3 s
  double latency_jitter_s = 0.05;
  double motor_tau_s = 0.15;    // first-order motor lag
  double slip_at_full_turn = 0.25;  // fraction of yaw rate lost at |w| = max
  double radius_m = 0.22;       // collision radius
  double wheel_radius_m = 0.05;
  double track_m = 0.30;
  double compass_bias_deg = 0;  // -25..25
  double compass_noise_deg = 3;
  double gps_noise_m = 1.2;
  double gps_bias_sigma_m = 3.0;    // stationary std of the drifting bias
  double gps_bias_tau_s = 120.0;    // correlation time of the bias
  double gps_jump_per_s = 1.0 / 240;  // rate of 10-50 m jumps (each lasts 2-8 s)
  double gps_dropout_per_s = 1.0 / 400;  // rate of no-fix dropouts (each lasts 3-15 s)
  double battery_drain_pct_per_s = 100.0 / (5 * 3600);  // 5 h on a charge at full use

  // The erz profile's noise (all zero or off under clean, which never reads them). Ranges are
  // those Draw uses; docs/ARCHITECTURE.md gives the reason for each.
  NoiseProfile profile = NoiseProfile::kClean;
  // Longitudinal slip: the body's speed is the wheels' times (1 - s), s clipped to [0, 0.25],
  // s = base + OU wander + terrain (grass, rough patches) + turn * |w| / max_angular_rps.
  double slip_long_base = 0;      // 0.02-0.07
  double slip_long_sigma = 0;     // stationary std of the wander, 0.02-0.04
  double slip_tau_s = 30;         // wander correlation time, 15-45 s (also of the yaw slip)
  double slip_long_turn = 0;      // extra at a full turn, 0.05-0.12
  double slip_grass = 0;          // extra on grass, 0.03-0.08 (rough patches add up to 0.05)
  double slip_yaw_sigma = 0;      // relative wander of slip_at_full_turn, 0.1-0.25
  // Wheel rpm.
  double rpm_lag_s = 0;           // mean lag of the readings behind the wheels, 0.2-1.0 s
  double rpm_lag_sigma_s = 0;     // its wander, 0.05-0.15 s (clipped to 0.2-1.0 s)
  double rpm_stale_per_s = 0;     // rate of stale stretches (the last reading repeats), 1/90-1/30
  double rpm_zero_per_s = 0;      // rate of all-zero stretches while moving, 1/400-1/120
  bool rpm_missing = false;       // the whole ride has no rpm (probability 0.06 per rover)
  // Compass: soft-iron error A sin(psi + a) + B sin(2 psi + b) (psi the true compass heading),
  // plus a motor-induced deflection and noise that grow with turning and vibration.
  double compass_soft1_deg = 0;   // A, 4-12
  double compass_soft1_phase_rad = 0;
  double compass_soft2_deg = 0;   // B, 1-6
  double compass_soft2_phase_rad = 0;
  double compass_motor_deg = 0;   // deflection at full differential (turn) current, 2-8, signed
  double compass_vibration_deg = 0;  // extra noise std at full motor load, 2-6
  // Command latency: an OU wander around latency_s, clipped to 0.3-1.3 s.
  double latency_sigma_s = 0;     // 0.08-0.2
  double latency_tau_s = 30;      // 15-60 s

  // The base fields come from stream (seed, rover_index) exactly as under clean, whatever the
  // profile; the erz fields from a stream of their own, so a clean rover is the same as before.
  static RoverParams Draw(uint64_t seed, int rover_index,
                          NoiseProfile profile = NoiseProfile::kErz);
};

// Everything GET /data returns, in the SDK's own units (see shared/reference/earth-rovers-sdk.md).
struct Telemetry {
  double battery_pct = 100;
  int signal_level = 5;
  double orientation_deg = 0;  // compass, clockwise from north, 0-360
  int lamp = 0;
  double speed = 0;            // |v| in m/s as the rover estimates it from rpm
  double gps_signal = 100;     // 0 when there is no fix
  double latitude = 0, longitude = 0;  // 1000, 1000 when there is no fix
  double vibration = 0;
  double timestamp_s = 0;      // unix seconds of the latest update
  std::vector<std::array<double, 4>> accels;  // [x, y, z, t] g
  std::vector<std::array<double, 4>> gyros;   // [x, y, z, t] deg/s
  std::vector<std::array<double, 4>> mags;    // [x, y, z, t] raw counts
  std::vector<std::array<double, 5>> rpms;    // [fl, fr, rl, rr, t]
};

// Simulator-only ground truth; never served through the SDK API.
struct TruthSample {
  double t_s = 0;  // simulated seconds
  Pose2 pose;
  double v_mps = 0, w_rps = 0;
  bool in_collision = false;
  int collisions = 0;  // count so far
};

// Another rover of the same fleet, as an obstacle for this one.
struct OtherRover {
  int index = 0;           // its rover index
  Eigen::Vector2d center;  // ENU metres
};

struct CollisionEvent {
  double t_s = 0;
  Pose2 pose;
  Contact contact;
};

// Faults injected through the simulator-only API (POST /sim/fault, sim_server.h) so that tests
// can show what a client does when the rover's sensors or its SDK fail. All off by default.
struct RoverFaults {
  bool camera_stall = false;  // the SDK's cameras repeat the frame (and timestamp) of the moment
                              // the stall began (SdkService keeps it)
  bool gps_off = false;       // no fix from the moment it is set: lat = lon = 1000, gps_signal 0
  bool sdk_error = false;     // the SDK's GET endpoints answer 500 (SdkService); POST /control
                              // keeps working, so that a client's stop still lands
};

// The last command the SDK handed to the rover (before its latency), as received.
struct ReceivedCommand {
  bool any = false;  // false until the first command
  double linear = 0, angular = 0;  // clipped to [-1, 1]
  double t_s = 0;                  // simulated time of receipt
};

class Rover {
 public:
  // `epoch_unix_s` is the unix time of simulated t = 0 (for SDK timestamps). The parameters are
  // RoverParams::Draw(seed, index, profile).
  Rover(const World& world, int index, uint64_t seed, Pose2 start, double epoch_unix_s,
        NoiseProfile profile = NoiseProfile::kErz);

  // A new normalized command at simulated time now_s; values are clipped to [-1, 1]. It takes
  // effect after the rover's latency.
  void SetCommand(double linear, double angular, int lamp, double now_s);
  // Advances physics and sensors from the current time to now_s + dt_s. `others`, when given,
  // are the fleet's other rovers near this one: discs of this rover's radius, held where they
  // are for the step (Contact kind "rover", index = OtherRover::index).
  void Step(double dt_s, const std::vector<OtherRover>* others = nullptr);

  double now_s() const { return now_s_; }
  int index() const { return index_; }
  const RoverParams& params() const { return params_; }
  const Telemetry& telemetry() const { return telemetry_; }
  TruthSample truth() const;
  const std::vector<CollisionEvent>& collisions() const { return collisions_; }
  // The GPS position the rover reports now (for the 15 m checkpoint rule), nullopt without fix.
  std::optional<geo::LatLon> ReportedPosition() const;
  double last_command_s() const { return last_command_s_; }
  const ReceivedCommand& last_command() const { return last_command_; }
  // Replaces the injected faults; gps_off takes effect at once (the next /data says no fix).
  void SetFaults(const RoverFaults& faults);
  const RoverFaults& faults() const { return faults_; }

 private:
  // Implementation state is the implementer's choice; keep it private.
  struct PendingCommand {
    double apply_at_s;
    double linear, angular;
    int lamp;
  };
  void StepPhysics(double dt_s, const std::vector<OtherRover>* others);
  // First obstacle (world or another rover) a disc of radius_m at p overlaps at t_s.
  std::optional<Contact> Obstacle(const Eigen::Vector2d& p, double radius_m, double t_s,
                                  const std::vector<OtherRover>* others) const;
  void StepSensors();
  // erz only: advances the slow wandering errors (slip, latency, rpm lag) to now_s_.
  void StepWander();
  // erz only: slip fractions (longitudinal, yaw) at the current pose and turn.
  std::pair<double, double> Slip(double turn_frac) const;
  // erz only: the latency a command sent now gets, before jitter.
  double LatencyNow() const;
  // erz only: the rpm record of the wheels rpm_lag ago, with stale and zero stretches.
  std::array<double, 5> ErzRpm(double unix_s);

  const World& world_;
  int index_;
  RoverParams params_;
  std::mt19937_64 rng_;
  double epoch_unix_s_;
  double now_s_ = 0;
  Pose2 pose_;
  double v_mps_ = 0, w_rps_ = 0;          // actual body velocities
  double wheel_v_mps_ = 0, wheel_w_rps_ = 0;  // what the wheels do (before slip)
  double cmd_linear_ = 0, cmd_angular_ = 0;   // applied (after latency)
  int lamp_ = 0;
  double last_command_s_ = -1e9;
  ReceivedCommand last_command_;
  RoverFaults faults_;
  std::deque<PendingCommand> pending_;
  bool in_collision_ = false;
  std::vector<CollisionEvent> collisions_;
  Telemetry telemetry_;
  // Sensor state.
  Eigen::Vector2d gps_bias_{0, 0};
  Eigen::Vector2d gps_jump_{0, 0};
  double gps_jump_until_s_ = -1, gps_dropout_until_s_ = -1;
  double next_gps_s_ = 0, next_compass_s_ = 0, next_imu_s_ = 0, next_rpm_s_ = 0;
  double last_gps_s_ = 0;            // time of the previous GPS fix attempt (bias update)
  double battery_pct_ = 100;
  bool deadman_fired_ = true;        // no motion command yet, so nothing to stop
  double prev_v_mps_ = 0;            // for the longitudinal acceleration
  Eigen::Vector3d mag_hard_iron_counts_{0, 0, 0};  // uncalibrated magnetometer offset
  double gyro_bias_dps_ = 0;
  double signal_level_until_s_ = 0;
  // erz state (untouched under clean), drawn from its own stream.
  bool erz_ = false;
  std::mt19937_64 noise_rng_;
  double next_wander_s_ = 0, last_wander_s_ = 0;
  double slip_long_ou_ = 0, slip_yaw_ou_ = 0, latency_ou_s_ = 0, rpm_lag_ou_s_ = 0;
  struct WheelSample {
    double t_s, left_mps, right_mps;
  };
  std::deque<WheelSample> wheel_history_;  // the last ~1.2 s, for the rpm lag
  double rpm_stale_until_s_ = -1, rpm_zero_until_s_ = -1;
  std::array<double, 4> rpm_stale_values_{0, 0, 0, 0};
  double last_rpm_tick_s_ = 0;
};

}  // namespace erz::sim
