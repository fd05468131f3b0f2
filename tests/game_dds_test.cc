// Integration test of a checkpoint game driven through the fleet, with real processes: erz-sim
// (one rover, random port base) and an edge agent for rover-0 on loopback DDS with this test's
// own discovery Tag. The test plays the control plane and the gamer on its own participant: it
// publishes GameCommand START and waits for a GameStatus PLAYING carrying the checkpoints the
// SDK itself lists (read through the rover's SDK URL); then it drives the rover by teleop
// (TeleopCommand over DDS, steered from the simulator's truth /sim/truth toward the first
// checkpoint: truth the test alone reads, never the agent) until the agent has claimed it
// (GameStatus reached >= 1, and the SDK agrees); then GAME_END -> ENDED, and the SDK mission is
// over. With the simulator at three times real time the drive (10-20 m) takes 5-10 s.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <iostream>
#include <numbers>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "child_process.h"
#include "common/dds.h"
#include "common/geodesy.h"
#include "common/http.h"
#include "common/json_number.h"
#include "it_env.h"
#include "sim_rover.h"
#include "test_ports.h"

namespace erz::it::game_dds_test {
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
using erz::testing::UniqueTag;
using erz::testing::UnixNow;

// Rover 0's first checkpoint is 31 m away, about 1 rad to its left, with nothing in between:
// out of the SDK's 15 m until the rover has driven (its GPS errs by a few metres).
constexpr int kSeed = 5;

struct Status {
  std::string game_id;
  erz_fleet_GameState state = erz_fleet_GAME_FAILED;
  std::vector<erz_fleet_GameCheckpoint> checkpoints;
  uint32_t reached = 0;
  std::string message;
  double t_unix_s = 0;
};

class GameDdsIt : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / tag_;
    fs::create_directories(dir_);
    participant_.emplace(dds::ParticipantOptions{0, dds::CycloneUri(kLoopback, tag_)});
    commands_.emplace(*participant_, dds::ForRobot{"rover-0"});
    statuses_.emplace(*participant_);
    teleop_.emplace(*participant_, dds::ForRobot{"rover-0"});
  }
  void TearDown() override {
    if (agent_) {
      EXPECT_EQ(agent_->Terminate(5s), 0) << agent_->Log();
    }
    agent_.reset();
    sim_.reset();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  ChildOptions Options(const std::string& log) const {
    return erz::testing::TaggedChild(tag_, dir_ / log);
  }

  void Command(erz_fleet_GameOp op) {
    dds::Owned<erz_fleet_GameCommand> c;
    dds::Assign(c->robot_id, "rover-0");
    dds::Assign(c->game_id, "it-game");
    c->op = op;
    dds::Assign(c->player, "it-player");
    c->sent_unix_s = UnixNow();
    commands_->Write(*c);
  }
  void Teleop(double linear, double angular) {
    dds::Owned<erz_fleet_TeleopCommand> c;
    dds::Assign(c->robot_id, "rover-0");
    dds::Assign(c->session_id, "it-gamer");
    c->seq = ++teleop_seq_;
    c->sent_unix_s = UnixNow();
    c->linear = linear;
    c->angular = angular;
    teleop_->Write(*c);
  }

  // Takes the GameStatus samples that arrived (all kept in seen_); returns the newest of ours.
  std::optional<Status> TakeStatuses() {
    std::optional<Status> newest;
    for (auto& s : statuses_->Take()) {
      if (dds::View(s->robot_id) != "rover-0") continue;
      const auto cps = dds::View(s->checkpoints);
      Status st{std::string(dds::View(s->game_id)),
                s->state,
                std::vector<erz_fleet_GameCheckpoint>(cps.begin(), cps.end()),
                s->reached,
                std::string(dds::View(s->message)),
                s->t_unix_s};
      seen_.push_back(st);
      newest = st;
    }
    return newest;
  }
  // Waits for a GameStatus of the game in `state`.
  std::optional<Status> WaitState(erz_fleet_GameState state, std::chrono::milliseconds timeout) {
    const auto deadline = Clock::now() + timeout;
    std::size_t looked = seen_.size();
    while (true) {
      TakeStatuses();
      for (; looked < seen_.size(); ++looked) {
        if (seen_[looked].game_id == "it-game" && seen_[looked].state == state) {
          return seen_[looked];
        }
      }
      if (Clock::now() >= deadline) return std::nullopt;
      statuses_->WaitForData(50ms);
    }
  }

  std::string tag_ = UniqueTag("game-it");
  fs::path dir_;
  std::optional<ChildProcess> sim_, agent_;  // destroyed agent first
  std::optional<dds::Participant> participant_;
  std::optional<dds::Writer<erz_fleet_GameCommand>> commands_;
  std::optional<dds::Reader<erz_fleet_GameStatus>> statuses_;
  std::optional<dds::Writer<erz_fleet_TeleopCommand>> teleop_;
  uint32_t teleop_seq_ = 0;
  std::vector<Status> seen_;
};

