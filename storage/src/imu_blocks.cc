// IMU sample blocks (see imu_blocks.h).
#include "imu_blocks.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cstring>
#include <stdexcept>
#include <string>
#include <utility>

#include "storage/errors.h"

namespace erz::storage::internal {
namespace {

static_assert(std::endian::native == std::endian::little, "the block format is little-endian");

constexpr std::uint8_t kVersion = 1;
constexpr std::size_t kHeaderBytes = 1 + 4;
constexpr std::size_t kSampleBytes = 8 + 1 + 8 * 3;
constexpr std::array<std::string_view, 4> kKinds = {"accel", "gyro", "mag", "compass"};

template <typename T>
void Put(std::uint8_t*& at, T v) {
  std::memcpy(at, &v, sizeof v);
  at += sizeof v;
}

template <typename T>
T Get(const std::uint8_t*& at) {
  T v;
  std::memcpy(&v, at, sizeof v);
  at += sizeof v;
  return v;
}

}  // namespace

std::vector<std::uint8_t> PackImu(std::span<const ImuSample> samples) {
  std::vector<std::uint8_t> out(kHeaderBytes + kSampleBytes * samples.size());
  std::uint8_t* at = out.data();
  Put(at, kVersion);
  Put(at, static_cast<std::uint32_t>(samples.size()));
  for (const ImuSample& s : samples) {
    std::uint8_t kind = 0;
    while (kind < kKinds.size() && kKinds[kind] != s.kind) ++kind;
    if (kind == kKinds.size()) throw std::invalid_argument("PackImu: kind '" + s.kind + "'");
    Put(at, s.t_unix_s);
    Put(at, kind);
    Put(at, s.x);
    Put(at, s.y);
    Put(at, s.z);
  }
  return out;
}

std::vector<ImuBlock> PackImuBlocks(std::span<const ImuSample> samples) {
  std::vector<ImuBlock> blocks;
  for (std::size_t first = 0; first < samples.size(); first += kImuRowsPerBlock) {
    const auto block = samples.subspan(first, std::min(kImuRowsPerBlock, samples.size() - first));
    blocks.push_back({.first_t_unix_s = block.front().t_unix_s,
                      .n = static_cast<std::int64_t>(block.size()),
                      .data = PackImu(block)});
  }
  return blocks;
}

void UnpackImu(std::span<const std::uint8_t> block, std::string_view what,
               std::vector<ImuSample>& out) {
  const auto damaged = [&](const std::string& why) {
    return StorageError(std::string(what) + ": a damaged IMU block: " + why);
  };
  if (block.size() < kHeaderBytes) throw damaged(std::to_string(block.size()) + " bytes");
  const std::uint8_t* at = block.data();
  const auto version = Get<std::uint8_t>(at);
  if (version != kVersion) throw damaged("version " + std::to_string(version));
  const auto count = Get<std::uint32_t>(at);
  if (block.size() != kHeaderBytes + kSampleBytes * std::size_t{count}) {
    throw damaged(std::to_string(block.size()) + " bytes for " + std::to_string(count) +
                  " samples");
  }
  out.reserve(out.size() + count);
  for (std::uint32_t i = 0; i < count; ++i) {
    ImuSample s;
    s.t_unix_s = Get<double>(at);
    const auto kind = Get<std::uint8_t>(at);
    if (kind >= kKinds.size()) throw damaged("kind " + std::to_string(kind));
    s.kind = std::string(kKinds[kind]);
    s.x = Get<double>(at);
    s.y = Get<double>(at);
    s.z = Get<double>(at);
    out.push_back(std::move(s));
  }
}

}  // namespace erz::storage::internal
