// The MBRA forward model and objective (nav/unicycle.h): vectorized over the batch and the steps
// (cumulative sums rather than a loop), so one autograd graph covers the whole rollout.
#include "nav/unicycle.h"

#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace erz::nav {
namespace {

namespace idx = torch::indexing;

constexpr int64_t kPast = 6;
constexpr int64_t kNew = 8;

std::string ShapeString(const torch::Tensor& t) {
  if (!t.defined()) return "undefined";
  std::ostringstream s;
  s << t.sizes();
  return s.str();
}

std::string ExpectedString(const std::vector<int64_t>& dims) {
  std::ostringstream s;
  s << "[";
  for (size_t i = 0; i < dims.size(); ++i) {
    if (i) s << ", ";
    s << dims[i];
  }
  s << "]";
  return s.str();
}

// Throws std::invalid_argument unless `t` is defined with exactly `dims` (-1: any size).
void CheckShape(const char* where, const char* name, const torch::Tensor& t,
                const std::vector<int64_t>& dims) {
  bool ok = t.defined() && t.dim() == static_cast<int64_t>(dims.size());
  for (size_t i = 0; ok && i < dims.size(); ++i) ok = dims[i] < 0 || t.size(i) == dims[i];
  if (!ok) {
    throw std::invalid_argument(std::string(where) + ": " + name + " must be " +
                                ExpectedString(dims) + ", got " + ShapeString(t));
  }
}

void CheckFloating(const char* where, const char* name, const torch::Tensor& t) {
  if (!t.defined() || !t.is_floating_point()) {
    throw std::invalid_argument(std::string(where) + ": " + name +
                                " must be a floating-point tensor");
  }
}

// sin(x) / x, exact and with finite gradients everywhere (x = 0 included). Below the threshold
// the Taylor series (error x^8 / 362880) is used; the other branch divides by a safe 1 so that
// torch::where's gradient through the unused side is 0, never NaN.
torch::Tensor Sinc(const torch::Tensor& x) {
  const double threshold = x.scalar_type() == torch::kDouble ? 0.02 : 0.1;
  const torch::Tensor small = x.abs() < threshold;
  const torch::Tensor safe_x = torch::where(small, torch::ones_like(x), x);
  const torch::Tensor x2 = x * x;
  const torch::Tensor series = 1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0));
  return torch::where(small, series, torch::sin(safe_x) / safe_x);
}

// Mean over samples with keep = true of per-sample values [B]; 0 when none is kept.
torch::Tensor MaskedMean(const torch::Tensor& per_sample, const torch::Tensor& keep) {
  const torch::Tensor kept = torch::where(keep, per_sample, torch::zeros_like(per_sample));
  const torch::Tensor count = keep.sum().clamp_min(1).to(per_sample.scalar_type());
  return kept.sum() / count;
}

// Replaces the rows of masked samples by zeros (so NaN or huge values there cannot reach the
// loss or its gradients) and converts to the loss's dtype.
torch::Tensor KeepRows(const torch::Tensor& t, const torch::Tensor& keep,
                       const torch::TensorOptions& options) {
  const torch::Tensor x = t.to(options);
  std::vector<int64_t> shape(static_cast<size_t>(x.dim()), 1);
  shape[0] = x.size(0);
  const torch::Tensor k = keep.reshape(shape);
  return torch::where(k, x, torch::zeros_like(x));
}

// SE(2) matrices with the translation column scaled: [..., 3, 3].
torch::Tensor ScaledMatrices(const torch::Tensor& poses, double translation_scale) {
  torch::Tensor m = PoseMatrices(poses);
  const torch::Tensor scale = torch::tensor({1.0, 1.0, translation_scale}, poses.options());
  return m * scale;  // broadcasts over the last (column) dimension
}

}  // namespace

torch::Tensor IntegrateUnicycle(const torch::Tensor& v, const torch::Tensor& w, double dt) {
  constexpr const char* kWhere = "IntegrateUnicycle";
  CheckFloating(kWhere, "v", v);
  CheckShape(kWhere, "v", v, {-1, -1});
  CheckShape(kWhere, "w", w, {v.size(0), v.size(1)});
  if (!(dt > 0)) throw std::invalid_argument("IntegrateUnicycle: dt must be positive");
  const torch::Tensor wv = w.to(v.options());
  const torch::Tensor dtheta = wv * dt;
  const torch::Tensor theta = torch::cumsum(dtheta, 1);
  // Heading at the start of each step (exclusive cumulative sum), plus half the step's turn.
  const torch::Tensor mid = theta - 0.5 * dtheta;
  const torch::Tensor d = v * dt * Sinc(0.5 * dtheta);
  const torch::Tensor x = torch::cumsum(d * torch::cos(mid), 1);
  const torch::Tensor y = torch::cumsum(d * torch::sin(mid), 1);
  return torch::stack({x, y, theta}, 2);
}

