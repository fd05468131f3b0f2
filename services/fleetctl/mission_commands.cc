// fleetctl's mission commands: GPS waypoint missions and the operator's e-stop, over DDS to the
// robots' edge agents (MissionCommand out; MissionStatus and RobotState back).
//
//   fleetctl mission start --robot ID --waypoints "lat,lon[,heading_deg];..." [--radius-m R]
//            [--id MID] [--deadline-s S] [--wait] [--timeout-s T] [--json] [--dds-config FILE]
//   fleetctl mission watch MID [--robot ID] [--timeout-s T] [--json] [--dds-config FILE]
//   fleetctl mission abort --robot ID [--id MID] [--timeout-s T] [--dds-config FILE]
//   fleetctl mission status --robot ID [--json] [--timeout-s T] [--dds-config FILE]
//   fleetctl estop --robot ID [--clear] [--timeout-s T] [--dds-config FILE]
//
// Every command waits for the robot to answer, so a 0 exit means the agent acted: start prints
// the mission id once the agent published a status for it (queued or underway; exit 1 when it
// refused the mission, with its reason); with --wait it follows the mission until it completed,
// failed or was canceled (exit 0 only for completed; --json prints the final status as
// {"mission_id", "robot_id", "state", "waypoint_index", "distance_left_m", "progress",
// "message", "policy", "holds", "deadline_s", "elapsed_s", "speed_cap_mps"} on stdout),
// printing a progress line to stderr on every change of state, waypoint or holds and at least
// every 5 s (waypoint i/n, distance left, the robot's speed cap, elapsed/deadline, holds,
// policy, message). --deadline-s gives the mission its own deadline (seconds after its start;
// default: the agent's, 3x the route at its speed cap). watch follows a mission already sent
// (by fleetctl or fleetd) the same way until it ends (exit 0 only for completed; 1 when no
// robot reports it within 10 s). abort without --id aborts the robot's current mission (from
// its latest status) and waits for "canceled". estop waits until the robot's RobotState shows
// the latch (or, with --clear, no longer shows it). Headings are compass degrees (clockwise
// from north), as operators give them; --radius-m is the distance at which a waypoint counts
// as reached (the agent uses the larger of it and its own --subgoal-switch-m).
// --dds-config names a Cyclone XML file (discovery Tag from ERZ_DDS_TAG); without it the
// environment's CYCLONEDDS_URI configures DDS, as for the other tools.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <iostream>
#include <memory>
#include <optional>
#include <random>
#include <span>
#include <string>
#include <thread>
#include <vector>

#include "commands.h"
#include "common/clock.h"
#include "common/dds.h"
#include "mission/mission.h"

namespace erz::fleetctl {
namespace {

using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

struct CommonArgs {
  std::string robot, dds_config;
  double timeout_s = 0;  // 0: the command's default
  bool json = false;
};

struct StartArgs : CommonArgs {
  std::string waypoints, id;
  double radius_m = 1.0;
  double deadline_s = 0;  // 0: the agent's default
  bool wait = false;
};

struct WatchArgs : CommonArgs {
  std::string id;  // the mission; robot "" = whichever robot reports it
};

struct AbortArgs : CommonArgs {
  std::string id;
};

struct EstopArgs : CommonArgs {
  bool clear = false;
};

dds::ParticipantOptions ParticipantFor(const CommonArgs& a) {
  dds::ParticipantOptions o;
  if (!a.dds_config.empty()) o.config = dds::CycloneUri(a.dds_config);
  return o;
}

std::chrono::nanoseconds Seconds(double s) {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::duration<double>(s));
}

std::string NewMissionId() {
  const auto ms = static_cast<long long>(NowUnixS() * 1000);
  char buf[48];
  std::snprintf(buf, sizeof buf, "m-%lld-%04x", ms,
                static_cast<unsigned>(std::random_device{}() & 0xffff));
  return buf;
}

bool Terminal(erz_fleet_MissionState s) {
  return s == erz_fleet_MISSION_COMPLETED || s == erz_fleet_MISSION_FAILED ||
         s == erz_fleet_MISSION_CANCELED;
}

struct Status {
  std::string mission_id, robot_id, message, policy;
  erz_fleet_MissionState state = erz_fleet_MISSION_QUEUED;
  uint32_t waypoint_index = 0, holds = 0;
  double distance_left_m = 0, progress = 0, t_unix_s = 0;
  double deadline_s = 0, elapsed_s = 0, speed_cap_mps = 0;

