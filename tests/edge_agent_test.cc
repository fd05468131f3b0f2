// Integration test of the edge-agent binary with a simulated rover: build/bin/erz-sim (one rover,
// random port base) and build/bin/edge-agent run as processes; this test plays the fleet over
// DDS (its own discovery Tag): it drives the rover with TeleopCommands, checks the rover moved
// and then stopped on silence (the agent's dead-man, faster than the SDK's own 3 s watchdog),
// receives the episode's chunks and checks their records, acks them and reads the spool status
// from `edge-agent status --json`; and it kills the agent with SIGKILL mid-session and checks
// the restarted agent sends the interrupted episode.
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <optional>
#include <random>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "child_process.h"
#include "common/dds.h"
#include "common/http.h"
#include "edge/spool.h"
#include "it_env.h"
#include "storage/blob_store.h"
#include "test_ports.h"

namespace erz::it::edge_agent_test {
namespace {

using namespace std::chrono_literals;
namespace dds = erz::dds;
namespace http = erz::http;
namespace storage = erz::storage;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;
using erz::testing::kLoopback;
using erz::testing::UniqueTag;
using erz::testing::UnixNow;

// The processes' stdout on a pipe (stderr shows in the test log), without the test's own
// CYCLONEDDS_URI, and with `env` added.
ChildOptions ProcOptions(std::map<std::string, std::string> env = {}) {
  ChildOptions options;
  options.env = std::move(env);
  options.unset_env = {"CYCLONEDDS_URI"};
  options.capture_stdout = true;
  return options;
}

std::string RunCapture(const std::string& command) {
  std::string out;
  FILE* f = ::popen(command.c_str(), "r");
  if (f == nullptr) return out;
  char buf[4096];
  std::size_t n = 0;
  while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) out.append(buf, n);
  ::pclose(f);
  return out;
}

// One simulated rover, an edge agent beside it, and the fleet's side of DDS in this process.
class EdgeAgentIntegration : public ::testing::Test {
 protected:
  void SetUp() override {
    std::mt19937 rng(std::random_device{}());
    dir_ = fs::temp_directory_path() /
           ("edge-it-" + std::to_string(::getpid()) + "-" + std::to_string(rng()));
    fs::create_directories(dir_);
    sim_.emplace(std::vector<std::string>{std::string(ERZ_BIN_DIR) + "/erz-sim", "--rovers", "1",
                                          "--http-port-base", "0", "--seed", "5",
                                          "--front-size", "640x360", "--log-level", "warn"},
                 ProcOptions());
    std::string out;
    ASSERT_TRUE(sim_->WaitForLine("erz-sim ready", 30s, &out)) << out;
    ports_ = erz::testing::ParseSimPorts(out);
    participant_.emplace(dds::ParticipantOptions{0, dds::CycloneUri(kLoopback, tag_)});
    teleop_.emplace(*participant_, dds::ForRobot{"rover-0"});
    chunks_.emplace(*participant_);
    acks_.emplace(*participant_, dds::ForRobot{"rover-0"});
  }
  void TearDown() override {
    agent_.reset();
    sim_.reset();
    fs::remove_all(dir_);
  }

  void StartAgent() {
    agent_.emplace(
        std::vector<std::string>{std::string(ERZ_BIN_DIR) + "/edge-agent", "--robot-id", "rover-0",
                                 "--sdk-url", ports_.RoverUrl(0),
                                 "--spool", (dir_ / "spool").string(), "--dds-config",
                                 kLoopback.string(), "--session-end-s", "2", "--log-level", "warn"},
        ProcOptions({{"ERZ_DDS_TAG", tag_}}));
    std::string out;
    ASSERT_TRUE(agent_->WaitForLine("edge-agent ready", 15s, &out)) << out;
  }

  Json Truth() {
    http::Client sim(ports_.SimUrl());
    return sim.Get("/sim/truth?rover=0").JsonBody();
  }

  // Publishes a 10 Hz command stream for `duration_s`, starting at seq `*seq`.
  void Drive(const std::string& session, uint32_t* seq, double duration_s) {
    const auto end = Clock::now() + std::chrono::duration<double>(duration_s);
    while (Clock::now() < end) {
      dds::Owned<erz_fleet_TeleopCommand> c;
      dds::Assign(c->robot_id, "rover-0");
      dds::Assign(c->session_id, session);
      c->seq = (*seq)++;
      c->sent_unix_s = UnixNow();
      c->linear = 0.8;
      c->angular = 0.0;
      teleop_->Write(*c);
      std::this_thread::sleep_for(100ms);
    }
  }

