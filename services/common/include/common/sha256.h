// SHA-256 (OpenSSL EVP) as 64 lowercase hex digits: of bytes, of a file, or fed piece by piece.
// Blobs, chunks, model weights and tokens are named or checked by these digests.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <span>
#include <string>
#include <string_view>

namespace erz {

// SHA-256 of `bytes` as 64 lowercase hex digits. Throws std::runtime_error only when OpenSSL
// fails (it does not for valid input).
std::string Sha256Hex(std::string_view bytes);
std::string Sha256Hex(std::span<const std::uint8_t> bytes);

// The 32 raw bytes of the SHA-256 of `bytes`. Throws like Sha256Hex.
std::array<std::uint8_t, 32> Sha256Bytes(std::string_view bytes);

// SHA-256 of a file's contents, read in 1 MiB pieces (never all in memory). Throws
// std::runtime_error "SHA-256 of PATH: REASON" when it cannot be opened or read.
std::string Sha256HexOfFile(const std::filesystem::path& path);

// True when `text` is 64 lowercase hex digits (the form every digest here is written in).
bool IsSha256Hex(std::string_view text);

// A SHA-256 fed as the bytes arrive (a download, a streamed copy), so they need not be read
// back to be hashed. Not thread-safe; one owner at a time.
class Sha256 {
 public:
  // Throws std::runtime_error when OpenSSL cannot start a digest.
  Sha256();
  ~Sha256();
  Sha256(const Sha256&) = delete;
  Sha256& operator=(const Sha256&) = delete;

  // Adds bytes to the digest. Throws std::runtime_error when OpenSSL fails.
  void Update(std::string_view bytes);
  void Update(const void* data, std::size_t size);
  // The digest of everything fed since construction or the last Reset, as 64 lowercase hex
  // digits. Call Reset before feeding again. Throws std::runtime_error when OpenSSL fails.
  std::string FinalHex();
  // Starts over, as if just constructed.
  void Reset();

 private:
  struct Ctx;
  std::unique_ptr<Ctx> ctx_;
};

}  // namespace erz
