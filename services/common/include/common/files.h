// Whole-file reads and durable, atomic whole-file writes.
//
// WriteFileAtomic is the one way this code replaces a small file (a manifest, a state file, a
// key, a signature) so that a crash or power loss leaves the old content or the new, never a
// mix: the bytes go to a temporary file beside the target, are fsync'ed, renamed over the
// target, and the directory is fsync'ed.
#pragma once

#include <sys/types.h>

#include <cstddef>
#include <filesystem>
#include <string>
#include <string_view>

namespace erz {

// The whole content of the file at `path`, as bytes. Throws std::runtime_error
// "cannot read PATH: REASON" when it cannot be opened or read (missing, a directory, no
// permission, an I/O error).
std::string ReadFile(const std::filesystem::path& path);

// Replaces (or creates) `path` with `bytes`, durably and atomically (see the file comment). The
// temporary file is DIR/.NAME.tmp-<16 hex digits> (IsAtomicWriteTemp), created exclusively with
// `mode` (less the umask), so concurrent writers of one path never share one; the last rename
// wins. Throws std::runtime_error "WriteFileAtomic(PATH): STEP: REASON" when any step fails
// (e.g. the directory does not exist); the temporary file is removed then, and `path` is as it
// was unless only the final directory fsync failed.
void WriteFileAtomic(const std::filesystem::path& path, std::string_view bytes, mode_t mode = 0644);

// The streaming form of WriteFileAtomic, for content built piece by piece (a state dict, a frame
// cache): Write() appends to the temporary file, Commit() makes it `path` durably and atomically.
// Destroyed without Commit() (an exception on the way), it removes the temporary file and leaves
// `path` as it was. Errors are std::runtime_error "WriteFileAtomic(PATH): STEP: REASON".
class AtomicFileWriter {
 public:
  explicit AtomicFileWriter(std::filesystem::path path, mode_t mode = 0644);
  ~AtomicFileWriter();
  AtomicFileWriter(const AtomicFileWriter&) = delete;
  AtomicFileWriter& operator=(const AtomicFileWriter&) = delete;

  void Write(const void* data, std::size_t size);
  void Write(std::string_view bytes) { Write(bytes.data(), bytes.size()); }
  // fsync, rename over `path`, fsync the directory. Once only.
  void Commit();

 private:
  [[noreturn]] void Fail(const std::string& what);
  std::filesystem::path path_, tmp_;
  int fd_ = -1;
};

// True when `path` names a temporary file of WriteFileAtomic: one a crash may leave behind,
// which is never the truth and may be deleted when no write is in flight.
bool IsAtomicWriteTemp(const std::filesystem::path& path);

// fsyncs the directory `dir`, making a rename, creation or removal in it durable. Throws
// std::runtime_error "fsync directory DIR: REASON" when it cannot be opened or synced.
void FsyncDirectory(const std::filesystem::path& dir);

}  // namespace erz
