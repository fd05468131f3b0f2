// MBRA and LogoNav data sets from stored episodes (see nav/dataset.h).
#include "nav/dataset.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <set>
#include <stdexcept>
#include <unordered_map>

#include "common/random.h"
#include "frames.h"
#include "nav/networks.h"
#include "pipeline/stages.h"
#include "pipeline/table.h"

namespace erz::nav {
namespace {

static_assert(kContextFrames == 6, "ContextFrames returns std::array<int, 6>");
static_assert(kImageSize == internal::kFrameSide);

constexpr double kEps = 1e-6;
constexpr double kContextTolS = 0.1;
constexpr double kGoalTolS = kStepDtS / 2;
constexpr double kContextReachS = (kContextFrames - 1) * kContextSpacingS + kContextTolS;
constexpr std::int64_t kPlane = static_cast<std::int64_t>(kImageSize) * kImageSize;

// Stream purposes under the seed (rnd::MixSeed).
constexpr std::uint64_t kOrderPurpose = 1;
constexpr std::uint64_t kSamplePurpose = 2;

// Deterministic draws, independent of the standard library's distributions.
double Uniform01(std::mt19937_64& rng) { return static_cast<double>(rng() >> 11) * 0x1.0p-53; }
std::uint64_t UniformBelow(std::mt19937_64& rng, std::uint64_t n) { return rng() % n; }

std::mt19937_64 SampleRng(std::uint64_t seed, std::int64_t index, int epoch) {
  return std::mt19937_64(rnd::MixSeed(seed, static_cast<std::uint64_t>(index),
                                      kSamplePurpose + 16 * static_cast<std::uint64_t>(epoch)));
}

std::vector<std::int64_t> Shuffled(std::int64_t n, std::uint64_t seed, int epoch) {
  std::vector<std::int64_t> order(static_cast<std::size_t>(n));
  for (std::int64_t i = 0; i < n; ++i) order[i] = i;
  std::mt19937_64 rng(rnd::MixSeed(seed, static_cast<std::uint64_t>(epoch), kOrderPurpose));
  for (std::int64_t i = n - 1; i > 0; --i) {
    std::swap(order[i], order[UniformBelow(rng, static_cast<std::uint64_t>(i) + 1)]);
  }
  return order;
}

// ImageNet normalization of [0, 1] RGB as a table per channel: value v -> (v / 255 - m) / s,
// computed in float as NormalizeImages does.
struct NormTable {
  float value[3][256];
  NormTable() {
    const float mean[3] = {0.485f, 0.456f, 0.406f}, std[3] = {0.229f, 0.224f, 0.225f};
    for (int c = 0; c < 3; ++c) {
      for (int v = 0; v < 256; ++v)
        value[c][v] = (static_cast<float>(v) / 255.0f - mean[c]) / std[c];
    }
  }
};
const NormTable& Norm() {
  static const NormTable table;
  return table;
}

// Writes frame `frame` (3 planes) normalized to out (3 * 96 * 96 floats), flipped left-right
// when `mirror`.
void PutFrame(const EpisodeData& e, int frame, float* out, bool mirror = false) {
  const NormTable& norm = Norm();
  const std::uint8_t* src = e.frames.data_ptr<std::uint8_t>() + frame * 3 * kPlane;
  for (int c = 0; c < 3; ++c) {
    const float* lut = norm.value[c];
    const std::uint8_t* s = src + c * kPlane;
    float* d = out + c * kPlane;
    if (!mirror) {
      for (std::int64_t i = 0; i < kPlane; ++i) d[i] = lut[s[i]];
      continue;
    }
    for (int r = 0; r < kImageSize; ++r) {
      const std::uint8_t* row = s + r * kImageSize;
      float* drow = d + r * kImageSize;
      for (int x = 0; x < kImageSize; ++x) drow[x] = lut[row[kImageSize - 1 - x]];
    }
  }
}

void PutContext(const EpisodeData& e, const std::array<int, 6>& context, float* out,
                bool mirror = false) {
  for (int j = 0; j < kContextFrames; ++j) PutFrame(e, context[j], out + j * 3 * kPlane, mirror);
}

// The frame columns and tensor agree (what reading pixels needs); cheap.
void CheckFrames(const EpisodeData& e) {
  const std::size_t n = e.frame_t.size();
  const auto fail = [&](const std::string& what) {
    throw std::invalid_argument("dataset: episode '" + e.episode_id + "': " + what);
  };
  if (e.frame_segment.size() != n || e.frame_pose.size() != n) {
    fail("frame_t, frame_segment and frame_pose differ in length");
  }
  if (!e.frames.defined() || e.frames.scalar_type() != torch::kUInt8 || e.frames.dim() != 4 ||
      e.frames.size(0) != static_cast<std::int64_t>(n) || e.frames.size(1) != 3 ||
      e.frames.size(2) != kImageSize || e.frames.size(3) != kImageSize ||
      !e.frames.is_contiguous() || !e.frames.device().is_cpu()) {
    fail("frames must be a contiguous CPU uint8 tensor [" + std::to_string(n) + ", 3, 96, 96]");
  }
}

void CheckEpisode(const EpisodeData* e) {
  if (!e) throw std::invalid_argument("dataset: null EpisodeData");
  CheckFrames(*e);
  const auto fail = [&](const std::string& what) {
    throw std::invalid_argument("dataset: episode '" + e->episode_id + "': " + what);
  };
  const std::size_t n = e->frame_t.size();
  if (!std::is_sorted(e->frame_t.begin(), e->frame_t.end())) fail("frame_t is not sorted");
  if (e->label_frame.size() != e->labels.size()) fail("label_frame and labels differ in length");
  for (std::size_t i = 0; i < e->labels.size(); ++i) {
    const int f = e->label_frame[i];
    if (f < -1 || f >= static_cast<int>(n))
      fail("label_frame[" + std::to_string(i) + "] out of range");
    const int s = e->labels[i].segment;
    if (f >= 0 && (s < 0 || s >= static_cast<int>(e->commands.size()))) {
      fail("label " + std::to_string(i) + " has segment " + std::to_string(s) + " of " +
           std::to_string(e->commands.size()));
    }
  }
  for (std::size_t s = 0; s < e->commands.size(); ++s) {
    const auto& c = e->commands[s];
    if (c.v.size() != c.t.size() || c.w.size() != c.t.size()) {
      fail("commands of segment " + std::to_string(s) + " differ in length");
    }
  }
}

// Nearest frame to t of `segment` within tol (ties: the earlier); -1 when none.
int NearestInSegment(const EpisodeData& e, double t, int segment, double tol) {
  const auto& ft = e.frame_t;
  const auto mid = std::lower_bound(ft.begin(), ft.end(), t - tol - kEps);
  int best = -1;
  double best_d = 0;
  for (auto it = mid; it != ft.end() && *it <= t + tol + kEps; ++it) {
    const int i = static_cast<int>(it - ft.begin());
    if (e.frame_segment[i] != segment) continue;
    const double d = std::abs(*it - t);
    if (best < 0 || d < best_d - 1e-9) {
      best = i;
      best_d = d;
    }
  }
  return best;
}

// The latest frame at or before t; -1 when none.
int LatestAtOrBefore(const EpisodeData& e, double t) {
  const auto it = std::upper_bound(e.frame_t.begin(), e.frame_t.end(), t + kEps);
  return it == e.frame_t.begin() ? -1 : static_cast<int>(it - e.frame_t.begin()) - 1;
}

int GoalFrameImpl(const EpisodeData& e, int label, int k, bool need_pose) {
  const int f = e.label_frame[label];
  if (f < 0) return -1;
  const pipeline::Label& l = e.labels[label];
  const double t_goal = l.t_unix_s + k * kStepDtS;
  const auto& grid = e.commands[l.segment].t;
  if (grid.empty() || t_goal > grid.back() + kEps) return -1;
  const int g = NearestInSegment(e, t_goal, l.segment, kGoalTolS);
  if (g < 0 || e.frame_t[g] <= e.frame_t[f] + kEps) return -1;
  if (need_pose && (!e.frame_pose[f] || !e.frame_pose[g])) return -1;
  return g;
}

Pose2 GoalPose(const EpisodeData& e, int label, int goal_frame) {
  return e.frame_pose[e.label_frame[label]]->Inverse() * *e.frame_pose[goal_frame];
}

template <std::size_t N>
int DrawGoal(const std::bitset<N>& valid, std::mt19937_64& rng) {
  std::uint64_t r = UniformBelow(rng, valid.count());
  for (std::size_t k = 0; k < N; ++k) {
    if (valid[k] && r-- == 0) return static_cast<int>(k) + 1;
  }
  return -1;  // not reached: valid has at least one bit
}

// The (episode, label) pairs that are samples, and their valid goals.
template <std::size_t N>
void IndexSamples(const std::vector<const EpisodeData*>& episodes,
                  const std::function<bool(int, int)>& usable,
                  std::vector<std::pair<int, int>>* frames, std::vector<std::bitset<N>>* goals) {
  for (int ei = 0; ei < static_cast<int>(episodes.size()); ++ei) {
    CheckEpisode(episodes[ei]);
    const EpisodeData& e = *episodes[ei];
    for (int li = 0; li < static_cast<int>(e.labels.size()); ++li) {
      const int f = e.label_frame[li];
      if (f < 0 || !e.frame_pose[f] || !usable(ei, li) || !ContextFrames(e, f)) continue;
      std::bitset<N> valid;
      for (int k = 1; k <= static_cast<int>(N); ++k) {
        if (GoalFrameImpl(e, li, k, true) >= 0) valid.set(k - 1);
      }
      if (valid.none()) continue;
      frames->emplace_back(ei, li);
      goals->push_back(valid);
    }
  }
}

// The frames_ entries whose EKF label turns more than kTurnYawRad over its 8 steps.
std::vector<std::int64_t> TurningEntries(const std::vector<const EpisodeData*>& episodes,
                                         const std::vector<std::pair<int, int>>& frames) {
  std::vector<std::int64_t> out;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const pipeline::Label& l = episodes[frames[i].first]->labels[frames[i].second];
    if (std::abs(l.ekf.poses[kActionSteps - 1].theta_rad) > kTurnYawRad) {
      out.push_back(static_cast<std::int64_t>(i));
    }
  }
  return out;
}

// What sample `index` of an epoch is: the frames_ entry (itself, or a turning one), the goal
// steps and the mirror. Draws from `rng` in a fixed order whatever the options, so that a
// sample's later draws do not depend on them.
struct Drawn {
  std::int64_t entry = 0;
  int k = 0;
  bool mirror = false;
};
template <std::size_t N>
Drawn DrawSample(std::int64_t index, const std::vector<std::bitset<N>>& goals,
                 const std::vector<std::int64_t>& turning, const SamplingOptions& o,
                 std::mt19937_64& rng) {
  Drawn d;
  d.entry = index;
  const double u_turn = Uniform01(rng);
  const std::uint64_t pick = rng();
  if (!turning.empty() && u_turn < o.turn_oversample) d.entry = turning[pick % turning.size()];
  d.k = DrawGoal(goals[d.entry], rng);
  d.mirror = Uniform01(rng) < o.mirror;
  return d;
}

void CheckIndices(const std::vector<std::int64_t>& indices, std::int64_t size, const char* who) {
  if (indices.empty()) throw std::invalid_argument(std::string(who) + ": no sample indices");
  for (std::int64_t i : indices) {
    if (i < 0 || i >= size) {
      throw std::invalid_argument(std::string(who) + ": sample index " + std::to_string(i) +
                                  " out of [0, " + std::to_string(size) + ")");
    }
  }
}

}  // namespace

