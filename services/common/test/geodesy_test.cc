// Tests for common/geodesy.h against closed forms, textbook formulas and published test data.
#include "common/geodesy.h"

#include <gtest/gtest.h>

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <thread>
#include <vector>

namespace erz::geo {
namespace {

constexpr double kPi = std::numbers::pi;
// WGS84 defining constants (NIMA TR8350.2): semi-major axis and inverse flattening.
constexpr double kA = 6378137.0;
constexpr double kF = 1.0 / 298.257223563;
constexpr double kB = kA * (1.0 - kF);   // semi-minor axis, 6356752.314245...
constexpr double kE2 = kF * (2.0 - kF);  // first eccentricity squared

constexpr double kCm = 0.01;
constexpr double kMm = 0.001;

double Rad(double deg) { return deg * kPi / 180.0; }

// Textbook geodetic -> ECEF (e.g. Hofmann-Wellenhof, GNSS, eq. 5.9), written out here so the
// test does not trust the library it checks: N = a / sqrt(1 - e^2 sin^2 phi),
// X = (N + h) cos phi cos lambda, Y = (N + h) cos phi sin lambda, Z = (N (1 - e^2) + h) sin phi.
Eigen::Vector3d Ecef(const LatLon& p) {
  const double phi = Rad(p.lat_deg), lambda = Rad(p.lon_deg);
  const double n = kA / std::sqrt(1.0 - kE2 * std::sin(phi) * std::sin(phi));
  return {(n + p.alt_m) * std::cos(phi) * std::cos(lambda),
          (n + p.alt_m) * std::cos(phi) * std::sin(lambda),
          (n * (1.0 - kE2) + p.alt_m) * std::sin(phi)};
}

// Textbook ECEF difference -> ENU at the origin: the rows of the rotation are the local east,
// north and up unit vectors expressed in ECEF.
Eigen::Vector3d TextbookEnu(const LatLon& origin, const LatLon& p) {
  const Eigen::Vector3d d = Ecef(p) - Ecef(origin);
  const double phi = Rad(origin.lat_deg), lambda = Rad(origin.lon_deg);
  const double sp = std::sin(phi), cp = std::cos(phi), sl = std::sin(lambda), cl = std::cos(lambda);
  return {-sl * d.x() + cl * d.y(), -sp * cl * d.x() - sp * sl * d.y() + cp * d.z(),
          cp * cl * d.x() + cp * sl * d.y() + sp * d.z()};
}

Eigen::Vector3d V(const Enu& e) { return {e.east_m, e.north_m, e.up_m}; }

// Origins spread over the globe: mid latitude, southern hemisphere, near the antimeridian, high
// latitude, and the equator/prime meridian.
const std::vector<LatLon> kOrigins = {
    {37.7749, -122.4194, 12.0},   // San Francisco
    {-33.8688, 151.2093, 58.0},   // Sydney
    {64.8378, -147.7164, 136.0},  // Fairbanks
    {-0.5, 179.95, 0.0},          // next to the antimeridian
    {0.0, 0.0, 0.0},
};

TEST(LocalFrame, OriginMapsToZero) {
  for (const LatLon& o : kOrigins) {
    const Enu e = LocalFrame(o).ToEnu(o);
    EXPECT_NEAR(V(e).norm(), 0.0, 1e-6) << o.lat_deg << ", " << o.lon_deg;
  }
}

// At (0, 0, 0) the ENU axes are ECEF (Y, Z, X) and the origin is ECEF (a, 0, 0), so points with
// exactly known ECEF coordinates have exactly known ENU coordinates.
TEST(LocalFrame, ClosedFormsAtEquatorAndPrimeMeridian) {
  const LocalFrame frame({0.0, 0.0, 0.0});
  struct Case {
    LatLon p;
    Eigen::Vector3d enu;
  };
  const std::vector<Case> cases = {
      {{90.0, 0.0, 0.0}, {0.0, kB, -kA}},        // north pole: ECEF (0, 0, b)
      {{-90.0, 0.0, 0.0}, {0.0, -kB, -kA}},      // south pole: ECEF (0, 0, -b)
      {{0.0, 90.0, 0.0}, {kA, 0.0, -kA}},        // ECEF (0, a, 0)
      {{0.0, 180.0, 0.0}, {0.0, 0.0, -2 * kA}},  // ECEF (-a, 0, 0)
      {{0.0, 0.0, 1000.0}, {0.0, 0.0, 1000.0}},  // straight up
  };
  for (const Case& c : cases) {
    const Eigen::Vector3d got = V(frame.ToEnu(c.p));
    EXPECT_LT((got - c.enu).norm(), kMm)
        << c.p.lat_deg << ", " << c.p.lon_deg << ": " << got.transpose();
  }
}

TEST(LocalFrame, MatchesTextbookEcefWithin10Km) {
  for (const LatLon& o : kOrigins) {
    const LocalFrame frame(o);
    // Offsets of up to ~0.09 deg (about 10 km) in each direction, and some height.
    for (double dlat : {-0.09, -0.03, 0.0, 0.05, 0.09}) {
      for (double dlon : {-0.09, 0.0, 0.07}) {
        const LatLon p{o.lat_deg + dlat, o.lon_deg + dlon, o.alt_m + 40.0 * dlat * 100.0};
        const Eigen::Vector3d got = V(frame.ToEnu(p));
        const Eigen::Vector3d want = TextbookEnu(o, p);
        EXPECT_LT((got - want).norm(), kCm) << "origin " << o.lat_deg << "," << o.lon_deg;
        // ENU is a rotation of the ECEF difference: the norm is the chord length.
        EXPECT_NEAR(got.norm(), (Ecef(p) - Ecef(o)).norm(), kCm);
      }
    }
  }
}

TEST(LocalFrame, NorthAndEastMeanWhatTheySay) {
  const LocalFrame frame({45.0, 7.0, 0.0});
  const Enu north = frame.ToEnu({45.01, 7.0, 0.0});
  EXPECT_GT(north.north_m, 1000.0);
  EXPECT_NEAR(north.east_m, 0.0, kMm);
  const Enu east = frame.ToEnu({45.0, 7.01, 0.0});
  EXPECT_GT(east.east_m, 700.0);
  // The chord along a parallel points toward the Earth's axis, which is partly north and partly
  // down from here: a few centimetres at this distance.
  EXPECT_GT(east.north_m, 0.0);
  EXPECT_LT(east.north_m, 0.1);
  EXPECT_LT(east.up_m, 0.0);
}

TEST(LocalFrame, RoundTripsAt10Km) {
  for (const LatLon& o : kOrigins) {
    const LocalFrame frame(o);
    for (int k = 0; k < 16; ++k) {
      const double bearing = 2.0 * kPi * k / 16.0;
      const Enu e{10'000.0 * std::cos(bearing), 10'000.0 * std::sin(bearing), 25.0 * (k % 3)};
      const LatLon g = frame.ToLatLon(e);
      const Enu back = frame.ToEnu(g);
      EXPECT_LT((V(back) - V(e)).norm(), kMm) << "origin " << o.lat_deg << "," << o.lon_deg;

      // And geodetic -> ENU -> geodetic, compared in metres via the textbook ECEF.
      const LatLon g2 = frame.ToLatLon(frame.ToEnu(g));
      EXPECT_LT((Ecef(g2) - Ecef(g)).norm(), kMm);
    }
  }
}

TEST(LocalFrame, CopiesAreIndependentAndEqual) {
  const LocalFrame a({37.0, -122.0, 0.0});
  LocalFrame b({-10.0, 20.0, 0.0});
  const LocalFrame c(a);
  b = a;
  const LatLon p{37.05, -122.05, 3.0};
  EXPECT_LT((V(b.ToEnu(p)) - V(a.ToEnu(p))).norm(), 1e-9);
  EXPECT_LT((V(c.ToEnu(p)) - V(a.ToEnu(p))).norm(), 1e-9);
  EXPECT_EQ(b.origin().lat_deg, 37.0);
  EXPECT_EQ(b.origin().lon_deg, -122.0);
}

TEST(LocalFrame, ConcurrentConstUseAgrees) {
  const LocalFrame frame({51.5, -0.12, 20.0});
  const LatLon p{51.55, -0.1, 30.0};
  const Eigen::Vector3d want = V(frame.ToEnu(p));
  std::vector<std::thread> threads;
  std::vector<double> err(4, 0.0);
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < 2000; ++i) {
        err[t] = std::max(err[t], (V(frame.ToEnu(p)) - want).norm());
      }
    });
  }
  for (auto& th : threads) th.join();
  for (double e : err) EXPECT_EQ(e, 0.0);
}

