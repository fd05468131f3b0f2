// Unit tests of the edge agent's missions, e-stop and model sync against the fake SDK (GPS that
// moves slightly while "live") and in-process DDS: the e-stop latch, a mission's life (status,
// RobotState, pause, resume, abort), refusals, commands acted on once across a restart, a START
// queued behind teleop, safety holds, and models swapped only between missions with a rollback
// after a model fails in use (in-process registry, fake policies: no libtorch). Timing checks
// run the agent, the fake SDK and the fleet's commands on a ManualClock that the test advances
// one control period at a time; every other wait is for a condition, with a deadline.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>

#include "agent_test_support.h"
#include "common/clock.h"
#include "common/sha256.h"
#include "edge/agent.h"
#include "nav/model_store.h"
#include "registry/client.h"
#include "registry/registry.h"

namespace erz::edge::agent_mission_test {
namespace {

using namespace std::chrono_literals;
using namespace test_support;
namespace fs = std::filesystem;
using Json = nlohmann::json;

constexpr double kLat = 37.77, kLon = -122.41;
const std::vector<std::pair<double, double>> kNorth30m = {{kLat + 30 / 111111.0, kLon}};

bool Moving(const ControlCall& c) { return c.linear != 0 || c.angular != 0; }

class AgentMissionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("edge-mission-test-" + std::to_string(::getpid()) + "-" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
    sdk_.SetGps(kLat, kLon, /*wobble=*/true);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  AgentOptions Options() {
    AgentOptions o;
    o.clock = clock_;
    o.robot_id = "rover-7";
    o.sdk_url = sdk_.url();
    o.spool_dir = dir_ / "spool";
    o.deadman_s = 0.5;
    o.session_end_s = 1.0;
    o.mission.gps_stale_s = 0.6;
    o.policy_loader = {};  // the GPS fallback unless a test injects a loader
    return o;
  }

  // The agent, the SDK and the fleet's commands on a clock of the test's (real by default).
  void UseManualClock() {
    manual_ = std::make_shared<ManualClock>();
    clock_ = manual_;
    sdk_.UseClock(manual_);
    fleet_.UseClock(manual_);
  }
  double Now() const { return clock_->UnixS(); }
  // One control period (0.1 s) of the manual clock, acted on by the agent with fresh /data.
  void Tick(const Agent& agent) { ASSERT_TRUE(Advance(*manual_, agent, 0.1, /*sensors=*/true)); }

  // The latest POST /control, when it satisfies `pred` and was sent at or after `after_unix_s`.
  std::optional<ControlCall> LastControl(const std::function<bool(const ControlCall&)>& pred,
                                         double after_unix_s) {
    const auto c = sdk_.last_control();
    if (c && c->t_unix_s >= after_unix_s && pred(*c)) return c;
    return std::nullopt;
  }
  // Waits until the latest POST /control satisfies `pred` (and was sent at or after
  // `after_unix_s`).
  std::optional<ControlCall> WaitControl(const std::function<bool(const ControlCall&)>& pred,
                                         double after_unix_s, std::chrono::milliseconds timeout) {
    std::optional<ControlCall> c;
    WaitUntil([&] { return (c = LastControl(pred, after_unix_s)).has_value(); }, timeout);
    return c;
  }
  // On the manual clock: control periods until the latest POST /control satisfies `pred` (at
  // most `max_ticks`).
  std::optional<ControlCall> TickUntilControl(const Agent& agent,
                                              const std::function<bool(const ControlCall&)>& pred,
                                              double after_unix_s, int max_ticks) {
    for (int i = 0; i < max_ticks; ++i) {
      if (auto c = LastControl(pred, after_unix_s)) return c;
      Tick(agent);
      if (::testing::Test::HasFatalFailure()) return std::nullopt;
    }
    return LastControl(pred, after_unix_s);
  }
  // On the manual clock: control periods until a MissionStatus of `mission_id` satisfies `pred`
  // (at most `max_ticks`). A status is written before its period ends but arrives a little
  // later: each period's is waited for briefly before the next.
  std::optional<FleetSide::Status> TickUntilStatus(
      const Agent& agent, const std::string& mission_id,
      const std::function<bool(const FleetSide::Status&)>& pred, int max_ticks) {
    for (int i = 0; i < max_ticks; ++i) {
      if (auto s = fleet_.WaitStatus(mission_id, pred, i == 0 ? 0ms : 50ms)) return s;
      Tick(agent);
      if (::testing::Test::HasFatalFailure()) return std::nullopt;
    }
    return fleet_.WaitStatus(mission_id, pred, 50ms);
  }
  std::optional<FleetSide::Status> TickUntilState(const Agent& agent, const std::string& mission_id,
                                                  erz_fleet_MissionState state, int max_ticks) {
    return TickUntilStatus(
        agent, mission_id, [state](const FleetSide::Status& s) { return s.state == state; },
        max_ticks);
  }
  // Waits for a RobotState without the e-stop latch (ESTOP_CLEAR acted on).
  bool WaitEStopReleased() {
    return fleet_.WaitRobotState(
        [](const erz_fleet_RobotState& s) {
          for (const std::string& i : dds::ToStrings(s.issues)) {
            if (i.find("e-stop latched") != std::string::npos) return false;
          }
          return s.mode != erz_fleet_MODE_ERROR;
        },
        3s);
  }
  // Every POST /control from the first 0/0 at or after `stop`'s time on (on a clock that stood
  // still, commands before it may carry the same time).
  std::vector<ControlCall> ControlsFromStop(const ControlCall& stop) {
    std::vector<ControlCall> out;
    for (const ControlCall& c : sdk_.controls()) {
      if (out.empty() && (c.t_unix_s < stop.t_unix_s || Moving(c))) continue;
      out.push_back(c);
    }
    return out;
  }
  // Every POST /control in [from, to] (unix seconds).
  std::vector<ControlCall> ControlsBetween(double from, double to) {
    std::vector<ControlCall> out;
    for (const ControlCall& c : sdk_.controls()) {
      if (c.t_unix_s >= from && c.t_unix_s <= to) out.push_back(c);
    }
    return out;
  }

  fs::path dir_;
  std::shared_ptr<const Clock> clock_ = MakeRealClock();
  std::shared_ptr<ManualClock> manual_;  // with UseManualClock()
  FakeSdk sdk_;
  FleetSide fleet_;  // owns the DDS domain: declared before (destroyed after) any Agent
};

TEST_F(AgentMissionTest, EStopStopsAtOnceIgnoresTeleopAndIsReleasedByClear) {
  UseManualClock();
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
  ASSERT_TRUE(ControlLoopRuns(agent));
  uint32_t seq = 0;
  for (int i = 0; i < 3; ++i) {
    fleet_.Teleop("rover-7", "s1", ++seq, 0.6, 0.1);
    ASSERT_TRUE(WaitControl(Moving, Now(), 1s)) << "teleop never drove";
    Tick(agent);
  }
  ASSERT_TRUE(WaitControl(Moving, 0, 1s)) << "teleop never drove";
  // The clock stands still until the 0/0 is seen: it went out at once, not at a period.
  const double t_estop = fleet_.Mission("rover-7", "", erz_fleet_MISSION_ESTOP);
  const auto stop = WaitControl([](const ControlCall& c) { return !Moving(c); }, t_estop, 1s);
  ASSERT_TRUE(stop.has_value());
  EXPECT_LT(stop->t_unix_s - t_estop, 0.2) << "the e-stop's 0/0 must go out at once";
  // Teleop keeps coming: ignored while latched.
  for (int i = 0; i < 6; ++i) {
    fleet_.Teleop("rover-7", "s1", ++seq, 0.6, 0.1);
    Tick(agent);
  }
  const auto after = ControlsFromStop(*stop);
  ASSERT_FALSE(after.empty()) << "0/0 is repeated while latched";
  for (const ControlCall& c : after)
    EXPECT_FALSE(Moving(c)) << "drove while the e-stop was latched";
  EXPECT_TRUE(fleet_.WaitRobotState(
      [](const erz_fleet_RobotState& s) {
        for (const std::string& i : dds::ToStrings(s.issues)) {
          if (i.find("e-stop latched") != std::string::npos) return s.mode == erz_fleet_MODE_ERROR;
        }
        return false;
      },
      2s));
  // A mission is refused while latched.
  fleet_.Mission("rover-7", "m-latched", erz_fleet_MISSION_START, kNorth30m);
  const auto refused = fleet_.WaitState("m-latched", erz_fleet_MISSION_FAILED, 2s);
  ASSERT_TRUE(refused.has_value());
  EXPECT_NE(refused->message.find("e-stop"), std::string::npos) << refused->message;

  const double t_clear = fleet_.Mission("rover-7", "", erz_fleet_MISSION_ESTOP_CLEAR);
  ASSERT_TRUE(WaitEStopReleased());
  fleet_.Teleop("rover-7", "s1", ++seq, 0.5, 0.0);
  const auto again = WaitControl(Moving, t_clear, 1s);
  ASSERT_TRUE(again.has_value()) << "teleop works again after ESTOP_CLEAR";
  EXPECT_DOUBLE_EQ(again->linear, 0.5);
  EXPECT_EQ(agent.stats().estops, 1);
}

TEST_F(AgentMissionTest, MissionRunsPausesResumesAndAbortCancels) {
  UseManualClock();
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
  ASSERT_TRUE(ControlLoopRuns(agent));
  const double t0 = fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_START, kNorth30m);
  const auto underway = TickUntilState(agent, "m1", erz_fleet_MISSION_UNDERWAY, 30);
  ASSERT_TRUE(underway.has_value());
  EXPECT_EQ(underway->policy, "gps-fallback");
  ASSERT_TRUE(TickUntilControl(agent, Moving, t0, 20)) << "the mission never drove";
  EXPECT_TRUE(fleet_.WaitRobotState(
      [](const erz_fleet_RobotState& s) {
        return s.mode == erz_fleet_MODE_MISSION && dds::View(s.mission_id) == "m1";
      },
      2s));

