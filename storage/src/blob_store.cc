// The file-system blob store: SHA-256 from common/sha256.h, durable writes by temp file + rename,
// one by one (BlobStore::Put) or as a group commit (BlobBatch).
#include "storage/blob_store.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <memory>
#include <random>
#include <stdexcept>
#include <string>
#include <system_error>

#include "common/files.h"
#include "common/sha256.h"
#include "storage/errors.h"

namespace erz::storage {
namespace {

namespace fs = std::filesystem;

constexpr std::size_t kReadBlock = 1 << 20;

std::string ErrnoText() { return std::strerror(errno); }

// Runs `f`, turning a std::runtime_error of common's (SHA-256, files) into a StorageError with
// the same message.
template <typename F>
auto AsStorageError(F&& f) {
  try {
    return f();
  } catch (const StorageError&) {
    throw;
  } catch (const std::runtime_error& e) {
    throw StorageError(e.what());
  }
}

// common's SHA-256, its errors as StorageError (the storage library's contract).
class Hasher {
 public:
  Hasher() : sha_(AsStorageError([] { return std::make_unique<Sha256>(); })) {}
  void Update(const void* data, std::size_t size) {
    AsStorageError([&] { sha_->Update(data, size); });
  }
  std::string FinalHex() {
    return AsStorageError([&] { return sha_->FinalHex(); });
  }

 private:
  std::unique_ptr<Sha256> sha_;
};

// An open file descriptor, closed on destruction.
class Fd {
 public:
  explicit Fd(int fd) : fd_(fd) {}
  ~Fd() {
    if (fd_ >= 0) ::close(fd_);
  }
  Fd(const Fd&) = delete;
  Fd& operator=(const Fd&) = delete;
  int get() const { return fd_; }
  // Closes now, reporting the error (close can report a deferred write error).
  int Close() {
    int rc = ::close(fd_);
    fd_ = -1;
    return rc;
  }

 private:
  int fd_;
};

void WriteAll(int fd, const void* data, std::size_t size, const std::string& what) {
  const char* p = static_cast<const char*>(data);
  while (size > 0) {
    ssize_t n = ::write(fd, p, size);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw StorageError(what + ": write failed: " + ErrnoText());
    }
    p += n;
    size -= static_cast<std::size_t>(n);
  }
}

void FsyncDir(const fs::path& dir, const std::string& what) {
  AsStorageError([&] {
    try {
      FsyncDirectory(dir);
    } catch (const std::runtime_error& e) {
      throw std::runtime_error(what + ": " + e.what());
    }
  });
}

void CheckHash(std::string_view sha, std::string_view op) {
  if (!IsSha256Hex(sha)) {
    throw std::invalid_argument(std::string(op) + ": '" + std::string(sha) +
                                "' is not a SHA-256 hex digest (64 lowercase hex digits)");
  }
}

// A unique temp-file name inside ROOT/tmp (same file system as the final place, so rename
// is atomic).
fs::path TempPath(const fs::path& root) {
  static std::atomic<std::uint64_t> counter{0};
  thread_local std::mt19937_64 rng{std::random_device{}()};
  return root / "tmp" /
         ("put-" + std::to_string(::getpid()) + "-" + std::to_string(counter++) + "-" +
          std::to_string(rng()));
}

// Hashes the bytes produced by `feed` while writing them to a temp file, then moves the file
// into its content address. `feed(write)` calls `write(data, size)` for each piece.
template <typename Feed>
std::string StoreStreamed(const fs::path& root, const std::string& what, Feed&& feed,
                          auto&& path_of, bool replace_existing) {
  fs::path tmp = TempPath(root);
  Fd fd(::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644));
  if (fd.get() < 0) {
    throw StorageError(what + ": create " + tmp.string() + ": " + ErrnoText());
  }
  std::string sha;
  try {
    Hasher h;
    feed([&](const void* data, std::size_t size) {
      h.Update(data, size);
      WriteAll(fd.get(), data, size, what);
    });
    sha = h.FinalHex();
    if (::fsync(fd.get()) != 0) throw StorageError(what + ": fsync: " + ErrnoText());
    if (fd.Close() != 0) throw StorageError(what + ": close: " + ErrnoText());
    fs::path dest = path_of(sha);
    std::error_code ec;
    if (!replace_existing && fs::exists(dest, ec)) {
      fs::remove(tmp, ec);
      return sha;  // already stored: content-addressed, so identical
    }
    fs::create_directories(dest.parent_path(), ec);
    if (ec)
      throw StorageError(what + ": mkdir " + dest.parent_path().string() + ": " + ec.message());
    if (::rename(tmp.c_str(), dest.c_str()) != 0) {
      throw StorageError(what + ": rename into " + dest.string() + ": " + ErrnoText());
    }
    FsyncDir(dest.parent_path(), what);
  } catch (...) {
    std::error_code ec;
    fs::remove(tmp, ec);
    throw;
  }
  return sha;
}

}  // namespace

