// MBRA relabeling of stored episodes, and the inference benchmark (learning.h).
#include <malloc.h>
#include <time.h>
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <mutex>
#include <stdexcept>

#include "common/se2.h"
#include "nav/checkpoint.h"
#include "nav/dataset.h"
#include "nav/learning.h"
#include "nav/model_store.h"
#include "nav/networks.h"
#include "nav/unicycle.h"
#include "pipeline/stages.h"
#include "pipeline/table.h"

namespace erz::nav {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

// The inputs relabeling gives (kRelabel* in dataset.h, the release's; training shows the network
// exactly these for SamplingOptions::relabel_context of its samples).

// Loaded MBRA networks, per process, by (id, device). A module is used by one thread at a time,
// so each carries its own mutex; ids are content-addressed, so a cached model never goes stale.
struct CachedMbra {
  std::mutex mu;
  MbraNet net{nullptr};
};

std::shared_ptr<CachedMbra> CachedModel(const ModelStore& models, const std::string& id,
                                        torch::Device device) {
  static std::mutex mu;
  static std::map<std::string, std::shared_ptr<CachedMbra>> cache;
  const std::string key = models.root().string() + "|" + id + "|" + device.str();
  std::lock_guard<std::mutex> lock(mu);
  if (auto it = cache.find(key); it != cache.end()) return it->second;
  auto entry = std::make_shared<CachedMbra>();
  entry->net = LoadMbra(models, id, device);  // throws: nothing cached
  cache.emplace(key, entry);
  return entry;
}

// Poses reached by integrating the 8 (v, w) from the identity with exact unicycle steps.
pipeline::ActionLabel Integrate(const float* v, const float* w) {
  pipeline::ActionLabel a;
  Pose2 pose;
  for (int k = 0; k < kActionSteps; ++k) {
    a.v_mps[k] = v[k];
    a.w_rps[k] = w[k];
    pose = pose * UnicycleStep(a.v_mps[k], a.w_rps[k], kStepDtS);
    a.poses[k] = pose;
  }
  return a;
}

// Relabeling's fixed inputs for n labels.
struct RelabelScalars {
  torch::Tensor radius, delay, vel_past;
  RelabelScalars(std::int64_t n, torch::Device device) {
    vel_past = torch::zeros({n, 2 * kPastCommands, 1});
    vel_past.slice(1, 0, kPastCommands).fill_(kRelabelPastV);
    vel_past.slice(1, kPastCommands, 2 * kPastCommands).fill_(kRelabelPastW);
    vel_past = vel_past.to(device);
    radius = torch::full({n, 1, 1}, kRelabelRadiusM).to(device);
    delay = torch::full({n, 1, 1}, kRelabelDelaySteps).to(device);
  }
};

constexpr std::int64_t kFramePixels = 3 * static_cast<std::int64_t>(kImageSize) * kImageSize;

// The encoders' input batches are channels-last (what oneDNN's convolutions want, a pixel's
// channels side by side): about 15 % faster per newest-role or goal token than the contiguous
// layout (MBRA small, batch 32, one core), and the same values.
const auto kChannelsLast =
    torch::TensorOptions().dtype(torch::kFloat32).memory_format(torch::MemoryFormat::ChannelsLast);

// [n, 3, 96, 96] normalized frames `frames` of the episode (channels-last), on `device`; at
// half resolution ([n, 3, 48, 48], normalized and pooled in one pass) when `half`.
torch::Tensor FrameBatch(const EpisodeData& e, const std::vector<int>& frames,
                         torch::Device device, bool half) {
  const std::int64_t side = half ? kImageSize / 2 : kImageSize;
  torch::Tensor batch =
      torch::empty({static_cast<std::int64_t>(frames.size()), 3, side, side}, kChannelsLast);
  float* out = batch.data_ptr<float>();
  for (std::size_t i = 0; i < frames.size(); ++i) {
    float* frame = out + static_cast<std::int64_t>(i) * 3 * side * side;
    if (half) {
      PutHalfResNormalizedFrameChannelsLast(e, frames[i], frame);
    } else {
      PutNormalizedFrameChannelsLast(e, frames[i], frame, 3);
    }
  }
  return batch.to(device);
}

}  // namespace

void ReuseLargeAllocations() {
  mallopt(M_MMAP_MAX, 0);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
}