// ---- Loading ----

EpisodeData LoadEpisodeData(storage::Store& store, const std::string& episode_id,
                            const EpisodeLoadOptions& options) {
  const std::string who = "LoadEpisodeData(" + episode_id + ")";
  if (!store.GetEpisode(episode_id)) throw storage::NotFoundError(who + ": no such episode");
  const auto missing = [&](const std::string& stage) {
    return storage::NotFoundError(who + ": no '" + stage + "' output at version " +
                                  std::to_string(pipeline::StageVersion(stage)) +
                                  " (run the pipeline first)");
  };
  const std::optional<pipeline::FilteredEpisode> filtered =
      pipeline::LoadFiltered(store, episode_id);
  if (!filtered) throw missing("filter");
  const std::optional<std::vector<pipeline::TrackPoint>> track =
      pipeline::LoadTrack(store, episode_id);
  if (!track) throw missing("smooth");
  const std::optional<storage::StageOutput> labels_out =
      store.GetStageOutput(episode_id, "labels", pipeline::StageVersion("labels"));
  if (!labels_out) throw missing("labels");

  EpisodeData e;
  e.episode_id = episode_id;
  try {
    e.labels = pipeline::DecodeLabels(pipeline::DecodeTables(labels_out->data));
  } catch (const std::invalid_argument& ex) {
    throw storage::StorageError("stored 'labels' output of " + episode_id +
                                " is malformed: " + ex.what());
  }
  // The speeds the labels were made with (the stage records its params).
  pipeline::LabelParams params;
  const nlohmann::json& p = labels_out->params;
  if (p.is_object()) {
    params.max_linear_mps = p.value("max_linear_mps", params.max_linear_mps);
    params.max_angular_rps = p.value("max_angular_rps", params.max_angular_rps);
    params.camera = p.value("camera", params.camera);
  }

  e.max_linear_mps = params.max_linear_mps;
  e.max_angular_rps = params.max_angular_rps;
  // Commands per segment.
  const auto& segments = filtered->segments;
  e.commands.resize(segments.size());
  for (std::size_t s = 0; s < segments.size(); ++s) {
    const auto& seg = segments[s];
    auto& c = e.commands[s];
    c.t = seg.t_unix_s;
    c.v.resize(seg.linear.size());
    c.w.resize(seg.angular.size());
    for (std::size_t i = 0; i < seg.linear.size(); ++i)
      c.v[i] = seg.linear[i] * params.max_linear_mps;
    for (std::size_t i = 0; i < seg.angular.size(); ++i) {
      c.w[i] = seg.angular[i] * params.max_angular_rps;
    }
  }
  const auto segment_of = [&](double t) {
    for (std::size_t s = 0; s < segments.size(); ++s) {
      const auto& g = segments[s].t_unix_s;
      if (!g.empty() && t >= g.front() - kEps && t <= g.back() + kEps) return static_cast<int>(s);
    }
    return -1;
  };

  // The camera's frames, by time, one per seq; those a sample can use.
  std::vector<storage::Frame> all;
  for (auto& f : store.ReadFrames(episode_id)) {
    if (f.camera == params.camera && std::isfinite(f.t_unix_s)) all.push_back(std::move(f));
  }
  std::stable_sort(all.begin(), all.end(), [](const storage::Frame& a, const storage::Frame& b) {
    return a.t_unix_s < b.t_unix_s || (a.t_unix_s == b.t_unix_s && a.seq < b.seq);
  });
  std::vector<double> label_t;
  for (const auto& l : e.labels) label_t.push_back(l.t_unix_s);
  std::sort(label_t.begin(), label_t.end());
  std::set<std::int64_t> seen;
  std::vector<storage::Frame> kept;
  for (auto& f : all) {
    if (!seen.insert(f.seq).second) continue;
    const int s = segment_of(f.t_unix_s);
    bool use = s >= 0;
    if (!use) {
      const auto it = std::lower_bound(label_t.begin(), label_t.end(), f.t_unix_s - kEps);
      use = it != label_t.end() && *it <= f.t_unix_s + kContextReachS + kEps;
    }
    if (!use) continue;
    e.frame_t.push_back(f.t_unix_s);
    e.frame_segment.push_back(s);
    e.frame_pose.push_back(pipeline::InterpolatePose(*track, f.t_unix_s));
    kept.push_back(std::move(f));
  }
  std::unordered_map<std::int64_t, int> by_seq;
  for (int i = 0; i < static_cast<int>(kept.size()); ++i) by_seq[kept[i].seq] = i;
  for (const auto& l : e.labels) {
    const auto it = l.frame_seq >= 0 ? by_seq.find(l.frame_seq) : by_seq.end();
    e.label_frame.push_back(it == by_seq.end() ? -1 : it->second);
  }

  const auto n = static_cast<std::int64_t>(kept.size());
  e.frames = torch::empty({n, 3, kImageSize, kImageSize}, torch::kUInt8);
  if (n > 0) {
    e.frames_from_cache = internal::LoadFrames(store.blobs(), episode_id, kept, options.cache_dir,
                                               e.frames.data_ptr<std::uint8_t>(), options.progress);
  }
  return e;
}

