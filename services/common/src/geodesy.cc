// WGS84 geodesy of geodesy.h on GeographicLib.
#include "common/geodesy.h"

#include <GeographicLib/Geodesic.hpp>
#include <GeographicLib/LocalCartesian.hpp>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>
#include <string>

#include "common/se2.h"

namespace erz::geo {

// LocalCartesian's Forward/Reverse are const and keep no scratch state, which is what makes
// LocalFrame safe for concurrent const use.
struct LocalFrame::Impl {
  explicit Impl(const LatLon& o) : cartesian(o.lat_deg, o.lon_deg, o.alt_m) {}
  GeographicLib::LocalCartesian cartesian;  // WGS84 by default
};

LocalFrame::LocalFrame(LatLon origin) : origin_(origin) {
  if (!IsValidLatLon(origin.lat_deg, origin.lon_deg) || !std::isfinite(origin.alt_m)) {
    throw std::invalid_argument("LocalFrame: origin (" + std::to_string(origin.lat_deg) + ", " +
                                std::to_string(origin.lon_deg) + ", " +
                                std::to_string(origin.alt_m) +
                                ") is not a valid latitude/longitude/altitude");
  }
  impl_ = std::make_unique<Impl>(origin);
}

LocalFrame::~LocalFrame() = default;

LocalFrame::LocalFrame(const LocalFrame& o)
    : origin_(o.origin_), impl_(std::make_unique<Impl>(*o.impl_)) {}

LocalFrame& LocalFrame::operator=(const LocalFrame& o) {
  if (this != &o) {
    impl_ = std::make_unique<Impl>(*o.impl_);
    origin_ = o.origin_;
  }
  return *this;
}

Enu LocalFrame::ToEnu(const LatLon& p) const {
  Enu e;
  impl_->cartesian.Forward(p.lat_deg, p.lon_deg, p.alt_m, e.east_m, e.north_m, e.up_m);
  return e;
}

LatLon LocalFrame::ToLatLon(const Enu& p) const {
  LatLon g;
  impl_->cartesian.Reverse(p.east_m, p.north_m, p.up_m, g.lat_deg, g.lon_deg, g.alt_m);
  return g;
}

double GeodesicDistanceM(const LatLon& a, const LatLon& b) {
  double s12_m = 0.0;
  GeographicLib::Geodesic::WGS84().Inverse(a.lat_deg, a.lon_deg, b.lat_deg, b.lon_deg, s12_m);
  return s12_m;
}

bool IsValidLatLon(double lat_deg, double lon_deg) {
  return std::isfinite(lat_deg) && std::isfinite(lon_deg) && lat_deg >= -90.0 && lat_deg <= 90.0 &&
         lon_deg >= -180.0 && lon_deg <= 180.0;
}

double CompassDegToEnuRad(double compass_deg) {
  return WrapAngle(std::numbers::pi / 2.0 - compass_deg * std::numbers::pi / 180.0);
}

double EnuRadToCompassDeg(double heading_rad) {
  double deg = std::fmod(90.0 - heading_rad * 180.0 / std::numbers::pi, 360.0);
  if (deg < 0.0) deg += 360.0;
  // fmod of a value just below 0 can round up to exactly 360 after the shift.
  return deg >= 360.0 ? 0.0 : deg;
}

namespace {

constexpr double kMedianHalfWindowS = 10.0;
constexpr double kMinHalfWindowS = 2.0;
constexpr double kMedianStepS = 5.0;
constexpr double kPathDeadbandM = 2.0;

// The median of `v` (the mean of the two middle values for an even count); `v` is reordered.
double Median(std::vector<double>& v) {
  const std::size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(mid), v.end());
  const double upper = v[mid];
  if (v.size() % 2 == 1) return upper;
  const double lower = *std::max_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(mid));
  return 0.5 * (lower + upper);
}

}  // namespace

double GpsPathLengthM(std::vector<TimedFix> fixes) {
  std::erase_if(fixes, [](const TimedFix& f) {
    return !std::isfinite(f.t_s) || !IsValidLatLon(f.lat_deg, f.lon_deg);
  });
  std::stable_sort(fixes.begin(), fixes.end(),
                   [](const TimedFix& a, const TimedFix& b) { return a.t_s < b.t_s; });
  const auto same_place = [](const TimedFix& a, const TimedFix& b) {
    return a.lat_deg == b.lat_deg && a.lon_deg == b.lon_deg;
  };
  fixes.erase(std::unique(fixes.begin(), fixes.end(), same_place), fixes.end());
  if (fixes.size() < 2) return 0;

  const double t0 = fixes.front().t_s, t1 = fixes.back().t_s;
  const int steps = std::max(1, static_cast<int>(std::lround((t1 - t0) / kMedianStepS)));
  std::vector<double> lat, lon;
  double total = 0;
  bool have_anchor = false;
  LatLon anchor;
  for (int k = 0; k <= steps; ++k) {
    const double t = t0 + (t1 - t0) * k / steps;
    const double half = std::clamp(std::min(t - t0, t1 - t), kMinHalfWindowS, kMedianHalfWindowS);
    const auto first = std::lower_bound(fixes.begin(), fixes.end(), t - half,
                                        [](const TimedFix& f, double v) { return f.t_s < v; });
    const auto last = std::upper_bound(fixes.begin(), fixes.end(), t + half,
                                       [](double v, const TimedFix& f) { return v < f.t_s; });
    if (first == last) continue;
    lat.clear();
    lon.clear();
    for (auto it = first; it != last; ++it) {
      lat.push_back(it->lat_deg);
      lon.push_back(it->lon_deg);
    }
    const LatLon m{Median(lat), Median(lon), 0};
    if (!have_anchor) {
      anchor = m;
      have_anchor = true;
      continue;
    }
    const double d = GeodesicDistanceM(anchor, m);
    if (d >= kPathDeadbandM) {
      total += d;
      anchor = m;
    }
  }
  return total;
}

}  // namespace erz::geo
