// Whole-file reads and durable atomic writes on POSIX file descriptors (common/files.h).
#include "common/files.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <random>
#include <stdexcept>
#include <system_error>
#include <utility>

namespace erz {
namespace {

namespace fs = std::filesystem;

constexpr std::string_view kTempMarker = ".tmp-";
constexpr std::size_t kTempSuffixChars = 16;

std::string ErrnoText() { return std::strerror(errno); }

// 16 random hex digits for temp names (unique enough across processes and threads).
std::string RandomSuffix() {
  thread_local std::mt19937_64 rng{std::random_device{}() ^
                                   (static_cast<std::uint64_t>(::getpid()) << 32)};
  char buf[kTempSuffixChars + 1];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(rng()));
  return buf;
}

}  // namespace

std::string ReadFile(const fs::path& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) throw std::runtime_error("cannot read " + path.string() + ": " + ErrnoText());
  std::string out;
  char buf[1 << 16];
  for (;;) {
    const ssize_t n = ::read(fd, buf, sizeof buf);
    if (n < 0) {
      if (errno == EINTR) continue;
      const int err = errno;
      ::close(fd);
      throw std::runtime_error("cannot read " + path.string() + ": " + std::strerror(err));
    }
    if (n == 0) break;
    out.append(buf, static_cast<std::size_t>(n));
  }
  ::close(fd);
  return out;
}

AtomicFileWriter::AtomicFileWriter(fs::path path, mode_t mode)
    : path_(std::move(path)),
      tmp_(path_.parent_path() /
           ("." + path_.filename().string() + std::string(kTempMarker) + RandomSuffix())) {
  fd_ = ::open(tmp_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, mode);
  if (fd_ < 0) {
    throw std::runtime_error("WriteFileAtomic(" + path_.string() + "): create " + tmp_.string() +
                             ": " + ErrnoText());
  }
}

AtomicFileWriter::~AtomicFileWriter() {
  if (fd_ < 0) return;  // committed (or failed and cleaned up)
  ::close(fd_);
  std::error_code ec;
  fs::remove(tmp_, ec);
}

void AtomicFileWriter::Fail(const std::string& what) {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  std::error_code ec;
  fs::remove(tmp_, ec);
  throw std::runtime_error("WriteFileAtomic(" + path_.string() + "): " + what);
}

void AtomicFileWriter::Write(const void* data, std::size_t size) {
  if (fd_ < 0) throw std::logic_error("AtomicFileWriter::Write after Commit: " + path_.string());
  const char* p = static_cast<const char*>(data);
  while (size > 0) {
    const ssize_t n = ::write(fd_, p, size);
    if (n < 0) {
      if (errno == EINTR) continue;
      Fail("write: " + ErrnoText());
    }
    p += n;
    size -= static_cast<std::size_t>(n);
  }
}

void AtomicFileWriter::Commit() {
  if (fd_ < 0) throw std::logic_error("AtomicFileWriter::Commit twice: " + path_.string());
  if (::fsync(fd_) != 0) Fail("fsync: " + ErrnoText());
  const int fd = fd_;
  fd_ = -1;
  std::string error;
  if (::close(fd) != 0) error = "close: " + ErrnoText();
  if (error.empty() && ::rename(tmp_.c_str(), path_.c_str()) != 0) error = "rename: " + ErrnoText();
  if (!error.empty()) Fail(error);
  try {
    FsyncDirectory(path_.parent_path().empty() ? fs::path(".") : path_.parent_path());
  } catch (const std::runtime_error& e) {
    throw std::runtime_error("WriteFileAtomic(" + path_.string() + "): " + e.what());
  }
}

void WriteFileAtomic(const fs::path& path, std::string_view bytes, mode_t mode) {
  AtomicFileWriter out(path, mode);
  out.Write(bytes);
  out.Commit();
}

bool IsAtomicWriteTemp(const fs::path& path) {
  const std::string name = path.filename().string();
  if (name.size() < 1 + kTempMarker.size() + kTempSuffixChars || name[0] != '.') return false;
  const std::size_t marker = name.size() - kTempSuffixChars - kTempMarker.size();
  if (name.compare(marker, kTempMarker.size(), kTempMarker) != 0) return false;
  for (std::size_t i = name.size() - kTempSuffixChars; i < name.size(); ++i) {
    const char c = name[i];
    if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) return false;
  }
  return true;
}

void FsyncDirectory(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) throw std::runtime_error("fsync directory " + dir.string() + ": " + ErrnoText());
  const int rc = ::fsync(fd);
  const int err = errno;
  ::close(fd);
  if (rc != 0)
    throw std::runtime_error("fsync directory " + dir.string() + ": " + std::strerror(err));
}

}  // namespace erz