// ---- Context and goals ----

std::optional<std::array<int, 6>> ContextFrames(const EpisodeData& e, int frame) {
  if (frame < 0 || frame >= static_cast<int>(e.frame_t.size())) {
    throw std::invalid_argument("ContextFrames: frame " + std::to_string(frame) + " out of [0, " +
                                std::to_string(e.frame_t.size()) + ")");
  }
  std::array<int, 6> out{};
  out[kContextFrames - 1] = frame;
  const double t = e.frame_t[frame];
  for (int j = 1; j < kContextFrames; ++j) {
    const double tj = t - j * kContextSpacingS;
    int f = NearestInSegment(e, tj, e.frame_segment[frame], kContextTolS);
    if (f < 0) f = LatestAtOrBefore(e, tj);
    if (f < 0) return std::nullopt;
    out[kContextFrames - 1 - j] = f;
  }
  return out;
}

std::optional<torch::Tensor> ContextObs(const EpisodeData& e, int frame) {
  CheckFrames(e);
  const auto context = ContextFrames(e, frame);
  if (!context) return std::nullopt;
  torch::Tensor obs = torch::empty({3 * kContextFrames, kImageSize, kImageSize}, torch::kFloat32);
  PutContext(e, *context, obs.data_ptr<float>());
  return obs;
}

