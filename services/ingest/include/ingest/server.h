// The DDS side of ingest: takes EpisodeChunk samples, hands what is queued (up to
// ServerOptions::max_batch) to an Ingestor as one group commit (Ingestor::HandleBatch) and then
// publishes a ChunkAck for every chunk that was accepted, a duplicate or rejected (none for
// kFailed: the store failed and the agent will resend).
//
//   erz::dds::Participant participant({.config = erz::dds::CycloneUri(file, tag)});
//   erz::ingest::Ingestor ingestor(*store);
//   erz::ingest::Server server(participant, ingestor);
//   server.Run(stop);  // until stop becomes true
//
// Thread safety: Run on one thread; `stop` may be set from any thread. The Participant and the
// Ingestor must outlive the Server.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <mutex>
#include <span>
#include <vector>

#include "common/dds.h"
#include "ingest/ingestor.h"

namespace erz::ingest {

struct ServerStats {
  std::int64_t accepted = 0;
  std::int64_t duplicate = 0;
  std::int64_t rejected = 0;
  std::int64_t failed = 0;
  std::int64_t episodes_completed = 0;
  std::int64_t payload_bytes = 0;  // of accepted chunks
};

struct ServerOptions {
  // The most chunks one group commit takes (each up to 1 MiB, all in memory at once). More
  // waiting chunks make bigger batches, up to this, so the syncs per chunk fall with the load.
  std::size_t max_batch = 32;
};

class Server {
 public:
  // Creates the chunk reader and the ack writer on `participant`. Throws dds::DdsError, and
  // std::invalid_argument when options.max_batch is 0.
  Server(const dds::Participant& participant, Ingestor& ingestor, ServerOptions options = {});

  // Serves until `stop` is true (checked at least every `poll`), on two threads: a second one
  // takes and checks (hashes and decodes) the chunks that came in while this one makes a batch
  // durable and acks it, and each batch is everything checked meanwhile (up to max_batch).
  // Chunks taken before the stop are still stored and acked before it returns. Throws dds::DdsError when
  // taking samples fails; an ack that cannot be written is logged and dropped (the agent
  // resends the chunk and gets a duplicate ack). `on_pass`, when set, is called on this thread
  // after every pass of the loop (at least every `poll`; the main feeds systemd's watchdog from
  // it); it must not throw.
  void Run(const std::atomic<bool>& stop,
           std::chrono::milliseconds poll = std::chrono::milliseconds(100),
           const std::function<void()>& on_pass = {});
  // Handles what is waiting now, without blocking; returns how many chunks it handled. First,
  // when the robots' chunk writers changed, makes the ack writer of every robot that has one
  // (so that an agent discovers its ack writer before the first ack instead of missing it and
  // resending the chunk).
  int Poll();

  // A copy of the counts so far; thread-safe (metrics read it while Run serves).
  ServerStats stats() const {
    std::lock_guard lock(stats_mu_);
    return stats_;
  }

 private:
  Ingestor& ingestor_;
  ServerOptions options_;
  dds::Reader<erz_fleet_EpisodeChunk> chunks_;
  dds::Writer<erz_fleet_ChunkAck> acks_;  // fleet-wide: a DDS writer per robot's partition
  struct Checked;
  // When the robots' chunk writers changed: an ack writer made for every robot that has one.
  void CatchUpAckWriters();
  // Counts the results and publishes the acks (none for kFailed).
  void Acknowledge(std::span<const IncomingChunk> batch, const std::vector<IngestResult>& results);

  uint32_t chunk_writers_seen_ = 0;       // chunks_.MatchedWriters() when acks_ last caught up
  mutable std::mutex stats_mu_;
  ServerStats stats_;  // guarded by stats_mu_
};

}  // namespace erz::ingest
