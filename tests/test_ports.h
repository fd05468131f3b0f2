// Port picking for integration tests that start servers on fixed consecutive ports (erz-sim's
// --http-port-base P serves P-1 .. P+N-1).
#pragma once

#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <random>
#include <stdexcept>

namespace erz::testing {

// True if 127.0.0.1:port can be bound right now.
inline bool PortIsFree(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return false;
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  const bool ok = ::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0;
  ::close(fd);
  return ok;
}

// A base port P such that P-1 .. P+count-1 are all free now, below Linux's ephemeral range
// (32768+) so that client sockets of concurrently running tests cannot take them.
inline int PickPortBase(int count) {
  std::mt19937 rng(std::random_device{}());
  for (int attempt = 0; attempt < 200; ++attempt) {
    const int base = 11000 + static_cast<int>(rng() % 20000);
    bool free = true;
    for (int p = base - 1; free && p < base + count; ++p) free = PortIsFree(p);
    if (free) return base;
  }
  throw std::runtime_error("no free range of " + std::to_string(count + 1) + " ports found");
}

}  // namespace erz::testing
