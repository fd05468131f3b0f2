// The MBRA forward model f and its objective J_mbl (shared/reference/mbra-logonav.md), in torch,
// differentiable end to end.
//
// Forward model: exact unicycle integration in the robot frame at t (x forward, y left, theta
// counter-clockwise), one step of dt per command, in the sinc form
//   dx = v dt sinc(w dt / 2) cos(theta + w dt / 2),  dy = v dt sinc(w dt / 2) sin(...),
//   dtheta = w dt,
// with a series for small |w dt| so that values and gradients are exact and finite at w = 0:
// sinc(x) = 1 - x^2/6 + x^4/120 - x^6/5040 below |x| = 0.02 (double) or 0.1 (float), where its
// error is below the dtype's rounding, and sin(x)/x above (a safe denominator keeps the unused
// branch's gradient finite). All math runs in v's dtype (float or double); other inputs are
// converted to it.
// The commands integrated are the 6 past ones (oldest first) with only the newest `delay` of
// them kept (the delay L: the paper's a_{-L}..a_{-1}, commands already sent and still to be
// executed; the older ones are zeroed, so they move nothing) followed by the 8 new ones: 14
// poses. The last 8 are the poses the new commands reach.
#pragma once

#include <torch/torch.h>

namespace erz::nav {

// v, w: [B, T] (m/s, rad/s), floating point, same shape. Returns [B, T, 3] poses (x, y, theta)
// after each step, starting at the identity (pose k is reached after commands 0..k). theta is not
// wrapped (it stays differentiable and continuous). Throws std::invalid_argument on bad shapes.
torch::Tensor IntegrateUnicycle(const torch::Tensor& v, const torch::Tensor& w, double dt);

// The MBRA rollout: past_v, past_w [B, 6] (oldest first); delay [B] (integer-valued steps 0..6,
// any dtype; past command i is kept when i >= 6 - delay); v, w [B, 8]. Returns [B, 14, 3]. Throws
// std::invalid_argument on bad shapes or a delay outside [0, 6].
torch::Tensor RolloutWithDelay(const torch::Tensor& past_v, const torch::Tensor& past_w,
                               const torch::Tensor& delay, const torch::Tensor& v,
                               const torch::Tensor& w, double dt);

// poses [..., 3] -> SE(2) matrices [..., 3, 3]: [cos -sin x; sin cos y; 0 0 1].
torch::Tensor PoseMatrices(const torch::Tensor& poses);

struct MbraLossWeights {
  double goal_final = 4.0;         // MSE(final pose, goal)
  double goal_all = 0.4;           // MSE(each of the 8 new poses, goal)
  double smooth = 0.5;             // MSE(a_i, a_{i+1}) over the 8 new commands (v and w)
  double collision = 10.0;         // collision term (below), 0 when no points
  double dist = 0.001;             // MSE(distance head, steps to goal)
  double translation_scale = 2.0;  // poses compared as 3x3 matrices, translation column x2
  double collision_scale = 2000.0;
  double height_min_m = 0.0, height_max_m = 0.3;  // points in this band above ground count
};

struct MbraLossInputs {
  torch::Tensor v, w;            // [B, 8] predicted
  torch::Tensor past_v, past_w;  // [B, 6]
  torch::Tensor delay;           // [B]
  torch::Tensor goal;            // [B, 3] goal pose (x, y, theta) in the robot frame at t
  torch::Tensor mask;            // [B] 1 = use the sample (|dx|, |dy| <= 5 m), 0 = masked out
  torch::Tensor dist_pred;       // [B, 1]
  torch::Tensor dist_target;     // [B] steps to the goal
  torch::Tensor robot_radius;    // [B] m
  // Optional (undefined tensor: no collision term): obstacle points in the robot frame at t
  // [B, P, 3] (x forward, y left, z up from the ground) with point_weight [B, P] (the points'
  // area weight; 0 for padding).
  torch::Tensor points, point_weight;
};

struct MbraLossTerms {
  torch::Tensor total;  // scalar, weighted sum (what is minimized)
  torch::Tensor goal_final, goal_all, smooth, collision, dist;  // unweighted scalars
};

// J_mbl. Every term is a per-sample value averaged over the unmasked samples (mask > 0; 0 when
// none); masked samples change neither the loss nor any gradient (their inputs are replaced by
// zeros before use, so even NaN there is harmless). Per sample:
//   goal_final: mean over the 9 entries of (M(pose_13) - M(goal))^2, M = PoseMatrices with the
//               translation column times translation_scale;
//   goal_all:   the same, averaged over the 8 new poses (rollout poses 6..13);
//   smooth:     mean over the 7 consecutive pairs and (v, w) of (a_{i+1} - a_i)^2;
//   collision:  collision_scale * mean over the 8 new poses of
//               sum over points with height_min_m <= z <= height_max_m of
//               relu(radius - |p_xy - pose_xy|)^2 * weight
//               (|.| is computed as sqrt(max(d^2, 1e-12)) so a point exactly on a pose has a
//               finite, zero gradient w.r.t. the distance); 0 without points;
//   dist:       (dist_pred[:, 0] - dist_target)^2.
// total = sum of weight * term. Throws std::invalid_argument naming the input on a missing
// tensor, inconsistent shapes, a non-floating v, or only one of points / point_weight given.
MbraLossTerms MbraLoss(const MbraLossInputs& in, const MbraLossWeights& weights = {},
                       double dt = 1.0 / 3.0);

// J_il for LogoNav: plain MSE between predicted [B, 8, 4] and label [B, 8, 4] (any trailing shape,
// the same for both) over samples with mask [B] > 0: per-sample mean of squared differences,
// averaged over unmasked samples (0 when none; masked samples get no gradient). Throws
// std::invalid_argument on inconsistent shapes.
torch::Tensor ImitationLoss(const torch::Tensor& predicted, const torch::Tensor& label,
                            const torch::Tensor& mask);

}  // namespace erz::nav
