// Training and relabeling data from stored episodes (never from simulator truth).
//
// An episode is usable once its pipeline has run (filter, smooth, labels at the current
// versions). For it, EpisodeData holds, for its labeled frames (one sample per label):
//  - the front frames decoded to 96x96 RGB (uint8), JPEG blobs or HLS-segment blobs alike
//    (each segment blob decoded once, sequentially), cached under EpisodeLoadOptions::cache_dir
//    (the trainer passes DIR/cache/frames96) as <episode>-<hash of the frame index>.bin so that
//    a second load decodes nothing (the cache is rebuilt when missing or unreadable; writes go
//    through a temp file and rename). Kept: the camera's frames inside a filtered segment, and
//    those outside one that a label's context can reach (up to 5 * 0.3 + 0.1 s before it);
//  - the EKF pose (smooth stage) at each frame time, by pipeline::InterpolatePose;
//  - the raw commands (filtered 10 Hz grid, scaled by the labels stage's LabelParams max speeds)
//    per segment;
//  - its labels (pipeline::Label: raw and ekf; MBRA labels added by the caller).
// Context: the current frame and 5 earlier ones spaced 0.3 s, oldest first (for each slot the
// nearest frame of the same segment within 0.1 s of its time, else the latest frame at or
// before that time, any segment; a sample with no frame at all for a slot is skipped).
//
// Goal frames: for k steps (of 1/3 s) ahead of a label at t, the frame of the label's segment
// nearest t + k/3 within 1/6 s, later than t, with t + k/3 not past the segment's last grid
// time, and with an EKF pose at both frames; other k are not drawn.
// MBRA samples: a labeled frame at t with a goal k in 1..8 steps ahead (drawn uniformly among
// the valid k per epoch: a goal 8 actions can reach; the release keeps its goals within about
// 2.9 s and relabels 2.4 s ahead, we relabel 8 steps = 2.67 s ahead, the labels' horizon);
// goal pose = inv(T_ekf(t)) * T_ekf(t_g), t_g the goal frame's time (the pose where the goal
// image was taken); goal image = that frame; masked when |dx| or |dy| > 5 m; radius uniform
// [0, 1] m. Past commands and delay (SamplingOptions::relabel_context): with that probability
// exactly what relabeling feeds (delay 0, v kRelabelPastV, w kRelabelPastW), otherwise a delay
// uniform in {1..4} and 6 random commands uniform in [0, max_v] x [-max_w, max_w], used both as
// the network's input and in the rollout. The ride's own commands are never an input: an
// under-trained network cannot lean on a signal that relabeling then fakes, it must read the
// images (the release feeds its previous predictions for the same reason).
// LogoNav samples: a labeled frame at t with a goal k in 1..100 steps ahead (as above),
// goal pose [x / 0.25, y / 0.25, cos, sin] of inv(T_ekf(t)) * T_ekf(t_g), label = the chosen
// labeling's 8 poses in label units (x / 0.125, y / 0.125, cos theta, sin theta).
// Both kinds (SamplingOptions): turn oversampling (with probability turn_oversample a sample is
// replaced by one drawn uniformly among the turning samples: those whose EKF label turns more
// than kTurnYawRad over its 8 steps, as the release redraws for a yaw change above 0.4 rad) and
// left-right mirroring (probability mirror: every image flipped horizontally, y, yaw and w
// negated in the goal, the past commands, the label and the collision points).
// Labels without a frame (label_frame -1) or without a full context or a valid goal are not
// samples.
//
// Everything is deterministic given the seed (own Fisher-Yates and uniform draws over
// std::mt19937_64 streams seeded by rnd::MixSeed, so not tied to a standard library's
// distributions). Splits are by episode. Images are normalized as networks.h's NormalizeImages
// (ImageNet mean/std of [0, 1] RGB), written straight from the uint8 frames into the batch.
// Thread safety: a dataset's Batch may run on several threads at once when its DepthSource
// allows it (the datasets themselves are read-only after construction).
#pragma once

#include <torch/torch.h>

#include <array>
#include <bitset>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "common/se2.h"
#include "nav/depth.h"
#include "nav/networks.h"
#include "pipeline/labels.h"
#include "storage/store.h"

