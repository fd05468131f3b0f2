// GPS waypoint missions: the logic the edge agent runs and the evaluation reuses, with no I/O.
//
// Every control tick (the agent's control period, 10 Hz) the caller hands MissionRunner::Step
// what the robot's own sensors say (NavSensors: GPS fix and its age, compass heading, camera
// age, SDK health, e-stop) and the frame history; it returns the SDK command to send. Nothing
// here may see simulator truth.
//
// Navigation (the paper's deployment loop, without the released script's bugs):
//  - the policy runs at policy_hz (3 Hz): at once when the mission starts or resumes from a
//    hold, then whenever a deadline passes, the deadlines 1/policy_hz apart (so a 10 Hz tick
//    gives 3 runs per second, 0.3 or 0.4 s apart, not 2.5 at 0.4); between runs the last
//    prediction is reused;
//  - goal: the current waypoint in the robot frame from GPS (LocalFrame at the mission's first
//    waypoint) and the compass heading, recomputed on every policy run (the release only
//    updated it beyond 30 m), its distance clipped to goal_clip_m (30 m); goal heading = the
//    waypoint's own heading when given, else the bearing to it;
//  - the waypoint the controller steers to is prediction index controller.waypoint_index (the
//    3rd, 1 s ahead: it absorbs the command delay);
//  - a waypoint is passed when the GPS estimate is within subgoal_switch_m (5 m) of it (its
//    own radius_m when that is larger); after the last one the robot stops: 0/0 is sent for
//    stop_ticks ticks, the first the tick the last waypoint is passed, and the mission is
//    completed on the last of them;
//  - without a policy (GPS pure pursuit, every tick): the lookahead point at
//    min(pursuit_lookahead_m, distance) on the line to the current waypoint, curvature
//    2 y / L^2, v = pursuit_linear, w = v * curvature clipped to max_angular, then the
//    controller's clipping, scaling and deadband; a waypoint behind turns in place toward it;
//  - progress = 1 - distance_left / route length (from the first fix along the waypoints),
//    clamped to [0, 1]; 1 when completed.
// The mission starts (queued -> underway) on the first tick with a fresh fix (not older than
// gps_stale_s).
// Safety (each stop is decided on the tick the condition is seen, so within one control period
// of the threshold): GPS without fix ("holding: no GPS fix") or older than gps_stale_s
// ("holding: GPS stale 3.1 s"), SDK errors reported by the caller ("holding: SDK error: ..."),
// a non-finite compass heading, and for policies that need frames the newest frame older than
// camera_stale_s ("holding: camera stale 1.1 s") or no full context yet ("holding: camera
// context incomplete (n frames)"): hold (0/0, progress.holding, phase stays underway; holds
// counts each entry, however long) and resume when the condition clears; a continuous hold
// longer than max_hold_s fails the mission ("hold timeout after 60.1 s: <reason>"). A geofence
// breach (the latest valid GPS fix outside the polygon) fails it at once ("geofence breach");
// an e-stop cancels it ("e-stop"); Abort cancels it. A policy that throws, returns fewer than
// controller.waypoint_index + 1 waypoints or non-finite ones fails it ("model failed: ...").
// Watchdogs (so that every mission ends, shared/design/EVALUATION.md's rules):
//  - stuck: counted only on ticks the runner commands motion (not 0/0, not holding, not paused),
//    the GPS distance_left, averaged over the last 5 s of such ticks (about 5 fixes, so that
//    noise is not taken for progress), must shrink by stuck_min_progress_m (1 m) over every
//    stuck_window_s (30 s) of them; else the mission fails ("stuck: 0.3 m of progress in the
//    last 30.0 s of driving") with a 0/0. Standing, pushing against an obstacle, circling or
//    driving back and forth are stuck; a waypoint passed is progress (distance_left is along
//    the route);
//  - deadline: deadline_s after the mission started (operator pauses not counted; safety
//    holds counted), or when 0, deadline_factor x the route length from the start fix at
//    nominal_speed_mps, at least deadline_min_s; reached, the mission fails ("deadline passed:
//    ...") with a 0/0. progress.deadline_s says which.
// Thread safety: none; one runner per mission, driven by one thread.
#pragma once

