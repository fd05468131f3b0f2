// The durable episode spool (see edge/spool.h for the format and the crash-recovery rules).
#include "edge/spool.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <stdexcept>

#include "common/files.h"

namespace erz::edge {
namespace {

namespace fs = std::filesystem;

// Room kept in every chunk for its header record (episode id, seq; metadata only in chunk 0).
constexpr std::size_t kHeaderReserveBytes = 512;
constexpr std::size_t kMaxRememberedEpisodes = 10000;

[[noreturn]] void ThrowErrno(const std::string& what, const fs::path& path) {
  throw std::runtime_error("spool: " + what + " '" + path.string() + "': " + std::strerror(errno));
}

void WriteAll(int fd, const char* data, std::size_t size, const fs::path& path) {
  while (size > 0) {
    const ssize_t n = ::write(fd, data, size);
    if (n < 0) {
      if (errno == EINTR) continue;
      ThrowErrno("write", path);
    }
    data += n;
    size -= static_cast<std::size_t>(n);
  }
}

// A record the agent appends (the spool writes headers and ends itself).
bool IsData(RecordType t) { return t != RecordType::kChunkHeader && t != RecordType::kEpisodeEnd; }

// What ingest stores per episode, counted the same way: samples = control commands and
// telemetry answers (n_samples: control rows and GPS rows), frames = camera frames (n_frames).
struct Counts {
  int64_t samples = 0, frames = 0;
  void Add(RecordType t) {
    if (t == RecordType::kFrame) {
      ++frames;
    } else if (t == RecordType::kControl || t == RecordType::kTelemetry) {
      ++samples;
    }
  }
};

Counts CountRecords(const std::vector<Record>& records) {
  Counts c;
  for (const Record& r : records) c.Add(r.type);
  return c;
}

// state.json's sealed counters. Spools written before frames were counted apart have only
// "samples_sealed", which then counted every record: read as samples, with 0 frames.
Counts SealedCounts(const nlohmann::json& state) {
  return {state.value("samples_sealed", int64_t{0}), state.value("frames_sealed", int64_t{0})};
}

double NowUnix() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

bool ValidEpisodeId(const std::string& id) {
  if (id.empty() || id.size() > 128) return false;
  return std::all_of(id.begin(), id.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-';
  });
}

struct ChunkName {
  std::string episode_id;
  uint32_t seq = 0;
  bool last = false;
};

// "<episode>.<seq>.part", "<episode>.<seq>.chunk" or "<episode>.<seq>.last.chunk".
std::optional<ChunkName> ParseName(const std::string& name, const std::string& suffix) {
  if (name.size() <= suffix.size() || name.compare(name.size() - suffix.size(), suffix.size(), suffix) != 0) {
    return std::nullopt;
  }
  std::string stem = name.substr(0, name.size() - suffix.size());
  ChunkName out;
  if (stem.size() > 5 && stem.compare(stem.size() - 5, 5, ".last") == 0) {
    out.last = true;
    stem.resize(stem.size() - 5);
  }
  const auto dot = stem.rfind('.');
  if (dot == std::string::npos || dot == 0) return std::nullopt;
  out.episode_id = stem.substr(0, dot);
  try {
    out.seq = static_cast<uint32_t>(std::stoul(stem.substr(dot + 1)));
  } catch (const std::exception&) {
    return std::nullopt;
  }
  return ValidEpisodeId(out.episode_id) ? std::optional(out) : std::nullopt;
}

fs::path PartPath(const fs::path& dir, const std::string& episode, uint32_t seq) {
  return dir / "open" / (episode + "." + std::to_string(seq) + ".part");
}

fs::path ChunkPath(const fs::path& dir, const std::string& episode, uint32_t seq, bool last) {
  return dir / "outbox" / (episode + "." + std::to_string(seq) + (last ? ".last" : "") + ".chunk");
}

nlohmann::json ReadState(const fs::path& dir) {
  const fs::path path = dir / "state.json";
  if (!fs::exists(path)) return nlohmann::json::object();
  nlohmann::json state;
  try {
    state = nlohmann::json::parse(ReadFile(path));
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error("spool: corrupt state file '" + path.string() + "': " + e.what());
  }
  // The shape its readers rely on (json::value throws type_error for any other).
  const auto corrupt = [&](const std::string& what) {
    return std::runtime_error("spool: corrupt state file '" + path.string() + "': " + what);
  };
  if (!state.is_object()) throw corrupt(std::string("not a JSON object but ") + state.type_name());
  for (const char* key : {"episodes_recorded", "samples_sealed", "frames_sealed"}) {
    if (state.contains(key) && !state[key].is_number_integer()) {
      throw corrupt(std::string("'") + key + "' is not an integer");
    }
  }
  if (state.contains("episodes") && !state["episodes"].is_array()) {
    throw corrupt("'episodes' is not an array");
  }
  return state;
}

}  // namespace