TEST(LocalFrame, RejectsInvalidOrigin) {
  EXPECT_THROW(LocalFrame({1000.0, 1000.0, 0.0}), std::invalid_argument);  // SDK no-fix value
  EXPECT_THROW(LocalFrame({91.0, 0.0, 0.0}), std::invalid_argument);
  EXPECT_THROW(LocalFrame({0.0, 181.0, 0.0}), std::invalid_argument);
  EXPECT_THROW(LocalFrame({std::nan(""), 0.0, 0.0}), std::invalid_argument);
  EXPECT_THROW(LocalFrame({0.0, 0.0, std::numeric_limits<double>::infinity()}),
               std::invalid_argument);
  try {
    LocalFrame({1000.0, 1000.0, 0.0});
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("1000"), std::string::npos) << e.what();
  }
}

// Lines from the test set in GeographicLib's own suites (geographiclib test_geodesic.py and the
// JavaScript/Java ports, drawn from Karney's GeodTest.dat): lat1 lon1 lat2 lon2 -> s12 in metres.
// The library is accurate to about 15 nm, so a micrometre tolerance is fair.
TEST(GeodesicDistance, MatchesPublishedTestLines) {
  EXPECT_NEAR(GeodesicDistanceM({35.60777, -139.44815, 0.0}, {-11.17491, -69.95921, 0.0}),
              8935244.5604818305, 1e-6);
  EXPECT_NEAR(GeodesicDistanceM({55.52454, 106.05087, 0.0}, {77.03196, 197.18234, 0.0}),
              4105086.1713924406, 1e-6);
}