  const double t_pause = fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_PAUSE);
  const auto paused = fleet_.WaitStatus(
      "m1", [](const FleetSide::Status& s) { return s.message == "paused by the operator"; }, 2s);
  ASSERT_TRUE(paused.has_value());
  EXPECT_EQ(paused->state, erz_fleet_MISSION_UNDERWAY);
  for (int i = 0; i < 5; ++i) Tick(agent);  // 0.5 s
  const auto while_paused = ControlsBetween(t_pause + 0.15, Now());
  ASSERT_GE(while_paused.size(), 3u) << "0/0 is sent every period while paused";
  for (const ControlCall& c : while_paused) EXPECT_FALSE(Moving(c));

  const double t_resume = fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_RESUME);
  ASSERT_TRUE(WaitUntil([&] { return agent.stats().mission_commands == 3; }, 2000ms));
  ASSERT_TRUE(TickUntilControl(agent, Moving, t_resume, 20)) << "did not drive again after RESUME";

  const double t_abort = fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_ABORT);
  const auto canceled = fleet_.WaitState("m1", erz_fleet_MISSION_CANCELED, 2s);
  ASSERT_TRUE(canceled.has_value());
  EXPECT_EQ(canceled->message, "aborted by the operator");
  const auto stop = WaitControl([](const ControlCall& c) { return !Moving(c); }, t_abort, 1s);
  ASSERT_TRUE(stop.has_value());
  EXPECT_LT(stop->t_unix_s - t_abort, 0.2);
  for (int i = 0; i < 3; ++i) Tick(agent);
  for (const ControlCall& c : ControlsFromStop(*stop)) EXPECT_FALSE(Moving(c));
  const AgentStats st = agent.stats();
  EXPECT_EQ(st.missions_started, 1);
  EXPECT_EQ(st.missions_canceled, 1);
  EXPECT_GE(st.mission_statuses, 4);
}