std::string Sha256Hex(std::span<const std::uint8_t> bytes) {
  return AsStorageError([&] { return erz::Sha256Hex(bytes); });
}

std::string Sha256Hex(std::string_view bytes) {
  return AsStorageError([&] { return erz::Sha256Hex(bytes); });
}

std::string Sha256HexOfFile(const fs::path& path) {
  return AsStorageError([&] { return erz::Sha256HexOfFile(path); });
}

bool IsSha256Hex(std::string_view s) { return erz::IsSha256Hex(s); }

BlobStore::BlobStore(fs::path root) : root_(std::move(root)) {
  std::error_code ec;
  fs::create_directories(root_ / "tmp", ec);
  if (ec)
    throw StorageError("BlobStore: cannot create " + (root_ / "tmp").string() + ": " +
                       ec.message());
}

std::string BlobStore::Put(std::span<const std::uint8_t> bytes) {
  return Put(std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()));
}

std::string BlobStore::Put(std::string_view bytes) {
  // Hash first: when the blob exists (the common case for re-sent chunks) nothing is written.
  // A stored blob of the wrong size is damaged: it is replaced (rename is atomic).
  std::string sha = Sha256Hex(bytes);
  std::error_code ec;
  if (Has(sha) && fs::file_size(Path(sha), ec) == bytes.size() && !ec) return sha;
  return StoreStreamed(
      root_, "BlobStore::Put(" + sha + ")",
      [&](auto&& write) { write(bytes.data(), bytes.size()); },
      [&](const std::string& s) { return Path(s); }, /*replace_existing=*/true);
}

std::string BlobStore::PutFile(const fs::path& path) {
  const std::string what = "BlobStore::PutFile(" + path.string() + ")";
  Fd in(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (in.get() < 0) throw StorageError(what + ": open: " + ErrnoText());
  return StoreStreamed(
      root_, what,
      [&](auto&& write) {
        std::vector<char> buf(kReadBlock);
        for (;;) {
          ssize_t n = ::read(in.get(), buf.data(), buf.size());
          if (n < 0) {
            if (errno == EINTR) continue;
            throw StorageError(what + ": read: " + ErrnoText());
          }
          if (n == 0) break;
          write(buf.data(), static_cast<std::size_t>(n));
        }
      },
      [&](const std::string& s) { return Path(s); }, /*replace_existing=*/false);
}

std::vector<std::uint8_t> BlobStore::Get(std::string_view sha) const {
  CheckHash(sha, "BlobStore::Get");
  const std::string what = "BlobStore::Get(" + std::string(sha) + ")";
  fs::path p = Path(sha);
  Fd fd(::open(p.c_str(), O_RDONLY | O_CLOEXEC));
  if (fd.get() < 0) {
    if (errno == ENOENT) throw NotFoundError(what + ": no such blob");
    throw StorageError(what + ": open: " + ErrnoText());
  }
  struct stat st {};
  if (::fstat(fd.get(), &st) != 0) throw StorageError(what + ": stat: " + ErrnoText());
  std::vector<std::uint8_t> out(static_cast<std::size_t>(st.st_size));
  std::size_t off = 0;
  while (off < out.size()) {
    ssize_t n = ::read(fd.get(), out.data() + off, out.size() - off);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw StorageError(what + ": read: " + ErrnoText());
    }
    if (n == 0) break;
    off += static_cast<std::size_t>(n);
  }
  out.resize(off);
  return out;
}

