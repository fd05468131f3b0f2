// One closed-loop trial (eval/closed_loop.h): the agent's side from telemetry and JPEG frames,
// the judge's side from truth.
#include "eval/closed_loop.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <stdexcept>
#include <string>

#include "common/geodesy.h"

namespace erz::eval {
namespace {

constexpr double kStoppedV = 0.05, kStoppedW = 0.05;
// Path progress may grow at most this much faster than the rover travels (a shortcut across a
// corner gains up to sqrt(2) x its length).
constexpr double kTravelFactor = 2.0;

// The edge agent's side of the loop: sees only the SDK's telemetry and JPEG frames.
class AgentSide {
 public:
  AgentSide(const Trial& trial, const RunnerOptions& o, nav::WaypointPolicy* policy)
      : runner_(trial.id, Waypoints(trial, o), Mission(o, trial), policy) {}

  // A GET /v2/front answer: decoded as the agent does, into the frame history.
  void OnFrame(double t_unix_s, const std::vector<uchar>& jpeg) {
    const cv::Mat bgr = cv::imdecode(jpeg, cv::IMREAD_COLOR);
    if (bgr.empty()) throw std::runtime_error("closed loop: a camera frame did not decode");
    frames_.Add(t_unix_s, bgr);
  }
  // A control tick with a GET /data answer; returns the command to POST.
  mission::DriveCommand OnTick(const sim::Telemetry& telemetry) {
    last_ = sensors_.Update(telemetry);
    return runner_.Step(last_, frames_);
  }
  const mission::MissionRunner& runner() const { return runner_; }
  const mission::NavSensors& last_sensors() const { return last_; }
  // The mission's own geofence check failed (by its GPS estimate).
  bool GpsOutsideFence(const mission::Geofence& fence) const {
    return last_.gps && !fence.polygon.empty() && !fence.Contains(*last_.gps);
  }

