// Unit tests of the edge agent's checkpoint games against the fake SDK's game endpoints (its own
// GPS judged with the SDK's 15 m rule) and in-process DDS: GAME_START -> the SDK mission started
// and GameStatus PLAYING with its checkpoints, a claim once the fix is within reach, GAME_END ->
// ENDED with POST /end-mission, teleop relayed as ever while a game runs (the game never drives),
// and each command acted on once across a restart, the game that ran then reported ended. The
// game's own timing (claim rate, status rate) is the runner's and tested there on a stepped
// clock (game_runner_test.cc); here every wait is for a condition, with a deadline.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "agent_test_support.h"
#include "common/dds.h"
#include "edge/agent.h"
#include "edge/mission_ledger.h"

namespace erz::edge::agent_game_test {
namespace {

using namespace std::chrono_literals;
using namespace test_support;
namespace fs = std::filesystem;

constexpr double kLat = 37.77, kLon = -122.41;
constexpr double kDegPerM = 1 / 111111.0;

struct Status {
  std::string game_id;
  erz_fleet_GameState state;
  uint32_t reached;
  std::vector<erz_fleet_GameCheckpoint> checkpoints;
  std::string message;
  double t_unix_s;
};

class AgentGameTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("edge-game-test-" + std::to_string(::getpid()) + "-" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
    sdk_.SetGps(kLat, kLon, /*wobble=*/true);
    sdk_.SetCheckpoints({{kLat + 40 * kDegPerM, kLon}, {kLat + 80 * kDegPerM, kLon}});
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  AgentOptions Options() {
    AgentOptions o;
    o.robot_id = "rover-7";
    o.sdk_url = sdk_.url();
    o.spool_dir = dir_ / "spool";
    o.deadman_s = 0.5;
    o.session_end_s = 1.0;
    o.policy_loader = {};
    return o;
  }

  void Command(const std::string& game_id, erz_fleet_GameOp op) {
    dds::Owned<erz_fleet_GameCommand> c;
    dds::Assign(c->robot_id, "rover-7");
    dds::Assign(c->game_id, game_id);
    c->op = op;
    dds::Assign(c->player, "gamer-1");
    c->sent_unix_s = UnixNow();
    commands_.Write(*c);
  }

  // Waits for a GameStatus of `game_id` that satisfies `pred`; keeps every status seen.
  std::optional<Status> WaitStatus(const std::string& game_id,
                                   const std::function<bool(const Status&)>& pred,
                                   std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (true) {
      for (auto& s : statuses_.Take()) {
        if (dds::View(s->robot_id) != "rover-7") continue;
        const auto cps = dds::View(s->checkpoints);
        Status st{std::string(dds::View(s->game_id)),
                  s->state,
                  s->reached,
                  std::vector<erz_fleet_GameCheckpoint>(cps.begin(), cps.end()),
                  std::string(dds::View(s->message)),
                  s->t_unix_s};
        seen_.push_back(st);
        if (st.game_id == game_id && pred(st)) return st;
      }
      if (std::chrono::steady_clock::now() >= deadline) return std::nullopt;
      statuses_.WaitForData(20ms);
    }
  }
  std::optional<Status> WaitState(const std::string& game_id, erz_fleet_GameState state,
                                  std::chrono::milliseconds timeout = 5000ms) {
    return WaitStatus(
        game_id, [state](const Status& s) { return s.state == state; }, timeout);
  }

  fs::path dir_;
  FakeSdk sdk_;
  FleetSide fleet_;  // owns the DDS domain: declared before (destroyed after) any Agent
  dds::Writer<erz_fleet_GameCommand> commands_{fleet_.participant, dds::ForRobot{"rover-7"}};
  dds::Reader<erz_fleet_GameStatus> statuses_{fleet_.participant};
  std::vector<Status> seen_;
};

TEST_F(AgentGameTest, PlaysAGameWhileTeleopDrivesAndEndsItOnGameEnd) {
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(commands_.WaitForReaders(1, 5s));
  Command("g1", erz_fleet_GAME_START);
  const auto playing = WaitState("g1", erz_fleet_GAME_PLAYING);
  ASSERT_TRUE(playing.has_value());
  ASSERT_EQ(playing->checkpoints.size(), 2u);
  EXPECT_EQ(playing->checkpoints[0].seq, 1u);
  EXPECT_NEAR(playing->checkpoints[0].lat_deg, kLat + 40 * kDegPerM, 1e-6);
  EXPECT_NEAR(playing->checkpoints[1].lat_deg, kLat + 80 * kDegPerM, 1e-6);
  EXPECT_EQ(playing->reached, 0u);
  EXPECT_TRUE(sdk_.mission_active());
  std::vector<std::string> calls = sdk_.game_calls();
  ASSERT_GE(calls.size(), 2u);
  EXPECT_EQ(calls[0], "/start-mission");
  EXPECT_EQ(calls[1], "/checkpoints-list");

  // The gamer drives by teleop meanwhile: every command reaches POST /control as it was sent.
  uint32_t seq = 0;
  auto drive = [&](double linear) {
    fleet_.Teleop("rover-7", "gamer-session", ++seq, linear, 0.25);
  };
  drive(0.5);
  ASSERT_TRUE(WaitUntil(
      [&] {
        const auto c = sdk_.last_control();
        return c && c->linear == 0.5 && c->angular == 0.25;
      },
      2000ms));

  // 30 m from checkpoint 1: out of reach, no claim. 5 m from it: claimed and reached.
  sdk_.SetGps(kLat + 10 * kDegPerM, kLon, true);
  drive(0.75);
  EXPECT_FALSE(WaitStatus(
      "g1", [](const Status& s) { return s.reached > 0; }, 1500ms));
  calls = sdk_.game_calls();
  EXPECT_EQ(std::count(calls.begin(), calls.end(), "/checkpoint-reached"), 0);
  sdk_.SetGps(kLat + 35 * kDegPerM, kLon, true);
  drive(0.6);
  const auto reached = WaitStatus(
      "g1", [](const Status& s) { return s.reached == 1; }, 5000ms);
  ASSERT_TRUE(reached.has_value());
  EXPECT_EQ(reached->state, erz_fleet_GAME_PLAYING);
  EXPECT_TRUE(reached->checkpoints[0].reached);
  EXPECT_GT(reached->checkpoints[0].reached_unix_s, 0);
  EXPECT_FALSE(reached->checkpoints[1].reached);
  EXPECT_EQ(reached->message, "next: checkpoint 2 of 2");
  drive(-0.3);
  EXPECT_TRUE(WaitUntil(
      [&] {
        const auto c = sdk_.last_control();
        return c && c->linear == -0.3;
      },
      2000ms))
      << "teleop stopped being relayed during the game";
  // The game never drives: every POST /control is the gamer's (or the dead-man's 0/0).
  for (const ControlCall& c : sdk_.controls()) {
    const bool teleop = c.angular == 0.25 || (c.linear == 0 && c.angular == 0);
    EXPECT_TRUE(teleop) << c.linear << " " << c.angular;
  }

  Command("g1", erz_fleet_GAME_END);
  const auto ended = WaitState("g1", erz_fleet_GAME_ENDED);
  ASSERT_TRUE(ended.has_value());
  EXPECT_EQ(ended->message, "ended by the control plane");
  EXPECT_EQ(ended->reached, 1u);
  ASSERT_TRUE(WaitUntil([&] { return !sdk_.mission_active(); }, 2000ms));
  calls = sdk_.game_calls();
  EXPECT_EQ(calls.back(), "/end-mission");
  for (const std::string& c : calls) {
    EXPECT_TRUE(c == "/start-mission" || c == "/checkpoints-list" || c == "/checkpoint-reached" ||
                c == "/end-mission")
        << c;
  }
  // Published on every change and every 2 s while running, at least.
  for (std::size_t i = 1; i < seen_.size(); ++i) {
    if (seen_[i - 1].state == erz_fleet_GAME_PLAYING) {
      EXPECT_LE(seen_[i].t_unix_s - seen_[i - 1].t_unix_s, 2.6);
    }
  }
  const AgentStats st = agent.stats();
  EXPECT_EQ(st.game_commands, 2);
  EXPECT_GE(st.checkpoint_claims, 1);
  EXPECT_EQ(st.checkpoints_reached, 1);
  EXPECT_GE(st.game_statuses, 4);
  agent.Stop();
}

TEST_F(AgentGameTest, AStartTheSdkRefusesFailsWithItsMessage) {
  sdk_.SetCheckpoints({});
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(commands_.WaitForReaders(1, 5s));
  Command("g-bad", erz_fleet_GAME_START);
  const auto failed = WaitState("g-bad", erz_fleet_GAME_FAILED);
  ASSERT_TRUE(failed.has_value());
  EXPECT_EQ(failed->message, "POST /start-mission answered 500: no checkpoints near the rover");
}

TEST_F(AgentGameTest, CommandsAreActedOnOnceAcrossARestartAndTheGameThatRanIsReportedEnded) {
  {
    Agent agent(Options());
    agent.Start();
    ASSERT_TRUE(commands_.WaitForReaders(1, 5s));
    Command("g1", erz_fleet_GAME_START);
    ASSERT_TRUE(WaitState("g1", erz_fleet_GAME_PLAYING));
    agent.Stop();  // a clean stop ends the game (and its SDK mission)
    const auto ended = WaitState("g1", erz_fleet_GAME_ENDED);
    ASSERT_TRUE(ended.has_value());
    EXPECT_EQ(ended->message, "the agent stopped");
    EXPECT_FALSE(sdk_.mission_active());
  }
  const std::size_t calls_before = sdk_.game_calls().size();
  {
    // The START is replayed (transient local) to the new agent, which has acted on it already.
    Agent agent(Options());
    agent.Start();
    ASSERT_TRUE(commands_.WaitForReaders(1, 5s));
    ASSERT_TRUE(WaitUntil([&] { return agent.stats().states_published > 10; }, 5000ms));
    EXPECT_EQ(agent.stats().game_commands, 0);
    EXPECT_EQ(sdk_.game_calls().size(), calls_before);
    agent.Stop();
  }
  // A game the ledger says was running (an agent that died): reported ended, its mission ended.
  std::string error;
  MissionLedger ledger = MissionLedger::Load(dir_ / "spool" / "games.json", &error);
  ASSERT_EQ(error, "");
  ledger.running = "g-crashed";
  ledger.Save(dir_ / "spool" / "games.json");
  Agent agent(Options());
  agent.Start();
  const auto reported = WaitState("g-crashed", erz_fleet_GAME_ENDED);
  ASSERT_TRUE(reported.has_value());
  EXPECT_EQ(reported->message, "the agent restarted during the game");
  ASSERT_TRUE(WaitUntil(
      [&] {
        const std::vector<std::string> c = sdk_.game_calls();
        return c.size() > calls_before && c.back() == "/end-mission";
      },
      2000ms));
}

}  // namespace
}  // namespace erz::edge::agent_game_test
