// The episode chunk format (edge/chunk.h).
#include "edge/chunk.h"

#include <zlib.h>

#include <cstring>
#include <stdexcept>
#include <utility>

namespace erz::edge {
namespace {

void PutU32(std::string& out, uint32_t v) {
  for (int i = 0; i < 4; ++i) out.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}

uint32_t GetU32(std::string_view s, std::size_t at) {
  uint32_t v = 0;
  for (int i = 0; i < 4; ++i) v |= static_cast<uint32_t>(static_cast<uint8_t>(s[at + i])) << (8 * i);
  return v;
}

}  // namespace

std::string EncodeRecord(RecordType type, double t_unix_s, std::string_view payload) {
  std::string body;
  body.reserve(kBodyHeaderBytes + payload.size());
  body.push_back(static_cast<char>(type));
  char t[8];
  std::memcpy(t, &t_unix_s, 8);  // little-endian hosts only (x86-64, arm64)
  body.append(t, 8);
  body.append(payload);
  std::string out;
  out.reserve(kFrameHeaderBytes + body.size());
  PutU32(out, static_cast<uint32_t>(body.size()));
  PutU32(out, static_cast<uint32_t>(
                  crc32(0, reinterpret_cast<const Bytef*>(body.data()), static_cast<uInt>(body.size()))));
  out += body;
  return out;
}

std::size_t DecodeRecordViews(std::string_view bytes, std::vector<RecordView>* records) {
  std::size_t at = 0;
  while (bytes.size() - at >= kFrameHeaderBytes) {
    const uint32_t len = GetU32(bytes, at);
    const uint32_t crc = GetU32(bytes, at + 4);
    if (len < kBodyHeaderBytes || bytes.size() - at - kFrameHeaderBytes < len) break;
    const std::string_view body = bytes.substr(at + kFrameHeaderBytes, len);
    if (crc32(0, reinterpret_cast<const Bytef*>(body.data()), static_cast<uInt>(body.size())) != crc) break;
    if (records != nullptr) {
      RecordView r;
      r.type = static_cast<RecordType>(static_cast<uint8_t>(body[0]));
      std::memcpy(&r.t_unix_s, body.data() + 1, 8);
      r.payload = body.substr(kBodyHeaderBytes);
      records->push_back(r);
    }
    at += kFrameHeaderBytes + len;
  }
  return at;
}

std::vector<RecordView> ParseChunkViews(std::string_view bytes) {
  std::vector<RecordView> records;
  if (DecodeRecordViews(bytes, &records) != bytes.size()) {
    throw std::runtime_error("chunk is torn or corrupt after " + std::to_string(records.size()) + " records");
  }
  if (records.empty() || records.front().type != RecordType::kChunkHeader) {
    throw std::runtime_error("chunk does not start with a header record");
  }
  return records;
}

namespace {

std::vector<Record> Copies(const std::vector<RecordView>& views) {
  std::vector<Record> records;
  records.reserve(views.size());
  for (const RecordView& v : views) records.push_back({v.type, v.t_unix_s, std::string(v.payload)});
  return records;
}

}  // namespace

std::size_t DecodeRecords(std::string_view bytes, std::vector<Record>* records) {
  if (records == nullptr) return DecodeRecordViews(bytes, nullptr);
  std::vector<RecordView> views;
  const std::size_t valid = DecodeRecordViews(bytes, &views);
  for (Record& r : Copies(views)) records->push_back(std::move(r));
  return valid;
}

std::vector<Record> ParseChunk(std::string_view bytes) { return Copies(ParseChunkViews(bytes)); }

}  // namespace erz::edge