MbraActions RunMbraOnEpisode(MbraNetImpl& net, const EpisodeData& e, torch::Device device,
                             int batch_size, bool reuse_frames) {
  if (batch_size < 1) throw std::invalid_argument("RunMbraOnEpisode: batch_size must be >= 1");
  c10::InferenceMode inference;
  net.eval();
  MbraActions out;
  std::vector<RelabelFrames> inputs;
  for (int i = 0; i < static_cast<int>(e.labels.size()); ++i) {
    if (std::optional<RelabelFrames> f = RelabelFramesOf(e, i)) {
      out.labels.push_back(i);
      inputs.push_back(*f);
    }
  }
  const auto n = static_cast<std::int64_t>(inputs.size());
  std::vector<torch::Tensor> v_parts, w_parts;
  if (!reuse_frames) {
    for (std::int64_t first = 0; first < n; first += batch_size) {
      const std::int64_t count = std::min<std::int64_t>(batch_size, n - first);
      torch::Tensor obs = torch::empty({count, 3 * kContextFrames, kImageSize, kImageSize});
      torch::Tensor goal = torch::empty({count, 3, kImageSize, kImageSize});
      for (std::int64_t i = 0; i < count; ++i) {
        const RelabelFrames& f = inputs[static_cast<std::size_t>(first + i)];
        for (int k = 0; k < kContextFrames; ++k) {
          PutNormalizedFrame(e, f.context[static_cast<std::size_t>(k)],
                             obs.data_ptr<float>() + (i * kContextFrames + k) * kFramePixels);
        }
        PutNormalizedFrame(e, f.goal, goal.data_ptr<float>() + i * kFramePixels);
      }
      const RelabelScalars s(count, device);
      const MbraOutput o =
          net.forward(obs.to(device), goal.to(device), s.radius, s.delay, s.vel_past);
      v_parts.push_back(o.v.to(torch::kCPU, torch::kFloat));
      w_parts.push_back(o.w.to(torch::kCPU, torch::kFloat));
    }
  } else {
    // Each frame's token per role, once: rows of `table` (context-role tokens first, then
    // newest-role ones where the roles differ).
    const bool differ = net.RolesDiffer();
    const auto frames = static_cast<std::size_t>(e.frames.defined() ? e.frames.size(0) : 0);
    std::vector<std::int64_t> context_row(frames, -1), newest_row(frames, -1);
    std::vector<int> context_frames, newest_frames;
    for (const RelabelFrames& f : inputs) {
      for (int k = 0; k < kContextFrames; ++k) {
        const int frame = f.context[static_cast<std::size_t>(k)];
        const bool newest = k == kContextFrames - 1 && differ;
        std::vector<std::int64_t>& row = newest ? newest_row : context_row;
        std::vector<int>& list = newest ? newest_frames : context_frames;
        if (row[static_cast<std::size_t>(frame)] < 0) {
          row[static_cast<std::size_t>(frame)] = static_cast<std::int64_t>(list.size());
          list.push_back(frame);
        }
      }
    }
    std::vector<torch::Tensor> tokens;
    for (const auto& [list, role] :
         {std::pair<const std::vector<int>*, FrameRole>{&context_frames, FrameRole::kContext},
          std::pair<const std::vector<int>*, FrameRole>{&newest_frames, FrameRole::kNewest}}) {
      for (std::size_t first = 0; first < list->size(); first += static_cast<std::size_t>(batch_size)) {
        const std::size_t end = std::min(list->size(), first + static_cast<std::size_t>(batch_size));
        const std::vector<int> chunk(list->begin() + static_cast<std::ptrdiff_t>(first),
                                     list->begin() + static_cast<std::ptrdiff_t>(end));
        // Context frames at half resolution straight from the bytes (ObsTokens takes them so).
        const bool half = differ && role == FrameRole::kContext;
        tokens.push_back(net.ObsTokens(FrameBatch(e, chunk, device, half), role));
      }
    }
    const torch::Tensor table = tokens.empty() ? torch::Tensor() : torch::cat(tokens, 0);
    const auto newest_offset = static_cast<std::int64_t>(context_frames.size());
    for (std::int64_t first = 0; first < n; first += batch_size) {
      const std::int64_t count = std::min<std::int64_t>(batch_size, n - first);
      torch::Tensor rows = torch::empty({count * kContextFrames}, torch::kLong);
      std::int64_t* row = rows.data_ptr<std::int64_t>();
      torch::Tensor pairs = torch::empty({count, 6, kImageSize, kImageSize}, kChannelsLast);
      for (std::int64_t i = 0; i < count; ++i) {
        const RelabelFrames& f = inputs[static_cast<std::size_t>(first + i)];
        for (int k = 0; k < kContextFrames; ++k) {
          const auto frame = static_cast<std::size_t>(f.context[static_cast<std::size_t>(k)]);
          row[i * kContextFrames + k] = k == kContextFrames - 1 && differ
                                            ? newest_offset + newest_row[frame]
                                            : context_row[frame];
        }
        float* pair = pairs.data_ptr<float>() + i * 2 * kFramePixels;
        PutNormalizedFrameChannelsLast(e, f.context[kContextFrames - 1], pair, 6);
        PutNormalizedFrameChannelsLast(e, f.goal, pair + 3, 6);
      }
      const torch::Tensor obs_tokens =
          table.index_select(0, rows.to(device)).view({count, kContextFrames, table.size(1)});
      const RelabelScalars s(count, device);
      const MbraOutput o = net.ForwardFromTokens(obs_tokens, net.GoalTokens(pairs.to(device)),
                                                 s.radius, s.delay, s.vel_past);
      v_parts.push_back(o.v.to(torch::kCPU, torch::kFloat));
      w_parts.push_back(o.w.to(torch::kCPU, torch::kFloat));
    }
  }
  out.v = v_parts.empty() ? torch::zeros({0, kActionSteps}) : torch::cat(v_parts, 0).contiguous();
  out.w = w_parts.empty() ? torch::zeros({0, kActionSteps}) : torch::cat(w_parts, 0).contiguous();
  return out;
}

