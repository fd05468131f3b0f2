// Frame decoding to 96x96 RGB and the frame cache (see frames.h).
#include "frames.h"

#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#include <random>
#include <stdexcept>

#include "common/files.h"
#include "edge/chunk.h"
#include "nav/policy.h"

namespace erz::nav::internal {
namespace {

namespace fs = std::filesystem;

constexpr char kMagic[8] = {'E', 'R', 'Z', 'F', '9', '6', '\0', '\0'};
// Bump when the decoded pixels of the same frames change (resize method, colour order, ...).
constexpr std::uint32_t kFormatVersion = 1;
constexpr std::size_t kHeaderBytes = 8 + 4 + 4 + 8 + 8;

std::uint64_t Fnv1a(std::uint64_t h, const void* data, std::size_t n) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (std::size_t i = 0; i < n; ++i) {
    h ^= p[i];
    h *= 0x100000001b3ULL;
  }
  return h;
}

std::string FrameName(const std::string& episode_id, const storage::Frame& f) {
  return "episode " + episode_id + ": frame seq " + std::to_string(f.seq) + " (" + f.media +
         " blob " + f.blob_sha256.substr(0, 12) + ", index " + std::to_string(f.index_in_blob) +
         ")";
}

// Resizes a decoded BGR image into out (CHW RGB, 96x96): nav::Frame96, the conversion the
// deployed policy uses too.
void Store96(const cv::Mat& bgr, std::uint8_t* out) { Frame96(bgr, out); }

std::vector<std::uint8_t> GetBlob(const storage::BlobStore& blobs, const std::string& episode_id,
                                  const storage::Frame& f) {
  try {
    return blobs.Get(f.blob_sha256);
  } catch (const std::exception& e) {
    throw std::runtime_error(FrameName(episode_id, f) + " cannot be decoded: " + e.what());
  }
}

// A temp file that is removed when it goes out of scope.
class TempFile {
 public:
  explicit TempFile(const std::string& suffix) {
    static std::atomic<std::uint64_t> counter{0};
    path_ = fs::temp_directory_path() /
            ("erz_nav_" + std::to_string(::getpid()) + "_" + std::to_string(counter++) + "_" +
             std::to_string(std::random_device{}()) + suffix);
  }
  ~TempFile() {
    std::error_code ec;
    fs::remove(path_, ec);
  }
  TempFile(const TempFile&) = delete;
  TempFile& operator=(const TempFile&) = delete;
  const fs::path& path() const { return path_; }

 private:
  fs::path path_;
};

void WriteAll(const fs::path& path, const std::uint8_t* data, std::size_t n) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) throw std::runtime_error("cannot create " + path.string() + ": " + std::strerror(errno));
  const bool ok = std::fwrite(data, 1, n, f) == n;
  const int err = errno;
  if (std::fclose(f) != 0 || !ok) {
    throw std::runtime_error("cannot write " + path.string() + ": " + std::strerror(err));
  }
}

// Decodes the frames `which` (indices into frames, all from one segment blob) into out.
void DecodeSegment(const storage::BlobStore& blobs, const std::string& episode_id,
                   const std::vector<storage::Frame>& frames, const std::vector<int>& which,
                   std::uint8_t* out, std::int64_t* done,
                   const std::function<void(std::int64_t, std::int64_t)>& progress) {
  const storage::Frame& first = frames[which.front()];
  // Frames wanted per index in the segment (two frames may share one picture).
  std::map<std::int64_t, std::vector<int>> by_index;
  for (int i : which) by_index[frames[i].index_in_blob].push_back(i);
  const std::vector<std::uint8_t> bytes = GetBlob(blobs, episode_id, first);
  TempFile ts(".ts");
  WriteAll(ts.path(), bytes.data(), bytes.size());
  cv::VideoCapture cap;
  try {
    cap.open(ts.path().string(), cv::CAP_FFMPEG);
  } catch (const cv::Exception&) {
  }
  if (!cap.isOpened()) {
    throw std::runtime_error(FrameName(episode_id, first) +
                             " cannot be decoded: the segment does not open as video");
  }
  cv::Mat image;
  std::int64_t index = 0;
  for (const auto& [want, list] : by_index) {
    bool ok = true;
    try {
      while (ok && index <= want) {
        ok = cap.read(image) && !image.empty();
        if (ok) ++index;
      }
    } catch (const cv::Exception&) {
      ok = false;
    }
    if (!ok) {
      throw std::runtime_error(FrameName(episode_id, frames[list.front()]) +
                               " cannot be decoded: the segment has only " + std::to_string(index) +
                               " frames");
    }
    cv::Mat bgr = image;
    if (image.channels() == 1) cv::cvtColor(image, bgr, cv::COLOR_GRAY2BGR);
    for (int i : list) {
      Store96(bgr, out + i * kFrameBytes);
      ++*done;
      if (progress) progress(*done, static_cast<std::int64_t>(frames.size()));
    }
  }
}