int GoalFrame(const EpisodeData& e, int label, int k) {
  if (label < 0 || label >= static_cast<int>(e.labels.size())) {
    throw std::invalid_argument("GoalFrame: label " + std::to_string(label) + " out of range");
  }
  return GoalFrameImpl(e, label, k, true);
}

std::optional<RelabelInput> MakeRelabelInput(const EpisodeData& e, int label) {
  const std::optional<RelabelFrames> frames = RelabelFramesOf(e, label);
  if (!frames) return std::nullopt;
  RelabelInput in;
  in.obs = torch::empty({3 * kContextFrames, kImageSize, kImageSize}, torch::kFloat32);
  in.goal_img = torch::empty({3, kImageSize, kImageSize}, torch::kFloat32);
  PutContext(e, frames->context, in.obs.data_ptr<float>());
  PutFrame(e, frames->goal, in.goal_img.data_ptr<float>());
  return in;
}

namespace {

// The bytes of frame `frame` (3 planes) once the episode's frames and the index are checked;
// throws std::invalid_argument naming `who` otherwise.
const std::uint8_t* CheckedFrameBytes(const EpisodeData& e, int frame, const char* who) {
  CheckFrames(e);
  if (frame < 0 || frame >= static_cast<int>(e.frame_t.size())) {
    throw std::invalid_argument(std::string(who) + ": frame " + std::to_string(frame) +
                                " out of range for episode " + e.episode_id);
  }
  return e.frames.data_ptr<std::uint8_t>() + frame * 3 * kPlane;
}

}  // namespace