nlohmann::json SpoolStatus::ToJson() const {
  return {{"episodes_recorded", episodes_recorded},
          {"samples_recorded", samples_recorded},
          {"frames_recorded", frames_recorded},
          {"chunks_pending", chunks_pending},
          {"bytes_pending", bytes_pending},
          {"open_episode", open_episode}};
}

Spool::Spool(fs::path dir, SpoolOptions options) : dir_(std::move(dir)), options_(options) {
  if (options_.max_chunk_bytes < 4 * kHeaderReserveBytes) {
    throw std::invalid_argument("spool: max_chunk_bytes must be at least " +
                                std::to_string(4 * kHeaderReserveBytes));
  }
  fs::create_directories(dir_ / "open");
  fs::create_directories(dir_ / "outbox");
  Recover();
}

Spool::~Spool() {
  if (part_fd_ >= 0) ::close(part_fd_);
}

void Spool::Recover() {
  const nlohmann::json state = ReadState(dir_);
  episodes_recorded_ = state.value("episodes_recorded", int64_t{0});
  const Counts sealed = SealedCounts(state);
  samples_recorded_ = sealed.samples;
  frames_recorded_ = sealed.frames;
  // Leftovers of an interrupted atomic write are never the truth.
  for (const auto& sub : {fs::path("open"), fs::path("outbox"), fs::path()}) {
    for (const auto& e : fs::directory_iterator(dir_ / sub)) {
      // NAME.tmp is what agents before common/files.h left.
      if (e.path().extension() == ".tmp" || IsAtomicWriteTemp(e.path())) fs::remove(e.path());
    }
  }
  for (const auto& e : fs::directory_iterator(dir_ / "open")) {
    const auto name = ParseName(e.path().filename().string(), ".part");
    if (!name) continue;
    // Cut the part at its last whole record, then close the episode as interrupted.
    const std::string bytes = ReadFile(e.path());
    std::vector<Record> records;
    const std::size_t valid = DecodeRecords(bytes, &records);
    if (valid < bytes.size()) fs::resize_file(e.path(), valid);
    part_fd_ = ::open(e.path().c_str(), O_WRONLY | O_APPEND | O_CLOEXEC);
    if (part_fd_ < 0) ThrowErrno("open", e.path());
    open_episode_ = name->episode_id;
    seq_ = name->seq;
    part_bytes_ = valid;
    const Counts open = CountRecords(records);
    samples_recorded_ += open.samples;
    frames_recorded_ += open.frames;
    if (records.empty() || records.front().type != RecordType::kChunkHeader) {
      WriteRecord(RecordType::kChunkHeader, NowUnix(),
                  nlohmann::json{{"episode_id", open_episode_}, {"seq", seq_}}.dump());
    }
    EndEpisode({{"interrupted", true}, {"reason", "the agent restarted while recording"}});
  }
}

void Spool::BeginEpisode(const std::string& episode_id, const nlohmann::json& meta) {
  if (!open_episode_.empty()) {
    throw std::logic_error("spool: episode '" + open_episode_ + "' is still open");
  }
  if (!ValidEpisodeId(episode_id)) {
    throw std::invalid_argument("spool: episode id '" + episode_id +
                                "' must be 1-128 characters of [A-Za-z0-9_-]");
  }
  const nlohmann::json state = ReadState(dir_);
  for (const auto& id : state.value("episodes", nlohmann::json::array())) {
    if (id == episode_id) throw std::invalid_argument("spool: episode id '" + episode_id + "' was used before");
  }
  open_episode_ = episode_id;
  open_meta_ = meta;
  seq_ = 0;
  part_bytes_ = 0;
  ++episodes_recorded_;
  try {
    EnsurePart();
    SaveState();
  } catch (...) {
    // Not begun (a full disk, most likely): nothing of it stays, so the next BeginEpisode
    // starts clean instead of finding this one still open.
    const fs::path part = PartPath(dir_, open_episode_, seq_);
    if (part_fd_ >= 0) ::close(part_fd_);
    part_fd_ = -1;
    std::error_code ec;
    fs::remove(part, ec);
    open_episode_.clear();
    open_meta_ = nullptr;
    --episodes_recorded_;
    throw;
  }
}

