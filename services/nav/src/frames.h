// Internal to erz_nav: camera frames decoded to 96x96 RGB and their on-disk cache.
//
// Kept free of libtorch so that this translation unit compiles quickly: the caller owns the
// pixel buffer (the storage of a uint8 tensor [F, 3, 96, 96]).
//
// Cache file (little-endian, as written on this machine):
//   "ERZF96\0\0" (8 bytes), u32 format version, u32 image size (96), u64 frame count,
//   u64 hash of the frame index (FrameIndexHash), then F * 3 * 96 * 96 bytes (CHW, RGB).
// A file whose header or length does not match is ignored (and rewritten).
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "storage/blob_store.h"
#include "storage/records.h"

namespace erz::nav::internal {

inline constexpr int kFrameSide = 96;
inline constexpr std::int64_t kFrameBytes = 3LL * kFrameSide * kFrameSide;

// A hash of everything that decides the decoded pixels: each frame's seq, time, blob, media and
// index in its blob, in order, and the decoder's format version.
std::uint64_t FrameIndexHash(const std::vector<storage::Frame>& frames);

// The cache file for an episode's frame index: DIR/<episode, made file-name safe>-<hash>.bin.
std::filesystem::path FrameCachePath(const std::filesystem::path& cache_dir,
                                     const std::string& episode_id, std::uint64_t hash);

// Fills out[i * kFrameBytes ...] with frame i (resized with INTER_AREA, BGR -> RGB, CHW).
// JPEG blobs are decoded with cv::imdecode; each episode chunk blob (media "chunk") is read and
// parsed once for all its frames, each JPEG then decoded the same way; each HLS-segment blob is
// decoded once, sequentially, for all the frames that come from it. `progress` (may be empty)
// is called with (frames decoded, total). Throws std::runtime_error naming the episode and the
// frame's seq when a frame cannot be decoded (blob missing, unreadable, corrupt, or a segment or
// chunk shorter than its index), std::invalid_argument for an unknown media.
void DecodeFrames(const storage::BlobStore& blobs, const std::string& episode_id,
                  const std::vector<storage::Frame>& frames, std::uint8_t* out,
                  const std::function<void(std::int64_t, std::int64_t)>& progress);

// Reads a cache file into out (count * kFrameBytes bytes). False when the file is missing,
// short, or its header does not match (count, hash, version); never throws for bad files.
bool ReadFrameCache(const std::filesystem::path& file, std::uint64_t hash, std::int64_t count,
                    std::uint8_t* out);

// Writes a cache file through a temp file in the same folder and a rename (creating the
// folder). Throws std::runtime_error naming the path when it cannot be written.
void WriteFrameCache(const std::filesystem::path& file, std::uint64_t hash, std::int64_t count,
                     const std::uint8_t* pixels);

// Cache when it is there and valid, else decode and (when cache_dir is not empty) write it.
// Returns true when the pixels came from the cache.
bool LoadFrames(const storage::BlobStore& blobs, const std::string& episode_id,
                const std::vector<storage::Frame>& frames, const std::filesystem::path& cache_dir,
                std::uint8_t* out, const std::function<void(std::int64_t, std::int64_t)>& progress);

}  // namespace erz::nav::internal
