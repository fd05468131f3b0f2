// LogoNav as the edge agent's driving policy (nav/policy.h): the inputs built exactly as the
// LogoNav data set builds them (dataset.h), on the CPU in inference mode, the outputs in metres.
// With the per-frame cache (the default) a step encodes only the frames it has not seen (at 3 Hz
// with 0.3 s spacing, the newest) and runs the decoder on the cached tokens.
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <deque>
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
  LogoNavPolicy(LogoNavNet net, const ModelManifest& manifest, const LogoNavPolicyOptions& options)
      : net_(std::move(net)),
        id_(manifest.id),
        options_(options),
        goal_unit_m_(NumberOr(manifest.normalization, "goal_unit_m", kGoalUnitM)),
        label_unit_m_(NumberOr(manifest.normalization, "label_unit_m", kLabelUnitM)),
        obs_(torch::empty({1, 3 * kContextFrames, kImageSize, kImageSize}, torch::kFloat32)),
        goal_(torch::empty({1, 4}, torch::kFloat32)),
        obs_tokens_(torch::empty({1, kContextFrames, net_->config().d_model}, torch::kFloat32)) {
    SetThreads();
    if (options_.warm_up) WarmUp();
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
    float* goal = goal_.data_ptr<float>();
    goal[0] = static_cast<float>(input.goal_x_m / goal_unit_m_);
    goal[1] = static_cast<float>(input.goal_y_m / goal_unit_m_);
    goal[2] = static_cast<float>(std::cos(input.goal_heading_rad));
    goal[3] = static_cast<float>(std::sin(input.goal_heading_rad));
    torch::Tensor out;
    {
      c10::InferenceMode inference;
      if (options_.cache_frames) {
        out = LogoNavActionsFromRaw(net_->RawActionsFromTokens(CachedTokens(input), goal_));
      } else {
        // Frames oldest first on the channels, each CHW RGB normalized (dataset.cc's PutContext).
        for (int j = 0; j < kContextFrames; ++j) {
          Normalize(*input.frames[static_cast<std::size_t>(j)],
                    obs_.data_ptr<float>() + j * 3 * kPlane);
        }
        out = net_->forward(obs_, goal_);
      }
      out = out.contiguous();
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

  void Prefetch(const Frame96Pixels& frame) override {
    if (!options_.cache_frames) return;
    SetThreads();
    c10::InferenceMode inference;
    Entry& e = FindOrAdd(frame);
    if (!e.token(Role::kContext, net_->RolesDiffer()).defined()) {
      Encode({&e}, Role::kContext);
    } else {
      ++stats_.reused;
    }
    Evict();
  }

  void Reset() override { cache_.clear(); }

  FrameCacheStats cache_stats() const override {
    FrameCacheStats s = stats_;
    s.entries = cache_.size();
    return s;
  }

 private:
  using Role = FrameRole;

  // One frame seen before: its pixels (the key) and its tokens [d] per role (undefined until
  // computed). Without RolesDiffer both roles are the one token `context`.
  struct Entry {
    Frame96Pixels pixels;
    torch::Tensor context, newest;
    torch::Tensor& token(Role role, bool roles_differ) {
      return role == Role::kNewest && roles_differ ? newest : context;
    }
  };

  void SetThreads() const {
    if (options_.threads > 0 && at::get_num_threads() != options_.threads) {
      at::set_num_threads(options_.threads);
    }
  }

  void Normalize(const Frame96Pixels& frame, float* out) const {
    for (int c = 0; c < 3; ++c) {
      const float* lut = norm_.value[c];
      const std::uint8_t* s = frame.data() + c * kPlane;
      float* d = out + c * kPlane;
      for (std::int64_t i = 0; i < kPlane; ++i) d[i] = lut[s[i]];
    }
  }

  Entry& FindOrAdd(const Frame96Pixels& frame) {
    // Newest first: a context's frames are the recent ones.
    for (auto it = cache_.rbegin(); it != cache_.rend(); ++it) {
      if (std::memcmp((*it)->pixels.data(), frame.data(), frame.size()) == 0) return **it;
    }
    cache_.push_back(std::make_unique<Entry>());
    cache_.back()->pixels = frame;
    return *cache_.back();
  }

  // Encodes the entries' frames in `role` as one batch and stores the tokens.
  void Encode(const std::vector<Entry*>& entries, Role role) {
    if (entries.empty()) return;
    const auto n = static_cast<std::int64_t>(entries.size());
    torch::Tensor batch = torch::empty({n, 3, kImageSize, kImageSize}, torch::kFloat32);
    for (std::int64_t i = 0; i < n; ++i) {
      Normalize(entries[static_cast<std::size_t>(i)]->pixels,
                batch.data_ptr<float>() + i * 3 * kPlane);
    }
    const torch::Tensor tokens = net_->FrameTokens(batch, role);
    const bool differ = net_->RolesDiffer();
    for (std::int64_t i = 0; i < n; ++i) {
      entries[static_cast<std::size_t>(i)]->token(role, differ) = tokens[i];
    }
    stats_.encoded += static_cast<std::uint64_t>(n);
  }

  // The six tokens [1, 6, d], encoding only the frames (per role) not seen before: the misses
  // of each role in one batch, as LogoNavNet::forward batches them.
  torch::Tensor CachedTokens(const PolicyInput& input) {
    const bool differ = net_->RolesDiffer();
    std::array<Entry*, kContextFrames> slots{};
    std::vector<Entry*> missing_context, missing_newest;
    for (int k = 0; k < kContextFrames; ++k) {
      Entry& e = FindOrAdd(*input.frames[static_cast<std::size_t>(k)]);
      slots[static_cast<std::size_t>(k)] = &e;
      const Role role = k == kContextFrames - 1 ? Role::kNewest : Role::kContext;
      std::vector<Entry*>& missing =
          role == Role::kNewest && differ ? missing_newest : missing_context;
      if (e.token(role, differ).defined() ||
          std::find(missing.begin(), missing.end(), &e) != missing.end()) {
        ++stats_.reused;
      } else {
        missing.push_back(&e);
      }
    }
    Encode(missing_context, Role::kContext);
    Encode(missing_newest, Role::kNewest);
    for (int k = 0; k < kContextFrames; ++k) {
      const Role role = k == kContextFrames - 1 ? Role::kNewest : Role::kContext;
      obs_tokens_[0][k].copy_(slots[static_cast<std::size_t>(k)]->token(role, differ));
    }
    Evict();
    return obs_tokens_;
  }

  void Evict() {
    while (cache_.size() > kFrameCacheEntries) cache_.pop_front();
  }

  // A step on zero inputs through the path Predict takes: libtorch's first-call allocations
  // and kernel choices happen here, not in the first control step.
  void WarmUp() {
    c10::InferenceMode inference;
    obs_.zero_();
    goal_.zero_();
    if (options_.cache_frames) {
      const torch::Tensor frames = torch::zeros({kContextFrames, 3, kImageSize, kImageSize});
      const torch::Tensor older = net_->FrameTokens(frames.slice(0, 0, kContextFrames - 1),
                                                    Role::kContext);
      const torch::Tensor newest = net_->FrameTokens(frames.slice(0, 0, 1), Role::kNewest);
      net_->FrameTokens(frames.slice(0, 0, 1), Role::kContext);
      obs_tokens_[0].slice(0, 0, kContextFrames - 1).copy_(older);
      obs_tokens_[0][kContextFrames - 1].copy_(newest[0]);
      net_->RawActionsFromTokens(obs_tokens_, goal_);
    } else {
      net_->forward(obs_, goal_);
    }
  }

  LogoNavNet net_;
  std::string id_;
  LogoNavPolicyOptions options_;
  double goal_unit_m_, label_unit_m_;
  NormTable norm_;
  torch::Tensor obs_, goal_, obs_tokens_;  // reused input buffers
  std::deque<std::unique_ptr<Entry>> cache_;  // oldest first
  FrameCacheStats stats_;
};

}  // namespace

std::unique_ptr<WaypointPolicy> LoadLogoNavPolicy(const std::string& model_store_data_dir,
                                                  const std::string& model_id, int threads) {
  LogoNavPolicyOptions options;
  options.threads = threads;
  return LoadLogoNavPolicy(model_store_data_dir, model_id, options);
}

std::unique_ptr<WaypointPolicy> LoadLogoNavPolicy(const std::string& model_store_data_dir,
                                                  const std::string& model_id,
                                                  const LogoNavPolicyOptions& options) {
  if (options.threads < 0) {
    throw std::invalid_argument("LoadLogoNavPolicy: threads must be >= 0, got " +
                                std::to_string(options.threads));
  }
  const ModelStore models(model_store_data_dir);
  const ModelManifest manifest = models.Read(model_id);  // out_of_range / invalid_argument
  if (manifest.kind != "logonav") {
    throw std::invalid_argument("model '" + model_id + "' is a " + manifest.kind +
                                " model, not logonav");
  }
  CheckNormalization(manifest);
  LogoNavNet net = LoadLogoNav(models, model_id, torch::kCPU);  // eval mode, sha256 checked
  return std::make_unique<LogoNavPolicy>(std::move(net), manifest, options);
}

}  // namespace erz::nav
