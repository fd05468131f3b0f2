// Turning one episode chunk (the edge spool's framed records) into the store's rows.
//
// The record payloads follow the contract in edge/chunk.h:
//   kChunkHeader  {"episode_id", "seq", "meta"?}        -> DecodedChunk::episode_id, seq, meta
//   kEpisodeEnd   the episode's summary                 -> DecodedChunk::last, end_summary
//   kControl      {"sent_unix_s", "applied_unix_s", "linear", "angular", ...}
//                 -> one ControlSample at the record time; rpm from the chunk's /data rpms
//                    nearest in time (within kRpmMatchWindowS), NaN when there is none
//   kTelemetry    the GET /data answer, verbatim
//                 -> one GpsSample at the record time (raw: no-fix 1000/1000 and missing
//                    coordinates (NaN) are kept, the pipeline filters), one "compass" ImuSample
//                    (x = "orientation", degrees clockwise from north), and one ImuSample per
//                    inner record of "accels", "gyros", "mags" at its own inner time
//   kFrame        JPEG bytes                            -> one front-camera frame
// Records of other types are counted and skipped (newer agents may add some).
//
// The SDK answers /data with the last few IMU records of each kind, so consecutive answers
// overlap. Inner records are kept only when newer than the last one of their kind already taken
// in this chunk; the overlap with the neighbouring chunks is removed by TrimImuOverlap, which
// needs the neighbours' ImuExtents.
#pragma once

#include <array>
#include <cstdint>
#include <limits>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "storage/records.h"

namespace erz::ingest {

// A chunk whose bytes or records break the spool format or the record contract. what() starts
// with "corrupt: " and names the record, e.g. "corrupt: record 3 (control) is not JSON: ...".
class CorruptChunkError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

inline constexpr double kRpmMatchWindowS = 1.0;

// The IMU kinds that come as overlapping inner arrays in /data, in this order.
inline constexpr std::array<const char*, 3> kInnerImuKinds = {"accel", "gyro", "mag"};

// The range of inner times a chunk's /data answers carry, per kind of kInnerImuKinds, before any
// trimming. Empty (min > max) when the chunk has no record of that kind.
struct ImuExtents {
  std::array<double, 3> min_t{std::numeric_limits<double>::infinity(),
                              std::numeric_limits<double>::infinity(),
                              std::numeric_limits<double>::infinity()};
  std::array<double, 3> max_t{-std::numeric_limits<double>::infinity(),
                              -std::numeric_limits<double>::infinity(),
                              -std::numeric_limits<double>::infinity()};
};

struct DecodedFrame {
  double t_unix_s = 0;
  std::string_view jpeg;  // inside the payload DecodeChunk read (not copied)
  std::int32_t width = 0;  // from the JPEG's SOF marker; 0 when it has none
  std::int32_t height = 0;
};

struct DecodedChunk {
  std::string episode_id;
  std::uint32_t seq = 0;
  double header_t_unix_s = 0;
  nlohmann::json meta;         // the header's "meta" (chunk 0), null when absent
  bool last = false;           // has a kEpisodeEnd record
  nlohmann::json end_summary;  // that record's JSON, null when !last
  std::vector<storage::ControlSample> control;
  std::vector<storage::GpsSample> gps;  // one per telemetry record
  std::vector<storage::ImuSample> imu;
  std::vector<DecodedFrame> frames;
  std::int64_t n_telemetry = 0;
  std::int64_t n_skipped = 0;  // records of unknown types
  // Smallest and largest record time of the sample records (NaN when there are none).
  double first_t_unix_s = std::numeric_limits<double>::quiet_NaN();
  double last_t_unix_s = std::numeric_limits<double>::quiet_NaN();
  ImuExtents imu_extents;
};

// Parses `payload` (edge::ParseChunk, edge/chunk.h) and decodes every record. Throws CorruptChunkError when the
// framing is torn, the header is missing or malformed, a JSON record does not parse, or a
// kEpisodeEnd is not the last record.
// The frames' JPEGs are views into `payload`, which must outlive the result.
DecodedChunk DecodeChunk(std::string_view payload);

// The inner times of one chunk's IMU arrays (cheaper than DecodeChunk when only they matter).
// Throws CorruptChunkError as DecodeChunk.
ImuExtents ImuExtentsOf(std::string_view payload);

// Drops the chunk's inner IMU rows that a neighbour stored already: those not after the last
// inner time of the nearest stored chunk before it, and those not before the first one of the
// nearest stored chunk after it (per kind). Either neighbour may be null (none stored).
void TrimImuOverlap(DecodedChunk& chunk, const ImuExtents* previous, const ImuExtents* next);

// Width and height of a baseline or progressive JPEG, from its first SOF marker; nullopt-like
// {0, 0} when `jpeg` is not a JPEG or has none.
std::pair<std::int32_t, std::int32_t> JpegSize(std::string_view jpeg);

}  // namespace erz::ingest
