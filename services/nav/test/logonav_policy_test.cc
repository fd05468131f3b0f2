// Tests of the LogoNav driving policy (nav/policy.h, logonav_policy.cc) on a small randomly
// initialized checkpoint: metres out, the same numbers as a direct network forward on the
// training-path inputs, the per-frame cache equal to the uncached forward, and refusals.
#include <gtest/gtest.h>
#include <torch/torch.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <random>
#include <stdexcept>
#include <string>

#include "nav/checkpoint.h"
#include "nav/dataset.h"
#include "nav/networks.h"
#include "nav/policy.h"

namespace erz::nav {
namespace {

namespace fs = std::filesystem;

class LogoNavPolicyTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("erz_logonav_policy_test_" + std::to_string(::getpid()) +
                                        "_" + std::to_string(std::random_device{}()));
    models_ = std::make_unique<ModelStore>(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  // sharpen: the output MLP's and the head's weights doubled. Untrained, that MLP shrinks its
  // input about 2x per layer and the waypoints hardly depend on the frames (a context one frame
  // later moves them by 2e-5 m); sharpened they do (about 25x more), so that a 1e-5 comparison
  // tells frames apart.
  template <typename Net>
  std::string Publish(const std::string& kind, std::uint64_t seed = 5, bool sharpen = false) {
    torch::manual_seed(seed);
    Net net(NetConfig::For(NetSize::kSmall));
    if constexpr (std::is_same_v<Net, LogoNavNet>) {
      // A training-mode pass gives BatchNorm running statistics of real-sized activations.
      net->train();
      torch::NoGradGuard no_grad;
      net->forward(torch::randn({4, 18, 96, 96}), torch::randn({4, 4}));
      for (auto& p : net->named_parameters()) {
        const std::string& name = p.key();
        if (sharpen && name.find("weight") != std::string::npos &&
            (name.find("output_layers") != std::string::npos ||
             name.find("action_predictor") != std::string::npos)) {
          p.value().mul_(2.0);
        }
      }
    }
    ModelManifest m;
    m.kind = kind;
    m.size = "small";
    m.architecture = {{"net", net->config().ToJson()}};
    m.normalization = {{"goal_unit_m", kGoalUnitM}, {"label_unit_m", kLabelUnitM}};
    const fs::path staged = models_->StagingDir();
    m = WriteCheckpoint(*net, m, staged);
    models_->Publish(staged, m.id);
    return m.id;
  }
  fs::path dir_;
  std::unique_ptr<ModelStore> models_;
};

std::array<Frame96Pixels, 6> RandomFrames(std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::array<Frame96Pixels, 6> frames;
  for (auto& f : frames) {
    for (auto& v : f) v = static_cast<std::uint8_t>(rng() & 0xff);
  }
  return frames;
}

PolicyInput Input(const std::array<Frame96Pixels, 6>& frames, double x, double y, double h) {
  PolicyInput in;
  for (int k = 0; k < 6; ++k) in.frames[k] = &frames[k];
  in.goal_x_m = x;
  in.goal_y_m = y;
  in.goal_heading_rad = h;
  return in;
}

TEST_F(LogoNavPolicyTest, PredictsWaypointsInMetresAsTheNetworkDoes) {
  const std::string id = Publish<LogoNavNet>("logonav");
  const auto policy = LoadLogoNavPolicy(dir_.string(), id, 1);
  EXPECT_EQ(policy->name(), "logonav");
  EXPECT_EQ(policy->version(), id);
  EXPECT_TRUE(policy->needs_frames());
  const auto frames = RandomFrames(11);
  const double gx = 3.0, gy = -1.5, gh = 0.4;
  const std::vector<Waypoint2> w = policy->Predict(Input(frames, gx, gy, gh));
  ASSERT_EQ(w.size(), 8u);
  for (const Waypoint2& p : w) {
    EXPECT_TRUE(std::isfinite(p.x_m) && std::isfinite(p.y_m) && std::isfinite(p.heading_rad));
  }
  // The training path: uint8 CHW frames / 255, NormalizeImages, goal / kGoalUnitM.
  std::vector<torch::Tensor> planes;
  for (const auto& f : frames) {
    planes.push_back(
        torch::from_blob(const_cast<std::uint8_t*>(f.data()), {3, 96, 96}, torch::kUInt8)
            .to(torch::kFloat32)
            .div(255.0));
  }
  const torch::Tensor obs = NormalizeImages(torch::cat(planes, 0).unsqueeze(0));
  const torch::Tensor goal =
      torch::tensor({{static_cast<float>(gx / kGoalUnitM), static_cast<float>(gy / kGoalUnitM),
                      static_cast<float>(std::cos(gh)), static_cast<float>(std::sin(gh))}});
  LogoNavNet net = LoadLogoNav(*models_, id, torch::kCPU);
  torch::NoGradGuard no_grad;
  const torch::Tensor out = net->forward(obs, goal);
  const auto a = out.accessor<float, 3>();
  double spread = 0;
  for (int k = 0; k < 8; ++k) {
    EXPECT_NEAR(w[k].x_m, a[0][k][0] * kLabelUnitM, 1e-5) << "step " << k;
    EXPECT_NEAR(w[k].y_m, a[0][k][1] * kLabelUnitM, 1e-5) << "step " << k;
    EXPECT_NEAR(w[k].heading_rad, std::atan2(a[0][k][3], a[0][k][2]), 1e-5) << "step " << k;
    spread += std::abs(w[k].x_m) + std::abs(w[k].y_m);
  }
  EXPECT_GT(spread, 0.0);
  // Deterministic, and the goal matters.
  const std::vector<Waypoint2> again = policy->Predict(Input(frames, gx, gy, gh));
  EXPECT_EQ(again[7].x_m, w[7].x_m);
  const std::vector<Waypoint2> other = policy->Predict(Input(frames, -8, 6, -2));
  EXPECT_NE(other[7].x_m, w[7].x_m);
}

void ExpectSameWaypoints(const std::vector<Waypoint2>& a, const std::vector<Waypoint2>& b,
                         const std::string& where) {
  ASSERT_EQ(a.size(), b.size()) << where;
  for (std::size_t k = 0; k < a.size(); ++k) {
    EXPECT_NEAR(a[k].x_m, b[k].x_m, 1e-5) << where << ", waypoint " << k;
    EXPECT_NEAR(a[k].y_m, b[k].y_m, 1e-5) << where << ", waypoint " << k;
    EXPECT_NEAR(a[k].heading_rad, b[k].heading_rad, 1e-5) << where << ", waypoint " << k;
  }
}

// A 10 Hz camera (frame i at tick i) and the 3 Hz steps of the mission runner (ticks 0, 4, 7,
// 10, 14, ...: 0.3 or 0.4 s apart), each step's context the frames 3 ticks (0.3 s) apart ending
// at its tick; the cached policy gets every tick's frame as the runner hands it (Prefetch).
TEST_F(LogoNavPolicyTest, CachedStepsEqualTheUncachedForwardAndInvalidate) {
  const std::string id = Publish<LogoNavNet>("logonav", 5, /*sharpen=*/true);
  LogoNavPolicyOptions uncached_options;
  uncached_options.cache_frames = false;
  const auto cached = LoadLogoNavPolicy(dir_.string(), id, LogoNavPolicyOptions{});
  const auto uncached = LoadLogoNavPolicy(dir_.string(), id, uncached_options);
  EXPECT_EQ(cached->cache_stats().encoded, 0u);  // the warm-up is not counted

  std::mt19937_64 rng(3);
  std::vector<Frame96Pixels> stream(80);
  for (auto& f : stream) {
    for (auto& v : f) v = static_cast<std::uint8_t>(rng() & 0xff);
  }
  const auto context = [&](int tick, std::array<Frame96Pixels, 6>& frames) {
    for (int k = 0; k < 6; ++k) frames[k] = stream[static_cast<std::size_t>(tick - 3 * (5 - k))];
  };
  std::array<Frame96Pixels, 6> frames;
  std::uint64_t last_encoded = 0, last_reused = 0;
  int steps = 0;
  const auto step = [&](int tick, const std::string& where) {
    const PolicyInput in = Input(frames, 4.0 - 0.1 * tick, 1.0, 0.05 * tick);
    ExpectSameWaypoints(cached->Predict(in), uncached->Predict(in), where);
    ++steps;
  };
  double next_run = 15;
  std::uint64_t ticks = 0;
  for (int tick = 15; tick < 45; ++tick, ++ticks) {
    cached->Prefetch(stream[static_cast<std::size_t>(tick)]);
    if (tick + 1e-9 < next_run) continue;
    next_run += 10.0 / 3.0;
    context(tick, frames);
    step(tick, "tick " + std::to_string(tick));
    const std::uint64_t encoded = cached->cache_stats().encoded;
    const std::uint64_t reused = cached->cache_stats().reused;
    if (tick >= 30) {
      // Once every context frame was prefetched: one encoding per tick (the newest frame at
      // context resolution) and, small's newest being full resolution, one per step; the five
      // older frames reused.
      EXPECT_EQ(encoded - last_encoded, ticks + 1) << "tick " << tick;
      EXPECT_EQ(reused - last_reused, 5u) << "tick " << tick;
    }
    last_encoded = encoded;
    last_reused = reused;
    ticks = 0;
  }
  EXPECT_LE(cached->cache_stats().entries, kFrameCacheEntries);
  EXPECT_GE(steps, 9);
  // The 1e-5 tolerance tells frames apart: a context one frame later moves the waypoints more.
  {
    std::array<Frame96Pixels, 6> shifted;
    context(44, frames);
    context(43, shifted);
    const std::vector<Waypoint2> a = uncached->Predict(Input(frames, 1, 1, 0));
    const std::vector<Waypoint2> b = uncached->Predict(Input(shifted, 1, 1, 0));
    double moved = 0;
    for (std::size_t k = 0; k < a.size(); ++k) {
      moved = std::max({moved, std::abs(a[k].x_m - b[k].x_m), std::abs(a[k].y_m - b[k].y_m)});
    }
    EXPECT_GT(moved, 1e-4);
  }

  // A frame dropped: slot 2 takes the neighbouring frame; slot 4 repeats slot 3's.
  context(44, frames);
  frames[2] = stream[38];
  frames[4] = frames[3];
  step(44, "dropped frames");
  // A gap: nothing seen for 2 s, so nothing cached matches.
  context(70, frames);
  step(70, "after a gap");
  // The same buffers refilled with other pixels must not hand back the old features.
  const PolicyInput in = Input(frames, 2, 0, 0);
  const std::vector<Waypoint2> before = cached->Predict(in);
  for (auto& f : frames) std::reverse(f.begin(), f.end());
  const std::vector<Waypoint2> refilled = cached->Predict(in);
  ExpectSameWaypoints(refilled, uncached->Predict(in), "refilled buffers");
  EXPECT_NE(refilled[7].x_m, before[7].x_m);
  // A new mission: the cache is emptied and fills again with the same results.
  cached->Reset();
  EXPECT_EQ(cached->cache_stats().entries, 0u);
  step(70, "after Reset");
  // A model swap: a policy of another model, its own cache, its own weights.
  const std::string other = Publish<LogoNavNet>("logonav", 6, /*sharpen=*/true);
  const auto swapped = LoadLogoNavPolicy(dir_.string(), other, LogoNavPolicyOptions{});
  const auto swapped_reference = LoadLogoNavPolicy(dir_.string(), other, uncached_options);
  const std::vector<Waypoint2> w = swapped->Predict(in);
  ExpectSameWaypoints(w, swapped_reference->Predict(in), "swapped model");
  EXPECT_NE(w[7].x_m, cached->Predict(in)[7].x_m);
}

TEST_F(LogoNavPolicyTest, RefusesOtherModelsAndBadInput) {
  const std::string mbra = Publish<MbraNet>("mbra");
  EXPECT_THROW(LoadLogoNavPolicy(dir_.string(), mbra, 1), std::invalid_argument);
  EXPECT_THROW(LoadLogoNavPolicy(dir_.string(), "logonav-small-000000000000", 1),
               std::out_of_range);
  const std::string id = Publish<LogoNavNet>("logonav");
  EXPECT_THROW(LoadLogoNavPolicy(dir_.string(), id, -1), std::invalid_argument);
  const auto policy = LoadLogoNavPolicy(dir_.string(), id, 0);
  const auto frames = RandomFrames(2);
  PolicyInput in = Input(frames, 1, 0, 0);
  in.frames[3] = nullptr;
  EXPECT_THROW(policy->Predict(in), std::invalid_argument);
  EXPECT_THROW(policy->Predict(Input(frames, std::nan(""), 0, 0)), std::invalid_argument);
}

}  // namespace
}  // namespace erz::nav
