// Unit tests of the edge agent against a fake SDK (an http::Server on 127.0.0.1:0 that records
// its POST /control calls) and in-process DDS on its own discovery Tag: relay, repeat, dead-man,
// ordering, recording into the spool, chunk upload with acks, rejection and resume. Timing
// checks run the agent (and the fake SDK) on a ManualClock that the test advances; every other
// wait is for a condition, with a deadline.
#include "edge/agent.h"
#include "edge/sdk_data.h"

#include <gtest/gtest.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <mutex>
#include <numbers>
#include <opencv2/imgcodecs.hpp>
#include <optional>
#include <random>
#include <set>
#include <thread>
#include <vector>

#include "agent_test_support.h"
#include "common/clock.h"
#include "common/dds.h"
#include "common/geodesy.h"
#include "common/http.h"
#include "edge/spool.h"

namespace erz::edge::agent_test {
namespace {

using namespace std::chrono_literals;
using namespace test_support;
using Json = nlohmann::json;
namespace fs = std::filesystem;

class AgentTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("edge-agent-test-" + std::to_string(::getpid()) + "-" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  AgentOptions Options() {
    AgentOptions o;
    o.clock = clock_;
    o.robot_id = "rover-7";
    o.sdk_url = sdk_.url();
    o.spool_dir = dir_ / "spool";
    o.deadman_s = 0.5;
    o.session_end_s = 1.0;
    o.ack_timeout_s = 1.0;
    o.retry_backoff_s = 0.3;
    o.frame_hz = 5;
    return o;
  }

  // The agent and the SDK on a clock of the test's (real by default).
  void UseManualClock() {
    manual_ = std::make_shared<ManualClock>();
    clock_ = manual_;
    sdk_.UseClock(manual_);
    fleet_.UseClock(manual_);
  }
  // One control period (0.1 s) of the manual clock, acted on by the agent.
  void Tick(const Agent& agent) { ASSERT_TRUE(Advance(*manual_, agent, 0.1)); }
  // Sends a teleop command and waits until the agent has relayed it (at once, not at a tick).
  void TeleopRelayed(const std::string& session, uint32_t seq, double linear, double angular) {
    const std::size_t n = sdk_.controls().size();
    fleet_.Teleop("rover-7", session, seq, linear, angular);
    ASSERT_TRUE(WaitUntil([&] { return sdk_.controls().size() > n; }, 2000ms))
        << "command " << seq << " of '" << session << "' not relayed";
  }

  fs::path dir_;
  std::shared_ptr<const Clock> clock_ = MakeRealClock();
  std::shared_ptr<ManualClock> manual_;  // with UseManualClock()
  FakeSdk sdk_;
  FleetSide fleet_;  // owns the DDS domain: declared before (destroyed after) any Agent
};

TEST_F(AgentTest, RelaysRepeatsAndStopsOnSilence) {
  UseManualClock();
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  ASSERT_TRUE(ControlLoopRuns(agent));
  const double t0 = manual_->UnixS();
  for (uint32_t seq = 1; seq <= 5; ++seq) {
    TeleopRelayed("s1", seq, 0.6, 0.2);
    Tick(agent);
  }
  const double last_cmd = manual_->UnixS() - 0.1;  // the time of the 5th command
  // Silence: the agent repeats for up to 0.5 s, then sends 0/0.
  for (int i = 0; i < 9; ++i) Tick(agent);  // to 1.0 s after the last command
  const auto calls = sdk_.controls();
  ASSERT_FALSE(calls.empty());
  double first_stop = -1;
  int driving = 0, repeats = 0;
  for (const auto& c : calls) {
    if (c.t_unix_s < t0) continue;
    if (c.linear != 0) {
      ++driving;
      if (c.t_unix_s > last_cmd + 0.05) ++repeats;
      EXPECT_DOUBLE_EQ(c.linear, 0.6);
      EXPECT_DOUBLE_EQ(c.angular, 0.2);
      EXPECT_LT(first_stop, 0) << "drove again after the dead-man stop";
      EXPECT_LT(c.t_unix_s, last_cmd + 0.8) << "repeated past the dead-man time";
    } else if (first_stop < 0) {
      first_stop = c.t_unix_s;
    }
  }
  EXPECT_GE(driving, 5);
  EXPECT_GE(repeats, 2) << "the latest command was not repeated during the silence";
  ASSERT_GT(first_stop, 0) << "no stop after silence";
  EXPECT_GT(first_stop, last_cmd + 0.35);
  EXPECT_LT(first_stop, last_cmd + 1.0);
  EXPECT_EQ(agent.stats().deadman_stops, 1);
  // After the session ended (1 s) nothing more is sent.
  for (int i = 0; i < 3; ++i) Tick(agent);
  const std::size_t n = sdk_.controls().size();
  for (int i = 0; i < 4; ++i) Tick(agent);
  EXPECT_EQ(sdk_.controls().size(), n);
}

// An SDK that is not up yet at start is waited for quietly (debug only) for the start-up grace;
// after it, one warning says it is still not answering.
TEST_F(AgentTest, WaitsQuietlyForAnSdkThatIsNotUpYet) {
  int dead_port = 0;
  {
    http::EventLoop loop(1);
    http::Server probe(loop, http::ServerOptions{});
    probe.Start();
    dead_port = probe.port();
  }  // nothing listens there any more
  const LogCapture log;
  UseManualClock();
  AgentOptions o = Options();
  o.sdk_url = "http://127.0.0.1:" + std::to_string(dead_port);
  o.sdk_startup_grace_s = 1.0;
  const double t0 = manual_->SteadyS();
  Agent agent(o);
  agent.Start();
  const auto waiting = [&] {
    return log.Count(spdlog::level::debug, "waiting for the SDK to start");
  };
  const auto warned = [&] { return log.Has(spdlog::level::warn, "still not answering"); };
  // Within the grace (0 s, then 0.9 s after start), every SDK failure is logged at debug level.
  for (double at_s : {0.0, 0.9}) {
    manual_->SetSteadyS(t0 + at_s);
    const int before = waiting();
    ASSERT_TRUE(WaitUntil([&] { return waiting() >= before + 3; }, 5000ms))
        << "no failures logged at " << at_s << " s";
    EXPECT_FALSE(log.Has(spdlog::level::warn, "cannot connect"));
    EXPECT_FALSE(warned()) << "warned within the start-up grace (" << at_s << " s)";
  }
  // Past it, one warning says the SDK is still not answering.
  manual_->SetSteadyS(t0 + 1.0);
  ASSERT_TRUE(WaitUntil(warned, 5000ms)) << "no warning once the grace passed";
  EXPECT_GE(manual_->SteadyS() - t0, 1.0) << "warned within the start-up grace";
  EXPECT_TRUE(log.Has(spdlog::level::debug, "waiting for the SDK to start"));
  agent.Stop();
}

TEST_F(AgentTest, IgnoresOtherRobotsAndOutOfOrderCommands) {
  const LogCapture log;
  UseManualClock();  // no dead-man stop however slow the test runs
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  // Each command is taken before the next is written (the topic keeps the last sample only).
  TeleopRelayed("s1", 10, 0.5, 0);
  fleet_.Teleop("rover-7", "s1", 9, -0.9, 0);  // out of order
  ASSERT_TRUE(
      WaitUntil([&] { return log.Has(spdlog::level::debug, "ignored stale seq 9"); }, 2000ms));
  // Another robot (another instance: not replaced by the next sample, and written before it, so
  // taken no later than it).
  fleet_.Teleop("rover-8", "s1", 11, -0.8, 0);
  fleet_.Teleop("rover-7", "s1", 11, 0.25, 0);
  ASSERT_TRUE(WaitUntil([&] { return sdk_.last_control()->linear == 0.25; }, 2000ms));
  Tick(agent);  // and a period after it
  const auto calls = sdk_.controls();
  ASSERT_FALSE(calls.empty());
  for (const auto& c : calls) EXPECT_GE(c.linear, 0) << "relayed an ignored command";
  EXPECT_DOUBLE_EQ(calls.back().linear, 0.25);
}

std::vector<Record> RecordsOf(const dds::Sample<erz_fleet_EpisodeChunk>& c) {
  const auto bytes = dds::View(c->payload);
  return ParseChunk(
      std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()));
}

TEST_F(AgentTest, RecordsTheSessionAndDeletesChunksOnlyWhenAcked) {
  UseManualClock();
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  ASSERT_TRUE(ControlLoopRuns(agent));
  for (uint32_t seq = 1; seq <= 6; ++seq) {
    TeleopRelayed("sess-A", seq, 0.4, -0.1);
    Tick(agent);
  }
  // Telemetry and frames are recorded at their own (real) rates meanwhile.
  ASSERT_TRUE(WaitUntil(
      [&] { return agent.stats().telemetry_records >= 5 && agent.stats().frame_records >= 3; },
      5000ms));
  // The session ends 1 s after the last command; its chunk is sealed and sent (the clock stands
  // still from then on, so that the ack timeout counts from the send).
  const double t_last = manual_->UnixS() - 0.1;
  for (int i = 0; i < 20 && Spool::ReadStatus(dir_ / "spool").chunks_pending == 0; ++i) {
    Tick(agent);
  }
  EXPECT_GE(manual_->UnixS() - t_last, 1.0 - 1e-6) << "sealed before the session ended";
  auto chunk = fleet_.NextChunk(4000ms);
  ASSERT_TRUE(chunk.has_value());
  const std::string episode(dds::View((*chunk)->episode_id));
  EXPECT_EQ(dds::View((*chunk)->robot_id), "rover-7");
  EXPECT_EQ((*chunk)->seq, 0u);
  EXPECT_TRUE((*chunk)->last);
  EXPECT_EQ((*chunk)->total_chunks, 1u);
  EXPECT_EQ(std::string(dds::View((*chunk)->sha256)).size(), 64u);
  const auto records = RecordsOf(*chunk);
  ASSERT_GE(records.size(), 3u);
  EXPECT_EQ(records.front().type, RecordType::kChunkHeader);
  const Json header = Json::parse(records.front().payload);
  EXPECT_EQ(header["meta"]["session_id"], "sess-A");
  EXPECT_EQ(header["meta"]["robot_id"], "rover-7");
  EXPECT_EQ(header["meta"]["source"], "teleop");
  int controls = 0, telemetry = 0, frames = 0;
  std::set<uint32_t> seqs;
  for (const Record& r : records) {
    if (r.type == RecordType::kControl) {
      const Json j = Json::parse(r.payload);
      EXPECT_EQ(j["session_id"], "sess-A");
      EXPECT_LE(j["sent_unix_s"].get<double>(), j["applied_unix_s"].get<double>());
      EXPECT_DOUBLE_EQ(r.t_unix_s, j["applied_unix_s"].get<double>());
      if (j["linear"].get<double>() != 0) {
        EXPECT_DOUBLE_EQ(j["linear"].get<double>(), 0.4);
        seqs.insert(j["seq"].get<uint32_t>());
      }
      ++controls;
    } else if (r.type == RecordType::kTelemetry) {
      const Json j = Json::parse(r.payload);
      EXPECT_EQ(j["battery"], 87);
      ++telemetry;
    } else if (r.type == RecordType::kFrame) {
      const cv::Mat img = cv::imdecode(cv::Mat(1, static_cast<int>(r.payload.size()), CV_8UC1,
                                               const_cast<char*>(r.payload.data())),
                                       cv::IMREAD_COLOR);
      EXPECT_EQ(img.cols, 320);
      EXPECT_EQ(img.rows, 180);
      ++frames;
    }
  }
  EXPECT_EQ(seqs, (std::set<uint32_t>{1, 2, 3, 4, 5, 6}));
  EXPECT_GE(controls, 6);
  EXPECT_GE(telemetry, 5);
  EXPECT_GE(frames, 3);
  EXPECT_EQ(records.back().type, RecordType::kEpisodeEnd);
  EXPECT_EQ(Json::parse(records.back().payload)["reason"], "silence");

  // Unacked: still pending, and resent after the ack timeout (1 s), not before.
  EXPECT_EQ(Spool::ReadStatus(dir_ / "spool").chunks_pending, 1);
  manual_->Advance(0.9);
  EXPECT_FALSE(fleet_.NextChunk(300ms).has_value()) << "resent before the ack timeout";
  manual_->Advance(0.15);
  auto resent = fleet_.NextChunk(2500ms);
  ASSERT_TRUE(resent.has_value()) << "an unacked chunk was not resent";
  EXPECT_EQ(dds::View((*resent)->episode_id), episode);

  // Rejected: kept, and sent again after the backoff (0.3 s), not before.
  fleet_.Ack("rover-7", episode, 0, erz_fleet_CHUNK_REJECTED);
  ASSERT_TRUE(WaitUntil([&] { return agent.stats().chunks_rejected >= 1; }, 2000ms));
  EXPECT_FALSE(fleet_.NextChunk(300ms).has_value()) << "retried before the backoff";
  manual_->Advance(0.35);
  auto retried = fleet_.NextChunk(2000ms);
  ASSERT_TRUE(retried.has_value());
  EXPECT_EQ(Spool::ReadStatus(dir_ / "spool").chunks_pending, 1);
  EXPECT_GE(agent.stats().chunks_rejected, 1);

  // An ack for another robot changes nothing: once a rejection written after it is counted, it
  // has been handled (one writer, in order) and the chunk is still there. An accepted ack
  // deletes the chunk.
  fleet_.Ack("rover-8", episode, 0, erz_fleet_CHUNK_ACCEPTED);
  fleet_.Ack("rover-7", episode, 0, erz_fleet_CHUNK_REJECTED);
  ASSERT_TRUE(WaitUntil([&] { return agent.stats().chunks_rejected >= 2; }, 2000ms));
  EXPECT_EQ(Spool::ReadStatus(dir_ / "spool").chunks_pending, 1);
  EXPECT_EQ(agent.stats().chunks_acked, 0);
  fleet_.Ack("rover-7", episode, 0, erz_fleet_CHUNK_ACCEPTED);
  // (Deleted, then counted.)
  EXPECT_TRUE(WaitUntil(
      [&] {
        return Spool::ReadStatus(dir_ / "spool").chunks_pending == 0 &&
               agent.stats().chunks_acked >= 1;
      },
      2000ms));
  const SpoolStatus st = Spool::ReadStatus(dir_ / "spool");
  EXPECT_EQ(st.chunks_pending, 0);
  EXPECT_EQ(st.episodes_recorded, 1);
  // Counted as ingest stores the episode: samples (control + telemetry) apart from frames.
  EXPECT_EQ(st.samples_recorded, controls + telemetry);
  EXPECT_EQ(st.frames_recorded, frames);
  EXPECT_EQ(agent.stats().chunks_acked, 1);
}

TEST_F(AgentTest, NewSessionEndsTheEpisodeAndShutdownEndsTheOpenOne) {
  {
    Agent agent(Options());
    agent.Start();
    ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
    fleet_.Teleop("rover-7", "first", 1, 0.3, 0);
    ASSERT_TRUE(WaitUntil([&] { return agent.stats().episodes_started == 1; }, 2000ms));
    fleet_.Teleop("rover-7", "second", 1, 0.3, 0);
    ASSERT_TRUE(WaitUntil([&] { return agent.stats().episodes_started == 2; }, 2000ms));
    agent.Stop();
    EXPECT_EQ(agent.stats().episodes_started, 2);
  }
  EXPECT_DOUBLE_EQ(sdk_.controls().back().linear, 0);  // stopped on shutdown
  const SpoolStatus st = Spool::ReadStatus(dir_ / "spool");
  EXPECT_EQ(st.episodes_recorded, 2);
  EXPECT_EQ(st.chunks_pending, 2);
  EXPECT_EQ(st.open_episode, "");
}

TEST_F(AgentTest, SendsChunksLeftByAnEarlierRun) {
  {
    Spool spool(dir_ / "spool");
    spool.BeginEpisode("old-episode", {{"robot_id", "rover-7"},
                                       {"session_id", "x"},
                                       {"started_unix_s", 1.0},
                                       {"source", "teleop"}});
    spool.Append(RecordType::kControl, 2.0, R"({"seq":1})");
    // Destroyed with the episode open, as after a crash.
  }
  Agent agent(Options());
  agent.Start();
  auto chunk = fleet_.NextChunk(4000ms);
  ASSERT_TRUE(chunk.has_value());
  EXPECT_EQ(dds::View((*chunk)->episode_id), "old-episode");
  EXPECT_TRUE((*chunk)->last);
  const auto records = RecordsOf(*chunk);
  ASSERT_FALSE(records.empty());
  EXPECT_EQ(records.back().type, RecordType::kEpisodeEnd);
  EXPECT_TRUE(Json::parse(records.back().payload).value("interrupted", false));
  fleet_.Ack("rover-7", "old-episode", 0, erz_fleet_CHUNK_DUPLICATE);
  EXPECT_TRUE(
      WaitUntil([&] { return Spool::ReadStatus(dir_ / "spool").chunks_pending == 0; }, 2000ms));
}

TEST_F(AgentTest, PublishesRobotState) {
  sdk_.Set("orientation", 90.0);  // compass east
  Agent agent(Options());
  agent.Start();
  auto next_state = [&]() -> std::optional<dds::Sample<erz_fleet_RobotState>> {
    for (int i = 0; i < 100; ++i) {
      auto got = fleet_.states.Take();
      if (!got.empty()) return std::move(got.back());
      fleet_.states.WaitForData(30ms);
    }
    return std::nullopt;
  };
  auto s = next_state();
  ASSERT_TRUE(s.has_value());
  EXPECT_EQ(dds::View((*s)->robot_id), "rover-7");
  EXPECT_NEAR((*s)->heading_rad, geo::CompassDegToEnuRad(90.0), 1e-9);
  EXPECT_NEAR((*s)->heading_rad, 0.0, 1e-9);
  EXPECT_EQ((*s)->fix, erz_fleet_FIX_GPS);
  EXPECT_DOUBLE_EQ((*s)->lat_deg, 37.77);
  EXPECT_DOUBLE_EQ((*s)->battery_pct, 87);
  EXPECT_EQ((*s)->mode, erz_fleet_MODE_IDLE);

  sdk_.Set("latitude", 1000);
  sdk_.Set("longitude", 1000);
  sdk_.Set("orientation", 0.0);  // north
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  fleet_.Teleop("rover-7", "s", 1, 0.1, 0);
  bool seen = false;
  for (int i = 0; i < 20 && !seen; ++i) {
    s = next_state();
    ASSERT_TRUE(s.has_value());
    seen = (*s)->fix == erz_fleet_FIX_NONE && (*s)->mode == erz_fleet_MODE_TELEOP;
  }
  EXPECT_TRUE(seen) << "no state with the no-fix sentinel and teleop mode";
  EXPECT_NEAR((*s)->heading_rad, std::numbers::pi / 2, 1e-9);
}

// What the main feeds systemd's watchdog from (services/edge-agent/main.cc): the control loop
// itself calls it, pass after pass, on its one thread.
TEST_F(AgentTest, CallsOnControlPassFromItsControlLoop) {
  std::mutex mu;
  std::set<std::thread::id> threads;
  int passes = 0;
  AgentOptions o = Options();
  o.on_control_pass = [&] {
    std::lock_guard<std::mutex> lock(mu);
    threads.insert(std::this_thread::get_id());
    ++passes;
  };
  Agent agent(o);
  agent.Start();
  ASSERT_TRUE(ControlLoopRuns(agent));
  EXPECT_TRUE(WaitUntil(
      [&] {
        std::lock_guard<std::mutex> lock(mu);
        return passes >= 5;
      },
      5000ms))
      << "the control loop did not call on_control_pass on its passes";
  agent.Stop();
  std::lock_guard<std::mutex> lock(mu);
  EXPECT_EQ(threads.size(), 1u) << "called from more than the control thread";
  EXPECT_EQ(threads.count(std::this_thread::get_id()), 0u);
}

TEST(FixQuality, FromSdkFields) {
  EXPECT_EQ(FixQualityFromSdk(1000, 1000, 90), erz_fleet_FIX_NONE);
  EXPECT_EQ(FixQualityFromSdk(48.1, 11.5, 0), erz_fleet_FIX_NONE);
  EXPECT_EQ(FixQualityFromSdk(NAN, 11.5, 80), erz_fleet_FIX_NONE);
  EXPECT_EQ(FixQualityFromSdk(48.1, 11.5, 80), erz_fleet_FIX_GPS);
}

TEST(SdkData, ReadsNumbersAndNumericStringsAndSanitizesTheRest) {
  const SdkReading moving = ReadSdkData(nlohmann::json::parse(
      R"({"battery": 87, "orientation": 90, "speed": 0.4, "gps_signal": 31,
          "latitude": "37.7749", "longitude": -122.4194})"));
  EXPECT_EQ(moving.fix, erz_fleet_FIX_GPS);
  EXPECT_DOUBLE_EQ(moving.lat_deg, 37.7749);
  EXPECT_NEAR(moving.heading_rad, 0.0, 1e-12);  // compass east is ENU 0
  EXPECT_EQ(moving.battery_pct, 87);
  EXPECT_EQ(moving.speed_mps, 0.4);
  // A battery of "nan" used to go out in RobotState as NaN (std::clamp keeps NaN); the no-fix
  // sentinel, nonsense types, a non-object.
  const SdkReading odd = ReadSdkData(nlohmann::json::parse(
      R"({"battery": "nan", "orientation": "north", "speed": "inf", "gps_signal": 50,
          "latitude": 1000, "longitude": 1000})"));
  EXPECT_EQ(odd.fix, erz_fleet_FIX_NONE);
  EXPECT_EQ(odd.lat_deg, 0);
  EXPECT_TRUE(std::isnan(odd.heading_rad));
  EXPECT_EQ(odd.battery_pct, 0);
  EXPECT_EQ(odd.speed_mps, 0);
  EXPECT_EQ(ReadSdkData(nlohmann::json::parse(R"({"battery": 250})")).battery_pct, 100);
  const SdkReading none = ReadSdkData(nlohmann::json::parse("[1, 2]"));
  EXPECT_EQ(none.fix, erz_fleet_FIX_NONE);
  EXPECT_EQ(none.battery_pct, 0);
}

TEST(AgentOptionsCheck, RejectsMissingRequiredOptions) {
  AgentOptions o;
  EXPECT_THROW(Agent{o}, std::invalid_argument);
  o.robot_id = "r";
  o.sdk_url = "http://127.0.0.1:1";
  EXPECT_THROW(Agent{o}, std::invalid_argument);  // no spool
}

}  // namespace
}  // namespace erz::edge::agent_test