RelabelResult Relabel(storage::Store& store, const fs::path& data_dir, const std::string& model_id,
                      const std::string& episode_id, const std::string& device_name,
                      int batch_size) {
  if (batch_size < 1) throw std::invalid_argument("Relabel: batch_size must be >= 1");
  ReuseLargeAllocations();
  const auto t0 = Clock::now();
  const torch::Device device = ResolveDevice(device_name);
  const ModelStore models(data_dir);
  const std::shared_ptr<CachedMbra> model = CachedModel(models, model_id, device);
  const std::string stage = MbraStage(model_id);

  if (!store.GetEpisode(episode_id)) {
    throw storage::NotFoundError("relabel(" + episode_id + "): no such episode");
  }
  // The labels output this reads, recorded as params["input"] so that CommitStage refuses the
  // result if the labels are rewritten meanwhile (noted before reading the data: a rewrite in
  // between makes the result stale, never silently mixed).
  const int labels_version = pipeline::StageVersion("labels");
  const std::optional<storage::StageOutput> labels =
      store.GetStageOutput(episode_id, "labels", labels_version);
  if (!labels) {
    throw storage::NotFoundError("relabel(" + episode_id + "): no 'labels' output at version " +
                                 std::to_string(labels_version) + " (run the pipeline first)");
  }
  const json input = {{"labels",
                       {{"version", labels_version},
                        {"job_id", labels->job_id},
                        {"created_unix_s", labels->created_unix_s}}}};
  const EpisodeData data =
      LoadEpisodeData(store, episode_id, {.cache_dir = data_dir / "cache" / "frames96"});

  MbraActions actions;
  {
    std::lock_guard<std::mutex> lock(model->mu);
    actions = RunMbraOnEpisode(*model->net, data, device, batch_size);
  }
  std::vector<pipeline::LabelingRow> rows;
  rows.reserve(actions.labels.size());
  for (std::size_t i = 0; i < actions.labels.size(); ++i) {
    const pipeline::Label& l = data.labels[static_cast<std::size_t>(actions.labels[i])];
    const auto at = static_cast<std::int64_t>(i) * kActionSteps;
    rows.push_back({.t_unix_s = l.t_unix_s,
                    .frame_seq = l.frame_seq,
                    .segment = l.segment,
                    .action = Integrate(actions.v.data_ptr<float>() + at,
                                        actions.w.data_ptr<float>() + at)});
  }
  const auto skipped = static_cast<std::int64_t>(data.labels.size() - actions.labels.size());

  RelabelResult r;
  r.episode_id = episode_id;
  r.model_id = model_id;
  r.labels = static_cast<std::int64_t>(rows.size());
  r.skipped = skipped;
  r.output.episode_id = episode_id;
  r.output.stage = stage;
  r.output.version = 1;
  r.output.params = {{"model", model_id},
                     {"radius_m", kRelabelRadiusM},
                     {"delay_steps", kRelabelDelaySteps},
                     {"past_v_mps", kRelabelPastV},
                     {"past_w_rps", kRelabelPastW},
                     {"input", input}};
  r.output.summary = {{"labels", r.labels}, {"skipped", skipped}, {"model", model_id}};
  r.output.data = pipeline::EncodeTables(pipeline::EncodeLabeling(rows));
  r.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  spdlog::info("relabel {} with {}: {} labels, {} skipped, {:.1f} s", episode_id, model_id,
               r.labels, skipped, r.seconds);
  return r;
}