TEST_F(AgentMissionTest, RefusesASecondStartAndActsOnEachCommandOnceAcrossARestart) {
  const LogCapture log;
  // A mission that was running when an earlier agent died.
  fs::create_directories(dir_ / "spool");
  {
    std::ofstream f(dir_ / "spool" / "missions.json");
    f << R"({"handled": [], "estop": false, "running": "m-old"})";
  }
  {
    Agent agent(Options());
    agent.Start();
    const auto interrupted = fleet_.WaitState("m-old", erz_fleet_MISSION_FAILED, 3s);
    ASSERT_TRUE(interrupted.has_value());
    EXPECT_NE(interrupted->message.find("restarted"), std::string::npos);
    ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
    fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_START, kNorth30m);
    ASSERT_TRUE(fleet_.WaitState("m1", erz_fleet_MISSION_UNDERWAY, 3s));
    fleet_.Mission("rover-7", "m2", erz_fleet_MISSION_START, kNorth30m);
    const auto refused = fleet_.WaitState("m2", erz_fleet_MISSION_FAILED, 2s);
    ASSERT_TRUE(refused.has_value());
    EXPECT_NE(refused->message.find("'m1' is running"), std::string::npos) << refused->message;
    // Too old a START.
    fleet_.Mission("rover-7", "m3", erz_fleet_MISSION_START, kNorth30m, UnixNow() - 3600);
    const auto stale = fleet_.WaitState("m3", erz_fleet_MISSION_FAILED, 2s);
    ASSERT_TRUE(stale.has_value());
    EXPECT_NE(stale->message.find("s ago"), std::string::npos) << stale->message;
    EXPECT_EQ(agent.stats().missions_started, 1);
    EXPECT_EQ(agent.stats().mission_commands, 3);
    agent.Stop();  // m1 ends with the agent
    ASSERT_TRUE(fleet_.WaitState("m1", erz_fleet_MISSION_CANCELED, 2s));
  }
  // The restarted agent gets the commands again (transient local) and acts on none of them.
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
  const double t_restart = UnixNow();
  // The replay (the topic keeps each robot's latest commands) is seen and ignored.
  ASSERT_TRUE(
      WaitUntil([&] { return log.Has(spdlog::level::debug, "handled before: ignored"); }, 3000ms))
      << "the replay of the commands did not arrive";
  EXPECT_EQ(agent.stats().mission_commands, 0) << "a replayed command was acted on again";
  EXPECT_EQ(agent.stats().missions_started, 0);
  for (const ControlCall& c : ControlsBetween(t_restart, UnixNow())) EXPECT_FALSE(Moving(c));
  // A new command is acted on.
  fleet_.Mission("rover-7", "m4", erz_fleet_MISSION_START, kNorth30m);
  EXPECT_TRUE(fleet_.WaitState("m4", erz_fleet_MISSION_UNDERWAY, 3s));
  EXPECT_EQ(agent.stats().mission_commands, 1);
}

