// One simulated Earth Rover Zero: command latency, motor and slip dynamics, collisions, and the
// noisy sensors the SDK reports (see rover.h for the model).
#include "sim/rover.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "common/random.h"
#include "common/geodesy.h"

namespace erz::sim {

namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kGravityMps2 = 9.80665;
constexpr double kDeadmanS = 3.0;         // the SDK's default control watchdog
constexpr double kSubstepS = 0.01;        // IMU rate; physics never steps coarser than this
constexpr double kContactMarginM = 0.05;  // a contact lasts while within this of the obstacle
// The link's delay, jitter included, stays within what real ERZ rovers show.
constexpr double kMinLatencyS = 0.3;
constexpr double kMaxLatencyS = 1.3;
constexpr std::size_t kImuKeep = 10;  // records kept in the accels/gyros arrays
constexpr std::size_t kRpmKeep = 10;
constexpr double kMagHorizontalGauss = 0.23;  // roughly Bay Area field strength
constexpr double kMagVerticalGauss = 0.42;    // pointing down in the northern hemisphere
constexpr double kCountsPerGauss = 3000.0;    // frodobots-2k-format.md

using rnd::Gauss;
using rnd::Uniform;

uint64_t MixSeed(uint64_t seed, int index, uint64_t stream) {
  return rnd::MixSeed(seed, static_cast<uint64_t>(index), stream);
}

// Probability that a Poisson process of `rate_per_s` fires within dt_s.
bool Fires(std::mt19937_64& rng, double rate_per_s, double dt_s) {
  return Uniform(rng, 0.0, 1.0) < 1.0 - std::exp(-rate_per_s * dt_s);
}

double Clip(double x, double lo, double hi) { return std::clamp(x, lo, hi); }

double Deadband(double x, double band) { return std::abs(x) < band ? 0.0 : x; }

template <class T>
void PushBounded(std::vector<T>& v, const T& value, std::size_t keep) {
  v.push_back(value);
  if (v.size() > keep) v.erase(v.begin(), v.begin() + static_cast<long>(v.size() - keep));
}

// Into [0, 360): fmod of a tiny negative angle plus 360 rounds to exactly 360, which the SDK
// never reports.
double Wrap360(double deg) {
  deg = std::fmod(deg, 360.0);
  if (deg < 0) deg += 360.0;
  return deg >= 360.0 ? 0.0 : deg;
}

}  // namespace

RoverParams RoverParams::Draw(uint64_t seed, int rover_index) {
  std::mt19937_64 rng(MixSeed(seed, rover_index, 1));
  RoverParams p;
  p.max_linear_mps = Uniform(rng, 0.8, 1.0);
  p.max_angular_rps = Uniform(rng, 1.4, 1.8);
  p.motor_gain = Uniform(rng, 0.8, 1.15);
  p.steering_bias = Uniform(rng, -0.06, 0.06);
  p.deadband = Uniform(rng, 0.05, 0.12);
  p.latency_s = Uniform(rng, 0.3, 1.3);
  p.latency_jitter_s = Uniform(rng, 0.02, 0.08);
  p.motor_tau_s = Uniform(rng, 0.1, 0.25);
  p.slip_at_full_turn = Uniform(rng, 0.15, 0.35);
  p.compass_bias_deg = Uniform(rng, -25.0, 25.0);
  p.compass_noise_deg = Uniform(rng, 2.0, 4.0);
  p.gps_noise_m = Uniform(rng, 0.8, 1.8);
  p.gps_bias_sigma_m = Uniform(rng, 2.0, 4.0);
  p.gps_bias_tau_s = Uniform(rng, 60.0, 180.0);
  return p;
}

Rover::Rover(const World& world, int index, uint64_t seed, Pose2 start, double epoch_unix_s)
    : world_(world),
      index_(index),
      params_(RoverParams::Draw(seed, index)),
      rng_(MixSeed(seed, index, 2)),
      epoch_unix_s_(epoch_unix_s),
      pose_(start) {
  // Start the slow sensor errors in their stationary distributions, so that a short ride is as
  // biased as a long one.
  gps_bias_ = {Gauss(rng_, params_.gps_bias_sigma_m), Gauss(rng_, params_.gps_bias_sigma_m)};
  mag_hard_iron_counts_ = {Uniform(rng_, -200, 200), Uniform(rng_, -200, 200),
                           Uniform(rng_, -200, 200)};
  gyro_bias_dps_ = Uniform(rng_, -0.5, 0.5);
  battery_pct_ = Uniform(rng_, 70.0, 100.0);
  telemetry_.signal_level = 5;
  // Every sensor reports once at t = 0 so that /data is complete from the first request.
  next_gps_s_ = next_compass_s_ = next_rpm_s_ = next_imu_s_ = 0;
  StepSensors();
  // Then the slow sensors run on their own phases, like independent devices.
  next_compass_s_ = Uniform(rng_, 0.3, 1.0);
}