  static Status From(const erz_fleet_MissionStatus& s) {
    return {std::string(dds::View(s.mission_id)),
            std::string(dds::View(s.robot_id)),
            std::string(dds::View(s.message)),
            std::string(dds::View(s.policy)),
            s.state,
            s.waypoint_index,
            s.holds,
            s.distance_left_m,
            s.progress,
            s.t_unix_s,
            s.deadline_s,
            s.elapsed_s,
            s.speed_cap_mps};
  }
  Json ToJson() const {
    return {{"mission_id", mission_id},
            {"robot_id", robot_id},
            {"state", dds::ToString(state)},
            {"waypoint_index", waypoint_index},
            {"distance_left_m", distance_left_m},
            {"progress", progress},
            {"message", message},
            {"policy", policy},
            {"holds", holds},
            {"deadline_s", deadline_s > 0 ? Json(deadline_s) : Json(nullptr)},
            {"elapsed_s", elapsed_s},
            {"speed_cap_mps", speed_cap_mps}};
  }
  std::string Line() const {
    char buf[96];
    std::snprintf(buf, sizeof buf, " waypoint %u, %.1f m left, %.0f%%, %u holds",
                  waypoint_index + 1, distance_left_m, 100 * progress, holds);
    return mission_id + " " + dds::ToString(state) + buf + " [" + policy + "]: " + message;
  }
  // The operator's progress line; n_waypoints 0 when unknown (watch).
  std::string ProgressLine(std::size_t n_waypoints) const {
    char wp[32], rest[160];
    if (n_waypoints > 0) {
      std::snprintf(wp, sizeof wp, "%u/%zu", waypoint_index + 1, n_waypoints);
    } else {
      std::snprintf(wp, sizeof wp, "%u", waypoint_index + 1);
    }
    const std::string time =
        deadline_s > 0 ? (std::to_string(static_cast<long long>(elapsed_s)) + " of " +
                          std::to_string(static_cast<long long>(std::ceil(deadline_s))) + " s")
                       : std::string("not started");
    std::snprintf(rest, sizeof rest, ", %.1f m left (%.0f%%), cap %.2f m/s, %s, %u holds",
                  distance_left_m, 100 * progress, speed_cap_mps, time.c_str(), holds);
    return "mission " + mission_id + " " + dds::ToString(state) + ": waypoint " + wp + rest + ", " +
           policy + ": " + message;
  }
};

// Prints a mission's progress to stderr: on every change of state, waypoint or holds (not of
// the message alone, which says the distance left on every tick) and at least every period_s
// (a line even when no status came, saying how old the last one is).
class ProgressPrinter {
 public:
  explicit ProgressPrinter(std::size_t n_waypoints, double period_s = 5.0)
      : n_waypoints_(n_waypoints), period_s_(period_s) {}
  void Saw(const Status& s) {
    const bool changed = !last_ || s.state != last_->state ||
                         s.waypoint_index != last_->waypoint_index || s.holds != last_->holds;
    last_ = s;
    seen_at_ = Clock::now();
    if (changed) Print();
  }
  // Called every loop turn: the periodic line when one is due.
  void Tick() {
    if (last_ && Clock::now() - printed_at_ >= Seconds(period_s_)) Print();
  }

