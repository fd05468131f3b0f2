// Tests of the upload bookkeeping (edge/chunk_uploader.h): time is passed in, nothing sleeps.
#include "edge/chunk_uploader.h"

#include <gtest/gtest.h>

#include <string>
#include <vector>

namespace erz::edge {
namespace {

SealedChunk Chunk(const std::string& episode, std::uint32_t seq, bool last = false) {
  return {.episode_id = episode, .seq = seq, .last = last, .size_bytes = 100, .path = {}};
}

std::vector<std::uint32_t> Seqs(const std::vector<ChunkUploader::Due>& due) {
  std::vector<std::uint32_t> out;
  for (const auto& d : due) out.push_back(d.chunk.seq);
  return out;
}

UploaderOptions Options() {
  return {.ack_timeout_s = 10, .retry_backoff_s = 1, .max_backoff_s = 4, .max_chunks_in_flight = 2};
}

// Sends everything the in-flight limit allows, oldest first, until acks make room.
TEST(ChunkUploader, OldestFirstUpToTheInFlightLimit) {
  ChunkUploader u(Options());
  const std::vector<SealedChunk> pending = {Chunk("a", 0), Chunk("a", 1), Chunk("a", 2)};
  auto due = u.DueNow(pending, true, 0);
  ASSERT_EQ(Seqs(due), (std::vector<std::uint32_t>{0, 1}));
  for (const auto& d : due) {
    EXPECT_FALSE(d.resend);
    u.Sent(d.chunk, 0);
  }
  EXPECT_EQ(u.in_flight(0), 2);
  EXPECT_TRUE(u.DueNow(pending, true, 1).empty());
  EXPECT_EQ(u.OnAck("a", 0, true, 1), 0);
  // The spool deleted chunk 0 on the ack: it is no longer pending.
  due = u.DueNow({Chunk("a", 1), Chunk("a", 2)}, true, 1);
  EXPECT_EQ(Seqs(due), (std::vector<std::uint32_t>{2}));
}

// An ack that never comes: the chunk is due again after ack_timeout_s, marked as a resend.
TEST(ChunkUploader, ALostAckSendsAgainAfterTheTimeout) {
  ChunkUploader u(Options());
  const std::vector<SealedChunk> pending = {Chunk("a", 0)};
  u.Sent(u.DueNow(pending, true, 0).at(0).chunk, 0);
  EXPECT_TRUE(u.DueNow(pending, true, 9.9).empty());
  const auto due = u.DueNow(pending, true, 10.0);
  ASSERT_EQ(due.size(), 1u);
  EXPECT_TRUE(due[0].resend);
  EXPECT_EQ(u.in_flight(10.0), 0);
}

// The upload time runs from the first send, across a lost ack's resend, to the ack.
TEST(ChunkUploader, UploadSecondsRunFromTheFirstSendAcrossResends) {
  ChunkUploader u(Options());
  const std::vector<SealedChunk> pending = {Chunk("a", 0)};
  EXPECT_FALSE(u.UploadSeconds("a", 0, 0));  // not sent yet
  u.Sent(u.DueNow(pending, true, 2).at(0).chunk, 2);
  u.Sent(u.DueNow(pending, true, 12).at(0).chunk, 12);  // the first ack was lost
  ASSERT_TRUE(u.UploadSeconds("a", 0, 12.5));
  EXPECT_DOUBLE_EQ(*u.UploadSeconds("a", 0, 12.5), 10.5);
  u.OnAck("a", 0, true, 12.5);
  EXPECT_FALSE(u.UploadSeconds("a", 0, 13));  // forgotten with its ack
}

// A rejection keeps the chunk and backs off 1, 2, 4, 4 s (doubling, capped).
TEST(ChunkUploader, RejectionsBackOffDoublingUpToTheCap) {
  ChunkUploader u(Options());
  const std::vector<SealedChunk> pending = {Chunk("a", 0)};
  double now = 0;
  for (const double expected : {1.0, 2.0, 4.0, 4.0}) {
    const auto due = u.DueNow(pending, true, now);
    ASSERT_EQ(due.size(), 1u) << "at " << now;
    u.Sent(due[0].chunk, now);
    EXPECT_EQ(u.OnAck("a", 0, false, now), expected);
    EXPECT_TRUE(u.DueNow(pending, true, now + expected - 0.01).empty());
    now += expected;
  }
}

// Without a listening ingest nothing is sent; what was in flight goes again once one listens.
TEST(ChunkUploader, NothingIsSentWhileIngestIsAway) {
  ChunkUploader u(Options());
  const std::vector<SealedChunk> pending = {Chunk("a", 0), Chunk("b", 0, true)};
  for (const auto& d : u.DueNow(pending, true, 0)) u.Sent(d.chunk, 0);
  EXPECT_TRUE(u.DueNow(pending, false, 1).empty());
  EXPECT_EQ(u.in_flight(1), 0);
  const auto due = u.DueNow(pending, true, 2);
  EXPECT_EQ(due.size(), 2u);
  for (const auto& d : due) EXPECT_FALSE(d.resend) << "lost with ingest, not timed out";
}

// Chunks that left the spool are forgotten (they do not hold in-flight slots).
TEST(ChunkUploader, ChunksNoLongerPendingAreForgotten) {
  ChunkUploader u(Options());
  for (const auto& d : u.DueNow({Chunk("a", 0), Chunk("a", 1)}, true, 0)) u.Sent(d.chunk, 0);
  const auto due = u.DueNow({Chunk("c", 0), Chunk("c", 1)}, true, 1);
  EXPECT_EQ(due.size(), 2u);
}

TEST(ChunkUploader, BadOptionsAreRefused) {
  auto with = [](auto change) {
    UploaderOptions o = Options();
    change(o);
    return o;
  };
  EXPECT_THROW(ChunkUploader(with([](auto& o) { o.ack_timeout_s = 0; })), std::invalid_argument);
  EXPECT_THROW(ChunkUploader(with([](auto& o) { o.retry_backoff_s = -1; })),
               std::invalid_argument);
  EXPECT_THROW(ChunkUploader(with([](auto& o) { o.max_backoff_s = 0.5; })), std::invalid_argument);
  EXPECT_THROW(ChunkUploader(with([](auto& o) { o.max_chunks_in_flight = 0; })),
               std::invalid_argument);
}

}  // namespace
}  // namespace erz::edge
