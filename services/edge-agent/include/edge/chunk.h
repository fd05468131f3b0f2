// The episode chunk format: what the edge agent's spool writes and ingest parses (the contract
// between them), with no I/O. A chunk is a sequence of framed records: u32 length, u32 CRC-32
// (zlib's) of the body, then the body (u8 record type, f64 time in unix seconds, payload bytes),
// little-endian. Every chunk starts with a kChunkHeader record whose payload is JSON
// {"episode_id", "seq", "meta"} so that a chunk is self-describing.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace erz::edge {

// Record payloads (the contract between the edge agent and ingest):
//   kChunkHeader  JSON {"episode_id", "seq", "meta"?}; meta (chunk 0 only) holds at least
//                 {"robot_id", "session_id", "started_unix_s", "source": "teleop"}
//   kEpisodeEnd   JSON summary, {"interrupted": true, "reason": ...} after a crash
//   kControl      JSON {"session_id", "seq", "sent_unix_s", "applied_unix_s", "linear",
//                 "angular", "lamp"}: a teleop command as relayed to POST /control (record time =
//                 applied_unix_s, when the agent's POST returned)
//   kTelemetry    the GET /data answer, verbatim JSON (record time = its "timestamp")
//   kFrame        JPEG bytes of the front camera (record time = the frame's "timestamp")
enum class RecordType : uint8_t {
  kChunkHeader = 1,
  kEpisodeEnd = 2,
  kControl = 10,
  kTelemetry = 11,
  kFrame = 12,
};

struct Record {
  RecordType type = RecordType::kControl;
  double t_unix_s = 0;
  std::string payload;
};

// A record read in place: payload views the bytes it was decoded from, which must outlive it
// (ingest reads a 1 MiB chunk without copying its frames).
struct RecordView {
  RecordType type = RecordType::kControl;
  double t_unix_s = 0;
  std::string_view payload;
};

inline constexpr std::size_t kFrameHeaderBytes = 8;  // u32 length + u32 crc
inline constexpr std::size_t kBodyHeaderBytes = 9;   // u8 type + f64 time

// One framed record.
std::string EncodeRecord(RecordType type, double t_unix_s, std::string_view payload);
// Decodes records from the front of `bytes` into `records` (may be null); stops at the first
// torn or corrupt one and returns how many bytes were valid.
std::size_t DecodeRecords(std::string_view bytes, std::vector<Record>* records);
// A whole chunk's records. Throws std::runtime_error when it is torn or corrupt (naming how
// many records were whole) or does not start with a header record.
std::vector<Record> ParseChunk(std::string_view bytes);
// DecodeRecords and ParseChunk as views into `bytes` (no copies).
std::size_t DecodeRecordViews(std::string_view bytes, std::vector<RecordView>* records);
std::vector<RecordView> ParseChunkViews(std::string_view bytes);

}  // namespace erz::edge
