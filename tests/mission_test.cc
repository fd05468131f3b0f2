// Integration tests of missions with real processes on loopback: build/bin/erz-sim (one rover,
// random port base), build/bin/edge-agent beside it (and build/bin/registry for model sync),
// each test on its own DDS discovery Tag and temp dir. The test plays the operator through
// fleetctl or its own DDS participant and judges the rover by the simulator's truth API
// (/sim/truth: the pose and the last command the rover received; /sim/fault: injected faults),
// which no part of the pipeline reads.
//   - a route from `erz-sim route`, driven to its end with the GPS fallback through
//     `fleetctl mission start --wait --json`: completed, and the rover stopped near the end;
//     progress lines on stderr at least every 5 s, with the robot's speed cap in m/s;
//   - a mission's own deadline (--deadline-s 3 on a long route): failed "deadline passed",
//     stopped;
//   - safety holds (camera stall, GPS off, SDK errors): 0/0 reached the rover within the
//     threshold plus 1 s of the fault, and the mission drove on once it cleared;
//   - e-stop and abort: 0/0 within 1 s, canceled, the e-stop latched until cleared;
//   - a geofence that excludes the path: failed, stopped;
//   - models (libtorch builds with the registry binary): a swap only between missions, a poisoned
//     model refused with the previous one kept.
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <optional>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "child_process.h"
#include "common/dds.h"
#include "common/geodesy.h"
#include "common/http.h"
#include "it_env.h"
#include "sim_rover.h"
#include "test_ports.h"

