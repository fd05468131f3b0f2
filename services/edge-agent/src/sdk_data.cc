// The edge agent's reading of the SDK's GET /data answer (edge/sdk_data.h).
#include "edge/sdk_data.h"

#include <algorithm>

#include "common/geodesy.h"
#include "common/json_number.h"

namespace erz::edge {

erz_fleet_FixQuality FixQualityFromSdk(double lat_deg, double lon_deg, double gps_signal) {
  if (!geo::IsValidLatLon(lat_deg, lon_deg)) return erz_fleet_FIX_NONE;  // includes 1000/1000
  if (!(gps_signal > 0)) return erz_fleet_FIX_NONE;
  return erz_fleet_FIX_GPS;
}

SdkReading ReadSdkData(const nlohmann::json& data) {
  SdkReading r;
  const double lat = NumberOr(data, "latitude", 1000);
  const double lon = NumberOr(data, "longitude", 1000);
  r.fix = FixQualityFromSdk(lat, lon, NumberOr(data, "gps_signal", 0));
  if (r.fix != erz_fleet_FIX_NONE) {
    r.lat_deg = lat;
    r.lon_deg = lon;
  }
  const double compass_deg = NumberOr(data, "orientation", NAN);
  r.heading_rad = std::isfinite(compass_deg) ? geo::CompassDegToEnuRad(compass_deg) : NAN;
  const double battery = NumberOr(data, "battery", 0);
  r.battery_pct = std::isnan(battery) ? 0.0 : std::clamp(battery, 0.0, 100.0);
  const double speed = NumberOr(data, "speed", 0);
  r.speed_mps = std::isfinite(speed) ? speed : 0.0;
  return r;
}

}  // namespace erz::edge
