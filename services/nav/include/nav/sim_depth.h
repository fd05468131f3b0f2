// The simulator's ground-truth depth as MBRA's depth source (nav/depth.h): for a simulated ride
// it re-renders the front camera's metric depth at the rover's true pose and back-projects it
// into obstacle points. It stands in for the paper's monocular depth network: training-time
// supervision of the relabeler's collision term only. Its points never become an input of a
// policy and never take part in scoring labels; real rides (no simulator metadata) get none.
//
// Per episode it reads, from the evaluation-only storage::EvalTruthStore under data_dir, the
// episode's info (erz-sim's ground_truth/<ride>.json, stored by the importer) and its truth
// samples. From the info:
//   world        "world": a full world JSON (sim::World::FromJson), else "world_seed" with
//                "world_options" (the world file's "options" keys: size_m, buildings, trees,
//                poles, benches, pedestrians; all optional) or, as erz-sim generate uses,
//                sim::WorldOptions' defaults. The world is regenerated with a coarse ground
//                raster (raster_m_per_px = 2): geometry does not depend on it, and depth never
//                looks at the ground texture.
//   camera       "cameras.front": width_px and height_px give the aspect ratio; hfov_deg,
//                height_m, forward_m, horizon_frac when present, else sim::CameraOptions'
//                defaults (what erz-sim uses). Rendered at SimDepthOptions::render_width_px wide,
//                the same field of view.
//   epoch_unix_s the ride's simulated time 0 (pedestrians move with it); default: the first
//                truth sample's time.
// The true pose at t is interpolated linearly between the truth samples around t (heading along
// the shorter arc); outside the samples there is no answer.
//
// What the depth holds: the world's static obstacles, its boundary hedge and its pedestrians at
// the frame's time. Not drawn: the fleet's other rovers (erz-sim generate's own videos do not
// show them either). Pixels that see the ground plane are dropped before back-projection (the
// simulator knows which they are; a real depth network would need a height threshold instead),
// so the height band selects the parts of obstacles from z_min_m to z_max_m above the ground.
//
// Caching: an episode's info and samples are read once per source; the last max_cached_worlds
// worlds (with their cameras) are kept. Cost on one core: a default-sized world with the coarse
// raster takes about 20 ms to build and its camera about 50 ms; then each PointsAt is one render,
// about 0.35 ms at 128x72 (0.12 ms at 64x36). Thread safety: PointsAt and name() may be called
// from several threads; one mutex serializes them (rendering included).
#pragma once

#include <filesystem>
#include <memory>

#include "nav/depth.h"

namespace erz::nav {

struct SimDepthOptions {
  int render_width_px = 128;  // depth image width; height keeps the ride's front aspect ratio
  double z_min_m = 0.0;       // height band of the points kept (above the ground)
  double z_max_m = 0.3;
  double max_depth_m = 8.0;  // farther pixels are dropped
  int max_points = 256;      // DepthToPoints' subsampling (weights keep the total area)
  int max_cached_worlds = 2;
};

// The source (name() "sim"). PointsAt(episode, t):
//   nullopt  the data dir has no eval_truth.db (it is not created), the episode has no info
//            (a real ride), no truth samples, or t lies outside them;
//   points   in the robot frame at t (nav/depth.h), possibly none (nothing in view).
// Throws std::invalid_argument from SimulatorDepth for bad options (render_width_px outside
// [8, 4096], z_min_m > z_max_m, non-positive max_depth_m, max_points or max_cached_worlds) and
// from PointsAt for a non-finite t; std::runtime_error from PointsAt, naming the episode and the
// field, for an info it cannot use (e.g. neither "world" nor "world_seed", a bad camera), again on
// every later call for that episode; storage errors as EvalTruthStore throws them.
std::unique_ptr<DepthSource> SimulatorDepth(const std::filesystem::path& data_dir,
                                            SimDepthOptions options = {});

}  // namespace erz::nav
