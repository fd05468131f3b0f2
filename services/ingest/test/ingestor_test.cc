// Unit tests of the ingest core (ingest/ingestor.h): chunks recorded by a real edge Spool are
// stored once, in any order, and complete their episode; bad chunks are rejected and change
// nothing.
#include "ingest/ingestor.h"

#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <map>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "edge/chunk.h"
#include "storage/store.h"
#include "test_episode.h"

namespace erz::ingest {
namespace {

using testing::EpisodeSpec;
using testing::Expected;
using testing::RecordEpisode;
using testing::TempDir;
using testing::ToIncoming;

std::int64_t CountKind(const std::vector<storage::ImuSample>& imu, const std::string& kind) {
  return std::count_if(imu.begin(), imu.end(), [&](const auto& s) { return s.kind == kind; });
}

// Everything the store holds for an episode, for before/after comparisons.
struct Snapshot {
  std::size_t chunks, control, gps, imu, frames;
  std::string status;
  bool operator==(const Snapshot&) const = default;
};

class IngestorTest : public ::testing::Test {
 protected:
  void SetUp() override { store_ = storage::OpenStore(dir_.path() / "data"); }

  std::vector<std::pair<edge::SealedChunk, std::string>> Record(
      const EpisodeSpec& spec, const std::string& spool = "spool") {
    return RecordEpisode(dir_.path() / spool, spec, &expected_);
  }

  Snapshot Snap(const std::string& id) {
    const auto e = store_->GetEpisode(id);
    return {store_->ListChunks(id).size(), store_->ReadControl(id).size(),
            store_->ReadGps(id).size(),    store_->ReadImu(id).size(),
            store_->ReadFrames(id).size(), e ? e->status : "none"};
  }

  void ExpectComplete(const std::string& id, std::size_t n_chunks) {
    const auto e = store_->GetEpisode(id);
    ASSERT_TRUE(e);
    EXPECT_EQ(e->status, "complete");
    EXPECT_EQ(e->source, "teleop");
    EXPECT_EQ(e->robot_id, "erz-1");
    EXPECT_EQ(store_->ListChunks(id).size(), n_chunks);
    EXPECT_EQ(e->n_samples, expected_.control + expected_.telemetry);
    EXPECT_EQ(e->n_frames, expected_.frames);
    EXPECT_DOUBLE_EQ(e->started_unix_s, 1.7e9);
    EXPECT_NEAR(e->duration_s, 0.1 * (200 - 1) + 0.02, 1e-3);
    // ~1.11 m per second of northward motion over 19.9 s of valid fixes (geo::GpsPathLengthM of
    // their running medians).
    EXPECT_GT(e->distance_m, 15.0);
    EXPECT_LT(e->distance_m, 24.0);
    EXPECT_EQ(e->meta["distance_source"], "gps");
    EXPECT_EQ(static_cast<std::int64_t>(store_->ReadControl(id).size()), expected_.control);
    const auto gps = store_->ReadGps(id);
    EXPECT_EQ(static_cast<std::int64_t>(gps.size()), expected_.telemetry);
    EXPECT_EQ(
        std::count_if(gps.begin(), gps.end(), [](const auto& g) { return g.lat_deg == 1000; }),
        expected_.no_fix);
    const auto imu = store_->ReadImu(id);
    EXPECT_EQ(CountKind(imu, "accel"), expected_.accel);
    EXPECT_EQ(CountKind(imu, "gyro"), expected_.gyro);
    EXPECT_EQ(CountKind(imu, "mag"), expected_.mag);
    EXPECT_EQ(CountKind(imu, "compass"), expected_.compass);
    const auto frames = store_->ReadFrames(id);
    ASSERT_EQ(static_cast<std::int64_t>(frames.size()), expected_.frames);
    EXPECT_EQ(frames.front().width, 1024);
    EXPECT_EQ(frames.front().height, 576);
    // Each frame is the index_in_blob-th frame record of its chunk's payload blob (media
    // "chunk"), and that record is the JPEG of the frame's size.
    std::map<std::string, std::int64_t> seq_of_chunk;  // payload sha -> chunk seq
    for (const storage::Chunk& c : store_->ListChunks(id)) seq_of_chunk[c.sha256_hex] = c.seq;
    std::map<std::string, std::vector<std::string>> jpegs_of_chunk;
    for (const storage::Frame& f : frames) {
      EXPECT_EQ(f.media, "chunk");
      ASSERT_TRUE(seq_of_chunk.count(f.blob_sha256)) << "frame " << f.seq << ": not a chunk blob";
      EXPECT_EQ(f.seq / kFrameSeqPerChunk, seq_of_chunk[f.blob_sha256]);
      auto [it, fresh] = jpegs_of_chunk.try_emplace(f.blob_sha256);
      if (fresh) {
        ASSERT_TRUE(store_->blobs().Verify(f.blob_sha256));
        const std::vector<std::uint8_t> bytes = store_->blobs().Get(f.blob_sha256);
        for (edge::Record& r : edge::ParseChunk(std::string_view(
                 reinterpret_cast<const char*>(bytes.data()), bytes.size()))) {
          if (r.type == edge::RecordType::kFrame) it->second.push_back(std::move(r.payload));
        }
      }
      ASSERT_LT(f.index_in_blob, static_cast<std::int64_t>(it->second.size())) << f.seq;
      EXPECT_EQ(JpegSize(it->second[static_cast<std::size_t>(f.index_in_blob)]),
                std::make_pair(f.width, f.height))
          << "frame " << f.seq;
    }
    for (std::size_t i = 1; i < frames.size(); ++i) EXPECT_LT(frames[i - 1].seq, frames[i].seq);
    const auto work = store_->ListPipelineWork(id);
    ASSERT_EQ(work.size(), 1u);
    EXPECT_EQ(work[0].stage, "filter");
    EXPECT_EQ(work[0].state, "queued");
    // The first pipeline job is in the queue, once.
    int filter_jobs = 0;
    for (const auto& job : store_->ListJobs({.kind = "filter"})) {
      if (job.payload.value("episode", "") != id) continue;
      ++filter_jobs;
      EXPECT_EQ(job.state, "queued");
    }
    EXPECT_EQ(filter_jobs, 1);
  }

