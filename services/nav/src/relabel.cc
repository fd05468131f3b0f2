// MBRA relabeling of stored episodes, and the inference benchmark (learning.h).
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <chrono>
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

}  // namespace

RelabelResult Relabel(storage::Store& store, const fs::path& data_dir, const std::string& model_id,
                      const std::string& episode_id, const std::string& device_name,
                      int batch_size) {
  if (batch_size < 1) throw std::invalid_argument("Relabel: batch_size must be >= 1");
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

  std::vector<pipeline::LabelingRow> rows;
  std::int64_t skipped = 0;
  std::vector<int> pending;
  std::vector<torch::Tensor> obs, goal;
  const auto flush = [&] {
    if (pending.empty()) return;
    const auto n = static_cast<std::int64_t>(pending.size());
    torch::Tensor vel_past = torch::zeros({n, 2 * kPastCommands, 1});
    vel_past.slice(1, 0, kPastCommands).fill_(kRelabelPastV);
    vel_past.slice(1, kPastCommands, 2 * kPastCommands).fill_(kRelabelPastW);
    MbraOutput out;
    {
      std::lock_guard<std::mutex> lock(model->mu);
      torch::NoGradGuard no_grad;
      model->net->eval();
      out = model->net->forward(torch::stack(obs).to(device), torch::stack(goal).to(device),
                                torch::full({n, 1, 1}, kRelabelRadiusM).to(device),
                                torch::full({n, 1, 1}, kRelabelDelaySteps).to(device),
                                vel_past.to(device));
    }
    const torch::Tensor v = out.v.to(torch::kCPU, torch::kFloat).contiguous();
    const torch::Tensor w = out.w.to(torch::kCPU, torch::kFloat).contiguous();
    for (std::int64_t i = 0; i < n; ++i) {
      const pipeline::Label& l = data.labels[pending[i]];
      rows.push_back({.t_unix_s = l.t_unix_s,
                      .frame_seq = l.frame_seq,
                      .segment = l.segment,
                      .action = Integrate(v.data_ptr<float>() + i * kActionSteps,
                                          w.data_ptr<float>() + i * kActionSteps)});
    }
    pending.clear();
    obs.clear();
    goal.clear();
  };
  for (int i = 0; i < static_cast<int>(data.labels.size()); ++i) {
    std::optional<RelabelInput> in = MakeRelabelInput(data, i);
    if (!in) {
      ++skipped;
      continue;
    }
    pending.push_back(i);
    obs.push_back(std::move(in->obs));
    goal.push_back(std::move(in->goal_img));
    if (static_cast<int>(pending.size()) == batch_size) flush();
  }
  flush();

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

}  // namespace erz::nav