void PutNormalizedFrame(const EpisodeData& e, int frame, float* out) {
  CheckedFrameBytes(e, frame, "PutNormalizedFrame");
  PutFrame(e, frame, out);
}

void PutNormalizedFrameChannelsLast(const EpisodeData& e, int frame, float* out, int stride) {
  const std::uint8_t* src = CheckedFrameBytes(e, frame, "PutNormalizedFrameChannelsLast");
  if (stride < 3) {
    throw std::invalid_argument("PutNormalizedFrameChannelsLast: stride " +
                                std::to_string(stride) + " < 3");
  }
  const NormTable& norm = Norm();
  for (std::int64_t i = 0; i < kPlane; ++i) {
    float* d = out + i * stride;
    d[0] = norm.value[0][src[i]];
    d[1] = norm.value[1][src[kPlane + i]];
    d[2] = norm.value[2][src[2 * kPlane + i]];
  }
}

void PutHalfResNormalizedFrameChannelsLast(const EpisodeData& e, int frame, float* out) {
  const std::uint8_t* src = CheckedFrameBytes(e, frame, "PutHalfResNormalizedFrameChannelsLast");
  const NormTable& norm = Norm();
  constexpr int kHalf = kImageSize / 2;
  for (int c = 0; c < 3; ++c) {
    const float* lut = norm.value[c];
    const std::uint8_t* plane = src + c * kPlane;
    for (int r = 0; r < kHalf; ++r) {
      const std::uint8_t* top = plane + 2 * r * kImageSize;
      const std::uint8_t* bottom = top + kImageSize;
      float* o = out + r * kHalf * 3 + c;
      for (int q = 0; q < kHalf; ++q) {
        o[3 * q] = (((lut[top[2 * q]] + lut[top[2 * q + 1]]) + lut[bottom[2 * q]]) +
                    lut[bottom[2 * q + 1]]) /
                   4.0f;
      }
    }
  }
}

std::optional<RelabelFrames> RelabelFramesOf(const EpisodeData& e, int label) {
  if (label < 0 || label >= static_cast<int>(e.labels.size()) ||
      e.label_frame.size() != e.labels.size()) {
    throw std::invalid_argument("RelabelFramesOf: label " + std::to_string(label) +
                                " out of range for episode " + e.episode_id);
  }
  CheckFrames(e);
  const int f = e.label_frame[label];
  if (f < -1 || f >= static_cast<int>(e.frame_t.size())) {
    throw std::invalid_argument("RelabelFramesOf: label_frame " + std::to_string(f) +
                                " out of range for episode " + e.episode_id);
  }
  if (f < 0) return std::nullopt;
  const int s = e.labels[label].segment;
  if (s < 0 || s >= static_cast<int>(e.commands.size())) {
    throw std::invalid_argument("RelabelFramesOf: label " + std::to_string(label) +
                                " has segment " + std::to_string(s) + " of " +
                                std::to_string(e.commands.size()));
  }
  const auto context = ContextFrames(e, f);
  if (!context) return std::nullopt;
  const int g = GoalFrameImpl(e, label, kActionSteps, false);
  if (g < 0) return std::nullopt;
  return RelabelFrames{*context, g};
}

// ---- Splits ----