void Spool::EnsurePart() {
  if (part_bytes_ > 0) return;  // it has its header
  const fs::path path = PartPath(dir_, open_episode_, seq_);
  if (part_fd_ < 0) {
    // O_TRUNC, not O_EXCL: a part of this (episode, seq) can only be this spool's own, left
    // empty by an earlier try that failed.
    part_fd_ = ::open(path.c_str(), O_CREAT | O_TRUNC | O_WRONLY | O_APPEND | O_CLOEXEC, 0644);
    if (part_fd_ < 0) ThrowErrno("create", path);
    FsyncDirectory(path.parent_path());
  }
  nlohmann::json header = {{"episode_id", open_episode_}, {"seq", seq_}};
  if (seq_ == 0) header["meta"] = open_meta_;
  const std::string payload = header.dump();
  if (payload.size() + kFrameHeaderBytes + kBodyHeaderBytes > options_.max_chunk_bytes / 4) {
    throw std::invalid_argument("spool: episode metadata is too large (" + std::to_string(payload.size()) + " bytes)");
  }
  WriteRecord(RecordType::kChunkHeader, NowUnix(), payload);
}

void Spool::WriteRecord(RecordType type, double t_unix_s, std::string_view payload) {
  const std::string frame = EncodeRecord(type, t_unix_s, payload);
  const fs::path path = PartPath(dir_, open_episode_, seq_);
  try {
    WriteAll(part_fd_, frame.data(), frame.size(), path);
    if (options_.sync && ::fdatasync(part_fd_) != 0) ThrowErrno("fdatasync", path);
  } catch (...) {
    // A write cut short (no space left) leaves part of a record: cut it off, so that the part
    // holds whole records only and the next append follows the last good one.
    if (::ftruncate(part_fd_, static_cast<off_t>(part_bytes_)) != 0) {
      ThrowErrno("ftruncate after a failed write to", path);
    }
    throw;
  }
  part_bytes_ += frame.size();
}

void Spool::Append(RecordType type, double t_unix_s, std::string_view payload) {
  if (open_episode_.empty()) throw std::logic_error("spool: Append without an open episode");
  if (!IsData(type)) throw std::invalid_argument("spool: header and end records are written by the spool itself");
  const std::size_t size = kFrameHeaderBytes + kBodyHeaderBytes + payload.size();
  if (size + kHeaderReserveBytes > options_.max_chunk_bytes) {
    throw std::invalid_argument("spool: a record of " + std::to_string(payload.size()) +
                                " bytes does not fit in a chunk of " +
                                std::to_string(options_.max_chunk_bytes) + " bytes");
  }
  if (part_bytes_ > 0 && part_bytes_ + size > options_.max_chunk_bytes) Seal(false);
  EnsurePart();
  WriteRecord(type, t_unix_s, payload);
  Counts added;
  added.Add(type);
  samples_recorded_ += added.samples;
  frames_recorded_ += added.frames;
}

void Spool::EndEpisode(const nlohmann::json& summary) {
  if (open_episode_.empty()) return;
  const std::string payload = summary.is_null() ? "{}" : summary.dump();
  if (part_bytes_ > 0 &&
      part_bytes_ + kFrameHeaderBytes + kBodyHeaderBytes + payload.size() > options_.max_chunk_bytes) {
    Seal(false);
  }
  EnsurePart();
  WriteRecord(RecordType::kEpisodeEnd, NowUnix(), payload);
  Seal(true);
  SaveState();
}

void Spool::Seal(bool last) {
  // Each step may fail (a full disk) and Seal be called again: what is done stays done.
  const fs::path part = PartPath(dir_, open_episode_, seq_);
  if (part_fd_ >= 0) {
    if (::fdatasync(part_fd_) != 0) ThrowErrno("fdatasync", part);
    ::close(part_fd_);
    part_fd_ = -1;
  }
  fs::rename(part, ChunkPath(dir_, open_episode_, seq_, last));
  // Sealed: the next record goes to the next part, and a sealed last chunk ends the episode.
  part_bytes_ = 0;
  ++seq_;
  if (last) {
    open_episode_.clear();
    open_meta_ = nullptr;
  }
  FsyncDirectory(dir_ / "outbox");
  FsyncDirectory(dir_ / "open");
  SaveState();
}