  // Receives chunks until the last chunk of an episode arrived; returns them by seq (first
  // episode seen, resends collapsed).
  std::map<uint32_t, std::string> ReceiveEpisode(double timeout_s, std::string* episode) {
    std::map<uint32_t, std::string> got;
    std::optional<uint32_t> last;
    const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
    while (Clock::now() < deadline && !(last && got.size() == *last + 1)) {
      chunks_->WaitForData(50ms);
      for (auto& s : chunks_->Take()) {
        EXPECT_EQ(dds::View(s->robot_id), "rover-0");
        if (episode->empty()) *episode = std::string(dds::View(s->episode_id));
        if (dds::View(s->episode_id) != *episode) continue;
        const auto bytes = dds::View(s->payload);
        std::string payload(reinterpret_cast<const char*>(bytes.data()), bytes.size());
        EXPECT_LE(payload.size(), dds::kMaxChunkPayloadBytes);
        EXPECT_EQ(dds::View(s->sha256), storage::Sha256Hex(payload));
        if (s->last) last = s->seq;
        got[s->seq] = std::move(payload);
      }
    }
    return got;
  }

  void AckAll(const std::string& episode, const std::map<uint32_t, std::string>& chunks) {
    for (const auto& [seq, bytes] : chunks) {
      dds::Owned<erz_fleet_ChunkAck> a;
      dds::Assign(a->robot_id, "rover-0");
      dds::Assign(a->episode_id, episode);
      a->seq = seq;
      a->status = erz_fleet_CHUNK_ACCEPTED;
      dds::Assign(a->reason, "");
      acks_->Write(*a);
    }
  }

  Json StatusJson() {
    const std::string out = RunCapture(std::string(ERZ_BIN_DIR) + "/edge-agent --spool " +
                                       (dir_ / "spool").string() + " status --json");
    try {
      return Json::parse(out);
    } catch (const std::exception&) {
      ADD_FAILURE() << "status --json printed: " << out;
      return Json::object();
    }
  }

  int64_t WaitPendingZero(double timeout_s) {
    const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
    int64_t pending = -1;
    while (Clock::now() < deadline) {
      pending = StatusJson().value("chunks_pending", int64_t{-1});
      if (pending == 0) break;
      std::this_thread::sleep_for(100ms);
    }
    return pending;
  }

