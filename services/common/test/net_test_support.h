// What the HTTP, TLS and stream tests share: a temp dir, a raw TCP socket to look at a server
// from below its clients (and below TLS), and pseudo-random test bytes.
#pragma once

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <random>
#include <string>
#include <system_error>

namespace erz::http::test_support {

// A fresh directory under the system's temp dir, removed with everything in it at the end.
class TempDir {
 public:
  explicit TempDir(const std::string& prefix)
      : path_(std::filesystem::temp_directory_path() /
              (prefix + std::to_string(::getpid()) + "_" + std::to_string(std::random_device{}()))) {
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

// `n` pseudo-random bytes, the same for the same seed.
inline std::string Pattern(std::size_t n, unsigned seed) {
  std::string s(n, '\0');
  std::mt19937 rng(seed);
  for (char& c : s) c = static_cast<char>(rng());
  return s;
}

// A plain blocking TCP socket to 127.0.0.1:port.
class RawSocket {
 public:
  explicit RawSocket(uint16_t port) : fd_(::socket(AF_INET, SOCK_STREAM, 0)) {
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(port);
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    connected_ = ::connect(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) == 0;
  }
  ~RawSocket() { ::close(fd_); }
  RawSocket(const RawSocket&) = delete;
  RawSocket& operator=(const RawSocket&) = delete;
  bool connected() const { return connected_; }

  // False when not all of `data` could be sent.
  [[nodiscard]] bool Send(const std::string& data) {
    return ::send(fd_, data.data(), data.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(data.size());
  }

  // Reads until `marker` has been seen (never, when empty), the peer closes or `limit` passes;
  // returns all read.
  std::string ReadUntil(const std::string& marker, std::chrono::milliseconds limit) {
    SetTimeout(limit);
    std::string got;
    char buf[1024];
    while (marker.empty() || got.find(marker) == std::string::npos) {
      const ssize_t n = ::recv(fd_, buf, sizeof(buf), 0);
      if (n <= 0) break;
      got.append(buf, static_cast<std::size_t>(n));
    }
    return got;
  }
  // Reads until the peer closes or `limit` passes; returns all read.
  std::string ReadToEnd(std::chrono::milliseconds limit) { return ReadUntil("", limit); }

  // Blocks until the peer closes, data arrives or `limit` passes; returns recv()'s result
  // (0 = orderly close by the server, -1 = limit reached or reset).
  ssize_t WaitForClose(std::chrono::milliseconds limit) {
    SetTimeout(limit);
    char buf[256];
    return ::recv(fd_, buf, sizeof(buf), 0);
  }

 private:
  void SetTimeout(std::chrono::milliseconds limit) {
    timeval tv{};
    tv.tv_sec = static_cast<time_t>(limit.count() / 1000);
    tv.tv_usec = static_cast<suseconds_t>((limit.count() % 1000) * 1000);
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
  }

  int fd_;
  bool connected_ = false;
};

}  // namespace erz::http::test_support
