// Routes for navigation trials and the `erz-sim route` command: K GPS waypoints along the path
// network of a world (generated from a seed, or loaded from the file a fleet serves with
// --world), starting at a rover's start pose.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>

#include "sim/world.h"

namespace erz::sim {

// A route in `world` from the start pose of rover `rover`: a walk along path edges about
// `length_m` long (World::PathWalk, seeded from the world's seed and `rover`), with `waypoints`
// waypoints spread evenly by arc length along it, the last one at the walk's end.
// Returns {"waypoints": [{"lat": deg, "lon": deg}, ...], "length_m": walk length,
//          "start": {"lat", "lon", "heading_rad"}, "world_seed": seed, "rover": rover}.
// Deterministic: the same arguments give the same route.
// Throws std::invalid_argument when length_m <= 0, waypoints < 1 or rover < 0.
nlohmann::json MakeRoute(const World& world, int rover, double length_m, int waypoints);

// Same, in the world World::Generate(seed) (default world options).
nlohmann::json MakeRoute(uint64_t seed, int rover, double length_m, int waypoints);

}  // namespace erz::sim