namespace {

// A benchmark's network: a size, or "small-v1", the small design before spatial features,
// half-resolution context and packed scalars (the baseline those are measured against).
NetConfig BenchConfig(const std::string& size) {
  if (size == "small-v1") {
    NetConfig c = NetConfig::For(NetSize::kSmall);
    c.spatial = c.half_res_context = c.packed_scalars = false;
    return c;
  }
  return NetConfig::For(ParseNetSize(size));
}

void CheckBenchArgs(const char* who, const std::string& kind, int batch, int iterations) {
  if (kind != "mbra" && kind != "logonav") {
    throw std::invalid_argument(std::string(who) + ": kind must be mbra or logonav, not '" + kind +
                                "'");
  }
  if (batch < 1 || iterations < 1) {
    throw std::invalid_argument(std::string(who) + ": batch and iterations must be >= 1");
  }
}

}  // namespace

double TrainingSamplesPerSecond(const std::string& kind, const std::string& size,
                                const std::string& device_name, int batch, int iterations) {
  CheckBenchArgs("TrainingSamplesPerSecond", kind, batch, iterations);
  const NetConfig config = BenchConfig(size);
  const torch::Device device = ResolveDevice(device_name);
  torch::manual_seed(0);
  const auto opts = torch::TensorOptions().device(device);
  const torch::Tensor obs = torch::randn({batch, 3 * kContextFrames, kImageSize, kImageSize}, opts);
  std::function<torch::Tensor()> loss;
  std::shared_ptr<torch::nn::Module> module;
  if (kind == "mbra") {
    MbraNet net(config);
    module = net.ptr();
    net->to(device);
    const torch::Tensor goal_img = torch::randn({batch, 3, kImageSize, kImageSize}, opts);
    const torch::Tensor radius = torch::rand({batch, 1, 1}, opts);
    const torch::Tensor delay = torch::randint(0, 5, {batch, 1, 1}, opts);
    const torch::Tensor past = torch::rand({batch, 2 * kPastCommands, 1}, opts);
    const torch::Tensor goal = torch::randn({batch, 3}, opts);
    const torch::Tensor ones = torch::ones({batch}, opts);
    loss = [=]() mutable {
      const MbraOutput out = net->forward(obs, goal_img, radius, delay, past);
      return MbraLoss({.v = out.v,
                       .w = out.w,
                       .past_v = past.slice(1, 0, kPastCommands).reshape({batch, kPastCommands}),
                       .past_w = past.slice(1, kPastCommands).reshape({batch, kPastCommands}),
                       .delay = delay.reshape({-1}),
                       .goal = goal,
                       .mask = ones,
                       .dist_pred = out.dist,
                       .dist_target = ones,
                       .robot_radius = radius.reshape({-1})})
          .total;
    };
  } else {
    LogoNavNet net(config);
    module = net.ptr();
    net->to(device);
    const torch::Tensor goal_pose = torch::randn({batch, 4}, opts);
    const torch::Tensor label = torch::randn({batch, kActionSteps, 4}, opts);
    const torch::Tensor ones = torch::ones({batch}, opts);
    loss = [=]() mutable { return ImitationLoss(net->forward(obs, goal_pose), label, ones); };
  }
  module->train();
  torch::optim::AdamW optimizer(module->parameters(), torch::optim::AdamWOptions(1e-4));
  const auto step = [&] {
    optimizer.zero_grad();
    torch::Tensor l = loss();
    l.backward();
    optimizer.step();
    return l.item<double>();  // waits for the device
  };
  step();  // warm-up
  const auto t0 = Clock::now();
  for (int i = 0; i < iterations; ++i) step();
  const double s = std::chrono::duration<double>(Clock::now() - t0).count();
  return static_cast<double>(batch) * iterations / std::max(s, 1e-9);
}

