// Fuzzes the operators' waypoint lists (mission/mission.h's ParseWaypoints: "lat,lon[,heading];
// ..."), as fleetctl mission start passes them. Invariants: a refusal is std::invalid_argument;
// an accepted list is non-empty with finite coordinates and headings, and printing it back
// (%.17g) parses to the same values.
#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <string>

#include "fuzz_check.h"
#include "mission/mission.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using erz::mission::MissionWaypoint;
  std::vector<MissionWaypoint> wps;
  try {
    wps = erz::mission::ParseWaypoints(std::string(erz::fuzz::AsText(data, size)));
  } catch (const std::invalid_argument&) {
    return 0;
  }
  FUZZ_CHECK(!wps.empty());
  std::string text;
  for (const MissionWaypoint& w : wps) {
    FUZZ_CHECK(std::isfinite(w.lat_deg) && std::isfinite(w.lon_deg));
    FUZZ_CHECK(!w.heading_rad || std::isfinite(*w.heading_rad));
    char buf[80];
    std::snprintf(buf, sizeof buf, "%s%.17g,%.17g", text.empty() ? "" : ";", w.lat_deg, w.lon_deg);
    text += buf;
  }
  const std::vector<MissionWaypoint> again = erz::mission::ParseWaypoints(text);
  FUZZ_CHECK(again.size() == wps.size());
  for (std::size_t i = 0; i < wps.size(); ++i) {
    FUZZ_CHECK(again[i].lat_deg == wps[i].lat_deg && again[i].lon_deg == wps[i].lon_deg);
  }
  return 0;
}
