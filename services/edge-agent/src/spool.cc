// The durable episode spool (see edge/spool.h for the format and the crash-recovery rules).
#include "edge/spool.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace erz::edge {
namespace {

namespace fs = std::filesystem;

constexpr std::size_t kFrameHeaderBytes = 8;  // u32 length + u32 crc
constexpr std::size_t kBodyHeaderBytes = 9;   // u8 type + f64 time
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

// Makes a rename or a file creation in `dir` durable.
void SyncDir(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY);
  if (fd < 0) ThrowErrno("open directory", dir);
  const int rc = ::fsync(fd);
  ::close(fd);
  if (rc != 0) ThrowErrno("fsync directory", dir);
}

void AtomicWrite(const fs::path& path, const std::string& content) {
  const fs::path tmp = path.string() + ".tmp";
  const int fd = ::open(tmp.c_str(), O_CREAT | O_TRUNC | O_WRONLY | O_CLOEXEC, 0644);
  if (fd < 0) ThrowErrno("create", tmp);
  WriteAll(fd, content.data(), content.size(), tmp);
  if (::fdatasync(fd) != 0) {
    ::close(fd);
    ThrowErrno("fdatasync", tmp);
  }
  ::close(fd);
  fs::rename(tmp, path);
  SyncDir(path.parent_path());
}

std::string ReadFile(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("spool: cannot read '" + path.string() + "'");
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void PutU32(std::string& out, uint32_t v) {
  for (int i = 0; i < 4; ++i) out.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}

uint32_t GetU32(std::string_view s, std::size_t at) {
  uint32_t v = 0;
  for (int i = 0; i < 4; ++i) v |= static_cast<uint32_t>(static_cast<uint8_t>(s[at + i])) << (8 * i);
  return v;
}

std::string EncodeRecord(RecordType type, double t_unix_s, std::string_view payload) {
  std::string body;
  body.reserve(kBodyHeaderBytes + payload.size());
  body.push_back(static_cast<char>(type));
  char t[8];
  std::memcpy(t, &t_unix_s, 8);  // little-endian hosts only (x86-64, arm64)
  body.append(t, 8);
  body.append(payload);
  std::string out;
  out.reserve(kFrameHeaderBytes + body.size());
  PutU32(out, static_cast<uint32_t>(body.size()));
  PutU32(out, static_cast<uint32_t>(
                  crc32(0, reinterpret_cast<const Bytef*>(body.data()), static_cast<uInt>(body.size()))));
  out += body;
  return out;
}

// Decodes records from the front of `bytes`; stops at the first torn or corrupt one and returns
// how many bytes were valid.
std::size_t DecodeRecords(std::string_view bytes, std::vector<Record>* records) {
  std::size_t at = 0;
  while (bytes.size() - at >= kFrameHeaderBytes) {
    const uint32_t len = GetU32(bytes, at);
    const uint32_t crc = GetU32(bytes, at + 4);
    if (len < kBodyHeaderBytes || bytes.size() - at - kFrameHeaderBytes < len) break;
    const std::string_view body = bytes.substr(at + kFrameHeaderBytes, len);
    if (crc32(0, reinterpret_cast<const Bytef*>(body.data()), static_cast<uInt>(body.size())) != crc) break;
    if (records != nullptr) {
      Record r;
      r.type = static_cast<RecordType>(static_cast<uint8_t>(body[0]));
      std::memcpy(&r.t_unix_s, body.data() + 1, 8);
      r.payload.assign(body.substr(kBodyHeaderBytes));
      records->push_back(std::move(r));
    }
    at += kFrameHeaderBytes + len;
  }
  return at;
}

bool IsSample(RecordType t) { return t != RecordType::kChunkHeader && t != RecordType::kEpisodeEnd; }

int64_t CountSamples(const std::vector<Record>& records) {
  return std::count_if(records.begin(), records.end(), [](const Record& r) { return IsSample(r.type); });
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
  try {
    return nlohmann::json::parse(ReadFile(path));
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error("spool: corrupt state file '" + path.string() + "': " + e.what());
  }
}

}  // namespace