double InferenceFramesPerSecond(const std::string& kind, const std::string& size,
                                const std::string& device_name, int batch, int iterations) {
  CheckBenchArgs("InferenceFramesPerSecond", kind, batch, iterations);
  const NetConfig config = BenchConfig(size);
  const torch::Device device = ResolveDevice(device_name);
  torch::NoGradGuard no_grad;
  torch::manual_seed(0);
  const auto opts = torch::TensorOptions().device(device);
  const torch::Tensor obs = torch::randn({batch, 3 * kContextFrames, kImageSize, kImageSize}, opts);
  std::function<torch::Tensor()> run;
  std::shared_ptr<torch::nn::Module> keep;
  if (kind == "mbra") {
    MbraNet net(config);
    net->to(device);
    net->eval();
    keep = net.ptr();
    const torch::Tensor goal = torch::randn({batch, 3, kImageSize, kImageSize}, opts);
    const torch::Tensor radius = torch::full({batch, 1, 1}, kRelabelRadiusM, opts);
    const torch::Tensor delay = torch::zeros({batch, 1, 1}, opts);
    const torch::Tensor past = torch::rand({batch, 2 * kPastCommands, 1}, opts);
    run = [=]() mutable { return net->forward(obs, goal, radius, delay, past).v; };
  } else {
    LogoNavNet net(config);
    net->to(device);
    net->eval();
    keep = net.ptr();
    const torch::Tensor goal_pose = torch::randn({batch, 4}, opts);
    run = [=]() mutable { return net->forward(obs, goal_pose); };
  }
  // Reading a value back waits for the device (CUDA runs asynchronously).
  run().sum().item<double>();  // warm-up
  const auto t0 = Clock::now();
  torch::Tensor acc = torch::zeros({}, opts);
  for (int i = 0; i < iterations; ++i) acc += run().sum();
  acc.item<double>();
  const double s = std::chrono::duration<double>(Clock::now() - t0).count();
  return static_cast<double>(batch) * iterations / std::max(s, 1e-9);
}

namespace {

// A synthetic episode for the relabel benchmark: `seconds` of 10 Hz frames of random pixels in
// one segment, one label per frame, commands on the 10 Hz grid.
EpisodeData SyntheticEpisode(double seconds, std::uint64_t seed) {
  EpisodeData e;
  e.episode_id = "bench";
  const int n = std::max(1, static_cast<int>(std::lround(seconds * 10)));
  torch::manual_seed(seed);
  e.frames = torch::randint(0, 256, {n, 3, kImageSize, kImageSize}, torch::kUInt8);
  e.commands.resize(1);
  for (int i = 0; i < n; ++i) {
    const double t = 1000 + 0.1 * i;
    e.frame_t.push_back(t);
    e.frame_segment.push_back(0);
    e.frame_pose.push_back(Pose2{0.05 * i, 0, 0});
    e.commands[0].t.push_back(t);
    e.commands[0].v.push_back(0.3);
    e.commands[0].w.push_back(0.0);
    pipeline::Label l;
    l.t_unix_s = t;
    l.frame_seq = i;
    l.segment = 0;
    e.labels.push_back(l);
    e.label_frame.push_back(i);
  }
  return e;
}

}  // namespace

double RelabelFramesPerSecond(const std::string& size, const std::string& device_name, int batch,
                              bool reuse_frames, double seconds) {
  CheckBenchArgs("RelabelFramesPerSecond", "mbra", batch, 1);
  if (!(seconds > 0 && seconds <= 36000)) {
    throw std::invalid_argument("RelabelFramesPerSecond: seconds must be in (0, 36000]");
  }
  const torch::Device device = ResolveDevice(device_name);
  torch::manual_seed(0);
  MbraNet net(BenchConfig(size));
  net->to(device);
  RunMbraOnEpisode(*net, SyntheticEpisode(5, 2), device, batch, reuse_frames);  // warm-up
  const EpisodeData e = SyntheticEpisode(seconds, 3);
  const auto cpu_s = [] {
    timespec ts{};
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return static_cast<double>(ts.tv_sec) + static_cast<double>(ts.tv_nsec) * 1e-9;
  };
  const double t0 = cpu_s();
  const MbraActions a = RunMbraOnEpisode(*net, e, device, batch, reuse_frames);
  return static_cast<double>(a.labels.size()) / std::max(cpu_s() - t0, 1e-9);
}

}  // namespace erz::nav
