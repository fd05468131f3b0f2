// Integration test of build/bin/ingest: a test process plays the edge agent (chunks recorded by a
// real Spool, a window of unacked chunks on the DDS chunk topic), ingest is killed with SIGKILL
// mid-stream and restarted on the same data directory, the agent resends what was not acked
// (and some acked chunks again), and the store then holds every sample exactly once in a
// complete episode. Ingest's own DDS config is loopback.xml with a 1 s lease, so that the
// killed reader is forgotten quickly.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <thread>

#include "../services/ingest/test/test_episode.h"
#include "child_process.h"
#include "common/dds.h"
#include "storage/store.h"

namespace erz::it::ingest_test {
namespace {

using namespace std::chrono_literals;
namespace fs = std::filesystem;
namespace it = erz::ingest::testing;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;

const std::string kIngest = std::string(ERZ_BIN_DIR) + "/ingest";

std::string Tag() {
  std::random_device rd;
  return "it-ingest-" + std::to_string(::getpid()) + "-" + std::to_string(rd() % 1000000);
}

// Starts build/bin/ingest on `data` with the DDS config `dds_config` and the discovery tag `tag`;
// its stdout and stderr go to the test's log.
void StartIngest(ChildProcess& ingest, const fs::path& data, const fs::path& dds_config,
                 const std::string& tag) {
  ChildOptions options;
  options.env = {{"ERZ_DDS_TAG", tag}};
  options.unset_env = {"CYCLONEDDS_URI"};
  ingest.Start({kIngest, "--data", data.string(), "--dds-config", dds_config.string()}, options);
}

erz::dds::Owned<erz_fleet_EpisodeChunk> ToSample(const erz::ingest::IncomingChunk& c) {
  erz::dds::Owned<erz_fleet_EpisodeChunk> s;
  erz::dds::Assign(s->robot_id, c.robot_id);
  erz::dds::Assign(s->episode_id, c.episode_id);
  s->seq = c.seq;
  s->total_chunks = c.total_chunks;
  s->last = c.last;
  erz::dds::Assign(s->sha256, c.sha256);
  erz::dds::Assign(s->payload, c.payload);
  return s;
}

TEST(IngestProcessTest, SurvivesKillNineMidStreamWithoutLossOrDuplicates) {
  it::TempDir dir;
  it::Expected expected;
  it::EpisodeSpec spec;
  spec.ticks = 600;
  spec.max_chunk_bytes = 32 * 1024;
  spec.frame_filler_bytes = 3000;
  const auto chunks = it::RecordEpisode(dir.path() / "spool", spec, &expected);
  ASSERT_GT(chunks.size(), 30u);

  // loopback.xml with a short lease.
  std::stringstream xml;
  xml << std::ifstream(fs::path(ERZ_SOURCE_DIR) / "deploy/dds/loopback.xml").rdbuf();
  std::string config = xml.str();
  const auto at = config.find("<Discovery>");
  ASSERT_NE(at, std::string::npos);
  config.insert(at + 11, "<LeaseDuration>1s</LeaseDuration>");
  const fs::path config_file = dir.path() / "dds.xml";
  std::ofstream(config_file) << config;
  const std::string tag = Tag();
  const fs::path data = dir.path() / "data";

  ChildProcess ingest;
  StartIngest(ingest, data, config_file, tag);
  erz::dds::Participant participant(
      {.domain_id = 0, .config = erz::dds::CycloneUri(config_file, tag)});
  erz::dds::Writer<erz_fleet_EpisodeChunk> writer(participant, erz::dds::ForRobot{spec.robot_id});
  erz::dds::Reader<erz_fleet_ChunkAck> acks(participant);
  ASSERT_TRUE(writer.WaitForReaders(1, 10s)) << "ingest did not subscribe";
  // ingest makes its ack writer for a robot (in its partition) once the robot's chunk writer
  // matched, before any chunk.
  ASSERT_TRUE(acks.WaitForWriters(1, 10s));

  std::set<std::uint32_t> acked;  // seqs acked (accepted or duplicate)
  std::map<erz_fleet_ChunkStatus, int> statuses;
  auto send = [&](std::size_t i) {
    writer.Write(*ToSample(it::ToIncoming(chunks[i].first, chunks[i].second, spec.robot_id)));
  };
  auto drain = [&](std::chrono::milliseconds wait) {
    if (!acks.WaitForData(wait)) return;
    for (auto& a : acks.Take()) {
      EXPECT_NE(a->status, erz_fleet_CHUNK_REJECTED) << erz::dds::View(a->reason);
      ++statuses[a->status];
      acked.insert(a->seq);
    }
  };

  // Phase 1: an agent-like window of 6 unacked chunks; kill ingest after a third is acked.
  const std::size_t kill_after = chunks.size() / 3;
  std::size_t next = 0;
  const auto phase1_until = std::chrono::steady_clock::now() + 15s;
  while (acked.size() < kill_after && std::chrono::steady_clock::now() < phase1_until) {
    while (next < chunks.size() && next < acked.size() + 6) send(next++);
    drain(50ms);
  }
  ASSERT_GE(acked.size(), kill_after);
  ingest.Kill9();
  const std::set<std::uint32_t> acked_before_kill = acked;
  ASSERT_LT(acked_before_kill.size(), chunks.size());

  // Phase 2: restart; once the dead reader's lease has run out, resend everything not acked,
  // plus a few that were acked (their acks might have been lost too, as far as an agent knows).
  StartIngest(ingest, data, config_file, tag);
  std::this_thread::sleep_for(1500ms);
  ASSERT_TRUE(writer.WaitForReaders(1, 10s));
  // ingest makes its ack writer for a robot (in its partition) once the robot's chunk writer
  // matched, before any chunk.
  ASSERT_TRUE(acks.WaitForWriters(1, 10s));
  statuses.clear();
  int resent_acked = 0;
  for (std::uint32_t s : acked_before_kill) {
    if (resent_acked++ < 4) send(s);
  }
  std::size_t cursor = 0;
  const auto phase2_until = std::chrono::steady_clock::now() + 20s;
  std::set<std::uint32_t> in_flight;
  while (acked.size() < chunks.size() && std::chrono::steady_clock::now() < phase2_until) {
    for (auto s : acked) in_flight.erase(s);
    while (cursor < chunks.size() && in_flight.size() < 6) {
      if (!acked.count(chunks[cursor].first.seq)) {
        send(cursor);
        in_flight.insert(chunks[cursor].first.seq);
      }
      ++cursor;
    }
    drain(50ms);
  }
  ASSERT_EQ(acked.size(), chunks.size());
  // The resent acked chunks (and any stored before the kill whose ack was lost) are duplicates.
  while (statuses[erz_fleet_CHUNK_DUPLICATE] < 4) {
    const int before = statuses[erz_fleet_CHUNK_DUPLICATE];
    drain(500ms);
    if (statuses[erz_fleet_CHUNK_DUPLICATE] == before) break;
  }
  EXPECT_GE(statuses[erz_fleet_CHUNK_DUPLICATE], 4);
  EXPECT_EQ(statuses[erz_fleet_CHUNK_REJECTED], 0);
  EXPECT_EQ(ingest.Terminate(5s), 0) << "ingest did not stop cleanly on SIGTERM";

  auto store = erz::storage::OpenStore(data);
  const auto e = store->GetEpisode(spec.episode_id);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->status, "complete");
  EXPECT_EQ(e->robot_id, spec.robot_id);
  EXPECT_EQ(store->ListChunks(spec.episode_id).size(), chunks.size());
  EXPECT_EQ(e->n_samples, expected.control + expected.telemetry);
  EXPECT_EQ(e->n_frames, expected.frames);
  const auto control = store->ReadControl(spec.episode_id);
  EXPECT_EQ(static_cast<std::int64_t>(control.size()), expected.control);
  std::set<double> sent;
  for (const auto& c : control) sent.insert(c.sent_unix_s);
  EXPECT_EQ(sent.size(), control.size()) << "a control sample was stored twice";
  EXPECT_EQ(static_cast<std::int64_t>(store->ReadGps(spec.episode_id).size()), expected.telemetry);
  const auto imu = store->ReadImu(spec.episode_id);
  std::set<double> accel_t;
  std::int64_t accel = 0;
  for (const auto& s : imu) {
    if (s.kind != "accel") continue;
    ++accel;
    accel_t.insert(s.t_unix_s);
  }
  EXPECT_EQ(accel, expected.accel);
  EXPECT_EQ(static_cast<std::int64_t>(accel_t.size()), accel);
  EXPECT_EQ(static_cast<std::int64_t>(store->ReadFrames(spec.episode_id).size()), expected.frames);
  const auto work = store->ListPipelineWork(spec.episode_id);
  ASSERT_EQ(work.size(), 1u);
  EXPECT_EQ(work[0].stage, "filter");
  EXPECT_EQ(work[0].state, "queued");
}

}  // namespace
}  // namespace erz::it::ingest_test
