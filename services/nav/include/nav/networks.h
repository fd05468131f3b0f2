// The MBRA relabeler and the LogoNav policy (shared/reference/mbra-logonav.md), in two sizes of
// one code:
//  - paper: EfficientNet-B0 image encoders (TF-"same" padding, BN eps 1e-3 momentum 0.01,
//    swish, squeeze-excite, drop-connect 0.2), d_model 1024, 4 pre-norm GELU encoder layers with
//    4 heads and feed-forward 4096, dropout 0.1. Parameter and buffer names and shapes are the
//    authors' release (services/nav/test/data/release-state-dicts.json), unused ones included
//    (`decoder.sa_layer.*`, each encoder's `_fc`), so their state_dicts load by name. The
//    state_dict order is the release's too.
//  - small: the same token layout, decoder and heads with a 4-layer strided CNN encoder
//    (conv{0..3}: 5x5/3x3/3x3/3x3, stride 2 each, 16/32/64/encoder_features channels, no bias,
//    each + bn{0..3} (BatchNorm2d, torch defaults) + ReLU; then either a global average pool ->
//    128 features (models trained before spatial features) or, with NetConfig::spatial,
//    reduce (1x1 conv to 32, no bias) + bn_reduce + ReLU + adaptive average pool to 3x3 ->
//    288 features; 96 px -> 6x6 after conv3), d_model 128, 4 heads, feed-forward 512: trainable on two CPU
//    cores. Names: obs_encoder.conv0.weight, obs_encoder.bn0.{weight,bias,running_*,...}.
//
// Inputs (both networks): obs [B, 18, 96, 96] float, 6 RGB frames oldest -> newest stacked on
// channels, each ImageNet-normalized (NormalizeImages). Every frame goes through the same
// obs_encoder (3 input channels; the 6 frames of a batch are encoded as one batch of 6B images,
// frame-major, as the release does, which matters for BatchNorm in training), then (paper only)
// dropout 0.2 on the pooled features, then compress_obs_enc -> one token each.
//
// MBRA tokens (21): 6 obs, 1 goal (goal_encoder on cat(newest obs frame, goal image), 6 channels,
// then compress_goal_enc), robot radius, delay, 12 past commands (6 v then 6 w); each scalar is
// repeated to a d_model-wide token (small with packed_scalars: the 14 scalars are one token,
// pack_scalars = Linear(14, d), so 8 tokens). LogoNav tokens (7): 6 obs, 1 goal = local_goal.0 (Linear(4,
// d)) of p_g = [x / 0.25, y / 0.25, cos dpsi, sin dpsi] (robot frame, x forward, y left).
// Decoder: + sinusoidal positions (buffer decoder.positional_encoding.pos_enc [1, T, d]),
// decoder.sa_decoder.layers.{0..L-1}, flatten, decoder.output_layers.{0..4}, ReLU after each:
//   paper: (T*d) -> 1024 -> 256 -> 128 -> 64 -> 32
//   small: (T*d) -> 256 -> 128 -> 64 -> 32 -> 32   (index 4 is Linear(32, 32))
// No final LayerNorm. Each encoder layer is pre-norm: x += drop(attn(norm1 x)); x +=
// drop(linear2(drop(gelu(linear1(norm2 x))))), with attention-weight dropout too (torch's
// TransformerEncoderLayer). decoder.sa_layer is an unused template layer (the release keeps it);
// as in torch's nn.TransformerEncoder, the used layers start as copies of it.
// Heads: action_predictor.0 = Linear(32, 32); MBRA: a = sigmoid, v = max_v a[:, 0:8],
// w = max_w 2 (a[:, 8:16] - 0.5), a[:, 16:32] unused (max_v / max_w: NetConfig's range, the
// release's 0.5 / 1.0 for paper); dist_predictor.0 = Linear(32, 1), no activation.
// LogoNav: the 32 outputs are [8, 4] = (dx, dy, c, s) per step; xy are summed cumulatively over
// the steps, (c, s) L2-normalized (eps 1e-12).
//
// Modes: the standard torch ones, net->train() / net->eval(). Training mode enables dropout,
// drop-connect (paper) and BatchNorm batch statistics; use eval() for inference. Eval mode
// without gradients (c10::InferenceMode or torch::NoGradGuard) also takes inference-only
// shortcuts, with the same outputs within float rounding (1e-5 in the tests): batch norm folded
// into the convolution before it, EfficientNet's activations channels-last, and each encoder
// layer on the CPU op by op on our kernels (src/inference_kernels.h: the attention in one pass,
// linear layers of at most 16 rows, a robot's batch of one, reading the weights once at memory
// speed, and of more rows through oneDNN's sgemm), the half-resolution context frames' average
// pool on our kernel; on a GPU as PyTorch's fused kernel (at::_transformer_encoder_layer_fwd,
// nn.TransformerEncoderLayer's own fast path). Eval mode with gradients runs op by op on
// torch's ops.
//
// Thread safety: a module is used by one thread at a time (torch's rule).
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>
#include <torch/torch.h>

