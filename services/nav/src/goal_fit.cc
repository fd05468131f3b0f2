// The goal-fit diagnostic (nav/goal_fit.h): J_mbl's goal terms minimized over the 8 actions
// directly, batched over samples, through nav/unicycle.h's forward model and loss.
#include "nav/goal_fit.h"

#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <stdexcept>
#include <tuple>
#include <utility>

#include "nav/dataset.h"
#include "nav/unicycle.h"

namespace erz::nav {
namespace {

using Clock = std::chrono::steady_clock;
constexpr int kSteps = pipeline::kLabelSteps;

double Sinc(double x) { return std::abs(x) < 1e-6 ? 1.0 - x * x / 6.0 : std::sin(x) / x; }

// sigmoid^-1 and tanh^-1 of a value kept 2% of the range inside the bounds, so that the start
// has a usable gradient.
double Logit(double u) {
  u = std::clamp(u, 0.02, 0.98);
  return std::log(u / (1.0 - u));
}
double Atanh(double u) { return std::atanh(std::clamp(u, -0.98, 0.98)); }

}  // namespace

GoalSource ParseGoalSource(const std::string& name) {
  if (name == "frame") return GoalSource::kGoalFrame;
  if (name == "horizon") return GoalSource::kHorizon;
  throw std::invalid_argument("goal source must be frame or horizon, not '" + name + "'");
}

std::string GoalSourceName(GoalSource source) {
  return source == GoalSource::kGoalFrame ? "frame" : "horizon";
}

void GoalFitOptions::Validate() const {
  const auto fail = [](const std::string& what) {
    throw std::invalid_argument("GoalFitOptions: " + what);
  };
  if (!(std::isfinite(min_v_mps) && std::isfinite(max_v_mps) && min_v_mps < max_v_mps)) {
    fail("min_v_mps must be below max_v_mps (both finite)");
  }
  if (!(std::isfinite(max_w_rps) && max_w_rps > 0)) fail("max_w_rps must be > 0");
  if (iterations < 1) fail("iterations must be >= 1");
  if (!(learning_rate > 0 && std::isfinite(learning_rate))) fail("learning_rate must be > 0");
  if (!(dt_s > 0 && std::isfinite(dt_s))) fail("dt_s must be > 0");
  if (!(weights.goal_final >= 0 && weights.goal_all >= 0 && weights.smooth >= 0)) {
    fail("weights must be >= 0");
  }
  if (!(weights.translation_scale > 0)) fail("weights.translation_scale must be > 0");
}

std::vector<GoalFit> FitActions(const std::vector<Pose2>& goals, const GoalFitOptions& options) {
  options.Validate();
  for (std::size_t i = 0; i < goals.size(); ++i) {
    const Pose2& g = goals[i];
    if (!std::isfinite(g.x_m) || !std::isfinite(g.y_m) || !std::isfinite(g.theta_rad)) {
      throw std::invalid_argument("FitActions: goal " + std::to_string(i) + " is not finite");
    }
  }
  if (goals.empty()) return {};
  const auto n = static_cast<std::int64_t>(goals.size());
  const auto f64 = torch::TensorOptions().dtype(torch::kDouble);
  const double range_v = options.max_v_mps - options.min_v_mps;
  const double horizon_s = kSteps * options.dt_s;

  // Start: the constant (v, w) arc that turns by the goal's heading change and covers the
  // chord to the goal's position (exact when the goal lies on such an arc).
  torch::Tensor goal = torch::empty({n, 3}, f64);
  torch::Tensor a0 = torch::empty({n, kSteps}, f64), b0 = torch::empty({n, kSteps}, f64);
  {
    auto g = goal.accessor<double, 2>();
    auto a = a0.accessor<double, 2>();
    auto b = b0.accessor<double, 2>();
    for (std::int64_t i = 0; i < n; ++i) {
      const Pose2& p = goals[static_cast<std::size_t>(i)];
      const double theta = WrapAngle(p.theta_rad);
      g[i][0] = p.x_m;
      g[i][1] = p.y_m;
      g[i][2] = theta;
      const double v = std::hypot(p.x_m, p.y_m) / (horizon_s * Sinc(theta / 2));
      const double w = theta / horizon_s;
      for (int k = 0; k < kSteps; ++k) {
        a[i][k] = Logit((v - options.min_v_mps) / range_v);
        b[i][k] = Atanh(w / options.max_w_rps);
      }
    }
  }
  torch::Tensor a = a0.clone().requires_grad_(true);
  torch::Tensor b = b0.clone().requires_grad_(true);
  torch::optim::Adam adam({a, b}, torch::optim::AdamOptions(options.learning_rate));

  MbraLossWeights weights;
  weights.goal_final = options.weights.goal_final;
  weights.goal_all = options.weights.goal_all;
  weights.smooth = options.weights.smooth;
  weights.translation_scale = options.weights.translation_scale;
  weights.collision = 0;
  weights.dist = 0;
  MbraLossInputs in;
  in.past_v = torch::zeros({n, 6}, f64);
  in.past_w = torch::zeros({n, 6}, f64);
  in.delay = torch::zeros({n}, f64);
  in.goal = goal;
  in.mask = torch::ones({n}, f64);
  in.dist_pred = torch::zeros({n, 1}, f64);
  in.dist_target = torch::zeros({n}, f64);
  in.robot_radius = torch::zeros({n}, f64);
  const auto actions = [&](const torch::Tensor& pa, const torch::Tensor& pb) {
    return std::make_pair(options.min_v_mps + range_v * torch::sigmoid(pa),
                          options.max_w_rps * torch::tanh(pb));
  };
  for (int it = 0; it < options.iterations; ++it) {
    const double progress = static_cast<double>(it) / options.iterations;
    const double lr = options.learning_rate *
                      (0.01 + 0.99 * 0.5 * (1.0 + std::cos(std::numbers::pi * progress)));
    static_cast<torch::optim::AdamOptions&>(adam.param_groups()[0].options()).lr(lr);
    adam.zero_grad();
    std::tie(in.v, in.w) = actions(a, b);
    // MbraLoss is a mean over samples; times n, each sample's parameters see the gradient of
    // its own J (Adam is nearly scale-free, but its epsilon is not).
    const torch::Tensor loss = MbraLoss(in, weights, options.dt_s).total * static_cast<double>(n);
    loss.backward();
    adam.step();
  }

  torch::Tensor v, w;
  {
    torch::NoGradGuard no_grad;
    std::tie(v, w) = actions(a, b);
  }
  v = v.contiguous();
  w = w.contiguous();
  const double* pv = v.data_ptr<double>();
  const double* pw = w.data_ptr<double>();
  std::vector<GoalFit> fits(goals.size());
  for (std::int64_t i = 0; i < n; ++i) {
    GoalFit& f = fits[static_cast<std::size_t>(i)];
    f.goal = goals[static_cast<std::size_t>(i)];
    Pose2 pose;
    for (int k = 0; k < kSteps; ++k) {
      f.action.v_mps[k] = pv[i * kSteps + k];
      f.action.w_rps[k] = pw[i * kSteps + k];
      pose = pose * UnicycleStep(f.action.v_mps[k], f.action.w_rps[k], options.dt_s);
      f.action.poses[k] = pose;
    }
    f.residual_m = std::hypot(pose.x_m - f.goal.x_m, pose.y_m - f.goal.y_m);
    f.residual_heading_rad = std::abs(WrapAngle(pose.theta_rad - f.goal.theta_rad));
  }
  return fits;
}

std::vector<std::optional<Pose2>> GoalFitGoals(const EpisodeData& e, GoalSource source) {
  if (e.label_frame.size() != e.labels.size() || e.frame_pose.size() != e.frame_t.size()) {
    throw std::invalid_argument("GoalFitGoals(" + e.episode_id +
                                "): inconsistent EpisodeData (labels / label_frame or frame_t / "
                                "frame_pose sizes differ)");
  }
  std::vector<std::optional<Pose2>> goals(e.labels.size());
  for (std::size_t i = 0; i < e.labels.size(); ++i) {
    if (source == GoalSource::kHorizon) {
      goals[i] = e.labels[i].ekf.poses[kSteps - 1];
      continue;
    }
    const int f = e.label_frame[i];
    if (f < 0 || !e.frame_pose[static_cast<std::size_t>(f)]) continue;
    const int g = GoalFrame(e, static_cast<int>(i), kSteps);  // -1 unless both have a pose
    if (g < 0) continue;
    goals[i] = e.frame_pose[static_cast<std::size_t>(f)]->Inverse() *
               *e.frame_pose[static_cast<std::size_t>(g)];
  }
  return goals;
}

namespace {

// Fits the present goals; nullopt where there is none.
std::vector<std::optional<GoalFit>> FitPresent(const std::vector<std::optional<Pose2>>& goals,
                                               const GoalFitOptions& options) {
  std::vector<Pose2> present;
  for (const auto& g : goals) {
    if (g) present.push_back(*g);
  }
  std::vector<GoalFit> fits = FitActions(present, options);
  std::vector<std::optional<GoalFit>> out(goals.size());
  std::size_t j = 0;
  for (std::size_t i = 0; i < goals.size(); ++i) {
    if (goals[i]) out[i] = std::move(fits[j++]);
  }
  return out;
}

}  // namespace

std::vector<std::optional<pipeline::ActionLabel>> GoalFitLabels(const EpisodeData& episode,
                                                                const GoalFitOptions& options) {
  options.Validate();
  const std::vector<std::optional<GoalFit>> fits =
      FitPresent(GoalFitGoals(episode, options.goal), options);
  std::vector<std::optional<pipeline::ActionLabel>> labels(fits.size());
  for (std::size_t i = 0; i < fits.size(); ++i) {
    if (fits[i]) labels[i] = fits[i]->action;
  }
  return labels;
}

EpisodeGoalFit FitEpisodeGoals(storage::Store& store, const std::string& episode_id,
                               const std::filesystem::path& cache_dir,
                               const GoalFitOptions& options) {
  options.Validate();
  EpisodeData data = LoadEpisodeData(store, episode_id, {.cache_dir = cache_dir});
  const auto t0 = Clock::now();
  EpisodeGoalFit r;
  r.episode_id = episode_id;
  r.fits = FitPresent(GoalFitGoals(data, options.goal), options);
  r.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  r.labels = std::move(data.labels);
  r.frames_from_cache = data.frames_from_cache;
  return r;
}

}  // namespace erz::nav
