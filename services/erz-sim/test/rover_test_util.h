// Helpers shared by the rover tests (rover_test.cc, rover_noise_test.cc).
#pragma once

#include <algorithm>
#include <cmath>

#include "sim/rover.h"
#include "sim/world.h"

namespace erz::sim::test {

inline constexpr double kEpochUnixS = 1.7e9;

// An empty square world (paths only, no obstacles, no pedestrians): only its boundary collides.
inline const World& OpenWorld() {
  static const World world = [] {
    WorldOptions o;
    o.size_m = 120;
    o.buildings = 0;
    o.trees = 0;
    o.poles = 0;
    o.benches = 0;
    o.pedestrians = 0;
    return World::Generate(7, o);
  }();
  return world;
}

// Steps the rover to absolute time t_s, re-sending the command every 0.1 s like a client.
inline void DriveUntil(Rover& r, double t_s, double linear, double angular) {
  while (r.now_s() < t_s - 1e-9) {
    r.SetCommand(linear, angular, 0, r.now_s());
    r.Step(std::min(0.1, t_s - r.now_s()));
  }
}

// Signed compass difference to - from, in (-180, 180] degrees.
inline double CompassDelta(double from_deg, double to_deg) {
  double d = std::fmod(to_deg - from_deg, 360.0);
  if (d > 180) d -= 360;
  if (d <= -180) d += 360;
  return d;
}

}  // namespace erz::sim::test
