// Small worlds for the eval tests: generation and every query stay fast, also under ASan.
#pragma once

#include <cstdint>

#include "sim/world.h"

namespace erz::eval::testing {

// A 200 m world with a few obstacles and no pedestrians (so that nothing walks into a rover).
inline sim::WorldOptions SmallWorldOptions() {
  sim::WorldOptions o;
  o.size_m = 200;
  o.buildings = 4;
  o.trees = 20;
  o.poles = 10;
  o.benches = 4;
  o.pedestrians = 0;
  o.raster_m_per_px = 0.25;
  return o;
}

inline const sim::World& SmallWorld(std::uint64_t seed = 7) {
  // One per seed in use; tests in one binary share them (generation is the slow part).
  static const sim::World w7 = sim::World::Generate(7, SmallWorldOptions());
  static const sim::World w8 = sim::World::Generate(8, SmallWorldOptions());
  return seed == 8 ? w8 : w7;
}

}  // namespace erz::eval::testing
