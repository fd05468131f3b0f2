// The ingest core: verifies one received episode chunk, stores it idempotently and durably, and
// says what to acknowledge. Transport-free (the DDS loop is in server.h), so tests call it
// directly.
//
// For each chunk, in this order (the first failing check decides; a rejected chunk changes
// nothing stored):
//   1. payload at most IngestOptions::max_payload_bytes        else rejected "oversized: ..."
//   2. SHA-256 of the payload equals the declared sha256        else rejected "bad sha256: ..."
//   3. the payload parses as spool records, starts with a header naming the same episode and
//      seq, its JSON records parse, and `last` agrees with its kEpisodeEnd record
//                                                               else rejected "corrupt: ..."
//   4. (episode, seq) stored with the same sha256               -> duplicate (nothing changes)
//      (episode, seq) stored with another sha256                -> rejected "conflict: ..."
//   5. the episode is complete or failed already, belongs to another robot, the seq lies past
//      the episode's last chunk, or a second last chunk arrives -> rejected (reason says which)
//   6. otherwise, in one transaction: the robot is registered if unknown (meta from chunk 0),
//      the episode created on its first chunk (whichever arrives first: source "teleop", status
//      "receiving"), the payload stored as a blob, PutChunk, its records appended as rows
//      (decode.h), each frame a row naming the payload blob and its index among the chunk's
//      frame records (media "chunk": its JPEG is not written again); chunk 0's meta and the last chunk's summary go
//      into the episode's meta. When the last chunk and every seq before it are stored, the
//      episode becomes "complete" with duration_s, n_samples (control + telemetry rows),
//      n_frames and distance_m (geodesic, over valid GPS fixes), and its first pipeline job
//      (pipeline::ScheduleEpisode: "filter", with pipeline work "queued") is enqueued in the
//      same transaction.  -> accepted
// The commit is then forced to stable storage before Handle returns, so an ack may follow.
// A failure of the store itself (disk full, database locked) is not the chunk's fault: Handle
// returns kFailed and nothing should be acked, so the agent sends the chunk again later.
//
// HandleBatch does the same for several chunks as one group commit (what the DDS loop has
// queued): checks 1-3 for all of them side by side (IngestOptions::check_threads), checks 4-5
// for each against what earlier batches stored (a chunk rejected here writes
// nothing), then every new payload blob of the rest written as one
// storage::BlobBatch (two file-system syncs), then one transaction holding each chunk's
// steps 4-6 in a savepoint of its own (a rejected chunk rolls back alone, and a later chunk of
// the batch sees what an earlier one stored), then one sync of that commit. Each result is as
// Handle would have answered for the chunks one after another; an ack may follow once it
// returns. When the blobs or the transaction fail, every chunk that got that far is kFailed.
// The blobs that only rejected chunks of the batch wrote are removed again.
//
// Frames get seq = chunk seq * kFrameSeqPerChunk + their index in the chunk: unique and in time
// order however chunks arrive. When chunks arrive before chunk 0, the episode's started_unix_s
// is provisional (the first-seen chunk's earliest record) until chunk 0's meta replaces it.
// Episode meta: "agent" (chunk 0's meta), "end" (the kEpisodeEnd summary), "ingest" (what this
// class keeps: last_seq, first/last record times, chunks, completed_unix_s).
//
// Thread safety: one thread calls Handle, HandleBatch and StoreBatch; CheckBatch may run on
// another thread at the same time (it reads only the options). Several Ingestors must not share
// one store.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "ingest/decode.h"
#include "storage/store.h"