  TempDir dir_;
  std::unique_ptr<storage::Store> store_;
  Expected expected_;
};

TEST_F(IngestorTest, AcceptsEveryChunkInOrderAndCompletesTheEpisode) {
  const auto chunks = Record({});
  ASSERT_GT(chunks.size(), 10u);
  Ingestor ingestor(*store_);
  for (std::size_t i = 0; i < chunks.size(); ++i) {
    const IngestResult r = ingestor.Handle(ToIncoming(chunks[i].first, chunks[i].second, "erz-1"));
    ASSERT_EQ(r.status, IngestStatus::kAccepted) << "chunk " << i << ": " << r.reason;
    EXPECT_EQ(r.episode_completed, i + 1 == chunks.size());
    if (i + 1 < chunks.size()) {
      EXPECT_EQ(store_->GetEpisode("ep-1")->status, "receiving");
    }
  }
  ExpectComplete("ep-1", chunks.size());
  const auto robot = store_->GetRobot("erz-1");
  ASSERT_TRUE(robot);
  EXPECT_EQ(robot->meta["registered_by"], "ingest");
  const auto e = store_->GetEpisode("ep-1");
  EXPECT_EQ(e->meta["agent"]["session_id"], "s-1");
  // Each control sample got the wheel speeds of the nearest /data rpm record.
  for (const auto& c : store_->ReadControl("ep-1")) {
    EXPECT_FALSE(std::isnan(c.rpm[0]));
    EXPECT_NEAR(c.applied_unix_s - c.sent_unix_s, 0.02, 1e-6);
  }
  for (const auto& ch : store_->ListChunks("ep-1"))
    EXPECT_TRUE(store_->blobs().Verify(ch.sha256_hex));
}

TEST_F(IngestorTest, DuplicatesAreAckedAndStoreNothingTwice) {
  const auto chunks = Record({});
  Ingestor ingestor(*store_);
  for (std::size_t i = 0; i < chunks.size() / 2; ++i) {
    ASSERT_EQ(ingestor.Handle(ToIncoming(chunks[i].first, chunks[i].second, "erz-1")).status,
              IngestStatus::kAccepted);
  }
  const Snapshot before = Snap("ep-1");
  for (std::size_t i = 0; i < chunks.size() / 2; ++i) {
    const IngestResult r = ingestor.Handle(ToIncoming(chunks[i].first, chunks[i].second, "erz-1"));
    EXPECT_EQ(r.status, IngestStatus::kDuplicate) << r.reason;
    EXPECT_TRUE(r.reason.empty());
  }
  EXPECT_EQ(Snap("ep-1"), before);
  // A fresh Ingestor (as after a restart) sees the same duplicates.
  Ingestor restarted(*store_);
  for (const auto& [c, bytes] : chunks) restarted.Handle(ToIncoming(c, bytes, "erz-1"));
  ExpectComplete("ep-1", chunks.size());
  EXPECT_EQ(restarted.Handle(ToIncoming(chunks[0].first, chunks[0].second, "erz-1")).status,
            IngestStatus::kDuplicate);
  EXPECT_EQ(store_->ListPipelineWork("ep-1").size(), 1u);
}

class OutOfOrderTest : public IngestorTest, public ::testing::WithParamInterface<int> {};

TEST_P(OutOfOrderTest, ShuffledAndRepeatedArrivalCompletesWithTheSameRows) {
  const auto chunks = Record({});
  std::vector<std::size_t> order(chunks.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::mt19937 rng(static_cast<unsigned>(GetParam()));
  std::shuffle(order.begin(), order.end(), rng);
  // Also repeat a few, and make sure chunk 0 is not first and the last chunk is not last.
  std::swap(order[0], *std::find(order.begin(), order.end(), chunks.size() - 1));
  order.push_back(order[1]);
  order.push_back(order[2]);
  Ingestor ingestor(*store_);
  int completed = 0;
  std::set<std::size_t> seen;
  for (std::size_t i : order) {
    const IngestResult r = ingestor.Handle(ToIncoming(chunks[i].first, chunks[i].second, "erz-1"));
    const bool again = !seen.insert(i).second;
    EXPECT_EQ(r.status, again ? IngestStatus::kDuplicate : IngestStatus::kAccepted) << r.reason;
    completed += r.episode_completed ? 1 : 0;
  }
  EXPECT_EQ(completed, 1);
  ExpectComplete("ep-1", chunks.size());
}

INSTANTIATE_TEST_SUITE_P(Seeds, OutOfOrderTest, ::testing::Values(7, 11, 23, 42));

TEST_F(IngestorTest, ReverseOrderAfterARestartStillDeduplicatesTheImuOverlap) {
  const auto chunks = Record({});
  for (std::size_t i = chunks.size(); i-- > 0;) {
    Ingestor fresh(*store_);  // no cached extents: they come from the stored blobs
    ASSERT_EQ(fresh.Handle(ToIncoming(chunks[i].first, chunks[i].second, "erz-1")).status,
              IngestStatus::kAccepted);
  }
  ExpectComplete("ep-1", chunks.size());
}

TEST_F(IngestorTest, BadShaCorruptAndOversizedChunksAreRejectedAndChangeNothing) {
  const auto chunks = Record({});
  Ingestor ingestor(*store_, {.max_payload_bytes = 8192});
  ASSERT_EQ(ingestor.Handle(ToIncoming(chunks[0].first, chunks[0].second, "erz-1")).status,
            IngestStatus::kAccepted);
  const Snapshot before = Snap("ep-1");
  const auto blobs_before =
      std::distance(std::filesystem::recursive_directory_iterator(store_->blobs().root()),
                    std::filesystem::recursive_directory_iterator());

  IncomingChunk bad_sha = ToIncoming(chunks[1].first, chunks[1].second, "erz-1");
  bad_sha.sha256 = storage::Sha256Hex("something else");
  IngestResult r = ingestor.Handle(bad_sha);
  EXPECT_EQ(r.status, IngestStatus::kRejected);
  EXPECT_NE(r.reason.find("bad sha256"), std::string::npos) << r.reason;

  // A flipped byte with a matching sha256 (corrupted before hashing): the record CRC catches it.
  std::string flipped = chunks[1].second;
  flipped[flipped.size() / 2] ^= 0x20;
  r = ingestor.Handle(ToIncoming(chunks[1].first, flipped, "erz-1"));
  EXPECT_EQ(r.status, IngestStatus::kRejected);
  EXPECT_EQ(r.reason.rfind("corrupt:", 0), 0u) << r.reason;

  std::string truncated = chunks[1].second.substr(0, chunks[1].second.size() - 3);
  r = ingestor.Handle(ToIncoming(chunks[1].first, truncated, "erz-1"));
  EXPECT_EQ(r.status, IngestStatus::kRejected);
  EXPECT_NE(r.reason.find("corrupt"), std::string::npos) << r.reason;

  std::string big = chunks[1].second + std::string(8192, 'x');
  r = ingestor.Handle(ToIncoming(chunks[1].first, big, "erz-1"));
  EXPECT_EQ(r.status, IngestStatus::kRejected);
  EXPECT_NE(r.reason.find("oversized"), std::string::npos) << r.reason;

  // A whole chunk sent under another seq: the header disagrees.
  IncomingChunk wrong_seq = ToIncoming(chunks[1].first, chunks[1].second, "erz-1");
  wrong_seq.seq = 5;
  r = ingestor.Handle(wrong_seq);
  EXPECT_EQ(r.status, IngestStatus::kRejected);
  EXPECT_NE(r.reason.find("header says"), std::string::npos) << r.reason;

  IncomingChunk wrong_last = ToIncoming(chunks[1].first, chunks[1].second, "erz-1");
  wrong_last.last = true;
  r = ingestor.Handle(wrong_last);
  EXPECT_EQ(r.status, IngestStatus::kRejected);
  EXPECT_NE(r.reason.find("episode-end"), std::string::npos) << r.reason;

  IncomingChunk other_robot = ToIncoming(chunks[1].first, chunks[1].second, "erz-2");
  r = ingestor.Handle(other_robot);
  EXPECT_EQ(r.status, IngestStatus::kRejected);
  EXPECT_NE(r.reason.find("robot mismatch"), std::string::npos) << r.reason;

  EXPECT_EQ(Snap("ep-1"), before);
  EXPECT_EQ(std::distance(std::filesystem::recursive_directory_iterator(store_->blobs().root()),
                          std::filesystem::recursive_directory_iterator()),
            blobs_before);
  EXPECT_FALSE(store_->GetRobot("erz-2"));
  // The good chunk is still welcome.
  EXPECT_EQ(ingestor.Handle(ToIncoming(chunks[1].first, chunks[1].second, "erz-1")).status,
            IngestStatus::kAccepted);
}

TEST_F(IngestorTest, SameSeqWithOtherBytesIsAConflict) {
  const auto chunks = Record({});
  EpisodeSpec other;
  other.variant = 1;
  Expected ignored;
  const auto rival = RecordEpisode(dir_.path() / "spool-2", other, &ignored);
  Ingestor ingestor(*store_);
  for (std::size_t i = 0; i < 3; ++i)
    ingestor.Handle(ToIncoming(chunks[i].first, chunks[i].second, "erz-1"));
  const Snapshot before = Snap("ep-1");
  ASSERT_NE(rival[2].second, chunks[2].second);
  const IngestResult r = ingestor.Handle(ToIncoming(rival[2].first, rival[2].second, "erz-1"));
  EXPECT_EQ(r.status, IngestStatus::kRejected);
  EXPECT_EQ(r.reason.rfind("conflict:", 0), 0u) << r.reason;
  EXPECT_EQ(Snap("ep-1"), before);
}

TEST_F(IngestorTest, ChunksForACompleteEpisodeOrPastItsEndAreRejected) {
  EpisodeSpec longer;
  longer.ticks = 400;
  Expected ignored;
  const auto extra = RecordEpisode(dir_.path() / "spool-long", longer, &ignored);
  const auto chunks = Record({});
  ASSERT_GT(extra.size(), chunks.size());
  Ingestor ingestor(*store_);
  // The last chunk first: then a chunk past it is refused while the episode is still receiving.
  ASSERT_EQ(ingestor.Handle(ToIncoming(chunks.back().first, chunks.back().second, "erz-1")).status,
            IngestStatus::kAccepted);
  const auto& past = extra[chunks.size() + 1];
  IngestResult r = ingestor.Handle(ToIncoming(past.first, past.second, "erz-1"));
  EXPECT_EQ(r.status, IngestStatus::kRejected);
  EXPECT_NE(r.reason.find("past the last chunk"), std::string::npos) << r.reason;
  for (const auto& [c, bytes] : chunks) ingestor.Handle(ToIncoming(c, bytes, "erz-1"));
  ExpectComplete("ep-1", chunks.size());
  const Snapshot before = Snap("ep-1");
  r = ingestor.Handle(ToIncoming(past.first, past.second, "erz-1"));
  EXPECT_EQ(r.status, IngestStatus::kRejected);
  EXPECT_NE(r.reason.find("complete already"), std::string::npos) << r.reason;
  EXPECT_EQ(Snap("ep-1"), before);
}

TEST_F(IngestorTest, AnEpisodeInterruptedOnTheRobotCompletesAsRecorded) {
  EpisodeSpec spec;
  spec.end = false;
  const auto chunks = Record(spec);
  ASSERT_TRUE(chunks.back().first.last);
  Ingestor ingestor(*store_);
  for (const auto& [c, bytes] : chunks) {
    ASSERT_EQ(ingestor.Handle(ToIncoming(c, bytes, "erz-1")).status, IngestStatus::kAccepted);
  }
  const auto e = store_->GetEpisode("ep-1");
  EXPECT_EQ(e->status, "complete");
  EXPECT_EQ(e->n_samples, expected_.control + expected_.telemetry);
  EXPECT_EQ(e->meta["end"]["interrupted"], true);
}

TEST_F(IngestorTest, TwoEpisodesOfTwoRobotsInterleaved) {
  const auto a = Record({});
  EpisodeSpec spec_b;
  spec_b.episode_id = "ep-2";
  spec_b.robot_id = "erz-2";
  spec_b.ticks = 120;
  Expected ex_b;
  const auto b = RecordEpisode(dir_.path() / "spool-b", spec_b, &ex_b);
  Ingestor ingestor(*store_);
  for (std::size_t i = 0; i < std::max(a.size(), b.size()); ++i) {
    if (i < a.size()) {
      EXPECT_EQ(ingestor.Handle(ToIncoming(a[i].first, a[i].second, "erz-1")).status,
                IngestStatus::kAccepted);
    }
    if (i < b.size()) {
      EXPECT_EQ(ingestor.Handle(ToIncoming(b[i].first, b[i].second, "erz-2")).status,
                IngestStatus::kAccepted);
    }
  }
  ExpectComplete("ep-1", a.size());
  const auto e2 = store_->GetEpisode("ep-2");
  EXPECT_EQ(e2->status, "complete");
  EXPECT_EQ(e2->robot_id, "erz-2");
  EXPECT_EQ(e2->n_samples, ex_b.control + ex_b.telemetry);
  EXPECT_EQ(store_->ListRobots().size(), 2u);
}

TEST_F(IngestorTest, ABatchAnswersAsChunksOneByOneWould) {
  const auto chunks = Record({});
  EpisodeSpec other;
  other.variant = 1;
  Expected ignored;
  const auto rival = RecordEpisode(dir_.path() / "spool-2", other, &ignored);
  // Shuffled, the last chunk early, one chunk twice, a corrupt copy and a rival of chunk 2 (same
  // seq, other bytes) after chunk 2: all in one group commit.
  std::vector<IncomingChunk> batch;
  for (const auto& [c, bytes] : chunks) batch.push_back(ToIncoming(c, bytes, "erz-1"));
  std::mt19937 rng(5);
  std::shuffle(batch.begin(), batch.end(), rng);
  const auto at_2 =
      std::find_if(batch.begin(), batch.end(), [](const auto& c) { return c.seq == 2; });
  batch.insert(at_2 + 1, ToIncoming(rival[2].first, rival[2].second, "erz-1"));
  const IncomingChunk again = batch[0];  // never the rival, which follows seq 2
  batch.push_back(again);
  std::string flipped = chunks[4].second;
  flipped[flipped.size() / 2] ^= 0x20;
  batch.push_back(ToIncoming(chunks[4].first, flipped, "erz-1"));

  Ingestor ingestor(*store_);
  const std::vector<IngestResult> results = ingestor.HandleBatch(batch);
  ASSERT_EQ(results.size(), batch.size());
  int completed = 0;
  for (std::size_t i = 0; i < batch.size(); ++i) {
    const bool rival_chunk = batch[i].payload.data() == rival[2].second.data();
    const IngestStatus want = rival_chunk || i + 1 == batch.size() ? IngestStatus::kRejected
                              : i + 2 == batch.size()              ? IngestStatus::kDuplicate
                                                                   : IngestStatus::kAccepted;
    EXPECT_EQ(results[i].status, want)
        << "chunk " << i << " (seq " << batch[i].seq << "): " << results[i].reason;
    if (rival_chunk) {
      EXPECT_EQ(results[i].reason.rfind("conflict:", 0), 0u) << results[i].reason;
    }
    completed += results[i].episode_completed ? 1 : 0;
  }
  EXPECT_EQ(completed, 1);
  ExpectComplete("ep-1", chunks.size());
  // The rival's blobs were written before the transaction found the conflict; they are gone.
  EXPECT_FALSE(store_->blobs().Has(storage::Sha256Hex(rival[2].second)));
  // Everything again, as one batch: all duplicates.
  for (const IngestResult& r : ingestor.HandleBatch(std::span(batch).first(chunks.size() + 1))) {
    EXPECT_TRUE(r.status == IngestStatus::kDuplicate || r.status == IngestStatus::kRejected)
        << ToString(r.status);
  }
  EXPECT_EQ(store_->ListPipelineWork("ep-1").size(), 1u);
}

// A child process ingests batches and reports each acknowledged seq on a pipe the moment its
// batch returns; it is killed with SIGKILL as soon as the parent has read a few. Everything
// reported must then be stored and intact: the chunk row, its payload blob and each of its
// frames. (SIGKILL loses what is only in the process; the syncs that guard against power loss
// as well are BlobBatch's and the WAL's, which this test cannot cut the power under.)
TEST_F(IngestorTest, AnAcknowledgedBatchSurvivesKillNine) {
  EpisodeSpec spec;
  spec.ticks = 600;
  spec.frame_filler_bytes = 3000;
  spec.max_chunk_bytes = 32 * 1024;
  const auto chunks = Record(spec);
  ASSERT_GT(chunks.size(), 30u);
  const std::filesystem::path data = dir_.path() / "killed";
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    ::close(fds[0]);
    auto store = storage::OpenStore(data);
    Ingestor ingestor(*store);
    std::vector<IncomingChunk> all;
    for (const auto& [c, bytes] : chunks) all.push_back(ToIncoming(c, bytes, "erz-1"));
    for (std::size_t at = 0; at < all.size(); at += 4) {
      const auto batch = std::span(all).subspan(at, std::min<std::size_t>(4, all.size() - at));
      const auto results = ingestor.HandleBatch(batch);
      for (std::size_t i = 0; i < batch.size(); ++i) {
        if (results[i].status != IngestStatus::kAccepted) ::_exit(3);
        const std::uint32_t seq = batch[i].seq;
        if (::write(fds[1], &seq, sizeof seq) != sizeof seq) ::_exit(4);
      }
    }
    ::_exit(0);
  }
  ::close(fds[1]);
  std::set<std::uint32_t> acked;
  std::uint32_t seq = 0;
  while (acked.size() < 12 && ::read(fds[0], &seq, sizeof seq) == sizeof seq) acked.insert(seq);
  ::kill(child, SIGKILL);
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  ::close(fds[0]);
  ASSERT_EQ(acked.size(), 12u) << "the child stopped early, status " << status;
  ASSERT_TRUE(WIFSIGNALED(status)) << "the child finished before the kill: nothing was tested";

  auto store = storage::OpenStore(data);
  std::set<std::int64_t> stored;
  for (const storage::Chunk& c : store->ListChunks("ep-1")) {
    stored.insert(c.seq);
    if (acked.count(static_cast<std::uint32_t>(c.seq)) != 0) {
      EXPECT_TRUE(store->blobs().Verify(c.sha256_hex)) << "chunk " << c.seq;
    }
  }
  std::map<std::int64_t, int> frames_of;
  for (const storage::Frame& f : store->ReadFrames("ep-1")) {
    const std::int64_t chunk_seq = f.seq / kFrameSeqPerChunk;
    if (acked.count(static_cast<std::uint32_t>(chunk_seq)) == 0) continue;
    ++frames_of[chunk_seq];
    EXPECT_TRUE(store->blobs().Verify(f.blob_sha256)) << "frame " << f.seq;
  }
  for (const auto& [c, bytes] : chunks) {
    if (acked.count(c.seq) == 0) continue;
    EXPECT_TRUE(stored.count(c.seq)) << "acked chunk " << c.seq << " is not stored";
    EXPECT_EQ(frames_of[c.seq], static_cast<int>(DecodeChunk(bytes).frames.size()))
        << "acked chunk " << c.seq << " lacks frames";
  }
  // The agent sends the rest (and, not knowing, some acked ones again): the episode completes.
  Ingestor restarted(*store);
  std::vector<IncomingChunk> resent;
  for (const auto& [c, bytes] : chunks) resent.push_back(ToIncoming(c, bytes, "erz-1"));
  const std::vector<IngestResult> results = restarted.HandleBatch(resent);
  for (std::size_t i = 0; i < resent.size(); ++i) {
    EXPECT_EQ(results[i].status,
              stored.count(resent[i].seq) ? IngestStatus::kDuplicate : IngestStatus::kAccepted)
        << "chunk " << resent[i].seq << ": " << results[i].reason;
  }
  EXPECT_EQ(store->GetEpisode("ep-1")->status, "complete");
  EXPECT_EQ(static_cast<std::int64_t>(store->ReadFrames("ep-1").size()), expected_.frames);
}

}  // namespace
}  // namespace erz::ingest
