// Fuzzes the edge agent's handling of the commands it takes from DDS (edge/dds_commands.h and the
// teleop relay, edge/teleop_relay.h): any participant on the domain may write a TeleopCommand or
// a MissionCommand, so every field is outside input. The input is a stream of events, each led
// by a byte:
//   0-2  a teleop sample: a session id (a byte: 199 an empty one, below one of four short ids,
//        above 100-155 'x's), a 4-byte seq, linear and angular as raw 8-byte doubles (NaN and
//        infinities included), then 0-2.55 s of time;
//   3    a 10 Hz tick after 0-12.75 s (a byte);
//   4    a mission's waypoints: a count (0-7), then per waypoint lat, lon, heading, radius (raw
//        doubles) and has_heading.
// Invariants: a teleop value has a session id of 1..kMaxSessionIdChars characters and finite
// linear and angular in [-1, 1]; the relay drives only with such values, only in its active
// session, only within deadman_s of the latest command, and accepts a session's commands in
// increasing seq only; WaypointsFromDds refuses with std::invalid_argument, and what it accepts
// has finite headings and finite, non-negative radii.
#include <cmath>
#include <cstring>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "edge/dds_commands.h"
#include "edge/teleop_relay.h"
#include "fuzz_check.h"

namespace {

class Bytes {
 public:
  Bytes(const uint8_t* data, size_t size) : p_(data), end_(data + size) {}
  bool empty() const { return p_ == end_; }
  uint8_t Byte() { return p_ == end_ ? 0 : *p_++; }
  template <typename T>
  T Raw() {
    unsigned char buf[sizeof(T)] = {};
    for (auto& b : buf) b = Byte();
    T v;
    std::memcpy(&v, buf, sizeof v);
    return v;
  }

 private:
  const uint8_t* p_;
  const uint8_t* end_;
};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace erz::edge;
  static const char* const kIds[] = {"s1", "s2", "s3", "s4"};
  Bytes in(data, size);
  TeleopRelay relay;
  double now_s = 100, last_taken_s = -1e9;
  std::map<std::string, uint32_t> last_seq;  // per session: the latest seq the relay took
  while (!in.empty()) {
    const uint8_t op = in.Byte() % 5;
    if (op <= 2) {
      erz_fleet_TeleopCommand s{};
      const uint8_t pick = in.Byte();
      std::string id = pick == 199  ? std::string()
                       : pick < 200 ? std::string(kIds[pick % 4])
                                    : std::string(pick - 200 + 100, 'x');
      std::vector<char> id_buf(id.begin(), id.end());
      id_buf.push_back('\0');
      s.session_id = id_buf.data();
      char robot[] = "rover-1";
      s.robot_id = robot;
      s.seq = in.Raw<uint32_t>();
      s.linear = in.Raw<double>();
      s.angular = in.Raw<double>();
      s.sent_unix_s = 1.75e9 + now_s;
      now_s += in.Byte() * 0.01;
      std::string why;
      const std::optional<TeleopValue> v = TeleopFromSample(s, &why);
      if (!v) {
        FUZZ_CHECK(!why.empty());
        FUZZ_CHECK(id.empty() || id.size() > kMaxSessionIdChars);
        continue;
      }
      FUZZ_CHECK(!v->session_id.empty() && v->session_id.size() <= kMaxSessionIdChars);
      FUZZ_CHECK(std::isfinite(v->linear) && std::fabs(v->linear) <= 1);
      FUZZ_CHECK(std::isfinite(v->angular) && std::fabs(v->angular) <= 1);
      const bool was_active = relay.active();
      const std::string active = relay.session_id();
      switch (relay.Offer(*v, now_s)) {
        case TeleopRelay::Verdict::kAccepted:
          FUZZ_CHECK(was_active && active == v->session_id);
          FUZZ_CHECK(!last_seq.count(v->session_id) || v->seq > last_seq[v->session_id]);
          last_seq[v->session_id] = v->seq;
          last_taken_s = now_s;
          break;
        case TeleopRelay::Verdict::kNewSession:
          FUZZ_CHECK(!was_active || active != v->session_id);
          last_seq[v->session_id] = v->seq;
          last_taken_s = now_s;
          break;
        case TeleopRelay::Verdict::kOutOfOrder:
        case TeleopRelay::Verdict::kClosedSession:
          break;
      }
    } else if (op == 3) {
      now_s += in.Byte() * 0.05;
      const TeleopRelay::Step step = relay.Tick(now_s);
      if (step.kind == TeleopRelay::Step::Kind::kDrive) {
        FUZZ_CHECK(relay.active() && step.command.session_id == relay.session_id());
        FUZZ_CHECK(now_s - last_taken_s <= relay.options().deadman_s + 1e-9);
        FUZZ_CHECK(std::isfinite(step.command.linear) && std::fabs(step.command.linear) <= 1);
        FUZZ_CHECK(std::isfinite(step.command.angular) && std::fabs(step.command.angular) <= 1);
      }
    } else {
      const int n = in.Byte() % 8;
      std::vector<erz_fleet_Waypoint> wps(static_cast<size_t>(n));
      for (auto& w : wps) {
        w.lat_deg = in.Raw<double>();
        w.lon_deg = in.Raw<double>();
        w.heading_rad = in.Raw<double>();
        w.radius_m = in.Raw<double>();
        w.has_heading = (in.Byte() & 1) != 0;
      }
      dds_sequence_erz_fleet_Waypoint seq{};
      seq._length = seq._maximum = static_cast<uint32_t>(wps.size());
      seq._buffer = wps.empty() ? nullptr : wps.data();
      seq._release = false;
      try {
        const auto out = WaypointsFromDds(seq);
        FUZZ_CHECK(out.size() == wps.size());
        for (const auto& m : out) {
          FUZZ_CHECK(!m.heading_rad || std::isfinite(*m.heading_rad));
          FUZZ_CHECK(std::isfinite(m.radius_m) && m.radius_m >= 0);
        }
      } catch (const std::invalid_argument&) {
      }
    }
  }
  return 0;
}
