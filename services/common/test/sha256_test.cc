// SHA-256 hex digests of bytes, files and streams (common/sha256.h).
#include "common/sha256.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace erz {
namespace {

namespace fs = std::filesystem;

constexpr char kEmpty[] = "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855";
constexpr char kAbc[] = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";

TEST(Sha256, HexOfKnownVectors) {
  EXPECT_EQ(Sha256Hex(std::string_view("")), kEmpty);
  EXPECT_EQ(Sha256Hex(std::string_view("abc")), kAbc);
  const std::vector<std::uint8_t> abc = {'a', 'b', 'c'};
  EXPECT_EQ(Sha256Hex(std::span<const std::uint8_t>(abc)), kAbc);
  const auto raw = Sha256Bytes("abc");
  EXPECT_EQ(raw[0], 0xba);
  EXPECT_EQ(raw[31], 0xad);
}

TEST(Sha256, StreamEqualsOneShotAndResets) {
  Sha256 h;
  h.Update("a");
  h.Update(std::string_view("bc"));
  EXPECT_EQ(h.FinalHex(), kAbc);
  h.Reset();
  EXPECT_EQ(h.FinalHex(), kEmpty);
}

TEST(Sha256, OfFileReadsInPiecesAndNamesTheMissingPath) {
  const fs::path dir =
      fs::temp_directory_path() / ("erz_sha256_test_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  std::string big(3 * (1 << 20) + 17, '\0');
  for (std::size_t i = 0; i < big.size(); ++i) big[i] = static_cast<char>(i * 131 + 7);
  std::ofstream(dir / "big", std::ios::binary) << big;
  EXPECT_EQ(Sha256HexOfFile(dir / "big"), Sha256Hex(big));
  try {
    Sha256HexOfFile(dir / "missing");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find((dir / "missing").string()), std::string::npos);
  }
  fs::remove_all(dir);
}

TEST(Sha256, IsSha256HexWantsLowercase64) {
  EXPECT_TRUE(IsSha256Hex(kAbc));
  EXPECT_FALSE(IsSha256Hex(std::string(64, 'A')));
  EXPECT_FALSE(IsSha256Hex(std::string(63, 'a')));
  EXPECT_FALSE(IsSha256Hex(""));
}

}  // namespace
}  // namespace erz
