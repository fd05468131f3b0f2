// Routes along the world's paths (see sim/route.h).
#include "sim/route.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

namespace erz::sim {

namespace {

void CheckArguments(int rover, double length_m, int waypoints) {
  if (!(length_m > 0)) {
    throw std::invalid_argument("MakeRoute: length_m must be > 0, got " + std::to_string(length_m));
  }
  if (waypoints < 1) {
    throw std::invalid_argument("MakeRoute: waypoints must be >= 1, got " +
                                std::to_string(waypoints));
  }
  if (rover < 0) throw std::invalid_argument("MakeRoute: rover must be >= 0");
}

}  // namespace

nlohmann::json MakeRoute(const World& world, int rover, double length_m, int waypoints) {
  CheckArguments(rover, length_m, waypoints);

  const Pose2 start = world.StartPose(rover);
  // The walk's randomness depends on the world and the rover only, so the route is reproducible.
  std::mt19937_64 rng(world.seed() * 0x9E3779B97F4A7C15ull + 0x524F555445ull +
                      static_cast<uint64_t>(rover));
  const std::vector<Eigen::Vector2d> walk = world.PathWalk(start.translation(), length_m, rng);
  if (walk.empty()) throw std::runtime_error("MakeRoute: the world has no paths to walk");
  // The walk begins at the path node nearest the start; its length is what the route measures.

  std::vector<double> s(walk.size(), 0.0);  // arc length at each polyline point
  for (std::size_t i = 1; i < walk.size(); ++i) s[i] = s[i - 1] + (walk[i] - walk[i - 1]).norm();
  const double total_m = s.back();

  nlohmann::json list = nlohmann::json::array();
  std::size_t seg = 1;
  for (int k = 1; k <= waypoints; ++k) {
    const double target = total_m * k / waypoints;
    Eigen::Vector2d p = walk.back();
    if (k < waypoints) {
      while (seg + 1 < walk.size() && s[seg] < target) ++seg;
      const double span = s[seg] - s[seg - 1];
      const double u = span > 1e-9 ? (target - s[seg - 1]) / span : 1.0;
      p = walk[seg - 1] + std::clamp(u, 0.0, 1.0) * (walk[seg] - walk[seg - 1]);
    }
    const geo::LatLon ll = world.frame().ToLatLon({p.x(), p.y(), 0});
    list.push_back({{"lat", ll.lat_deg}, {"lon", ll.lon_deg}});
  }
  const geo::LatLon start_ll = world.frame().ToLatLon({start.x_m, start.y_m, 0});
  return {
      {"waypoints", list},
      {"length_m", total_m},
      {"start",
       {{"lat", start_ll.lat_deg}, {"lon", start_ll.lon_deg}, {"heading_rad", start.theta_rad}}},
      {"world_seed", world.seed()},
      {"rover", rover}};
}

nlohmann::json MakeRoute(uint64_t seed, int rover, double length_m, int waypoints) {
  CheckArguments(rover, length_m, waypoints);  // before paying for the world
  return MakeRoute(World::Generate(seed), rover, length_m, waypoints);
}

}  // namespace erz::sim