namespace erz::nav {

inline constexpr int kContextFrames = 6;  // current + 5 earlier
inline constexpr int kImageSize = 96;
inline constexpr int kActionSteps = 8;   // N, at 3 Hz
inline constexpr int kPastCommands = 6;  // MBRA's past (v, w) commands
inline constexpr double kStepDtS = 1.0 / 3.0;
// The release's MBRA output range (v in [0, 0.5] m/s, w in [-1, 1] rad/s): what `paper` keeps so
// that the release's weights keep their meaning. A trained small MBRA takes its range from the
// embodiment instead (NetConfig::max_linear_mps / max_angular_rps, set by training).
inline constexpr double kMaxLinearMps = 0.5;
inline constexpr double kMaxAngularRps = 1.0;
inline constexpr double kGoalUnitM = 0.25;     // LogoNav goal position unit
inline constexpr double kLabelUnitM = 0.125;   // LogoNav label (output) position unit
inline constexpr int kMbraTokens = kContextFrames + 1 + 2 + 2 * kPastCommands;  // 21
inline constexpr int kMbraPackedTokens = kContextFrames + 1 + 1;                 // 8
inline constexpr int kLogoNavTokens = kContextFrames + 1;                       // 7

enum class NetSize { kSmall, kPaper };
std::string_view NetSizeName(NetSize size);   // "small" | "paper"
NetSize ParseNetSize(std::string_view name);  // throws std::invalid_argument

struct NetConfig {
  NetSize size = NetSize::kSmall;
  int d_model = 128;
  int heads = 4;
  int layers = 4;
  int feed_forward = 512;
  double dropout = 0.1;
  int encoder_features = 128;  // 1280 for EfficientNet-B0 (the only value paper accepts)
  // MBRA's output range: v = max_linear_mps * sigmoid, w = max_angular_rps * (2 sigmoid - 1).
  // paper: the release's 0.5 / 1.0; training sets it from the embodiment for small.
  double max_linear_mps = kMaxLinearMps;
  double max_angular_rps = kMaxAngularRps;
  // small only. spatial: after conv3, a 1x1 conv to kSpatialChannels + BN + ReLU and an
  // adaptive average pool to a 3x3 grid, flattened (kSpatialChannels * 9 features), instead of
  // the global average pool, which threw away the image layout that carries yaw and
  // translation. half_res_context: the context frames older than the newest go through the
  // encoder at 48x48 (2x2 average pool first), a quarter of the cost; the newest frame (and
  // MBRA's goal pair) stay at 96x96. Both are on for NetConfig::For(kSmall); a stored config
  // without the keys (models trained before them) reads as off.
  // small only: MBRA's 14 scalar inputs (radius, delay, 12 past commands) as one token
  // (pack_scalars = Linear(14, d) of them) instead of 14 d-wide repeated tokens: 8 tokens, a
  // transformer 2.6x cheaper. Off when a stored config lacks the key.
  bool spatial = false;
  bool half_res_context = false;
  bool packed_scalars = false;
  static NetConfig For(NetSize size);
  // Throws std::invalid_argument naming the field: non-positive sizes, d_model not divisible by
  // heads, dropout outside [0, 1), paper with encoder_features != 1280.
  void Validate() const;
  // {"size", "d_model", "heads", "layers", "feed_forward", "dropout", "encoder_features",
  //  "max_linear_mps", "max_angular_rps", "spatial", "half_res_context", "packed_scalars"}.
  nlohmann::json ToJson() const;
  // "size" defaults to "small"; missing fields take NetConfig::For(size)'s values; unknown keys
  // are ignored (a manifest's architecture object carries more). Throws std::invalid_argument
  // naming a field of the wrong type or an invalid value (Validate).
  static NetConfig FromJson(const nlohmann::json& j);
  // Features per image out of the encoder (before compress_*): encoder_features, or
  // kSpatialChannels * 9 with spatial.
  int EncoderOutputFeatures() const;
};
inline constexpr int kSpatialChannels = 32;

// Images [B, 3k, H, W] float in [0, 1] -> ImageNet mean (0.485, 0.456, 0.406) / std (0.229,
// 0.224, 0.225) normalized, per 3-channel group. Throws std::invalid_argument for another shape
// or a non-floating dtype.
torch::Tensor NormalizeImages(const torch::Tensor& images01);

// Which encoding a context frame gets (the split forwards below): with
// NetConfig::half_res_context the context frames (all but the newest) are encoded at half
// resolution; otherwise both roles are the same encoding.
enum class FrameRole { kContext, kNewest };

struct MbraOutput {
  torch::Tensor v;     // [B, 8] m/s in [0, max_linear_mps]
  torch::Tensor w;     // [B, 8] rad/s in [-max_angular_rps, max_angular_rps]
  torch::Tensor dist;  // [B, 1] predicted steps to the goal
};

class MbraNetImpl : public torch::nn::Module {
 public:
  // Throws std::invalid_argument for an invalid config (NetConfig::Validate).
  explicit MbraNetImpl(const NetConfig& config);
  // obs [B, 18, 96, 96], goal_img [B, 3, 96, 96] (both normalized), robot_size [B, 1, 1] (m),
  // delay [B, 1, 1] (steps, as float), vel_past [B, 12, 1] (6 v then 6 w). The release's
  // signature. Throws std::invalid_argument on wrong shapes, a batch size that differs between
  // inputs, or non-floating inputs (naming the input).
  MbraOutput forward(const torch::Tensor& obs, const torch::Tensor& goal_img,
                     const torch::Tensor& robot_size, const torch::Tensor& delay,
                     const torch::Tensor& vel_past);

