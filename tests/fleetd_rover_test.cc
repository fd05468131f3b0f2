// fleetd with a simulated rover, as operators and gamers use it: erz-sim (one rover, random port
// base), an edge agent beside it, ingest and fleetd on one temp data dir, all on loopback DDS
// with this test's own discovery Tag. The simulator's truth API (/sim/truth, which nothing in
// the fleet reads) judges the rover.
//   - an operator dispatches a mission over the API and sees it complete, with its history and
//     the audit entry;
//   - the e-stop stops a driving rover at once, cancels its mission and holds until cleared;
//   - a gamer drives over the WebSocket and the rover moves; a second gamer is refused with the
//     queue position; the driver starts a checkpoint game and gets the SDK's checkpoints;
//     closing the socket stops the rover within 0.6 s and ends the game; the session becomes
//     an episode in the Store.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <optional>
#include <set>
#include <string>
#include <thread>

#include "child_process.h"
#include "common/http.h"
#include "it_env.h"
#include "sim_rover.h"
#include "test_ports.h"

namespace erz::it::fleetd_rover_test {
namespace {

using namespace std::chrono_literals;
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

constexpr int kSeed = 4;  // a world whose rover 0 starts on a path, facing along it
constexpr const char* kPassword = "a long enough password";

using erz::testing::Moving;
using erz::testing::Stopped;
bool Final(const Json& mission) {
  const std::string s = mission.value("state", "");
  return s == "completed" || s == "failed" || s == "canceled";
}

class FleetdRoverIt : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / tag_;
    fs::create_directories(dir_);
    std::ofstream(dir_ / "pw") << kPassword << "\n";
    for (const auto& [name, role] : {std::pair{"olga", "operator"}, std::pair{"gus", "gamer"},
                                     std::pair{"ida", "gamer"}, std::pair{"ann", "admin"}}) {
      const auto r = RunShell(ShellQuote(kBin + "/fleetctl") + " --data " +
                              ShellQuote(dir_ / "data") + " users add " + name + " --role " +
                              role + " --password-file " + ShellQuote(dir_ / "pw"));
      ASSERT_EQ(r.rc, 0) << name;
    }
    ingest_.Start({kBin + "/ingest", "--data", (dir_ / "data").string(), "--dds-config",
                   kLoopback.string(), "--log-level", "warn"},
                  Options("ingest.log"));
    sim_.Start({kBin + "/erz-sim", "--rovers", "1", "--http-port-base", "0", "--seed",
                std::to_string(kSeed), "--front-size", "320x180", "--log-level", "warn"},
               Options("sim.log"));
    std::string out;
    ASSERT_TRUE(sim_.WaitForLine("erz-sim ready", 30s, &out)) << out;
    ports_ = erz::testing::ParseSimPorts(out);
    agent_.Start({kBin + "/edge-agent", "--robot-id", "rover-0", "--sdk-url", ports_.RoverUrl(0),
                  "--spool", (dir_ / "spool").string(), "--dds-config", kLoopback.string(),
                  "--max-command", "1.0", "--subgoal-switch-m", "3", "--log-level", "info"},
                 Options("agent.log"));
    ASSERT_TRUE(agent_.WaitForLine("edge-agent ready", 30s, &out)) << out << Logs();
    fleetd_.Start({kBin + "/fleetd", "--data", (dir_ / "data").string(), "--port", "0",
                   "--dds-config", kLoopback.string(), "--sim", ports_.SimUrl(),
                   "--log-level", "info"},
                  Options("fleetd.log"));
    ASSERT_TRUE(fleetd_.WaitForLine("fleetd ready on port ", 30s, &out)) << out << Logs();
    port_ = std::stoi(out.substr(out.find("fleetd ready on port ") + 21));
    api_.emplace("http://127.0.0.1:" + std::to_string(port_));
    sim_api_.emplace(ports_.SimUrl());
    // fleetd hears the rover (RobotState at 1 Hz or more) before anyone may use it.
    ASSERT_TRUE(WaitFor([&] { return Robot(Login("olga"))["online"] == true; }, 15s))
        << "fleetd never heard rover-0\n"
        << Logs();
  }
  void TearDown() override {
    EXPECT_EQ(fleetd_.Terminate(10s), 0) << Logs();
    EXPECT_EQ(agent_.Terminate(10s), 0) << Logs();
    sim_.Terminate(10s);
    ingest_.Terminate(10s);
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  ChildOptions Options(const std::string& log) const {
    return erz::testing::TaggedChild(tag_, dir_ / log);
  }
  std::string Logs() const {
    std::string s;
    for (const char* f : {"fleetd.log", "agent.log", "sim.log", "ingest.log"}) {
      s += std::string("--- ") + f + "\n" + erz::testing::ReadFileText(dir_ / f);
    }
    return s;
  }

  static bool WaitFor(const std::function<bool()>& done, std::chrono::milliseconds timeout) {
    const auto deadline = Clock::now() + timeout;
    while (Clock::now() < deadline) {
      if (done()) return true;
      std::this_thread::sleep_for(50ms);
    }
    return done();
  }

  std::string Login(const std::string& user) {
    const auto r = api_->Post("/api/v1/login", {{"username", user}, {"password", kPassword}});
    EXPECT_EQ(r.status, 200) << r.body;
    return r.status == 200 ? Json::parse(r.body)["token"].get<std::string>() : "";
  }
  static std::map<std::string, std::string> Bearer(const std::string& token) {
    return {{"Authorization", "Bearer " + token}};
  }
  Json Get(const std::string& target, const std::string& token) {
    const auto r = api_->Get(target, Bearer(token));
    EXPECT_EQ(r.status, 200) << target << ": " << r.body;
    return r.status == 200 ? Json::parse(r.body) : Json();
  }
  Json Robot(const std::string& token) { return Get("/api/v1/robots/rover-0", token); }

  Json Truth() { return sim_api_->Get("/sim/truth?rover=0").JsonBody(); }
  // The rover's last received command once it satisfies `pred` after simulated time `after_t_s`.
  std::optional<Json> WaitCommand(const std::function<bool(const Json&)>& pred, double after_t_s,
                                  std::chrono::milliseconds timeout) {
    return erz::testing::WaitRoverCommand(*sim_api_, pred, after_t_s, timeout);
  }

  // A route of rover 0 in the test world from `erz-sim route`, as the API's waypoints.
  Json Route(double length_m, int waypoints) {
    const auto r = RunShell(kBin + "/erz-sim route --seed " + std::to_string(kSeed) +
                            " --rover 0 --length " + std::to_string(length_m) + " --waypoints " +
                            std::to_string(waypoints));
    EXPECT_EQ(r.rc, 0) << r.out;
    Json out = Json::array();
    const Json route = Json::parse(r.out);
    EXPECT_EQ(route["waypoints"].size(), static_cast<std::size_t>(waypoints)) << r.out;
    for (const Json& w : route["waypoints"]) {
      out.push_back({{"lat", w["lat"]}, {"lon", w["lon"]}, {"radius_m", 1.0}});
    }
    return out;
  }

  Json Mission(const std::string& id, const std::string& token) {
    return Get("/api/v1/missions/" + id, token);
  }

  std::string tag_ = UniqueTag("fleetd-rover");
  fs::path dir_;
  erz::testing::SimPorts ports_;
  ChildProcess ingest_, sim_, agent_, fleetd_;  // stopped in reverse order on failure
  int port_ = 0;
  std::optional<http::Client> api_, sim_api_;
};

TEST_F(FleetdRoverIt, AnOperatorDispatchesAMissionAndSeesItComplete) {
  const std::string olga = Login("olga"), gus = Login("gus");
  // The dashboard's map: the simulator's image, geo-referenced, behind a viewer's token.
  const auto map = api_->Get("/api/v1/map", Bearer(gus));
  ASSERT_EQ(map.status, 200) << map.body;
  const Json image = Json::parse(map.body)["image"];
  ASSERT_TRUE(image.is_object()) << map.body;
  EXPECT_GT(image["north_west"]["lat_deg"].get<double>(), image["south_east"]["lat_deg"].get<double>());
  EXPECT_LT(image["north_west"]["lon_deg"].get<double>(), image["south_east"]["lon_deg"].get<double>());
  const auto png = api_->Get(image["url"].get<std::string>(), Bearer(gus));
  ASSERT_EQ(png.status, 200);
  EXPECT_EQ(png.body, sim_api_->Get("/sim/map.png").body) << "the simulator's own image";
  EXPECT_EQ(api_->Get("/api/v1/map/image").status, 401);
  const Json body = {{"robot", "rover-0"}, {"waypoints", Route(6, 2)}, {"deadline_s", 300}};
  EXPECT_EQ(api_->Post("/api/v1/missions", body, Bearer(gus)).status, 403) << "gamers may not";
  const auto r = api_->Post("/api/v1/missions", body, Bearer(olga));
  ASSERT_EQ(r.status, 201) << r.body;
  const std::string id = Json::parse(r.body)["id"];
  Json m;
  ASSERT_TRUE(WaitFor(
      [&] {
        m = Mission(id, olga);
        return m.value("state", "") == "completed" || m.value("state", "") == "failed";
      },
      60s))
      << m.dump() << Logs();
  EXPECT_EQ(m["state"], "completed") << m.dump();
  EXPECT_EQ(m["dispatched_by"], "olga");
  EXPECT_DOUBLE_EQ(m["progress"].get<double>(), 1.0);
  EXPECT_EQ(m["policy"], "gps-fallback");
  // The robot's watchdog numbers: the deadline sent with the mission, the time it took, the
  // agent's speed cap (its --max-command 1.0 x the ERZ's 0.8 m/s).
  EXPECT_DOUBLE_EQ(m["deadline_s"].get<double>(), 300) << m.dump();
  EXPECT_GT(m["elapsed_s"].get<double>(), 0) << m.dump();
  EXPECT_LT(m["elapsed_s"].get<double>(), 300) << m.dump();
  EXPECT_DOUBLE_EQ(m["speed_cap_mps"].get<double>(), 0.8) << m.dump();
  std::vector<std::string> events;
  for (const Json& e : m["history"]) events.push_back(e["event"]);
  ASSERT_GE(events.size(), 3u) << m.dump();
  EXPECT_EQ(events.front(), "dispatched");
  EXPECT_EQ(events.back(), "completed");
  EXPECT_NE(std::find(events.begin(), events.end(), "underway"), events.end());
  EXPECT_TRUE(Stopped(Truth()["last_command"]));

  const Json listed = Get("/api/v1/missions?robot=rover-0", olga);
  ASSERT_EQ(listed.size(), 1u);
  EXPECT_EQ(listed[0]["id"], id);
  bool audited = false;
  for (const Json& a : Get("/api/v1/audit", Login("ann"))) {
    audited = audited || (a["action"] == "mission.dispatch" && a["actor"] == "olga" &&
                          a["target"] == id);
  }
  EXPECT_TRUE(audited);
  EXPECT_EQ(api_->Post("/api/v1/missions/" + id + "/abort", Json::object(), Bearer(olga)).status,
            409)
      << "a completed mission cannot be aborted";
}

TEST_F(FleetdRoverIt, TheEStopStopsTheRoverAtOnceAndHoldsUntilCleared) {
  const std::string olga = Login("olga");
  const auto r = api_->Post("/api/v1/missions", {{"robot", "rover-0"}, {"waypoints", Route(60, 2)}},
                            Bearer(olga));
  ASSERT_EQ(r.status, 201) << r.body;
  const std::string id = Json::parse(r.body)["id"];
  ASSERT_TRUE(WaitCommand(Moving, Truth()["t_s"].get<double>(), 15s)) << Logs();

  const double t0 = Truth()["t_s"];
  const auto stop = api_->Post("/api/v1/robots/rover-0/estop", Json::object(), Bearer(olga));
  ASSERT_EQ(stop.status, 202) << stop.body;
  const auto halted = WaitCommand(Stopped, t0, 3s);
  ASSERT_TRUE(halted) << Logs();
  const double dt = (*halted)["t_s"].get<double>() - t0;
  std::cout << "e-stop: 0/0 at the rover " << dt << " s after the API call\n";
  // The agent stops on the tick it receives the e-stop: what remains is fleetd, DDS and the
  // SDK's HTTP on loopback.
  EXPECT_LT(dt, 0.3);
  Json m;
  ASSERT_TRUE(WaitFor([&] { return (m = Mission(id, olga))["state"] == "canceled"; }, 10s))
      << m.dump();
  // Latched: a new mission is refused by the agent until the e-stop is cleared.
  const auto again = api_->Post(
      "/api/v1/missions", {{"robot", "rover-0"}, {"waypoints", Route(20, 2)}}, Bearer(olga));
  ASSERT_EQ(again.status, 201);
  const std::string id2 = Json::parse(again.body)["id"];
  ASSERT_TRUE(WaitFor([&] { return Final(Mission(id2, olga)); }, 10s));
  EXPECT_NE(Mission(id2, olga)["state"], "completed");
  EXPECT_TRUE(Stopped(Truth()["last_command"]));
  ASSERT_EQ(api_->Post("/api/v1/robots/rover-0/estop/clear", Json::object(), Bearer(olga)).status,
            202);
  ASSERT_TRUE(WaitFor(
      [&] {
        for (const Json& i : Robot(olga)["state"]["issues"]) {
          if (i.get<std::string>().find("e-stop") != std::string::npos) return false;
        }
        return true;
      },
      10s))
      << Robot(olga).dump();
}

// A gamer drives over the WebSocket: the rover moves (the simulator's truth), a second gamer is
// refused with the queue position, closing the socket stops the rover within 0.6 s, and the
// session is stored as a teleop episode. Bad messages are refused and change nothing.
TEST_F(FleetdRoverIt, AGamerDrivesOverTheWebSocketAndTheSessionBecomesAnEpisode) {
  const std::string gus = Login("gus"), ida = Login("ida");
  const auto opened = api_->Post("/api/v1/teleop/sessions", {{"robot", "rover-0"}}, Bearer(gus));
  ASSERT_EQ(opened.status, 201) << opened.body;
  const std::string session = Json::parse(opened.body)["id"];
  const auto refused = api_->Post("/api/v1/teleop/sessions", {{"robot", "rover-0"}}, Bearer(ida));
  ASSERT_EQ(refused.status, 409) << refused.body;
  EXPECT_EQ(Json::parse(refused.body)["driver"], "gus");
  EXPECT_EQ(Json::parse(refused.body)["queue_position"], 1);
  EXPECT_EQ(Get("/api/v1/robots/rover-0", gus)["teleop_driver"], "gus");

  // No token, no socket; ida may watch but not drive gus's session.
  http::WebSocketClient anonymous;
  EXPECT_THROW(anonymous.Connect("127.0.0.1", port_, "/api/v1/ws"), http::StatusError);
  http::WebSocketClient watcher;
  watcher.Connect("127.0.0.1", port_, "/api/v1/ws?token=" + ida);
  const auto expect_error = [](http::WebSocketClient& ws, const std::string& msg,
                               const std::string& why) {
    ws.SendText(msg);
    for (int i = 0; i < 50; ++i) {
      const auto m = ws.Read(2000ms);
      if (!m) break;
      const Json j = Json::parse(m->data);
      if (j["type"] == "error") {
        EXPECT_NE(j["detail"].get<std::string>().find(why), std::string::npos) << j.dump();
        return;
      }
    }
    ADD_FAILURE() << "no error for " << msg;
  };
  expect_error(watcher, "not json", "JSON object");
  expect_error(watcher, R"({"type":"fly"})", "unknown message type");
  expect_error(watcher, R"({"type":"subscribe","topics":["robots","secrets"]})", "unknown topic");
  expect_error(watcher,
               Json{{"type", "teleop"}, {"session", session}, {"linear", 0.5}, {"angular", 0}}
                   .dump(),
               "another driver");
  http::WebSocketClient ws;
  ws.Connect("127.0.0.1", port_, "/api/v1/ws", Bearer(gus));
  expect_error(ws,
               Json{{"type", "teleop"}, {"session", session}, {"linear", 5}, {"angular", 0}}.dump(),
               "'linear' must be within [-1, 1]");
  EXPECT_FALSE(Moving(Truth()["last_command"])) << "no refused command reached the rover";
  // An oversized message closes that socket (1009).
  watcher.SendText(std::string(5000, ' '));
  try {
    while (watcher.Read(3000ms)) {
    }
    ADD_FAILURE() << "the oversized message did not close the socket";
  } catch (const http::WebSocketClosed& e) {
    EXPECT_EQ(e.code(), 1009);
  }

  // Subscribe and ping.
  ws.SendText(R"({"type":"subscribe","topics":["robots","camera:rover-0"]})");
  ws.SendText(R"({"type":"ping","id":7,"t":123.5})");
  bool subscribed = false, pong = false, state = false, frame = false;
  const auto deadline = Clock::now() + 10s;
  while (Clock::now() < deadline && !(subscribed && pong && state && frame)) {
    const auto m = ws.Read(500ms);
    if (!m) continue;
    if (m->binary) {
      ASSERT_GE(m->data.size(), 2u);
      const std::size_t n = (static_cast<unsigned char>(m->data[0]) << 8) |
                            static_cast<unsigned char>(m->data[1]);
      const Json header = Json::parse(m->data.substr(2, n));
      EXPECT_EQ(header["robot"], "rover-0");
      EXPECT_EQ(m->data.substr(2 + n, 2), "\xff\xd8") << "a JPEG follows the header";
      frame = true;
      continue;
    }
    const Json j = Json::parse(m->data);
    subscribed = subscribed || j["type"] == "subscribed";
    pong = pong || (j["type"] == "pong" && j["id"] == 7 && j["t"] == 123.5);
    state = state || (j["type"] == "robots" && j["robots"].size() == 1);
  }
  EXPECT_TRUE(subscribed && pong && state && frame)
      << subscribed << pong << state << frame << "\n"
      << Logs();

  // Drive forward at 10 Hz for 3 s.
  const Json start = Truth();
  for (int i = 0; i < 30; ++i) {
    ws.SendText(Json{{"type", "teleop"},
                     {"session", session},
                     {"linear", 0.6},
                     {"angular", 0.0},
                     {"sent_unix_s", erz::testing::UnixNow()}}
                    .dump());
    while (ws.Read(0ms)) {
    }
    std::this_thread::sleep_for(100ms);  // the gamer's 10 Hz
  }
  const Json moved = Truth();
  const double moved_m = std::hypot(moved["x_m"].get<double>() - start["x_m"].get<double>(),
                                    moved["y_m"].get<double>() - start["y_m"].get<double>());
  EXPECT_GT(moved_m, 0.5) << Logs();
  ASSERT_TRUE(Moving(moved["last_command"])) << moved.dump();
  // The agent's measured command latency reaches fleetd's robot state.
  Json latency;
  EXPECT_TRUE(WaitFor(
      [&] {
        latency = Get("/api/v1/robots/rover-0", gus)["state"]["teleop_latency_s"];
        return latency.is_number();
      },
      5s));
  if (latency.is_number()) {
    std::cout << "the agent's teleop latency in RobotState: " << latency << " s\n";
    EXPECT_GT(latency.get<double>(), 0);
    EXPECT_LT(latency.get<double>(), 1.0);
  }

  // A checkpoint game on the rover gus drives: the agent starts the SDK's mission and fleetd
  // answers with its checkpoints; ida, who does not drive, may not start one.
  EXPECT_EQ(api_->Post("/api/v1/games", {{"robot", "rover-0"}}, Bearer(ida)).status, 409);
  const auto game_r = api_->Post("/api/v1/games", {{"robot", "rover-0"}}, Bearer(gus));
  ASSERT_EQ(game_r.status, 201) << game_r.body;
  const Json game = Json::parse(game_r.body);
  Json g = game;
  ASSERT_TRUE(WaitFor([&] { return (g = Get("/api/v1/games/" + game["id"].get<std::string>(),
                                            gus))["state"] == "playing"; },
                      10s))
      << g.dump() << Logs();
  EXPECT_GE(g["total"].get<int>(), 1);
  EXPECT_EQ(g["checkpoints"].size(), g["total"].get<std::size_t>());
  EXPECT_EQ(g["player"], "gus");
  EXPECT_EQ(api_->Post("/api/v1/games", {{"robot", "rover-0"}}, Bearer(gus)).status, 409)
      << "one game per rover";
  // The player's "Checkpoint reached": the agent claims now and the SDK's 15 m rule decides
  // (the rover is far from checkpoint 1: refused, and the game says so); others may not claim.
  const std::string claim = "/api/v1/games/" + game["id"].get<std::string>() + "/claim";
  EXPECT_EQ(api_->Post(claim, Json::object(), Bearer(ida)).status, 403);
  const auto claimed = api_->Post(claim, Json::object(), Bearer(gus));
  EXPECT_EQ(claimed.status, 202) << claimed.body;
  EXPECT_TRUE(WaitFor([&] { return (g = Get("/api/v1/games/" + game["id"].get<std::string>(),
                                            gus))["message"].get<std::string>().find(
                                     "not within") != std::string::npos; },
                      5s))
      << g.dump();
  // The latest command the SDK accepted is in the robot's state (commands vs applied).
  const Json command = Get("/api/v1/robots/rover-0", gus)["state"]["command"];
  EXPECT_TRUE(command.is_object() && command["linear"].is_number()) << command.dump();

  // Closing the socket mid-drive stops the rover (and ends the game).
  const double t0 = Truth()["t_s"];
  ws.Close();
  const auto halted = WaitCommand(Stopped, t0, 3s);
  ASSERT_TRUE(halted) << Logs();
  const double dt = (*halted)["t_s"].get<double>() - t0;
  std::cout << "socket closed: 0/0 at the rover " << dt << " s later\n";
  EXPECT_LT(dt, 0.6);
  EXPECT_TRUE(WaitFor([&] { return Get("/api/v1/teleop/sessions", gus).empty(); }, 3s));
  ASSERT_TRUE(WaitFor([&] { return (g = Get("/api/v1/games/" + game["id"].get<std::string>(),
                                            gus))["state"] == "ended"; },
                      10s))
      << g.dump();
  const Json board = Get("/api/v1/games/leaderboard", gus);
  ASSERT_EQ(board.size(), 1u);
  EXPECT_EQ(board[0]["rank"], 1);
  EXPECT_EQ(board[0]["id"], game["id"]);

  // The session is an episode in the Store (the agent seals it after its silence timeout,
  // ingest stores it).
  Json episode;
  ASSERT_TRUE(WaitFor(
      [&] {
        for (const Json& e : Get("/api/v1/episodes", gus)) {
          if (e["source"] == "teleop" && e["status"] == "complete") episode = e;
        }
        return !episode.is_null();
      },
      40s))
      << Logs();
  EXPECT_EQ(episode["robot_id"], "rover-0");
  EXPECT_GT(episode["n_samples"].get<int>(), 10);
  const Json full = Get("/api/v1/episodes/" + episode["id"].get<std::string>(), gus);
  EXPECT_EQ(full["meta"]["agent"]["session_id"], session) << full.dump();
  std::set<std::string> actions;
  for (const Json& a : Get("/api/v1/audit", Login("ann"))) actions.insert(a["action"]);
  EXPECT_TRUE(actions.count("teleop.begin"));
  EXPECT_TRUE(actions.count("teleop.end"));
}

}  // namespace
}  // namespace erz::it::fleetd_rover_test
