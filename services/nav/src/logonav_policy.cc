// LogoNav as the edge agent's driving policy (nav/policy.h): the inputs built exactly as the
// LogoNav data set builds them (dataset.h), one forward pass on the CPU, the outputs in metres.
#include <torch/torch.h>

#include <cmath>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "common/json_number.h"
#include "nav/checkpoint.h"
#include "nav/networks.h"
#include "nav/policy.h"

namespace erz::nav {
namespace {

static_assert(kFrameSide96 == kImageSize);
static_assert(kContextFrames == 6, "PolicyInput holds 6 frames");
constexpr std::int64_t kPlane = static_cast<std::int64_t>(kImageSize) * kImageSize;

// uint8 -> ImageNet-normalized float per channel, the same float expression as the data set's
// table (dataset.cc) and NormalizeImages: (v / 255 - mean) / std.
struct NormTable {
  float value[3][256];
  NormTable() {
    const float mean[3] = {0.485f, 0.456f, 0.406f}, std[3] = {0.229f, 0.224f, 0.225f};
    for (int c = 0; c < 3; ++c) {
      for (int v = 0; v < 256; ++v) {
        value[c][v] = (static_cast<float>(v) / 255.0f - mean[c]) / std[c];
      }
    }
  }
};

// The manifest's normalization must be what this code feeds (older models carry none).
void CheckNormalization(const ModelManifest& m) {
  const nlohmann::json& n = m.normalization;
  const auto fail = [&](const std::string& what) {
    throw std::invalid_argument("model '" + m.id + "': normalization " + what +
                                " differs from what the LogoNav policy feeds");
  };
  if (!n.is_object()) return;
  if (n.contains("image_mean") && n["image_mean"] != nlohmann::json({0.485, 0.456, 0.406})) {
    fail("image_mean");
  }
  if (n.contains("image_std") && n["image_std"] != nlohmann::json({0.229, 0.224, 0.225})) {
    fail("image_std");
  }
  if (NumberOr(n, "image_size", kImageSize) != kImageSize) fail("image_size");
  if (NumberOr(n, "context_frames", kContextFrames) != kContextFrames) fail("context_frames");
  if (NumberOr(n, "steps", kActionSteps) != kActionSteps) fail("steps");
  if (!(NumberOr(n, "goal_unit_m", kGoalUnitM) > 0)) fail("goal_unit_m");
  if (!(NumberOr(n, "label_unit_m", kLabelUnitM) > 0)) fail("label_unit_m");
}

class LogoNavPolicy : public WaypointPolicy {
 public:
  LogoNavPolicy(LogoNavNet net, const ModelManifest& manifest, int threads)
      : net_(std::move(net)),
        id_(manifest.id),
        threads_(threads),
        goal_unit_m_(NumberOr(manifest.normalization, "goal_unit_m", kGoalUnitM)),
        label_unit_m_(NumberOr(manifest.normalization, "label_unit_m", kLabelUnitM)),
        obs_(torch::empty({1, 3 * kContextFrames, kImageSize, kImageSize}, torch::kFloat32)),
        goal_(torch::empty({1, 4}, torch::kFloat32)) {
    SetThreads();
  }

  std::string name() const override { return "logonav"; }
  std::string version() const override { return id_; }
  bool needs_frames() const override { return true; }

  std::vector<Waypoint2> Predict(const PolicyInput& input) override {
    for (std::size_t k = 0; k < input.frames.size(); ++k) {
      if (input.frames[k] == nullptr) {
        throw std::invalid_argument("LogoNav policy: context frame " + std::to_string(k) +
                                    " is missing");
      }
    }
    if (!std::isfinite(input.goal_x_m) || !std::isfinite(input.goal_y_m) ||
        !std::isfinite(input.goal_heading_rad)) {
      throw std::invalid_argument("LogoNav policy: non-finite goal");
    }
    SetThreads();
    // Frames oldest first on the channels, each CHW RGB normalized (dataset.cc's PutContext).
    float* obs = obs_.data_ptr<float>();
    for (int j = 0; j < kContextFrames; ++j) {
      const std::uint8_t* src = input.frames[static_cast<std::size_t>(j)]->data();
      for (int c = 0; c < 3; ++c) {
        const float* lut = norm_.value[c];
        const std::uint8_t* s = src + c * kPlane;
        float* d = obs + (j * 3 + c) * kPlane;
        for (std::int64_t i = 0; i < kPlane; ++i) d[i] = lut[s[i]];
      }
    }
    float* goal = goal_.data_ptr<float>();
    goal[0] = static_cast<float>(input.goal_x_m / goal_unit_m_);
    goal[1] = static_cast<float>(input.goal_y_m / goal_unit_m_);
    goal[2] = static_cast<float>(std::cos(input.goal_heading_rad));
    goal[3] = static_cast<float>(std::sin(input.goal_heading_rad));
    torch::Tensor out;
    {
      torch::NoGradGuard no_grad;
      out = net_->forward(obs_, goal_).contiguous();
    }
    if (out.dim() != 3 || out.size(0) != 1 || out.size(1) != kActionSteps || out.size(2) != 4) {
      throw std::runtime_error("LogoNav policy: unexpected output shape");
    }
    const auto a = out.accessor<float, 3>();
    std::vector<Waypoint2> waypoints;
    waypoints.reserve(kActionSteps);
    for (int k = 0; k < kActionSteps; ++k) {
      const double x = a[0][k][0], y = a[0][k][1], c = a[0][k][2], s = a[0][k][3];
      if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(c) || !std::isfinite(s)) {
        throw std::runtime_error("LogoNav model '" + id_ + "' produced a non-finite waypoint " +
                                 std::to_string(k));
      }
      waypoints.push_back({x * label_unit_m_, y * label_unit_m_, std::atan2(s, c)});
    }
    return waypoints;
  }

 private:
  void SetThreads() const {
    if (threads_ > 0 && at::get_num_threads() != threads_) at::set_num_threads(threads_);
  }

  LogoNavNet net_;
  std::string id_;
  int threads_;
  double goal_unit_m_, label_unit_m_;
  NormTable norm_;
  torch::Tensor obs_, goal_;  // reused input buffers
};

}  // namespace

std::unique_ptr<WaypointPolicy> LoadLogoNavPolicy(const std::string& model_store_data_dir,
                                                  const std::string& model_id, int threads) {
  if (threads < 0) {
    throw std::invalid_argument("LoadLogoNavPolicy: threads must be >= 0, got " +
                                std::to_string(threads));
  }
  const ModelStore models(model_store_data_dir);
  const ModelManifest manifest = models.Read(model_id);  // out_of_range / invalid_argument
  if (manifest.kind != "logonav") {
    throw std::invalid_argument("model '" + model_id + "' is a " + manifest.kind +
                                " model, not logonav");
  }
  CheckNormalization(manifest);
  LogoNavNet net = LoadLogoNav(models, model_id, torch::kCPU);  // eval mode, sha256 checked
  return std::make_unique<LogoNavPolicy>(std::move(net), manifest, threads);
}

}  // namespace erz::nav