Split SplitEpisodes(std::vector<std::string> ids, double validation_fraction, std::uint64_t seed) {
  if (!(validation_fraction >= 0 && validation_fraction < 1)) {
    throw std::invalid_argument("SplitEpisodes: validation_fraction " +
                                std::to_string(validation_fraction) + " is not in [0, 1)");
  }
  for (const auto& id : ids) {
    if (id.empty()) throw std::invalid_argument("SplitEpisodes: empty episode id");
  }
  std::sort(ids.begin(), ids.end());
  ids.erase(std::unique(ids.begin(), ids.end()), ids.end());
  const auto n = static_cast<std::int64_t>(ids.size());
  std::int64_t n_val = std::llround(validation_fraction * static_cast<double>(n));
  if (validation_fraction > 0 && n >= 2) n_val = std::clamp<std::int64_t>(n_val, 1, n - 1);
  if (n < 2) n_val = 0;
  // Rank by a keyed hash of the id: the same ids and seed always split the same way.
  std::vector<std::pair<std::uint64_t, std::string>> ranked;
  for (auto& id : ids) {
    std::uint64_t h = 0xcbf29ce484222325ULL;
    for (unsigned char c : id) h = (h ^ c) * 0x100000001b3ULL;
    ranked.emplace_back(rnd::MixSeed(seed, h, 3), std::move(id));
  }
  std::sort(ranked.begin(), ranked.end());
  Split split;
  for (std::int64_t i = 0; i < n; ++i) {
    (i < n_val ? split.validation : split.train).push_back(std::move(ranked[i].second));
  }
  std::sort(split.train.begin(), split.train.end());
  std::sort(split.validation.begin(), split.validation.end());
  return split;
}

// ---- MBRA ----

void SamplingOptions::Validate() const {
  const auto probability = [](double p, const char* name) {
    if (!(p >= 0 && p <= 1)) {
      throw std::invalid_argument(std::string("SamplingOptions.") + name + " must be in [0, 1], got " +
                                  std::to_string(p));
    }
  };
  probability(turn_oversample, "turn_oversample");
  probability(mirror, "mirror");
  probability(relabel_context, "relabel_context");
  if (!(max_linear_mps > 0 && max_angular_rps > 0)) {
    throw std::invalid_argument("SamplingOptions: max_linear_mps and max_angular_rps must be > 0");
  }
}

MbraDataset::MbraDataset(std::vector<const EpisodeData*> episodes, std::uint64_t seed,
                         DepthSource* depth, SamplingOptions sampling)
    : episodes_(std::move(episodes)), seed_(seed), depth_(depth), sampling_(sampling) {
  sampling_.Validate();
  IndexSamples<kMbraMaxGoalSteps>(
      episodes_, [](int, int) { return true; }, &frames_, &goals_);
  turning_ = TurningEntries(episodes_, frames_);
}

std::int64_t MbraDataset::size() const { return static_cast<std::int64_t>(frames_.size()); }

std::vector<std::int64_t> MbraDataset::EpochOrder(int epoch) const {
  return Shuffled(size(), seed_, epoch);
}

SampleRef MbraDataset::Sample(std::int64_t index, int epoch) const {
  CheckIndices({index}, size(), "MbraDataset::Sample");
  std::mt19937_64 rng = SampleRng(seed_, index, epoch);
  const Drawn d = DrawSample(index, goals_, turning_, sampling_, rng);
  Uniform01(rng);  // the radius
  return {frames_[d.entry].first, frames_[d.entry].second, d.k, d.mirror,
          Uniform01(rng) < sampling_.relabel_context};
}