void Spool::SaveState() const {
  nlohmann::json state = ReadState(dir_);
  nlohmann::json episodes = state.value("episodes", nlohmann::json::array());
  if (!open_episode_.empty() && std::find(episodes.begin(), episodes.end(), open_episode_) == episodes.end()) {
    episodes.push_back(open_episode_);
    if (episodes.size() > kMaxRememberedEpisodes) episodes.erase(episodes.begin());
  }
  // Records in the open part are counted from the part itself (by ReadStatus or on recovery).
  Counts open;
  if (!open_episode_.empty()) {
    std::vector<Record> records;
    const fs::path part = PartPath(dir_, open_episode_, seq_);
    if (fs::exists(part)) DecodeRecords(ReadFile(part), &records);
    open = CountRecords(records);
  }
  WriteFileAtomic(dir_ / "state.json",
                  nlohmann::json{{"episodes_recorded", episodes_recorded_},
                                 {"samples_sealed", samples_recorded_ - open.samples},
                                 {"frames_sealed", frames_recorded_ - open.frames},
                                 {"episodes", episodes}}
                      .dump());
}

std::vector<SealedChunk> Spool::Pending() const {
  std::vector<std::pair<fs::file_time_type, SealedChunk>> found;
  for (const auto& e : fs::directory_iterator(dir_ / "outbox")) {
    const auto name = ParseName(e.path().filename().string(), ".chunk");
    if (!name) continue;
    SealedChunk c{name->episode_id, name->seq, name->last, static_cast<std::size_t>(e.file_size()), e.path()};
    found.emplace_back(e.last_write_time(), std::move(c));
  }
  std::sort(found.begin(), found.end(), [](const auto& a, const auto& b) {
    if (a.second.episode_id == b.second.episode_id) return a.second.seq < b.second.seq;
    return a.first < b.first;
  });
  std::vector<SealedChunk> out;
  for (auto& [t, c] : found) out.push_back(std::move(c));
  return out;
}

std::string Spool::ReadChunk(const SealedChunk& chunk) const { return ReadFile(chunk.path); }

bool Spool::Ack(const std::string& episode_id, uint32_t seq) {
  if (!ValidEpisodeId(episode_id)) return false;
  bool removed = false;
  for (bool last : {false, true}) {
    removed = fs::remove(ChunkPath(dir_, episode_id, seq, last)) || removed;
  }
  if (removed) FsyncDirectory(dir_ / "outbox");
  return removed;
}

SpoolStatus Spool::Status() const {
  SpoolStatus s = ReadStatus(dir_);
  s.episodes_recorded = episodes_recorded_;
  s.samples_recorded = samples_recorded_;
  s.frames_recorded = frames_recorded_;
  s.open_episode = open_episode_;
  return s;
}

SpoolStatus Spool::ReadStatus(const fs::path& dir) {
  SpoolStatus s;
  if (!fs::exists(dir)) throw std::runtime_error("spool: no spool at '" + dir.string() + "'");
  const nlohmann::json state = ReadState(dir);
  s.episodes_recorded = state.value("episodes_recorded", int64_t{0});
  const Counts sealed = SealedCounts(state);
  s.samples_recorded = sealed.samples;
  s.frames_recorded = sealed.frames;
  if (fs::exists(dir / "outbox")) {
    for (const auto& e : fs::directory_iterator(dir / "outbox")) {
      if (!ParseName(e.path().filename().string(), ".chunk")) continue;
      ++s.chunks_pending;
      s.bytes_pending += static_cast<int64_t>(e.file_size());
    }
  }
  if (fs::exists(dir / "open")) {
    for (const auto& e : fs::directory_iterator(dir / "open")) {
      const auto name = ParseName(e.path().filename().string(), ".part");
      if (!name) continue;
      std::vector<Record> records;
      DecodeRecords(ReadFile(e.path()), &records);
      const Counts open = CountRecords(records);
      s.samples_recorded += open.samples;
      s.frames_recorded += open.frames;
      s.open_episode = name->episode_id;
    }
  }
  return s;
}


}  // namespace erz::edge
