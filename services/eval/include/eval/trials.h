// Navigation trials of the closed-loop evaluation (shared/design/EVALUATION.md): where a rover
// starts in a simulated world and which GPS goal or route it is given.
//
// Every trial is a pure function of (world, options, kind, index): the same world seed and
// options give the same trials, adding trials never changes the earlier ones, and every policy
// is evaluated on the same trials (same start, goals and sensor-noise seed).
//  - Start: a point on a path edge, at least 1.5 m from its ends, heading along the edge (either
//    way), with start_clearance_m of static clearance and no pedestrian within 3 m at t = 0.
//  - Goal trial: a random walk along the path network from the start (first along the start
//    edge in the heading direction, then never straight back unless at a dead end) of a drawn
//    length; its end is the goal. The trial's path is the shortest path along the network from
//    the start to that goal, and its length (the "path distance" of EVALUATION.md) must lie in
//    [goal_min_m, goal_max_m]; otherwise the draw is repeated.
//  - Route trial: a walk of about route_length_m cut into n = max(1, round(length /
//    subgoal_spacing_m)) pieces of equal arc length; the piece ends are the waypoints (the
//    last the final goal). The path is the chain of shortest paths start -> w1 -> ... -> wn.
//  - Time limit: time_limit_factor x path length / limit_speed_mps (3 x at 0.5 m/s).
// Positions are in the world's ENU frame; the waypoints are also given as GPS coordinates, as
// the mission gets them.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "common/se2.h"
#include "mission/mission.h"
#include "sim/world.h"

namespace erz::eval {

enum class TrialKind { kGoal, kRoute };
const char* TrialKindName(TrialKind kind);  // "goal" | "route"

struct TrialOptions {
  int goals_per_world = 4;
  int routes_per_world = 1;
  double goal_min_m = 25, goal_max_m = 100;  // path distance of a goal trial
  double route_length_m = 300;               // walk length of a route trial
  double subgoal_spacing_m = 80;
  double start_clearance_m = 0.8;  // static clearance at the start and the goals
  double time_limit_factor = 3, limit_speed_mps = 0.5;
  // The geofence: the world's square boundary shrunk by this margin (given to the mission,
  // and leaving it by the true position fails a trial).
  double geofence_margin_m = 2;
  // Starts and goals keep this far inside the geofence: the mission checks the fence by GPS
  // (errors of several metres), so a trial on a path beside it would fail by noise.
  double fence_clearance_m = 8;

  nlohmann::json ToJson() const;
  // Throws std::invalid_argument naming the bad field (negative counts, min > max, ...).
  void Validate() const;
};

struct Trial {
  std::string id;  // "w<world seed>-goal-<index>" | "w<world seed>-route-<index>"
  std::uint64_t world_seed = 0;
  TrialKind kind = TrialKind::kGoal;
  int index = 0;
  Pose2 start;
  // The subgoals and the final goal (last), ENU metres, and the same as mission waypoints.
  std::vector<Eigen::Vector2d> goals;
  std::vector<mission::MissionWaypoint> waypoints;
  // The shortest path along the network from the start through every goal (ENU polyline,
  // vertices at path nodes; first = start, last = final goal) and its length.
  std::vector<Eigen::Vector2d> path;
  double path_length_m = 0;
  double time_limit_s = 0;
  std::uint64_t sensor_seed = 0;      // the rover's parameters and sensor noise (sim::Rover seed)
  std::vector<geo::LatLon> geofence;  // polygon (4 corners), also the mission's Geofence

  nlohmann::json ToJson() const;  // everything but the polyline's vertices is in it
};

// The trials of one world: goals_per_world goal trials, then routes_per_world route trials.
// Throws std::invalid_argument for bad options and std::runtime_error when the world has no
// paths or no admissible trial is found (e.g. a world too small for the goal distances),
// naming the world seed and the trial.
std::vector<Trial> MakeTrials(const sim::World& world, const TrialOptions& options);

// Arc length of polyline `path` (metres).
double PolylineLength(const std::vector<Eigen::Vector2d>& path);

}  // namespace erz::eval
