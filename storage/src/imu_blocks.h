// IMU samples as the stores keep them since migration 8: one row per block of up to
// kImuRowsPerBlock samples (table imu_blocks), the samples packed in one BLOB / BYTEA, instead of
// one row per sample (imu_samples, kept for what was stored before). An accelerometer writes
// about 100 samples a second per robot: a row each was most of ingest's store time.
//
// Block format (little-endian): u8 version (1), u32 count, then per sample f64 t_unix_s, u8 kind
// (0 accel, 1 gyro, 2 mag, 3 compass), f64 x, y, z.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string_view>
#include <vector>

#include "storage/records.h"

namespace erz::storage::internal {

inline constexpr std::size_t kImuRowsPerBlock = 4096;

// The samples' block. Their kinds must be valid (the caller checked them: std::invalid_argument
// otherwise).
std::vector<std::uint8_t> PackImu(std::span<const ImuSample> samples);

// One row of imu_blocks: its first sample's time, its sample count and the packed samples.
struct ImuBlock {
  double first_t_unix_s = 0;
  std::int64_t n = 0;
  std::vector<std::uint8_t> data;
};

// `samples` cut into blocks of up to kImuRowsPerBlock, in order, each packed (PackImu).
std::vector<ImuBlock> PackImuBlocks(std::span<const ImuSample> samples);

// Appends a block's samples to `out`. Throws StorageError naming `what` when the bytes are not a
// well-formed block (a damaged database).
void UnpackImu(std::span<const std::uint8_t> block, std::string_view what,
               std::vector<ImuSample>& out);

}  // namespace erz::storage::internal