MbraBatch MbraDataset::Batch(const std::vector<std::int64_t>& indices, int epoch) const {
  CheckIndices(indices, size(), "MbraDataset::Batch");
  const auto b_n = static_cast<std::int64_t>(indices.size());
  const auto f32 = torch::kFloat32;
  MbraBatch b;
  b.obs = torch::empty({b_n, 3 * kContextFrames, kImageSize, kImageSize}, f32);
  b.goal_img = torch::empty({b_n, 3, kImageSize, kImageSize}, f32);
  b.robot_size = torch::empty({b_n, 1, 1}, f32);
  b.delay = torch::empty({b_n, 1, 1}, f32);
  b.vel_past = torch::empty({b_n, 2 * kPastCommands, 1}, f32);
  b.past_v = torch::empty({b_n, kPastCommands}, f32);
  b.past_w = torch::empty({b_n, kPastCommands}, f32);
  b.goal = torch::empty({b_n, 3}, f32);
  b.mask = torch::empty({b_n}, f32);
  b.dist_target = torch::empty({b_n}, f32);
  float* obs = b.obs.data_ptr<float>();
  float* goal_img = b.goal_img.data_ptr<float>();
  float* radius = b.robot_size.data_ptr<float>();
  float* delay = b.delay.data_ptr<float>();
  float* vel_past = b.vel_past.data_ptr<float>();
  float* past_v = b.past_v.data_ptr<float>();
  float* past_w = b.past_w.data_ptr<float>();
  float* goal = b.goal.data_ptr<float>();
  float* mask = b.mask.data_ptr<float>();
  float* dist = b.dist_target.data_ptr<float>();
  std::vector<std::vector<ObstaclePoint>> points;
  for (std::int64_t i = 0; i < b_n; ++i) {
    const std::int64_t index = indices[i];
    std::mt19937_64 rng = SampleRng(seed_, index, epoch);
    const Drawn drawn = DrawSample(index, goals_, turning_, sampling_, rng);
    const auto [ei, li] = frames_[drawn.entry];
    const EpisodeData& e = *episodes_[ei];
    const pipeline::Label& label = e.labels[li];
    const int k = drawn.k;
    const float sign = drawn.mirror ? -1.f : 1.f;
    radius[i] = static_cast<float>(Uniform01(rng));
    const bool relabel_context = Uniform01(rng) < sampling_.relabel_context;
    const int f = e.label_frame[li];
    const int g = GoalFrameImpl(e, li, k, true);
    PutContext(e, *ContextFrames(e, f), obs + i * 3 * kContextFrames * kPlane, drawn.mirror);
    PutFrame(e, g, goal_img + i * 3 * kPlane, drawn.mirror);
    const Pose2 p = GoalPose(e, li, g);
    goal[3 * i] = static_cast<float>(p.x_m);
    goal[3 * i + 1] = sign * static_cast<float>(p.y_m);
    goal[3 * i + 2] = sign * static_cast<float>(p.theta_rad);
    mask[i] = (std::abs(p.x_m) > kMaxGoalOffsetM || std::abs(p.y_m) > kMaxGoalOffsetM) ? 0.f : 1.f;
    dist[i] = static_cast<float>(k);
    // The past commands: relabeling's, or random ones that the rollout then executes for
    // `delay` steps; never the ride's own.
    delay[i] = relabel_context ? static_cast<float>(kRelabelDelaySteps)
                               : static_cast<float>(1 + UniformBelow(rng, 4));
    for (int j = 0; j < kPastCommands; ++j) {
      double v = kRelabelPastV, w = kRelabelPastW;
      if (!relabel_context) {
        v = sampling_.max_linear_mps * Uniform01(rng);
        w = sampling_.max_angular_rps * (2 * Uniform01(rng) - 1);
      }
      past_v[i * kPastCommands + j] = vel_past[i * 2 * kPastCommands + j] = static_cast<float>(v);
      past_w[i * kPastCommands + j] = vel_past[i * 2 * kPastCommands + kPastCommands + j] =
          sign * static_cast<float>(w);
    }
    if (depth_) {
      auto pts = depth_->PointsAt(e.episode_id, label.t_unix_s);
      points.push_back(pts ? std::move(*pts) : std::vector<ObstaclePoint>{});
      if (drawn.mirror) {
        for (ObstaclePoint& q : points.back()) q.y = -q.y;
      }
    }
  }
  if (depth_) {
    std::int64_t p_n = 1;
    for (const auto& p : points)
      p_n = std::max<std::int64_t>(p_n, static_cast<std::int64_t>(p.size()));
    b.points = torch::zeros({b_n, p_n, 3}, f32);
    b.point_weight = torch::zeros({b_n, p_n}, f32);
    float* xyz = b.points.data_ptr<float>();
    float* wt = b.point_weight.data_ptr<float>();
    for (std::int64_t i = 0; i < b_n; ++i) {
      for (std::size_t j = 0; j < points[i].size(); ++j) {
        const ObstaclePoint& q = points[i][j];
        const std::int64_t at = i * p_n + static_cast<std::int64_t>(j);
        xyz[3 * at] = q.x;
        xyz[3 * at + 1] = q.y;
        xyz[3 * at + 2] = q.z;
        wt[at] = q.weight;
      }
    }
  }
  return b;
}

// ---- LogoNav ----

LabelSource ParseLabelSource(const std::string& name) {
  if (name == "raw") return LabelSource::kRaw;
  if (name == "ekf") return LabelSource::kEkf;
  if (name == "mbra") return LabelSource::kMbra;
  if (name == "ekf_paper") return LabelSource::kEkfPaper;
  throw std::invalid_argument("unknown label source '" + name +
                              "'; expected raw, ekf, ekf_paper or mbra");
}

std::string LabelSourceName(LabelSource source) {
  switch (source) {
    case LabelSource::kRaw:
      return "raw";
    case LabelSource::kEkf:
      return "ekf";
    case LabelSource::kMbra:
      return "mbra";
    case LabelSource::kEkfPaper:
      return "ekf_paper";
  }
  throw std::invalid_argument("LabelSourceName: bad LabelSource");
}

