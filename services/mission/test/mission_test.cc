// Tests of the mission building blocks: waypoint parsing, the controller, the frame history and
// the geofence (mission/mission.h).
#include "mission/mission.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <opencv2/core.hpp>
#include <stdexcept>
#include <string>

#include "common/geodesy.h"

namespace erz::mission {
namespace {

constexpr double kPi = std::numbers::pi;

TEST(ParseWaypointsTest, ParsesPointsAndCompassHeadings) {
  const auto w = ParseWaypoints(" 48.8566, 2.3522 ;48.857,2.353,90; -33.9,151.2,0;");
  ASSERT_EQ(w.size(), 3u);
  EXPECT_DOUBLE_EQ(w[0].lat_deg, 48.8566);
  EXPECT_DOUBLE_EQ(w[0].lon_deg, 2.3522);
  EXPECT_FALSE(w[0].heading_rad.has_value());
  ASSERT_TRUE(w[1].heading_rad.has_value());
  EXPECT_NEAR(*w[1].heading_rad, 0.0, 1e-12);  // compass 90 (east) = ENU 0
  ASSERT_TRUE(w[2].heading_rad.has_value());
  EXPECT_NEAR(*w[2].heading_rad, kPi / 2, 1e-12);  // compass 0 (north) = ENU pi/2
  EXPECT_DOUBLE_EQ(w[2].lat_deg, -33.9);
  EXPECT_EQ(w[0].radius_m, 0.0);
}

TEST(ParseWaypointsTest, RejectsBadInputNamingTheWaypoint) {
  const auto message = [](const std::string& text) -> std::string {
    try {
      ParseWaypoints(text);
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "(no error)";
  };
  EXPECT_NE(message("").find("empty"), std::string::npos);
  EXPECT_NE(message("48.8").find("waypoint 1"), std::string::npos);
  EXPECT_NE(message("48.8,2.3;48.9,abc").find("waypoint 2"), std::string::npos);
  EXPECT_NE(message("48.8,2.3;;48.9,2.4").find("waypoint 2"), std::string::npos);
  EXPECT_NE(message("91,2.3").find("latitude"), std::string::npos);
  EXPECT_NE(message("1000,1000").find("waypoint 1"), std::string::npos);
  EXPECT_NE(message("48.8,2.3,90,5").find("4 field"), std::string::npos);
  EXPECT_NE(message("48.8,2.3,nan").find("field 3"), std::string::npos);
  // Found by tests/fuzz (mission_waypoints): a finite heading too large for radians.
  EXPECT_NE(message("48.8,2.3,1e308").find("heading"), std::string::npos);
  EXPECT_NE(message("48.8,2.3;48.9,2.4,-1").find("waypoint 2"), std::string::npos);
  EXPECT_NE(message("48.8,2.3x").find("field 2"), std::string::npos);
}

ControllerOptions NoClip() {
  ControllerOptions o;
  o.max_linear = o.max_angular = o.max_command = 100;
  o.deadband_v = 0;
  return o;
}

TEST(WaypointToCommandTest, StraightAheadIsArcLengthOverHorizon) {
  const ControllerOptions o = NoClip();  // T = 3 * 1/3 = 1 s
  const DriveCommand c = WaypointToCommand(0.3, 0, o);
  EXPECT_NEAR(c.linear, 0.3, 1e-12);
  EXPECT_NEAR(c.angular, 0.0, 1e-12);
  ControllerOptions slow = o;
  slow.waypoint_index = 5;  // T = 2 s
  EXPECT_NEAR(WaypointToCommand(0.3, 0, slow).linear, 0.15, 1e-12);
}

TEST(WaypointToCommandTest, ArcsLeftAndRight) {
  const ControllerOptions o = NoClip();
  // A quarter circle of radius 1: (1, 1) from the origin heading +x turns by pi/2 over pi/2 m.
  const DriveCommand left = WaypointToCommand(1, 1, o);
  EXPECT_NEAR(left.angular, kPi / 2, 1e-9);
  EXPECT_NEAR(left.linear, kPi / 2, 1e-9);
  const DriveCommand right = WaypointToCommand(1, -1, o);
  EXPECT_NEAR(right.angular, -kPi / 2, 1e-9);
  EXPECT_NEAR(right.linear, kPi / 2, 1e-9);
  // The arc's radius is v / w = (x^2 + y^2) / 2y.
  const DriveCommand c = WaypointToCommand(0.5, 0.1, o);
  EXPECT_NEAR(c.linear / c.angular, (0.25 + 0.01) / 0.2, 1e-9);
}

TEST(WaypointToCommandTest, BehindTurnsInPlaceTowardIt) {
  const ControllerOptions o;  // defaults: clipped
  const DriveCommand left = WaypointToCommand(-1, 0.5, o);
  EXPECT_EQ(left.linear, 0.0);
  EXPECT_GT(left.angular, 0.0);
  const DriveCommand right = WaypointToCommand(-1, -0.5, o);
  EXPECT_EQ(right.linear, 0.0);
  EXPECT_LT(right.angular, 0.0);
  EXPECT_EQ(WaypointToCommand(0, 0, o).linear, 0.0);
  EXPECT_EQ(WaypointToCommand(0, 0, o).angular, 0.0);
}

TEST(WaypointToCommandTest, ClipsAndScalesJointlyKeepingCurvature) {
  ControllerOptions o;  // max_linear 0.5, max_angular 1, max_command 0.3
  // Fast and straight: v clipped to 0.5 then scaled to 0.3.
  const DriveCommand fast = WaypointToCommand(2, 0, o);
  EXPECT_NEAR(fast.linear, 0.3, 1e-12);
  EXPECT_NEAR(fast.angular, 0.0, 1e-12);
  // Inside the clip limits but above max_command: both scaled by one factor.
  const DriveCommand raw = WaypointToCommand(0.4, 0.1, NoClip());
  ASSERT_LT(raw.linear, 0.5);
  ASSERT_LT(std::abs(raw.angular), 1.0);
  ASSERT_GT(raw.linear, 0.3);
  const DriveCommand scaled = WaypointToCommand(0.4, 0.1, o);
  EXPECT_NEAR(std::max(scaled.linear, std::abs(scaled.angular)), 0.3, 1e-12);
  EXPECT_NEAR(scaled.angular / scaled.linear, raw.angular / raw.linear, 1e-9);
  // Never out of range.
  for (double y : {-3.0, -1.0, -0.2, 0.0, 0.2, 1.0, 3.0}) {
    for (double x : {-2.0, 0.1, 0.5, 3.0}) {
      const DriveCommand c = WaypointToCommand(x, y, o);
      EXPECT_GE(c.linear, 0.0);
      EXPECT_LE(c.linear, 0.3 + 1e-12);
      EXPECT_LE(std::abs(c.angular), 0.3 + 1e-12);
    }
  }
}

TEST(WaypointToCommandTest, DeadbandFix) {
  ControllerOptions o;
  // Slow with a small turn: v = 0.04 (< 0.05), w in (0.05, 0.2) -> |w| raised to 0.2.
  const DriveCommand raw = WaypointToCommand(0.04, 0.002, NoClip());
  ASSERT_LT(raw.linear, 0.05);
  ASSERT_GT(raw.angular, 0.05);
  ASSERT_LT(raw.angular, 0.2);
  const DriveCommand fixed = WaypointToCommand(0.04, 0.002, o);
  EXPECT_NEAR(fixed.angular, 0.2, 1e-12);
  EXPECT_NEAR(fixed.linear, raw.linear, 1e-12);
  EXPECT_NEAR(WaypointToCommand(0.04, -0.002, o).angular, -0.2, 1e-12);
  // Not when moving faster, and not for a turn below the low edge.
  const DriveCommand moving = WaypointToCommand(0.2, 0.01, o);
  EXPECT_LT(moving.angular, 0.2);
  EXPECT_NEAR(WaypointToCommand(0.04, 0.0005, o).angular,
              WaypointToCommand(0.04, 0.0005, NoClip()).angular, 1e-12);
}

TEST(WaypointToCommandTest, RejectsBadArguments) {
  ControllerOptions o;
  EXPECT_THROW(WaypointToCommand(std::nan(""), 0, o), std::invalid_argument);
  EXPECT_THROW(WaypointToCommand(1, INFINITY, o), std::invalid_argument);
  o.waypoint_index = 8;
  EXPECT_THROW(WaypointToCommand(1, 0, o), std::invalid_argument);
  o = {};
  o.step_dt_s = 0;
  EXPECT_THROW(WaypointToCommand(1, 0, o), std::invalid_argument);
}

nav::Frame96Pixels Marked(std::uint8_t value) {
  nav::Frame96Pixels f{};
  f[0] = value;
  return f;
}

TEST(FrameHistoryTest, ContextPicksNearestFramesAtTheSpacing) {
  FrameHistory h;
  for (int i = 0; i <= 25; ++i) h.Add(i * 0.1, Marked(static_cast<std::uint8_t>(i)));
  EXPECT_EQ(h.newest_t_s().value(), 2.5);
  const auto ctx = h.Context();
  ASSERT_TRUE(ctx.has_value());
  // Slots at 2.5 - (5 - k) * 0.3: 1.0, 1.3, 1.6, 1.9, 2.2, 2.5 -> frames 10, 13, ..., 25.
  for (int k = 0; k < 6; ++k) EXPECT_EQ((*ctx)[k]->at(0), 10 + 3 * k) << "slot " << k;
}

TEST(FrameHistoryTest, ShortHistoryHasNoContextAndOldFramesAreDropped) {
  FrameHistory h(3.0);
  EXPECT_FALSE(h.Context().has_value());
  EXPECT_FALSE(h.newest_t_s().has_value());
  for (int i = 0; i <= 12; ++i) h.Add(i * 0.1, Marked(static_cast<std::uint8_t>(i)));
  EXPECT_FALSE(h.Context().has_value());  // 1.2 s of history, the context spans 1.5 s
  h.Add(1.5, Marked(15));
  EXPECT_TRUE(h.Context().has_value());
  h.Add(1.0, Marked(99));  // out of order: ignored
  EXPECT_EQ(h.size(), 14u);
  for (int i = 16; i <= 60; ++i) h.Add(i * 0.1, Marked(static_cast<std::uint8_t>(i)));
  EXPECT_LE(h.size(), 31u);  // 3 s at 10 Hz (+1)
  h.Clear();
  EXPECT_EQ(h.size(), 0u);
}

TEST(FrameHistoryTest, ThreeHertzCameraStillGivesAContextButAGapDoesNot) {
  FrameHistory h;
  for (int i = 0; i <= 9; ++i) h.Add(i / 3.0, Marked(static_cast<std::uint8_t>(i)));
  const auto ctx = h.Context();
  ASSERT_TRUE(ctx.has_value());
  EXPECT_EQ((*ctx)[5]->at(0), 9);
  EXPECT_EQ((*ctx)[4]->at(0), 8);
  FrameHistory gap;
  for (double t : {0.0, 0.3, 0.6, 1.5}) gap.Add(t, Marked(0));  // nothing near 0.9 or 1.2
  EXPECT_FALSE(gap.Context().has_value());
}

TEST(FrameHistoryTest, AddsDecodedImagesThroughFrame96) {
  FrameHistory h;
  cv::Mat bgr(180, 320, CV_8UC3, cv::Scalar(10, 20, 30));  // B, G, R
  h.Add(0.0, bgr);
  ASSERT_EQ(h.size(), 1u);
  EXPECT_THROW(h.Add(0.1, cv::Mat()), std::invalid_argument);
  EXPECT_THROW(h.Add(std::nan(""), Marked(0)), std::invalid_argument);
  const nav::Frame96Pixels f = nav::Frame96(bgr);
  EXPECT_EQ(f[0], 30);                // R plane first
  EXPECT_EQ(f[96 * 96], 20);          // G
  EXPECT_EQ(f[2 * 96 * 96 + 5], 10);  // B
}

TEST(Frame96Test, GreyImagesFillEveryPlaneAndOtherTypesAreRefused) {
  cv::Mat grey(120, 160, CV_8UC1);
  for (int y = 0; y < grey.rows; ++y) {
    for (int x = 0; x < grey.cols; ++x) grey.at<std::uint8_t>(y, x) = static_cast<std::uint8_t>(x);
  }
  const nav::Frame96Pixels f = nav::Frame96(grey);
  constexpr int kPlane = 96 * 96;
  EXPECT_LT(f[0], f[95]);  // the gradient survives the resize
  for (int i : {0, 50, 95, 96 * 50 + 7, kPlane - 1}) {
    EXPECT_EQ(f[i], f[kPlane + i]);
    EXPECT_EQ(f[i], f[2 * kPlane + i]);
  }
  EXPECT_THROW(nav::Frame96(cv::Mat(10, 10, CV_32FC3)), std::invalid_argument);
  EXPECT_THROW(nav::Frame96(cv::Mat(10, 10, CV_8UC4)), std::invalid_argument);
  EXPECT_THROW(nav::Frame96(cv::Mat()), std::invalid_argument);
}

class GeofenceTest : public ::testing::Test {
 protected:
  geo::LatLon At(double east_m, double north_m) const {
    return frame_.ToLatLon({east_m, north_m, 0});
  }
  std::string Text(std::initializer_list<std::pair<double, double>> pts) const {
    std::string s;
    for (auto [e, n] : pts) {
      const geo::LatLon p = At(e, n);
      char buf[64];
      std::snprintf(buf, sizeof buf, "%.9f,%.9f;", p.lat_deg, p.lon_deg);
      s += buf;
    }
    return s;
  }
  geo::LocalFrame frame_{geo::LatLon{48.8566, 2.3522, 0}};
};

TEST_F(GeofenceTest, ContainsInsideOfAConcavePolygon) {
  // An L shape: the square (0..100)^2 without (50..100, 50..100).
  const Geofence f =
      Geofence::Parse(Text({{0, 0}, {100, 0}, {100, 50}, {50, 50}, {50, 100}, {0, 100}}));
  ASSERT_EQ(f.polygon.size(), 6u);
  EXPECT_TRUE(f.Contains(At(25, 25)));
  EXPECT_TRUE(f.Contains(At(75, 25)));
  EXPECT_TRUE(f.Contains(At(25, 75)));
  EXPECT_FALSE(f.Contains(At(75, 75)));  // the notch
  EXPECT_FALSE(f.Contains(At(-1, 50)));
  EXPECT_FALSE(f.Contains(At(50, 101)));
  EXPECT_FALSE(f.Contains({1000, 1000, 0}));
  EXPECT_TRUE(Geofence{}.Contains(At(1e4, 1e4)));  // no geofence
}

TEST_F(GeofenceTest, ParseRejectsBadPolygons) {
  EXPECT_THROW(Geofence::Parse(""), std::invalid_argument);
  EXPECT_THROW(Geofence::Parse(Text({{0, 0}, {10, 0}})), std::invalid_argument);
  EXPECT_THROW(Geofence::Parse("48.8,2.3;48.9,2.3;x,2.4"), std::invalid_argument);
  EXPECT_THROW(Geofence::Parse("48.8,2.3;48.9,2.3;48.9,2.4,7"), std::invalid_argument);
  try {
    Geofence::Parse("48.8,2.3;48.9,2.3;95,2.4");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("vertex 3"), std::string::npos) << e.what();
  }
}

TEST(MissionPhaseTest, Names) {
  EXPECT_STREQ(MissionPhaseName(MissionPhase::kQueued), "queued");
  EXPECT_STREQ(MissionPhaseName(MissionPhase::kUnderway), "underway");
  EXPECT_STREQ(MissionPhaseName(MissionPhase::kCompleted), "completed");
  EXPECT_STREQ(MissionPhaseName(MissionPhase::kFailed), "failed");
  EXPECT_STREQ(MissionPhaseName(MissionPhase::kCanceled), "canceled");
}

}  // namespace
}  // namespace erz::mission
