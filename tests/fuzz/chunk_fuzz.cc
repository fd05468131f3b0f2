// Fuzzes the episode chunk format (edge/chunk.h): the framing the edge agent's spool writes and
// ingest receives over DDS. Invariants: DecodeRecords' valid prefix re-encodes to the same bytes;
// ParseChunk either returns those records (the whole input valid, a header first) or throws
// std::runtime_error.
#include <stdexcept>
#include <string>
#include <vector>

#include "edge/chunk.h"
#include "fuzz_check.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace erz::edge;
  const std::string_view bytes = erz::fuzz::AsText(data, size);
  std::vector<Record> records;
  const std::size_t valid = DecodeRecords(bytes, &records);
  FUZZ_CHECK(valid <= bytes.size());
  FUZZ_CHECK(DecodeRecords(bytes, nullptr) == valid);
  std::string again;
  for (const Record& r : records) again += EncodeRecord(r.type, r.t_unix_s, r.payload);
  FUZZ_CHECK(again == bytes.substr(0, valid));
  try {
    const std::vector<Record> parsed = ParseChunk(bytes);
    FUZZ_CHECK(valid == bytes.size());
    FUZZ_CHECK(parsed.size() == records.size());
    FUZZ_CHECK(parsed.front().type == RecordType::kChunkHeader);
  } catch (const std::runtime_error&) {
    FUZZ_CHECK(valid != bytes.size() || records.empty() ||
               records.front().type != RecordType::kChunkHeader);
  }
  return 0;
}