TEST_F(AgentMissionTest, StartDuringTeleopIsQueuedUntilTheSessionEnds) {
  UseManualClock();
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
  ASSERT_TRUE(ControlLoopRuns(agent));
  const double t_last = Now();
  fleet_.Teleop("rover-7", "s1", 1, 0.2, 0.0);
  ASSERT_TRUE(WaitControl(Moving, 0, 1s));
  fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_START, kNorth30m);
  const auto queued = fleet_.WaitState("m1", erz_fleet_MISSION_QUEUED, 2s);
  ASSERT_TRUE(queued.has_value());
  EXPECT_NE(queued->message.find("teleop session 's1'"), std::string::npos) << queued->message;
  // The session ends 1 s after its last command; then the mission starts.
  const auto underway = TickUntilState(agent, "m1", erz_fleet_MISSION_UNDERWAY, 40);
  ASSERT_TRUE(underway.has_value());
  EXPECT_GT(Now() - t_last, 0.9) << "started before the session ended";
  EXPECT_TRUE(TickUntilControl(agent, Moving, Now(), 20)) << "the mission drives";
}

TEST_F(AgentMissionTest, AbortOfAQueuedMissionCancelsItBeforeItStarts) {
  const LogCapture log;
  UseManualClock();  // the driver's session lasts however slow the test runs
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
  ASSERT_TRUE(ControlLoopRuns(agent));
  fleet_.Teleop("rover-7", "s1", 1, 0.2, 0.0);
  ASSERT_TRUE(WaitControl(Moving, 0, 1s)) << "the teleop session is active";
  fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_START, kNorth30m);
  const auto queued = fleet_.WaitState("m1", erz_fleet_MISSION_QUEUED, 2s);
  ASSERT_TRUE(queued.has_value());
  EXPECT_NE(queued->message.find("teleop"), std::string::npos) << queued->message;
  // The driver keeps driving; neither a PAUSE nor an ABORT of the queued mission stops it.
  Tick(agent);
  fleet_.Teleop("rover-7", "s1", 2, 0.2, 0.0);
  const double t_pause = Now();
  fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_PAUSE);
  ASSERT_TRUE(
      WaitUntil([&] { return log.Has(spdlog::level::info, "mission 'm1' paused"); }, 2000ms));
  Tick(agent);
  fleet_.Teleop("rover-7", "s1", 3, 0.2, 0.0);
  fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_ABORT);
  const auto canceled = fleet_.WaitState("m1", erz_fleet_MISSION_CANCELED, 2s);
  ASSERT_TRUE(canceled.has_value());
  EXPECT_EQ(canceled->message, "aborted by the operator");
  for (int i = 0; i < 2; ++i) Tick(agent);  // periods after the abort
  const auto during = ControlsBetween(t_pause, Now());
  ASSERT_FALSE(during.empty());
  for (const ControlCall& c : during) EXPECT_TRUE(Moving(c)) << "0/0 interrupted the driver";
  EXPECT_EQ(agent.stats().missions_started, 0);
  EXPECT_EQ(agent.stats().missions_canceled, 1);
}