void Rover::SetCommand(double linear, double angular, int lamp, double now_s) {
  if (!std::isfinite(linear)) linear = 0;
  if (!std::isfinite(angular)) angular = 0;
  linear = Clip(linear, -1.0, 1.0);
  angular = Clip(angular, -1.0, 1.0);
  const double jitter = Uniform(rng_, -params_.latency_jitter_s, params_.latency_jitter_s);
  double apply_at = now_s + std::clamp(params_.latency_s + jitter, kMinLatencyS, kMaxLatencyS);
  // The link delivers in order: a command never overtakes an earlier one.
  if (!pending_.empty()) apply_at = std::max(apply_at, pending_.back().apply_at_s);
  pending_.push_back({apply_at, linear, angular, lamp ? 1 : 0});
  // A bounded queue: a client flooding /control cannot grow memory without limit.
  if (pending_.size() > 1000) pending_.pop_front();
  last_command_s_ = now_s;
  last_command_ = {true, linear, angular, now_s};
  deadman_fired_ = false;
}

void Rover::SetFaults(const RoverFaults& faults) {
  faults_ = faults;
  if (faults_.gps_off) {
    telemetry_.latitude = telemetry_.longitude = 1000.0;
    telemetry_.gps_signal = 0;
  }
}

void Rover::Step(double dt_s, const std::vector<OtherRover>* others) {
  while (dt_s > 1e-12) {
    const double h = std::min(kSubstepS, dt_s);
    StepPhysics(h, others);
    StepSensors();
    dt_s -= h;
  }
}

std::optional<Contact> Rover::Obstacle(const Eigen::Vector2d& p, double radius_m, double t_s,
                                       const std::vector<OtherRover>* others) const {
  if (auto hit = world_.Collision(p, radius_m, t_s)) return hit;
  if (!others) return std::nullopt;
  // Every ERZ has the same body, so another rover is a disc of this rover's radius.
  const double other_r = params_.radius_m;
  for (const OtherRover& o : *others) {
    const Eigen::Vector2d d = p - o.center;
    const double n = d.norm();
    if (n < radius_m + other_r) {
      const Eigen::Vector2d q =
          n > 1e-12 ? Eigen::Vector2d(o.center + d * (other_r / n)) : o.center;
      return Contact{"rover", o.index, q};
    }
  }
  return std::nullopt;
}