nlohmann::json SpoolStatus::ToJson() const {
  return {{"episodes_recorded", episodes_recorded},
          {"samples_recorded", samples_recorded},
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
  samples_recorded_ = state.value("samples_sealed", int64_t{0});
  // Leftovers of an interrupted atomic write are never the truth.
  for (const auto& sub : {fs::path("open"), fs::path("outbox"), fs::path()}) {
    for (const auto& e : fs::directory_iterator(dir_ / sub)) {
      if (e.path().extension() == ".tmp") fs::remove(e.path());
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
    samples_recorded_ += CountSamples(records);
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
  ++episodes_recorded_;
  OpenPart();
  SaveState();
}

void Spool::OpenPart() {
  const fs::path path = PartPath(dir_, open_episode_, seq_);
  part_fd_ = ::open(path.c_str(), O_CREAT | O_EXCL | O_WRONLY | O_APPEND | O_CLOEXEC, 0644);
  if (part_fd_ < 0) ThrowErrno("create", path);
  SyncDir(path.parent_path());
  part_bytes_ = 0;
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
  WriteAll(part_fd_, frame.data(), frame.size(), path);
  if (options_.sync && ::fdatasync(part_fd_) != 0) ThrowErrno("fdatasync", path);
  part_bytes_ += frame.size();
}

void Spool::Append(RecordType type, double t_unix_s, std::string_view payload) {
  if (open_episode_.empty()) throw std::logic_error("spool: Append without an open episode");
  if (!IsSample(type)) throw std::invalid_argument("spool: header and end records are written by the spool itself");
  const std::size_t size = kFrameHeaderBytes + kBodyHeaderBytes + payload.size();
  if (size + kHeaderReserveBytes > options_.max_chunk_bytes) {
    throw std::invalid_argument("spool: a record of " + std::to_string(payload.size()) +
                                " bytes does not fit in a chunk of " +
                                std::to_string(options_.max_chunk_bytes) + " bytes");
  }
  if (part_bytes_ + size > options_.max_chunk_bytes) {
    Seal(false);
    ++seq_;
    OpenPart();
  }
  WriteRecord(type, t_unix_s, payload);
  ++samples_recorded_;
}

void Spool::EndEpisode(const nlohmann::json& summary) {
  if (open_episode_.empty()) return;
  const std::string payload = summary.is_null() ? "{}" : summary.dump();
  if (part_bytes_ + kFrameHeaderBytes + kBodyHeaderBytes + payload.size() > options_.max_chunk_bytes) {
    Seal(false);
    ++seq_;
    OpenPart();
  }
  WriteRecord(RecordType::kEpisodeEnd, NowUnix(), payload);
  Seal(true);
  open_episode_.clear();
  open_meta_ = nullptr;
  SaveState();
}

void Spool::Seal(bool last) {
  const fs::path part = PartPath(dir_, open_episode_, seq_);
  if (::fdatasync(part_fd_) != 0) ThrowErrno("fdatasync", part);
  ::close(part_fd_);
  part_fd_ = -1;
  fs::rename(part, ChunkPath(dir_, open_episode_, seq_, last));
  SyncDir(dir_ / "outbox");
  SyncDir(dir_ / "open");
  SaveState();
}

void Spool::SaveState() const {
  nlohmann::json state = ReadState(dir_);
  nlohmann::json episodes = state.value("episodes", nlohmann::json::array());
  if (!open_episode_.empty() && std::find(episodes.begin(), episodes.end(), open_episode_) == episodes.end()) {
    episodes.push_back(open_episode_);
    if (episodes.size() > kMaxRememberedEpisodes) episodes.erase(episodes.begin());
  }
  // Samples in the open part are counted from the part itself (by ReadStatus or on recovery).
  int64_t open_samples = 0;
  if (!open_episode_.empty()) {
    std::vector<Record> records;
    const fs::path part = PartPath(dir_, open_episode_, seq_);
    if (fs::exists(part)) DecodeRecords(ReadFile(part), &records);
    open_samples = CountSamples(records);
  }
  AtomicWrite(dir_ / "state.json", nlohmann::json{{"episodes_recorded", episodes_recorded_},
                                                  {"samples_sealed", samples_recorded_ - open_samples},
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
  if (removed) SyncDir(dir_ / "outbox");
  return removed;
}

SpoolStatus Spool::Status() const {
  SpoolStatus s = ReadStatus(dir_);
  s.episodes_recorded = episodes_recorded_;
  s.samples_recorded = samples_recorded_;
  s.open_episode = open_episode_;
  return s;
}

SpoolStatus Spool::ReadStatus(const fs::path& dir) {
  SpoolStatus s;
  if (!fs::exists(dir)) throw std::runtime_error("spool: no spool at '" + dir.string() + "'");
  const nlohmann::json state = ReadState(dir);
  s.episodes_recorded = state.value("episodes_recorded", int64_t{0});
  s.samples_recorded = state.value("samples_sealed", int64_t{0});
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
      s.samples_recorded += CountSamples(records);
      s.open_episode = name->episode_id;
    }
  }
  return s;
}

std::vector<Record> Spool::ParseChunk(std::string_view bytes) {
  std::vector<Record> records;
  if (DecodeRecords(bytes, &records) != bytes.size()) {
    throw std::runtime_error("spool: chunk is torn or corrupt after " + std::to_string(records.size()) + " records");
  }
  if (records.empty() || records.front().type != RecordType::kChunkHeader) {
    throw std::runtime_error("spool: chunk does not start with a header record");
  }
  return records;
}

}  // namespace erz::edge
