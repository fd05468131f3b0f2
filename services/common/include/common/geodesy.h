// WGS84 geodesy: geodetic <-> local East-North-Up tangent frame, and compass conversions.
//
// Implemented on GeographicLib (exact ECEF-based conversion, not a flat-earth approximation), so
// errors are at the micrometre level anywhere within tens of kilometres of the origin.
#pragma once

#include <memory>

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

// SDK compass degrees (clockwise from north, 0-360) -> ENU heading (counter-clockwise from east,
// radians, wrapped to (-pi, pi]).
double CompassDegToEnuRad(double compass_deg);
// ENU heading radians -> SDK compass degrees in [0, 360).
double EnuRadToCompassDeg(double heading_rad);

}  // namespace erz::geo