namespace erz::ingest {

inline constexpr std::int64_t kFrameSeqPerChunk = 100000;

struct IngestOptions {
  std::size_t max_payload_bytes = std::size_t{1} << 20;  // the DDS chunk limit
  // Force each accepted batch's commit to disk (fdatasync of the SQLite WAL) before the ack.
  bool sync = true;
  // Threads that hash and decode a batch's chunks (checks 1-3, most of a chunk's CPU time) side
  // by side; the store's part stays on the calling thread. 0: one per core, at most 4.
  unsigned check_threads = 0;
};

// One chunk as it came off the wire (EpisodeChunk without the DDS types).
struct IncomingChunk {
  std::string robot_id;
  std::string episode_id;
  std::uint32_t seq = 0;
  std::uint32_t total_chunks = 0;  // 0 when unknown
  bool last = false;
  std::string sha256;
  std::string_view payload;
};

enum class IngestStatus {
  kAccepted,   // stored now: ack CHUNK_ACCEPTED
  kDuplicate,  // stored before: ack CHUNK_DUPLICATE
  kRejected,   // not stored, never will be: ack CHUNK_REJECTED with the reason
  kFailed,     // the store failed: do not ack; the agent resends
};

std::string ToString(IngestStatus status);

struct IngestResult {
  IngestStatus status = IngestStatus::kRejected;
  std::string reason;              // why, for kRejected and kFailed; "" otherwise
  bool episode_completed = false;  // this chunk completed its episode
};

class Ingestor {
 public:
  // `store` must outlive the Ingestor.
  explicit Ingestor(storage::Store& store, IngestOptions options = {});

  // Verifies and stores one chunk (see the file comment). Never throws for a bad chunk; throws
  // only std::bad_alloc.
  IngestResult Handle(const IncomingChunk& chunk);

  // Verifies and stores `chunks` as one group commit (see the file comment); result i is chunk
  // i's. The same chunk may come twice: the second is a duplicate. Never throws for a bad
  // chunk; throws only std::bad_alloc.
  std::vector<IngestResult> HandleBatch(std::span<const IncomingChunk> chunks);

  // HandleBatch in two steps, for a caller that checks the next chunks while a batch is stored
  // (Server::Run): HandleBatch(c) == StoreBatch(c, CheckBatch(c)). CheckBatch does checks 1-3
  // (hashing and decoding, on IngestOptions::check_threads threads) and touches nothing
  // StoreBatch does. Batches checked apart may be stored as one group commit: Append the
  // second's Checked to the first's and pass their chunks as one span, in the same order.
  class Checked {
   public:
    Checked();
    ~Checked();
    Checked(Checked&&) noexcept;
    Checked& operator=(Checked&&) noexcept;
    std::size_t size() const;
    void Append(Checked&& more);  // more's chunks after these

   private:
    friend class Ingestor;
    struct Entry;
    std::vector<Entry> entries_;
  };
  Checked CheckBatch(std::span<const IncomingChunk> chunks) const;
  // `chunks` as checked (the same chunks in the same order, each IncomingChunk may be a copy or
  // have moved: the payload views must still point at the same bytes). Throws
  // std::invalid_argument when checked.size() != chunks.size(); otherwise as HandleBatch.
  std::vector<IngestResult> StoreBatch(std::span<const IncomingChunk> chunks, Checked checked);

 private:
  struct Pending;  // a chunk that passed checks 1-3, its blobs staged
  // Checks 1-3 and the decoding; throws Rejection or CorruptChunkError.
  Pending Check(const IncomingChunk& chunk) const;
  // What checks 4-5 found: the episode as stored, its chunks, meta and last seq.
  struct StoredState {
    std::optional<storage::Episode> existing;
    std::vector<storage::Chunk> stored;  // by seq
    nlohmann::json meta = nlohmann::json::object();
    std::optional<std::int64_t> last_seq;
    bool duplicate = false;  // (episode, seq) is stored with this sha256
  };
  // Checks 4-5 (reads only); throws Rejection.
  StoredState CheckAgainstStore(const IncomingChunk& chunk, const std::string& sha,
                                const DecodedChunk& decoded);
  // Checks 4-5 and step 6 for one chunk, its writes in a savepoint of the caller's transaction.
  IngestResult Store(Pending& pending);
  // The IMU extents of a stored chunk, from a cache or by re-reading its blob.
  const ImuExtents* StoredExtents(const std::string& episode_id, std::int64_t seq,
                                  const std::string& sha256);
  void CompleteEpisode(const storage::Episode& episode, std::int64_t n_chunks);
  void SyncToDisk();

  storage::Store& store_;
  IngestOptions options_;
  std::map<std::string, ImuExtents> extents_by_sha_;  // bounded, see StoredExtents
};

}  // namespace erz::ingest
