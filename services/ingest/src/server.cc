// The DDS loop of ingest (see ingest/server.h).
#include "ingest/server.h"

#include <spdlog/spdlog.h>

namespace erz::ingest {

Server::Server(const dds::Participant& participant, Ingestor& ingestor)
    : ingestor_(ingestor), chunks_(participant), acks_(participant) {}

void Server::Run(const std::atomic<bool>& stop, std::chrono::milliseconds poll,
                 const std::function<void()>& on_pass) {
  while (!stop.load()) {
    if (chunks_.WaitForData(poll)) Poll();
    if (on_pass) on_pass();
  }
}

int Server::Poll() {
  int handled = 0;
  for (dds::Sample<erz_fleet_EpisodeChunk>& sample : chunks_.Take(8)) {
    const erz_fleet_EpisodeChunk& c = *sample;
    const std::span<const uint8_t> bytes = dds::View(c.payload);
    IncomingChunk in{
        .robot_id = std::string(dds::View(c.robot_id)),
        .episode_id = std::string(dds::View(c.episode_id)),
        .seq = c.seq,
        .total_chunks = c.total_chunks,
        .last = c.last,
        .sha256 = std::string(dds::View(c.sha256)),
        .payload = std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size())};
    const IngestResult r = ingestor_.Handle(in);
    ++handled;
    erz_fleet_ChunkStatus status = erz_fleet_CHUNK_REJECTED;
    std::unique_lock stats_lock(stats_mu_);
    switch (r.status) {
      case IngestStatus::kAccepted:
        ++stats_.accepted;
        stats_.payload_bytes += static_cast<std::int64_t>(bytes.size());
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
  return handled;
}

}  // namespace erz::ingest
