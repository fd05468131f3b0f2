// Fuzzes the edge agent's reading of the Earth Rovers SDK's GET /data answer (edge/sdk_data.h):
// the input is the answer's body, parsed as the agent parses it (any JSON value; text that is not
// JSON is refused by the parser before ReadSdkData). Invariants: ReadSdkData never throws; a fix
// is none or GPS, and a GPS fix has a valid finite position (none has 0, 0); the heading is NaN
// or finite within [-pi, pi]; the battery is finite within [0, 100]; the speed is finite: what
// the agent publishes in RobotState and hands the mission.
#include <cmath>
#include <numbers>
#include <nlohmann/json.hpp>

#include "common/geodesy.h"
#include "edge/sdk_data.h"
#include "fuzz_check.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const nlohmann::json body = nlohmann::json::parse(data, data + size, nullptr, false);
  if (body.is_discarded()) return 0;
  const erz::edge::SdkReading r = erz::edge::ReadSdkData(body);
  FUZZ_CHECK(r.fix == erz_fleet_FIX_NONE || r.fix == erz_fleet_FIX_GPS);
  if (r.fix == erz_fleet_FIX_GPS) {
    FUZZ_CHECK(erz::geo::IsValidLatLon(r.lat_deg, r.lon_deg));
  } else {
    FUZZ_CHECK(r.lat_deg == 0 && r.lon_deg == 0);
  }
  FUZZ_CHECK(std::isnan(r.heading_rad) ||
             (std::isfinite(r.heading_rad) && std::abs(r.heading_rad) <= std::numbers::pi + 1e-12));
  FUZZ_CHECK(std::isfinite(r.battery_pct) && r.battery_pct >= 0 && r.battery_pct <= 100);
  FUZZ_CHECK(std::isfinite(r.speed_mps));
  return 0;
}
