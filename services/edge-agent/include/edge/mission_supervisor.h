// The agent's mission state machine, without its I/O: which mission is queued or underway, the
// MissionRunner that drives it, pause, cancel, a START queued behind a teleop session, the
// MissionStatus it publishes (on every change and at status_hz), models swapped in only between
// missions, and the counts of missions started, completed, failed and canceled. No DDS, no HTTP,
// no threads, no clock of its own: every call takes `now_s` (steady seconds, the agent's clock),
// and what the agent must do is asked of its Host, synchronously, inside the call that causes
// it, in the order it must happen (a 0/0 before the final status, a count and a model failure
// before the status that reports them). Single-threaded: the agent's control thread owns it.
//
// Life of a mission (see edge/agent.h for the commands as the fleet sees them):
//   Start()   refused (a MISSION_FAILED status; Count(kFailed)) while the e-stop is latched,
//             when sent more than max_age_s before now_unix_s, while another mission is queued
//             or underway ("abort it first"), or with invalid waypoints or deadline; the same
//             mission id again is a duplicate and ignored. Else a prepared model is activated
//             first, then a runner with the active policy (none: the GPS fallback) and the
//             START's deadline (if it has one) is queued behind the
//             teleop session, if one is active, or counted started (kStarted) at once.
//   Step()    every control period: while the e-stop is latched a 0/0 (DriveSource::kEStop)
//             and nothing else; between missions a prepared model is activated; a queued
//             mission waits (its status at status_hz) until the teleop session ends; a paused
//             one gets a 0/0; else the runner steps with the Host's sensors and its command goes
//             out. A finished runner is counted, its model reported when it failed, its final
//             status published and it is dropped.
//   Pause()/Resume(), Abort(), Cancel() (e-stop, a teleop session taking over, shutdown).
// Status messages: a queued mission says "queued: waiting for teleop session 'S' to end", a
// paused one "paused by the operator"; a final status keeps the runner's own message.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "mission/mission.h"
#include "nav/policy.h"

namespace erz::edge {

struct MissionSupervisorOptions {
  mission::MissionOptions mission;  // the runner's options
  double status_hz = 2;             // MissionStatus rate while queued or underway
  double max_age_s = 300;           // a START sent longer ago than this is refused
};

// A MissionStatus as the agent publishes it (it adds robot id and time). Numbers are clamped:
// waypoint_index and holds >= 0, distance_left_m >= 0, progress in [0, 1].
struct MissionStatusView {
  std::string mission_id;
  mission::MissionPhase phase = mission::MissionPhase::kFailed;
  std::uint32_t waypoint_index = 0;
  double distance_left_m = 0;
  double progress = 0;
  std::string message;
  std::string policy;  // "logonav <version>" or "gps-fallback"
  std::uint32_t holds = 0;
  double deadline_s = -1;     // the mission's deadline after its start; <= 0 before it started
  double elapsed_s = 0;       // since the start, operator pauses excluded (MissionRunner)
  double speed_cap_mps = 0;   // options.mission.nominal_speed_mps: the cap on mission speed
};

// What RobotState says of the mission.
struct MissionView {
  std::string mission_id;  // queued or underway; "" when none
  bool underway = false;
  std::string hold;  // the runner's message while it holds
  bool operator==(const MissionView&) const = default;
};

// What the agent knows at the time of a call.
struct MissionSituation {
  bool estop = false;          // the operator's e-stop is latched
  std::string teleop_session;  // the active teleop session; "" when none
};

// A START as the fleet sent it. `invalid`: why its waypoints could not be read ("" when they
// could); such a START is refused. deadline_s > 0 replaces options.mission.deadline_s for this
// mission (0: the options' rule); negative or non-finite is refused as invalid.
struct MissionStart {
  std::string mission_id;
  double sent_unix_s = 0;
  std::vector<mission::MissionWaypoint> waypoints;
  std::string invalid;
  double deadline_s = 0;
};

class MissionSupervisor {
 public:
  enum class DriveSource { kMission, kEStop };  // the kControl record's "source"
  enum class Counter { kStarted, kCompleted, kFailed, kCanceled, kModelActivation };