torch::Tensor RolloutWithDelay(const torch::Tensor& past_v, const torch::Tensor& past_w,
                               const torch::Tensor& delay, const torch::Tensor& v,
                               const torch::Tensor& w, double dt) {
  constexpr const char* kWhere = "RolloutWithDelay";
  CheckFloating(kWhere, "v", v);
  CheckShape(kWhere, "v", v, {-1, kNew});
  const int64_t b = v.size(0);
  CheckShape(kWhere, "w", w, {b, kNew});
  CheckShape(kWhere, "past_v", past_v, {b, kPast});
  CheckShape(kWhere, "past_w", past_w, {b, kPast});
  CheckShape(kWhere, "delay", delay, {b});
  const torch::Tensor delay_d = delay.to(torch::kDouble);
  // Written as !(in range) so that NaN is rejected too.
  if (b > 0 && !(delay_d.min().item<double>() >= 0 && delay_d.max().item<double>() <= kPast)) {
    throw std::invalid_argument(std::string(kWhere) + ": delay must be in [0, 6], got " +
                                std::to_string(delay_d.min().item<double>()) + " .. " +
                                std::to_string(delay_d.max().item<double>()));
  }
  const torch::Tensor step = torch::arange(kPast, delay_d.options());
  // Past commands come oldest first; the delay's L commands are the newest L (sent, not yet
  // executed), so slot i is kept when i >= 6 - L.
  const torch::Tensor keep =
      (step.unsqueeze(0) >= (kPast - delay_d).unsqueeze(1)).to(v.options());
  const torch::Tensor all_v = torch::cat({past_v.to(v.options()) * keep, v}, 1);
  const torch::Tensor all_w = torch::cat({past_w.to(v.options()) * keep, w.to(v.options())}, 1);
  return IntegrateUnicycle(all_v, all_w, dt);
}

torch::Tensor PoseMatrices(const torch::Tensor& poses) {
  if (!poses.defined() || poses.dim() < 1 || poses.size(-1) != 3) {
    throw std::invalid_argument("PoseMatrices: poses must be [..., 3], got " + ShapeString(poses));
  }
  const torch::Tensor x = poses.select(-1, 0), y = poses.select(-1, 1);
  const torch::Tensor c = torch::cos(poses.select(-1, 2)), s = torch::sin(poses.select(-1, 2));
  const torch::Tensor zero = torch::zeros_like(x), one = torch::ones_like(x);
  const torch::Tensor r0 = torch::stack({c, -s, x}, -1);
  const torch::Tensor r1 = torch::stack({s, c, y}, -1);
  const torch::Tensor r2 = torch::stack({zero, zero, one}, -1);
  return torch::stack({r0, r1, r2}, -2);
}

