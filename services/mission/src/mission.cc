// Mission building blocks without I/O (mission/mission.h): waypoint and geofence parsing, the
// waypoint-to-command controller, the frame history and the geofence test. The state machine
// that uses them is in mission_runner.cc.
#include "mission/mission.h"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <iterator>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "common/se2.h"
#include "mission_internal.h"

namespace erz::mission {
namespace {

std::string_view Trim(std::string_view s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.front()))) s.remove_prefix(1);
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.remove_suffix(1);
  return s;
}

// Splits on `sep`; a single trailing separator (and whitespace) is allowed.
std::vector<std::string_view> Split(std::string_view s, char sep) {
  std::vector<std::string_view> parts;
  std::size_t start = 0;
  while (true) {
    const std::size_t end = s.find(sep, start);
    parts.push_back(Trim(s.substr(start, end == std::string_view::npos ? s.npos : end - start)));
    if (end == std::string_view::npos) break;
    start = end + 1;
  }
  if (parts.size() > 1 && parts.back().empty()) parts.pop_back();
  return parts;
}

// A finite number filling all of `s`, else nullopt.
std::optional<double> ParseNumber(std::string_view s) {
  const std::string text(Trim(s));
  if (text.empty()) return std::nullopt;
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(text.c_str(), &end);
  if (end != text.c_str() + text.size() || errno == ERANGE || !std::isfinite(v)) {
    return std::nullopt;
  }
  return v;
}

// The numbers of "lat,lon[,...]" (at most max_fields) of entry `index` (1-based) of `what`.
std::vector<double> ParseFields(std::string_view entry, std::size_t index, const char* what,
                                std::size_t max_fields) {
  const auto name = [&] {
    return std::string(what) + " " + std::to_string(index) + " '" + std::string(entry) + "'";
  };
  if (entry.empty()) throw std::invalid_argument(name() + ": empty");
  const std::vector<std::string_view> fields = Split(entry, ',');
  if (fields.size() < 2 || fields.size() > max_fields) {
    throw std::invalid_argument(name() + ": expected lat,lon" +
                                (max_fields > 2 ? std::string("[,heading_deg]") : "") + ", got " +
                                std::to_string(fields.size()) + " field(s)");
  }
  std::vector<double> values;
  for (std::size_t i = 0; i < fields.size(); ++i) {
    const auto v = ParseNumber(fields[i]);
    if (!v) {
      throw std::invalid_argument(name() + ": field " + std::to_string(i + 1) + " '" +
                                  std::string(fields[i]) + "' is not a finite number");
    }
    values.push_back(*v);
  }
  if (!geo::IsValidLatLon(values[0], values[1])) {
    throw std::invalid_argument(name() + ": not a valid latitude/longitude");
  }
  return values;
}

}  // namespace

namespace internal {

void CheckControllerOptions(const ControllerOptions& o) {
  const auto fail = [](const std::string& what) {
    throw std::invalid_argument("ControllerOptions: " + what);
  };
  if (o.waypoint_index < 0 || o.waypoint_index > 7) fail("waypoint_index must be in [0, 7]");
  if (!(o.step_dt_s > 0) || !std::isfinite(o.step_dt_s)) fail("step_dt_s must be > 0");
  if (!(o.max_linear >= 0) || !std::isfinite(o.max_linear)) fail("max_linear must be >= 0");
  if (!(o.max_angular >= 0) || !std::isfinite(o.max_angular)) fail("max_angular must be >= 0");
  if (!(o.max_command > 0) || !std::isfinite(o.max_command)) fail("max_command must be > 0");
  if (!(o.deadband_v >= 0) || !(o.deadband_w_lo >= 0) || !(o.deadband_w_hi >= o.deadband_w_lo) ||
      !std::isfinite(o.deadband_v) || !std::isfinite(o.deadband_w_hi)) {
    fail("deadband needs 0 <= deadband_w_lo <= deadband_w_hi and deadband_v >= 0");
  }
}

DriveCommand ShapeCommand(double v, double w, const ControllerOptions& o) {
  v = std::clamp(v, 0.0, o.max_linear);
  w = std::clamp(w, -o.max_angular, o.max_angular);
  // One factor for both keeps the curvature w / v of the clipped command.
  const double largest = std::max(std::abs(v), std::abs(w));
  if (largest > o.max_command) {
    const double scale = o.max_command / largest;
    v *= scale;
    w *= scale;
  }
  if (v < o.deadband_v && std::abs(w) > o.deadband_w_lo && std::abs(w) < o.deadband_w_hi) {
    w = std::copysign(o.deadband_w_hi, w);
  }
  return {v, w};
}

}  // namespace internal

std::vector<MissionWaypoint> ParseWaypoints(const std::string& text) {
  if (Trim(text).empty()) throw std::invalid_argument("waypoints: empty list");
  std::vector<MissionWaypoint> out;
  const std::vector<std::string_view> entries = Split(text, ';');
  for (std::size_t i = 0; i < entries.size(); ++i) {
    const std::vector<double> v = ParseFields(entries[i], i + 1, "waypoint", 3);
    // Compass degrees in [0, 360], as fleetd's POST /missions takes them: 1e308 degrees would
    // otherwise become a NaN heading in ENU radians.
    if (v.size() == 3 && !(v[2] >= 0 && v[2] <= 360)) {
      throw std::invalid_argument("waypoint " + std::to_string(i + 1) + " '" +
                                  std::string(Trim(entries[i])) + "': heading " +
                                  std::to_string(v[2]) + " is not within [0, 360] degrees");
    }
    MissionWaypoint wp;
    wp.lat_deg = v[0];
    wp.lon_deg = v[1];
    if (v.size() == 3) wp.heading_rad = geo::CompassDegToEnuRad(v[2]);
    out.push_back(wp);
  }
  return out;
}

