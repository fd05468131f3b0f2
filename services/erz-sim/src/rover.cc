// One simulated Earth Rover Zero: command latency, motor and slip dynamics, collisions, and the
// noisy sensors the SDK reports (see rover.h for the model). The clean profile's code path is the
// first model unchanged (same draws from rng_ in the same order); everything the erz profile adds
// draws from noise_rng_, so it never shifts a clean rover's random stream.
#include "sim/rover.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "common/geodesy.h"
#include "common/random.h"

namespace erz::sim {

namespace {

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
// erz profile.
constexpr double kMaxLongSlip = 0.25;  // the body never loses more than this of wheel speed
constexpr double kMaxYawSlip = 0.6;
constexpr double kMinRpmLagS = 0.2, kMaxRpmLagS = 1.0;
constexpr double kWheelHistoryS = 1.2;      // longer than the largest rpm lag
constexpr double kWanderStepS = 0.1;        // the slow errors advance at 10 Hz
constexpr double kRoughCellM = 6.0;         // size of the ground's rough patches
constexpr double kRoughSlip = 0.05;         // extra slip on the roughest patch
constexpr double kPlazaSlip = 0.01;         // paving: a little more than the path
constexpr double kRpmMissingChance = 0.06;  // rides whose rpm never arrives

using rnd::Gauss;
using rnd::Uniform;

uint64_t MixSeed(uint64_t seed, int index, uint64_t stream) {
  return rnd::MixSeed(seed, static_cast<uint64_t>(index), stream);
}

// Probability that a Poisson process of `rate_per_s` fires within dt_s.
bool Fires(std::mt19937_64& rng, double rate_per_s, double dt_s) {
  return Uniform(rng, 0.0, 1.0) < 1.0 - std::exp(-rate_per_s * dt_s);
}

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

// One Ornstein-Uhlenbeck step of dt with stationary std sigma and correlation time tau.
double OuStep(std::mt19937_64& rng, double x, double sigma, double tau_s, double dt_s) {
  const double decay = std::exp(-dt_s / tau_s);
  return decay * x + Gauss(rng, sigma * std::sqrt(1.0 - decay * decay));
}

// Smooth value noise in [0, 1] over the ground, a fixed field per world seed (bilinear between
// hashed cell corners): patches of loose gravel, wet grass and bumps that no map shows.
double RoughAt(uint64_t world_seed, const Eigen::Vector2d& p) {
  const double gx = p.x() / kRoughCellM, gy = p.y() / kRoughCellM;
  const double fx = std::floor(gx), fy = std::floor(gy);
  const double u = gx - fx, v = gy - fy;
  auto corner = [&](double cx, double cy) {
    const uint64_t h = rnd::SplitMix64(
        rnd::SplitMix64(world_seed ^ 0x5011ull) ^
        rnd::SplitMix64(static_cast<uint64_t>(static_cast<int64_t>(cx) * 73856093 ^
                                              static_cast<int64_t>(cy) * 19349663)));
    return static_cast<double>(h >> 11) * 0x1.0p-53;
  };
  const double su = u * u * (3 - 2 * u), sv = v * v * (3 - 2 * v);
  const double a = corner(fx, fy) + su * (corner(fx + 1, fy) - corner(fx, fy));
  const double b = corner(fx, fy + 1) + su * (corner(fx + 1, fy + 1) - corner(fx, fy + 1));
  return a + sv * (b - a);
}

}  // namespace

const char* NoiseProfileName(NoiseProfile profile) {
  return profile == NoiseProfile::kClean ? "clean" : "erz";
}

std::optional<NoiseProfile> ParseNoiseProfile(std::string_view name) {
  if (name == "clean") return NoiseProfile::kClean;
  if (name == "erz") return NoiseProfile::kErz;
  return std::nullopt;
}

RoverParams RoverParams::Draw(uint64_t seed, int rover_index, NoiseProfile profile) {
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
  p.profile = profile;
  if (profile == NoiseProfile::kClean) return p;
  std::mt19937_64 erz(MixSeed(seed, rover_index, 3));
  p.slip_long_base = Uniform(erz, 0.02, 0.07);
  p.slip_long_sigma = Uniform(erz, 0.02, 0.04);
  p.slip_tau_s = Uniform(erz, 15.0, 45.0);
  p.slip_long_turn = Uniform(erz, 0.05, 0.12);
  p.slip_grass = Uniform(erz, 0.03, 0.08);
  p.slip_yaw_sigma = Uniform(erz, 0.1, 0.25);
  p.rpm_lag_s = Uniform(erz, 0.2, 1.0);
  p.rpm_lag_sigma_s = Uniform(erz, 0.05, 0.15);
  p.rpm_stale_per_s = Uniform(erz, 1.0 / 90, 1.0 / 30);
  p.rpm_zero_per_s = Uniform(erz, 1.0 / 400, 1.0 / 120);
  p.rpm_missing = Uniform(erz, 0.0, 1.0) < kRpmMissingChance;
  p.compass_soft1_deg = Uniform(erz, 4.0, 12.0);
  p.compass_soft1_phase_rad = Uniform(erz, -kPi, kPi);
  p.compass_soft2_deg = Uniform(erz, 1.0, 6.0);
  p.compass_soft2_phase_rad = Uniform(erz, -kPi, kPi);
  p.compass_motor_deg = Uniform(erz, 2.0, 8.0);  // one draw per statement (common/random.h)
  if (Uniform(erz, 0.0, 1.0) < 0.5) p.compass_motor_deg = -p.compass_motor_deg;
  p.compass_vibration_deg = Uniform(erz, 2.0, 6.0);
  p.latency_sigma_s = Uniform(erz, 0.08, 0.2);
  p.latency_tau_s = Uniform(erz, 15.0, 60.0);
  return p;
}

Rover::Rover(const World& world, int index, uint64_t seed, Pose2 start, double epoch_unix_s,
             NoiseProfile profile)
    : world_(world),
      index_(index),
      params_(RoverParams::Draw(seed, index, profile)),
      rng_(MixSeed(seed, index, 2)),
      epoch_unix_s_(epoch_unix_s),
      pose_(start),
      erz_(profile == NoiseProfile::kErz),
      noise_rng_(MixSeed(seed, index, 4)) {
  if (erz_) {
    // The wandering errors start in their stationary distributions too.
    slip_long_ou_ = Gauss(noise_rng_, params_.slip_long_sigma);
    slip_yaw_ou_ = Gauss(noise_rng_, params_.slip_yaw_sigma);
    latency_ou_s_ = Gauss(noise_rng_, params_.latency_sigma_s);
    rpm_lag_ou_s_ = Gauss(noise_rng_, params_.rpm_lag_sigma_s);
    wheel_history_.push_back({0.0, 0.0, 0.0});
  }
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
  linear = std::clamp(linear, -1.0, 1.0);
  angular = std::clamp(angular, -1.0, 1.0);
  const double jitter = Uniform(rng_, -params_.latency_jitter_s, params_.latency_jitter_s);
  const double latency = erz_ ? LatencyNow() : params_.latency_s;
  double apply_at = now_s + std::clamp(latency + jitter, kMinLatencyS, kMaxLatencyS);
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

double Rover::LatencyNow() const {
  return std::clamp(params_.latency_s + latency_ou_s_, kMinLatencyS, kMaxLatencyS);
}

void Rover::StepWander() {
  if (now_s_ < next_wander_s_ - 1e-9) return;
  const double dt = now_s_ - last_wander_s_;
  last_wander_s_ = now_s_;
  next_wander_s_ = now_s_ + kWanderStepS;
  if (dt <= 0) return;
  slip_long_ou_ =
      OuStep(noise_rng_, slip_long_ou_, params_.slip_long_sigma, params_.slip_tau_s, dt);
  slip_yaw_ou_ = OuStep(noise_rng_, slip_yaw_ou_, params_.slip_yaw_sigma, params_.slip_tau_s, dt);
  latency_ou_s_ =
      OuStep(noise_rng_, latency_ou_s_, params_.latency_sigma_s, params_.latency_tau_s, dt);
  // The rpm lag wanders faster: it is the SDK's buffering, not the ground.
  rpm_lag_ou_s_ = OuStep(noise_rng_, rpm_lag_ou_s_, params_.rpm_lag_sigma_s, 10.0, dt);
}

std::pair<double, double> Rover::Slip(double turn_frac) const {
  const Eigen::Vector2d p = pose_.translation();
  double terrain = 0;
  switch (world_.SurfaceAt(p)) {
    case Surface::kGrass:
      terrain = params_.slip_grass;
      break;
    case Surface::kPlaza:
      terrain = kPlazaSlip;
      break;
    default:
      break;
  }
  terrain += kRoughSlip * RoughAt(world_.seed(), p);
  const double s_long = std::clamp(
      params_.slip_long_base + slip_long_ou_ + terrain + params_.slip_long_turn * turn_frac, 0.0,
      kMaxLongSlip);
  // Skid-steer scrub: a harder turn on looser ground loses more of the wheels' differential.
  const double s_yaw =
      std::clamp(params_.slip_at_full_turn * turn_frac * (1.0 + slip_yaw_ou_) + terrain * turn_frac,
                 0.0, kMaxYawSlip);
  return {s_long, s_yaw};
}

void Rover::StepPhysics(double dt_s, const std::vector<OtherRover>* others) {
  if (erz_) StepWander();
  // The SDK's dead-man watchdog: with no command for 3 s it sends a stop, which travels over
  // the same delayed link as any command.
  if (!deadman_fired_ && now_s_ - last_command_s_ >= kDeadmanS) {
    deadman_fired_ = true;
    double apply_at = last_command_s_ + kDeadmanS + (erz_ ? LatencyNow() : params_.latency_s);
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
  const double v_target = std::clamp(params_.motor_gain * lin * params_.max_linear_mps,
                                     -params_.max_linear_mps, params_.max_linear_mps);
  const double w_target = std::clamp(params_.motor_gain * ang * params_.max_angular_rps,
                                     -params_.max_angular_rps, params_.max_angular_rps);
  const double alpha = 1.0 - std::exp(-dt_s / params_.motor_tau_s);
  wheel_v_mps_ += alpha * (v_target - wheel_v_mps_);
  wheel_w_rps_ += alpha * (w_target - wheel_w_rps_);
  // A stopping motor reaches zero; the exponential alone never would.
  if (v_target == 0.0 && std::abs(wheel_v_mps_) < 1e-4) wheel_v_mps_ = 0.0;
  if (w_target == 0.0 && std::abs(wheel_w_rps_) < 1e-4) wheel_w_rps_ = 0.0;

  // Skid-steer slip: the harder the turn, the more of the wheels' differential is lost.
  const double turn_frac = std::min(1.0, std::abs(wheel_w_rps_) / params_.max_angular_rps);
  if (erz_) {
    const auto [s_long, s_yaw] = Slip(turn_frac);
    v_mps_ = wheel_v_mps_ * (1.0 - s_long);
    w_rps_ = wheel_w_rps_ * (1.0 - s_yaw);
  } else {
    v_mps_ = wheel_v_mps_;
    w_rps_ = wheel_w_rps_ * (1.0 - params_.slip_at_full_turn * turn_frac);
  }

  const Pose2 next = IntegrateUnicycle(pose_, v_mps_, w_rps_, dt_s);
  const double t_next = now_s_ + dt_s;
  // Checked every step, also when parked: pedestrians and other rovers move into a rover that
  // stands still, and that contact is a collision too.
  const std::optional<Contact> hit = Obstacle(next.translation(), params_.radius_m, t_next, others);
  if (hit) {
    // The overlapping pose is not taken. Under clean the bumper stops the motors; under erz the
    // wheels keep turning against the obstacle (the rpm says it moves), only the body stops.
    if (!in_collision_) collisions_.push_back({t_next, pose_, *hit});
    in_collision_ = true;
    v_mps_ = w_rps_ = 0.0;
    if (!erz_) wheel_v_mps_ = wheel_w_rps_ = 0.0;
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
  if (erz_) {
    const double half_track = 0.5 * params_.track_m;
    wheel_history_.push_back({now_s_, wheel_v_mps_ - wheel_w_rps_ * half_track,
                              wheel_v_mps_ + wheel_w_rps_ * half_track});
    while (wheel_history_.size() > 2 && wheel_history_[1].t_s < now_s_ - kWheelHistoryS) {
      wheel_history_.pop_front();
    }
  }
}

std::array<double, 5> Rover::ErzRpm(double unix_s) {
  const double dt = std::max(0.0, now_s_ - last_rpm_tick_s_);
  last_rpm_tick_s_ = now_s_;
  // The wheels as they were rpm_lag ago (the newest sample not after that time), stamped now.
  const double lag = std::clamp(params_.rpm_lag_s + rpm_lag_ou_s_, kMinRpmLagS, kMaxRpmLagS);
  const double at = now_s_ - lag;
  const WheelSample* w = &wheel_history_.front();
  for (const WheelSample& s : wheel_history_) {
    if (s.t_s > at + 1e-9) break;
    w = &s;
  }
  const double to_rpm = 60.0 / (2.0 * kPi * params_.wheel_radius_m);
  auto rpm = [&](double mps) {
    if (std::abs(mps) < 1e-4) return 0.0;
    // One draw per statement: the order of the draws must not depend on the compiler (the
    // operands of + and a call's arguments are unsequenced). This is the order GCC took.
    const double gain = Gauss(noise_rng_, 0.02);
    const double offset = Gauss(noise_rng_, 0.5);
    return mps * to_rpm * (1.0 + gain) + offset;
  };
  std::array<double, 4> values = {rpm(w->left_mps), rpm(w->right_mps), rpm(w->left_mps),
                                  rpm(w->right_mps)};
  if (now_s_ >= rpm_stale_until_s_ && now_s_ >= rpm_zero_until_s_) {
    if (Fires(noise_rng_, params_.rpm_stale_per_s, dt)) {
      rpm_stale_until_s_ = now_s_ + Uniform(noise_rng_, 0.5, 4.0);
      rpm_stale_values_ =
          telemetry_.rpms.empty()
              ? values
              : std::array<double, 4>{telemetry_.rpms.back()[0], telemetry_.rpms.back()[1],
                                      telemetry_.rpms.back()[2], telemetry_.rpms.back()[3]};
    } else if (Fires(noise_rng_, params_.rpm_zero_per_s, dt)) {
      rpm_zero_until_s_ = now_s_ + Uniform(noise_rng_, 1.0, 6.0);
    }
  }
  if (now_s_ < rpm_stale_until_s_) values = rpm_stale_values_;
  if (now_s_ < rpm_zero_until_s_) values = {0, 0, 0, 0};
  return {values[0], values[1], values[2], values[3], unix_s};
}

void Rover::StepSensors() {
  const double unix_s = epoch_unix_s_ + now_s_;
  Telemetry& tel = telemetry_;

  // IMU, 100 Hz. Accelerometer in g (x up, y left, z backward), gyroscope deg/s (x = yaw).
  if (now_s_ >= next_imu_s_ - 1e-9) {
    const double a_long = (v_mps_ - prev_v_mps_) / 0.01;
    prev_v_mps_ = v_mps_;
    const double a_lat = v_mps_ * w_rps_;
    double rough = std::abs(v_mps_) * 0.08 + 0.01;  // vibration grows with speed
    if (erz_) {
      // and, under erz, with skid-steer scrub in turns (the paper's vibration in turns).
      rough += 0.06 * std::min(1.0, std::abs(wheel_w_rps_) / params_.max_angular_rps);
    }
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
  if (erz_ && now_s_ >= next_rpm_s_ - 1e-9) {
    // Under erz the record is late, sometimes stale or zero, and some rides have none at all.
    if (!params_.rpm_missing) {
      const std::array<double, 5> rec = ErzRpm(unix_s);
      PushBounded(tel.rpms, rec, kRpmKeep);
      const double to_rpm = 60.0 / (2.0 * kPi * params_.wheel_radius_m);
      tel.speed = std::abs(0.25 * (rec[0] + rec[1] + rec[2] + rec[3])) / to_rpm;
    } else {
      tel.speed = 0;
    }
    next_rpm_s_ += 0.1;
    if (next_rpm_s_ < now_s_) next_rpm_s_ = now_s_ + 0.1;
  } else if (now_s_ >= next_rpm_s_ - 1e-9) {
    const double half_track = 0.5 * params_.track_m;
    const double left_mps = wheel_v_mps_ - wheel_w_rps_ * half_track;
    const double right_mps = wheel_v_mps_ + wheel_w_rps_ * half_track;
    const double to_rpm = 60.0 / (2.0 * kPi * params_.wheel_radius_m);
    auto rpm = [&](double mps) {
      if (std::abs(mps) < 1e-4) return 0.0;  // a stopped motor reads exactly zero
      const double gain = Gauss(rng_, 0.02);  // one draw per statement, as above
      const double offset = Gauss(rng_, 0.5);
      return mps * to_rpm * (1.0 + gain) + offset;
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
    gps_bias_ = decay * gps_bias_ + Eigen::Vector2d(rnd::GaussPair(rng_, kick).data());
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
          pose_.translation() + gps_bias_ + Eigen::Vector2d(rnd::GaussPair(rng_, params_.gps_noise_m).data());
      if (now_s_ < gps_jump_until_s_) p += gps_jump_;
      const geo::LatLon ll = world_.frame().ToLatLon({p.x(), p.y(), 0.0});
      tel.latitude = ll.lat_deg;
      tel.longitude = ll.lon_deg;
      tel.gps_signal = std::round(std::clamp(80.0 + Gauss(rng_, 8.0), 30.0, 100.0));
    }
    next_gps_s_ = now_s_ + 1.0 + Uniform(rng_, -0.05, 0.05);
  }

  // Compass and magnetometer, about 1 Hz, both carrying the rover's uncalibrated bias.
  if (now_s_ >= next_compass_s_ - 1e-9) {
    double heading_deg = geo::EnuRadToCompassDeg(pose_.theta_rad) + params_.compass_bias_deg +
                         Gauss(rng_, params_.compass_noise_deg);
    if (erz_) {
      // Soft iron: the error depends on where the rover points (no per-ride calibration removes
      // it with a single offset). Motors: their current deflects the field, with a sign set by
      // the turn, and shakes it in proportion to the load.
      const double psi = geo::EnuRadToCompassDeg(pose_.theta_rad) * kPi / 180.0;
      const double turn = std::clamp(wheel_w_rps_ / params_.max_angular_rps, -1.0, 1.0);
      const double load =
          std::min(1.0, std::abs(turn) + 0.3 * std::abs(wheel_v_mps_) / params_.max_linear_mps);
      heading_deg +=
          params_.compass_soft1_deg * std::sin(psi + params_.compass_soft1_phase_rad) +
          params_.compass_soft2_deg * std::sin(2 * psi + params_.compass_soft2_phase_rad) +
          params_.compass_motor_deg * turn +
          Gauss(noise_rng_, params_.compass_vibration_deg * load);
    }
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