// An unreadable missions.json may have held a latched e-stop: the agent starts latched.
TEST_F(AgentMissionTest, AnUnreadableLedgerLatchesTheEStop) {
  fs::create_directories(dir_ / "spool");
  {
    std::ofstream f(dir_ / "spool" / "missions.json");
    f << "{\"handled\": [tor";
  }
  Agent agent(Options());
  agent.Start();
  EXPECT_TRUE(fleet_.WaitRobotState(
      [](const erz_fleet_RobotState& s) {
        bool latched = false, why = false;
        for (const std::string& i : dds::ToStrings(s.issues)) {
          latched = latched || i.find("e-stop latched") != std::string::npos;
          why = why || i.find("unreadable") != std::string::npos;
        }
        return latched && why && s.mode == erz_fleet_MODE_ERROR;
      },
      3s));
  EXPECT_TRUE(fs::exists(dir_ / "spool" / "missions.json.unreadable"));
  ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
  fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_START, kNorth30m);
  const auto refused = fleet_.WaitState("m1", erz_fleet_MISSION_FAILED, 2s);
  ASSERT_TRUE(refused.has_value());
  EXPECT_NE(refused->message.find("e-stop"), std::string::npos) << refused->message;
  // ESTOP_CLEAR releases it as usual.
  fleet_.Mission("rover-7", "", erz_fleet_MISSION_ESTOP_CLEAR);
  ASSERT_TRUE(WaitEStopReleased());
  fleet_.Mission("rover-7", "m2", erz_fleet_MISSION_START, kNorth30m);
  EXPECT_TRUE(fleet_.WaitState("m2", erz_fleet_MISSION_UNDERWAY, 3s));
}