TEST_F(GameDdsIt, StartsAGameClaimsACheckpointTheGamerDroveToAndEndsIt) {
  const auto t_start = Clock::now();
  sim_.emplace(std::vector<std::string>{kBin + "/erz-sim", "--rovers", "1", "--http-port-base", "0",
                                        "--seed", std::to_string(kSeed), "--realtime-factor", "3",
                                        "--front-size", "160x90", "--log-level", "warn"},
               Options("sim.log"));
  std::string out;
  ASSERT_TRUE(sim_->WaitForLine("erz-sim ready", 30s, &out)) << out << sim_->Log();
  const erz::testing::SimPorts ports = erz::testing::ParseSimPorts(out);
  agent_.emplace(
      std::vector<std::string>{kBin + "/edge-agent", "--robot-id", "rover-0", "--sdk-url",
                               ports.RoverUrl(0), "--spool", (dir_ / "spool").string(),
                               "--dds-config", kLoopback.string(), "--log-level", "info"},
      Options("agent.log"));
  ASSERT_TRUE(agent_->WaitForLine("edge-agent ready", 30s, &out)) << out << agent_->Log();
  ASSERT_TRUE(commands_->WaitForReaders(1, 10s)) << "the agent's game command reader";

  // START -> PLAYING with the SDK's own checkpoints.
  Command(erz_fleet_GAME_START);
  const auto playing = WaitState(erz_fleet_GAME_PLAYING, 10s);
  ASSERT_TRUE(playing.has_value()) << agent_->Log();
  erz::http::Client sdk(ports.RoverUrl(0));
  const Json list = sdk.Get("/checkpoints-list").JsonBody();
  const Json& items = list.at("checkpoints_list");
  ASSERT_EQ(playing->checkpoints.size(), items.size()) << list.dump();
  ASSERT_GE(items.size(), 1u);
  for (std::size_t i = 0; i < items.size(); ++i) {
    SCOPED_TRACE(i);
    EXPECT_EQ(playing->checkpoints[i].seq, items[i].at("sequence").get<uint32_t>());
    EXPECT_EQ(playing->checkpoints[i].lat_deg, *erz::JsonNumber(items[i].at("latitude")));
    EXPECT_EQ(playing->checkpoints[i].lon_deg, *erz::JsonNumber(items[i].at("longitude")));
    EXPECT_FALSE(playing->checkpoints[i].reached);
  }
  EXPECT_EQ(playing->reached, 0u);
  EXPECT_EQ(playing->message, "next: checkpoint 1 of " + std::to_string(items.size()));

  // The gamer drives to checkpoint 1 by teleop, steering from the truth (the test's eyes).
  const erz_fleet_GameCheckpoint target = playing->checkpoints[0];
  erz::http::Client sim_api(ports.SimUrl());
  const auto drive_start = Clock::now();
  const auto deadline = drive_start + 40s;
  std::optional<Status> reached;
  double closest_m = 1e9, start_m = -1;
  while (Clock::now() < deadline && !reached) {
    const Json truth = sim_api.Get("/sim/truth?rover=0").JsonBody();
    const erz::geo::LocalFrame frame(
        {truth.at("lat").get<double>(), truth.at("lon").get<double>(), 0.0});
    const erz::geo::Enu to = frame.ToEnu({target.lat_deg, target.lon_deg, 0.0});
    const double distance_m = std::hypot(to.east_m, to.north_m);
    closest_m = std::min(closest_m, distance_m);
    if (start_m < 0) start_m = distance_m;
    const double error_rad =
        std::remainder(std::atan2(to.north_m, to.east_m) - truth.at("theta_rad").get<double>(),
                       2 * std::numbers::pi);
    // Turn toward it (angular +1 is left, counter-clockwise), gently and damped by the yaw rate:
    // the rover answers several hundred ms late. Full speed when facing it, slow while turning,
    // stop on it.
    const double angular =
        distance_m < 2
            ? 0.0
            : std::clamp(0.6 * error_rad - 0.3 * truth.at("w_rps").get<double>(), -1.0, 1.0);
    const double linear = distance_m < 2 ? 0.0 : std::abs(error_rad) > 0.8 ? 0.2 : 0.9;
    Teleop(linear, angular);
    if (auto s = TakeStatuses(); s && s->game_id == "it-game" && s->reached >= 1) reached = s;
    std::this_thread::sleep_for(50ms);  // the gamer's command period
  }
  Teleop(0, 0);
  const double drive_s = std::chrono::duration<double>(Clock::now() - drive_start).count();
  std::cout << "drove to checkpoint 1 in " << drive_s << " s: claimed " << closest_m
            << " m from it by truth, " << start_m << " m at the start\n";
  ASSERT_TRUE(reached.has_value())
      << "checkpoint 1 not claimed within 40 s; closest " << closest_m << " m by truth\n"
      << agent_->Log();
  EXPECT_GT(start_m - closest_m, 5.0) << "claimed before the gamer drove to it";
  EXPECT_EQ(reached->state, erz_fleet_GAME_PLAYING);
  EXPECT_TRUE(reached->checkpoints[0].reached);
  EXPECT_GT(reached->checkpoints[0].reached_unix_s, 0);
  // The SDK agrees: it counts checkpoint 1 scanned.
  const Json after = sdk.Get("/checkpoints-list").JsonBody();
  EXPECT_GE(after.at("latest_scanned_checkpoint").get<int>(), 1) << after.dump();
  // While it played, a status came at least every 2 s (a little slack for a loaded machine).
  double last_t = 0;
  for (const Status& s : seen_) {
    if (s.game_id != "it-game") continue;
    if (last_t > 0 && s.state == erz_fleet_GAME_PLAYING) {
      EXPECT_LE(s.t_unix_s - last_t, 3.0) << "no GameStatus for that long while playing";
    }
    last_t = s.t_unix_s;
  }

  // GAME_END -> ENDED, and the SDK mission is over.
  Command(erz_fleet_GAME_END);
  const auto ended = WaitState(erz_fleet_GAME_ENDED, 10s);
  ASSERT_TRUE(ended.has_value()) << agent_->Log();
  EXPECT_EQ(ended->message, "ended by the control plane");
  EXPECT_GE(ended->reached, 1u);
  const auto end_deadline = Clock::now() + 5s;
  int list_status = 0;
  while (Clock::now() < end_deadline) {
    list_status = sdk.Get("/checkpoints-list").status;
    if (list_status == 400) break;  // "Call /start-mission endpoint to start a mission"
    std::this_thread::sleep_for(50ms);
  }
  EXPECT_EQ(list_status, 400) << "the SDK mission still runs after GAME_END";
  std::cout << "game test took " << std::chrono::duration<double>(Clock::now() - t_start).count()
            << " s\n";
}

}  // namespace
}  // namespace erz::it::game_dds_test