DriveCommand WaypointToCommand(double x_m, double y_m, const ControllerOptions& options) {
  internal::CheckControllerOptions(options);
  if (!std::isfinite(x_m) || !std::isfinite(y_m)) {
    throw std::invalid_argument("WaypointToCommand: non-finite waypoint (" + std::to_string(x_m) +
                                ", " + std::to_string(y_m) + ")");
  }
  const double t_s = (options.waypoint_index + 1) * options.step_dt_s;
  if (x_m == 0 && y_m == 0) return {};
  const double phi = std::atan2(y_m, x_m);  // bearing; the arc turns by 2 phi
  if (x_m <= 0) {
    // Behind (or beside): no forward arc reaches it sensibly; turn in place toward it.
    return internal::ShapeCommand(0, phi / t_s, options);
  }
  // Arc through the origin tangent to x and through (x, y): chord d, turn 2 phi, length
  // d * phi / sin(phi) (-> d as phi -> 0).
  const double d = std::hypot(x_m, y_m);
  const double arc = std::abs(phi) < 1e-9 ? d : d * phi / std::sin(phi);
  return internal::ShapeCommand(arc / t_s, 2 * phi / t_s, options);
}

void FrameHistory::Add(double t_s, const nav::Frame96Pixels& frame) {
  if (!std::isfinite(t_s)) throw std::invalid_argument("FrameHistory::Add: non-finite time");
  if (!frames_.empty() && t_s < frames_.back().first) return;  // out of order: ignored
  frames_.emplace_back(t_s, std::make_shared<const nav::Frame96Pixels>(frame));
  while (!frames_.empty() && frames_.front().first < t_s - keep_s_) frames_.pop_front();
}

std::optional<std::array<const nav::Frame96Pixels*, 6>> FrameHistory::Context(
    double spacing_s, double tolerance_s) const {
  if (frames_.empty()) return std::nullopt;
  const double newest = frames_.back().first;
  std::array<const nav::Frame96Pixels*, 6> out{};
  for (int k = 0; k < 6; ++k) {
    const double target = newest - (5 - k) * spacing_s;
    // First frame at or after the target, then the nearer of it and its predecessor.
    auto it = std::lower_bound(frames_.begin(), frames_.end(), target,
                               [](const auto& f, double t) { return f.first < t; });
    if (it == frames_.end()) --it;
    if (it != frames_.begin()) {
      const auto prev = std::prev(it);
      if (std::abs(prev->first - target) <= std::abs(it->first - target)) it = prev;
    }
    if (std::abs(it->first - target) > tolerance_s) return std::nullopt;
    out[static_cast<std::size_t>(k)] = it->second.get();
  }
  return out;
}

std::optional<double> FrameHistory::newest_t_s() const {
  if (frames_.empty()) return std::nullopt;
  return frames_.back().first;
}

bool Geofence::Contains(const geo::LatLon& p) const {
  if (polygon.empty()) return true;
  if (!geo::IsValidLatLon(p.lat_deg, p.lon_deg)) return false;
  // Ray casting in a local ENU frame at the first vertex (flat over a geofence's extent).
  const geo::LocalFrame frame({polygon.front().lat_deg, polygon.front().lon_deg, 0});
  const geo::Enu q = frame.ToEnu({p.lat_deg, p.lon_deg, 0});
  bool inside = false;
  geo::Enu a = frame.ToEnu({polygon.back().lat_deg, polygon.back().lon_deg, 0});
  for (const geo::LatLon& v : polygon) {
    const geo::Enu b = frame.ToEnu({v.lat_deg, v.lon_deg, 0});
    if ((a.north_m > q.north_m) != (b.north_m > q.north_m)) {
      const double east_at =
          a.east_m + (q.north_m - a.north_m) * (b.east_m - a.east_m) / (b.north_m - a.north_m);
      if (q.east_m < east_at) inside = !inside;
    }
    a = b;
  }
  return inside;
}

Geofence Geofence::Parse(const std::string& text) {
  if (Trim(text).empty()) throw std::invalid_argument("geofence: empty polygon");
  Geofence fence;
  const std::vector<std::string_view> entries = Split(text, ';');
  for (std::size_t i = 0; i < entries.size(); ++i) {
    const std::vector<double> v = ParseFields(entries[i], i + 1, "geofence vertex", 2);
    fence.polygon.push_back({v[0], v[1], 0});
  }
  if (fence.polygon.size() < 3) {
    throw std::invalid_argument("geofence: needs at least 3 vertices, got " +
                                std::to_string(fence.polygon.size()));
  }
  return fence;
}

const char* MissionPhaseName(MissionPhase phase) {
  switch (phase) {
    case MissionPhase::kQueued:
      return "queued";
    case MissionPhase::kUnderway:
      return "underway";
    case MissionPhase::kCompleted:
      return "completed";
    case MissionPhase::kFailed:
      return "failed";
    case MissionPhase::kCanceled:
      return "canceled";
  }
  return "unknown";
}

}  // namespace erz::mission
