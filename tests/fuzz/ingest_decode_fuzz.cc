// Fuzzes ingest's chunk decoding (ingest/decode.h): the records of an episode chunk as they
// arrive from an agent. The input is cut at each "|R|" into record payloads, each framed with
// edge::EncodeRecord (the CRC is not what a fuzzer should have to guess); the first byte of a
// piece picks its record type ('h' header, 'e' episode end, 'c' control, 't' telemetry, 'f'
// frame, anything else that byte as an unknown type). Record i has time 1.7e9 + i / 10 s. The
// raw input is also decoded as a chunk itself. Invariants: only CorruptChunkError is thrown;
// ImuExtentsOf agrees with DecodeChunk; JpegSize never reads out of the frame.
#include <string>
#include <vector>

#include "edge/chunk.h"
#include "fuzz_check.h"
#include "ingest/decode.h"

namespace {

using erz::edge::RecordType;

RecordType TypeOf(char c) {
  switch (c) {
    case 'h':
      return RecordType::kChunkHeader;
    case 'e':
      return RecordType::kEpisodeEnd;
    case 'c':
      return RecordType::kControl;
    case 't':
      return RecordType::kTelemetry;
    case 'f':
      return RecordType::kFrame;
    default:
      return static_cast<RecordType>(static_cast<uint8_t>(c));
  }
}

std::string Frame(std::string_view input) {
  std::string chunk;
  std::size_t i = 0;
  while (!input.empty()) {
    const std::size_t cut = input.find("|R|");
    const std::string_view piece = input.substr(0, cut);
    if (!piece.empty()) {
      chunk += erz::edge::EncodeRecord(TypeOf(piece[0]), 1.7e9 + 0.1 * static_cast<double>(i),
                                       piece.substr(1));
      ++i;
    }
    if (cut == std::string_view::npos) break;
    input.remove_prefix(cut + 3);
  }
  return chunk;
}

void Decode(const std::string& payload) {
  using namespace erz::ingest;
  try {
    DecodedChunk chunk = DecodeChunk(payload);
    const ImuExtents extents = ImuExtentsOf(payload);
    FUZZ_CHECK(extents.min_t == chunk.imu_extents.min_t);
    FUZZ_CHECK(extents.max_t == chunk.imu_extents.max_t);
    for (const DecodedFrame& f : chunk.frames) {
      const auto [w, h] = JpegSize(f.jpeg);
      FUZZ_CHECK(w == f.width && h == f.height);
      FUZZ_CHECK(w >= 0 && h >= 0);
    }
    const std::size_t imu_before = chunk.imu.size();
    TrimImuOverlap(chunk, &extents, &extents);
    FUZZ_CHECK(chunk.imu.size() <= imu_before);
  } catch (const CorruptChunkError&) {
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view input = erz::fuzz::AsText(data, size);
  Decode(Frame(input));
  Decode(std::string(input));
  return 0;
}