TEST(GeodesicDistance, ClosedForms) {
  // Along a meridian from pole to pole: twice the quarter meridian, 10001965.729 m for WGS84.
  EXPECT_NEAR(GeodesicDistanceM({90.0, 0.0, 0.0}, {-90.0, 0.0, 0.0}), 2 * 10001965.7293, 1e-3);
  // Along the equator over 1 degree of longitude: a * pi / 180.
  EXPECT_NEAR(GeodesicDistanceM({0.0, 10.0, 0.0}, {0.0, 11.0, 0.0}), kA * kPi / 180.0, 1e-6);
  EXPECT_EQ(GeodesicDistanceM({12.0, 34.0, 0.0}, {12.0, 34.0, 0.0}), 0.0);
}

TEST(GeodesicDistance, AgreesWithChordOverShortDistances) {
  // Over 1 km the arc exceeds the chord by s^3 / (24 R^2), about 1 micrometre.
  const LatLon a{37.7749, -122.4194, 0.0};
  const LatLon b{37.7839, -122.4194, 0.0};
  EXPECT_NEAR(GeodesicDistanceM(a, b), (Ecef(b) - Ecef(a)).norm(), kMm);
  EXPECT_NEAR(GeodesicDistanceM(a, b), GeodesicDistanceM(b, a), 1e-9);
}

TEST(IsValidLatLon, RangesAndSentinels) {
  EXPECT_TRUE(IsValidLatLon(0.0, 0.0));
  EXPECT_TRUE(IsValidLatLon(90.0, 180.0));
  EXPECT_TRUE(IsValidLatLon(-90.0, -180.0));
  EXPECT_FALSE(IsValidLatLon(1000.0, 1000.0));
  EXPECT_FALSE(IsValidLatLon(90.0001, 0.0));
  EXPECT_FALSE(IsValidLatLon(0.0, -180.0001));
  EXPECT_FALSE(IsValidLatLon(std::nan(""), 0.0));
  EXPECT_FALSE(IsValidLatLon(0.0, std::numeric_limits<double>::infinity()));
}

