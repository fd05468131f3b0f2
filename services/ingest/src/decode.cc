// Decoding a spool chunk's records into store rows (see ingest/decode.h).
#include "ingest/decode.h"

#include <algorithm>
#include <cmath>
#include <exception>
#include <simdjson.h>
#include <string>
#include <string_view>

#include "edge/chunk.h"

namespace erz::ingest {
namespace {

using edge::RecordType;
using nlohmann::json;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string TypeName(RecordType t) {
  switch (t) {
    case RecordType::kChunkHeader:
      return "header";
    case RecordType::kEpisodeEnd:
      return "episode end";
    case RecordType::kControl:
      return "control";
    case RecordType::kTelemetry:
      return "telemetry";
    case RecordType::kFrame:
      return "frame";
  }
  return "type " + std::to_string(static_cast<int>(t));
}

json ParseJson(const edge::RecordView& r, std::size_t index) {
  try {
    json j = json::parse(r.payload);
    if (!j.is_object()) throw CorruptChunkError("not an object");
    return j;
  } catch (const std::exception& e) {
    throw CorruptChunkError("corrupt: record " + std::to_string(index) + " (" + TypeName(r.type) +
                            ") is not a JSON object: " + e.what());
  }
}

// The control and telemetry records (ten or more per second of a ride, most of a chunk's
// decoding time) are read with simdjson's DOM parser, several times faster than building
// nlohmann::json trees; the header and the episode end (once per chunk, kept as JSON) stay
// nlohmann::json. A record simdjson refuses but nlohmann::json accepts (an integer beyond 64
// bits, which nlohmann reads as a double) is normalized through nlohmann::json and read again,
// so the records accepted are the same as before simdjson.
namespace sj = simdjson::dom;

// This thread's parser (Ingestor::HandleBatch decodes chunks on several threads). An object it
// returns lives until its next parse.
sj::parser& ThreadParser() {
  thread_local sj::parser parser;
  return parser;
}

// Record `index` as a JSON object, valid until the thread's next ParseObject.
sj::object ParseObject(const edge::RecordView& r, std::size_t index) {
  thread_local std::string normalized;
  sj::element doc;
  simdjson::error_code error = ThreadParser().parse(r.payload).get(doc);
  if (error) {
    json j = ParseJson(r, index);  // throws what the record is not
    normalized = j.dump();
    error = ThreadParser().parse(normalized).get(doc);
  }
  sj::object obj;
  if (!error) error = doc.get(obj);
  if (error) {
    throw CorruptChunkError("corrupt: record " + std::to_string(index) + " (" + TypeName(r.type) +
                            ") is not a JSON object: " + simdjson::error_message(error));
  }
  return obj;
}

// A number, or a number written as a string (old SDK versions); NaN otherwise.
double Number(sj::element v) {
  if (v.is_number()) {
    double d = kNaN;
    return v.get_double().get(d) ? kNaN : d;
  }
  std::string_view text;
  if (v.get_string().get(text)) return kNaN;
  try {
    std::size_t used = 0;
    const std::string s(text);
    const double d = std::stod(s, &used);
    return used == s.size() ? d : kNaN;
  } catch (const std::exception&) {
    return kNaN;
  }
}

double Field(sj::object obj, std::string_view key) {
  sj::element v;
  return obj.at_key(key).get(v) ? kNaN : Number(v);
}

// Calls fn(values, t) for each inner record [v..., t] of obj[key] with a finite t.
template <typename Fn>
void ForInner(sj::object obj, std::string_view key, std::size_t n_values, Fn&& fn) {
  sj::array records;
  if (obj.at_key(key).get_array().get(records)) return;
  for (sj::element rec : records) {
    sj::array items;
    if (rec.get_array().get(items)) continue;
    std::array<sj::element, 5> first;  // n_values <= 4, then the time
    std::size_t n = 0;
    for (sj::element item : items) {
      if (n == n_values + 1) break;
      first[n++] = item;
    }
    if (n < n_values + 1) continue;
    const double t = Number(first[n_values]);
    if (!std::isfinite(t)) continue;
    std::array<double, 4> v{kNaN, kNaN, kNaN, kNaN};
    for (std::size_t i = 0; i < n_values && i < 4; ++i) v[i] = Number(first[i]);
    fn(v, t);
  }
}

void Widen(ImuExtents& e, std::size_t kind, double t) {
  e.min_t[kind] = std::min(e.min_t[kind], t);
  e.max_t[kind] = std::max(e.max_t[kind], t);
}

// Header checks shared by DecodeChunk and ImuExtentsOf.
std::vector<edge::RecordView> Parse(std::string_view payload) {
  try {
    return edge::ParseChunkViews(payload);
  } catch (const std::runtime_error& e) {
    throw CorruptChunkError(std::string("corrupt: ") + e.what());
  }
}

}  // namespace

DecodedChunk DecodeChunk(std::string_view payload) {
  const std::vector<edge::RecordView> records = Parse(payload);
  DecodedChunk out;
  {
    const json header = ParseJson(records.front(), 0);
    const auto id = header.find("episode_id");
    const auto seq = header.find("seq");
    if (id == header.end() || !id->is_string() || seq == header.end() ||
        !seq->is_number_unsigned()) {
      throw CorruptChunkError("corrupt: header record lacks a string episode_id or a seq >= 0");
    }
    out.episode_id = id->get<std::string>();
    out.seq = seq->get<std::uint32_t>();
    out.header_t_unix_s = records.front().t_unix_s;
    if (const auto meta = header.find("meta"); meta != header.end() && !meta->is_null()) {
      out.meta = *meta;
    }
  }

  struct Rpm {
    double t;
    std::array<double, 4> v;
  };
  std::vector<Rpm> rpms;
  std::array<double, 3> newest{-INFINITY, -INFINITY, -INFINITY};  // per inner IMU kind
  for (std::size_t i = 1; i < records.size(); ++i) {
    const edge::RecordView& r = records[i];
    if (out.last) {
      throw CorruptChunkError("corrupt: record " + std::to_string(i) + " follows the episode end");
    }
    const bool sample = r.type == RecordType::kControl || r.type == RecordType::kTelemetry ||
                        r.type == RecordType::kFrame;
    if (sample && std::isfinite(r.t_unix_s)) {
      out.first_t_unix_s =
          std::isnan(out.first_t_unix_s) ? r.t_unix_s : std::min(out.first_t_unix_s, r.t_unix_s);
      out.last_t_unix_s =
          std::isnan(out.last_t_unix_s) ? r.t_unix_s : std::max(out.last_t_unix_s, r.t_unix_s);
    }
    if (sample && !std::isfinite(r.t_unix_s)) {
      throw CorruptChunkError("corrupt: record " + std::to_string(i) + " (" + TypeName(r.type) +
                              ") has a non-finite time");
    }
    switch (r.type) {
      case RecordType::kChunkHeader:
        throw CorruptChunkError("corrupt: record " + std::to_string(i) + " is a second header");
      case RecordType::kEpisodeEnd: {
        out.last = true;
        out.end_summary = r.payload.empty() ? json::object() : ParseJson(r, i);
        break;
      }
      case RecordType::kControl: {
        const sj::object j = ParseObject(r, i);
        storage::ControlSample c;
        c.t_unix_s = r.t_unix_s;
        c.linear = Field(j, "linear");
        c.angular = Field(j, "angular");
        c.sent_unix_s = Field(j, "sent_unix_s");
        c.applied_unix_s = Field(j, "applied_unix_s");
        c.rpm = {kNaN, kNaN, kNaN, kNaN};
        out.control.push_back(c);
        break;
      }
      case RecordType::kTelemetry: {
        const sj::object j = ParseObject(r, i);
        ++out.n_telemetry;
        out.gps.push_back({.t_unix_s = r.t_unix_s,
                           .lat_deg = Field(j, "latitude"),
                           .lon_deg = Field(j, "longitude"),
                           .signal = Field(j, "gps_signal")});
        if (const double heading = Field(j, "orientation"); std::isfinite(heading)) {
          out.imu.push_back(
              {.t_unix_s = r.t_unix_s, .kind = "compass", .x = heading, .y = kNaN, .z = kNaN});
        }
        const char* keys[3] = {"accels", "gyros", "mags"};
        for (std::size_t k = 0; k < 3; ++k) {
          ForInner(j, keys[k], 3, [&](const std::array<double, 4>& v, double t) {
            Widen(out.imu_extents, k, t);
            if (t <= newest[k]) return;  // repeated from an earlier /data answer
            newest[k] = t;
            out.imu.push_back(
                {.t_unix_s = t, .kind = kInnerImuKinds[k], .x = v[0], .y = v[1], .z = v[2]});
          });
        }
        ForInner(j, "rpms", 4, [&](const std::array<double, 4>& v, double t) {
          rpms.push_back({t, v});
        });
        break;
      }
      case RecordType::kFrame: {
        DecodedFrame f;
        f.t_unix_s = r.t_unix_s;
        std::tie(f.width, f.height) = JpegSize(r.payload);
        f.jpeg = r.payload;
        out.frames.push_back(f);
        break;
      }
      default:
        ++out.n_skipped;
    }
  }

  // Fill each command's wheel speeds from the /data rpm record nearest in time.
  std::sort(rpms.begin(), rpms.end(), [](const Rpm& a, const Rpm& b) { return a.t < b.t; });
  for (storage::ControlSample& c : out.control) {
    auto it = std::lower_bound(rpms.begin(), rpms.end(), c.t_unix_s,
                               [](const Rpm& a, double t) { return a.t < t; });
    const Rpm* best = nullptr;
    if (it != rpms.end()) best = &*it;
    if (it != rpms.begin() &&
        (best == nullptr || c.t_unix_s - std::prev(it)->t < best->t - c.t_unix_s)) {
      best = &*std::prev(it);
    }
    if (best != nullptr && std::abs(best->t - c.t_unix_s) <= kRpmMatchWindowS) c.rpm = best->v;
  }
  return out;
}

ImuExtents ImuExtentsOf(std::string_view payload) {
  ImuExtents e;
  const std::vector<edge::RecordView> records = Parse(payload);
  const char* keys[3] = {"accels", "gyros", "mags"};
  for (std::size_t i = 1; i < records.size(); ++i) {
    if (records[i].type != RecordType::kTelemetry) continue;
    const sj::object j = ParseObject(records[i], i);
    for (std::size_t k = 0; k < 3; ++k) {
      ForInner(j, keys[k], 3, [&](const std::array<double, 4>&, double t) { Widen(e, k, t); });
    }
  }
  return e;
}

void TrimImuOverlap(DecodedChunk& chunk, const ImuExtents* previous, const ImuExtents* next) {
  if (previous == nullptr && next == nullptr) return;
  std::erase_if(chunk.imu, [&](const storage::ImuSample& s) {
    for (std::size_t k = 0; k < kInnerImuKinds.size(); ++k) {
      if (s.kind != kInnerImuKinds[k]) continue;
      if (previous != nullptr && s.t_unix_s <= previous->max_t[k]) return true;
      if (next != nullptr && s.t_unix_s >= next->min_t[k]) return true;
    }
    return false;
  });
}

std::pair<std::int32_t, std::int32_t> JpegSize(std::string_view jpeg) {
  const auto byte = [&](std::size_t i) { return static_cast<unsigned char>(jpeg[i]); };
  if (jpeg.size() < 4 || byte(0) != 0xFF || byte(1) != 0xD8) return {0, 0};
  std::size_t at = 2;
  while (at + 4 <= jpeg.size()) {
    if (byte(at) != 0xFF) return {0, 0};
    const unsigned char marker = byte(at + 1);
    if (marker == 0xFF) {  // fill byte
      ++at;
      continue;
    }
    if (marker == 0xD8 || marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {
      at += 2;
      continue;
    }
    if (marker == 0xD9 || marker == 0xDA) return {0, 0};  // end, or scan data before any SOF
    const std::size_t len = (std::size_t{byte(at + 2)} << 8) | byte(at + 3);
    const bool sof =
        marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (sof) {
      if (at + 9 > jpeg.size() || len < 7) return {0, 0};
      const std::int32_t h = (byte(at + 5) << 8) | byte(at + 6);
      const std::int32_t w = (byte(at + 7) << 8) | byte(at + 8);
      return {w, h};
    }
    at += 2 + len;
  }
  return {0, 0};
}

}  // namespace erz::ingest
