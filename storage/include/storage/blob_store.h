// A content-addressed blob store on the file system: camera frames, HLS segments, episode chunks.
//
// A blob is named by the SHA-256 of its bytes, as 64 lowercase hex digits, and lives at
// ROOT/ab/cd/<sha> where "ab" and "cd" are the first four hex digits. Blobs are immutable:
// storing the same bytes twice stores them once. A Put is durable when it returns: the bytes
// go to a temporary file in ROOT/tmp, are fsync'ed, renamed into place and the directory is
// fsync'ed, so a crash leaves either the whole blob or none (at worst a stray temp file).
//
//   erz::storage::BlobStore blobs(data_dir / "blobs");
//   std::string sha = blobs.Put(jpeg_bytes);
//   std::vector<std::uint8_t> again = blobs.Get(sha);
//
// Thread safety: all methods may be called from any number of threads and processes at once
// (a Put racing another Put of the same bytes is fine: both return the same hash).
#pragma once

#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace erz::storage {

// The storage library's names for common/sha256.h's functions (code outside storage should use
// those), with errors as StorageError.
// SHA-256 of `bytes` as 64 lowercase hex digits.
std::string Sha256Hex(std::span<const std::uint8_t> bytes);
std::string Sha256Hex(std::string_view bytes);
// SHA-256 of a file's contents, read in pieces. Throws StorageError when it cannot be read.
std::string Sha256HexOfFile(const std::filesystem::path& path);

// True when `sha256_hex` is 64 lowercase hex digits.
bool IsSha256Hex(std::string_view sha256_hex);

class BlobStore {
 public:
  // Uses (and creates, with parents, if missing) the directory `root`.
  // Throws StorageError when it cannot be created.
  explicit BlobStore(std::filesystem::path root);

  const std::filesystem::path& root() const { return root_; }

  // Stores `bytes` and returns their SHA-256 hex. Idempotent: when the blob exists already
  // nothing is written. Throws StorageError on any I/O failure (no partial blob is left).
  std::string Put(std::span<const std::uint8_t> bytes);
  std::string Put(std::string_view bytes);

  // Stores the contents of the file at `path`, streamed (never all in memory), and returns
  // their SHA-256 hex. The source file is left as it is. Throws StorageError when it cannot
  // be read or the blob cannot be written.
  std::string PutFile(const std::filesystem::path& path);

  // The bytes of a blob. Does not re-hash them (see Verify).
  // Throws std::invalid_argument when `sha256_hex` is not a hash, NotFoundError when there is no
  // such blob, StorageError when it cannot be read.
  std::vector<std::uint8_t> Get(std::string_view sha256_hex) const;

  // Where the blob is (or would be) stored; it may not exist. For readers that want to stream
  // or mmap a blob, or hand a segment's path to a video decoder. Never write to it.
  // Throws std::invalid_argument when `sha256_hex` is not a hash.
  std::filesystem::path Path(std::string_view sha256_hex) const;

  // True when the blob exists. Throws std::invalid_argument when `sha256_hex` is not a hash.
  bool Has(std::string_view sha256_hex) const;

  // Re-hashes the stored blob: true when it exists and its bytes still hash to `sha256_hex`,
  // false when it is missing or corrupted. Throws std::invalid_argument when `sha256_hex` is
  // not a hash, StorageError when it exists but cannot be read.
  bool Verify(std::string_view sha256_hex) const;

  // Deletes a blob; returns false when there was none. Callers must know nothing refers to it
  // (there is no reference counting yet: deleting an episode leaves its blobs in place).
  bool Remove(std::string_view sha256_hex);

 private:
  std::filesystem::path root_;
};

}  // namespace erz::storage