namespace erz::nav {

inline constexpr int kMbraMaxGoalSteps = 8;
inline constexpr int kLogoNavMaxGoalSteps = 100;
inline constexpr double kContextSpacingS = 0.3;
inline constexpr double kMaxGoalOffsetM = 5.0;  // MBRA samples beyond this are masked
inline constexpr double kTurnYawRad = 0.4;      // a "turning" sample (turn oversampling)
// What relabeling feeds MBRA (the release's annotation inputs): a 0.3 m robot, no delay, past
// commands at 0.5 m/s straight ahead.
inline constexpr double kRelabelRadiusM = 0.3;
inline constexpr double kRelabelDelaySteps = 0;
inline constexpr double kRelabelPastV = 0.5;
inline constexpr double kRelabelPastW = 0.0;

// How samples are drawn (see above). The defaults are what training uses.
struct SamplingOptions {
  double turn_oversample = 0.5;  // [0, 1]
  double mirror = 0.5;           // [0, 1]
  double relabel_context = 0.5;  // [0, 1], MBRA only
  // The range of MBRA's random past commands (its output range).
  double max_linear_mps = 0.5, max_angular_rps = 1.0;
  // Throws std::invalid_argument naming a value outside its range.
  void Validate() const;
};
struct EpisodeData {
  std::string episode_id;
  // One entry per labeled frame, sorted by time (pipeline::Label order).
  std::vector<pipeline::Label> labels;
  // Every front frame of the episode kept for context/goals, sorted by time.
  std::vector<double> frame_t;
  std::vector<int> frame_segment;  // the filtered segment the frame falls in, -1 outside
  torch::Tensor frames;            // [F, 3, 96, 96] uint8
  std::vector<std::optional<Pose2>> frame_pose;  // EKF pose at each frame time
  // Raw commands on the filtered 10 Hz grid, per segment: t, v (m/s), w (rad/s).
  struct Commands {
    std::vector<double> t, v, w;
  };
  std::vector<Commands> commands;  // by segment index
  // For each label: index into frame_t of its frame (the label's own frame); -1 when it has
  // none (a frame-less episode's grid labels).
  std::vector<int> label_frame;
  bool frames_from_cache = false;  // LoadEpisodeData read the frames from the cache
  // The embodiment's nominal top speeds the commands were scaled with (the labels stage's
  // LabelParams).
  double max_linear_mps = 0.9, max_angular_rps = 1.6;
};

struct EpisodeLoadOptions {
  std::filesystem::path cache_dir;  // the folder of the cache files (created); empty: no cache
  // Called with (frames decoded, frames total) while decoding (not at all when the frames come
  // from the cache); may be empty.
  std::function<void(std::int64_t, std::int64_t)> progress;
};

// Loads an episode's data. Throws storage::NotFoundError when the episode or a stage output is
// missing (naming which), std::runtime_error when a frame cannot be decoded (naming its seq) or
// the cache cannot be written (naming the path).
EpisodeData LoadEpisodeData(storage::Store& store, const std::string& episode_id,
                            const EpisodeLoadOptions& options = {});

// Episodes split by id into (train, validation), deterministic given the seed and independent
// of the input order (duplicates dropped; both lists sorted): round(fraction * n) episodes go to
// validation, at least 1 when the fraction is > 0 and there are 2 or more, and never all of
// them. Throws std::invalid_argument for a fraction outside [0, 1) or an empty id.
struct Split {
  std::vector<std::string> train, validation;
};
Split SplitEpisodes(std::vector<std::string> episode_ids, double validation_fraction,
                    std::uint64_t seed);

// A batch of MBRA samples, tensors on CPU (float32 unless said).
struct MbraBatch {
  torch::Tensor obs;             // [B, 18, 96, 96] normalized
  torch::Tensor goal_img;        // [B, 3, 96, 96] normalized
  torch::Tensor robot_size;      // [B, 1, 1]
  torch::Tensor delay;           // [B, 1, 1]
  torch::Tensor vel_past;        // [B, 12, 1]
  torch::Tensor past_v, past_w;  // [B, 6]
  torch::Tensor goal;            // [B, 3] (x, y, theta)
  torch::Tensor mask;            // [B] 1 or 0
  torch::Tensor dist_target;     // [B] goal steps k
  // [B, P, 3], [B, P] for the label's frame (robot frame at t); P = the most points of a
  // sample in the batch (at least 1), padding with weight 0; undefined when no depth source.
  torch::Tensor points, point_weight;
};

// A batch for LogoNav (training) or for relabeling.
struct LogoNavBatch {
  torch::Tensor obs;        // [B, 18, 96, 96] normalized
  torch::Tensor goal_pose;  // [B, 4]
  torch::Tensor label;      // [B, 8, 4]
  torch::Tensor mask;       // [B] (all 1: every sample counts)
};

struct SampleRef {
  int episode = 0;  // index into the dataset's episodes
  int label = 0;    // index into its labels
  int goal_steps = 0;
  bool mirrored = false;
  bool relabel_context = false;  // MBRA: the past commands and delay are relabeling's
};

class MbraDataset {
 public:
  // `depth` may be null (no collision points). The episodes must outlive the dataset. Throws
  // std::invalid_argument for a null or inconsistent EpisodeData (sizes, frames tensor not
  // uint8 [F, 3, 96, 96]), naming the episode.
  MbraDataset(std::vector<const EpisodeData*> episodes, std::uint64_t seed,
              DepthSource* depth = nullptr, SamplingOptions sampling = {});
  std::int64_t size() const;  // samples: labeled frames with a context and a goal (one goal per
                              // frame per epoch, drawn from the seed and the epoch)
  // Sample indices of an epoch, shuffled deterministically.
  std::vector<std::int64_t> EpochOrder(int epoch) const;
  // Throws std::invalid_argument for no indices or one out of [0, size()).
  MbraBatch Batch(const std::vector<std::int64_t>& indices, int epoch) const;
  SampleRef Sample(std::int64_t index, int epoch) const;  // what Batch uses for it

