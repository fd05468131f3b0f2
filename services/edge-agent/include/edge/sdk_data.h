// What the edge agent takes from the Earth Rovers SDK's GET /data answer, read before anything
// uses it (no I/O). The answer is outside input: the rover's SDK, or whatever answers on its
// port, may send any JSON, so a field may be missing, of another type, a string, huge or out of
// range.
#pragma once

#include <cmath>
#include <nlohmann/json.hpp>

#include "fleet.h"

namespace erz::edge {

// Fix quality from a /data answer: none for the no-fix sentinel, invalid coordinates or
// gps_signal <= 0; otherwise an autonomous GPS fix.
erz_fleet_FixQuality FixQualityFromSdk(double lat_deg, double lon_deg, double gps_signal);

// A /data answer as the agent uses it. Fields read as common/json_number.h's NumberOr does (a
// number, or a string holding one; anything else is missing).
struct SdkReading {
  erz_fleet_FixQuality fix = erz_fleet_FIX_NONE;  // FixQualityFromSdk of latitude, longitude,
                                                  // gps_signal (missing: the no-fix sentinel)
  double lat_deg = 0;  // when fix is not none: a valid position; else 0
  double lon_deg = 0;
  double heading_rad = NAN;  // ENU, from the compass degrees of "orientation"; NaN when missing
                             // or not finite
  double battery_pct = 0;    // "battery" clamped to [0, 100]; 0 when missing or NaN
  double speed_mps = 0;      // "speed"; 0 when missing or not finite
};

// Reads a /data answer; any JSON value (a non-object reads as all fields missing). Never throws.
SdkReading ReadSdkData(const nlohmann::json& data);

}  // namespace erz::edge
