// Tests for MakeRoute: waypoint count, valid coordinates, length along the paths, determinism.
#include "sim/route.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <random>
#include <string>

#include "common/geodesy.h"
#include "sim/world.h"

namespace erz::sim::route_test {
namespace {

const World& TestWorld() {
  static const World world = World::Generate(11);
  return world;
}

double PolylineLengthM(const nlohmann::json& waypoints) {
  double total = 0;
  for (std::size_t i = 1; i < waypoints.size(); ++i) {
    total += geo::GeodesicDistanceM({waypoints[i - 1]["lat"], waypoints[i - 1]["lon"], 0},
                                    {waypoints[i]["lat"], waypoints[i]["lon"], 0});
  }
  return total;
}

TEST(RouteTest, HasKValidWaypointsAlongAboutMMetres) {
  const nlohmann::json route = MakeRoute(TestWorld(), 0, 300.0, 30);
  ASSERT_TRUE(route.contains("waypoints"));
  const auto& wps = route["waypoints"];
  ASSERT_EQ(wps.size(), 30u);
  for (const auto& w : wps) {
    ASSERT_TRUE(w.contains("lat") && w.contains("lon"));
    EXPECT_TRUE(geo::IsValidLatLon(w["lat"], w["lon"])) << w.dump();
  }
  EXPECT_NEAR(route["length_m"].get<double>(), 300.0, 0.15 * 300.0);
  // Waypoints about 10 m apart along the walk: the chords through them nearly follow it, and from
  // the walk's start to the first waypoint is one more spacing.
  const double chords_m = PolylineLengthM(wps) + route["length_m"].get<double>() / 30;
  EXPECT_NEAR(chords_m, 300.0, 0.15 * 300.0);
  EXPECT_LE(PolylineLengthM(wps), route["length_m"].get<double>() + 1e-6);
}

TEST(RouteTest, WaypointsStayOnPaths) {
  const World& world = TestWorld();
  const nlohmann::json route = MakeRoute(world, 1, 200.0, 8);
  for (const auto& w : route["waypoints"]) {
    const geo::Enu p = world.frame().ToEnu({w["lat"], w["lon"], 0});
    const Surface s = world.SurfaceAt({p.east_m, p.north_m});
    EXPECT_TRUE(s == Surface::kPath || s == Surface::kPlaza) << w.dump();
  }
}

TEST(RouteTest, IsDeterministicAndDependsOnRover) {
  const World& world = TestWorld();
  EXPECT_EQ(MakeRoute(world, 2, 150.0, 5), MakeRoute(world, 2, 150.0, 5));
  EXPECT_NE(MakeRoute(world, 2, 150.0, 5)["waypoints"], MakeRoute(world, 3, 150.0, 5)["waypoints"]);
}

TEST(RouteTest, SingleWaypointIsTheWalksEnd) {
  const nlohmann::json one = MakeRoute(TestWorld(), 0, 120.0, 1);
  const nlohmann::json many = MakeRoute(TestWorld(), 0, 120.0, 6);
  ASSERT_EQ(one["waypoints"].size(), 1u);
  EXPECT_EQ(one["waypoints"][0], many["waypoints"].back());
}

TEST(RouteTest, LoadedWorldGivesTheSameRoute) {
  // `erz-sim route --world FILE` must match a fleet served with `--world FILE`.
  const std::filesystem::path file =
      std::filesystem::temp_directory_path() /
      ("erz_route_world_" + std::to_string(std::random_device{}()) + ".json");
  TestWorld().Save(file);
  const World loaded = World::Load(file);
  std::filesystem::remove(file);
  EXPECT_EQ(MakeRoute(loaded, 1, 150.0, 5), MakeRoute(TestWorld(), 1, 150.0, 5));
}

TEST(RouteTest, RejectsBadArguments) {
  EXPECT_THROW(MakeRoute(TestWorld(), 0, 0.0, 3), std::invalid_argument);
  EXPECT_THROW(MakeRoute(TestWorld(), 0, 100.0, 0), std::invalid_argument);
  EXPECT_THROW(MakeRoute(TestWorld(), -1, 100.0, 3), std::invalid_argument);
  EXPECT_THROW(MakeRoute(uint64_t{11}, 0, -5.0, 3), std::invalid_argument);
}

}  // namespace
}  // namespace erz::sim::route_test
