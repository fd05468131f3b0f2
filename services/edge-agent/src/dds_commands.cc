// Teleop and mission commands from DDS, checked and converted (edge/dds_commands.h).
#include "edge/dds_commands.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>

#include "common/dds.h"

namespace erz::edge {

std::optional<TeleopValue> TeleopFromSample(const erz_fleet_TeleopCommand& s, std::string* why) {
  TeleopValue v;
  v.session_id = std::string(dds::View(s.session_id));
  if (v.session_id.empty()) {
    if (why) *why = "empty session id";
    return std::nullopt;
  }
  if (v.session_id.size() > kMaxSessionIdChars) {
    if (why) {
      *why = "session id of " + std::to_string(v.session_id.size()) + " characters (at most " +
             std::to_string(kMaxSessionIdChars) + ")";
    }
    return std::nullopt;
  }
  v.seq = s.seq;
  v.sent_unix_s = s.sent_unix_s;
  v.linear = std::isfinite(s.linear) ? std::clamp(s.linear, -1.0, 1.0) : 0.0;
  v.angular = std::isfinite(s.angular) ? std::clamp(s.angular, -1.0, 1.0) : 0.0;
  v.lamp = s.lamp;
  return v;
}

std::vector<mission::MissionWaypoint> WaypointsFromDds(const dds_sequence_erz_fleet_Waypoint& seq) {
  std::vector<mission::MissionWaypoint> out;
  for (std::uint32_t i = 0; i < seq._length; ++i) {
    const erz_fleet_Waypoint& w = seq._buffer[i];
    mission::MissionWaypoint m;
    m.lat_deg = w.lat_deg;
    m.lon_deg = w.lon_deg;
    if (w.has_heading) {
      if (!std::isfinite(w.heading_rad)) {
        throw std::invalid_argument("waypoint " + std::to_string(out.size() + 1) +
                                    ": heading is not finite");
      }
      m.heading_rad = w.heading_rad;
    }
    if (!(w.radius_m >= 0) || !std::isfinite(w.radius_m)) {
      throw std::invalid_argument("waypoint " + std::to_string(out.size() + 1) +
                                  ": radius_m must be >= 0");
    }
    m.radius_m = w.radius_m;
    out.push_back(m);
  }
  return out;
}

}  // namespace erz::edge
