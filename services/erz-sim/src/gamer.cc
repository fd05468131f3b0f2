// Scripted gamers (see sim/gamer.h): mission play through the SDK API, path-graph pure pursuit on
// a perceived pose, and the per-person habits that make crowd-sourced commands noisy. Only the
// driving logic: the gamer reaches its rover through a RoverLink (the links are in
// rover_links.cc), and GamerPool's threads and wiring are in gamer_pool.cc.
#include "sim/gamer.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>

#include "common/geodesy.h"
#include "common/json_number.h"
#include "common/random.h"
#include "sim/fleet.h"
#include "sim/world.h"

namespace erz::sim {
namespace {

// Nominal rover speeds a person learns from experience; the real per-rover ones differ.
constexpr double kNominalMaxLinearMps = 0.9;
constexpr double kNominalMaxAngularRps = 1.6;
constexpr double kProbeRadiusM = 0.3;

using rnd::Chance;
using rnd::Gauss;
using rnd::Uniform;

// Closest point to p on segment ab, and its parameter in [0, 1].
Eigen::Vector2d ClosestOnSegment(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                                 const Eigen::Vector2d& b, double* u_out = nullptr) {
  const Eigen::Vector2d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double u = len2 > 1e-12 ? std::clamp((p - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  if (u_out) *u_out = u;
  return a + u * ab;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Skills.

GamerSkill GamerSkill::Draw(uint64_t seed, int gamer_index) {
  std::mt19937_64 rng(rnd::MixSeed(seed ^ 0x6A4D3E5ull, static_cast<uint64_t>(gamer_index)));
  GamerSkill s;
  s.reaction_s = Uniform(rng, 0.2, 0.8);
  s.perception_offset_m = Uniform(rng, 0.5, 1.0);
  s.perception_heading_deg = Uniform(rng, 2.0, 5.0);
  s.perception_tau_s = Uniform(rng, 10.0, 40.0);
  s.cruise = Uniform(rng, 0.5, 1.0);
  s.lookahead_m = Uniform(rng, 2.5, 4.5);
  const bool overshooter = Chance(rng, 0.4);
  s.steer_gain = overshooter ? Uniform(rng, 1.5, 2.2) : Uniform(rng, 0.8, 1.3);
  s.brake_distance_m = overshooter ? Uniform(rng, 0.5, 2.0) : Uniform(rng, 3.0, 6.0);
  if (Chance(rng, 0.45)) {
    s.zigzag_amp = Uniform(rng, 0.15, 0.45);
    s.zigzag_period_s = Uniform(rng, 1.5, 4.0);
  } else {
    s.zigzag_amp = 0.0;
  }
  s.pause_per_s = 1.0 / Uniform(rng, 60.0, 300.0);
  s.pause_mean_s = Uniform(rng, 3.0, 12.0);
  s.idle_jitter = Chance(rng, 0.5) ? Uniform(rng, 0.01, 0.045) : 0.0;
  s.inattentive_per_s = 1.0 / Uniform(rng, 120.0, 600.0);
  s.inattentive_mean_s = Uniform(rng, 2.0, 6.0);
  s.claim_radius_m = Uniform(rng, 8.0, 14.0);
  const double device = Uniform(rng, 0, 1);
  s.device = device < 0.4 ? InputDevice::kKeyboard
                          : (device < 0.6 ? InputDevice::kJoystick : InputDevice::kAnalog);
  static constexpr double kKeyLevels[] = {1.0, 0.75, 0.5};
  s.key_speed = kKeyLevels[std::uniform_int_distribution<int>(0, 2)(rng)];
  s.key_turn = kKeyLevels[std::uniform_int_distribution<int>(0, 2)(rng)];
  return s;
}

nlohmann::json GamerSkill::ToJson() const {
  static constexpr const char* kDevices[] = {"analog", "joystick", "keyboard"};
  return {{"reaction_s", reaction_s},
          {"perception_offset_m", perception_offset_m},
          {"perception_heading_deg", perception_heading_deg},
          {"perception_tau_s", perception_tau_s},
          {"cruise", cruise},
          {"steer_gain", steer_gain},
          {"lookahead_m", lookahead_m},
          {"brake_distance_m", brake_distance_m},
          {"zigzag_amp", zigzag_amp},
          {"zigzag_period_s", zigzag_period_s},
          {"pause_per_s", pause_per_s},
          {"pause_mean_s", pause_mean_s},
          {"idle_jitter", idle_jitter},
          {"inattentive_per_s", inattentive_per_s},
          {"inattentive_mean_s", inattentive_mean_s},
          {"claim_radius_m", claim_radius_m},
          {"device", kDevices[static_cast<int>(device)]},
          {"key_speed", key_speed},
          {"key_turn", key_turn}};
}

const char* GamerStateName(GamerState s) {
  switch (s) {
    case GamerState::kStarting:
      return "starting";
    case GamerState::kDriving:
      return "driving";
    case GamerState::kPaused:
      return "paused";
    case GamerState::kRecovering:
      return "recovering";
    case GamerState::kFinishing:
      return "finishing";
  }
  return "unknown";
}

nlohmann::json GamerStats::ToJson() const {
  return {{"ticks", ticks},
          {"commands_sent", commands_sent},
          {"sdk_errors", sdk_errors},
          {"missions_started", missions_started},
          {"missions_completed", missions_completed},
          {"checkpoints_reached", checkpoints_reached},
          {"claims_rejected", claims_rejected},
          {"pauses", pauses},
          {"inattentive_spells", inattentive_spells},
          {"recoveries", recoveries},
          {"mean_abs_linear", MeanAbsLinear()},
          {"mean_abs_angular", MeanAbsAngular()},
          {"angular_sign_changes", angular_sign_changes},
          {"extreme_angular", extreme_angular},
          {"tiny_commands", tiny_commands}};
}

// ---------------------------------------------------------------------------------------------
// Gamer.

Gamer::Gamer(Fleet& fleet, int rover_index, std::unique_ptr<RoverLink> link, GamerSkill skill,
             uint64_t seed)
    : fleet_(&fleet),
      world_(&fleet.world()),
      rover_index_(rover_index),
      link_(std::move(link)),
      skill_(skill),
      rng_(rnd::MixSeed(seed ^ 0x47414D45ull, static_cast<uint64_t>(rover_index))),
      graph_(*world_) {
  if (!link_) throw std::invalid_argument("Gamer: link must not be null");
  if (rover_index < 0 || rover_index >= fleet.size()) {
    throw std::invalid_argument("Gamer: rover index " + std::to_string(rover_index) +
                                " is not in the fleet of " + std::to_string(fleet.size()));
  }
  // Start the perception errors from their stationary distribution.
  offset_m_ = Eigen::Vector2d(rnd::GaussPair(rng_).data()) * skill_.perception_offset_m;
  heading_offset_rad_ = Gauss(rng_) * skill_.perception_heading_deg * kPi / 180.0;
  zigzag_phase_ = Uniform(rng_, 0, 2 * kPi);
  // A person takes a moment before starting the first mission.
  next_mission_s_ = Uniform(rng_, 0.5, 3.0);
}

Gamer::~Gamer() = default;
Gamer::Gamer(Gamer&&) noexcept = default;

std::optional<http::ClientResponse> Gamer::Call(const std::string& method,
                                                const std::string& target,
                                                const nlohmann::json& body) {
  try {
    return link_->Call(method, target, body);
  } catch (const std::exception&) {
    ++stats_.sdk_errors;
    return std::nullopt;
  }
}

Gamer::Perception Gamer::Perceive(double now_s, double dt_s) {
  const TruthSample truth = fleet_->Truth(rover_index_);
  seen_.push_back({now_s, truth.pose, truth.in_collision, truth.collisions});
  // Ornstein-Uhlenbeck drift of the perception error: slowly varying, bounded.
  const double a = std::exp(-dt_s / skill_.perception_tau_s);
  const double b = std::sqrt(std::max(0.0, 1 - a * a));
  offset_m_ =
      a * offset_m_ + b * skill_.perception_offset_m * Eigen::Vector2d(rnd::GaussPair(rng_).data());
  heading_offset_rad_ =
      a * heading_offset_rad_ + b * skill_.perception_heading_deg * kPi / 180.0 * Gauss(rng_);

  // The delayed view: the newest sample at least reaction_s old (the oldest one at first).
  const double seen_at = now_s - skill_.reaction_s;
  while (seen_.size() > 1 && seen_[1].t_s <= seen_at) seen_.pop_front();
  const Seen& s = seen_.front();
  if (s.collisions > seen_collisions_) {
    // The person notices the bump on the video and backs off.
    seen_collisions_ = s.collisions;
    if (state_ != GamerState::kRecovering && state_ != GamerState::kStarting &&
        now_s >= inattentive_until_s_) {
      state_ = GamerState::kRecovering;
      recover_until_s_ = now_s + Uniform(rng_, 0.8, 2.0);
      const double side = Chance(rng_, 0.5) ? 1 : -1;  // one draw per statement (common/random.h)
      recover_turn_ = side * Uniform(rng_, 0.3, 0.8);
      ++stats_.recoveries;
    }
  }
  return {Pose2{s.pose.x_m + offset_m_.x(), s.pose.y_m + offset_m_.y(),
                WrapAngle(s.pose.theta_rad + heading_offset_rad_)},
          s.t_s};
}

void Gamer::ManageMission(double now_s) {
  if (state_ == GamerState::kStarting) {
    if (now_s < next_mission_s_) return;
    next_mission_s_ = now_s + 5.0;  // retry later unless this attempt works
    auto started = Call("POST", "/start-mission");
    if (!started) return;
    if (started->status != 200) ++stats_.sdk_errors;  // e.g. already started: use it anyway
    auto list = Call("GET", "/checkpoints-list");
    if (!list || list->status != 200) {
      if (list) ++stats_.sdk_errors;
      return;
    }
    nlohmann::json body;
    try {
      body = list->JsonBody();
    } catch (const std::exception&) {
      ++stats_.sdk_errors;
      return;
    }
    const nlohmann::json& items = body.contains("checkpoints_list") ? body["checkpoints_list"]
                                  : body.contains("checkpoints")    ? body["checkpoints"]
                                                                    : nlohmann::json::array();
    checkpoints_.clear();
    for (const auto& item : items) {
      const auto lat = JsonNumber(item.value("latitude", nlohmann::json()));
      const auto lon = JsonNumber(item.value("longitude", nlohmann::json()));
      if (!lat || !lon || !geo::IsValidLatLon(*lat, *lon)) continue;
      Checkpoint c;
      c.sequence = item.contains("sequence")
                       ? static_cast<int>(JsonNumber(item["sequence"]).value_or(0))
                       : static_cast<int>(checkpoints_.size()) + 1;
      c.lat_deg = *lat;
      c.lon_deg = *lon;
      const geo::Enu enu = world_->frame().ToEnu({*lat, *lon, 0});
      c.p_m = {enu.east_m, enu.north_m};
      checkpoints_.push_back(c);
    }
    std::sort(checkpoints_.begin(), checkpoints_.end(),
              [](const Checkpoint& x, const Checkpoint& y) { return x.sequence < y.sequence; });
    if (checkpoints_.empty()) {
      ++stats_.sdk_errors;
      return;
    }
    int latest = 0;
    if (body.contains("latest_scanned_checkpoint")) {
      latest = static_cast<int>(JsonNumber(body["latest_scanned_checkpoint"]).value_or(0));
    }
    next_index_ = 0;
    while (next_index_ < static_cast<int>(checkpoints_.size()) &&
           checkpoints_[next_index_].sequence <= latest) {
      ++next_index_;
    }
    ++stats_.missions_started;
    if (next_index_ >= static_cast<int>(checkpoints_.size())) {
      state_ = GamerState::kFinishing;
      return;
    }
    state_ = GamerState::kDriving;
    checkpoint_since_s_ = now_s;
    next_replan_s_ = now_s;
    path_.clear();
    return;
  }

  if (state_ == GamerState::kFinishing) {
    Call("POST", "/end-mission");
    checkpoints_.clear();
    state_ = GamerState::kStarting;
    // A short break between missions, like reading the result screen.
    next_mission_s_ = now_s + Uniform(rng_, 3.0, 12.0);
    return;
  }

  if (next_index_ >= static_cast<int>(checkpoints_.size())) return;
  const Checkpoint& target = checkpoints_[next_index_];

  // Glance at the map (GPS) about once a second.
  if (now_s >= next_data_s_) {
    next_data_s_ = now_s + Uniform(rng_, 0.8, 1.2);
    auto data = Call("GET", "/data");
    if (data && data->status == 200) {
      try {
        const nlohmann::json j = data->JsonBody();
        const auto lat = JsonNumber(j.value("latitude", nlohmann::json()));
        const auto lon = JsonNumber(j.value("longitude", nlohmann::json()));
        if (lat && lon && geo::IsValidLatLon(*lat, *lon)) {
          const geo::Enu enu = world_->frame().ToEnu({*lat, *lon, 0});
          gps_m_ = Eigen::Vector2d(enu.east_m, enu.north_m);
        } else {
          gps_m_.reset();  // no fix: the map shows nothing to go by
        }
      } catch (const std::exception&) {
        ++stats_.sdk_errors;
      }
    } else if (data) {
      ++stats_.sdk_errors;
    }
  }

  if (gps_m_ && now_s >= next_claim_s_ && (*gps_m_ - target.p_m).norm() < skill_.claim_radius_m) {
    auto claim = Call("POST", "/checkpoint-reached");
    if (!claim) {
      next_claim_s_ = now_s + 2.0;
    } else if (claim->status == 200) {
      ++stats_.checkpoints_reached;
      ++next_index_;
      next_claim_s_ = now_s + 1.0;
      checkpoint_since_s_ = now_s;
      path_.clear();
      next_replan_s_ = now_s;
      if (next_index_ >= static_cast<int>(checkpoints_.size())) {
        ++stats_.missions_completed;
        state_ = GamerState::kFinishing;
      }
    } else {
      if (claim->status == 400) {
        ++stats_.claims_rejected;
      } else {
        ++stats_.sdk_errors;
      }
      next_claim_s_ = now_s + Uniform(rng_, 2.0, 4.0);
    }
  }

  // A person gives up on a checkpoint that will not count (or cannot be reached) and starts over.
  if (now_s - checkpoint_since_s_ > 600.0) {
    Call("POST", "/end-mission");
    checkpoints_.clear();
    state_ = GamerState::kStarting;
    next_mission_s_ = now_s + Uniform(rng_, 3.0, 10.0);
  }
}

void Gamer::Replan(const Pose2& perceived) {
  path_.clear();
  path_progress_ = 0;
  if (next_index_ >= static_cast<int>(checkpoints_.size())) return;
  const Eigen::Vector2d from = perceived.translation();
  const Eigen::Vector2d goal = checkpoints_[next_index_].p_m;
  const auto& nodes = world_->nodes();
  const auto& edges = world_->edges();
  if (nodes.empty() || edges.empty()) {
    path_ = {from, goal};
    return;
  }
  // Nearest edge to a point, and the point's projection on it.
  auto nearest_edge = [&](const Eigen::Vector2d& p, Eigen::Vector2d* proj) {
    int best = 0;
    double best_d = std::numeric_limits<double>::infinity();
    for (std::size_t i = 0; i < edges.size(); ++i) {
      const Eigen::Vector2d q = ClosestOnSegment(p, nodes[edges[i].a].p, nodes[edges[i].b].p);
      const double d = (q - p).squaredNorm();
      if (d < best_d) {
        best_d = d;
        best = static_cast<int>(i);
        *proj = q;
      }
    }
    return best;
  };
  Eigen::Vector2d from_proj = from, goal_proj = goal;
  const int e_from = nearest_edge(from, &from_proj);
  const int e_goal = nearest_edge(goal, &goal_proj);
  if (e_from == e_goal) {
    path_ = {from, from_proj, goal_proj, goal};
    return;
  }
  // Seeded with both ends of the rover's edge (cost to walk there along the edge), ending at
  // either end of the goal's edge (cost to walk from there to the goal's projection).
  const PathEnd starts[] = {{edges[e_from].a, (nodes[edges[e_from].a].p - from_proj).norm()},
                            {edges[e_from].b, (nodes[edges[e_from].b].p - from_proj).norm()}};
  const PathEnd goals[] = {{edges[e_goal].a, (nodes[edges[e_goal].a].p - goal_proj).norm()},
                           {edges[e_goal].b, (nodes[edges[e_goal].b].p - goal_proj).norm()}};
  const NodePath through = ShortestNodePath(graph_, starts, goals);
  if (through.nodes.empty()) {
    path_ = {from, goal};  // disconnected graph: head straight for it
    return;
  }
  path_.push_back(from);
  path_.push_back(from_proj);
  for (int v : through.nodes) path_.push_back(nodes[v].p);
  path_.push_back(goal_proj);
  path_.push_back(goal);
}

bool Gamer::ObstacleAhead(const Pose2& perceived, double seen_s, double* turn_sign) const {
  // What the person sees in the front video: is the way ahead blocked within a couple of metres?
  auto blocked = [&](double bearing_rad, double max_m) {
    for (double d = 0.6; d <= max_m + 1e-9; d += 0.6) {
      const Eigen::Vector2d p =
          perceived.Apply({d * std::cos(bearing_rad), d * std::sin(bearing_rad)});
      if (world_->Collision(p, kProbeRadiusM, seen_s)) return true;
    }
    return false;
  };
  if (!blocked(0.0, 2.4)) return false;
  // Steer toward the freer side; prefer the side with the wider gap.
  for (double b : {0.5, 0.9, 1.3}) {
    const bool left_free = !blocked(b, 2.4), right_free = !blocked(-b, 2.4);
    if (left_free != right_free) {
      *turn_sign = left_free ? 1.0 : -1.0;
      return true;
    }
    if (left_free && right_free) {
      *turn_sign =
          world_->StaticClearance(perceived.Apply({1.5 * std::cos(b), 1.5 * std::sin(b)})) >=
                  world_->StaticClearance(perceived.Apply({1.5 * std::cos(-b), 1.5 * std::sin(-b)}))
              ? 1.0
              : -1.0;
      return true;
    }
  }
  *turn_sign = 1.0;
  return true;
}

std::pair<double, double> Gamer::Steer(const Perception& seen, double now_s, double dt_s) {
  const Pose2& perceived = seen.pose;
  if (next_index_ >= static_cast<int>(checkpoints_.size())) return {0, 0};
  const Eigen::Vector2d goal = checkpoints_[next_index_].p_m;
  const Eigen::Vector2d here = perceived.translation();
  if (path_.size() < 2 || now_s >= next_replan_s_) {
    Replan(perceived);
    next_replan_s_ = now_s + Uniform(rng_, 4.0, 8.0);
  }

  // Advance along the path: the closest point within a window ahead of the last progress.
  std::size_t best_seg = path_progress_;
  double best_d = std::numeric_limits<double>::infinity();
  Eigen::Vector2d best_q = here;
  const std::size_t last = std::min(path_.size() - 1, path_progress_ + 12);
  for (std::size_t i = path_progress_; i < last; ++i) {
    const Eigen::Vector2d q = ClosestOnSegment(here, path_[i], path_[i + 1]);
    const double d = (q - here).norm();
    if (d < best_d) {
      best_d = d;
      best_seg = i;
      best_q = q;
    }
  }
  path_progress_ = best_seg;
  if (best_d > 8.0) next_replan_s_ = now_s;  // far off the plan: think again next tick

  // Look-ahead point: lookahead_m further along the path from the closest point.
  Eigen::Vector2d target = path_.back();
  double remaining = skill_.lookahead_m;
  Eigen::Vector2d cursor = best_q;
  for (std::size_t i = best_seg; i + 1 < path_.size(); ++i) {
    const double seg = (path_[i + 1] - cursor).norm();
    if (seg >= remaining) {
      target = cursor + (path_[i + 1] - cursor) * (remaining / std::max(seg, 1e-9));
      break;
    }
    remaining -= seg;
    cursor = path_[i + 1];
  }

  const Eigen::Vector2d local = perceived.Inverse().Apply(target);
  const double alpha = std::atan2(local.y(), local.x());
  const double goal_dist = (goal - here).norm();

  double linear = skill_.cruise;
  // Slow down in turns; turn nearly in place when the target is behind.
  linear *= 1.0 - 0.6 * std::min(1.0, std::abs(alpha) / (kPi / 2));
  if (goal_dist < skill_.brake_distance_m) {
    linear *= std::max(0.25, goal_dist / skill_.brake_distance_m);
  }
  // Pure pursuit: curvature 2 sin(alpha) / L; yaw rate = v * curvature.
  const double v_mps = std::max(0.2, linear) * kNominalMaxLinearMps;
  double angular = skill_.steer_gain * v_mps * 2 * std::sin(alpha) / std::max(1.0, local.norm()) /
                   kNominalMaxAngularRps;
  if (std::abs(alpha) > 1.2) {
    linear = 0.15;
    angular = (alpha > 0 ? 1 : -1) * std::min(1.0, 0.6 * skill_.steer_gain);
  }
  // Parked on the checkpoint but the claim has not counted yet: wait for the GPS to agree.
  if (goal_dist < 1.5) {
    linear = 0;
    angular = 0;
  }

  // Zig-zag: the person keeps correcting back and forth.
  if (skill_.zigzag_amp > 0 && linear > 0.05) {
    zigzag_phase_ += 2 * kPi * dt_s / skill_.zigzag_period_s * Uniform(rng_, 0.7, 1.3);
    angular += skill_.zigzag_amp * std::sin(zigzag_phase_);
  }

  const bool attentive = now_s >= inattentive_until_s_;
  if (attentive) {
    double turn_sign = 0;
    if (ObstacleAhead(perceived, seen.t_s, &turn_sign)) {
      angular = turn_sign * 0.8;
      linear = std::min(linear, 0.25);
    }
  } else {
    // Looking away: the last steering is held, no corrections, no obstacle checks.
    angular = last_angular_sent_;
  }

  // Stuck: pushing forward without getting anywhere for a few seconds.
  if ((here - progress_anchor_).norm() > 0.5 || linear < 0.2) {
    progress_anchor_ = here;
    progress_anchor_s_ = now_s;
  } else if (now_s - progress_anchor_s_ > 4.0) {
    state_ = GamerState::kRecovering;
    recover_until_s_ = now_s + Uniform(rng_, 1.0, 2.0);
    const double side = Chance(rng_, 0.5) ? 1 : -1;  // one draw per statement (common/random.h)
    recover_turn_ = side * Uniform(rng_, 0.4, 0.9);
    ++stats_.recoveries;
    progress_anchor_s_ = now_s + 2.0;
  }
  return {std::clamp(linear, -1.0, 1.0), std::clamp(angular, -1.0, 1.0)};
}

std::pair<double, double> Gamer::Quantize(double linear, double angular) {
  switch (skill_.device) {
    case InputDevice::kAnalog:
      // A thumb on a stick is never perfectly still.
      linear += 0.015 * Gauss(rng_);
      angular += 0.015 * Gauss(rng_);
      break;
    case InputDevice::kJoystick:
      linear = std::round(linear * 8) / 8;
      angular = std::round(angular * 8) / 8;
      break;
    case InputDevice::kKeyboard: {
      linear = linear > 0.3 ? skill_.key_speed : (linear < -0.3 ? -skill_.key_speed : 0.0);
      // A player steers with a key by tapping it: the share of time the key is down follows the
      // wanted turn (sigma-delta), and a tap lasts at least two ticks, as fingers do.
      key_error_ += std::clamp(angular, -skill_.key_turn, skill_.key_turn);
      if (key_hold_ticks_ > 0) {
        --key_hold_ticks_;
      } else if (key_error_ > 0.5 * skill_.key_turn) {
        key_angular_ = 1;
        key_hold_ticks_ = 1;
      } else if (key_error_ < -0.5 * skill_.key_turn) {
        key_angular_ = -1;
        key_hold_ticks_ = 1;
      } else {
        key_angular_ = 0;
      }
      key_error_ -= key_angular_ * skill_.key_turn;
      key_error_ = std::clamp(key_error_, -2 * skill_.key_turn, 2 * skill_.key_turn);
      angular = key_angular_ * skill_.key_turn;
      break;
    }
  }
  return {std::clamp(linear, -1.0, 1.0), std::clamp(angular, -1.0, 1.0)};
}

std::optional<SentCommand> Gamer::Tick(double now_s) {
  ++stats_.ticks;
  // Simulated time since the previous decision (the nominal 0.1 s at the first one).
  const double dt = last_tick_s_ < 0 ? 0.1 : std::max(0.0, now_s - last_tick_s_);
  last_tick_s_ = now_s;
  const Perception seen = Perceive(now_s, dt);
  ManageMission(now_s);

  double linear = 0, angular = 0;
  bool raw = false;  // pause idles bypass the input device: they are tiny stick/key noise
  if (state_ == GamerState::kDriving && Chance(rng_, skill_.pause_per_s * dt)) {
    state_ = GamerState::kPaused;
    pause_until_s_ =
        now_s + std::clamp(-std::log(1 - Uniform(rng_, 0, 0.999)) * skill_.pause_mean_s, 2.0, 40.0);
    ++stats_.pauses;
  }
  if (state_ == GamerState::kDriving && now_s >= inattentive_until_s_ &&
      Chance(rng_, skill_.inattentive_per_s * dt)) {
    inattentive_until_s_ =
        now_s +
        std::clamp(-std::log(1 - Uniform(rng_, 0, 0.999)) * skill_.inattentive_mean_s, 1.0, 15.0);
    ++stats_.inattentive_spells;
  }

  switch (state_) {
    case GamerState::kStarting:
    case GamerState::kFinishing:
      raw = true;
      break;
    case GamerState::kPaused:
      if (now_s >= pause_until_s_) {
        state_ = GamerState::kDriving;
        progress_anchor_s_ = now_s;
      } else {
        raw = true;
        if (skill_.idle_jitter > 0) {
          linear = Uniform(rng_, -skill_.idle_jitter, skill_.idle_jitter);
          angular = Uniform(rng_, -skill_.idle_jitter, skill_.idle_jitter);
        }
      }
      break;
    case GamerState::kRecovering:
      if (now_s >= recover_until_s_) {
        state_ = GamerState::kDriving;
        progress_anchor_s_ = now_s;
        next_replan_s_ = now_s;
      } else {
        linear = -0.6;
        angular = recover_turn_;
      }
      break;
    case GamerState::kDriving:
      break;
  }
  if (state_ == GamerState::kDriving) std::tie(linear, angular) = Steer(seen, now_s, dt);
  if (!raw) std::tie(linear, angular) = Quantize(linear, angular);

  nlohmann::json body = {{"command", {{"linear", linear}, {"angular", angular}, {"lamp", 0}}}};
  auto answer = Call("POST", "/control", body);
  if (!answer) return std::nullopt;
  if (answer->status != 200) ++stats_.sdk_errors;

  ++stats_.commands_sent;
  stats_.sum_abs_linear += std::abs(linear);
  stats_.sum_abs_angular += std::abs(angular);
  stats_.sum_sq_angular += angular * angular;
  if (std::abs(angular) >= 0.99) ++stats_.extreme_angular;
  if (std::abs(linear) < 0.05 && std::abs(angular) < 0.05) ++stats_.tiny_commands;
  if (angular * last_angular_sent_ < 0) ++stats_.angular_sign_changes;
  if (angular != 0) last_angular_sent_ = angular;
  return SentCommand{now_s, linear, angular};
}

}  // namespace erz::sim
