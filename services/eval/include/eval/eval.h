// Closed-loop evaluation of driving policies in held-out simulated worlds: the paper's goal
// success (GS) and coverage (COV), measured by the product itself (shared/design/EVALUATION.md).
//
//   trials.h       which trials (starts, goals, routes) a world gets
//   closed_loop.h  one trial: rover, camera, the edge agent's MissionRunner, truth-only scoring
//   eval.h         (this file) many policies x many worlds on worker threads, resumable result
//                  files, per-policy aggregates, trajectory plots
//
// Torch-free: a policy enters as a factory of nav::WaypointPolicy (fleetctl wraps
// LoadLogoNavPolicy where libtorch exists); an empty factory is the GPS fallback. Each worker
// thread makes its own instance of every policy it runs (instances are not shared across
// threads).
//
// Files under out_dir (when set):
//   trials/<trial id>.<policy>.json   one TrialResult each (with its trajectory), written
//       through a temporary file and a rename when the trial ends; a rerun with the same
//       out_dir loads a result whose trial, policy, model and frame size match and runs only
//       the others (an interrupted evaluation resumes)
//   run.json                          the options that decide the results (RunKey's input)
// Plots (plots_dir): <trial id>.png per trial, every policy's true trajectory over the map.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "eval/closed_loop.h"
#include "eval/trials.h"
#include "nav/policy.h"
#include "sim/world.h"

namespace erz::eval {

using PolicyFactory = std::function<std::unique_ptr<nav::WaypointPolicy>()>;

struct PolicySpec {
  std::string name;      // "raw", "ekf", "mbra", "gps", ...: a file-name-safe label
  std::string model_id;  // "" for the GPS fallback
  PolicyFactory make;    // empty: the GPS fallback (MissionRunner with a null policy)
  // The front camera frame size the policy was trained on (ignored without frames).
  int frame_width_px = 320, frame_height_px = 180;
};

struct EvalOptions {
  std::vector<std::uint64_t> world_seeds;  // the held-out worlds
  sim::WorldOptions world;                 // World::Generate(seed, world): as training's
  TrialOptions trials;
  RunnerOptions runner;
  int jobs = 2;                     // worker threads
  std::filesystem::path out_dir;    // results (see above); empty: nothing written
  std::filesystem::path plots_dir;  // empty: no plots
  bool resume = true;               // load finished results from out_dir
  // Progress lines (already formatted, no newline); called from worker threads, serialized.
  std::function<void(const std::string&)> progress;

  // What decides the results, for RunKey (world seeds, world/trial/runner options, a format
  // version of this code), without jobs, directories or policies.
  nlohmann::json ResultOptionsJson() const;
};

// "<first seed>-<worlds>w-<12 hex digits of a hash of ResultOptionsJson()>": the name of a run's
// folder; the same options give the same key.
std::string RunKey(const EvalOptions& options);

struct PolicySummary {
  std::string policy, model_id;
  int trials = 0, reached = 0, missed = 0, collisions = 0, stuck = 0, timeouts = 0, geofence = 0,
      mission_failed = 0, interventions = 0, safety_holds = 0;
  double goal_success = 0;                    // reached / trials
  double coverage = 0;                        // mean coverage
  std::optional<double> mean_time_to_goal_s;  // over reached trials; empty when none
  nlohmann::json ToJson() const;
};

// Aggregates of one policy's results (results of other policies are ignored).
PolicySummary Summarize(const std::string& policy, const std::string& model_id,
                        const std::vector<TrialResult>& results);

struct WorldInfo {
  std::uint64_t seed = 0;
  geo::LatLon origin;
  int trials = 0;
  double generate_s = 0;
};

struct EvalReport {
  std::vector<WorldInfo> worlds;
  std::vector<Trial> trials;
  std::vector<TrialResult> results;      // trial order, then policy order
  std::vector<PolicySummary> summaries;  // policy order
  int resumed = 0;                       // results loaded from out_dir instead of run
  std::string run_key;
  // {"policies": {name: summary}, "trials": [{trial..., "results": {policy: result without
  //  trajectory}}], "worlds": [...], "seed": first world seed, "run": key}
  nlohmann::json ToJson() const;
};

// Runs every trial of every world with every policy. Throws std::invalid_argument for bad
// options (no worlds, no policies, duplicate policy names, jobs < 1) and rethrows the first
// error of a worker (a factory that cannot load its model, a file that cannot be written),
// after the other workers stopped.
EvalReport Evaluate(const std::vector<PolicySpec>& policies, const EvalOptions& options);

// The trajectory plot of one trial: the map around the path, the path, every result's true
// trajectory in its policy's colour, the start, the subgoals, the goal with its reach radius,
// and a marker where a failed trial ended. `map`/`georef` from World::MapImage. Throws
// std::runtime_error when the PNG cannot be written.
void PlotTrial(const std::filesystem::path& png, const cv::Mat& map, const sim::MapGeoRef& georef,
               const Trial& trial, const std::vector<const TrialResult*>& results,
               double reach_radius_m = 5);

}  // namespace erz::eval
