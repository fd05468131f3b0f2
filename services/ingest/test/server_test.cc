// Unit tests of the DDS loop (ingest/server.h) in one process: a writer publishes a spooled
// episode's chunks on loopback with a discovery tag unique to the test, the server stores them
// and every chunk gets its ack.
#include "ingest/server.h"

#include <gtest/gtest.h>

#include <map>
#include <thread>

#include "storage/store.h"
#include "test_episode.h"

namespace erz::ingest {
namespace {

using namespace std::chrono_literals;

std::string UniqueTag() {
  std::random_device rd;
  return "ingest-unit-" + std::to_string(::getpid()) + "-" + std::to_string(rd() % 1000000);
}

dds::Owned<erz_fleet_EpisodeChunk> ToSample(const IncomingChunk& c) {
  dds::Owned<erz_fleet_EpisodeChunk> s;
  dds::Assign(s->robot_id, c.robot_id);
  dds::Assign(s->episode_id, c.episode_id);
  s->seq = c.seq;
  s->total_chunks = c.total_chunks;
  s->last = c.last;
  dds::Assign(s->sha256, c.sha256);
  dds::Assign(s->payload, c.payload);
  return s;
}

TEST(ServerTest, AcksEveryChunkOverDdsAndStoresTheEpisode) {
  testing::TempDir dir;
  testing::Expected expected;
  const auto chunks = testing::RecordEpisode(dir.path() / "spool", {}, &expected);
  auto store = storage::OpenStore(dir.path() / "data");
  Ingestor ingestor(*store);

  dds::Participant participant(
      {.domain_id = 0,
       .config = dds::CycloneUri(std::filesystem::path(ERZ_SOURCE_DIR) / "deploy/dds/loopback.xml",
                                 UniqueTag())});
  Server server(participant, ingestor);
  std::atomic<bool> stop{false};
  std::thread serving([&] { server.Run(stop, 20ms); });

  dds::Writer<erz_fleet_EpisodeChunk> writer(participant, dds::ForRobot{"erz-1"});
  dds::Reader<erz_fleet_ChunkAck> acks(participant);
  ASSERT_TRUE(writer.WaitForReaders(1, 5s));
  // ingest makes its ack writer for a robot (in its partition) once the robot's chunk writer
  // matched, before any chunk.
  ASSERT_TRUE(acks.WaitForWriters(1, 5s));
  for (const auto& [c, bytes] : chunks)
    writer.Write(*ToSample(testing::ToIncoming(c, bytes, "erz-1")));
  // One chunk again: its second ack says duplicate.
  writer.Write(*ToSample(testing::ToIncoming(chunks[0].first, chunks[0].second, "erz-1")));
  // And one with a bad hash: rejected with a reason.
  IncomingChunk bad = testing::ToIncoming(chunks[1].first, chunks[1].second, "erz-1");
  bad.sha256 = storage::Sha256Hex("nope");
  writer.Write(*ToSample(bad));

  std::map<erz_fleet_ChunkStatus, int> by_status;
  std::string reason;
  std::size_t received = 0;
  const auto until = std::chrono::steady_clock::now() + 10s;
  while (received < chunks.size() + 2 && std::chrono::steady_clock::now() < until) {
    if (!acks.WaitForData(100ms)) continue;
    for (auto& a : acks.Take()) {
      ++received;
      ++by_status[a->status];
      EXPECT_EQ(dds::View(a->robot_id), "erz-1");
      if (a->status == erz_fleet_CHUNK_REJECTED) reason = std::string(dds::View(a->reason));
    }
  }
  stop = true;
  serving.join();
  EXPECT_EQ(by_status[erz_fleet_CHUNK_ACCEPTED], static_cast<int>(chunks.size()));
  EXPECT_EQ(by_status[erz_fleet_CHUNK_DUPLICATE], 1);
  EXPECT_EQ(by_status[erz_fleet_CHUNK_REJECTED], 1);
  EXPECT_NE(reason.find("bad sha256"), std::string::npos) << reason;
  EXPECT_EQ(server.stats().episodes_completed, 1);
  const auto e = store->GetEpisode("ep-1");
  ASSERT_TRUE(e);
  EXPECT_EQ(e->status, "complete");
  EXPECT_EQ(e->n_samples, expected.control + expected.telemetry);
  EXPECT_EQ(e->n_frames, expected.frames);
}

}  // namespace
}  // namespace erz::ingest
