// The ingest core (see ingest/ingestor.h for the checks and what is stored).
#include "ingest/ingestor.h"

#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <exception>
#include <optional>
#include <set>
#include <thread>
#include <vector>

#include "common/clock.h"
#include "common/geodesy.h"
#include "pipeline/stages.h"

namespace erz::ingest {
namespace {

using nlohmann::json;

// A reason to reject the chunk; what() is the reason sent back in the ack.
class Rejection : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// PutChunk found the chunk after all (another writer of the same store got there first).
struct AlreadyStored {
  storage::PutChunkResult result;
};

constexpr std::size_t kMaxCachedExtents = 4096;

double MetaNumber(const json& obj, const char* key, double fallback) {
  const auto it = obj.find(key);
  return it != obj.end() && it->is_number() ? it->get<double>() : fallback;
}

// The distance a raw GPS stream says, robust to its noise (geo::GpsPathLengthM; /data repeats a
// 1 Hz fix in every answer, and a repeat is left out there). Once the smooth stage has run, the
// episode's distance is its track's length instead (pipeline::CommitStage, meta
// "distance_source").
double RobustGpsDistanceM(const std::vector<storage::GpsSample>& gps) {
  std::vector<geo::TimedFix> fixes;
  fixes.reserve(gps.size());
  for (const storage::GpsSample& g : gps) fixes.push_back({g.t_unix_s, g.lat_deg, g.lon_deg});
  return geo::GpsPathLengthM(std::move(fixes));
}

// Runs `f` (the steps of one chunk, returning its result when it gets through) and turns what
// it throws into the chunk's result, as ingestor.h says: a bad chunk is rejected, a failure of
// the store is kFailed.
template <typename F>
IngestResult Classify(const IncomingChunk& chunk, F&& f) {
  try {
    return f();
  } catch (const Rejection& e) {
    return {IngestStatus::kRejected, e.what(), false};
  } catch (const CorruptChunkError& e) {
    return {IngestStatus::kRejected, e.what(), false};
  } catch (const AlreadyStored& s) {
    if (s.result == storage::PutChunkResult::kDuplicate)
      return {IngestStatus::kDuplicate, "", false};
    return {IngestStatus::kRejected,
            "conflict: seq " + std::to_string(chunk.seq) + " is stored with another sha256", false};
  } catch (const std::invalid_argument& e) {
    // The store refused a value taken from the chunk (e.g. a non-finite started_unix_s).
    return {IngestStatus::kRejected, std::string("invalid: ") + e.what(), false};
  } catch (const std::bad_alloc&) {
    throw;
  } catch (const std::exception& e) {
    return {IngestStatus::kFailed, std::string("store failed: ") + e.what(), false};
  }
}

// IngestOptions::check_threads, resolved.
unsigned CheckThreads(unsigned wanted) {
  if (wanted > 0) return wanted;
  return std::clamp(std::thread::hardware_concurrency(), 1u, 4u);
}

// Calls f(i) for every i < n, on up to `threads` threads (the caller's among them); returns
// once all have returned. f must not throw.
template <typename F>
void ParallelFor(std::size_t n, unsigned threads, F&& f) {
  std::atomic<std::size_t> next{0};
  const auto work = [&] {
    for (std::size_t i; (i = next.fetch_add(1)) < n;) f(i);
  };
  std::vector<std::thread> helpers;
  const std::size_t extra = std::min<std::size_t>(threads, n) - (n > 0 ? 1 : 0);
  helpers.reserve(extra);
  for (std::size_t t = 0; t < extra; ++t) helpers.emplace_back(work);
  work();
  for (std::thread& t : helpers) t.join();
}

}  // namespace

std::string ToString(IngestStatus status) {
  switch (status) {
    case IngestStatus::kAccepted:
      return "accepted";
    case IngestStatus::kDuplicate:
      return "duplicate";
    case IngestStatus::kRejected:
      return "rejected";
    case IngestStatus::kFailed:
      return "failed";
  }
  return "unknown";
}

Ingestor::Ingestor(storage::Store& store, IngestOptions options)
    : store_(store), options_(std::move(options)) {}

struct Ingestor::Pending {
  const IncomingChunk* chunk = nullptr;
  std::size_t index = 0;  // in the batch
  std::string sha;        // of the payload
  DecodedChunk decoded;
};

// A chunk after checks 1-3: what passed them, or what they threw (rethrown in StoreBatch, in
// batch order, to be classified as ever).
struct Ingestor::Checked::Entry {
  std::optional<Pending> pending;
  std::exception_ptr error;
};

Ingestor::Checked::Checked() = default;
Ingestor::Checked::~Checked() = default;
Ingestor::Checked::Checked(Checked&&) noexcept = default;
Ingestor::Checked& Ingestor::Checked::operator=(Checked&&) noexcept = default;
std::size_t Ingestor::Checked::size() const { return entries_.size(); }

void Ingestor::Checked::Append(Checked&& more) {
  entries_.reserve(entries_.size() + more.entries_.size());
  for (Entry& e : more.entries_) entries_.push_back(std::move(e));
  more.entries_.clear();
}

IngestResult Ingestor::Handle(const IncomingChunk& chunk) {
  return HandleBatch(std::span(&chunk, 1)).front();
}

std::vector<IngestResult> Ingestor::HandleBatch(std::span<const IncomingChunk> chunks) {
  return StoreBatch(chunks, CheckBatch(chunks));
}

Ingestor::Checked Ingestor::CheckBatch(std::span<const IncomingChunk> chunks) const {
  // Hashing and decoding: pure, most of the CPU time.
  Checked checked;
  checked.entries_.resize(chunks.size());
  ParallelFor(chunks.size(), CheckThreads(options_.check_threads), [&](std::size_t i) {
    try {
      checked.entries_[i].pending = Check(chunks[i]);
    } catch (...) {
      checked.entries_[i].error = std::current_exception();
    }
  });
  return checked;
}

std::vector<IngestResult> Ingestor::StoreBatch(std::span<const IncomingChunk> chunks,
                                               Checked checked) {
  if (checked.size() != chunks.size()) {
    throw std::invalid_argument("Ingestor::StoreBatch: " + std::to_string(checked.size()) +
                                " checked chunks for " + std::to_string(chunks.size()));
  }
  std::vector<IngestResult> results(chunks.size());
  std::vector<Pending> pending;
  std::optional<storage::BlobBatch> blobs;
  const auto fail_pending = [&](const std::exception& e) {
    for (const Pending& p : pending) {
      results[p.index] = {IngestStatus::kFailed, std::string("store failed: ") + e.what(), false};
    }
  };
  // 4-5 for each checked chunk against earlier batches, and its blob staged (content-addressed:
  // harmless if the rest fails).
  try {
    blobs.emplace(store_.blobs());
  } catch (const storage::StorageError& e) {
    for (IngestResult& r : results)
      r = {IngestStatus::kFailed, std::string("store failed: ") + e.what(), false};
    return results;
  }
  for (std::size_t i = 0; i < chunks.size(); ++i) {
    results[i] = Classify(chunks[i], [&] {
      Checked::Entry& entry = checked.entries_[i];
      if (entry.error) std::rethrow_exception(entry.error);
      Pending p = std::move(*entry.pending);
      entry.pending.reset();
      p.chunk = &chunks[i];
      // 4-5 against what earlier batches stored: a chunk rejected here writes no blob.
      if (CheckAgainstStore(chunks[i], p.sha, p.decoded).duplicate) {
        return IngestResult{IngestStatus::kDuplicate, "", false};
      }
      p.index = i;
      blobs->AddHashed(p.chunk->payload, p.sha);  // the frames are read from it (media "chunk")
      pending.push_back(std::move(p));
      return IngestResult{IngestStatus::kAccepted, "", false};
    });
  }
  if (pending.empty()) return results;
  try {
    blobs->Commit();
  } catch (const storage::StorageError& e) {
    fail_pending(e);
    return results;
  }

  // 4-6 for each, in one transaction; then that commit made durable, once.
  std::set<std::string> kept;  // blobs the stored chunks refer to
  try {
    store_.WithTransaction([&] {
      for (Pending& p : pending) {
        results[p.index] = Classify(*p.chunk, [&] { return Store(p); });
        if (results[p.index].status != IngestStatus::kAccepted) continue;
        kept.insert(p.sha);
      }
    });
    if (options_.sync && !kept.empty()) SyncToDisk();
  } catch (const std::bad_alloc&) {
    throw;
  } catch (const std::exception& e) {
    fail_pending(e);
    return results;
  }
  for (const auto& [sha, size] : blobs->written()) {
    if (kept.count(sha) != 0) continue;
    try {
      store_.blobs().Remove(sha);  // written for rejected chunks only: nothing refers to it
    } catch (const storage::StorageError& e) {
      spdlog::warn("blob {} of a rejected chunk not removed: {}", sha, e.what());
    }
  }
  for (const Pending& p : pending) {
    if (!results[p.index].episode_completed) continue;
    const auto e = store_.GetEpisode(p.chunk->episode_id);
    if (!e) continue;
    spdlog::info(
        "episode '{}' of robot '{}' complete: {} chunks, {} samples, {} frames, {:.1f} s, {:.1f} m",
        e->id, e->robot_id, e->meta["ingest"].value("chunks", std::int64_t{0}), e->n_samples,
        e->n_frames, e->duration_s, e->distance_m);
  }
  return results;
}

Ingestor::Pending Ingestor::Check(const IncomingChunk& c) const {
  // 1-3: the chunk on its own.
  if (c.payload.size() > options_.max_payload_bytes) {
    throw Rejection("oversized: payload of " + std::to_string(c.payload.size()) +
                    " bytes exceeds the limit of " + std::to_string(options_.max_payload_bytes));
  }
  if (c.robot_id.empty()) throw Rejection("invalid: empty robot_id");
  if (c.episode_id.empty()) throw Rejection("invalid: empty episode_id");
  const std::string sha = storage::Sha256Hex(c.payload);
  if (sha != c.sha256) {
    throw Rejection("bad sha256: the payload hashes to " + sha + ", the chunk says '" + c.sha256 +
                    "'");
  }
  DecodedChunk d = DecodeChunk(c.payload);
  if (d.episode_id != c.episode_id || d.seq != c.seq) {
    throw Rejection("corrupt: the header says episode '" + d.episode_id + "' seq " +
                    std::to_string(d.seq) + ", the chunk says '" + c.episode_id + "' seq " +
                    std::to_string(c.seq));
  }
  if (d.last != c.last) {
    throw Rejection(std::string("corrupt: the chunk is marked ") + (c.last ? "" : "not ") +
                    "last but " + (d.last ? "has" : "has no") + " episode-end record");
  }
  if (!d.meta.is_null() && !d.meta.is_object())
    throw Rejection("corrupt: header meta is not an object");
  if (d.meta.is_object()) {
    const auto rid = d.meta.find("robot_id");
    if (rid != d.meta.end() && (!rid->is_string() || rid->get<std::string>() != c.robot_id)) {
      throw Rejection("robot mismatch: chunk 0's meta names robot " + rid->dump() +
                      ", the chunk was sent by '" + c.robot_id + "'");
    }
  }

  return Pending{.chunk = &c, .index = 0, .sha = sha, .decoded = std::move(d)};
}

Ingestor::StoredState Ingestor::CheckAgainstStore(const IncomingChunk& c, const std::string& sha,
                                                  const DecodedChunk& d) {
  // 4-5: against what is stored.
  StoredState st;
  st.existing = store_.GetEpisode(c.episode_id);
  const std::optional<storage::Episode>& existing = st.existing;
  json& meta = st.meta;
  std::optional<std::int64_t>& last_seq = st.last_seq;
  if (existing) {
    st.stored = store_.ListChunks(c.episode_id);
    const std::vector<storage::Chunk>& stored = st.stored;
    for (const storage::Chunk& s : stored) {
      if (s.seq != c.seq) continue;
      if (s.sha256_hex == sha) {
        st.duplicate = true;
        return st;
      }
      throw Rejection("conflict: seq " + std::to_string(c.seq) + " of episode '" + c.episode_id +
                      "' is stored with sha256 " + s.sha256_hex);
    }
    if (existing->robot_id != c.robot_id) {
      throw Rejection("robot mismatch: episode '" + c.episode_id + "' belongs to robot '" +
                      existing->robot_id + "', not '" + c.robot_id + "'");
    }
    if (existing->status != "receiving") {
      throw Rejection("episode '" + c.episode_id + "' is " + existing->status + " already; chunk " +
                      std::to_string(c.seq) + " is not part of it");
    }
    meta = existing->meta.is_object() ? existing->meta : json::object();
    const json& state = meta.contains("ingest") ? meta["ingest"] : json::object();
    if (state.contains("last_seq")) last_seq = state["last_seq"].get<std::int64_t>();
    if (last_seq && c.seq > *last_seq) {
      throw Rejection("seq " + std::to_string(c.seq) + " lies past the last chunk (" +
                      std::to_string(*last_seq) + ") of episode '" + c.episode_id + "'");
    }
    if (last_seq && d.last) {
      throw Rejection("episode '" + c.episode_id + "' has its last chunk already (seq " +
                      std::to_string(*last_seq) + ")");
    }
    if (d.last && !stored.empty() && stored.back().seq > c.seq) {
      throw Rejection("corrupt: chunk " + std::to_string(c.seq) + " ends the episode but chunk " +
                      std::to_string(stored.back().seq) + " is stored");
    }
  }
  return st;
}

IngestResult Ingestor::Store(Pending& p) {
  const IncomingChunk& c = *p.chunk;
  const std::string& sha = p.sha;
  DecodedChunk& d = p.decoded;
  // 4-5 again, now with what the batch's earlier chunks stored.
  StoredState st = CheckAgainstStore(c, sha, d);
  if (st.duplicate) return {IngestStatus::kDuplicate, "", false};
  const std::optional<storage::Episode>& existing = st.existing;
  const std::vector<storage::Chunk>& stored = st.stored;
  json& meta = st.meta;
  std::optional<std::int64_t>& last_seq = st.last_seq;

  // Remove the IMU records the neighbouring chunks stored already.
  const ImuExtents* previous = nullptr;
  const ImuExtents* next = nullptr;
  // The nearest stored chunks below and above (stored is ordered by seq).
  const storage::Chunk* below = nullptr;
  const storage::Chunk* above = nullptr;
  for (const storage::Chunk& s : stored) {
    if (s.seq < c.seq) below = &s;
    if (s.seq > c.seq && above == nullptr) above = &s;
  }
  if (below != nullptr) previous = StoredExtents(c.episode_id, below->seq, below->sha256_hex);
  if (above != nullptr) next = StoredExtents(c.episode_id, above->seq, above->sha256_hex);
  TrimImuOverlap(d, previous, next);

  std::vector<storage::Frame> frames;
  frames.reserve(d.frames.size());
  for (std::size_t i = 0; i < d.frames.size(); ++i) {
    const DecodedFrame& f = d.frames[i];
    frames.push_back({.camera = "front",
                      .seq = std::int64_t{c.seq} * kFrameSeqPerChunk + static_cast<std::int64_t>(i),
                      .t_unix_s = f.t_unix_s,
                      .blob_sha256 = sha,
                      .media = "chunk",
                      .index_in_blob = static_cast<std::int64_t>(i),
                      .width = f.width,
                      .height = f.height});
  }

  // The writes in a savepoint of the batch's transaction: a chunk found stored after all rolls
  // back alone. (Checks 4-5 above only read.)
  bool completed = false;
  store_.WithTransaction([&] {
    if (!store_.GetRobot(c.robot_id)) {
      json robot_meta = {{"registered_by", "ingest"}, {"first_episode", c.episode_id}};
      store_.UpsertRobot({.id = c.robot_id, .created_unix_s = 0, .meta = robot_meta});
    }
    if (!existing) {
      std::string source = d.meta.is_object() ? d.meta.value("source", "teleop") : "teleop";
      if (source != "teleop" && source != "sim") source = "teleop";
      double started = std::isfinite(d.first_t_unix_s) ? d.first_t_unix_s : d.header_t_unix_s;
      if (d.meta.is_object()) started = MetaNumber(d.meta, "started_unix_s", started);
      storage::Episode e;
      e.id = c.episode_id;
      e.robot_id = c.robot_id;
      e.source = source;
      e.status = "receiving";
      e.started_unix_s = started;
      store_.CreateEpisode(e);
    }
    const auto put = store_.PutChunk({.episode_id = c.episode_id,
                                      .seq = c.seq,
                                      .sha256_hex = sha,
                                      .size_bytes = static_cast<std::int64_t>(c.payload.size()),
                                      .received_unix_s = NowUnixS()});
    if (put != storage::PutChunkResult::kStored) throw AlreadyStored{put};
    if (!d.control.empty()) store_.AppendControl(c.episode_id, d.control);
    if (!d.gps.empty()) store_.AppendGps(c.episode_id, d.gps);
    if (!d.imu.empty()) store_.AppendImu(c.episode_id, d.imu);
    if (!frames.empty()) store_.AppendFrames(c.episode_id, frames);

    json& state = meta["ingest"];
    if (!state.is_object()) state = json::object();
    if (std::isfinite(d.first_t_unix_s)) {
      state["first_t_unix_s"] =
          std::min(MetaNumber(state, "first_t_unix_s", INFINITY), d.first_t_unix_s);
      state["last_t_unix_s"] =
          std::max(MetaNumber(state, "last_t_unix_s", -INFINITY), d.last_t_unix_s);
    }
    if (d.n_skipped > 0) {
      state["skipped_records"] = state.value("skipped_records", std::int64_t{0}) + d.n_skipped;
    }
    if (d.meta.is_object()) meta["agent"] = d.meta;
    if (d.last) {
      state["last_seq"] = c.seq;
      meta["end"] = d.end_summary;
      last_seq = c.seq;
    }
    storage::EpisodeUpdate update{.meta = meta};
    // Chunk 0 came after others: its meta has the real start.
    if (existing && d.meta.is_object() && d.meta.contains("started_unix_s")) {
      update.started_unix_s = MetaNumber(d.meta, "started_unix_s", existing->started_unix_s);
    }
    store_.UpdateEpisode(c.episode_id, update);

    const std::int64_t n_chunks = static_cast<std::int64_t>(stored.size()) + 1;
    if (last_seq && n_chunks == *last_seq + 1) {
      CompleteEpisode(*store_.GetEpisode(c.episode_id), n_chunks);
      completed = true;
    }
  });
  extents_by_sha_.emplace(sha, d.imu_extents);
  if (extents_by_sha_.size() > kMaxCachedExtents) extents_by_sha_.clear();
  return {IngestStatus::kAccepted, "", completed};
}

void Ingestor::CompleteEpisode(const storage::Episode& e, std::int64_t n_chunks) {
  const std::int64_t n_control = static_cast<std::int64_t>(store_.ReadControl(e.id).size());
  const std::vector<storage::GpsSample> gps = store_.ReadGps(e.id);
  const std::int64_t n_frames = static_cast<std::int64_t>(store_.ReadFrames(e.id).size());
  const json& state = e.meta.contains("ingest") ? e.meta["ingest"] : json::object();
  const double ended = MetaNumber(state, "last_t_unix_s", e.started_unix_s);
  json meta = e.meta;
  meta["ingest"]["chunks"] = n_chunks;
  meta["ingest"]["completed_unix_s"] = NowUnixS();
  meta["distance_source"] = "gps";
  store_.UpdateEpisode(e.id, {.status = "complete",
                              .ended_unix_s = ended,
                              .duration_s = std::max(0.0, ended - e.started_unix_s),
                              .n_samples = n_control + static_cast<std::int64_t>(gps.size()),
                              .n_frames = n_frames,
                              .distance_m = RobustGpsDistanceM(gps),
                              .meta = meta});
  // A new episode; its id may have been seen before (deleted and sent again): rerun then.
  pipeline::ScheduleEpisode(store_, e.id, 0, /*data_changed=*/true);
}

const ImuExtents* Ingestor::StoredExtents(const std::string& episode_id, std::int64_t seq,
                                          const std::string& sha256) {
  auto it = extents_by_sha_.find(sha256);
  if (it == extents_by_sha_.end()) {
    const std::vector<std::uint8_t> bytes = store_.blobs().Get(sha256);
    try {
      it = extents_by_sha_
               .emplace(sha256, ImuExtentsOf(std::string_view(
                                    reinterpret_cast<const char*>(bytes.data()), bytes.size())))
               .first;
    } catch (const CorruptChunkError& e) {
      throw storage::StorageError("stored chunk " + std::to_string(seq) + " of episode '" +
                                  episode_id + "' no longer parses: " + e.what());
    }
  }
  return &it->second;
}

void Ingestor::SyncToDisk() {
  // The store commits with synchronous=NORMAL inside a transaction: safe against a crash of this
  // process, not against power loss. Flushing the WAL makes the commit as durable as PutChunk's
  // own (synchronous=FULL) before the robot is told it may delete the chunk.
  const std::filesystem::path wal = store_.blobs().root().parent_path() / "fleet.db-wal";
  const int fd = ::open(wal.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return;  // no WAL (another journal mode, or checkpointed away): nothing pending
  const int rc = ::fdatasync(fd);
  ::close(fd);
  if (rc != 0) {
    throw storage::StorageError("fdatasync(" + wal.string() + "): " + std::strerror(errno));
  }
}

}  // namespace erz::ingest