// Decodes frame f's JPEG `bytes` (one row of bytes) into out (Store96); throws naming the frame
// when they are not a readable JPEG.
void DecodeJpeg(const std::string& episode_id, const storage::Frame& f, const cv::Mat& bytes,
                std::uint8_t* out) {
  cv::Mat image;
  try {
    image = cv::imdecode(bytes, cv::IMREAD_COLOR);
  } catch (const cv::Exception&) {
    image.release();
  }
  if (image.empty()) {
    throw std::runtime_error(FrameName(episode_id, f) + " cannot be decoded: not a readable JPEG");
  }
  Store96(image, out);
}

// Decodes the frames `which` (indices into frames, all from one episode chunk blob: media
// "chunk", index_in_blob the frame record's index among the chunk's frame records) into out.
void DecodeChunkFrames(const storage::BlobStore& blobs, const std::string& episode_id,
                       const std::vector<storage::Frame>& frames, const std::vector<int>& which,
                       std::uint8_t* out, std::int64_t* done,
                       const std::function<void(std::int64_t, std::int64_t)>& progress) {
  const storage::Frame& first = frames[which.front()];
  const std::vector<std::uint8_t> bytes = GetBlob(blobs, episode_id, first);
  std::vector<edge::RecordView> records;
  try {
    records = edge::ParseChunkViews(
        std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()));
  } catch (const std::exception& e) {
    throw std::runtime_error(FrameName(episode_id, first) + " cannot be decoded: " + e.what());
  }
  std::vector<std::string_view> jpegs;
  for (const edge::RecordView& r : records) {
    if (r.type == edge::RecordType::kFrame) jpegs.push_back(r.payload);
  }
  for (int i : which) {
    const storage::Frame& f = frames[i];
    if (f.index_in_blob >= static_cast<std::int64_t>(jpegs.size())) {
      throw std::runtime_error(FrameName(episode_id, f) + " cannot be decoded: the chunk has only " +
                               std::to_string(jpegs.size()) + " frames");
    }
    const std::string_view jpeg = jpegs[static_cast<std::size_t>(f.index_in_blob)];
    DecodeJpeg(episode_id, f,
               cv::Mat(1, static_cast<int>(jpeg.size()), CV_8U, const_cast<char*>(jpeg.data())),
               out + i * kFrameBytes);
    ++*done;
    if (progress) progress(*done, static_cast<std::int64_t>(frames.size()));
  }
}

}  // namespace

std::uint64_t FrameIndexHash(const std::vector<storage::Frame>& frames) {
  std::uint64_t h = 0xcbf29ce484222325ULL;
  h = Fnv1a(h, &kFormatVersion, sizeof kFormatVersion);
  const int side = kFrameSide;
  h = Fnv1a(h, &side, sizeof side);
  for (const auto& f : frames) {
    h = Fnv1a(h, &f.seq, sizeof f.seq);
    h = Fnv1a(h, &f.t_unix_s, sizeof f.t_unix_s);
    h = Fnv1a(h, f.blob_sha256.data(), f.blob_sha256.size());
    h = Fnv1a(h, f.media.data(), f.media.size());
    h = Fnv1a(h, &f.index_in_blob, sizeof f.index_in_blob);
  }
  return h;
}

fs::path FrameCachePath(const fs::path& cache_dir, const std::string& episode_id,
                        std::uint64_t hash) {
  std::string safe = episode_id;
  for (char& c : safe) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '-' || c == '_' || c == '.';
    if (!ok) c = '_';
  }
  if (safe.empty() || safe[0] == '.') safe = "_" + safe;
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(hash));
  return cache_dir / (safe + "-" + hex + ".bin");
}

