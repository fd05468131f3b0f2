// The edge agent's durable episode spool: what a rover records survives kill -9 and power loss,
// and is deleted only after ingest has acknowledged it.
//
// Layout under the spool directory:
//   open/<episode>.<seq>.part     the chunk being appended to (framed records, fdatasync'd)
//   outbox/<episode>.<seq>.chunk  sealed chunks waiting for an ack (".last.chunk" ends an episode)
//   state.json                    counters (episodes, samples and frames recorded), replaced
//                                 atomically
//
// A chunk is a sequence of framed records (edge/chunk.h, the format ingest parses); a chunk's
// bytes never exceed SpoolOptions::max_chunk_bytes.
//
// Crash recovery (in the constructor): a .part file is scanned and cut at its first torn or
// corrupt record, then sealed as the last chunk of its episode with a kEpisodeEnd record saying
// the episode was interrupted. Nothing an Append() call returned from is lost when sync is on.
//
// A full disk (any write error): the call throws std::runtime_error naming the path and the
// error, and the spool is as if it had not been made: a write cut short is cut off the part (it
// holds whole records only), BeginEpisode leaves no episode open, and a failed Append,
// EndEpisode or chunk rotation may simply be called again once there is room.
//
// Not thread-safe: one owner (the agent's recorder thread) calls it; ReadStatus() may be called
// from another process at any time.
#pragma once

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "edge/chunk.h"

namespace erz::edge {

struct SpoolOptions {
  std::size_t max_chunk_bytes = 1 << 20;  // the DDS chunk payload limit
  bool sync = true;                       // fdatasync every append (off only in benchmarks)
};

struct SealedChunk {
  std::string episode_id;
  uint32_t seq = 0;
  bool last = false;
  std::size_t size_bytes = 0;
  std::filesystem::path path;
};

struct SpoolStatus {
  int64_t episodes_recorded = 0;
  // Counted as ingest stores an episode (its n_samples and n_frames): samples are control and
  // telemetry records, frames are camera frames.
  int64_t samples_recorded = 0;
  int64_t frames_recorded = 0;
  int64_t chunks_pending = 0;
  int64_t bytes_pending = 0;
  std::string open_episode;  // "" when none
  nlohmann::json ToJson() const;
};

class Spool {
 public:
  // Opens (creating if needed) the spool in `dir` and recovers from any crash. Throws
  // std::runtime_error naming the path on I/O errors.
  explicit Spool(std::filesystem::path dir, SpoolOptions options = {});
  // Closes the open part without sealing it: an episode still open is recovered (closed as
  // interrupted) by the next Spool on this directory, exactly as after a crash.
  ~Spool();
  Spool(const Spool&) = delete;
  Spool& operator=(const Spool&) = delete;

  // Starts recording an episode. Throws std::logic_error if one is open, std::invalid_argument
  // for an id that is empty, has characters other than [A-Za-z0-9_-], or was used before.
  void BeginEpisode(const std::string& episode_id, const nlohmann::json& meta = {});
  // Appends one record to the open episode; durable when it returns (with sync). Seals the
  // current chunk first when the record would not fit. Throws std::invalid_argument when the
  // record alone exceeds the chunk size, std::logic_error when no episode is open.
  void Append(RecordType type, double t_unix_s, std::string_view payload);
  // Seals the open episode's last chunk. No-op when none is open.
  void EndEpisode(const nlohmann::json& summary = {});

  // Sealed chunks not yet acknowledged, oldest first.
  std::vector<SealedChunk> Pending() const;
  // The chunk's bytes (what goes into the DDS payload).
  std::string ReadChunk(const SealedChunk& chunk) const;
  // Deletes the chunk after ingest acknowledged it; false when it was not pending (e.g. a
  // duplicate ack).
  bool Ack(const std::string& episode_id, uint32_t seq);

  SpoolStatus Status() const;
  const std::string& open_episode() const { return open_episode_; }

  // Reads the status of a spool directory without opening it for writing.
  static SpoolStatus ReadStatus(const std::filesystem::path& dir);

 private:
  void Recover();
  // Creates the open episode's part for seq_ and writes its header, unless it has one.
  void EnsurePart();
  void Seal(bool last);
  void WriteRecord(RecordType type, double t_unix_s, std::string_view payload);
  void SaveState() const;

  std::filesystem::path dir_;
  SpoolOptions options_;
  int64_t episodes_recorded_ = 0;
  int64_t samples_recorded_ = 0;
  int64_t frames_recorded_ = 0;
  std::string open_episode_;
  nlohmann::json open_meta_;
  uint32_t seq_ = 0;
  int part_fd_ = -1;
  std::size_t part_bytes_ = 0;
};

}  // namespace erz::edge
