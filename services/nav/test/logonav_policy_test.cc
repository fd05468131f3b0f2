// Tests of the LogoNav driving policy (nav/policy.h, logonav_policy.cc) on a small randomly
// initialized checkpoint: metres out, the same numbers as a direct network forward on the
// training-path inputs, and refusals.
#include <gtest/gtest.h>
#include <torch/torch.h>
#include <unistd.h>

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
  template <typename Net>
  std::string Publish(const std::string& kind) {
    torch::manual_seed(5);
    Net net(NetConfig::For(NetSize::kSmall));
    if constexpr (std::is_same_v<Net, LogoNavNet>) {
      // A training-mode pass gives BatchNorm running statistics of real-sized activations.
      net->train();
      torch::NoGradGuard no_grad;
      net->forward(torch::randn({4, 18, 96, 96}), torch::randn({4, 4}));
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