  erz::testing::SimPorts ports_;
  fs::path dir_;
  std::string tag_ = UniqueTag("edge-it");
  std::optional<ChildProcess> sim_;
  std::optional<ChildProcess> agent_;
  std::optional<dds::Participant> participant_;
  std::optional<dds::Writer<erz_fleet_TeleopCommand>> teleop_;
  std::optional<dds::Reader<erz_fleet_EpisodeChunk>> chunks_;
  std::optional<dds::Writer<erz_fleet_ChunkAck>> acks_;
};

TEST_F(EdgeAgentIntegration, DrivesStopsOnSilenceRecordsAndDelivers) {
  StartAgent();
  ASSERT_TRUE(teleop_->WaitForReaders(1, 10s));
  const Json before = Truth();
  uint32_t seq = 1;
  Drive("gamer-1", &seq, 2.0);
  const Json moving = Truth();
  const double moved_m = std::hypot(moving["x_m"].get<double>() - before["x_m"].get<double>(),
                                    moving["y_m"].get<double>() - before["y_m"].get<double>());
  EXPECT_GT(moved_m, 0.2) << "the rover did not move under teleop";
  // Silence: the agent stops the rover after 0.5 s; the sim's latency is up to 1.3 s. The SDK's
  // own watchdog would only act after 3 s.
  std::this_thread::sleep_for(2200ms);
  const Json a = Truth();
  std::this_thread::sleep_for(300ms);
  const Json b = Truth();
  EXPECT_LT(std::abs(b["v_mps"].get<double>()), 0.05) << "the rover still drives on silence";
  EXPECT_LT(std::hypot(b["x_m"].get<double>() - a["x_m"].get<double>(),
                       b["y_m"].get<double>() - a["y_m"].get<double>()),
            0.03);

  // The session ends 2 s after the last command; its chunks arrive.
  std::string episode;
  const auto chunks = ReceiveEpisode(8, &episode);
  ASSERT_FALSE(chunks.empty()) << "no EpisodeChunk arrived";
  ASSERT_TRUE(chunks.count(0));
  int driving = 0, stops = 0, telemetry = 0, frames = 0;
  std::set<uint32_t> seqs;
  for (const auto& [s, bytes] : chunks) {
    for (const erz::edge::Record& r : erz::edge::ParseChunk(bytes)) {
      if (r.type == erz::edge::RecordType::kChunkHeader && s == 0) {
        const Json h = Json::parse(r.payload);
        EXPECT_EQ(h["meta"]["session_id"], "gamer-1");
        EXPECT_EQ(h["meta"]["robot_id"], "rover-0");
      } else if (r.type == erz::edge::RecordType::kControl) {
        const Json j = Json::parse(r.payload);
        EXPECT_EQ(j["session_id"], "gamer-1");
        const double sent = j["sent_unix_s"].get<double>();
        const double applied = j["applied_unix_s"].get<double>();
        EXPECT_GT(sent, 1e9);
        EXPECT_GE(applied, sent);
        EXPECT_LT(applied - sent, 5.0);
        if (j["linear"].get<double>() != 0) {
          ++driving;
          seqs.insert(j["seq"].get<uint32_t>());
        } else {
          ++stops;
        }
      } else if (r.type == erz::edge::RecordType::kTelemetry) {
        EXPECT_TRUE(Json::parse(r.payload).contains("orientation"));
        ++telemetry;
      } else if (r.type == erz::edge::RecordType::kFrame) {
        ++frames;
      }
    }
  }
  EXPECT_GE(static_cast<int>(seqs.size()), static_cast<int>(seq) - 4)
      << "commands missing from the episode";
  EXPECT_GE(driving, 15);
  EXPECT_GE(stops, 1) << "no dead-man stop recorded";
  EXPECT_GE(telemetry, 20);
  EXPECT_GE(frames, 20);

  EXPECT_GE(StatusJson().value("chunks_pending", int64_t{0}), 1);
  AckAll(episode, chunks);
  EXPECT_EQ(WaitPendingZero(3), 0);
  const Json st = StatusJson();
  EXPECT_EQ(st["episodes_recorded"], 1);
  // One word, one meaning: samples as the stored episode's n_samples, frames as its n_frames.
  EXPECT_EQ(st["samples_recorded"].get<int64_t>(), driving + stops + telemetry);
  EXPECT_EQ(st["frames_recorded"].get<int64_t>(), frames);
  EXPECT_EQ(agent_->Terminate(5s), 0);
}

TEST_F(EdgeAgentIntegration, ResendsTheInterruptedEpisodeAfterKill9) {
  StartAgent();
  ASSERT_TRUE(teleop_->WaitForReaders(1, 10s));
  uint32_t seq = 1;
  Drive("gamer-2", &seq, 1.5);
  agent_->Kill9();  // mid-session: the episode is still open
  const Json mid = StatusJson();
  EXPECT_NE(mid.value("open_episode", ""), "");
  StartAgent();
  std::string episode;
  const auto chunks = ReceiveEpisode(8, &episode);
  ASSERT_FALSE(chunks.empty()) << "the interrupted episode was not sent after the restart";
  EXPECT_EQ(episode, mid.value("open_episode", ""));
  const auto last = erz::edge::ParseChunk(chunks.rbegin()->second);
  ASSERT_FALSE(last.empty());
  EXPECT_EQ(last.back().type, erz::edge::RecordType::kEpisodeEnd);
  EXPECT_TRUE(Json::parse(last.back().payload).value("interrupted", false));
  int controls = 0;
  for (const auto& [s, bytes] : chunks) {
    for (const auto& r : erz::edge::ParseChunk(bytes)) {
      controls += r.type == erz::edge::RecordType::kControl;
    }
  }
  EXPECT_GE(controls, 8);
  AckAll(episode, chunks);
  EXPECT_EQ(WaitPendingZero(3), 0);
  EXPECT_EQ(agent_->Terminate(5s), 0);
}

}  // namespace
}  // namespace erz::it::edge_agent_test