MbraLossTerms MbraLoss(const MbraLossInputs& in, const MbraLossWeights& weights, double dt) {
  constexpr const char* kWhere = "MbraLoss";
  CheckFloating(kWhere, "v", in.v);
  CheckShape(kWhere, "v", in.v, {-1, kNew});
  const int64_t b = in.v.size(0);
  CheckShape(kWhere, "w", in.w, {b, kNew});
  CheckShape(kWhere, "past_v", in.past_v, {b, kPast});
  CheckShape(kWhere, "past_w", in.past_w, {b, kPast});
  CheckShape(kWhere, "delay", in.delay, {b});
  CheckShape(kWhere, "goal", in.goal, {b, 3});
  CheckShape(kWhere, "mask", in.mask, {b});
  CheckShape(kWhere, "dist_pred", in.dist_pred, {b, 1});
  CheckShape(kWhere, "dist_target", in.dist_target, {b});
  CheckShape(kWhere, "robot_radius", in.robot_radius, {b});
  const bool have_points = in.points.defined() || in.point_weight.defined();
  if (have_points) {
    CheckShape(kWhere, "points", in.points, {b, -1, 3});
    CheckShape(kWhere, "point_weight", in.point_weight, {b, in.points.size(1)});
  }

  const torch::TensorOptions opt = in.v.options();
  const torch::Tensor keep = in.mask.to(torch::kDouble) > 0;
  const torch::Tensor v = KeepRows(in.v, keep, opt), w = KeepRows(in.w, keep, opt);
  const torch::Tensor poses =
      RolloutWithDelay(KeepRows(in.past_v, keep, opt), KeepRows(in.past_w, keep, opt),
                       in.delay.to(torch::kDouble) * keep, v, w, dt);  // [B, 14, 3]
  const torch::Tensor new_poses = poses.index({idx::Slice(), idx::Slice(kPast), idx::Slice()});

  MbraLossTerms t;
  // Goal terms: 3x3 matrices, translation scaled.
  const torch::Tensor goal_m =
      ScaledMatrices(KeepRows(in.goal, keep, opt), weights.translation_scale);       // [B, 3, 3]
  const torch::Tensor new_m = ScaledMatrices(new_poses, weights.translation_scale);  // [B,8,3,3]
  const torch::Tensor sq = (new_m - goal_m.unsqueeze(1)).pow(2);
  t.goal_final = MaskedMean(sq.select(1, kNew - 1).mean({1, 2}), keep);
  t.goal_all = MaskedMean(sq.mean({1, 2, 3}), keep);

  // Smoothness over consecutive new commands, v and w together.
  const torch::Tensor a = torch::stack({v, w}, 2);  // [B, 8, 2]
  const torch::Tensor da =
      a.index({idx::Slice(), idx::Slice(1)}) - a.index({idx::Slice(), idx::Slice(idx::None, -1)});
  t.smooth = MaskedMean(da.pow(2).mean({1, 2}), keep);

  // Collision with the obstacle points in the height band.
  if (have_points && in.points.size(1) > 0) {
    const torch::Tensor pts = KeepRows(in.points, keep, opt);       // [B, P, 3]
    const torch::Tensor pw = KeepRows(in.point_weight, keep, opt);  // [B, P]
    const torch::Tensor z = pts.select(2, 2);
    const torch::Tensor in_band =
        ((z >= weights.height_min_m) & (z <= weights.height_max_m)).to(opt);
    const torch::Tensor p_xy = pts.index({idx::Slice(), idx::Slice(), idx::Slice(0, 2)});
    const torch::Tensor q_xy = new_poses.index({idx::Slice(), idx::Slice(), idx::Slice(0, 2)});
    // [B, 8, P] distances; clamped inside the sqrt so a point exactly on a pose stays finite.
    const torch::Tensor d2 = (q_xy.unsqueeze(2) - p_xy.unsqueeze(1)).pow(2).sum(3);
    const torch::Tensor dist = torch::sqrt(d2.clamp_min(1e-12));
    const torch::Tensor radius = KeepRows(in.robot_radius, keep, opt).reshape({b, 1, 1});
    const torch::Tensor pen = torch::relu(radius - dist).pow(2) * (pw * in_band).unsqueeze(1);
    t.collision = weights.collision_scale * MaskedMean(pen.sum(2).mean(1), keep);
  } else {
    t.collision = torch::zeros({}, opt);
  }

  const torch::Tensor dist_err =
      KeepRows(in.dist_pred, keep, opt).select(1, 0) - KeepRows(in.dist_target, keep, opt);
  t.dist = MaskedMean(dist_err.pow(2), keep);

  t.total = weights.goal_final * t.goal_final + weights.goal_all * t.goal_all +
            weights.smooth * t.smooth + weights.collision * t.collision + weights.dist * t.dist;
  return t;
}

torch::Tensor ImitationLoss(const torch::Tensor& predicted, const torch::Tensor& label,
                            const torch::Tensor& mask) {
  constexpr const char* kWhere = "ImitationLoss";
  CheckFloating(kWhere, "predicted", predicted);
  if (predicted.dim() < 1) {
    throw std::invalid_argument("ImitationLoss: predicted must be [B, ...], got a scalar");
  }
  if (!label.defined() || label.sizes() != predicted.sizes()) {
    throw std::invalid_argument("ImitationLoss: label must have predicted's shape " +
                                ShapeString(predicted) + ", got " + ShapeString(label));
  }
  const int64_t b = predicted.size(0);
  CheckShape(kWhere, "mask", mask, {b});
  int64_t per_sample_numel = 1;
  for (int64_t i = 1; i < predicted.dim(); ++i) per_sample_numel *= predicted.size(i);
  if (per_sample_numel == 0) {
    throw std::invalid_argument("ImitationLoss: predicted has no values per sample: " +
                                ShapeString(predicted));
  }
  const torch::Tensor keep = mask.to(torch::kDouble) > 0;
  const torch::TensorOptions opt = predicted.options();
  const torch::Tensor diff = KeepRows(predicted, keep, opt) - KeepRows(label, keep, opt);
  return MaskedMean(diff.pow(2).reshape({b, per_sample_numel}).mean(1), keep);
}

}  // namespace erz::nav