// /data without a usable orientation: the mission holds on the compass instead of steering on a
// made-up heading of 0.
TEST_F(AgentMissionTest, AMissingCompassHeadingHoldsTheMission) {
  sdk_.Set("orientation", nullptr);
  UseManualClock();
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
  ASSERT_TRUE(ControlLoopRuns(agent));
  fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_START, kNorth30m);
  const auto hold = TickUntilStatus(
      agent, "m1",
      [](const FleetSide::Status& s) {
        return s.message.find("compass heading invalid") != std::string::npos;
      },
      30);
  ASSERT_TRUE(hold.has_value());
  EXPECT_EQ(hold->state, erz_fleet_MISSION_UNDERWAY);
  const double t = Now();
  for (int i = 0; i < 3; ++i) Tick(agent);
  for (const ControlCall& c : ControlsBetween(t, Now())) EXPECT_FALSE(Moving(c));
  sdk_.Set("orientation", 0.0);
  EXPECT_TRUE(TickUntilControl(agent, Moving, Now(), 20)) << "drives once the compass is back";
}

// A session id too long for the episode's metadata is ignored, not a crash of the control thread.
TEST_F(AgentMissionTest, AnOverlongTeleopSessionIdIsIgnored) {
  const LogCapture log;
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  const double t = UnixNow();
  fleet_.Teleop("rover-7", std::string(200, 's'), 1, 0.4, 0.0);
  ASSERT_TRUE(WaitUntil(
      [&] { return log.Has(spdlog::level::warn, "ignored session id of 200 characters"); },
      2000ms));
  // Two control periods after it was taken (a relayed command would have gone out at once).
  const int64_t ticks = agent.stats().control_ticks;
  ASSERT_TRUE(WaitUntil([&] { return agent.stats().control_ticks >= ticks + 2; }, 2000ms));
  for (const ControlCall& c : ControlsBetween(t, UnixNow())) EXPECT_FALSE(Moving(c));
  EXPECT_EQ(agent.stats().episodes_started, 0);
  fleet_.Teleop("rover-7", std::string(128, 's'), 1, 0.4, 0.0);
  EXPECT_TRUE(WaitControl(Moving, t, 1s)) << "a session id of 128 characters is fine";
}

TEST_F(AgentMissionTest, ATeleopSessionTakesOverARunningMission) {
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
  fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_START, kNorth30m);
  ASSERT_TRUE(fleet_.WaitState("m1", erz_fleet_MISSION_UNDERWAY, 3s));
  const double t = UnixNow();
  fleet_.Teleop("rover-7", "s1", 1, -0.4, 0.0);
  const auto canceled = fleet_.WaitState("m1", erz_fleet_MISSION_CANCELED, 2s);
  ASSERT_TRUE(canceled.has_value());
  EXPECT_EQ(canceled->message, "teleop session 's1' took over");
  const auto relayed = WaitControl([](const ControlCall& c) { return c.linear == -0.4; }, t, 1s);
  EXPECT_TRUE(relayed.has_value()) << "the operator's command is relayed";
}

// Loss of the fleet link during teleop: the relay's dead-man (AgentTest.RelaysRepeatsAndStops-
// OnSilence measures the stop within 1 s of the last command) defaults to well under 1 s.
TEST(AgentDefaults, TeleopDeadManIsUnderOneSecond) {
  EXPECT_LT(AgentOptions{}.deadman_s, 1.0);
  EXPECT_GT(AgentOptions{}.deadman_s, 0.0);
}