LogoNavDataset::LogoNavDataset(std::vector<const EpisodeData*> episodes, LabelSource source,
                               std::uint64_t seed,
                               std::vector<std::vector<std::optional<pipeline::ActionLabel>>> mbra,
                               SamplingOptions sampling)
    : episodes_(std::move(episodes)), source_(source), seed_(seed), sampling_(sampling) {
  sampling_.Validate();
  if (source_ == LabelSource::kMbra) {
    mbra_ = std::move(mbra);
    if (mbra_.size() != episodes_.size()) {
      throw std::invalid_argument("LogoNavDataset: " + std::to_string(mbra_.size()) +
                                  " MBRA labelings for " + std::to_string(episodes_.size()) +
                                  " episodes");
    }
    for (std::size_t i = 0; i < episodes_.size(); ++i) {
      if (episodes_[i] && mbra_[i].size() != episodes_[i]->labels.size()) {
        throw std::invalid_argument("LogoNavDataset: episode '" + episodes_[i]->episode_id +
                                    "' has " + std::to_string(episodes_[i]->labels.size()) +
                                    " labels but " + std::to_string(mbra_[i].size()) +
                                    " MBRA labels");
      }
    }
  }
  const auto usable = [this](int ei, int li) {
    return source_ != LabelSource::kMbra || mbra_[ei][li].has_value();
  };
  IndexSamples<kLogoNavMaxGoalSteps>(episodes_, usable, &frames_, &goals_);
  turning_ = TurningEntries(episodes_, frames_);
}

std::int64_t LogoNavDataset::size() const { return static_cast<std::int64_t>(frames_.size()); }

std::vector<std::int64_t> LogoNavDataset::EpochOrder(int epoch) const {
  return Shuffled(size(), seed_, epoch);
}

SampleRef LogoNavDataset::Sample(std::int64_t index, int epoch) const {
  CheckIndices({index}, size(), "LogoNavDataset::Sample");
  std::mt19937_64 rng = SampleRng(seed_, index, epoch);
  const Drawn d = DrawSample(index, goals_, turning_, sampling_, rng);
  return {frames_[d.entry].first, frames_[d.entry].second, d.k, d.mirror, false};
}

LogoNavBatch LogoNavDataset::Batch(const std::vector<std::int64_t>& indices, int epoch) const {
  CheckIndices(indices, size(), "LogoNavDataset::Batch");
  const auto b_n = static_cast<std::int64_t>(indices.size());
  const auto f32 = torch::kFloat32;
  LogoNavBatch b;
  b.obs = torch::empty({b_n, 3 * kContextFrames, kImageSize, kImageSize}, f32);
  b.goal_pose = torch::empty({b_n, 4}, f32);
  b.label = torch::empty({b_n, kActionSteps, 4}, f32);
  b.mask = torch::ones({b_n}, f32);
  float* obs = b.obs.data_ptr<float>();
  float* goal = b.goal_pose.data_ptr<float>();
  float* label = b.label.data_ptr<float>();
  for (std::int64_t i = 0; i < b_n; ++i) {
    const std::int64_t index = indices[i];
    std::mt19937_64 rng = SampleRng(seed_, index, epoch);
    const Drawn drawn = DrawSample(index, goals_, turning_, sampling_, rng);
    const auto [ei, li] = frames_[drawn.entry];
    const EpisodeData& e = *episodes_[ei];
    const int k = drawn.k;
    const float sign = drawn.mirror ? -1.f : 1.f;
    const int f = e.label_frame[li];
    const int g = GoalFrameImpl(e, li, k, true);
    PutContext(e, *ContextFrames(e, f), obs + i * 3 * kContextFrames * kPlane, drawn.mirror);
    const Pose2 p = GoalPose(e, li, g);
    goal[4 * i] = static_cast<float>(p.x_m / kGoalUnitM);
    goal[4 * i + 1] = sign * static_cast<float>(p.y_m / kGoalUnitM);
    goal[4 * i + 2] = static_cast<float>(std::cos(p.theta_rad));
    goal[4 * i + 3] = sign * static_cast<float>(std::sin(p.theta_rad));
    const pipeline::ActionLabel& a = source_ == LabelSource::kRaw        ? e.labels[li].raw
                                     : source_ == LabelSource::kEkf      ? e.labels[li].ekf
                                     : source_ == LabelSource::kEkfPaper ? e.labels[li].ekf_paper
                                                                         : *mbra_[ei][li];
    for (int s = 0; s < kActionSteps; ++s) {
      float* out = label + (i * kActionSteps + s) * 4;
      out[0] = static_cast<float>(a.poses[s].x_m / kLabelUnitM);
      out[1] = sign * static_cast<float>(a.poses[s].y_m / kLabelUnitM);
      out[2] = static_cast<float>(std::cos(a.poses[s].theta_rad));
      out[3] = sign * static_cast<float>(std::sin(a.poses[s].theta_rad));
    }
  }
  return b;
}

}  // namespace erz::nav