TEST(Compass, ToEnuHeading) {
  EXPECT_NEAR(CompassDegToEnuRad(0.0), kPi / 2, 1e-12);     // north
  EXPECT_NEAR(CompassDegToEnuRad(90.0), 0.0, 1e-12);        // east
  EXPECT_NEAR(CompassDegToEnuRad(180.0), -kPi / 2, 1e-12);  // south
  EXPECT_NEAR(CompassDegToEnuRad(270.0), kPi, 1e-12);       // west, wrapped to +pi
  EXPECT_NEAR(CompassDegToEnuRad(45.0), kPi / 4, 1e-12);    // north-east
  EXPECT_NEAR(CompassDegToEnuRad(360.0), kPi / 2, 1e-12);
  EXPECT_NEAR(CompassDegToEnuRad(-90.0), kPi, 1e-12);
  for (double deg = 0.0; deg < 720.0; deg += 7.5) {
    const double h = CompassDegToEnuRad(deg);
    EXPECT_GT(h, -kPi);
    EXPECT_LE(h, kPi);
  }
}

TEST(Compass, FromEnuHeading) {
  EXPECT_NEAR(EnuRadToCompassDeg(kPi / 2), 0.0, 1e-9);
  EXPECT_NEAR(EnuRadToCompassDeg(0.0), 90.0, 1e-9);
  EXPECT_NEAR(EnuRadToCompassDeg(-kPi / 2), 180.0, 1e-9);
  EXPECT_NEAR(EnuRadToCompassDeg(kPi), 270.0, 1e-9);
  EXPECT_NEAR(EnuRadToCompassDeg(-kPi), 270.0, 1e-9);
  EXPECT_NEAR(EnuRadToCompassDeg(3 * kPi / 4), 315.0, 1e-9);
  for (double deg = 0.0; deg < 360.0; deg += 0.25) {
    const double back = EnuRadToCompassDeg(CompassDegToEnuRad(deg));
    EXPECT_GE(back, 0.0);
    EXPECT_LT(back, 360.0);
    // Compare on the circle so 359.9999999 and 0 count as close.
    EXPECT_NEAR(std::remainder(back - deg, 360.0), 0.0, 1e-9) << deg;
  }
  // Just below north: never returns 360.
  EXPECT_LT(EnuRadToCompassDeg(kPi / 2 + 1e-17), 360.0);
}

TEST(GpsPathLength, StillScatterAddsNothingAndALineIsMeasured) {
  std::vector<TimedFix> still, line;
  for (int i = 0; i < 100; ++i) {
    still.push_back({1.0 * i, 1.3 + ((i % 2) ? 1e-5 : 0), 103.8});  // +-1.1 m
    line.push_back({1.0 * i, 1.3, 103.8 + i * 1e-5});               // ~1.11 m/s east
  }
  EXPECT_EQ(GpsPathLengthM(still), 0.0);
  const double true_m = GeodesicDistanceM({1.3, 103.8, 0}, {1.3, 103.8 + 99e-5, 0});
  EXPECT_NEAR(GpsPathLengthM(line), true_m, 0.05 * true_m);
}

TEST(GpsPathLength, AJumpOfAFewSecondsAndBadFixesAreLeftOut) {
  std::vector<TimedFix> fixes;
  for (int i = 0; i < 120; ++i) {
    double lat = 1.3 + i * 5e-6;         // ~0.55 m/s north
    if (i >= 50 && i < 56) lat += 4e-4;  // a 45 m jump for 6 s
    fixes.push_back({1.0 * i, lat, 103.8});
    if (i % 10 == 0) fixes.push_back({i + 0.5, 1000, 1000});  // the SDK's no-fix sentinel
    if (i % 7 == 0) {
      const TimedFix repeated = fixes.back();  // the same answer again
      fixes.push_back(repeated);
    }
  }
  std::reverse(fixes.begin(), fixes.end());  // order does not matter
  const double true_m = GeodesicDistanceM({1.3, 103.8, 0}, {1.3 + 119 * 5e-6, 103.8, 0});
  EXPECT_NEAR(GpsPathLengthM(fixes), true_m, 0.1 * true_m);
  EXPECT_EQ(GpsPathLengthM({}), 0.0);
  EXPECT_EQ(GpsPathLengthM({{0, 1.3, 103.8}}), 0.0);
}

}  // namespace
}  // namespace erz::geo