TEST_F(AgentMissionTest, StaleGpsAndSdkErrorsHoldTheMissionWithinAPeriod) {
  UseManualClock();
  Agent agent(Options());  // gps_stale_s 0.6
  agent.Start();
  ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
  ASSERT_TRUE(ControlLoopRuns(agent));
  const auto stopped = [](const ControlCall& c) { return !Moving(c); };
  const double t0 = fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_START, kNorth30m);
  ASSERT_TRUE(TickUntilState(agent, "m1", erz_fleet_MISSION_UNDERWAY, 30));
  ASSERT_TRUE(TickUntilControl(agent, Moving, t0, 20));

  // The fix stops changing: stale after 0.6 s, stopped within a control period or two.
  sdk_.SetGps(kLat, kLon, /*wobble=*/false);
  const double t_stale = Now();
  const auto held = TickUntilStatus(
      agent, "m1",
      [](const FleetSide::Status& s) { return s.message.find("GPS stale") != std::string::npos; },
      30);
  ASSERT_TRUE(held.has_value());
  const auto stop = WaitControl(stopped, t_stale, 2s);
  ASSERT_TRUE(stop.has_value());
  EXPECT_LT(stop->t_unix_s - t_stale, 0.6 + 0.4);
  EXPECT_GE(held->holds, 1u);

  sdk_.SetGps(kLat, kLon, /*wobble=*/true);
  const double t_back = Now();
  ASSERT_TRUE(TickUntilControl(agent, Moving, t_back, 20))
      << "the hold did not end with a live fix";

  sdk_.SetDataStatus(500);
  const double t_err = Now();
  const auto stop2 = TickUntilControl(agent, stopped, t_err, 20);
  ASSERT_TRUE(stop2.has_value());
  EXPECT_LT(stop2->t_unix_s - t_err, 0.4);
  ASSERT_TRUE(fleet_.WaitStatus(
      "m1",
      [](const FleetSide::Status& s) { return s.message.find("SDK error") != std::string::npos; },
      2s));
  sdk_.SetDataStatus(200);

  // The GPS fallback needs no frames, but the agent does not drive blind.
  ASSERT_TRUE(TickUntilControl(agent, Moving, Now(), 20));
  sdk_.SetFrontStatus(503);
  const double t_cam = Now();
  const auto stop3 = TickUntilControl(agent, stopped, t_cam, 20);
  ASSERT_TRUE(stop3.has_value());
  EXPECT_LT(stop3->t_unix_s - t_cam, 0.5);
  sdk_.SetFrontStatus(200);
}

// ---- models ------------------------------------------------------------------------------------

const std::string kToken = "agent-mission-test-token";

// "good": drives straight; "flaky": passes its smoke test (the first inference) and then
// returns NaN, as a model that breaks on real frames would.
class FakePolicy : public nav::WaypointPolicy {
 public:
  FakePolicy(std::string version, std::string behaviour)
      : version_(std::move(version)), behaviour_(std::move(behaviour)) {}
  std::string name() const override { return "logonav"; }
  std::string version() const override { return version_; }
  bool needs_frames() const override { return true; }
  std::vector<nav::Waypoint2> Predict(const nav::PolicyInput&) override {
    const bool nan = behaviour_ == "nan" || (behaviour_ == "flaky" && calls_ > 0);
    ++calls_;
    std::vector<nav::Waypoint2> out;
    for (int i = 1; i <= 8; ++i) {
      out.push_back({nan ? std::numeric_limits<double>::quiet_NaN() : 0.15 * i, 0.0, 0.0});
    }
    return out;
  }

 private:
  std::string version_, behaviour_;
  int calls_ = 0;
};