void Rover::StepPhysics(double dt_s, const std::vector<OtherRover>* others) {
  // The SDK's dead-man watchdog: with no command for 3 s it sends a stop, which travels over
  // the same delayed link as any command.
  if (!deadman_fired_ && now_s_ - last_command_s_ >= kDeadmanS) {
    deadman_fired_ = true;
    double apply_at = last_command_s_ + kDeadmanS + params_.latency_s;
    if (!pending_.empty()) apply_at = std::max(apply_at, pending_.back().apply_at_s);
    pending_.push_back({apply_at, 0.0, 0.0, lamp_});
  }
  while (!pending_.empty() && pending_.front().apply_at_s <= now_s_) {
    cmd_linear_ = pending_.front().linear;
    cmd_angular_ = pending_.front().angular;
    lamp_ = pending_.front().lamp;
    pending_.pop_front();
  }

  // Motor targets: deadband on the raw command, then the wheel mismatch (steering bias) that
  // bends the path whenever the motors turn at all, then gain and limits.
  const double lin = Deadband(cmd_linear_, params_.deadband);
  double ang = Deadband(cmd_angular_, params_.deadband);
  if (lin != 0.0 || ang != 0.0) ang += params_.steering_bias;
  const double v_target = Clip(params_.motor_gain * lin * params_.max_linear_mps,
                               -params_.max_linear_mps, params_.max_linear_mps);
  const double w_target = Clip(params_.motor_gain * ang * params_.max_angular_rps,
                               -params_.max_angular_rps, params_.max_angular_rps);
  const double alpha = 1.0 - std::exp(-dt_s / params_.motor_tau_s);
  wheel_v_mps_ += alpha * (v_target - wheel_v_mps_);
  wheel_w_rps_ += alpha * (w_target - wheel_w_rps_);
  // A stopping motor reaches zero; the exponential alone never would.
  if (v_target == 0.0 && std::abs(wheel_v_mps_) < 1e-4) wheel_v_mps_ = 0.0;
  if (w_target == 0.0 && std::abs(wheel_w_rps_) < 1e-4) wheel_w_rps_ = 0.0;

  // Skid-steer slip: the harder the turn, the more of the wheels' differential is lost.
  const double turn_frac = std::min(1.0, std::abs(wheel_w_rps_) / params_.max_angular_rps);
  v_mps_ = wheel_v_mps_;
  w_rps_ = wheel_w_rps_ * (1.0 - params_.slip_at_full_turn * turn_frac);

  const Pose2 next = IntegrateUnicycle(pose_, v_mps_, w_rps_, dt_s);
  const double t_next = now_s_ + dt_s;
  // Checked every step, also when parked: pedestrians and other rovers move into a rover that
  // stands still, and that contact is a collision too.
  const std::optional<Contact> hit = Obstacle(next.translation(), params_.radius_m, t_next, others);
  if (hit) {
    // The overlapping pose is not taken; the bumper stops the motors.
    if (!in_collision_) collisions_.push_back({t_next, pose_, *hit});
    in_collision_ = true;
    wheel_v_mps_ = wheel_w_rps_ = v_mps_ = w_rps_ = 0.0;
  } else {
    pose_ = next;
    if (in_collision_) {
      in_collision_ =
          Obstacle(pose_.translation(), params_.radius_m + kContactMarginM, t_next, others)
              .has_value();
    }
  }

  const double use = 0.3 + 0.7 * std::min(1.0, std::abs(v_mps_) / params_.max_linear_mps);
  battery_pct_ = std::max(0.0, battery_pct_ - params_.battery_drain_pct_per_s * use * dt_s);
  now_s_ = t_next;
}

