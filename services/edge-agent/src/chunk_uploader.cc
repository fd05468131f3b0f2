// The upload bookkeeping (edge/chunk_uploader.h).
#include "edge/chunk_uploader.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace erz::edge {

ChunkUploader::ChunkUploader(UploaderOptions options) : options_(options) {
  const auto positive = [](double v, const char* name) {
    if (!(v > 0) || !std::isfinite(v)) {
      throw std::invalid_argument(std::string("ChunkUploader: ") + name + " must be positive");
    }
  };
  positive(options_.ack_timeout_s, "ack_timeout_s");
  positive(options_.retry_backoff_s, "retry_backoff_s");
  positive(options_.max_backoff_s, "max_backoff_s");
  if (options_.max_backoff_s < options_.retry_backoff_s) {
    throw std::invalid_argument("ChunkUploader: max_backoff_s must not be below retry_backoff_s");
  }
  if (options_.max_chunks_in_flight <= 0) {
    throw std::invalid_argument("ChunkUploader: max_chunks_in_flight must be positive");
  }
}

bool ChunkUploader::InFlight(const Tracked& t, double now_s) const {
  return t.sent_s >= 0 && now_s - t.sent_s < options_.ack_timeout_s;
}

int ChunkUploader::in_flight(double now_s) const {
  return static_cast<int>(std::count_if(tracked_.begin(), tracked_.end(), [&](const auto& kv) {
    return InFlight(kv.second, now_s);
  }));
}

std::vector<ChunkUploader::Due> ChunkUploader::DueNow(const std::vector<SealedChunk>& pending,
                                                      bool ingest_listens, double now_s) {
  std::map<std::pair<std::string, std::uint32_t>, Tracked> kept;
  for (const SealedChunk& c : pending) {
    const auto key = std::make_pair(c.episode_id, c.seq);
    const auto it = tracked_.find(key);
    kept[key] = it == tracked_.end() ? Tracked{} : it->second;
  }
  tracked_.swap(kept);
  std::vector<Due> due;
  if (!ingest_listens) {
    for (auto& [key, t] : tracked_) t.sent_s = -1;  // sent again once ingest is there
    return due;
  }
  int flying = in_flight(now_s);
  for (const SealedChunk& c : pending) {
    if (flying >= options_.max_chunks_in_flight) break;
    const Tracked& t = tracked_[{c.episode_id, c.seq}];
    if (InFlight(t, now_s) || now_s < t.retry_at_s) continue;
    due.push_back({c, t.sent_s >= 0});
    ++flying;
  }
  return due;
}

void ChunkUploader::Sent(const SealedChunk& chunk, double now_s) {
  Tracked& t = tracked_[{chunk.episode_id, chunk.seq}];
  t.sent_s = now_s;
  if (t.first_sent_s < 0) t.first_sent_s = now_s;
}

std::optional<double> ChunkUploader::UploadSeconds(const std::string& episode_id,
                                                   std::uint32_t seq, double now_s) const {
  const auto it = tracked_.find({episode_id, seq});
  if (it == tracked_.end() || it->second.first_sent_s < 0) return std::nullopt;
  return now_s - it->second.first_sent_s;
}

double ChunkUploader::OnAck(const std::string& episode_id, std::uint32_t seq, bool accepted,
                            double now_s) {
  const auto key = std::make_pair(episode_id, seq);
  if (accepted) {
    tracked_.erase(key);
    return 0;
  }
  Tracked& t = tracked_[key];
  t.sent_s = -1;
  t.backoff_s = t.backoff_s <= 0 ? options_.retry_backoff_s
                                 : std::min(2 * t.backoff_s, options_.max_backoff_s);
  t.retry_at_s = now_s + t.backoff_s;
  return t.backoff_s;
}

}  // namespace erz::edge
