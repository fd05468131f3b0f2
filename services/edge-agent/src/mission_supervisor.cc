// The mission state machine of the agent's control thread (edge/mission_supervisor.h).
#include "edge/mission_supervisor.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <optional>
#include <stdexcept>
#include <utility>

namespace erz::edge {

MissionSupervisor::MissionSupervisor(MissionSupervisorOptions options, Host* host)
    : options_(std::move(options)), host_(host) {
  if (host_ == nullptr) throw std::invalid_argument("MissionSupervisor: host is null");
  if (!(options_.status_hz > 0) || !std::isfinite(options_.status_hz)) {
    throw std::invalid_argument("MissionSupervisor: status_hz must be positive");
  }
  if (!(options_.max_age_s > 0) || !std::isfinite(options_.max_age_s)) {
    throw std::invalid_argument("MissionSupervisor: max_age_s must be positive");
  }
}

MissionSupervisor::~MissionSupervisor() = default;

bool MissionSupervisor::active() const { return runner_ != nullptr; }
std::string MissionSupervisor::mission_id() const { return runner_ ? runner_->id() : ""; }
bool MissionSupervisor::waiting_for_teleop() const { return runner_ && waiting_for_teleop_; }
bool MissionSupervisor::paused() const { return runner_ && paused_; }

void MissionSupervisor::Start(const MissionStart& c, double now_s, double now_unix_s,
                              const MissionSituation& situation) {
  const std::string& id = c.mission_id;
  if (runner_ && runner_->id() == id) {
    spdlog::info("START for mission '{}', which runs already: ignored", id);
    return;
  }
  if (situation.estop) return Refuse(id, "refused: the e-stop is latched", now_s);
  const double age_s = now_unix_s - c.sent_unix_s;
  if (age_s > options_.max_age_s) {
    return Refuse(
        id,
        "refused: sent " + std::to_string(static_cast<int64_t>(age_s)) + " s ago, more than the " +
            std::to_string(static_cast<int64_t>(options_.max_age_s)) + " s a START may wait",
        now_s);
  }
  if (runner_) {
    return Refuse(id,
                  "refused: mission '" + runner_->id() + "' is " +
                      (waiting_for_teleop_ ? "queued" : "running") + "; abort it first",
                  now_s);
  }
  // A model prepared meanwhile takes over now, before the mission starts.
  if (host_->ApplyPendingModel()) host_->Count(Counter::kModelActivation);
  std::shared_ptr<nav::WaypointPolicy> policy = host_->ActivePolicy();
  if (!c.invalid.empty()) return Refuse(id, "refused: invalid mission: " + c.invalid, now_s);
  if (!(c.deadline_s >= 0) || !std::isfinite(c.deadline_s)) {
    return Refuse(id,
                  "refused: invalid mission: deadline_s " + fmt::format("{:g}", c.deadline_s) +
                      " (must be > 0 seconds, or 0 for the agent's default)",
                  now_s);
  }
  mission::MissionOptions mission_options = options_.mission;
  if (c.deadline_s > 0) mission_options.deadline_s = c.deadline_s;  // the operator's, this once
  try {
    runner_ =
        std::make_unique<mission::MissionRunner>(id, c.waypoints, mission_options, policy.get());
  } catch (const std::exception& e) {
    return Refuse(id, std::string("refused: invalid mission: ") + e.what(), now_s);
  }
  policy_ = std::move(policy);
  model_ = policy_ ? policy_->version() : "";
  waiting_for_teleop_ = !situation.teleop_session.empty();
  paused_ = false;
  published_ = Published{};
  host_->MissionChanged(MissionView{id, false, ""});
  if (!waiting_for_teleop_) host_->Count(Counter::kStarted);
  spdlog::info("mission '{}': {} waypoints, policy {}{}", id, runner_->waypoints().size(),
               model_.empty() ? "gps-fallback" : "logonav " + model_,
               waiting_for_teleop_ ? ", queued behind the teleop session" : "");
  PublishRunner(now_s, situation);
}

bool MissionSupervisor::Abort(const std::string& mission_id, double now_s,
                              const MissionSituation& situation) {
  if (!runner_ || runner_->id() != mission_id) {
    spdlog::info("ABORT for mission '{}', which is not running: ignored", mission_id);
    return false;
  }
  Finish("aborted by the operator", now_s, situation);
  return true;
}

bool MissionSupervisor::Pause(const std::string& mission_id, double now_s,
                              const MissionSituation& situation) {
  if (!runner_ || runner_->id() != mission_id || runner_->finished()) {
    spdlog::info("PAUSE for mission '{}', which is not running: ignored", mission_id);
    return false;
  }
  if (!paused_) {
    runner_->Pause(now_s);
    // Queued behind a teleop session the rover is the driver's: no 0/0.
    if (!waiting_for_teleop_) host_->Drive({}, DriveSource::kMission);
  }
  paused_ = true;
  spdlog::info("mission '{}' paused", mission_id);
  PublishRunner(now_s, situation);
  return true;
}

bool MissionSupervisor::Resume(const std::string& mission_id, double now_s,
                               const MissionSituation& situation) {
  if (!runner_ || runner_->id() != mission_id || runner_->finished()) {
    spdlog::info("RESUME for mission '{}', which is not running: ignored", mission_id);
    return false;
  }
  if (paused_) runner_->Resume(now_s);  // the pause counts toward no hold or deadline
  paused_ = false;
  spdlog::info("mission '{}' resumed", mission_id);
  PublishRunner(now_s, situation);
  return true;
}

void MissionSupervisor::Cancel(const std::string& reason, double now_s,
                               const MissionSituation& situation) {
  if (runner_) Finish(reason, now_s, situation);
}

void MissionSupervisor::TeleopSessionBegan(double now_s, const MissionSituation& situation) {
  if (runner_ && !waiting_for_teleop_) {
    Finish("teleop session '" + situation.teleop_session + "' took over", now_s, situation);
  }
}

void MissionSupervisor::ReportInterrupted(const std::string& mission_id, double now_s) {
  spdlog::warn("mission '{}' was running when the agent stopped; reported failed", mission_id);
  Refuse(mission_id, "the agent restarted during the mission", now_s);
}

void MissionSupervisor::Step(double now_s, const MissionSituation& situation) {
  if (situation.estop) {
    host_->Drive({}, DriveSource::kEStop);
    return;
  }
  if (!runner_) {
    if (host_->ApplyPendingModel()) host_->Count(Counter::kModelActivation);
    return;
  }
  if (waiting_for_teleop_) {
    if (!situation.teleop_session.empty()) {
      if (now_s - last_status_s_ >= 1.0 / options_.status_hz) PublishRunner(now_s, situation);
      return;
    }
    waiting_for_teleop_ = false;
    host_->Count(Counter::kStarted);
    spdlog::info("mission '{}': the teleop session ended, starting", runner_->id());
  }
  if (paused_) {
    host_->Drive({}, DriveSource::kMission);
  } else {
    mission::FrameHistory history;
    const mission::NavSensors sensors = Sensors(now_s, situation.estop, &history);
    mission::DriveCommand cmd;
    try {
      cmd = runner_->Step(sensors, history);
    } catch (const std::exception& e) {
      runner_->Abort(std::string("mission step failed: ") + e.what());
      cmd = {};
    }
    host_->Drive(cmd, DriveSource::kMission);
  }
  const mission::MissionProgress& p = runner_->progress();
  host_->MissionChanged(MissionView{runner_->id(), p.phase == mission::MissionPhase::kUnderway,
                                    p.holding ? p.message : ""});
  if (runner_->finished()) return End(now_s, situation);
  const bool changed = p.phase != published_.phase ||
                       p.waypoint_index != published_.waypoint_index ||
                       p.holding != published_.holding || paused_ != published_.paused ||
                       p.message != published_.message;
  if (changed || now_s - last_status_s_ >= 1.0 / options_.status_hz) {
    PublishRunner(now_s, situation);
  }
}

mission::NavSensors MissionSupervisor::Sensors(double now_s, bool estop,
                                               mission::FrameHistory* history) {
  mission::NavSensors n;
  host_->ReadSensors(now_s, &n, history);
  n.now_s = now_s;
  n.estop = estop;
  // The GPS fallback's runner does not check the camera; the agent never drives blind.
  if (!policy_ || !policy_->needs_frames()) {
    const std::optional<double> newest = history->newest_t_s();
    const double age_s = newest ? now_s - *newest : 1e9;
    if (age_s > options_.mission.camera_stale_s) {
      const std::string error = newest
                                    ? "front camera: newest frame " +
                                          std::to_string(std::llround(std::min(age_s, 1e9) * 1000)) + " ms old"
                                    : "front camera: no frame yet";
      n.sdk_error += (n.sdk_error.empty() ? "" : "; ") + error;
    }
  }
  return n;
}

// Cancels the runner with `reason`: 0/0 (not for a mission queued behind a live teleop session:
// the rover is the driver's), then its end.
void MissionSupervisor::Finish(const std::string& reason, double now_s,
                               const MissionSituation& situation) {
  if (!runner_) return;
  if (!runner_->finished()) runner_->Abort(reason);
  if (!(waiting_for_teleop_ && !situation.teleop_session.empty())) {
    host_->Drive({}, DriveSource::kMission);
  }
  End(now_s, situation);
}

// The runner finished: counted, a model failure reported, the final status published (in that
// order, so that whoever sees the status sees the rest done), the runner dropped.
void MissionSupervisor::End(double now_s, const MissionSituation& situation) {
  const mission::MissionPhase phase = runner_->progress().phase;
  host_->Count(phase == mission::MissionPhase::kCompleted ? Counter::kCompleted
               : phase == mission::MissionPhase::kFailed  ? Counter::kFailed
                                                          : Counter::kCanceled);
  if (runner_->model_failed() && !model_.empty()) {
    host_->ReportModelFailure(model_, runner_->progress().message);
  }
  spdlog::info("mission '{}' {}: {}", runner_->id(), mission::MissionPhaseName(phase),
               runner_->progress().message);
  PublishRunner(now_s, situation);
  runner_.reset();
  policy_.reset();
  model_.clear();
  waiting_for_teleop_ = false;
  paused_ = false;
  host_->MissionChanged(MissionView{});
}

void MissionSupervisor::PublishRunner(double now_s, const MissionSituation& situation) {
  const mission::MissionRunner& r = *runner_;
  const mission::MissionProgress& p = r.progress();
  MissionStatusView s;
  s.mission_id = r.id();
  s.phase = p.phase;
  s.waypoint_index = static_cast<std::uint32_t>(std::max(0, p.waypoint_index));
  s.distance_left_m = std::isfinite(p.distance_left_m) ? std::max(0.0, p.distance_left_m) : 0.0;
  s.progress = std::isfinite(p.progress) ? std::clamp(p.progress, 0.0, 1.0) : 0.0;
  s.message = p.message;
  if (!r.finished()) {  // a final status keeps the runner's own message
    if (waiting_for_teleop_) {
      s.message = "queued: waiting for teleop session '" + situation.teleop_session + "' to end";
    } else if (paused_) {
      s.message = "paused by the operator";
    }
  }
  s.policy = p.policy.empty() ? (model_.empty() ? std::string("gps-fallback") : "logonav " + model_)
                              : p.policy;
  s.holds = static_cast<std::uint32_t>(std::max(0, p.holds));
  s.deadline_s = p.deadline_s;
  s.elapsed_s = r.elapsed_s(now_s);
  s.speed_cap_mps = options_.mission.nominal_speed_mps;
  Emit(s, now_s);
  published_ = Published{p.phase, p.waypoint_index, p.holding, paused_, p.message};
}

// A failed status for a mission that never ran (a refused START, one interrupted by a restart).
void MissionSupervisor::Refuse(const std::string& mission_id, const std::string& reason,
                               double now_s) {
  spdlog::warn("mission '{}': {}", mission_id, reason);
  host_->Count(Counter::kFailed);
  MissionStatusView s;
  s.mission_id = mission_id;
  s.phase = mission::MissionPhase::kFailed;
  s.message = reason;
  const std::string model = host_->ActiveModelVersion();
  s.policy = model.empty() ? "gps-fallback" : "logonav " + model;
  s.speed_cap_mps = options_.mission.nominal_speed_mps;
  Emit(s, now_s);
}

void MissionSupervisor::Emit(const MissionStatusView& status, double now_s) {
  host_->Publish(status);
  last_status_s_ = now_s;
}

}  // namespace erz::edge
