// Unit tests of the edge agent against a fake SDK (an http::Server on 127.0.0.1:0 that records
// its POST /control calls) and in-process DDS on its own discovery Tag: relay, repeat, dead-man,
// ordering, recording into the spool, chunk upload with acks, rejection and resume.
#include "edge/agent.h"

#include <gtest/gtest.h>
#include <spdlog/sinks/ringbuffer_sink.h>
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
#include "common/dds.h"
#include "common/geodesy.h"
#include "common/http.h"
#include "edge/spool.h"

namespace erz::edge {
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

  fs::path dir_;
  FakeSdk sdk_;
  FleetSide fleet_;  // owns the DDS domain: declared before (destroyed after) any Agent
};

TEST_F(AgentTest, RelaysRepeatsAndStopsOnSilence) {
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  const double t0 = UnixNow();
  for (uint32_t seq = 1; seq <= 5; ++seq) {
    fleet_.Teleop("rover-7", "s1", seq, 0.6, 0.2);
    std::this_thread::sleep_for(100ms);
  }
  const double last_cmd = UnixNow();
  // Silence: the agent repeats for up to 0.5 s, then sends 0/0.
  std::this_thread::sleep_for(1000ms);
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
  std::this_thread::sleep_for(300ms);
  const std::size_t n = sdk_.controls().size();
  std::this_thread::sleep_for(400ms);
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
  const auto sink = std::make_shared<spdlog::sinks::ringbuffer_sink_mt>(1024);
  const auto previous = spdlog::default_logger();
  auto logger = std::make_shared<spdlog::logger>("agent-test", sink);
  logger->set_level(spdlog::level::debug);
  spdlog::set_default_logger(logger);
  struct Restore {
    std::shared_ptr<spdlog::logger> logger;
    ~Restore() { spdlog::set_default_logger(logger); }
  } restore{previous};

  AgentOptions o = Options();
  o.sdk_url = "http://127.0.0.1:" + std::to_string(dead_port);
  o.sdk_startup_grace_s = 1.0;
  const auto t0 = std::chrono::steady_clock::now();
  Agent agent(o);
  agent.Start();
  const auto has = [&](spdlog::level::level_enum level, const std::string& text) {
    for (const auto& m : sink->last_raw()) {
      if (m.level == level && std::string_view(m.payload.data(), m.payload.size()).find(text) !=
                                  std::string_view::npos) {
        return true;
      }
    }
    return false;
  };
  bool warned = false;
  while (!warned && std::chrono::steady_clock::now() - t0 < 10s) {
    // Before the warning, every SDK failure was logged at debug level.
    EXPECT_FALSE(has(spdlog::level::warn, "cannot connect") &&
                 !has(spdlog::level::warn, "still not answering"));
    warned = has(spdlog::level::warn, "still not answering");
    if (!warned) std::this_thread::sleep_for(20ms);
  }
  const double waited_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  ASSERT_TRUE(warned) << "no warning once the grace passed";
  EXPECT_GE(waited_s, 1.0) << "warned within the start-up grace";
  EXPECT_TRUE(has(spdlog::level::debug, "waiting for the SDK to start"));
  agent.Stop();
}

TEST_F(AgentTest, IgnoresOtherRobotsAndOutOfOrderCommands) {
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  fleet_.Teleop("rover-7", "s1", 10, 0.5, 0);
  std::this_thread::sleep_for(50ms);
  fleet_.Teleop("rover-7", "s1", 9, -0.9, 0);  // out of order
  std::this_thread::sleep_for(50ms);
  fleet_.Teleop("rover-8", "s1", 11, -0.8, 0);  // another robot
  std::this_thread::sleep_for(50ms);
  fleet_.Teleop("rover-7", "s1", 11, 0.25, 0);
  std::this_thread::sleep_for(200ms);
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
  Agent agent(Options());
  agent.Start();
  ASSERT_TRUE(fleet_.teleop.WaitForReaders(1, 5s));
  for (uint32_t seq = 1; seq <= 6; ++seq) {
    fleet_.Teleop("rover-7", "sess-A", seq, 0.4, -0.1);
    std::this_thread::sleep_for(100ms);
  }
  // The session ends 1 s after the last command; its chunk is sealed and sent.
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

  // Unacked: still pending, and resent after the ack timeout (1 s).
  EXPECT_EQ(Spool::ReadStatus(dir_ / "spool").chunks_pending, 1);
  auto resent = fleet_.NextChunk(2500ms);
  ASSERT_TRUE(resent.has_value()) << "an unacked chunk was not resent";
  EXPECT_EQ(dds::View((*resent)->episode_id), episode);

  // Rejected: kept, and sent again after the backoff.
  fleet_.Ack("rover-7", episode, 0, erz_fleet_CHUNK_REJECTED);
  auto retried = fleet_.NextChunk(2000ms);
  ASSERT_TRUE(retried.has_value());
  EXPECT_EQ(Spool::ReadStatus(dir_ / "spool").chunks_pending, 1);
  EXPECT_GE(agent.stats().chunks_rejected, 1);

  // An ack for another robot changes nothing; an accepted ack deletes the chunk.
  fleet_.Ack("rover-8", episode, 0, erz_fleet_CHUNK_ACCEPTED);
  std::this_thread::sleep_for(200ms);
  EXPECT_EQ(Spool::ReadStatus(dir_ / "spool").chunks_pending, 1);
  fleet_.Ack("rover-7", episode, 0, erz_fleet_CHUNK_ACCEPTED);
  for (int i = 0; i < 100 && Spool::ReadStatus(dir_ / "spool").chunks_pending != 0; ++i) {
    std::this_thread::sleep_for(20ms);
  }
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
    std::this_thread::sleep_for(200ms);
    fleet_.Teleop("rover-7", "second", 1, 0.3, 0);
    std::this_thread::sleep_for(200ms);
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
  for (int i = 0; i < 100 && Spool::ReadStatus(dir_ / "spool").chunks_pending != 0; ++i) {
    std::this_thread::sleep_for(20ms);
  }
  EXPECT_EQ(Spool::ReadStatus(dir_ / "spool").chunks_pending, 0);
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

TEST(FixQuality, FromSdkFields) {
  EXPECT_EQ(FixQualityFromSdk(1000, 1000, 90), erz_fleet_FIX_NONE);
  EXPECT_EQ(FixQualityFromSdk(48.1, 11.5, 0), erz_fleet_FIX_NONE);
  EXPECT_EQ(FixQualityFromSdk(NAN, 11.5, 80), erz_fleet_FIX_NONE);
  EXPECT_EQ(FixQualityFromSdk(48.1, 11.5, 80), erz_fleet_FIX_GPS);
}

TEST(AgentOptionsCheck, RejectsMissingRequiredOptions) {
  AgentOptions o;
  EXPECT_THROW(Agent{o}, std::invalid_argument);
  o.robot_id = "r";
  o.sdk_url = "http://127.0.0.1:1";
  EXPECT_THROW(Agent{o}, std::invalid_argument);  // no spool
}

}  // namespace
}  // namespace erz::edge
