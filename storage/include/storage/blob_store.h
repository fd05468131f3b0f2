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
// Many blobs at once (a received chunk and its frames, several chunks together): BlobBatch below,
// which makes them durable with two file-system syncs in all instead of two fsyncs per blob.
//
// Thread safety: all methods may be called from any number of threads and processes at once
// (a Put racing another Put of the same bytes is fine: both return the same hash).
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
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

// A group commit of blobs. Add() writes each new blob to a temporary file in ROOT/tmp without
// syncing it; Commit() syncs the file system that holds ROOT (syncfs: every temporary file's
// bytes reach the disk), renames each temporary file into its content address, and syncs the
// file system once more (the renames and any new ab/cd directories). A blob is never at its
// address before its bytes are on the disk, so a crash or power loss at any point leaves each
// blob whole or absent (at worst a stray temporary file), as with BlobStore::Put. The cost is
// two syncs per batch whatever its size, where Put pays an fsync of the blob and one of its
// directory per blob; the price is that syncfs flushes everything dirty on that file system,
// other writers' data included (keep the blob directory on a file system of its own when they
// write a lot).
//
//   erz::storage::BlobBatch batch(store.blobs());
//   std::string sha = batch.Add(frame_jpeg);  // not yet at blobs.Path(sha)
//   batch.Commit();                           // now durable: rows may refer to it
//
// Thread safety: one thread uses a BlobBatch; batches and Puts may run at once on one store.
class BlobBatch {
 public:
  // `store` must outlive the batch. Opens ROOT, so that Commit reports write-back errors of
  // everything written from now on. Throws StorageError when it cannot be opened.
  explicit BlobBatch(BlobStore& store);
  // Without Commit (an exception on the way): removes the temporary files; stores nothing.
  ~BlobBatch();
  BlobBatch(const BlobBatch&) = delete;
  BlobBatch& operator=(const BlobBatch&) = delete;

  // Returns the SHA-256 hex of `bytes` and, unless the blob is stored already (with its size)
  // or added to this batch before, writes them to a temporary file. The blob is at its address
  // only once Commit returns. Throws StorageError on an I/O failure (nothing is left of this
  // blob then), std::logic_error after Commit.
  std::string Add(std::string_view bytes);
  // Add, for bytes whose SHA-256 hex the caller computed already (`sha`, which must be exactly
  // Sha256Hex(bytes): a wrong one would store bytes under another address). Returns sha.
  std::string AddHashed(std::string_view bytes, const std::string& sha);

  // Makes every added blob durable at its address (see the class comment); nothing to do when
  // none was new. Throws StorageError when a sync or rename fails: the blobs renamed before the
  // failure are whole (their bytes were synced), the rest are not stored. Once only.
  void Commit();

  // The new blobs this batch writes (those Add found neither stored, damaged or whole, nor added
  // before), by hash, with their sizes: what a caller may Remove again when nothing it committed
  // refers to one after all.
  const std::map<std::string, std::size_t>& written() const { return sizes_; }

 private:
  BlobStore& store_;
  int root_fd_ = -1;
  bool committed_ = false;
  std::map<std::string, std::filesystem::path> temps_;  // hash -> its temporary file
  std::map<std::string, std::size_t> sizes_;            // written(): new blobs -> bytes
};

}  // namespace erz::storage