void Rover::StepSensors() {
  const double unix_s = epoch_unix_s_ + now_s_;
  Telemetry& tel = telemetry_;

  // IMU, 100 Hz. Accelerometer in g (x up, y left, z backward), gyroscope deg/s (x = yaw).
  if (now_s_ >= next_imu_s_ - 1e-9) {
    const double a_long = (v_mps_ - prev_v_mps_) / 0.01;
    prev_v_mps_ = v_mps_;
    const double a_lat = v_mps_ * w_rps_;
    const double rough = std::abs(v_mps_) * 0.08 + 0.01;  // vibration grows with speed
    PushBounded(tel.accels,
                {1.0 + Gauss(rng_, rough), a_lat / kGravityMps2 + Gauss(rng_, rough),
                 -a_long / kGravityMps2 + Gauss(rng_, rough), unix_s},
                kImuKeep);
    PushBounded(tel.gyros,
                {w_rps_ * 180.0 / kPi + gyro_bias_dps_ + Gauss(rng_, 0.3), Gauss(rng_, 0.5),
                 Gauss(rng_, 0.5), unix_s},
                kImuKeep);
    tel.vibration = std::abs(rough * 3.0 + Gauss(rng_, 0.01));
    next_imu_s_ = std::max(next_imu_s_ + 0.01, now_s_ + 0.005);
  }

  // Wheel rpm, 10 Hz, from the wheels' own speeds (before slip): in turns this over-reports
  // the yaw rate.
  if (now_s_ >= next_rpm_s_ - 1e-9) {
    const double half_track = 0.5 * params_.track_m;
    const double left_mps = wheel_v_mps_ - wheel_w_rps_ * half_track;
    const double right_mps = wheel_v_mps_ + wheel_w_rps_ * half_track;
    const double to_rpm = 60.0 / (2.0 * kPi * params_.wheel_radius_m);
    auto rpm = [&](double mps) {
      if (std::abs(mps) < 1e-4) return 0.0;  // a stopped motor reads exactly zero
      return mps * to_rpm * (1.0 + Gauss(rng_, 0.02)) + Gauss(rng_, 0.5);
    };
    const std::array<double, 5> rec = {rpm(left_mps), rpm(right_mps), rpm(left_mps), rpm(right_mps),
                                       unix_s};
    PushBounded(tel.rpms, rec, kRpmKeep);
    const double mean_rpm = 0.25 * (rec[0] + rec[1] + rec[2] + rec[3]);
    tel.speed = std::abs(mean_rpm) / to_rpm;
    next_rpm_s_ += 0.1;
    if (next_rpm_s_ < now_s_) next_rpm_s_ = now_s_ + 0.1;
  }

  // GPS, about 1 Hz: drifting bias (Ornstein-Uhlenbeck), white noise, jumps and dropouts.
  if (now_s_ >= next_gps_s_ - 1e-9) {
    const double dt = std::max(0.0, now_s_ - last_gps_s_);
    last_gps_s_ = now_s_;
    const double decay = std::exp(-dt / params_.gps_bias_tau_s);
    const double kick = params_.gps_bias_sigma_m * std::sqrt(1.0 - decay * decay);
    gps_bias_ = decay * gps_bias_ + Eigen::Vector2d(Gauss(rng_, kick), Gauss(rng_, kick));
    if (now_s_ >= gps_jump_until_s_ && Fires(rng_, params_.gps_jump_per_s, dt)) {
      const double r = Uniform(rng_, 10.0, 50.0), a = Uniform(rng_, -kPi, kPi);
      gps_jump_ = {r * std::cos(a), r * std::sin(a)};
      gps_jump_until_s_ = now_s_ + Uniform(rng_, 2.0, 8.0);
    }
    if (now_s_ >= gps_dropout_until_s_ && Fires(rng_, params_.gps_dropout_per_s, dt)) {
      gps_dropout_until_s_ = now_s_ + Uniform(rng_, 3.0, 15.0);
    }
    if (now_s_ < gps_dropout_until_s_ || faults_.gps_off) {
      tel.latitude = tel.longitude = 1000.0;  // the FrodoBots no-fix sentinel
      tel.gps_signal = 0;
    } else {
      Eigen::Vector2d p =
          pose_.translation() + gps_bias_ +
          Eigen::Vector2d(Gauss(rng_, params_.gps_noise_m), Gauss(rng_, params_.gps_noise_m));
      if (now_s_ < gps_jump_until_s_) p += gps_jump_;
      const geo::LatLon ll = world_.frame().ToLatLon({p.x(), p.y(), 0.0});
      tel.latitude = ll.lat_deg;
      tel.longitude = ll.lon_deg;
      tel.gps_signal = std::round(Clip(80.0 + Gauss(rng_, 8.0), 30.0, 100.0));
    }
    next_gps_s_ = now_s_ + 1.0 + Uniform(rng_, -0.05, 0.05);
  }

  // Compass and magnetometer, about 1 Hz, both carrying the rover's uncalibrated bias.
  if (now_s_ >= next_compass_s_ - 1e-9) {
    const double heading_deg = geo::EnuRadToCompassDeg(pose_.theta_rad) + params_.compass_bias_deg +
                               Gauss(rng_, params_.compass_noise_deg);
    tel.orientation_deg = Wrap360(heading_deg);
    // North expressed in the body: forward cos(psi), left sin(psi); axes x up, y left (west
    // when facing north), z backward (south when facing north).
    const double psi = tel.orientation_deg * kPi / 180.0;
    const double h = kMagHorizontalGauss * kCountsPerGauss;
    const double noise = 8.0;
    tel.mags = {
        {-kMagVerticalGauss * kCountsPerGauss + mag_hard_iron_counts_.x() + Gauss(rng_, noise),
         h * std::sin(psi) + mag_hard_iron_counts_.y() + Gauss(rng_, noise),
         -h * std::cos(psi) + mag_hard_iron_counts_.z() + Gauss(rng_, noise), unix_s}};
    next_compass_s_ = now_s_ + 1.0 + Uniform(rng_, -0.05, 0.05);
  }

  // Cellular signal wanders slowly between 3 and 5 bars.
  if (now_s_ >= signal_level_until_s_) {
    const double u = Uniform(rng_, 0, 1);
    tel.signal_level = u < 0.7 ? 5 : (u < 0.93 ? 4 : 3);
    signal_level_until_s_ = now_s_ + Uniform(rng_, 10.0, 60.0);
  }

  tel.battery_pct = std::round(battery_pct_);
  tel.lamp = lamp_;
  tel.timestamp_s = unix_s;
}

TruthSample Rover::truth() const {
  TruthSample t;
  t.t_s = now_s_;
  t.pose = pose_;
  t.v_mps = v_mps_;
  t.w_rps = w_rps_;
  t.in_collision = in_collision_;
  t.collisions = static_cast<int>(collisions_.size());
  return t;
}

std::optional<geo::LatLon> Rover::ReportedPosition() const {
  if (!geo::IsValidLatLon(telemetry_.latitude, telemetry_.longitude)) return std::nullopt;
  return geo::LatLon{telemetry_.latitude, telemetry_.longitude, 0.0};
}

}  // namespace erz::sim