  // forward split in three for callers that see each frame in several samples (relabeling an
  // episode): the same operations, so forward(obs, goal_img, ...) ==
  // ForwardFromTokens(tokens, GoalTokens(cat(newest frame of obs, goal_img)), ...) where
  // tokens[:, k] = ObsTokens(frame k of obs, k == 5 ? kNewest : kContext), up to float
  // rounding of batching. Throw std::invalid_argument on wrong shapes.
  bool RolesDiffer() const { return config_.half_res_context; }
  // frames [N, 3, 96, 96] normalized -> [N, d_model] (after compress_obs_enc). With
  // RolesDiffer(), kContext frames may come at half resolution already, [N, 3, 48, 48]: the 2 x 2
  // average of the normalized frames (what ObsTokens would compute from the 96 x 96 ones).
  torch::Tensor ObsTokens(const torch::Tensor& frames, FrameRole role);
  // newest_and_goal [N, 6, 96, 96] (the newest obs frame, then the goal image) -> [N, d_model].
  torch::Tensor GoalTokens(const torch::Tensor& newest_and_goal);
  // obs_tokens [B, 6, d_model] (oldest first), goal_tokens [B, d_model], the rest as forward.
  MbraOutput ForwardFromTokens(const torch::Tensor& obs_tokens, const torch::Tensor& goal_tokens,
                               const torch::Tensor& robot_size, const torch::Tensor& delay,
                               const torch::Tensor& vel_past);
  const NetConfig& config() const { return config_; }