#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "common/geodesy.h"
#include "nav/policy.h"

namespace erz::mission {

struct MissionWaypoint {
  double lat_deg = 0, lon_deg = 0;
  std::optional<double> heading_rad;  // ENU arrival heading
  double radius_m = 0;                // 0: use MissionOptions::subgoal_switch_m
};

// Parses "lat,lon[,heading_deg];lat,lon;..." (heading in compass degrees, clockwise from
// north, as operators give it, in [0, 360]). Throws std::invalid_argument naming the bad
// waypoint.
std::vector<MissionWaypoint> ParseWaypoints(const std::string& text);

// An SDK command: normalized linear, angular in [-1, 1] (POST /control).
struct DriveCommand {
  double linear = 0, angular = 0;
  bool stop() const { return linear == 0 && angular == 0; }
};

struct ControllerOptions {
  int waypoint_index = 2;        // 0-based: the 3rd predicted waypoint
  double step_dt_s = 1.0 / 3.0;  // time between predicted waypoints
  double max_linear = 0.5;       // clip v to [0, max_linear]
  double max_angular = 1.0;      // clip w to [-max_angular, max_angular]
  double max_command = 0.3;      // then scale both so neither exceeds this (curvature kept)
  // Deadband fix: when v < deadband_v and deadband_w_lo < |w| < deadband_w_hi, |w| becomes
  // deadband_w_hi (the motors do not turn on smaller commands).
  double deadband_v = 0.05, deadband_w_lo = 0.05, deadband_w_hi = 0.2;
};

// The waypoint (robot frame, metres) to a command: the circular arc through the origin tangent
// to x and through the point, driven in (waypoint_index + 1) * step_dt_s: w = theta / T,
// v = arc length / T (theta = 2 atan2(y, x)); a point behind the robot turns in place toward
// it. Then clipping, joint scaling and the deadband fix as above.
DriveCommand WaypointToCommand(double x_m, double y_m, const ControllerOptions& options);

// The last frames of the front camera, by capture time, for the policy's context.
class FrameHistory {
 public:
  explicit FrameHistory(double keep_s = 3.0) : keep_s_(keep_s) {}
  // Adds a frame captured at t_s (seconds, any clock the caller also uses for NavSensors);
  // older than keep_s before the newest are dropped. Frames must come in time order (older
  // ones are ignored).
  void Add(double t_s, const nav::Frame96Pixels& frame);
  void Add(double t_s, const cv::Mat& bgr) { Add(t_s, nav::Frame96(bgr)); }
  // The 6 frames of the context ending at the newest frame: for slot k (0 oldest) the frame
  // nearest t_newest - (5 - k) * spacing_s (ties: the earlier); nullopt when empty or when the
  // history is shorter than the context (a slot's nearest frame is farther than tolerance_s from
  // its time). The default tolerance admits a 3 Hz camera (its worst slot is 1/6 s off); at
  // 10 Hz every slot is within 0.05 s, as in training. Pointers stay valid until the next Add.
  std::optional<std::array<const nav::Frame96Pixels*, 6>> Context(double spacing_s = 0.3,
                                                                  double tolerance_s = 0.2) const;
  std::optional<double> newest_t_s() const;
  std::size_t size() const { return frames_.size(); }
  void Clear() { frames_.clear(); }

