// The DDS loop of ingest (see ingest/server.h).
#include "ingest/server.h"

#include <spdlog/spdlog.h>

#include <condition_variable>
#include <deque>
#include <exception>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace erz::ingest {

Server::Server(const dds::Participant& participant, Ingestor& ingestor, ServerOptions options)
    : ingestor_(ingestor), options_(options), chunks_(participant), acks_(participant) {
  if (options_.max_batch < 1) {
    throw std::invalid_argument("ingest::Server: max_batch must be at least 1, got " +
                                std::to_string(options_.max_batch));
  }
}

namespace {

// The chunks of taken samples; their payloads are views into the samples.
std::vector<IncomingChunk> Incoming(std::vector<dds::Sample<erz_fleet_EpisodeChunk>>& samples) {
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
  return batch;
}

}  // namespace

// Taken chunks checked (checks 1-3) on the checking thread, waiting to be stored.
struct Server::Checked {
  std::vector<dds::Sample<erz_fleet_EpisodeChunk>> samples;  // own the payloads
  std::vector<IncomingChunk> chunks;
  Ingestor::Checked checked;
};

void Server::Run(const std::atomic<bool>& stop, std::chrono::milliseconds poll,
                 const std::function<void()>& on_pass) {
  // Two threads: one takes what is queued and hashes and decodes it (checks 1-3, Ingestor::
  // CheckBatch) while this one stores the batch before (StoreBatch: its blobs and transaction
  // made durable, then the acks). This thread then stores everything checked meanwhile as one
  // group commit, so batches stay as large as the load makes them. At most max_batch chunks
  // wait checked (then the checking thread waits, and the rest waits in DDS).
  std::mutex mu;
  std::condition_variable changed;
  std::deque<Checked> ready;  // guarded by mu
  std::size_t ready_chunks = 0;
  bool checking_done = false;
  std::exception_ptr checking_error;
  std::atomic<bool> quit{false};  // this thread is leaving (also on a throw)
  std::thread checking([&] {
    try {
      while (!stop.load() && !quit.load()) {
        std::size_t room = 0;
        {
          std::unique_lock lock(mu);
          changed.wait_for(lock, poll, [&] { return ready_chunks < options_.max_batch; });
          room = options_.max_batch - std::min(ready_chunks, options_.max_batch);
        }
        if (room == 0 || !chunks_.WaitForData(poll)) continue;
        Checked c;
        c.samples = chunks_.Take(room);
        if (c.samples.empty()) continue;
        c.chunks = Incoming(c.samples);
        c.checked = ingestor_.CheckBatch(c.chunks);
        {
          std::lock_guard lock(mu);
          ready_chunks += c.chunks.size();
          ready.push_back(std::move(c));
        }
        changed.notify_all();
      }
    } catch (...) {
      std::lock_guard lock(mu);
      checking_error = std::current_exception();
    }
    {
      std::lock_guard lock(mu);
      checking_done = true;
    }
    changed.notify_all();
  });
  const struct JoinChecking {
    std::atomic<bool>& quit;
    std::thread& thread;
    ~JoinChecking() {
      quit = true;
      thread.join();
    }
  } join_checking{quit, checking};
  while (true) {
    std::deque<Checked> batch;
    bool done = false;
    {
      std::unique_lock lock(mu);
      changed.wait_for(lock, poll, [&] { return !ready.empty() || checking_done; });
      batch.swap(ready);
      ready_chunks = 0;
      done = checking_done;
    }
    changed.notify_all();  // room to check ahead again
    CatchUpAckWriters();
    if (!batch.empty()) {
      // Everything checked meanwhile, as one batch in the order taken.
      std::vector<IncomingChunk> chunks;
      Ingestor::Checked checked = std::move(batch.front().checked);
      for (std::size_t i = 0; i < batch.size(); ++i) {
        if (i > 0) checked.Append(std::move(batch[i].checked));
        for (IncomingChunk& c : batch[i].chunks) chunks.push_back(std::move(c));
      }
      Acknowledge(chunks, ingestor_.StoreBatch(chunks, std::move(checked)));
    }
    if (on_pass) on_pass();
    if (done && batch.empty()) break;
  }
  // The checking thread has left its loop (checking_done): what it threw is rethrown here.
  if (checking_error) std::rethrow_exception(checking_error);
}

void Server::CatchUpAckWriters() {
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
}

int Server::Poll() {
  CatchUpAckWriters();
  // Whatever is queued, up to max_batch, is one group commit (Ingestor::HandleBatch): the acks
  // go out once all of it is durable.
  std::vector<dds::Sample<erz_fleet_EpisodeChunk>> samples = chunks_.Take(options_.max_batch);
  const std::vector<IncomingChunk> batch = Incoming(samples);
  if (batch.empty()) return 0;
  Acknowledge(batch, ingestor_.HandleBatch(batch));
  return static_cast<int>(batch.size());
}

void Server::Acknowledge(std::span<const IncomingChunk> batch,
                         const std::vector<IngestResult>& results) {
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
}

}  // namespace erz::ingest