fs::path BlobStore::Path(std::string_view sha) const {
  CheckHash(sha, "BlobStore::Path");
  return root_ / std::string(sha.substr(0, 2)) / std::string(sha.substr(2, 2)) / std::string(sha);
}

bool BlobStore::Has(std::string_view sha) const {
  CheckHash(sha, "BlobStore::Has");
  std::error_code ec;
  return fs::is_regular_file(Path(sha), ec);
}

bool BlobStore::Verify(std::string_view sha) const {
  CheckHash(sha, "BlobStore::Verify");
  if (!Has(sha)) return false;
  return Sha256HexOfFile(Path(sha)) == sha;
}

BlobBatch::BlobBatch(BlobStore& store) : store_(store) {
  root_fd_ = ::open(store_.root().c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (root_fd_ < 0) {
    throw StorageError("BlobBatch: open " + store_.root().string() + ": " + ErrnoText());
  }
}

BlobBatch::~BlobBatch() {
  std::error_code ec;
  for (const auto& [sha, tmp] : temps_) fs::remove(tmp, ec);
  ::close(root_fd_);
}

std::string BlobBatch::Add(std::string_view bytes) { return AddHashed(bytes, Sha256Hex(bytes)); }

std::string BlobBatch::AddHashed(std::string_view bytes, const std::string& sha) {
  if (committed_) throw std::logic_error("BlobBatch::Add after Commit");
  CheckHash(sha, "BlobBatch::AddHashed");
  if (temps_.count(sha) != 0) return sha;
  // As in Put: a stored blob of the wrong size is damaged, and the batch replaces it.
  std::error_code ec;
  const bool present = store_.Has(sha);
  if (present && fs::file_size(store_.Path(sha), ec) == bytes.size() && !ec) return sha;
  const std::string what = "BlobBatch::Add(" + sha + ")";
  const fs::path tmp = TempPath(store_.root());
  Fd fd(::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644));
  if (fd.get() < 0) throw StorageError(what + ": create " + tmp.string() + ": " + ErrnoText());
  try {
    WriteAll(fd.get(), bytes.data(), bytes.size(), what);
    if (fd.Close() != 0) throw StorageError(what + ": close: " + ErrnoText());
  } catch (...) {
    fs::remove(tmp, ec);
    throw;
  }
  temps_.emplace(sha, tmp);
  if (!present) sizes_.emplace(sha, bytes.size());
  return sha;
}

void BlobBatch::Commit() {
  if (committed_) throw std::logic_error("BlobBatch::Commit twice");
  committed_ = true;
  if (temps_.empty()) return;
  const std::string what = "BlobBatch::Commit(" + std::to_string(temps_.size()) + " blobs in " +
                           store_.root().string() + ")";
  // The bytes first, then the names: a blob is at its address only with its bytes on the disk.
  if (::syncfs(root_fd_) != 0) throw StorageError(what + ": syncfs: " + ErrnoText());
  for (auto it = temps_.begin(); it != temps_.end(); it = temps_.erase(it)) {
    const fs::path dest = store_.Path(it->first);
    std::error_code ec;
    fs::create_directories(dest.parent_path(), ec);
    if (ec)
      throw StorageError(what + ": mkdir " + dest.parent_path().string() + ": " + ec.message());
    if (::rename(it->second.c_str(), dest.c_str()) != 0) {
      throw StorageError(what + ": rename into " + dest.string() + ": " + ErrnoText());
    }
  }
  if (::syncfs(root_fd_) != 0) throw StorageError(what + ": syncfs: " + ErrnoText());
}

bool BlobStore::Remove(std::string_view sha) {
  CheckHash(sha, "BlobStore::Remove");
  std::error_code ec;
  bool removed = fs::remove(Path(sha), ec);
  if (ec) throw StorageError("BlobStore::Remove(" + std::string(sha) + "): " + ec.message());
  return removed;
}

}  // namespace erz::storage