 private:
  double keep_s_;
  std::deque<std::pair<double, std::shared_ptr<const nav::Frame96Pixels>>> frames_;
};

struct Geofence {
  std::vector<geo::LatLon> polygon;  // empty: no geofence
  bool Contains(const geo::LatLon& p) const;
  // "lat,lon;lat,lon;lat,lon[;...]" (at least 3 vertices). Throws std::invalid_argument.
  static Geofence Parse(const std::string& text);
};

struct MissionOptions {
  double policy_hz = 3;
  double goal_clip_m = 30;
  double subgoal_switch_m = 5;
  double gps_stale_s = 3;     // 1 Hz GPS: three missed fixes
  double camera_stale_s = 1;  // the newest frame older than this
  double max_hold_s = 60;     // a safety hold longer than this fails the mission
  // The watchdogs (see above). stuck_window_s 0: no stuck watchdog.
  double stuck_window_s = 30, stuck_min_progress_m = 1;
  double deadline_s = 0;  // > 0: this mission's deadline; 0: from the route as below
  double deadline_factor = 3, deadline_min_s = 60;
  // The embodiment's speed at controller.max_command (the ERZ: 0.3 of its 0.8 m/s full scale),
  // what the default deadline plans with and what the mission's status tells the operator.
  double nominal_speed_mps = 0.24;
  int stop_ticks = 5;         // 0/0 ticks sent after the last waypoint before "completed"
  // GPS pure pursuit (the fallback without a model): lookahead and speed (normalized).
  double pursuit_lookahead_m = 3, pursuit_linear = 0.3;
  ControllerOptions controller;
  Geofence geofence;
};

// What the robot's sensors say at a tick; all times on the caller's clock (seconds).
struct NavSensors {
  double now_s = 0;
  std::optional<geo::LatLon> gps;  // latest fix, nullopt when none
  double gps_t_s = -1e9;           // when that fix was taken
  double heading_rad = 0;          // ENU from the compass; non-finite: no valid heading (hold)
  std::string sdk_error;           // "" when the SDK answers; else what failed
  bool estop = false;              // the operator's e-stop is latched
};

enum class MissionPhase { kQueued, kUnderway, kCompleted, kFailed, kCanceled };
const char* MissionPhaseName(MissionPhase phase);  // "queued", "underway", ...

struct MissionProgress {
  MissionPhase phase = MissionPhase::kQueued;
  int waypoint_index = 0;      // the waypoint driven to, 0-based
  double distance_left_m = 0;  // GPS estimate: to the current waypoint, then along the rest
  double progress = 0;         // 0..1 by distance along the route (from the start fix)
  std::string message;         // why it holds / failed, or what it does
  std::string policy;          // "logonav <model id>" or "gps-fallback"
  bool holding = false;        // a safety hold is active
  int holds = 0;               // safety holds so far
  int policy_runs = 0;
  double started_s = -1, finished_s = -1;
  double deadline_s = -1;  // the mission's deadline after its start (set when it starts)
};

class MissionRunner {
 public:
  // `policy` may be null: the GPS pure-pursuit fallback drives (progress.policy says so). The
  // policy must outlive the runner. Throws std::invalid_argument for no waypoints or invalid
  // coordinates.
  MissionRunner(std::string mission_id, std::vector<MissionWaypoint> waypoints,
                MissionOptions options, nav::WaypointPolicy* policy);
  // One control tick; returns the command to send now (0/0 unless driving). Starts the mission
  // (queued -> underway) on its first tick with a GPS fix. A policy that throws fails the
  // mission ("model failed: ...") and sets model_failed().
  DriveCommand Step(const NavSensors& sensors, const FrameHistory& frames);
  // Cancels (state canceled, reason kept); the next Step returns 0/0.
  void Abort(const std::string& reason);
  // The operator paused the mission at now_s (the caller stops calling Step and sends 0/0).
  // Resume(now_s) shifts the runner's timers (a hold's start, the policy deadline) by the time
  // paused, so a pause neither counts toward max_hold_s nor makes a policy run overdue. Pause
  // while paused and Resume while not paused are no-ops; non-finite times throw
  // std::invalid_argument.
  void Pause(double now_s);
  void Resume(double now_s);
  bool paused() const;
  // Seconds the mission has run at now_s (the caller's clock): from its start, operator pauses
  // excluded (safety holds included, as for the deadline), frozen when it finished; 0 before
  // it started.
  double elapsed_s(double now_s) const;
  const MissionProgress& progress() const { return progress_; }
  const std::string& id() const { return id_; }
  bool finished() const;  // completed, failed or canceled
  bool model_failed() const { return model_failed_; }
  const std::vector<MissionWaypoint>& waypoints() const { return waypoints_; }

 private:
  struct State;
  // The stuck watchdog on a tick's command (see above): the command, or 0/0 and failed.
  DriveCommand Watch(double now_s, DriveCommand command);
  std::string id_;
  std::vector<MissionWaypoint> waypoints_;
  MissionOptions options_;
  nav::WaypointPolicy* policy_;
  MissionProgress progress_;
  bool model_failed_ = false;
  std::shared_ptr<State> state_;
};

}  // namespace erz::mission
