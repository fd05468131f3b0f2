// The mission state machine (mission/mission.h): safety first, then waypoint bookkeeping, then the
// policy (or the GPS pure pursuit) and the controller.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <deque>
#include <limits>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "common/se2.h"
#include "mission/mission.h"
#include "mission_internal.h"

namespace erz::mission {
namespace {

std::string Fixed1(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f", v);
  return buf;
}
std::string Fixed2(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.2f", v);
  return buf;
}

void CheckOptions(const MissionOptions& o) {
  const auto positive = [](double v, const char* name) {
    if (!(v > 0) || !std::isfinite(v)) {
      throw std::invalid_argument(std::string("MissionOptions: ") + name + " must be > 0");
    }
  };
  positive(o.policy_hz, "policy_hz");
  positive(o.goal_clip_m, "goal_clip_m");
  positive(o.gps_stale_s, "gps_stale_s");
  positive(o.camera_stale_s, "camera_stale_s");
  positive(o.max_hold_s, "max_hold_s");
  positive(o.pursuit_lookahead_m, "pursuit_lookahead_m");
  positive(o.deadline_factor, "deadline_factor");
  positive(o.deadline_min_s, "deadline_min_s");
  positive(o.nominal_speed_mps, "nominal_speed_mps");
  if (!(o.stuck_window_s >= 0) || !std::isfinite(o.stuck_window_s)) {
    throw std::invalid_argument("MissionOptions: stuck_window_s must be >= 0");
  }
  if (!(o.stuck_min_progress_m >= 0) || !std::isfinite(o.stuck_min_progress_m)) {
    throw std::invalid_argument("MissionOptions: stuck_min_progress_m must be >= 0");
  }
  if (!(o.deadline_s >= 0) || !std::isfinite(o.deadline_s)) {
    throw std::invalid_argument("MissionOptions: deadline_s must be >= 0");
  }
  if (!(o.subgoal_switch_m >= 0) || !std::isfinite(o.subgoal_switch_m)) {
    throw std::invalid_argument("MissionOptions: subgoal_switch_m must be >= 0");
  }
  if (o.stop_ticks < 0) throw std::invalid_argument("MissionOptions: stop_ticks must be >= 0");
  if (!(o.pursuit_linear >= 0) || o.pursuit_linear > 1) {
    throw std::invalid_argument("MissionOptions: pursuit_linear must be in [0, 1]");
  }
  internal::CheckControllerOptions(o.controller);
  if (!o.geofence.polygon.empty()) {
    if (o.geofence.polygon.size() < 3) {
      throw std::invalid_argument("MissionOptions: geofence needs at least 3 vertices");
    }
    for (const geo::LatLon& v : o.geofence.polygon) {
      if (!geo::IsValidLatLon(v.lat_deg, v.lon_deg)) {
        throw std::invalid_argument("MissionOptions: geofence vertex is not a valid lat/lon");
      }
    }
  }
}

struct Xy {
  double x = 0, y = 0;
};
double Dist(const Xy& a, const Xy& b) { return std::hypot(a.x - b.x, a.y - b.y); }

}  // namespace

struct MissionRunner::State {
  explicit State(const geo::LatLon& origin) : frame(origin) {}
  geo::LocalFrame frame;       // ENU at the first waypoint
  std::vector<Xy> wp;          // waypoints in that frame
  std::vector<double> rest_m;  // rest_m[i]: route length from waypoint i to the last
  double total_m = 0;          // route length from the start fix
  double last_now_s = 0;
  // Policy schedule: the next run is due at next_run_s (-inf: now). Deadlines advance by the
  // period, so a 3 Hz policy on a 10 Hz tick averages 3 runs/s (not the 2.5 that "a period
  // since the last run" would give).
  double next_run_s = -std::numeric_limits<double>::infinity();
  std::vector<nav::Waypoint2> prediction;
  double hold_since_s = 0;
  std::optional<double> paused_at_s;  // set between Pause and Resume
  int stop_ticks_left = -1;  // >= 0 once the last waypoint is reached
  double deadline_at_s = 0;  // started_s + deadline, moved on by pauses
  // The stuck watchdog: time spent commanding motion, and (that time, the smoothed
  // distance_left then) for the last stuck_window_s of it.
  double moving_s = 0;
  double last_moving_tick_s = 0;
  std::deque<std::pair<double, double>> left_history;
  std::deque<std::pair<double, double>> recent;  // (driving time, distance_left) of kSmoothS
  double recent_sum_m = 0;
};

MissionRunner::MissionRunner(std::string mission_id, std::vector<MissionWaypoint> waypoints,
                             MissionOptions options, nav::WaypointPolicy* policy)
    : id_(std::move(mission_id)),
      waypoints_(std::move(waypoints)),
      options_(std::move(options)),
      policy_(policy) {
  if (waypoints_.empty()) throw std::invalid_argument("mission '" + id_ + "': no waypoints");
  for (std::size_t i = 0; i < waypoints_.size(); ++i) {
    const MissionWaypoint& w = waypoints_[i];
    const std::string name = "mission '" + id_ + "': waypoint " + std::to_string(i + 1);
    if (!geo::IsValidLatLon(w.lat_deg, w.lon_deg)) {
      throw std::invalid_argument(name + " is not a valid latitude/longitude");
    }
    if (w.heading_rad && !std::isfinite(*w.heading_rad)) {
      throw std::invalid_argument(name + " has a non-finite heading");
    }
    if (!(w.radius_m >= 0) || !std::isfinite(w.radius_m)) {
      throw std::invalid_argument(name + " has a negative or non-finite radius");
    }
  }
  CheckOptions(options_);
  state_ = std::make_shared<State>(geo::LatLon{waypoints_[0].lat_deg, waypoints_[0].lon_deg, 0});
  for (const MissionWaypoint& w : waypoints_) {
    const geo::Enu e = state_->frame.ToEnu({w.lat_deg, w.lon_deg, 0});
    state_->wp.push_back({e.east_m, e.north_m});
  }
  state_->rest_m.assign(waypoints_.size(), 0);
  for (std::size_t i = waypoints_.size() - 1; i-- > 0;) {
    state_->rest_m[i] = state_->rest_m[i + 1] + Dist(state_->wp[i], state_->wp[i + 1]);
  }
  progress_.policy = policy_
                         ? policy_->name() + (policy_->version().empty() ? std::string()
                                                                         : " " + policy_->version())
                         : "gps-fallback";
  if (policy_) policy_->Reset();  // a new mission: nothing carried over from the last one
  progress_.message = "queued";
}

bool MissionRunner::finished() const {
  return progress_.phase == MissionPhase::kCompleted || progress_.phase == MissionPhase::kFailed ||
         progress_.phase == MissionPhase::kCanceled;
}

void MissionRunner::Abort(const std::string& reason) {
  if (finished()) return;
  progress_.phase = MissionPhase::kCanceled;
  progress_.message = reason.empty() ? "aborted" : reason;
  progress_.holding = false;
  progress_.finished_s = state_->last_now_s;
}

void MissionRunner::Pause(double now_s) {
  if (!std::isfinite(now_s)) throw std::invalid_argument("MissionRunner::Pause: non-finite now_s");
  if (!state_->paused_at_s) state_->paused_at_s = now_s;
}

void MissionRunner::Resume(double now_s) {
  if (!std::isfinite(now_s)) throw std::invalid_argument("MissionRunner::Resume: non-finite now_s");
  State& st = *state_;
  if (!st.paused_at_s) return;
  const double paused_s = std::max(0.0, now_s - *st.paused_at_s);
  st.paused_at_s.reset();
  st.hold_since_s += paused_s;
  st.deadline_at_s += paused_s;
  if (std::isfinite(st.next_run_s)) st.next_run_s += paused_s;
}

bool MissionRunner::paused() const { return state_->paused_at_s.has_value(); }

double MissionRunner::elapsed_s(double now_s) const {
  if (!(progress_.deadline_s > 0)) return 0;  // not started: the deadline is set at the start
  const State& st = *state_;
  double t = finished() ? progress_.finished_s : now_s;
  if (st.paused_at_s) t = std::min(t, *st.paused_at_s);
  // deadline_at_s moved on by every pause, so this start is the real one plus the time paused.
  const double start_s = st.deadline_at_s - progress_.deadline_s;
  return std::max(0.0, t - start_s);
}

DriveCommand MissionRunner::Step(const NavSensors& sensors, const FrameHistory& frames) {
  if (!std::isfinite(sensors.now_s)) {
    throw std::invalid_argument("MissionRunner::Step: non-finite now_s");
  }
  State& st = *state_;
  st.last_now_s = sensors.now_s;
  if (finished()) return {};
  const double now = sensors.now_s;
  const auto finish = [&](MissionPhase phase, std::string message) {
    progress_.phase = phase;
    progress_.message = std::move(message);
    progress_.holding = false;
    progress_.finished_s = now;
    return DriveCommand{};
  };
  if (sensors.estop) return finish(MissionPhase::kCanceled, "e-stop");

  const bool fix = sensors.gps && geo::IsValidLatLon(sensors.gps->lat_deg, sensors.gps->lon_deg);
  const double gps_age_s = now - sensors.gps_t_s;
  const bool gps_fresh = fix && gps_age_s <= options_.gps_stale_s;
  Xy pos;
  if (fix) {
    const geo::Enu e = st.frame.ToEnu({sensors.gps->lat_deg, sensors.gps->lon_deg, 0});
    pos = {e.east_m, e.north_m};
  }

  if (progress_.phase == MissionPhase::kQueued) {
    if (!gps_fresh) {
      progress_.message = fix ? "waiting for a fresh GPS fix" : "waiting for a GPS fix";
      return {};
    }
    progress_.phase = MissionPhase::kUnderway;
    progress_.started_s = now;
    st.total_m = Dist(pos, st.wp[0]) + st.rest_m[0];
    progress_.deadline_s =
        options_.deadline_s > 0
            ? options_.deadline_s
            : std::max(options_.deadline_min_s,
                       options_.deadline_factor * st.total_m / options_.nominal_speed_mps);
    st.deadline_at_s = now + progress_.deadline_s;
  }

  // Final stop: 0/0 for stop_ticks ticks, then completed (nothing else matters while stopped).
  if (st.stop_ticks_left >= 0) {
    if (st.stop_ticks_left <= 1) return finish(MissionPhase::kCompleted, "completed");
    --st.stop_ticks_left;
    return {};
  }

  if (fix && !options_.geofence.Contains(*sensors.gps)) {
    return finish(MissionPhase::kFailed, "geofence breach");
  }
  if (now >= st.deadline_at_s) {
    return finish(MissionPhase::kFailed,
                  "deadline passed: " + Fixed1(progress_.deadline_s) + " s" +
                      (options_.deadline_s > 0
                           ? std::string(" (the mission's own)")
                           : " (" + Fixed1(options_.deadline_factor) + "x the " +
                                 Fixed1(st.total_m) + " m route at " +
                                 Fixed2(options_.nominal_speed_mps) + " m/s)"));
  }

  // Safety holds, decided on this tick's sensors.
  std::string hold;
  std::optional<std::array<const nav::Frame96Pixels*, 6>> context;
  const bool needs_frames = policy_ && policy_->needs_frames();
  if (!fix) {
    hold = "no GPS fix";
  } else if (!gps_fresh) {
    hold = "GPS stale " + Fixed1(gps_age_s) + " s";
  } else if (!sensors.sdk_error.empty()) {
    hold = "SDK error: " + sensors.sdk_error;
  } else if (!std::isfinite(sensors.heading_rad)) {
    hold = "compass heading invalid";
  } else if (needs_frames) {
    const std::optional<double> newest = frames.newest_t_s();
    if (!newest) {
      hold = "camera stale (no frame)";
    } else if (now - *newest > options_.camera_stale_s) {
      hold = "camera stale " + Fixed1(now - *newest) + " s";
    } else if (!(context = frames.Context())) {
      hold = "camera context incomplete (" + std::to_string(frames.size()) + " frames)";
    }
  }
  if (!hold.empty()) {
    if (!progress_.holding) {
      progress_.holding = true;
      ++progress_.holds;
      st.hold_since_s = now;
    }
    const double held_s = now - st.hold_since_s;
    if (held_s > options_.max_hold_s) {
      return finish(MissionPhase::kFailed, "hold timeout after " + Fixed1(held_s) + " s: " + hold);
    }
    progress_.message = "holding: " + hold;
    return {};
  }
  if (progress_.holding) {
    progress_.holding = false;
    st.next_run_s = -std::numeric_limits<double>::infinity();  // the old prediction is stale
    st.prediction.clear();
  }

  // Waypoints passed by the GPS estimate.
  const auto switch_m = [&](std::size_t i) {
    return std::max(options_.subgoal_switch_m, waypoints_[i].radius_m);
  };
  std::size_t wi = static_cast<std::size_t>(progress_.waypoint_index);
  while (wi < st.wp.size() && Dist(pos, st.wp[wi]) < switch_m(wi)) ++wi;
  if (wi >= st.wp.size()) {
    progress_.waypoint_index = static_cast<int>(st.wp.size()) - 1;
    progress_.distance_left_m = 0;
    progress_.progress = 1;
    progress_.message = "stopping at the last waypoint";
    if (options_.stop_ticks <= 1) return finish(MissionPhase::kCompleted, "completed");
    st.stop_ticks_left = options_.stop_ticks - 1;
    return {};
  }
  progress_.waypoint_index = static_cast<int>(wi);
  progress_.distance_left_m = Dist(pos, st.wp[wi]) + st.rest_m[wi];
  progress_.progress =
      st.total_m > 1e-9 ? std::clamp(1 - progress_.distance_left_m / st.total_m, 0.0, 1.0) : 0.0;
  progress_.message = "driving to waypoint " + std::to_string(wi + 1) + "/" +
                      std::to_string(st.wp.size()) + " (" + Fixed1(Dist(pos, st.wp[wi])) + " m)";

  // The current waypoint in the robot frame (x forward, y left).
  const double h = sensors.heading_rad;
  const double dx = st.wp[wi].x - pos.x, dy = st.wp[wi].y - pos.y;
  const double gx = std::cos(h) * dx + std::sin(h) * dy;
  const double gy = -std::sin(h) * dx + std::cos(h) * dy;

  if (!policy_) {
    // GPS pure pursuit toward the current waypoint.
    const double d = std::hypot(gx, gy);
    const ControllerOptions& c = options_.controller;
    if (d < 1e-9) return {};
    if (gx <= 0) {
      return internal::ShapeCommand(0, std::copysign(c.max_angular, gy == 0 ? 1.0 : gy), c);
    }
    const double lookahead = std::min(options_.pursuit_lookahead_m, d);
    const double ly = gy * lookahead / d;
    const double curvature = 2 * ly / (lookahead * lookahead);
    const double v = options_.pursuit_linear;
    return Watch(now, internal::ShapeCommand(
                          v, std::clamp(v * curvature, -c.max_angular, c.max_angular), c));
  }

  if (context) {
    // The newest frame's per-frame work on every tick: steps 0.3 or 0.4 s apart take their
    // frames from earlier ticks, not only from earlier steps, so a step finds them encoded.
    try {
      policy_->Prefetch(*(*context)[nav::kContextFrameCount - 1]);
    } catch (const std::exception& e) {
      model_failed_ = true;
      return finish(MissionPhase::kFailed, std::string("model failed: ") + e.what());
    }
  }

  if (now >= st.next_run_s - 1e-9) {
    const double period = 1 / options_.policy_hz;
    // Deadlines advance by the period; after a gap (start, resume, slow ticks) they restart.
    st.next_run_s = std::isfinite(st.next_run_s) && now - st.next_run_s < period
                        ? st.next_run_s + period
                        : now + period;
    nav::PolicyInput input;
    if (context) input.frames = *context;
    const double d = std::hypot(gx, gy);
    const double scale = d > options_.goal_clip_m ? options_.goal_clip_m / d : 1.0;
    input.goal_x_m = gx * scale;
    input.goal_y_m = gy * scale;
    const double goal_heading =
        waypoints_[wi].heading_rad ? *waypoints_[wi].heading_rad : std::atan2(dy, dx);
    input.goal_heading_rad = WrapAngle(goal_heading - h);
    std::vector<nav::Waypoint2> out;
    try {
      out = policy_->Predict(input);
    } catch (const std::exception& e) {
      model_failed_ = true;
      return finish(MissionPhase::kFailed, std::string("model failed: ") + e.what());
    }
    ++progress_.policy_runs;
    const std::size_t need = static_cast<std::size_t>(options_.controller.waypoint_index) + 1;
    if (out.size() < need) {
      model_failed_ = true;
      return finish(MissionPhase::kFailed, "model failed: " + std::to_string(out.size()) +
                                               " waypoints, need " + std::to_string(need));
    }
    for (const nav::Waypoint2& w : out) {
      if (!std::isfinite(w.x_m) || !std::isfinite(w.y_m) || !std::isfinite(w.heading_rad)) {
        model_failed_ = true;
        return finish(MissionPhase::kFailed, "model failed: non-finite waypoint");
      }
    }
    st.prediction = std::move(out);
  }
  const nav::Waypoint2& target =
      st.prediction[static_cast<std::size_t>(options_.controller.waypoint_index)];
  return Watch(now, WaypointToCommand(target.x_m, target.y_m, options_.controller));
}

DriveCommand MissionRunner::Watch(double now_s, DriveCommand command) {
  State& st = *state_;
  if (options_.stuck_window_s <= 0 || command.stop()) return command;
  // This tick counts the time since the last counted tick as driving, unless that is more than
  // kMaxDrivingGapS (a hold, a pause or 0/0 ticks came between: not driving).
  constexpr double kMaxDrivingGapS = 0.5;
  const double gap = now_s - st.last_moving_tick_s;
  const double dt = !st.left_history.empty() && gap > 0 && gap <= kMaxDrivingGapS ? gap : 0.0;
  st.last_moving_tick_s = now_s;
  st.moving_s += dt;
  // The distance left, averaged over the last kSmoothS of driving (1 Hz GPS: about 5 fixes),
  // so that it follows the rover rather than the noise.
  constexpr double kSmoothS = 5;
  st.recent.emplace_back(st.moving_s, progress_.distance_left_m);
  st.recent_sum_m += progress_.distance_left_m;
  while (st.recent.front().first < st.moving_s - kSmoothS) {
    st.recent_sum_m -= st.recent.front().second;
    st.recent.pop_front();
  }
  const double left_m = st.recent_sum_m / static_cast<double>(st.recent.size());
  st.left_history.emplace_back(st.moving_s, left_m);
  const double window = options_.stuck_window_s;
  // The reference: the newest sample at or before moving_s - window.
  while (st.left_history.size() >= 2 && st.left_history[1].first <= st.moving_s - window + 1e-9) {
    st.left_history.pop_front();
  }
  if (st.moving_s - st.left_history.front().first < window - 1e-9) return command;
  const double gained = st.left_history.front().second - left_m;
  if (gained >= options_.stuck_min_progress_m) return command;
  progress_.phase = MissionPhase::kFailed;
  progress_.message = "stuck: " + Fixed1(std::max(0.0, gained)) + " m of progress in the last " +
                      Fixed1(window) + " s of driving";
  progress_.holding = false;
  progress_.finished_s = now_s;
  return {};
}

}  // namespace erz::mission
