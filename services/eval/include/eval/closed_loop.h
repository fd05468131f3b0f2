// One closed-loop trial: a simulated rover driven by the edge agent's own MissionRunner, and its
// scoring against the simulator's truth (shared/design/EVALUATION.md).
//
// The loop, every control tick (control_dt_s, 0.1 s; physics in physics_dt_s steps, 0.02 s):
//   1. the front camera renders the rover's view at the policy's training frame size; the frame
//      is JPEG-encoded and decoded (as GET /v2/front and the agent do) and added to the
//      FrameHistory at its capture time (10 Hz; skipped for policies that need no frames);
//   2. TelemetrySensors turns the rover's telemetry (what GET /data returns) into NavSensors;
//   3. MissionRunner::Step gives the command, sent with Rover::SetCommand;
//   4. the rover steps; the TrialJudge sees the truth.
// Information flows one way: the agent's side (2, 3) is built from sim::Telemetry and JPEG
// bytes only; truth (sim::TruthSample, collisions) goes only to the judge, whose verdict ends
// the trial but never reaches the runner.
//
// Why not sim::Fleet: a Fleet places rover i at World::StartPose(i), and trials need starts of
// their own; a one-rover Fleet is exactly sim::Rover::Step in physics_dt_s steps plus a camera
// render and JPEG encoding at capture, which is what this loop does (and renders every tick,
// where the Fleet's 1/fps cache may round a tick away).
//
// Outcomes (the first that happens ends the trial):
//   reached     the true position came within reach_radius_m (5 m) of the final goal, and the
//               mission then completed and the rover stopped (truth: |v| < 0.05 m/s and
//               |w| < 0.05 rad/s, or settle_max_s after completion). Where it stops is the
//               agent's GPS decision (5 m by its estimate, like a subgoal), so requiring the
//               stop itself within 5 m by truth would score the GPS bias (a few metres), not
//               the policy; goal_distance_m reports where it stopped;
//   missed      the mission completed and the rover stopped, but its true position never came
//               within reach_radius_m of the goal (GPS error led it to stop short or aside);
//   collision   the rover's collision count grew (any obstacle, pedestrians included);
//   stuck       the mission's own stuck watchdog failed it ("stuck: ..."; mission/mission.h:
//               less than mission.stuck_min_progress_m (1 m) of GPS progress along the route,
//               smoothed over 5 s, in mission.stuck_window_s (30 s) of commanded driving; holds
//               and 0/0 ticks not counted). The robot decides, as it would deployed: a trial is
//               scored stuck exactly when the robot would call itself stuck;
//   geofence    the true position left the geofence, or the mission failed on its own (GPS)
//               geofence check;
//   timeout     the mission's deadline passed ("deadline passed: ..."): the runner's deadline_s
//               is the trial's time_limit_s, counted from the mission's start; a backstop ends
//               the trial timeout_backstop_s (5 s) later should the mission not have ended;
//   mission_failed  the mission failed otherwise (a safety hold longer than max_hold_s, the
//               model failed), or was canceled.
// Interventions: trials an operator would have to rescue because the rover was left underway
// or stranded: collision, stuck, geofence, timeout and mission_failed. A "missed" rover stopped
// safely by itself (at the wrong place) and is a failure but not an intervention.
// Coverage: best progress / path length, clipped to [0, 1], and 1 when reached. Progress is the
// arc length along the trial's path of the true position's projection (PathProgress), the best
// reached before the trial ended.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "mission/mission.h"
#include "eval/trials.h"
#include "nav/policy.h"
#include "sim/camera.h"
#include "sim/rover.h"
#include "sim/world.h"

namespace erz::eval {

enum class Outcome { kReached, kMissed, kCollision, kStuck, kGeofence, kTimeout, kMissionFailed };
const char* OutcomeName(Outcome outcome);  // "reached", "missed", "collision", ...
// Throws std::invalid_argument for an unknown name.
Outcome OutcomeFromName(const std::string& name);
bool IsIntervention(Outcome outcome);  // see above

// Progress along a path polyline, by truth: the arc length of the true position's projection
// onto the path, the best reached so far. A position counts when its nearest point on the path
// is within corridor_m; the nearest point is searched only up to best + window_m + 2 x the
// distance the rover travelled since the last position that counted, so progress never runs
// far ahead of the rover's own travel (a path that passes a place twice is followed in order,
// never jumped ahead), while a shortcut across grass, away from the path, is credited when the
// rover rejoins it (cutting a corner gains at most sqrt(2) x the distance driven).
class PathProgress {
 public:
  // Throws std::invalid_argument for fewer than 2 points or non-positive corridor/window.
  explicit PathProgress(std::vector<Eigen::Vector2d> path, double corridor_m = 15,
                        double window_m = 10);
  double Update(const Eigen::Vector2d& position);  // returns best_m()
  double best_m() const { return best_m_; }
  double length_m() const { return cum_.back(); }

