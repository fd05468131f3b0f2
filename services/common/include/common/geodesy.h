// WGS84 geodesy: geodetic <-> local East-North-Up tangent frame, and compass conversions.
//
// Implemented on GeographicLib (exact ECEF-based conversion, not a flat-earth approximation), so
// errors are at the micrometre level anywhere within tens of kilometres of the origin.
#pragma once

#include <memory>
#include <vector>

namespace erz::geo {

struct LatLon {
  double lat_deg = 0.0;
  double lon_deg = 0.0;
  double alt_m = 0.0;  // height above the WGS84 ellipsoid
};

struct Enu {
  double east_m = 0.0;
  double north_m = 0.0;
  double up_m = 0.0;
};

// A local ENU frame anchored at a geodetic origin. Thread-safe for concurrent const use.
class LocalFrame {
 public:
  // Throws std::invalid_argument if the origin is not a valid latitude/longitude.
  explicit LocalFrame(LatLon origin);
  ~LocalFrame();
  LocalFrame(const LocalFrame&);
  LocalFrame& operator=(const LocalFrame&);

  Enu ToEnu(const LatLon& p) const;
  LatLon ToLatLon(const Enu& p) const;
  const LatLon& origin() const { return origin_; }

 private:
  struct Impl;
  LatLon origin_;
  std::unique_ptr<Impl> impl_;
};

// Geodesic (ellipsoidal, Karney) distance between two points on the WGS84 ellipsoid, metres.
double GeodesicDistanceM(const LatLon& a, const LatLon& b);

// True when lat is in [-90, 90] and lon in [-180, 180] and both are finite. The FrodoBots no-fix
// sentinel (1000, 1000) is not valid.
bool IsValidLatLon(double lat_deg, double lon_deg);

// A GPS fix and when it was taken (seconds on any one clock).
struct TimedFix {
  double t_s = 0;
  double lat_deg = 0;
  double lon_deg = 0;
};

// The length, in metres, of the path a consumer GPS stream traces, robust to its scatter (metres
// around a still rover) and its jumps (tens of metres for a few seconds): the fixes' running
// median (latitude and longitude apart) over +-10 s, taken every ~5 s from the first fix to the
// last (the window narrows to +-2 s at the ends, so the ends are not pulled inward), and the hops
// between those medians summed once they reach 2 m from the last counted one. Invalid fixes and
// a fix repeated unchanged are left out. On simulated erz-profile rides of 60-160 m it reads
// 0.90-1.12 of the true length, where counting hops of 5 m or more between raw fixes read up to
// 2.2x. Fixes need not be sorted. 0 with fewer than two fixes.
double GpsPathLengthM(std::vector<TimedFix> fixes);

// SDK compass degrees (clockwise from north, 0-360) -> ENU heading (counter-clockwise from east,
// radians, wrapped to (-pi, pi]).
double CompassDegToEnuRad(double compass_deg);
// ENU heading radians -> SDK compass degrees in [0, 360).
double EnuRadToCompassDeg(double heading_rad);

}  // namespace erz::geo