TEST_F(AgentMissionTest, ModelsSwapOnlyBetweenMissionsAndAFailingModelIsRolledBack) {
  registry::RegistryOptions ro;
  ro.data_dir = dir_ / "registry";
  ro.token = kToken;
  ro.announce = false;
  registry::Registry reg(ro);
  reg.Start();
  registry::ClientOptions co;
  co.base_url = "http://127.0.0.1:" + std::to_string(reg.port());
  co.token = kToken;
  registry::RegistryClient client(co);
  auto upload = [&](const std::string& behaviour) {
    const std::string weights = behaviour + ":" + std::to_string(std::random_device{}());
    nav::ModelManifest m;
    m.kind = "logonav";
    m.size = "small";
    m.architecture = {{"net", {{"size", "small"}}}};
    m.training = {{"note", "fake"}};
    m.weights_sha256 = Sha256Hex(weights);
    m.id = "logonav-small-" + m.weights_sha256.substr(0, 12);
    m.created_unix_s = UnixNow();
    const fs::path src = dir_ / "src" / "models" / m.id;
    fs::create_directories(src);
    std::ofstream(src / "weights.pt", std::ios::binary) << weights;
    std::ofstream(src / "manifest.json") << m.ToJson().dump();
    return client.Upload(src);
  };
  const std::string a = upload("good"), b = upload("good"), flaky = upload("flaky");

  AgentOptions o = Options();
  o.model_sync.registry_url = co.base_url;
  o.model_sync.public_key_pem = reg.public_key_pem();
  o.model_sync.sync_interval_s = 0.2;
  o.policy_loader = [](const fs::path& models_dir, const std::string& version) {
    std::ifstream in(models_dir / "models" / version / "weights.pt", std::ios::binary);
    std::string w((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    return std::make_unique<FakePolicy>(version, w.substr(0, w.find(':')));
  };
  client.SetAlias("stable", a, 100);
  Agent agent(o);
  agent.Start();
  auto version_is = [&](const std::string& v) {
    return fleet_.WaitRobotState(
        [&](const erz_fleet_RobotState& s) { return dds::View(s.model_version) == v; }, 5s);
  };
  ASSERT_TRUE(version_is(a)) << agent.model_sync().status().issue;
  EXPECT_EQ(agent.model_sync().status().active, a);

  ASSERT_TRUE(fleet_.missions.WaitForReaders(1, 5s));
  fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_START, kNorth30m);
  const auto underway = fleet_.WaitState("m1", erz_fleet_MISSION_UNDERWAY, 3s);
  ASSERT_TRUE(underway.has_value());
  EXPECT_EQ(underway->policy, "logonav " + a);
  // b is assigned while m1 runs: prepared, not activated.
  client.SetAlias("stable", b, 100);
  EXPECT_TRUE(WaitUntil([&] { return agent.model_sync().status().pending == b; }, 3000ms));
  ASSERT_EQ(agent.model_sync().status().pending, b);
  // Control periods with b prepared and m1 underway.
  const int64_t ticks = agent.stats().control_ticks;
  ASSERT_TRUE(WaitUntil([&] { return agent.stats().control_ticks >= ticks + 4; }, 2000ms));
  EXPECT_EQ(agent.model_sync().status().active, a) << "swapped during a mission";
  const auto still = fleet_.WaitStatus(
      "m1", [](const FleetSide::Status& s) { return s.state == erz_fleet_MISSION_UNDERWAY; }, 2s);
  ASSERT_TRUE(still.has_value());
  EXPECT_EQ(still->policy, "logonav " + a);
  // Between missions it takes over.
  fleet_.Mission("rover-7", "m1", erz_fleet_MISSION_ABORT);
  ASSERT_TRUE(fleet_.WaitState("m1", erz_fleet_MISSION_CANCELED, 2s));
  ASSERT_TRUE(version_is(b));
  EXPECT_EQ(agent.model_sync().status().previous, a);

  // The flaky model passes its smoke test, then fails in the mission: marked bad, rolled back.
  client.SetAlias("stable", flaky, 100);
  ASSERT_TRUE(version_is(flaky)) << agent.model_sync().status().issue;
  fleet_.Mission("rover-7", "m2", erz_fleet_MISSION_START, kNorth30m);
  const auto failed = fleet_.WaitState("m2", erz_fleet_MISSION_FAILED, 5s);
  ASSERT_TRUE(failed.has_value());
  EXPECT_NE(failed->message.find("model failed"), std::string::npos) << failed->message;
  EXPECT_EQ(failed->policy, "logonav " + flaky);
  ASSERT_TRUE(version_is(b)) << "rolled back to the previous version";
  const ModelSyncStatus st = agent.model_sync().status();
  EXPECT_EQ(st.bad, std::vector<std::string>{flaky});
  // A few more polls (flaky is still assigned) and control periods.
  ASSERT_TRUE(WaitUntil([&] { return agent.model_sync().status().polls >= st.polls + 2; }, 3000ms));
  const int64_t ticks2 = agent.stats().control_ticks;
  ASSERT_TRUE(WaitUntil([&] { return agent.stats().control_ticks >= ticks2 + 2; }, 2000ms));
  EXPECT_EQ(agent.model_sync().status().active, b);
  EXPECT_FALSE(agent.model_sync().has_pending());
}

}  // namespace
}  // namespace erz::edge::agent_mission_test