 private:
  std::vector<Eigen::Vector2d> path_;
  std::vector<double> cum_;  // arc length at each vertex
  double corridor_m_, window_m_;
  double best_m_ = 0;
  double travelled_m_ = 0;  // since the last position that counted
  std::optional<Eigen::Vector2d> last_;
};

// The agent's sensors from the SDK's telemetry alone (the GET /data fields): the clock is the
// SDK timestamp; a GPS fix is the reported latitude/longitude unless it is the no-fix sentinel
// (1000, 1000; then gps is empty), its time the timestamp at which the reported position last
// changed (the SDK gives no fix time; noise makes every fix differ); the heading is the compass
// through geo::CompassDegToEnuRad. No SDK errors or e-stop in simulation.
class TelemetrySensors {
 public:
  mission::NavSensors Update(const sim::Telemetry& telemetry);

 private:
  double last_lat_ = 0, last_lon_ = 0;
  double last_fix_t_s_ = -1e9;
  bool have_fix_ = false;
};

struct RunnerOptions {
  double physics_dt_s = 0.02;
  double control_dt_s = 0.1;
  // The front camera (its size is the policy's training frame size, set by the caller) and the
  // JPEG quality of GET /v2/front (the edge agent's default).
  sim::CameraOptions camera;
  int jpeg_quality = 80;
  // The mission's options, the stuck watchdog's (stuck_window_s 30 s, stuck_min_progress_m
  // 1 m) included; the geofence and deadline_s are replaced by the trial's.
  mission::MissionOptions mission;
  double reach_radius_m = 5;
  // The GPS radius at which the mission stops at the final goal (subgoals keep the mission's
  // subgoal_switch_m, 5 m). Tighter than reach_radius_m on purpose: stopping at 5 m by GPS
  // would leave the rover at 5 m +- the GPS error (a bias of 2-4 m per axis in the simulator)
  // and fail about half of the trials whatever the policy did. 0: subgoal_switch_m.
  double final_stop_m = 2.5;
  // The mission's deadline is the trial's time_limit_s (mission.deadline_s is replaced); the
  // loop itself ends a trial this long after it only if the mission somehow did not end.
  double timeout_backstop_s = 5;
  double progress_corridor_m = 15, progress_window_m = 10;
  // Before the mission starts the rover stands this long with its camera running (a deployed
  // agent's frame history is full when a mission comes); trial times count from the end.
  double preroll_s = 2;
  double settle_max_s = 3;       // after completion: how long the rover may take to stop
  double trajectory_dt_s = 0.5;  // truth trajectory sampling in the result
  double epoch_unix_s = 1.7e9;   // SDK time of the trial's t = 0
  // The simulated rover's noise (sim/rover.h): erz, as real rides, by default; clean is the
  // earlier model, for figures made before it existed.
  sim::NoiseProfile noise = sim::NoiseProfile::kErz;

  nlohmann::json ToJson() const;  // the fields that decide results (for run keys)
};

struct TrajectoryPoint {
  double t_s = 0, x_m = 0, y_m = 0;
};

struct TrialResult {
  std::string trial_id, policy, model_id;  // model_id "" for the GPS fallback
  Outcome outcome = Outcome::kTimeout;
  std::string detail;  // the collision's obstacle kind, the mission's message, ...
  double time_s = 0;   // simulated seconds from the start to the end of the trial
  double path_length_m = 0;
  double progress_m = 0;       // best progress along the path (PathProgress)
  double coverage = 0;         // progress / path length in [0, 1]; 1 when reached
  double goal_distance_m = 0;  // true distance to the final goal at the end
  // At the end: distance of the agent's last GPS fix from the true position (explains a
  // "missed"); empty without a fix.
  std::optional<double> gps_error_m;
  int holds = 0;  // safety holds of the mission
  int policy_runs = 0;
  int collisions = 0;
  int waypoints_passed = 0;                     // by the mission's (GPS) estimate
  int frame_width_px = 0, frame_height_px = 0;  // 0 without frames
  double wall_s = 0;
  std::vector<TrajectoryPoint> trajectory;  // truth, every trajectory_dt_s and the end

  bool reached() const { return outcome == Outcome::kReached; }
  bool intervention() const { return IsIntervention(outcome); }
  nlohmann::json ToJson(bool with_trajectory = true) const;
  // Throws std::invalid_argument (or nlohmann's exceptions) on a malformed object.
  static TrialResult FromJson(const nlohmann::json& j);
};

// Runs `trial` in `world` with `policy` (nullptr: the GPS pure-pursuit fallback), labelled
// `policy_name` / `model_id` in the result. The camera size comes from options.camera.
// Throws std::invalid_argument for bad options (dt, JPEG quality), std::runtime_error when a
// frame cannot be encoded; a policy that throws fails the mission (outcome mission_failed).
TrialResult RunTrial(const sim::World& world, const Trial& trial, nav::WaypointPolicy* policy,
                     const std::string& policy_name, const std::string& model_id,
                     const RunnerOptions& options);

}  // namespace erz::eval