void DecodeFrames(const storage::BlobStore& blobs, const std::string& episode_id,
                  const std::vector<storage::Frame>& frames, std::uint8_t* out,
                  const std::function<void(std::int64_t, std::int64_t)>& progress) {
  const auto total = static_cast<std::int64_t>(frames.size());
  std::int64_t done = 0;
  // Segment and chunk blobs in order of their first frame, each read once.
  std::vector<std::string> order, chunk_order;
  std::map<std::string, std::vector<int>> segments, chunks;
  for (int i = 0; i < static_cast<int>(frames.size()); ++i) {
    const storage::Frame& f = frames[i];
    if (f.media == "jpeg") {
      const std::vector<std::uint8_t> bytes = GetBlob(blobs, episode_id, f);
      DecodeJpeg(episode_id, f, cv::Mat(bytes), out + i * kFrameBytes);
      ++done;
      if (progress) progress(done, total);
    } else if (f.media == "hls-segment") {
      auto [it, fresh] = segments.try_emplace(f.blob_sha256);
      if (fresh) order.push_back(f.blob_sha256);
      it->second.push_back(i);
    } else if (f.media == "chunk") {
      auto [it, fresh] = chunks.try_emplace(f.blob_sha256);
      if (fresh) chunk_order.push_back(f.blob_sha256);
      it->second.push_back(i);
    } else {
      throw std::invalid_argument(FrameName(episode_id, f) + ": unknown media '" + f.media + "'");
    }
  }
  for (const std::string& sha : chunk_order) {
    DecodeChunkFrames(blobs, episode_id, frames, chunks[sha], out, &done, progress);
  }
  for (const std::string& sha : order) {
    DecodeSegment(blobs, episode_id, frames, segments[sha], out, &done, progress);
  }
}

bool ReadFrameCache(const fs::path& file, std::uint64_t hash, std::int64_t count,
                    std::uint8_t* out) {
  std::error_code ec;
  const std::uintmax_t size = fs::file_size(file, ec);
  if (ec || size != kHeaderBytes + static_cast<std::uintmax_t>(count * kFrameBytes)) return false;
  std::ifstream in(file, std::ios::binary);
  if (!in) return false;
  char magic[8];
  std::uint32_t version = 0, side = 0;
  std::uint64_t n = 0, h = 0;
  in.read(magic, sizeof magic);
  in.read(reinterpret_cast<char*>(&version), sizeof version);
  in.read(reinterpret_cast<char*>(&side), sizeof side);
  in.read(reinterpret_cast<char*>(&n), sizeof n);
  in.read(reinterpret_cast<char*>(&h), sizeof h);
  if (!in || std::memcmp(magic, kMagic, sizeof magic) != 0 || version != kFormatVersion ||
      side != static_cast<std::uint32_t>(kFrameSide) || n != static_cast<std::uint64_t>(count) ||
      h != hash) {
    return false;
  }
  in.read(reinterpret_cast<char*>(out), static_cast<std::streamsize>(count * kFrameBytes));
  return static_cast<bool>(in) && in.gcount() == static_cast<std::streamsize>(count * kFrameBytes);
}

void WriteFrameCache(const fs::path& file, std::uint64_t hash, std::int64_t count,
                     const std::uint8_t* pixels) {
  std::error_code ec;
  fs::create_directories(file.parent_path(), ec);
  if (ec) {
    throw std::runtime_error("frame cache: cannot create " + file.parent_path().string() + ": " +
                             ec.message());
  }
  std::string header(kHeaderBytes, '\0');
  const std::uint32_t version = kFormatVersion, side = kFrameSide;
  const auto n = static_cast<std::uint64_t>(count);
  std::memcpy(header.data(), kMagic, 8);
  std::memcpy(header.data() + 8, &version, 4);
  std::memcpy(header.data() + 12, &side, 4);
  std::memcpy(header.data() + 16, &n, 8);
  std::memcpy(header.data() + 24, &hash, 8);
  try {
    AtomicFileWriter out(file);
    out.Write(header);
    out.Write(pixels, static_cast<std::size_t>(count * kFrameBytes));
    out.Commit();
  } catch (const std::runtime_error& e) {
    throw std::runtime_error("frame cache: cannot write " + file.string() + ": " + e.what());
  }
}

bool LoadFrames(const storage::BlobStore& blobs, const std::string& episode_id,
                const std::vector<storage::Frame>& frames, const fs::path& cache_dir,
                std::uint8_t* out,
                const std::function<void(std::int64_t, std::int64_t)>& progress) {
  const auto count = static_cast<std::int64_t>(frames.size());
  if (cache_dir.empty()) {
    DecodeFrames(blobs, episode_id, frames, out, progress);
    return false;
  }
  const std::uint64_t hash = FrameIndexHash(frames);
  const fs::path file = FrameCachePath(cache_dir, episode_id, hash);
  if (ReadFrameCache(file, hash, count, out)) return true;
  DecodeFrames(blobs, episode_id, frames, out, progress);
  WriteFrameCache(file, hash, count, out);
  return false;
}

}  // namespace erz::nav::internal
