// A diagnostic bound for MBRA relabeling (issue 12): for each labeled frame, the 8 actions
// optimized directly against J_mbl's EKF goal through the forward model, with no network.
//
// MBRA is trained to output, from images, the 8 (v, w) that minimize J_mbl's goal terms for the
// EKF goal pose. Fitting those 8 (v, w) per sample by gradient descent gives the labels that any
// relabeler trained on those goals can at best approach: scored against simulator truth, their
// error tells a learning problem (MBRA far from the fit) from a modelling problem (the fit itself
// far from the truth: EKF goals off, the unicycle or the bounds unable to represent the motion,
// or J_mbl's goal_all and smoothness terms pulling the poses away from the path).
//
// The objective per sample is J_mbl (nav/unicycle.h MbraLoss) with the goal terms and the
// smoothness term only: no collision points, no distance head, delay 0 (so the past commands
// move nothing), mask 1:
//   J = goal_final * mean_9(M(p_8) - M(g))^2 + goal_all * mean_k mean_9(M(p_k) - M(g))^2
//       + smooth * mean_{i, (v, w)} (a_{i+1} - a_i)^2,
// M = the SE(2) matrix with the translation column times translation_scale, p_k the pose
// after k exact unicycle steps of dt from the identity (the robot frame at t).
// The actions are bounded by construction: v = min_v + (max_v - min_v) * sigmoid(a),
// w = max_w * tanh(b), and (a, b) are optimized with Adam for a fixed number of iterations
// (learning rate cosine-decayed to 1%), batched over all samples at once (float64, CPU). The
// samples do not interact: each has its own parameters and Adam is per parameter, so a fit is
// the same alone or in a batch (up to floating-point reduction order). The start is the
// constant-curvature arc through the goal position with the goal's heading change, clipped
// inside the bounds. Deterministic: no random draws; the same inputs give the same result on
// the same thread count.
//
// Goals come from the EKF track (smooth stage), never from truth, exactly as MBRA's target:
// goal pose = inv(T_ekf(t)) * T_ekf(t_g), by default t_g the time of the goal frame 8 steps
// ahead (nav/dataset.h GoalFrame: the frame MBRA is given at relabel time, nearest t + 8/3 s);
// or t_g = t + 8/3 s exactly (the ekf label's last pose).
//
// Bounds: the diagnostic's default is v in [0, 1.2] m/s and w in [-2, 2] rad/s, wider than the
// paper's MBRA heads (v in [0, 0.5], w in [-1, 1], what networks.h's MBRA outputs): the ERZ's top
// speed is about 0.8-1.15 m/s and gamers turn in place faster than 1 rad/s, so the paper's range
// cannot represent part of what the rovers did. Pass 0.5 / 1.0 to see what the narrower range
// costs.
//
// The interface is torch-free (EpisodeData is only declared here), so that fleetctl includes it
// without libtorch's headers; it is implemented in erz_nav (ERZ_HAVE_TORCH builds only).
#pragma once

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "common/se2.h"
#include "pipeline/labels.h"
#include "storage/store.h"

namespace erz::nav {

struct EpisodeData;  // nav/dataset.h

// J_mbl's goal and smoothness weights; the defaults are MbraLossWeights' (nav/unicycle.h).
struct GoalFitWeights {
  double goal_final = 4.0;
  double goal_all = 0.4;
  double smooth = 0.5;
  double translation_scale = 2.0;
};

enum class GoalSource {
  kGoalFrame,  // T_ekf at the goal frame 8 steps ahead (what MBRA is trained and relabels on)
  kHorizon,    // T_ekf at exactly t + 8/3 s (the ekf label's last pose)
};
// "frame" | "horizon"; throws std::invalid_argument for anything else.
GoalSource ParseGoalSource(const std::string& name);
std::string GoalSourceName(GoalSource source);

struct GoalFitOptions {
  double min_v_mps = 0.0;
  double max_v_mps = 1.2;  // the rovers' top speed is about 0.8-1.15 m/s (see above)
  double max_w_rps = 2.0;  // w in [-max_w, max_w]
  int iterations = 300;
  double learning_rate = 0.1;  // Adam's, on the unbounded parameters (a, b); decayed to 1%
  GoalFitWeights weights;
  double dt_s = 1.0 / 3.0;  // the labels' step
  GoalSource goal = GoalSource::kGoalFrame;
  // Throws std::invalid_argument naming the first bad field (min_v >= max_v, max_w <= 0,
  // iterations < 1, learning_rate or dt_s <= 0, a negative weight, translation_scale <= 0).
  void Validate() const;
};

struct GoalFit {
  pipeline::ActionLabel action;  // the 8 fitted (v, w) and the poses they reach
  Pose2 goal;
  double residual_m = 0;            // |p_8 - goal| (position)
  double residual_heading_rad = 0;  // |wrap(theta_8 - goal theta)|
};

// Fits every goal (poses in the robot frame at t) at once. Returns one fit per goal, in order
// (none for no goals). The poses of each fit integrate its (v, w) with exact unicycle steps of
// dt_s (common/se2.h UnicycleStep), as relabeling builds MBRA's labels. Throws
// std::invalid_argument for bad options or a non-finite goal.
std::vector<GoalFit> FitActions(const std::vector<Pose2>& goals, const GoalFitOptions& options);

// The EKF goal of each label (same order as episode.labels; see "Goals" above): nullopt where
// the label has no frame or no goal frame with a pose (kGoalFrame) or no EKF pose at its own
// frame. Throws std::invalid_argument for inconsistent EpisodeData sizes.
std::vector<std::optional<Pose2>> GoalFitGoals(const EpisodeData& episode, GoalSource source);

// Per label of the episode (same order as episode.labels) the fitted labeling of its EKF goal,
// nullopt where it has no goal. Throws as Validate and GoalFitGoals.
std::vector<std::optional<pipeline::ActionLabel>> GoalFitLabels(const EpisodeData& episode,
                                                                const GoalFitOptions& options);

// Loads an episode (LoadEpisodeData with cache_dir, as training: pass DATA/cache/frames96) and
// fits its goals: the labels, and per label its goal and fit (nullopt without a goal).
struct EpisodeGoalFit {
  std::string episode_id;
  std::vector<pipeline::Label> labels;
  std::vector<std::optional<GoalFit>> fits;
  bool frames_from_cache = false;
  double seconds = 0;  // the fit alone, loading excluded
};
// Throws as LoadEpisodeData (storage::NotFoundError for a missing episode or stage output) and
// as Validate.
EpisodeGoalFit FitEpisodeGoals(storage::Store& store, const std::string& episode_id,
                               const std::filesystem::path& cache_dir,
                               const GoalFitOptions& options);

}  // namespace erz::nav