  // The agent's side, called back from inside the supervisor's methods.
  class Host {
   public:
    virtual ~Host() = default;
    // POST /control now.
    virtual void Drive(const mission::DriveCommand& command, DriveSource source) = 0;
    // Publish a MissionStatus now.
    virtual void Publish(const MissionStatusView& status) = 0;
    // One more of `counter` (AgentStats).
    virtual void Count(Counter counter) = 0;
    // The mission queued or underway changed (started, ended) or its view did (each step);
    // the agent persists the id (the ledger's "running") and shows the view in RobotState.
    virtual void MissionChanged(const MissionView& view) = 0;
    // The sensors for a runner step at `now_s`: GPS, heading, SDK errors, the frame history.
    // The supervisor adds the e-stop and, for a policy that reads no frames, a stale camera.
    virtual void ReadSensors(double now_s, mission::NavSensors* sensors,
                             mission::FrameHistory* frames) = 0;
    // Models (ModelSync): activate a prepared one (true when the active version changed), the
    // active policy (null: GPS fallback) and its version, a version that failed in use.
    virtual bool ApplyPendingModel() = 0;
    virtual std::shared_ptr<nav::WaypointPolicy> ActivePolicy() = 0;
    virtual std::string ActiveModelVersion() = 0;
    virtual void ReportModelFailure(const std::string& version, const std::string& reason) = 0;
  };

  // `host` must outlive the supervisor. Throws std::invalid_argument naming an option that is
  // not positive.
  MissionSupervisor(MissionSupervisorOptions options, Host* host);
  ~MissionSupervisor();
  MissionSupervisor(const MissionSupervisor&) = delete;
  MissionSupervisor& operator=(const MissionSupervisor&) = delete;

  // One control period (see above).
  void Step(double now_s, const MissionSituation& situation);

  // A START (see above). now_unix_s: the agent's wall clock, for the START's age.
  void Start(const MissionStart& start, double now_s, double now_unix_s,
             const MissionSituation& situation);
  // ABORT of `mission_id`: canceled ("aborted by the operator") with a 0/0, unless it is
  // queued behind an active teleop session (the rover is the driver's). Returns false (and does
  // nothing) when that mission is not queued or underway.
  bool Abort(const std::string& mission_id, double now_s, const MissionSituation& situation);
  // PAUSE / RESUME of `mission_id`: the runner's timers stop (Pause) and go on (Resume); a pause
  // sends 0/0 at once unless the mission is queued behind a teleop session, and every period
  // until RESUME. The status is published. Returns false (and does nothing) when that mission
  // is not queued or underway.
  bool Pause(const std::string& mission_id, double now_s, const MissionSituation& situation);
  bool Resume(const std::string& mission_id, double now_s, const MissionSituation& situation);
  // Cancels the mission queued or underway, if any, with `reason` (e-stop, shutdown): as Abort.
  void Cancel(const std::string& reason, double now_s, const MissionSituation& situation);
  // A teleop session began (situation.teleop_session is it): it takes over an underway mission
  // (canceled "teleop session 'S' took over"); a queued one keeps waiting.
  void TeleopSessionBegan(double now_s, const MissionSituation& situation);
  // A mission that was underway when the agent last stopped: reported failed ("the agent
  // restarted during the mission"; Count(kFailed)), never resumed.
  void ReportInterrupted(const std::string& mission_id, double now_s);

  bool active() const;             // a mission is queued or underway
  std::string mission_id() const;  // that mission, "" when none
  bool waiting_for_teleop() const;
  bool paused() const;

 private:
  struct Published {
    mission::MissionPhase phase = mission::MissionPhase::kQueued;
    int waypoint_index = -1;
    bool holding = false, paused = false;
    std::string message;
  };
  void Refuse(const std::string& mission_id, const std::string& reason, double now_s);
  void Finish(const std::string& reason, double now_s, const MissionSituation& situation);
  void End(double now_s, const MissionSituation& situation);
  void PublishRunner(double now_s, const MissionSituation& situation);
  void Emit(const MissionStatusView& status, double now_s);
  mission::NavSensors Sensors(double now_s, bool estop, mission::FrameHistory* frames);

  MissionSupervisorOptions options_;
  Host* host_;
  std::unique_ptr<mission::MissionRunner> runner_;  // queued (before its first tick) or underway
  std::shared_ptr<nav::WaypointPolicy> policy_;     // kept alive while the runner uses it
  std::string model_;                               // the runner's model version ("" fallback)
  bool waiting_for_teleop_ = false;                 // queued behind a teleop session
  bool paused_ = false;
  double last_status_s_ = -1e9;
  Published published_;
};

}  // namespace erz::edge