 private:
  // Subgoals switch at the mission's subgoal_switch_m (their radius_m); the final waypoint
  // stops at final_stop_m (the mission's default radius, which radius_m can only enlarge).
  static std::vector<mission::MissionWaypoint> Waypoints(const Trial& trial, const RunnerOptions& o) {
    std::vector<mission::MissionWaypoint> w = trial.waypoints;
    for (std::size_t i = 0; i + 1 < w.size(); ++i) {
      w[i].radius_m = std::max(w[i].radius_m, o.mission.subgoal_switch_m);
    }
    return w;
  }
  static mission::MissionOptions Mission(const RunnerOptions& o, const Trial& trial) {
    mission::MissionOptions m = o.mission;
    if (o.final_stop_m > 0) m.subgoal_switch_m = o.final_stop_m;
    m.geofence.polygon = trial.geofence;
    // The trial's limit is the mission's own deadline: the robot ends the mission itself.
    m.deadline_s = trial.time_limit_s;
    return m;
  }
  TelemetrySensors sensors_;
  mission::FrameHistory frames_;
  mission::MissionRunner runner_;
  mission::NavSensors last_;
};

bool InsideSquare(const Eigen::Vector2d& p, double half_m) {
  return std::abs(p.x()) <= half_m && std::abs(p.y()) <= half_m;
}

}  // namespace

// ---- outcomes ----------------------------------------------------------------------------------

const char* OutcomeName(Outcome outcome) {
  switch (outcome) {
    case Outcome::kReached:
      return "reached";
    case Outcome::kMissed:
      return "missed";
    case Outcome::kCollision:
      return "collision";
    case Outcome::kStuck:
      return "stuck";
    case Outcome::kGeofence:
      return "geofence";
    case Outcome::kTimeout:
      return "timeout";
    case Outcome::kMissionFailed:
      return "mission_failed";
  }
  return "?";
}

Outcome OutcomeFromName(const std::string& name) {
  for (Outcome o : {Outcome::kReached, Outcome::kMissed, Outcome::kCollision, Outcome::kStuck,
                    Outcome::kGeofence, Outcome::kTimeout, Outcome::kMissionFailed}) {
    if (name == OutcomeName(o)) return o;
  }
  throw std::invalid_argument("unknown trial outcome '" + name + "'");
}

bool IsIntervention(Outcome outcome) {
  return outcome != Outcome::kReached && outcome != Outcome::kMissed;
}

// ---- progress and stuck ------------------------------------------------------------------------

PathProgress::PathProgress(std::vector<Eigen::Vector2d> path, double corridor_m, double window_m)
    : path_(std::move(path)), corridor_m_(corridor_m), window_m_(window_m) {
  if (path_.size() < 2) throw std::invalid_argument("PathProgress: a path needs 2 points or more");
  if (!(corridor_m > 0) || !(window_m > 0)) {
    throw std::invalid_argument("PathProgress: corridor_m and window_m must be > 0");
  }
  cum_.assign(path_.size(), 0.0);
  for (std::size_t i = 1; i < path_.size(); ++i) {
    cum_[i] = cum_[i - 1] + (path_[i] - path_[i - 1]).norm();
  }
}

double PathProgress::Update(const Eigen::Vector2d& p) {
  if (last_) travelled_m_ += (p - *last_).norm();
  last_ = p;
  // The nearest point of the path's part up to the limit (a segment reaching beyond it is cut
  // there).
  const double limit_m = best_m_ + window_m_ + kTravelFactor * travelled_m_;
  double nearest = std::numeric_limits<double>::infinity(), s_nearest = 0;
  for (std::size_t i = 1; i < path_.size() && cum_[i - 1] <= limit_m; ++i) {
    const Eigen::Vector2d a = path_[i - 1], d = path_[i] - a;
    const double len = std::sqrt(d.squaredNorm());
    const double usable = std::min(len, limit_m - cum_[i - 1]);
    const double along = len > 1e-12 ? std::clamp((p - a).dot(d) / len, 0.0, usable) : 0.0;
    const double dist = len > 1e-12 ? (a + d * (along / len) - p).norm() : (a - p).norm();
    if (dist < nearest) {
      nearest = dist;
      s_nearest = cum_[i - 1] + along;
    }
  }
  if (nearest <= corridor_m_) {
    best_m_ = std::max(best_m_, std::min(s_nearest, cum_.back()));
    travelled_m_ = 0;
  }
  return best_m_;
}

// ---- sensors -----------------------------------------------------------------------------------

mission::NavSensors TelemetrySensors::Update(const sim::Telemetry& t) {
  mission::NavSensors s;
  s.now_s = t.timestamp_s;
  if (geo::IsValidLatLon(t.latitude, t.longitude)) {
    if (!have_fix_ || t.latitude != last_lat_ || t.longitude != last_lon_) {
      last_lat_ = t.latitude;
      last_lon_ = t.longitude;
      last_fix_t_s_ = t.timestamp_s;
      have_fix_ = true;
    }
    s.gps = geo::LatLon{t.latitude, t.longitude, 0};
  }
  s.gps_t_s = last_fix_t_s_;
  s.heading_rad = geo::CompassDegToEnuRad(t.orientation_deg);
  return s;
}

// ---- options and results -----------------------------------------------------------------------

nlohmann::json RunnerOptions::ToJson() const {
  const mission::MissionOptions& m = mission;
  const mission::ControllerOptions& c = m.controller;
  return {{"physics_dt_s", physics_dt_s},
          {"control_dt_s", control_dt_s},
          {"camera",
           {{"hfov_deg", camera.hfov_deg},
            {"height_m", camera.height_m},
            {"forward_m", camera.forward_m},
            {"horizon_frac", camera.horizon_frac},
            {"max_range_m", camera.max_range_m}}},
          {"jpeg_quality", jpeg_quality},
          {"mission",
           {{"policy_hz", m.policy_hz},
            {"goal_clip_m", m.goal_clip_m},
            {"subgoal_switch_m", m.subgoal_switch_m},
            {"gps_stale_s", m.gps_stale_s},
            {"camera_stale_s", m.camera_stale_s},
            {"max_hold_s", m.max_hold_s},
            {"stuck_window_s", m.stuck_window_s},
            {"stuck_min_progress_m", m.stuck_min_progress_m},
            {"stop_ticks", m.stop_ticks},
            {"pursuit_lookahead_m", m.pursuit_lookahead_m},
            {"pursuit_linear", m.pursuit_linear},
            {"controller",
             {{"waypoint_index", c.waypoint_index},
              {"step_dt_s", c.step_dt_s},
              {"max_linear", c.max_linear},
              {"max_angular", c.max_angular},
              {"max_command", c.max_command},
              {"deadband", {c.deadband_v, c.deadband_w_lo, c.deadband_w_hi}}}}}},
          {"reach_radius_m", reach_radius_m},
          {"final_stop_m", final_stop_m},
          {"deadline", "trial time limit"},
          {"timeout_backstop_s", timeout_backstop_s},
          {"progress_corridor_m", progress_corridor_m},
          {"progress_window_m", progress_window_m},
          {"preroll_s", preroll_s},
          {"settle_max_s", settle_max_s},
          {"trajectory_dt_s", trajectory_dt_s},
          {"epoch_unix_s", epoch_unix_s},
          {"noise", std::string(sim::NoiseProfileName(noise))}};
}

nlohmann::json TrialResult::ToJson(bool with_trajectory) const {
  nlohmann::json j = {
      {"trial", trial_id},
      {"policy", policy},
      {"model", model_id},
      {"outcome", OutcomeName(outcome)},
      {"detail", detail},
      {"time_s", time_s},
      {"path_length_m", path_length_m},
      {"progress_m", progress_m},
      {"coverage", coverage},
      {"goal_distance_m", goal_distance_m},
      {"gps_error_m", gps_error_m ? nlohmann::json(*gps_error_m) : nlohmann::json()},
      {"holds", holds},
      {"policy_runs", policy_runs},
      {"collisions", collisions},
      {"waypoints_passed", waypoints_passed},
      {"intervention", intervention()},
      {"frame_width_px", frame_width_px},
      {"frame_height_px", frame_height_px},
      {"wall_s", wall_s}};
  if (with_trajectory) {
    nlohmann::json traj = nlohmann::json::array();
    for (const TrajectoryPoint& p : trajectory) {
      traj.push_back({std::round(p.t_s * 100) / 100, std::round(p.x_m * 1000) / 1000,
                      std::round(p.y_m * 1000) / 1000});
    }
    j["trajectory"] = std::move(traj);
  }
  return j;
}

TrialResult TrialResult::FromJson(const nlohmann::json& j) {
  if (!j.is_object()) throw std::invalid_argument("TrialResult: not a JSON object");
  TrialResult r;
  r.trial_id = j.at("trial").get<std::string>();
  r.policy = j.at("policy").get<std::string>();
  r.model_id = j.at("model").get<std::string>();
  r.outcome = OutcomeFromName(j.at("outcome").get<std::string>());
  r.detail = j.value("detail", std::string());
  r.time_s = j.at("time_s").get<double>();
  r.path_length_m = j.at("path_length_m").get<double>();
  r.progress_m = j.at("progress_m").get<double>();
  r.coverage = j.at("coverage").get<double>();
  r.goal_distance_m = j.at("goal_distance_m").get<double>();
  if (j.contains("gps_error_m") && j["gps_error_m"].is_number()) {
    r.gps_error_m = j["gps_error_m"].get<double>();
  }
  r.holds = j.at("holds").get<int>();
  r.policy_runs = j.value("policy_runs", 0);
  r.collisions = j.value("collisions", 0);
  r.waypoints_passed = j.value("waypoints_passed", 0);
  r.frame_width_px = j.value("frame_width_px", 0);
  r.frame_height_px = j.value("frame_height_px", 0);
  r.wall_s = j.value("wall_s", 0.0);
  if (j.contains("trajectory")) {
    for (const auto& p : j.at("trajectory")) {
      r.trajectory.push_back({p.at(0).get<double>(), p.at(1).get<double>(), p.at(2).get<double>()});
    }
  }
  return r;
}

// ---- the loop ----------------------------------------------------------------------------------

TrialResult RunTrial(const sim::World& world, const Trial& trial, nav::WaypointPolicy* policy,
                     const std::string& policy_name, const std::string& model_id,
                     const RunnerOptions& o) {
  if (!(o.physics_dt_s > 0) || !(o.control_dt_s >= o.physics_dt_s)) {
    throw std::invalid_argument("RunTrial: need 0 < physics_dt_s <= control_dt_s");
  }
  if (o.jpeg_quality < 1 || o.jpeg_quality > 100) {
    throw std::invalid_argument("RunTrial: jpeg_quality must be in [1, 100]");
  }
  if (trial.path.size() < 2 || trial.waypoints.empty()) {
    throw std::invalid_argument("RunTrial: trial " + trial.id + " has no path or no waypoints");
  }
  const auto wall0 = std::chrono::steady_clock::now();
  const bool wants_frames = policy != nullptr && policy->needs_frames();

  TrialResult r;
  r.trial_id = trial.id;
  r.policy = policy_name;
  r.model_id = model_id;
  r.path_length_m = trial.path_length_m;
  if (wants_frames) {
    r.frame_width_px = o.camera.width_px;
    r.frame_height_px = o.camera.height_px;
  }

  // The simulated robot: the world's physics and sensors.
  sim::Rover rover(world, 0, trial.sensor_seed, trial.start, o.epoch_unix_s, o.noise);
  std::unique_ptr<sim::Camera> camera;
  if (wants_frames) camera = std::make_unique<sim::Camera>(world, o.camera);
  const std::vector<int> jpeg_params = {cv::IMWRITE_JPEG_QUALITY, o.jpeg_quality};

  // The agent: telemetry and frames in, commands out.
  AgentSide agent(trial, o, policy);
  mission::Geofence fence;
  fence.polygon = trial.geofence;

  // The judge: truth only.
  PathProgress progress(trial.path, o.progress_corridor_m, o.progress_window_m);
  const Eigen::Vector2d goal = trial.goals.back();
  // The geofence polygon is the world's square shrunk by the trial's margin (trials.h): its
  // first corner gives the half-size, so the judge and the mission use one fence.
  double inside_half_m = 0.5 * world.options().size_m;
  if (!trial.geofence.empty()) {
    const geo::Enu corner = world.frame().ToEnu(trial.geofence.front());
    inside_half_m = std::min(std::abs(corner.east_m), std::abs(corner.north_m));
  }

  // 1. Camera: rendered from where the rover is (the world's optics), sent as JPEG.
  auto capture = [&] {
    if (!camera) return;
    const double t_s = rover.now_s();
    const sim::CameraFrame frame = camera->Render(rover.truth().pose, t_s, /*want_depth=*/false);
    std::vector<uchar> jpeg;
    if (!cv::imencode(".jpg", frame.bgr, jpeg, jpeg_params)) {
      throw std::runtime_error("closed loop: JPEG encoding of a frame failed");
    }
    agent.OnFrame(o.epoch_unix_s + t_s, jpeg);
  };
  // The agent's camera runs before a mission starts, so its history is full then: the rover
  // stands for preroll_s with frames coming in (for every policy, so that every trial starts
  // in the same state of the world).
  const int physics_steps =
      std::max(1, static_cast<int>(std::lround(o.control_dt_s / o.physics_dt_s)));
  const double dt = o.control_dt_s / physics_steps;
  const int preroll_ticks = static_cast<int>(std::lround(o.preroll_s / o.control_dt_s));
  for (int i = 0; i < preroll_ticks; ++i) {
    capture();
    for (int k = 0; k < physics_steps; ++k) rover.Step(dt);
  }
  const double t0_s = rover.now_s();  // the mission's start: trial times count from here

  std::optional<Outcome> outcome;
  std::optional<double> completed_at_s;
  sim::TruthSample truth = rover.truth();
  auto record = [&](const sim::TruthSample& s) {
    r.trajectory.push_back({s.t_s - t0_s, s.pose.x_m, s.pose.y_m});
  };
  record(truth);
  double next_traj_s = t0_s + o.trajectory_dt_s;
  progress.Update(truth.pose.translation());
  const std::size_t collisions_before = rover.collisions().size();
  bool entered_goal_zone = (truth.pose.translation() - goal).norm() <= o.reach_radius_m;

  while (!outcome) {
    const double t_s = rover.now_s();
    capture();
    // 2-3. The agent's tick.
    const mission::DriveCommand cmd = agent.OnTick(rover.telemetry());
    rover.SetCommand(cmd.linear, cmd.angular, 0, t_s);
    // 4. Physics.
    for (int k = 0; k < physics_steps; ++k) rover.Step(dt);

    // The judge.
    truth = rover.truth();
    if (truth.t_s >= next_traj_s - 1e-9) {
      record(truth);
      next_traj_s += o.trajectory_dt_s;
    }
    const Eigen::Vector2d p = truth.pose.translation();
    progress.Update(p);
    if ((p - goal).norm() <= o.reach_radius_m) entered_goal_zone = true;
    if (rover.collisions().size() > collisions_before) {
      outcome = Outcome::kCollision;
      r.detail = rover.collisions()[collisions_before].contact.kind;
      break;
    }
    if (!InsideSquare(p, inside_half_m)) {
      outcome = Outcome::kGeofence;
      r.detail = "left the geofence (true position)";
      break;
    }
    const mission::MissionRunner& runner = agent.runner();
    if (runner.finished()) {
      const mission::MissionProgress& mp = runner.progress();
      if (mp.phase == mission::MissionPhase::kCompleted) {
        if (!completed_at_s) completed_at_s = truth.t_s;
        const bool stopped = std::abs(truth.v_mps) < kStoppedV && std::abs(truth.w_rps) < kStoppedW;
        if (stopped || truth.t_s - *completed_at_s >= o.settle_max_s - 1e-9) {
          outcome = entered_goal_zone ? Outcome::kReached : Outcome::kMissed;
          r.detail = mp.message;
          break;
        }
        continue;  // settling: the runner sends 0/0
      }
      // The robot's own watchdogs decide stuck and timeout (the evaluation is no second judge).
      const bool failed = mp.phase == mission::MissionPhase::kFailed;
      const auto says = [&](const char* prefix) { return mp.message.rfind(prefix, 0) == 0; };
      if (failed && says("stuck:")) {
        outcome = Outcome::kStuck;
      } else if (failed && says("deadline passed")) {
        outcome = Outcome::kTimeout;
      } else if (agent.GpsOutsideFence(fence)) {
        outcome = Outcome::kGeofence;
      } else {
        outcome = Outcome::kMissionFailed;
      }
      r.detail = std::string(mission::MissionPhaseName(mp.phase)) + ": " + mp.message;
      break;
    }
    // A backstop only: the mission's deadline (the trial's limit) should have ended it.
    if (truth.t_s - t0_s >= trial.time_limit_s + o.timeout_backstop_s - 1e-9) {
      char why[96];
      std::snprintf(why, sizeof why, "time limit %.0f s passed and the mission did not end",
                    trial.time_limit_s);
      outcome = Outcome::kTimeout;
      r.detail = why;
      break;
    }
  }

  r.outcome = *outcome;
  if (r.trajectory.empty() || r.trajectory.back().t_s < truth.t_s - t0_s) record(truth);
  r.time_s = truth.t_s - t0_s;
  r.progress_m = progress.best_m();
  r.coverage = r.reached()
                   ? 1.0
                   : std::clamp(trial.path_length_m > 0 ? r.progress_m / trial.path_length_m : 0.0,
                                0.0, 1.0);
  r.goal_distance_m = (truth.pose.translation() - goal).norm();
  if (const auto& gps = agent.last_sensors().gps) {
    const geo::Enu e = world.frame().ToEnu(*gps);
    r.gps_error_m = (Eigen::Vector2d(e.east_m, e.north_m) - truth.pose.translation()).norm();
  }
  const mission::MissionProgress& mp = agent.runner().progress();
  r.holds = mp.holds;
  r.policy_runs = mp.policy_runs;
  r.collisions = static_cast<int>(rover.collisions().size() - collisions_before);
  r.waypoints_passed = mp.phase == mission::MissionPhase::kCompleted
                           ? static_cast<int>(trial.waypoints.size())
                           : mp.waypoint_index;
  r.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
  return r;
}

}  // namespace erz::eval