 private:
  std::vector<const EpisodeData*> episodes_;
  std::uint64_t seed_;
  DepthSource* depth_;
  std::vector<std::pair<int, int>> frames_;            // (episode, label) with at least one goal
  std::vector<std::bitset<kMbraMaxGoalSteps>> goals_;  // valid k - 1, per frames_ entry
  SamplingOptions sampling_;
  std::vector<std::int64_t> turning_;  // frames_ entries whose EKF label turns > kTurnYawRad
};

// Labeling to imitate.
// ekf_paper: the paper-style EKF's labels (pipeline/labels.h), beside ours.
enum class LabelSource { kRaw, kEkf, kMbra, kEkfPaper };
// raw|ekf|ekf_paper|mbra; throws invalid_argument
LabelSource ParseLabelSource(const std::string& name);
std::string LabelSourceName(LabelSource source);

class LogoNavDataset {
 public:
  // For kMbra, `mbra` gives per episode (same order) the MBRA labeling, aligned with
  // EpisodeData::labels (same length; a nullopt entry = frame not relabeled, skipped); it is
  // ignored for the other sources. Throws std::invalid_argument as MbraDataset's, and for kMbra
  // when `mbra` does not match the episodes.
  LogoNavDataset(std::vector<const EpisodeData*> episodes, LabelSource source, std::uint64_t seed,
                 std::vector<std::vector<std::optional<pipeline::ActionLabel>>> mbra = {},
                 SamplingOptions sampling = {});
  std::int64_t size() const;
  std::vector<std::int64_t> EpochOrder(int epoch) const;
  // Throws std::invalid_argument for no indices or one out of [0, size()).
  LogoNavBatch Batch(const std::vector<std::int64_t>& indices, int epoch) const;
  SampleRef Sample(std::int64_t index, int epoch) const;

 private:
  std::vector<const EpisodeData*> episodes_;
  LabelSource source_;
  std::uint64_t seed_;
  std::vector<std::vector<std::optional<pipeline::ActionLabel>>> mbra_;
  std::vector<std::pair<int, int>> frames_;
  std::vector<std::bitset<kLogoNavMaxGoalSteps>> goals_;
  SamplingOptions sampling_;
  std::vector<std::int64_t> turning_;
};

// Inputs for relabeling label `label` of an episode: obs of its frame, goal image = the frame
// nearest t + 8/3 s (the labels' horizon; a goal frame as above, 8 steps, no pose needed); the
// caller adds radius 0.3, delay 0, past commands v 0.5 and w 0 (as the release annotates).
// nullopt when the label has no frame or context, or no goal frame in its segment. Throws
// std::invalid_argument for a label index out of range.
struct RelabelInput {
  torch::Tensor obs;       // [18, 96, 96] normalized
  torch::Tensor goal_img;  // [3, 96, 96] normalized
};
std::optional<RelabelInput> MakeRelabelInput(const EpisodeData& episode, int label);
// The frames MakeRelabelInput reads for label `label`: its context (frame indices, oldest
// first) and its goal frame; nullopt where MakeRelabelInput gives nullopt. Throws as it.
struct RelabelFrames {
  std::array<int, 6> context{};
  int goal = -1;
};
std::optional<RelabelFrames> RelabelFramesOf(const EpisodeData& episode, int label);
// Frame `frame` of the episode normalized (as the samples are) into out[3 * 96 * 96].
// Throws std::invalid_argument for a frame index out of range.
void PutNormalizedFrame(const EpisodeData& episode, int frame, float* out);
// The same values channels-last: pixel p's three channels at out[p * stride + 0, 1, 2]. stride 3
// fills one frame of a channels-last [N, 3, 96, 96] batch; 6 with out + 3 for the second frame
// fills a [N, 6, 96, 96] pair. Throws std::invalid_argument for a frame out of range or a
// stride < 3.
void PutNormalizedFrameChannelsLast(const EpisodeData& episode, int frame, float* out,
                                    int stride);
// The frame at half resolution, channels-last (48 * 48 * 3 floats): each value the mean of a
// 2 x 2 block of the normalized frame, summed as avg_pool2d does (equal to it bit for bit), in
// one pass over the bytes. Throws std::invalid_argument for a frame out of range.
void PutHalfResNormalizedFrameChannelsLast(const EpisodeData& episode, int frame, float* out);

// The obs tensor [18, 96, 96] (normalized) for the context ending at frame index `frame`, or
// nullopt when a context slot has no frame. Used by datasets, relabeling and the edge agent.
// Throws std::invalid_argument for a frame index out of range.
std::optional<torch::Tensor> ContextObs(const EpisodeData& episode, int frame);
// The frame indices of that context, oldest first (the last is `frame`).
std::optional<std::array<int, 6>> ContextFrames(const EpisodeData& episode, int frame);
// The goal frame k steps ahead of label `label` (see "Goal frames" above), or -1.
int GoalFrame(const EpisodeData& episode, int label, int k);

}  // namespace erz::nav