namespace erz::it::mission_test {
namespace {

using namespace std::chrono_literals;
namespace dds = erz::dds;
namespace fs = std::filesystem;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;
using erz::testing::kBin;
using erz::testing::kLoopback;
using erz::testing::RunShell;
using erz::testing::ShellQuote;
using erz::testing::UniqueTag;
using erz::testing::UnixNow;

constexpr int kSeed = 4;  // a world whose rover 0 starts on a path, facing along it

using erz::testing::Moving;
using erz::testing::Stopped;

struct Status {
  std::string mission_id;
  erz_fleet_MissionState state;
  std::string message, policy;
  double t_unix_s;
};

class MissionIt : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / tag_;
    fs::create_directories(dir_);
    participant_.emplace(dds::ParticipantOptions{0, dds::CycloneUri(kLoopback, tag_)});
    commands_.emplace(*participant_, dds::ForRobot{"rover-0"});
    statuses_.emplace(*participant_);
    states_.emplace(*participant_);
  }
  void TearDown() override {
    if (agent_) {
      EXPECT_EQ(agent_->Terminate(5s), 0) << agent_->Log();
    }
    agent_.reset();
    registry_.reset();
    sim_.reset();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  ChildOptions Options(const std::string& log) const {
    return erz::testing::TaggedChild(tag_, dir_ / log);
  }

  void StartSim() {
    sim_.emplace(std::vector<std::string>{kBin + "/erz-sim", "--rovers", "1", "--http-port-base",
                                          "0", "--seed", std::to_string(kSeed),
                                          "--front-size", "320x180", "--log-level", "warn"},
                 Options("sim.log"));
    std::string out;
    ASSERT_TRUE(sim_->WaitForLine("erz-sim ready", 30s, &out)) << out << sim_->Log();
    ports_ = erz::testing::ParseSimPorts(out);
    sim_api_.reset();
  }

  void StartAgent(std::vector<std::string> extra) {
    std::vector<std::string> argv = {kBin + "/edge-agent",
                                     "--robot-id",
                                     "rover-0",
                                     "--sdk-url",
                                     ports_.RoverUrl(0),
                                     "--spool",
                                     (dir_ / "spool").string(),
                                     "--dds-config",
                                     kLoopback.string(),
                                     "--log-level",
                                     "info"};
    argv.insert(argv.end(), extra.begin(), extra.end());
    agent_.emplace(argv, Options("agent.log"));
    std::string out;
    ASSERT_TRUE(agent_->WaitForLine("edge-agent ready", 30s, &out)) << out << agent_->Log();
    ASSERT_TRUE(commands_->WaitForReaders(1, 10s)) << "the agent's mission reader";
  }

  erz::http::Client& SimApi() {
    if (!sim_api_) sim_api_.emplace(ports_.SimUrl());
    return *sim_api_;
  }
  Json Truth() { return SimApi().Get("/sim/truth?rover=0").JsonBody(); }
  void Fault(const Json& body) {
    const auto r = SimApi().Post("/sim/fault?rover=0", body);
    ASSERT_EQ(r.status, 200) << r.body;
  }

  // Waits until the rover's last received command satisfies `pred` and was received after
  // simulated time `after_t_s`; returns it.
  std::optional<Json> WaitCommand(const std::function<bool(const Json&)>& pred, double after_t_s,
                                  std::chrono::milliseconds timeout) {
    return erz::testing::WaitRoverCommand(SimApi(), pred, after_t_s, timeout);
  }
  // True when the rover has not received a moving command for `for_s` (polled).
  bool StaysStopped(double for_s) {
    const auto end = Clock::now() + std::chrono::duration<double>(for_s);
    while (Clock::now() < end) {
      if (Moving(Truth()["last_command"])) return false;
      std::this_thread::sleep_for(50ms);
    }
    return true;
  }

  // `erz-sim route` for rover 0 of the test world, as fleetctl's --waypoints text.
  std::string Route(double length_m, int waypoints, Json* route = nullptr) {
    const auto r =
        RunShell(kBin + "/erz-sim route --seed " + std::to_string(kSeed) + " --rover 0 --length " +
                 std::to_string(length_m) + " --waypoints " + std::to_string(waypoints));
    EXPECT_EQ(r.rc, 0);
    const Json j = Json::parse(r.out);
    if (route) *route = j;
    std::string text;
    char buf[64];
    for (const Json& w : j["waypoints"]) {
      std::snprintf(buf, sizeof buf, "%s%.9f,%.9f", text.empty() ? "" : ";", w["lat"].get<double>(),
                    w["lon"].get<double>());
      text += buf;
    }
    return text;
  }

  void Command(const std::string& id, erz_fleet_MissionOp op, const std::string& waypoints = "") {
    dds::Owned<erz_fleet_MissionCommand> c;
    dds::Assign(c->robot_id, "rover-0");
    dds::Assign(c->mission_id, id);
    c->op = op;
    c->sent_unix_s = UnixNow();
    std::vector<erz_fleet_Waypoint> wps;
    std::size_t start = 0;
    while (!waypoints.empty() && start < waypoints.size()) {
      const std::size_t end = std::min(waypoints.find(';', start), waypoints.size());
      const std::string one = waypoints.substr(start, end - start);
      erz_fleet_Waypoint w{};
      w.lat_deg = std::stod(one.substr(0, one.find(',')));
      w.lon_deg = std::stod(one.substr(one.find(',') + 1));
      w.radius_m = 1;
      wps.push_back(w);
      start = end + 1;
    }
    dds::Assign(c->waypoints, wps);
    commands_->Write(*c);
  }

  std::optional<Status> WaitStatus(const std::string& id,
                                   const std::function<bool(const Status&)>& pred,
                                   std::chrono::milliseconds timeout) {
    const auto deadline = Clock::now() + timeout;
    while (true) {
      for (auto& s : statuses_->Take()) {
        Status st{std::string(dds::View(s->mission_id)), s->state,
                  std::string(dds::View(s->message)), std::string(dds::View(s->policy)),
                  s->t_unix_s};
        if (st.mission_id == id && pred(st)) return st;
      }
      if (Clock::now() >= deadline) return std::nullopt;
      statuses_->WaitForData(50ms);
    }
  }
  std::optional<Status> WaitState(const std::string& id, erz_fleet_MissionState state,
                                  std::chrono::milliseconds timeout) {
    return WaitStatus(
        id, [&](const Status& s) { return s.state == state; }, timeout);
  }
  bool WaitRobotState(const std::function<bool(const erz_fleet_RobotState&)>& pred,
                      std::chrono::milliseconds timeout) {
    const auto deadline = Clock::now() + timeout;
    while (Clock::now() < deadline) {
      for (auto& s : states_->Take()) {
        if (dds::View(s->robot_id) == "rover-0" && pred(*s)) return true;
      }
      states_->WaitForData(50ms);
    }
    return false;
  }

  // Starts a long mission and waits until the rover drives.
  void StartDriving(const std::string& id) {
    const double t_s = Truth()["t_s"];
    Command(id, erz_fleet_MISSION_START, Route(60, 2));
    ASSERT_TRUE(WaitState(id, erz_fleet_MISSION_UNDERWAY, 10s)) << agent_->Log();
    ASSERT_TRUE(WaitCommand(Moving, t_s, 5s)) << "the mission never drove\n" << agent_->Log();
  }

  std::string fleetctl(const std::string& args) {
    return "ERZ_DDS_TAG=" + tag_ + " " + kBin + "/fleetctl " + args + " --dds-config " +
           ShellQuote(kLoopback);
  }

  std::string tag_ = UniqueTag("mission-it");
  erz::testing::SimPorts ports_;
  fs::path dir_;
  std::optional<ChildProcess> sim_, registry_, agent_;  // destroyed agent first
  std::optional<erz::http::Client> sim_api_;
  std::optional<dds::Participant> participant_;
  std::optional<dds::Writer<erz_fleet_MissionCommand>> commands_;
  std::optional<dds::Reader<erz_fleet_MissionStatus>> statuses_;
  std::optional<dds::Reader<erz_fleet_RobotState>> states_;
};

TEST_F(MissionIt, DrivesARouteToItsEndThroughFleetctlAndStops) {
  StartSim();
  StartAgent({"--max-command", "1.0", "--subgoal-switch-m", "3"});
  Json route;
  const std::string waypoints = Route(10, 2, &route);
  const Json start = Truth();
  // fleetctl's stderr, each line stamped with the time bash read it (pipefail: fleetctl's exit
  // status is the pipeline's).
  const fs::path progress_log = dir_ / "progress.log";
  const std::string cmd =
      "set -o pipefail; { " +
      fleetctl("mission start --robot rover-0 --waypoints '" + waypoints +
               "' --wait --json --timeout-s 60 --id it-route") +
      " 2>&1 1>&3 3>&- | while IFS= read -r l; do echo \"$EPOCHREALTIME $l\"; done > " +
      ShellQuote(progress_log) + "; } 3>&1";
  const double wall0 = UnixNow();
  const auto r = RunShell("bash -c " + ShellQuote(cmd), dir_ / "fleetctl.log");
  const double wall1 = UnixNow();
  const std::string progress = erz::testing::ReadFileText(progress_log);
  ASSERT_EQ(r.rc, 0) << r.out << progress << erz::testing::ReadFileText(dir_ / "fleetctl.log")
                     << agent_->Log();
  const Json status = Json::parse(r.out);
  EXPECT_EQ(status["state"], "completed");
  // The speed cap in m/s: --max-command 1.0 x the ERZ's 0.8 m/s at full scale.
  EXPECT_DOUBLE_EQ(status["speed_cap_mps"].get<double>(), 0.8);
  EXPECT_GE(status["deadline_s"].get<double>(), 60) << "the default, at least 60 s";
  EXPECT_GT(status["elapsed_s"].get<double>(), 0);
  EXPECT_LT(status["elapsed_s"].get<double>(), wall1 - wall0);
  // Progress on stderr: a line at least every 5 s from the first to the end, each with the
  // waypoint i/n and the cap.
  std::vector<double> line_t;
  std::istringstream lines(progress);
  for (std::string line; std::getline(lines, line);) {
    if (line.find(" mission it-route ") == std::string::npos) continue;
    line_t.push_back(std::stod(line.substr(0, line.find(' '))));
    EXPECT_NE(line.find("/2,"), std::string::npos) << line;
    EXPECT_NE(line.find("cap 0.80 m/s"), std::string::npos) << line;
  }
  ASSERT_GE(line_t.size(), 2u) << progress;
  EXPECT_LT(line_t.front() - wall0, 5.5) << progress;
  for (std::size_t i = 1; i < line_t.size(); ++i) {
    EXPECT_LT(line_t[i] - line_t[i - 1], 5.5) << progress;
  }
  std::cout << "progress: " << line_t.size() << " lines in " << wall1 - wall0 << " s\n";
  EXPECT_EQ(status["mission_id"], "it-route");
  EXPECT_EQ(status["robot_id"], "rover-0");
  EXPECT_EQ(status["waypoint_index"], 1);
  EXPECT_DOUBLE_EQ(status["progress"].get<double>(), 1.0);
  EXPECT_EQ(status["policy"], "gps-fallback");

  // The stop reached the rover, and it came to rest near the route's end (the GPS it steers by
  // has a bias of a few metres).
  const Json c = Truth()["last_command"];
  ASSERT_TRUE(Stopped(c)) << c;
  Json end;
  for (int i = 0; i < 40; ++i) {
    end = Truth();
    if (end["v_mps"].get<double>() == 0) break;
    std::this_thread::sleep_for(100ms);
  }
  EXPECT_EQ(end["v_mps"].get<double>(), 0) << "still moving 4 s after completing";
  const auto& last = route["waypoints"].back();
  const double to_end_m =
      erz::geo::GeodesicDistanceM({end["lat"].get<double>(), end["lon"].get<double>(), 0},
                                  {last["lat"].get<double>(), last["lon"].get<double>(), 0});
  const double moved_m = std::hypot(end["x_m"].get<double>() - start["x_m"].get<double>(),
                                    end["y_m"].get<double>() - start["y_m"].get<double>());
  EXPECT_GT(moved_m, 5.0);
  EXPECT_LT(to_end_m, 8.0) << "stopped " << to_end_m << " m from the last waypoint";

  // fleetctl reads the same final status back.
  const auto st = RunShell(fleetctl("mission status --robot rover-0 --json"));
  ASSERT_EQ(st.rc, 0) << st.out;
  const Json again = Json::parse(st.out);
  EXPECT_EQ(again["mission_id"], "it-route");
  EXPECT_EQ(again["state"], "completed");
}

TEST_F(MissionIt, SafetyHoldsStopTheRoverWithinTheirThresholdAndTheMissionGoesOn) {
  StartSim();
  StartAgent({"--max-command", "0.6", "--gps-stale-s", "2", "--camera-stale-s", "1", "--max-hold-s",
              "30"});
  StartDriving("it-holds");
  struct Case {
    const char* fault;
    double threshold_s;   // the agent's threshold for the condition
    const char* message;  // what the hold says
  };
  for (const Case& k : {Case{"camera_stall", 1.0, "camera"}, Case{"gps_off", 0.0, "no GPS fix"},
                        Case{"sdk_error", 0.0, "SDK error"}}) {
    SCOPED_TRACE(k.fault);
    ASSERT_TRUE(WaitCommand(Moving, Truth()["t_s"].get<double>(), 5s)) << "not driving";
    const double t0 = Truth()["t_s"];
    Fault({{k.fault, true}});
    const auto stop = WaitCommand(Stopped, t0, 5s);
    ASSERT_TRUE(stop.has_value()) << agent_->Log();
    const double dt = (*stop)["t_s"].get<double>() - t0;
    std::cout << k.fault << ": 0/0 at the rover " << dt << " s after the fault\n";
    EXPECT_LT(dt, k.threshold_s + 1.0);
    const auto held = WaitStatus(
        "it-holds", [&](const Status& s) { return s.message.find(k.message) != std::string::npos; },
        3s);
    ASSERT_TRUE(held.has_value()) << "no hold status naming '" << k.message << "'";
    EXPECT_EQ(held->state, erz_fleet_MISSION_UNDERWAY);
    EXPECT_TRUE(StaysStopped(0.5)) << "drove during the hold";
    const double t1 = Truth()["t_s"];
    Fault({{k.fault, false}});
    EXPECT_TRUE(WaitCommand(Moving, t1, 5s)) << "the mission did not go on after the hold";
  }
}

TEST_F(MissionIt, EStopAndAbortStopTheRoverAtOnce) {
  StartSim();
  StartAgent({"--max-command", "0.6"});
  StartDriving("it-estop");
  double t0 = Truth()["t_s"];
  Command("", erz_fleet_MISSION_ESTOP);
  auto stop = WaitCommand(Stopped, t0, 3s);
  ASSERT_TRUE(stop.has_value());
  std::cout << "e-stop: 0/0 at the rover " << (*stop)["t_s"].get<double>() - t0 << " s after\n";
  EXPECT_LT((*stop)["t_s"].get<double>() - t0, 1.0);
  const auto canceled = WaitState("it-estop", erz_fleet_MISSION_CANCELED, 3s);
  ASSERT_TRUE(canceled.has_value());
  EXPECT_EQ(canceled->message, "e-stop");
  EXPECT_TRUE(StaysStopped(1.0));
  // Latched: a mission is refused; fleetctl clears it.
  Command("it-refused", erz_fleet_MISSION_START, Route(60, 2));
  const auto refused = WaitState("it-refused", erz_fleet_MISSION_FAILED, 3s);
  ASSERT_TRUE(refused.has_value());
  EXPECT_NE(refused->message.find("e-stop"), std::string::npos);
  const auto clear = RunShell(fleetctl("estop --robot rover-0 --clear"));
  ASSERT_EQ(clear.rc, 0) << clear.out;

  // Abort through fleetctl (the robot's current mission).
  StartDriving("it-abort");
  t0 = Truth()["t_s"];
  const auto abort = RunShell(fleetctl("mission abort --robot rover-0 --json"));
  ASSERT_EQ(abort.rc, 0) << abort.out << agent_->Log();
  EXPECT_EQ(Json::parse(abort.out)["state"], "canceled");
  stop = WaitCommand(Stopped, t0, 3s);
  ASSERT_TRUE(stop.has_value());
  // fleetctl discovers, sends, then waits for the confirmation: the stop came with the command.
  EXPECT_TRUE(StaysStopped(0.5));

  // fleetctl's e-stop, confirmed by the robot.
  const auto latch = RunShell(fleetctl("estop --robot rover-0 --json"));
  ASSERT_EQ(latch.rc, 0) << latch.out;
  EXPECT_EQ(Json::parse(latch.out)["estop"], true);
}

// Every mission has a deadline; --deadline-s gives it its own: reached, the robot fails the
// mission and stops, whatever the route still needs.
TEST_F(MissionIt, AMissionsOwnDeadlineFailsItAndStopsTheRover) {
  StartSim();
  StartAgent({});
  const std::string waypoints = Route(60, 2);
  const double t0 = Truth()["t_s"];
  const auto r = RunShell(fleetctl("mission start --robot rover-0 --waypoints '" + waypoints +
                                   "' --deadline-s 3 --wait --json --timeout-s 20 --id it-late"),
                          dir_ / "fleetctl.log");
  const std::string log = erz::testing::ReadFileText(dir_ / "fleetctl.log");
  ASSERT_EQ(r.rc, 1) << r.out << log << agent_->Log();
  const Json status = Json::parse(r.out);
  EXPECT_EQ(status["state"], "failed");
  EXPECT_EQ(status["message"], "deadline passed: 3.0 s (the mission's own)");
  EXPECT_DOUBLE_EQ(status["deadline_s"].get<double>(), 3);
  EXPECT_NEAR(status["elapsed_s"].get<double>(), 3, 0.25);
  EXPECT_DOUBLE_EQ(status["speed_cap_mps"].get<double>(), 0.24) << "0.3 x 0.8 m/s";
  EXPECT_LT(status["progress"].get<double>(), 0.5);
  EXPECT_NE(log.find("underway"), std::string::npos) << "it drove first\n" << log;
  // The 0/0 went out with the failed status: the rover's last command is a stop, and stays.
  const auto stop = WaitCommand(Stopped, t0, 2s);
  ASSERT_TRUE(stop.has_value()) << agent_->Log();
  EXPECT_TRUE(StaysStopped(1.0));
}

TEST_F(MissionIt, AGeofenceThatExcludesThePathFailsTheMissionAndStops) {
  StartSim();
  // A box around the start whose north edge is 4 m ahead: the 60 m route (north) leaves it.
  // The other edges are far, so that the GPS (biased by a few metres) starts well inside.
  const Json t = Truth();
  const erz::geo::LocalFrame frame({t["lat"].get<double>(), t["lon"].get<double>(), 0});
  std::string fence;
  for (const auto& [e, n] : {std::pair{-20.0, -20.0}, {20.0, -20.0}, {20.0, 4.0}, {-20.0, 4.0}}) {
    const erz::geo::LatLon ll = frame.ToLatLon({e, n, 0});
    char buf[64];
    std::snprintf(buf, sizeof buf, "%s%.9f,%.9f", fence.empty() ? "" : ";", ll.lat_deg, ll.lon_deg);
    fence += buf;
  }
  StartAgent({"--max-command", "1.0", "--geofence", fence});
  StartDriving("it-fence");
  const auto failed = WaitState("it-fence", erz_fleet_MISSION_FAILED, 40s);
  ASSERT_TRUE(failed.has_value()) << agent_->Log();
  EXPECT_EQ(failed->message, "geofence breach");
  // The stop goes out on the tick that saw the breach: the rover has it within 1 s of the
  // status (both clocks are this machine's wall clock; the simulator runs in real time).
  const Json rovers = SimApi().Get("/sim/rovers").JsonBody();
  const double sim_minus_wall = rovers["unix_s"].get<double>() - UnixNow();
  const auto stop = WaitCommand(Stopped, 0, 2s);
  ASSERT_TRUE(stop.has_value());
  const double dt = (*stop)["unix_s"].get<double>() - sim_minus_wall - failed->t_unix_s;
  std::cout << "geofence: 0/0 at the rover " << dt << " s after the failed status\n";
  EXPECT_LT(dt, 1.0);
  EXPECT_TRUE(StaysStopped(1.0));
}

TEST_F(MissionIt, ModelsSwapOnlyBetweenMissionsAndAPoisonedOneIsRefused) {
  ASSERT_TRUE(fs::exists(kBin + "/registry")) << "build/bin/registry is not built";
  const fs::path models = dir_ / "data";
  auto init = [&](const std::string& flags) -> std::string {
    const auto r = RunShell(kBin + "/fleetctl --data " + ShellQuote(models) +
                            " models init logonav --json " + flags);
    if (r.rc != 0) return "";
    return Json::parse(r.out)["model"].get<std::string>();
  };
  const std::string a = init("--seed 1");
#ifdef ERZ_FLEETCTL_HAS_TORCH
  ASSERT_FALSE(a.empty()) << "fleetctl models init logonav failed";
#else
  // A build without libtorch has no LogoNav to init (fleetctl says so): nothing to test here.
  if (a.empty()) GTEST_SKIP() << "this build has no libtorch (fleetctl models init)";
#endif
  const std::string b = init("--seed 2"), poisoned = init("--seed 3 --nan");
  ASSERT_FALSE(b.empty());
  ASSERT_FALSE(poisoned.empty());

  std::ofstream(dir_ / "token") << "mission-it-token\n";
  registry_.emplace(
      std::vector<std::string>{kBin + "/registry", "--data", (dir_ / "registry").string(), "--port",
                               "0", "--token-file", (dir_ / "token").string(), "--dds-config",
                               kLoopback.string()},
      Options("registry.log"));
  std::string out;
  ASSERT_TRUE(registry_->WaitForLine("registry ready on port", 30s, &out)) << out;
  const std::string port =
      out.substr(out.find("port ") + 5, out.find('\n', out.find("port ")) - out.find("port ") - 5);
  const std::string url = "http://127.0.0.1:" + port;
  auto registry = [&](const std::string& args) {
    const auto r =
        RunShell(kBin + "/fleetctl --data " + ShellQuote(models) + " registry " + args +
                     " --registry " + url + " --token-file " + ShellQuote(dir_ / "token"),
                 dir_ / "fleetctl.log");
    EXPECT_EQ(r.rc, 0) << args << ": " << r.out
                       << erz::testing::ReadFileText(dir_ / "fleetctl.log");
  };
  for (const std::string& v : {a, b, poisoned}) registry("push " + v);
  registry("alias set stable " + a + " --percent 100");

  StartSim();
  StartAgent({"--max-command", "0.4", "--registry", url, "--registry-key",
              (dir_ / "registry" / "keys" / "registry-ed25519.pub.pem").string(),
              "--sync-interval-s", "1"});
  auto version_is = [&](const std::string& v) {
    return WaitRobotState(
        [&](const erz_fleet_RobotState& s) { return dds::View(s.model_version) == v; }, 15s);
  };
  ASSERT_TRUE(version_is(a)) << agent_->Log();

  Command("it-model", erz_fleet_MISSION_START, Route(60, 2));
  const auto underway = WaitState("it-model", erz_fleet_MISSION_UNDERWAY, 10s);
  ASSERT_TRUE(underway.has_value()) << agent_->Log();
  EXPECT_EQ(underway->policy, "logonav " + a);
  registry("alias set stable " + b + " --percent 100");
  // Polled every second and announced over DDS: b is fetched and prepared meanwhile, but the
  // running mission keeps a.
  const auto deadline = Clock::now() + 3s;
  while (Clock::now() < deadline) {
    EXPECT_FALSE(WaitRobotState(
        [&](const erz_fleet_RobotState& s) { return dds::View(s.model_version) != a; }, 100ms))
        << "the model changed during the mission";
  }
  Command("it-model", erz_fleet_MISSION_ABORT);
  ASSERT_TRUE(WaitState("it-model", erz_fleet_MISSION_CANCELED, 5s));
  ASSERT_TRUE(version_is(b)) << "b did not take over between missions\n" << agent_->Log();

  // The poisoned one fails its smoke test: b stays, and the robot says why.
  registry("alias set stable " + poisoned + " --percent 100");
  EXPECT_TRUE(WaitRobotState(
      [&](const erz_fleet_RobotState& s) {
        for (const std::string& i : dds::ToStrings(s.issues)) {
          if (i.find(poisoned) != std::string::npos && i.find("marked bad") != std::string::npos) {
            return dds::View(s.model_version) == b;
          }
        }
        return false;
      },
      15s))
      << agent_->Log();
  const Json active = Json::parse(erz::testing::ReadFileText(dir_ / "models" / "active.json"));
  EXPECT_EQ(active["active"], b);
  EXPECT_EQ(active["previous"], a);
  EXPECT_EQ(active["bad"], Json::array({poisoned}));
}

}  // namespace
}  // namespace erz::it::mission_test