 private:
  void Print() {
    std::string line = last_->ProgressLine(n_waypoints_);
    const double age_s = std::chrono::duration<double>(Clock::now() - seen_at_).count();
    if (age_s > 2) line += " (no status for " + std::to_string(static_cast<int>(age_s)) + " s)";
    std::cerr << line << std::endl;
    printed_at_ = Clock::now();
  }
  std::size_t n_waypoints_;
  double period_s_;
  std::optional<Status> last_;
  Clock::time_point seen_at_{}, printed_at_{};
};

void Print(const Status& s, bool json) {
  if (json) {
    std::cout << s.ToJson().dump() << std::endl;
  } else {
    std::cout << s.Line() << std::endl;
  }
}

// Statuses of `robot` read from `reader`, until `done` returns true or the deadline passes.
// Returns whether `done` said so.
// `idle` (when given) is called on every turn of the loop, at least every 100 ms. An empty
// `robot` takes every robot's statuses.
bool FollowStatuses(dds::Reader<erz_fleet_MissionStatus>& reader, const std::string& robot,
                    Clock::time_point deadline, const std::function<bool(const Status&)>& done,
                    const std::function<void()>& idle = {}) {
  while (true) {
    for (auto& s : reader.Take()) {
      if (!robot.empty() && dds::View(s->robot_id) != robot) continue;
      if (done(Status::From(*s))) return true;
    }
    if (idle) idle();
    if (Clock::now() >= deadline) return false;
    reader.WaitForData(std::min<std::chrono::nanoseconds>(100ms, deadline - Clock::now()));
  }
}

// The robot's latest mission status from the agents' transient-local history.
std::optional<Status> LatestStatus(dds::Reader<erz_fleet_MissionStatus>& reader,
                                   const std::string& robot, double timeout_s) {
  const auto deadline = Clock::now() + Seconds(timeout_s);
  reader.WaitForWriters(1, Seconds(timeout_s));
  // History arrives right after the match; a little longer for every agent's to come in.
  const auto settle = std::min(deadline, Clock::now() + 500ms);
  std::optional<Status> latest;
  FollowStatuses(reader, robot, settle, [&](const Status& s) {
    if (!latest || s.t_unix_s >= latest->t_unix_s) latest = s;
    return false;
  });
  return latest;
}

void Send(dds::Writer<erz_fleet_MissionCommand>& writer, const erz_fleet_MissionCommand& c) {
  writer.Write(c);
  // The writer lives as long as this process: make sure the readers have the command first.
  writer.WaitForAcks(2s);
}

int Start(const StartArgs& a) {
  std::vector<mission::MissionWaypoint> waypoints;
  try {
    waypoints = mission::ParseWaypoints(a.waypoints);
  } catch (const std::invalid_argument& e) {
    std::cerr << "fleetctl mission start: --waypoints: " << e.what() << "\n";
    return 2;
  }
  if (!(a.radius_m > 0) || !std::isfinite(a.radius_m)) {
    std::cerr << "fleetctl mission start: --radius-m must be positive\n";
    return 2;
  }
  if (a.deadline_s != 0 && !(a.deadline_s >= 1 && a.deadline_s <= 86400)) {
    std::cerr << "fleetctl mission start: --deadline-s " << a.deadline_s
              << " is not within 1..86400 seconds\n";
    return 2;
  }
  const std::string id = a.id.empty() ? NewMissionId() : a.id;
  const double timeout_s = a.timeout_s > 0 ? a.timeout_s : (a.wait ? 3600.0 : 10.0);
  const auto deadline = Clock::now() + Seconds(timeout_s);

  dds::Participant participant(ParticipantFor(a));
  dds::Writer<erz_fleet_MissionCommand> writer(participant, dds::ForRobot{a.robot});
  dds::Reader<erz_fleet_MissionStatus> statuses(participant, dds::ForRobot{a.robot});
  if (!writer.WaitForReaders(1, Seconds(std::min(timeout_s, 10.0)))) {
    std::cerr << "fleetctl mission start: no edge agent is listening for missions (check the "
                 "DDS configuration and ERZ_DDS_TAG)\n";
    return 1;
  }
  std::vector<erz_fleet_Waypoint> wps;
  for (const mission::MissionWaypoint& w : waypoints) {
    erz_fleet_Waypoint d{};
    d.lat_deg = w.lat_deg;
    d.lon_deg = w.lon_deg;
    d.has_heading = w.heading_rad.has_value();
    d.heading_rad = w.heading_rad.value_or(0.0);
    d.radius_m = a.radius_m;
    wps.push_back(d);
  }
  dds::Owned<erz_fleet_MissionCommand> c;
  dds::Assign(c->robot_id, a.robot);
  dds::Assign(c->mission_id, id);
  c->op = erz_fleet_MISSION_START;
  c->sent_unix_s = NowUnixS();
  dds::Assign(c->waypoints, wps);
  c->deadline_s = a.deadline_s;
  Send(writer, *c);
  // Statuses of an earlier mission with the same id (history) are older than this command; a
  // few seconds of slack for the robot's clock.
  const double not_before = c->sent_unix_s - 5;
  if (!a.json) std::cerr << "mission " << id << " sent to " << a.robot << "\n";

  std::optional<Status> last;
  ProgressPrinter progress(waypoints.size());
  const bool ended = FollowStatuses(
      statuses, a.robot, deadline,
      [&](const Status& s) {
        if (s.mission_id != id || s.t_unix_s < not_before) return false;
        if (a.wait) progress.Saw(s);
        last = s;
        return !a.wait || Terminal(s.state);
      },
      [&] {
        if (a.wait) progress.Tick();
      });
  if (!ended) {
    std::cerr << "fleetctl mission start: " << a.robot << " did not "
              << (last ? "finish" : "acknowledge") << " mission " << id << " within " << timeout_s
              << " s" << (last ? " (last: " + last->Line() + ")" : "") << "\n";
    if (a.json && last) Print(*last, true);
    return 1;
  }
  const bool ended_badly =
      last->state == erz_fleet_MISSION_FAILED || last->state == erz_fleet_MISSION_CANCELED;
  if (a.json) {
    Print(*last, true);
  } else if (a.wait) {
    Print(*last, false);
  } else if (!ended_badly) {
    std::cout << id << std::endl;
  }
  if (ended_badly) {
    std::cerr << "mission " << id << " " << dds::ToString(last->state) << ": " << last->message
              << "\n";
    return 1;
  }
  return 0;  // completed, or (without --wait) queued or underway
}

int Watch(const WatchArgs& a) {
  const double timeout_s = a.timeout_s > 0 ? a.timeout_s : 3600.0;
  const auto deadline = Clock::now() + Seconds(timeout_s);
  dds::Participant participant(ParticipantFor(a));
  dds::Reader<erz_fleet_MissionStatus> statuses(participant, dds::ForRobot{a.robot});
  // A mission that runs has a status at least every 0.5 s; history brings the latest at once.
  const auto first_by = std::min(deadline, Clock::now() + 10s);
  std::optional<Status> last;
  ProgressPrinter progress(0);
  // True for a status of the mission, not older than the last one (history after a newer one).
  const auto take = [&](const Status& s) {
    if (s.mission_id != a.id || (last && s.t_unix_s < last->t_unix_s)) return false;
    progress.Saw(s);
    last = s;
    return true;
  };
  if (!FollowStatuses(statuses, a.robot, first_by, take)) {
    std::cerr << "fleetctl mission watch: no robot" << (a.robot.empty() ? "" : " " + a.robot)
              << " reports mission " << a.id << " (check the id, the DDS configuration and "
              << "ERZ_DDS_TAG)\n";
    return 1;
  }
  const bool ended = Terminal(last->state) ||
                     FollowStatuses(
                         statuses, a.robot, deadline,
                         [&](const Status& s) { return take(s) && Terminal(last->state); },
                         [&] { progress.Tick(); });
  if (!ended) {
    std::cerr << "fleetctl mission watch: mission " << a.id << " did not finish within "
              << timeout_s << " s" << (last ? " (last: " + last->Line() + ")" : "") << "\n";
    if (a.json && last) Print(*last, true);
    return 1;
  }
  Print(*last, a.json);
  return last->state == erz_fleet_MISSION_COMPLETED ? 0 : 1;
}

int Abort(const AbortArgs& a) {
  const double timeout_s = a.timeout_s > 0 ? a.timeout_s : 10.0;
  dds::Participant participant(ParticipantFor(a));
  dds::Writer<erz_fleet_MissionCommand> writer(participant, dds::ForRobot{a.robot});
  dds::Reader<erz_fleet_MissionStatus> statuses(participant, dds::ForRobot{a.robot});
  std::string id = a.id;
  if (id.empty()) {
    const std::optional<Status> latest = LatestStatus(statuses, a.robot, std::min(timeout_s, 5.0));
    if (!latest || Terminal(latest->state)) {
      std::cerr << "fleetctl mission abort: " << a.robot << " runs no mission"
                << (latest ? " (last: " + latest->Line() + ")" : "") << "\n";
      return 1;
    }
    id = latest->mission_id;
  }
  if (!writer.WaitForReaders(1, Seconds(std::min(timeout_s, 10.0)))) {
    std::cerr << "fleetctl mission abort: no edge agent is listening for missions\n";
    return 1;
  }
  dds::Owned<erz_fleet_MissionCommand> c;
  dds::Assign(c->robot_id, a.robot);
  dds::Assign(c->mission_id, id);
  c->op = erz_fleet_MISSION_ABORT;
  c->sent_unix_s = NowUnixS();
  dds::Assign(c->waypoints, std::span<const erz_fleet_Waypoint>{});
  Send(writer, *c);
  std::optional<Status> last;
  const bool ended =
      FollowStatuses(statuses, a.robot, Clock::now() + Seconds(timeout_s), [&](const Status& s) {
        if (s.mission_id != id) return false;
        last = s;
        return Terminal(s.state);
      });
  if (!ended) {
    std::cerr << "fleetctl mission abort: " << a.robot << " did not confirm within " << timeout_s
              << " s\n";
    return 1;
  }
  Print(*last, a.json);
  return last->state == erz_fleet_MISSION_CANCELED ? 0 : 1;
}

int MissionStatus(const CommonArgs& a) {
  dds::Participant participant(ParticipantFor(a));
  dds::Reader<erz_fleet_MissionStatus> statuses(participant, dds::ForRobot{a.robot});
  const std::optional<Status> latest =
      LatestStatus(statuses, a.robot, a.timeout_s > 0 ? a.timeout_s : 3.0);
  if (!latest) {
    std::cerr << "fleetctl mission status: no mission status from " << a.robot << "\n";
    return 1;
  }
  Print(*latest, a.json);
  return 0;
}

bool EstopLatched(const erz_fleet_RobotState& s) {
  for (const std::string& issue : dds::ToStrings(s.issues)) {
    if (issue.find("e-stop latched") != std::string::npos) return true;
  }
  return false;
}

int Estop(const EstopArgs& a) {
  const double timeout_s = a.timeout_s > 0 ? a.timeout_s : 5.0;
  dds::Participant participant(ParticipantFor(a));
  dds::Writer<erz_fleet_MissionCommand> writer(participant, dds::ForRobot{a.robot});
  dds::Reader<erz_fleet_RobotState> states(participant, dds::ForRobot{a.robot});
  if (!writer.WaitForReaders(1, Seconds(timeout_s))) {
    std::cerr << "fleetctl estop: no edge agent is listening (the command was not sent)\n";
    return 1;
  }
  dds::Owned<erz_fleet_MissionCommand> c;
  dds::Assign(c->robot_id, a.robot);
  dds::Assign(c->mission_id, "");
  c->op = a.clear ? erz_fleet_MISSION_ESTOP_CLEAR : erz_fleet_MISSION_ESTOP;
  c->sent_unix_s = NowUnixS();
  dds::Assign(c->waypoints, std::span<const erz_fleet_Waypoint>{});
  Send(writer, *c);
  const auto deadline = Clock::now() + Seconds(timeout_s);
  while (Clock::now() < deadline) {
    for (auto& s : states.Take()) {
      if (dds::View(s->robot_id) != a.robot) continue;
      // RobotState comes at the agent's state rate; the first one after the command that shows
      // the wanted latch confirms it.
      if (EstopLatched(*s) != a.clear && s->t_unix_s >= c->sent_unix_s - 5) {
        if (a.json) {
          std::cout << Json{{"robot_id", a.robot}, {"estop", !a.clear}}.dump() << std::endl;
        } else {
          std::cout << "e-stop " << (a.clear ? "released on " : "latched on ") << a.robot
                    << std::endl;
        }
        return 0;
      }
    }
    states.WaitForData(100ms);
  }
  std::cerr << "fleetctl estop: sent, but " << a.robot << " did not confirm within " << timeout_s
            << " s\n";
  return 1;
}

void AddCommon(CLI::App* cmd, CommonArgs& a, const char* timeout_help) {
  cmd->add_option("--robot", a.robot, "robot id (the DDS key), e.g. rover-0")->required();
  cmd->add_option("--dds-config", a.dds_config,
                  "Cyclone DDS XML file (discovery Tag from ERZ_DDS_TAG); default: CYCLONEDDS_URI");
  cmd->add_option("--timeout-s", a.timeout_s, timeout_help)->check(CLI::Range(0.0, 1e7));
  cmd->add_flag("--json", a.json, "print JSON");
}

}  // namespace