 private:
  NetConfig config_;
  // tokens -> outputs, inputs checked by the caller
  MbraOutput Decode(const torch::Tensor& obs_tokens, const torch::Tensor& goal_tokens,
                    const torch::Tensor& robot_size, const torch::Tensor& delay,
                    const torch::Tensor& vel_past);
  // submodules registered under the release's names (obs_encoder, goal_encoder,
  // compress_obs_enc, compress_goal_enc, decoder, action_predictor, dist_predictor)
  struct Parts;
  std::shared_ptr<Parts> parts_;
};
TORCH_MODULE(MbraNet);

class LogoNavNetImpl : public torch::nn::Module {
 public:
  // Throws std::invalid_argument for an invalid config (NetConfig::Validate).
  explicit LogoNavNetImpl(const NetConfig& config);
  // obs [B, 18, 96, 96] normalized, goal_pose [B, 4] = [x/0.25, y/0.25, cos, sin].
  // Returns [B, 8, 4]: [..., :2] cumulative sums of the predicted xy steps (waypoints, in the
  // label unit, see LogoNav labels in dataset.h), [..., 2:] L2-normalized (cos, sin).
  // Throws std::invalid_argument on wrong shapes (naming the input).
  torch::Tensor forward(const torch::Tensor& obs, const torch::Tensor& goal_pose);
  // The head's output before the cumulative sum and the normalization, [B, 8, 4]:
  // forward(o, g) == LogoNavActionsFromRaw(raw_actions(o, g)) (for debugging and tests).
  torch::Tensor raw_actions(const torch::Tensor& obs, const torch::Tensor& goal_pose);

  // forward split in two for callers that see each frame in several steps (the driving
  // policy's per-frame cache): the same operations as forward, so
  //   forward(obs, g) == LogoNavActionsFromRaw(RawActionsFromTokens(tokens, g))
  // where tokens[:, k] = FrameTokens(frame k of obs, k == 5 ? kNewest : kContext), up to float
  // rounding of batching (equal within 1e-5 in the tests).
  bool RolesDiffer() const { return config_.half_res_context; }
  // frames [N, 3, 96, 96] normalized -> tokens [N, d_model] (after compress_obs_enc). Throws
  // std::invalid_argument on another shape.
  torch::Tensor FrameTokens(const torch::Tensor& frames, FrameRole role);
  // obs_tokens [B, 6, d_model] (oldest first), goal_pose [B, 4] -> raw [B, 8, 4] as
  // raw_actions. Throws std::invalid_argument on wrong shapes.
  torch::Tensor RawActionsFromTokens(const torch::Tensor& obs_tokens,
                                     const torch::Tensor& goal_pose);
  const NetConfig& config() const { return config_; }

 private:
  NetConfig config_;
  // obs_encoder, compress_obs_enc, decoder, action_predictor, local_goal (release order)
  struct Parts;
  std::shared_ptr<Parts> parts_;
};
TORCH_MODULE(LogoNavNet);

// [B, 8, 4] raw (dx, dy, c, s) -> (cumsum over steps of (dx, dy), (c, s) / max(|(c, s)|, 1e-12)).
torch::Tensor LogoNavActionsFromRaw(const torch::Tensor& raw);

// Parameter count (parameters only, not buffers).
std::int64_t CountParameters(const torch::nn::Module& module);

namespace internal {
// EfficientNet-B0's TF-"same" zero paddings (left, right, top, bottom), computed the release's
// way (Conv2dStaticSamePadding for image_size, each stage at ceil(size / stride)): element 0 is
// the stem, elements 1..16 the depthwise convs of _blocks.0..15.
std::vector<std::array<int, 4>> EfficientNetB0Paddings(int image_size);
}  // namespace internal

}  // namespace erz::nav
