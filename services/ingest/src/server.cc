// The DDS loop of ingest (see ingest/server.h).
#include "ingest/server.h"

#include <spdlog/spdlog.h>

#include <stdexcept>
#include <string>
#include <vector>

namespace erz::ingest {

Server::Server(const dds::Participant& participant, Ingestor& ingestor, ServerOptions options)
    : ingestor_(ingestor), options_(options), chunks_(participant), acks_(participant) {
  if (options_.max_batch < 1) {
    throw std::invalid_argument("ingest::Server: max_batch must be at least 1, got " +
                                std::to_string(options_.max_batch));
  }
}

void Server::Run(const std::atomic<bool>& stop, std::chrono::milliseconds poll,
                 const std::function<void()>& on_pass) {
  while (!stop.load()) {
    chunks_.WaitForData(poll);
    Poll();
    if (on_pass) on_pass();
  }
}

int Server::Poll() {
  if (const uint32_t writers = chunks_.MatchedWriters(); writers != chunk_writers_seen_) {
    chunk_writers_seen_ = writers;
    for (const std::string& robot : chunks_.WriterRobots()) {
      try {
        acks_.AddRobot(robot);
      } catch (const std::invalid_argument& e) {  // past kMaxRobotsPerWriter: made on its ack
        spdlog::warn("no ack writer for robot '{}' ahead: {}", robot, e.what());
      }
    }
  }
  // Whatever is queued, up to max_batch, is one group commit (Ingestor::HandleBatch): the acks
  // go out once all of it is durable.
  std::vector<dds::Sample<erz_fleet_EpisodeChunk>> samples = chunks_.Take(options_.max_batch);
  std::vector<IncomingChunk> batch;
  batch.reserve(samples.size());
  for (dds::Sample<erz_fleet_EpisodeChunk>& sample : samples) {
    const erz_fleet_EpisodeChunk& c = *sample;
    const std::span<const uint8_t> bytes = dds::View(c.payload);
    batch.push_back(
        {.robot_id = std::string(dds::View(c.robot_id)),
         .episode_id = std::string(dds::View(c.episode_id)),
         .seq = c.seq,
         .total_chunks = c.total_chunks,
         .last = c.last,
         .sha256 = std::string(dds::View(c.sha256)),
         .payload = std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size())});
  }
  if (batch.empty()) return 0;
  const std::vector<IngestResult> results = ingestor_.HandleBatch(batch);
  for (std::size_t i = 0; i < batch.size(); ++i) {
    const IncomingChunk& in = batch[i];
    const IngestResult& r = results[i];
    erz_fleet_ChunkStatus status = erz_fleet_CHUNK_REJECTED;
    std::unique_lock stats_lock(stats_mu_);
    switch (r.status) {
      case IngestStatus::kAccepted:
        ++stats_.accepted;
        stats_.payload_bytes += static_cast<std::int64_t>(in.payload.size());
        status = erz_fleet_CHUNK_ACCEPTED;
        break;
      case IngestStatus::kDuplicate:
        ++stats_.duplicate;
        status = erz_fleet_CHUNK_DUPLICATE;
        break;
      case IngestStatus::kRejected:
        ++stats_.rejected;
        spdlog::warn("rejected chunk {} of episode '{}' from '{}': {}", in.seq, in.episode_id,
                     in.robot_id, r.reason);
        break;
      case IngestStatus::kFailed:
        ++stats_.failed;
        spdlog::error("chunk {} of episode '{}' from '{}' not stored, not acked: {}", in.seq,
                      in.episode_id, in.robot_id, r.reason);
        continue;
    }
    if (r.episode_completed) ++stats_.episodes_completed;
    stats_lock.unlock();
    // An empty robot_id cannot be acked (the ack is keyed by it); such a chunk only comes from
    // a writer that skipped validation, and nobody could read the ack anyway.
    if (in.robot_id.empty() || in.episode_id.empty()) continue;
    dds::Owned<erz_fleet_ChunkAck> ack;
    dds::Assign(ack->robot_id, in.robot_id);
    dds::Assign(ack->episode_id, in.episode_id);
    ack->seq = in.seq;
    ack->status = status;
    dds::Assign(ack->reason, r.reason);
    try {
      acks_.Write(*ack);
    } catch (const std::exception& e) {
      spdlog::warn("ack of chunk {} of episode '{}' not sent ({}); the agent will resend it",
                   in.seq, in.episode_id, e.what());
    }
  }
  return static_cast<int>(batch.size());
}

}  // namespace erz::ingest