Runner AddMissionCommands(CLI::App& app) {
  auto start = std::make_shared<StartArgs>();
  auto abort = std::make_shared<AbortArgs>();
  auto status = std::make_shared<CommonArgs>();
  auto estop = std::make_shared<EstopArgs>();
  auto watch = std::make_shared<WatchArgs>();

  CLI::App* m = app.add_subcommand("mission", "GPS waypoint missions on a robot (over DDS)");
  m->require_subcommand(1);
  CLI::App* s = m->add_subcommand("start", "send a mission; prints its id");
  AddCommon(s, *start, "give up after this long (default: 10 s, with --wait 3600 s)");
  s->add_option("--waypoints", start->waypoints,
                "\"lat,lon[,heading_deg];lat,lon;...\" (heading: compass degrees)")
      ->required();
  s->add_option("--radius-m", start->radius_m, "a waypoint is reached within this distance")
      ->capture_default_str();
  s->add_option("--id", start->id, "mission id (default: m-<unix ms>-<random>)");
  s->add_option("--deadline-s", start->deadline_s,
                "the mission fails (and the rover stops) this long after its start (default: the "
                "agent's, 3x the route at its speed cap, at least 60 s)");
  s->add_flag("--wait", start->wait,
              "follow the mission until it ends, progress on stderr at least every 5 s; exit 0 "
              "only when it completed");
  CLI::App* w = m->add_subcommand("watch", "follow a running mission until it ends");
  w->add_option("id", watch->id, "the mission id")->required();
  w->add_option("--robot", watch->robot, "the robot that runs it (default: any)");
  w->add_option("--dds-config", watch->dds_config,
                "Cyclone DDS XML file (discovery Tag from ERZ_DDS_TAG); default: CYCLONEDDS_URI");
  w->add_option("--timeout-s", watch->timeout_s, "give up after this long (default 3600 s)")
      ->check(CLI::Range(0.0, 1e7));
  w->add_flag("--json", watch->json, "print the final status as JSON");
  CLI::App* ab = m->add_subcommand("abort", "cancel a robot's mission");
  AddCommon(ab, *abort, "wait this long for the robot (default 10 s)");
  ab->add_option("--id", abort->id, "the mission (default: the robot's current one)");
  CLI::App* st = m->add_subcommand("status", "the robot's latest mission status");
  AddCommon(st, *status, "wait this long for the robot's status (default 3 s)");
  CLI::App* e = app.add_subcommand("estop", "operator e-stop: the robot stops and stays stopped");
  AddCommon(e, *estop, "wait this long for the robot to confirm (default 5 s)");
  e->add_flag("--clear", estop->clear, "release the e-stop");

  return [=](const DataLocation&) -> std::optional<int> {
    if (*s) return Start(*start);
    if (*w) return Watch(*watch);
    if (*ab) return Abort(*abort);
    if (*st) return MissionStatus(*status);
    if (*e) return Estop(*estop);
    return std::nullopt;
  };
}

}  // namespace erz::fleetctl
