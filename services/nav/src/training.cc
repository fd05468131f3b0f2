// Training MBRA (J_mbl) and LogoNav (J_il) from stored episodes, resumable (learning.h).
//
// One loop serves both kinds: a step is a batch of the dataset's deterministic epoch order
// (step s is batch s % steps_per_epoch of epoch s / steps_per_epoch), torch's generator is
// reseeded from (seed, s) before each step, and the checkpoint holds weights, AdamW state, the
// step and the curves. So a resumed run takes the same batches and the same dropout as one that
// never stopped, and ends with the same weights (same device and thread count).
#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <sys/file.h>
#include <torch/torch.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <map>
#include <optional>
#include <set>
#include <sstream>
#include <stdexcept>

#include "common/clock.h"
#include "common/files.h"
#include "common/random.h"
#include "curves.h"
#include "nav/checkpoint.h"
#include "nav/dataset.h"
#include "nav/depth.h"
#include "nav/learning.h"
#include "nav/model_store.h"
#include "nav/networks.h"
#include "nav/state_dict.h"
#include "nav/unicycle.h"
#include "pipeline/stages.h"
#include "pipeline/table.h"
#include "storage/blob_store.h"

namespace erz::nav {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

// torch::save of `value` (tensors, an optimizer) into `path`, durably and atomically.
template <typename T>
void SaveAtomically(const T& value, const fs::path& path) {
  std::ostringstream bytes;
  torch::save(value, bytes);
  WriteFileAtomic(path, bytes.str());
}

constexpr int kStateFormat = 1;
constexpr std::int64_t kMaxValidationSamples = 512;  // keeps each validation quick
constexpr double kGradClipNorm = 1.0;
constexpr double kLogIntervalS = 10.0;
constexpr std::uint64_t kStepSeedPurpose = 0x7472;  // rnd::MixSeed purpose of per-step seeds

struct Hyper {
  std::int64_t max_steps = 0;
  int batch_size = 0;
  double lr = 0;
  std::int64_t warmup_steps = 0;
};

// The size's defaults (learning.h). The paper batch of 100 does not fit two CPU cores' time
// budget; on CPU the paper size defaults to 16 (documented in learning.h).
Hyper Resolve(const TrainRequest& r, torch::Device device) {
  const bool small = r.size == "small";
  Hyper h;
  h.max_steps = r.max_steps > 0 ? r.max_steps : (small ? 2000 : 20000);
  h.batch_size = r.batch_size > 0 ? r.batch_size : (small ? 32 : (device.is_cuda() ? 100 : 16));
  const double release_lr = r.kind == "mbra" ? (small ? 1e-3 : 1e-5) : (small ? 1e-3 : 1e-4);
  h.lr = r.lr > 0 ? r.lr : release_lr;
  h.warmup_steps = std::clamp<std::int64_t>(h.max_steps / 20, 1, 500);
  return h;
}

// The cosine's span: [first, end) steps. Without a time limit [warm-up, max_steps); a
// time-limited call runs at lr (after the warm-up) until it has planned its end (end = 0).
struct Schedule {
  std::int64_t first = 0, end = 0;
};

// Linear warm-up to lr, then cosine decay to 1% of it over the schedule's span. A time-limited
// call also passes the fraction of its planned time used (time_progress; < 0: none): the decay
// follows whichever is further along, so that a call that slows down still anneals by its
// deadline.
double LearningRate(const Hyper& h, const Schedule& plan, std::int64_t step,
                    double time_progress = -1) {
  if (step < h.warmup_steps) return h.lr * static_cast<double>(step + 1) / h.warmup_steps;
  if (plan.end <= 0) return h.lr;
  const std::int64_t first = std::max(plan.first, h.warmup_steps);
  const double span = static_cast<double>(std::max<std::int64_t>(1, plan.end - first));
  const double progress = std::clamp(
      std::max(static_cast<double>(step - first) / span, time_progress), 0.0, 1.0);
  return h.lr * (0.01 + 0.99 * 0.5 * (1.0 + std::cos(M_PI * progress)));
}

// The exponential moving average of a module's parameters (buffers are taken as they are).
class WeightAverage {
 public:
  WeightAverage(torch::nn::Module& module, double decay) : module_(module), decay_(decay) {
    if (!enabled()) return;
    torch::NoGradGuard no_grad;
    for (const auto& p : module_.parameters()) shadow_.push_back(p.detach().clone());
  }
  bool enabled() const { return decay_ > 0; }
  // After optimizer step n (0-based).
  void Update(std::int64_t n) {
    if (!enabled()) return;
    torch::NoGradGuard no_grad;
    const double d = std::min(decay_, (1.0 + static_cast<double>(n)) / (10.0 + static_cast<double>(n)));
    const auto params = module_.parameters();
    for (std::size_t i = 0; i < params.size(); ++i) shadow_[i].mul_(d).add_(params[i].detach(), 1.0 - d);
  }
  // Swaps the averaged weights and the module's (twice restores).
  void Swap() {
    if (!enabled()) return;
    torch::NoGradGuard no_grad;
    const auto params = module_.parameters();
    for (std::size_t i = 0; i < params.size(); ++i) {
      torch::Tensor current = params[i].detach().clone();
      params[i].copy_(shadow_[i]);
      shadow_[i].copy_(current);
    }
  }
  void Save(const fs::path& path) const { SaveAtomically(shadow_, path); }
  void Load(const fs::path& path, torch::Device device) {
    std::vector<torch::Tensor> loaded;
    torch::load(loaded, path.string(), device);
    if (loaded.size() != shadow_.size()) {
      throw std::invalid_argument("train: " + path.string() + " holds " +
                                  std::to_string(loaded.size()) + " averaged tensors, expected " +
                                  std::to_string(shadow_.size()));
    }
    shadow_ = std::move(loaded);
  }

 private:
  torch::nn::Module& module_;
  double decay_;
  std::vector<torch::Tensor> shadow_;
};

// Validation and publishing see the averaged weights while this lives.
class AveragedWeights {
 public:
  explicit AveragedWeights(WeightAverage& average) : average_(average) { average_.Swap(); }
  ~AveragedWeights() { average_.Swap(); }
  AveragedWeights(const AveragedWeights&) = delete;
  AveragedWeights& operator=(const AveragedWeights&) = delete;

 private:
  WeightAverage& average_;
};

void Report(const ProgressFn& progress, const TrainProgress& p) {
  if (progress) progress(p);
}

bool HasLabels(storage::Store& store, const std::string& episode_id, int version) {
  for (const storage::StageOutput& o : store.ListStageOutputs(episode_id)) {
    if (o.stage == "labels" && o.version == version) return true;
  }
  return false;
}

bool HasStage(storage::Store& store, const std::string& episode_id, const std::string& stage) {
  for (const storage::StageOutput& o : store.ListStageOutputs(episode_id)) {
    if (o.stage == stage) return true;
  }
  return false;
}

// The request's episodes (sorted, unique), or every episode with labels at the current version.
std::vector<std::string> ResolveEpisodes(storage::Store& store, const TrainRequest& r) {
  std::set<std::string> ids(r.episodes.begin(), r.episodes.end());
  if (ids.empty()) {
    const int version = pipeline::StageVersion("labels");
    for (const storage::Episode& e : store.ListEpisodes()) {
      if (HasLabels(store, e.id, version)) ids.insert(e.id);
    }
  }
  return {ids.begin(), ids.end()};
}

// LogoNav on MBRA labels: the model whose labels are used (the request's, or the newest MBRA
// that relabeled at least one of the episodes), and the episodes it relabeled.
std::string ResolveMbraModel(storage::Store& store, const ModelStore& models, const TrainRequest& r,
                             std::vector<std::string>* episodes) {
  std::string id = r.mbra_model;
  if (!id.empty()) {
    ModelManifest m;
    try {
      m = models.Read(id);
    } catch (const std::out_of_range& e) {
      throw std::invalid_argument(std::string("train request: mbra_model: ") + e.what());
    }
    if (m.kind != "mbra") {
      throw std::invalid_argument("train request: mbra_model '" + id + "' is a " + m.kind +
                                  " model");
    }
  } else {
    for (const ModelManifest& m : models.List()) {
      if (m.kind != "mbra") continue;
      const std::string stage = MbraStage(m.id);
      if (std::any_of(episodes->begin(), episodes->end(),
                      [&](const std::string& e) { return HasStage(store, e, stage); })) {
        id = m.id;
        break;
      }
    }
    if (id.empty()) {
      throw std::invalid_argument(
          "train logonav on mbra labels: no MBRA model has relabeled any of the episodes (run "
          "relabel first)");
    }
  }
  const std::string stage = MbraStage(id);
  std::vector<std::string> kept;
  for (const std::string& e : *episodes) {
    if (HasStage(store, e, stage)) {
      kept.push_back(e);
    } else {
      spdlog::warn("train logonav: episode {} has no labels of {}; skipped", e, id);
    }
  }
  if (kept.empty()) {
    throw std::invalid_argument("train logonav on mbra labels: no episode was relabeled by " + id);
  }
  *episodes = std::move(kept);
  return id;
}

// The work dir's key: what decides the result (not the time limit, device, threads or how
// often it checkpoints).
std::string RunKey(const TrainRequest& r, const Hyper& h, const std::vector<std::string>& episodes,
                   const json& label_versions) {
  json k = r.ToJson();
  for (const char* volatile_field :
       {"max_minutes", "device", "threads", "checkpoint_every", "episodes", "mbra_model"}) {
    k.erase(volatile_field);
  }
  if (r.kind == "mbra") k.erase("labels");
  if (r.kind != "mbra") k.erase("depth");
  k["resolved"] = {{"max_steps", h.max_steps},
                   {"batch_size", h.batch_size},
                   {"lr", h.lr},
                   {"warmup_steps", h.warmup_steps}};
  k["episodes"] = episodes;
  k["label_versions"] = label_versions;
  k["key_format"] = 1;
  return r.kind + "-" + r.size + "-" + storage::Sha256Hex(k.dump()).substr(0, 16);
}

// ---- The checkpoint state (state.json beside the weights and optimizer files) ----

struct State {
  std::int64_t step = 0;
  double train_seconds = 0;
  std::int64_t samples = 0;
  internal::LossCurves curves;
  double window_sum = 0;  // the unfinished training-loss window
  std::int64_t window_n = 0;
  json last_terms = json::object();
  std::string weights, optimizer;  // file names in the work dir
  std::string ema;                 // the averaged weights' file (empty: none)
  Schedule schedule;
  bool done = false;               // published
  std::string model_id;
  std::string stopped;  // "max_steps" | "max_minutes" when done

  json ToJson() const {
    return {{"format", kStateFormat},         {"step", step},
            {"train_seconds", train_seconds}, {"samples", samples},
            {"curves", curves.ToJson()},      {"window", {{"sum", window_sum}, {"n", window_n}}},
            {"last_terms", last_terms},       {"weights", weights},
            {"optimizer", optimizer},         {"done", done},
            {"model_id", model_id},           {"stopped", stopped},
            {"ema", ema},
            {"schedule", {{"first", schedule.first}, {"end", schedule.end}}}};
  }
  static State FromJson(const json& j) {
    if (!j.is_object() || j.value("format", 0) != kStateFormat) {
      throw std::invalid_argument("state.json: unknown format");
    }
    State s;
    s.step = j.at("step").get<std::int64_t>();
    s.train_seconds = j.at("train_seconds").get<double>();
    s.samples = j.at("samples").get<std::int64_t>();
    s.curves = internal::LossCurves::FromJson(j.at("curves"));
    s.window_sum = j.at("window").at("sum").get<double>();
    s.window_n = j.at("window").at("n").get<std::int64_t>();
    s.last_terms = j.value("last_terms", json::object());
    s.weights = j.at("weights").get<std::string>();
    s.optimizer = j.at("optimizer").get<std::string>();
    s.done = j.at("done").get<bool>();
    s.model_id = j.at("model_id").get<std::string>();
    s.stopped = j.value("stopped", "");
    s.ema = j.value("ema", "");
    if (j.contains("schedule")) {
      s.schedule.first = j.at("schedule").at("first").get<std::int64_t>();
      s.schedule.end = j.at("schedule").at("end").get<std::int64_t>();
    }
    if (s.step < 0) throw std::invalid_argument("state.json: negative step");
    return s;
  }
};

std::optional<State> ReadState(const fs::path& work) {
  const fs::path path = work / "state.json";
  std::error_code ec;
  if (!fs::exists(path, ec)) return std::nullopt;
  try {
    std::ifstream in(path);
    State s = State::FromJson(json::parse(in));
    if (!fs::exists(work / s.weights) || !fs::exists(work / s.optimizer) ||
        (!s.ema.empty() && !fs::exists(work / s.ema))) {
      throw std::invalid_argument("state.json names missing files");
    }
    return s;
  } catch (const std::exception& e) {
    spdlog::warn("train: ignoring the unreadable checkpoint in {}: {}", work.string(), e.what());
    return std::nullopt;
  }
}

// ---- Kinds ----

// Loss of one batch; `terms` gets the MBRA terms (unweighted) when not null.
struct Objective {
  virtual ~Objective() = default;
  virtual torch::nn::Module& module() = 0;
  virtual std::int64_t size() const = 0;
  virtual std::vector<std::int64_t> Order(int epoch) const = 0;
  virtual torch::Tensor Loss(const std::vector<std::int64_t>& indices, int epoch,
                             std::map<std::string, double>* terms) = 0;
};

class MbraObjective : public Objective {
 public:
  MbraObjective(MbraNet net, const MbraDataset* data, torch::Device device)
      : net_(std::move(net)), data_(data), device_(device) {}
  torch::nn::Module& module() override { return *net_; }
  std::int64_t size() const override { return data_->size(); }
  std::vector<std::int64_t> Order(int epoch) const override { return data_->EpochOrder(epoch); }
  torch::Tensor Loss(const std::vector<std::int64_t>& indices, int epoch,
                     std::map<std::string, double>* terms) override {
    const MbraBatch b = data_->Batch(indices, epoch);
    const auto d = [&](const torch::Tensor& t) { return t.to(device_); };
    const MbraOutput out =
        net_->forward(d(b.obs), d(b.goal_img), d(b.robot_size), d(b.delay), d(b.vel_past));
    MbraLossInputs in{.v = out.v,
                      .w = out.w,
                      .past_v = d(b.past_v),
                      .past_w = d(b.past_w),
                      .delay = d(b.delay).reshape({-1}),
                      .goal = d(b.goal),
                      .mask = d(b.mask),
                      .dist_pred = out.dist,
                      .dist_target = d(b.dist_target),
                      .robot_radius = d(b.robot_size).reshape({-1})};
    if (b.points.defined()) {
      in.points = d(b.points);
      in.point_weight = d(b.point_weight);
    }
    const MbraLossTerms t = MbraLoss(in);
    if (terms) {
      (*terms)["goal_final"] += t.goal_final.item<double>();
      (*terms)["goal_all"] += t.goal_all.item<double>();
      (*terms)["smooth"] += t.smooth.item<double>();
      (*terms)["collision"] += t.collision.item<double>();
      (*terms)["dist"] += t.dist.item<double>();
    }
    return t.total;
  }

 private:
  MbraNet net_;
  const MbraDataset* data_;
  torch::Device device_;
};

class LogoNavObjective : public Objective {
 public:
  LogoNavObjective(LogoNavNet net, const LogoNavDataset* data, torch::Device device)
      : net_(std::move(net)), data_(data), device_(device) {}
  torch::nn::Module& module() override { return *net_; }
  std::int64_t size() const override { return data_->size(); }
  std::vector<std::int64_t> Order(int epoch) const override { return data_->EpochOrder(epoch); }
  torch::Tensor Loss(const std::vector<std::int64_t>& indices, int epoch,
                     std::map<std::string, double>*) override {
    const LogoNavBatch b = data_->Batch(indices, epoch);
    const torch::Tensor pred = net_->forward(b.obs.to(device_), b.goal_pose.to(device_));
    return ImitationLoss(pred, b.label.to(device_), b.mask.to(device_));
  }

 private:
  LogoNavNet net_;
  const LogoNavDataset* data_;
  torch::Device device_;
};

// Mean validation loss over up to kMaxValidationSamples of epoch 0's order (a fixed subset),
// weighted by batch size; MBRA terms averaged the same way into `terms`.
double Validate(Objective& train_side, Objective& val, int batch, json* terms) {
  torch::nn::Module& m = train_side.module();
  m.eval();
  torch::NoGradGuard no_grad;
  const std::vector<std::int64_t> order = val.Order(0);
  const std::int64_t n = std::min<std::int64_t>(val.size(), kMaxValidationSamples);
  double sum = 0;
  std::map<std::string, double> term_sums;
  for (std::int64_t i = 0; i < n; i += batch) {
    const std::vector<std::int64_t> idx(order.begin() + i,
                                        order.begin() + std::min<std::int64_t>(n, i + batch));
    std::map<std::string, double> t;
    sum += val.Loss(idx, 0, &t).item<double>() * static_cast<double>(idx.size());
    for (const auto& [k, v] : t) term_sums[k] += v * static_cast<double>(idx.size());
  }
  m.train();
  if (terms) {
    *terms = json::object();
    for (const auto& [k, v] : term_sums) (*terms)[k] = v / static_cast<double>(n);
  }
  return sum / static_cast<double>(n);
}

// Writes weights, optimizer and state (in that order, each atomically; state.json names the
// files, so a crash between them leaves the previous consistent set) and the curves.
void SaveCheckpoint(const fs::path& work, torch::nn::Module& module,
                    torch::optim::Optimizer& optimizer, const WeightAverage& average,
                    State* state, const std::string& title) {
  const std::string suffix = std::to_string(state->step) + ".pt";
  const std::string weights = "weights-" + suffix, opt = "optimizer-" + suffix;
  const std::string ema = average.enabled() ? "ema-" + suffix : "";
  SaveStateDict(module, work / weights);
  SaveAtomically(optimizer, work / opt);
  if (!ema.empty()) average.Save(work / ema);
  state->weights = weights;
  state->optimizer = opt;
  state->ema = ema;
  WriteFileAtomic(work / "state.json", state->ToJson().dump());
  // Earlier checkpoints (and leftovers of an interrupted save) are no longer needed.
  std::error_code ec;
  for (fs::directory_iterator it(work, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    const bool ours = name.starts_with("weights-") || name.starts_with("optimizer-") ||
                      name.starts_with("ema-") || IsAtomicWriteTemp(it->path());
    if (ours && name != weights && name != opt && name != ema) fs::remove(it->path(), ec);
  }
  internal::WriteCurves(state->curves, title, work);
}

json Architecture(const std::string& kind, const NetConfig& config, std::int64_t parameters) {
  json a = {{"net", config.ToJson()}, {"parameters", parameters}};
  const json obs = {-1, 3 * kContextFrames, kImageSize, kImageSize};
  if (kind == "mbra") {
    a["inputs"] = {{"obs", obs},
                   {"goal_img", {-1, 3, kImageSize, kImageSize}},
                   {"robot_size", {-1, 1, 1}},
                   {"delay", {-1, 1, 1}},
                   {"vel_past", {-1, 2 * kPastCommands, 1}}};
    a["outputs"] = {{"v", {-1, kActionSteps}}, {"w", {-1, kActionSteps}}, {"dist", {-1, 1}}};
  } else {
    a["inputs"] = {{"obs", obs}, {"goal_pose", {-1, 4}}};
    a["outputs"] = {{"waypoints", {-1, kActionSteps, 4}}};
  }
  return a;
}

json Normalization(const NetConfig& config) {
  return {{"image_mean", {0.485, 0.456, 0.406}},
          {"image_std", {0.229, 0.224, 0.225}},
          {"image_size", kImageSize},
          {"context_frames", kContextFrames},
          {"context_spacing_s", kContextSpacingS},
          {"goal_unit_m", kGoalUnitM},
          {"label_unit_m", kLabelUnitM},
          {"dt_s", kStepDtS},
          {"steps", kActionSteps},
          {"max_linear_mps", config.max_linear_mps},
          {"max_angular_rps", config.max_angular_rps}};
}

// The MBRA labeling of an episode aligned with its labels (by frame_seq, else time).
std::vector<std::optional<pipeline::ActionLabel>> AlignMbraLabels(
    const EpisodeData& data, const std::vector<pipeline::LabelingRow>& rows) {
  std::map<std::int64_t, const pipeline::LabelingRow*> by_seq;
  std::map<double, const pipeline::LabelingRow*> by_t;
  for (const pipeline::LabelingRow& r : rows) {
    if (r.frame_seq >= 0) by_seq[r.frame_seq] = &r;
    by_t[r.t_unix_s] = &r;
  }
  std::vector<std::optional<pipeline::ActionLabel>> out(data.labels.size());
  for (std::size_t i = 0; i < data.labels.size(); ++i) {
    const pipeline::Label& l = data.labels[i];
    const pipeline::LabelingRow* row = nullptr;
    if (l.frame_seq >= 0) {
      if (auto it = by_seq.find(l.frame_seq); it != by_seq.end()) row = it->second;
    } else if (auto it = by_t.lower_bound(l.t_unix_s - 1e-6);
               it != by_t.end() && it->first <= l.t_unix_s + 1e-6) {
      row = it->second;
    }
    if (row && std::abs(row->t_unix_s - l.t_unix_s) < 1e-3) out[i] = row->action;
  }
  return out;
}

json CurveTail(const std::vector<internal::CurvePoint>& c) {
  return c.empty() ? json(nullptr) : json(c.back().loss);
}

}  // namespace

namespace {

// An exclusive flock on <work>/.lock; throws std::runtime_error (retryable) when another
// process or thread holds it.
class RunLock {
 public:
  RunLock(const fs::path& work, const std::string& run_key) {
    const fs::path path = work / ".lock";
    fd_ = ::open(path.c_str(), O_CREAT | O_RDWR | O_CLOEXEC, 0644);
    if (fd_ < 0) throw std::runtime_error("train: cannot open " + path.string());
    if (::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
      ::close(fd_);
      throw std::runtime_error("train: run " + run_key +
                               " is being trained by another process right now");
    }
  }
  ~RunLock() { ::close(fd_); }
  RunLock(const RunLock&) = delete;
  RunLock& operator=(const RunLock&) = delete;

 private:
  int fd_ = -1;
};

}  // namespace

TrainResult Train(storage::Store& store, const fs::path& data_dir, const TrainRequest& request,
                  const ProgressFn& progress, const CancelFn& cancel, const DepthFactory& sim_depth) {
  request.Validate();
  const auto t_start = Clock::now();
  const auto elapsed_s = [&] {
    return std::chrono::duration<double>(Clock::now() - t_start).count();
  };
  const torch::Device device = ResolveDevice(request.device);
  if (request.threads > 0) torch::set_num_threads(request.threads);
  const Hyper hyper = Resolve(request, device);
  const bool is_mbra = request.kind == "mbra";
  const LabelSource label_source = is_mbra ? LabelSource::kEkf : ParseLabelSource(request.labels);
  ModelStore models(data_dir);
  Report(progress, {.total_steps = hyper.max_steps, .phase = "loading"});

  // Which data, and the run it makes.
  std::vector<std::string> episode_ids = ResolveEpisodes(store, request);
  if (episode_ids.empty()) {
    throw std::invalid_argument("train " + request.kind +
                                ": no episode with labels (run the pipeline first)");
  }
  std::string mbra_model;
  if (!is_mbra && label_source == LabelSource::kMbra) {
    mbra_model = ResolveMbraModel(store, models, request, &episode_ids);
  }
  json label_versions = {{"labels", pipeline::StageVersion("labels")}};
  if (!mbra_model.empty()) label_versions["mbra_model"] = mbra_model;
  const std::string run_key = RunKey(request, hyper, episode_ids, label_versions);
  const fs::path work = models.WorkDir(run_key);
  // One trainer per run: a second one (another worker, a local fleetctl) would interleave its
  // checkpoints with ours. Held until Train returns; the kernel drops it if the process dies.
  const RunLock lock(work, run_key);
  std::optional<State> saved = ReadState(work);

  // A finished run (max_steps reached) returns its model again.
  if (saved && saved->done && saved->step >= hyper.max_steps) {
    try {
      const ModelManifest m = models.Read(saved->model_id);
      spdlog::info("train {}: run {} finished before as {}", request.kind, run_key, m.id);
      return {.model_id = m.id,
              .model_dir = models.ModelDir(m.id),
              .steps = saved->step,
              .already_done = true,
              .seconds = m.training.value("seconds", 0.0),
              .samples_per_s = m.training.value("samples_per_s", 0.0),
              .metrics = m.metrics};
    } catch (const std::exception& e) {
      spdlog::warn("train {}: model {} of run {} is gone ({}); publishing it again", request.kind,
                   saved->model_id, run_key, e.what());
    }
  }

  // Load the episodes; one that fails is skipped.
  const fs::path cache_dir = data_dir / "cache" / "frames96";
  std::vector<EpisodeData> data;
  std::vector<std::vector<std::optional<pipeline::ActionLabel>>> mbra_labels;
  for (std::size_t i = 0; i < episode_ids.size(); ++i) {
    const std::string& id = episode_ids[i];
    try {
      EpisodeData e = LoadEpisodeData(store, id, {.cache_dir = cache_dir});
      if (!mbra_model.empty()) {
        const std::optional<storage::StageOutput> out =
            store.GetStageOutput(id, MbraStage(mbra_model), 1);
        if (!out) throw storage::NotFoundError("no " + MbraStage(mbra_model) + " output");
        auto aligned =
            AlignMbraLabels(e, pipeline::DecodeLabeling(pipeline::DecodeTables(out->data)));
        if (std::none_of(aligned.begin(), aligned.end(),
                         [](const auto& a) { return a.has_value(); })) {
          throw std::invalid_argument("its MBRA labels match none of its labeled frames");
        }
        mbra_labels.push_back(std::move(aligned));
      }
      data.push_back(std::move(e));
    } catch (const std::exception& e) {
      spdlog::warn("train {}: skipping episode {}: {}", request.kind, id, e.what());
    }
    Report(progress,
           {.total_steps = hyper.max_steps, .elapsed_s = elapsed_s(), .phase = "loading"});
  }
  if (data.empty()) {
    throw std::invalid_argument("train " + request.kind + ": none of the " +
                                std::to_string(episode_ids.size()) + " episodes could be loaded");
  }
  std::vector<std::string> loaded_ids;
  for (const EpisodeData& e : data) loaded_ids.push_back(e.episode_id);
  const Split split = SplitEpisodes(loaded_ids, request.validation_fraction, request.seed);
  std::map<std::string, std::size_t> index_of;
  for (std::size_t i = 0; i < data.size(); ++i) index_of[data[i].episode_id] = i;
  const auto pointers = [&](const std::vector<std::string>& ids) {
    std::vector<const EpisodeData*> p;
    for (const std::string& id : ids) p.push_back(&data[index_of.at(id)]);
    return p;
  };
  const auto mbra_for = [&](const std::vector<std::string>& ids) {
    std::vector<std::vector<std::optional<pipeline::ActionLabel>>> m;
    if (mbra_labels.empty()) return m;
    for (const std::string& id : ids) m.push_back(mbra_labels[index_of.at(id)]);
    return m;
  };

  // Networks, data sets and the objective.
  torch::manual_seed(request.seed);
  NetConfig config = NetConfig::For(ParseNetSize(request.size));
  // MBRA's output range: the release's for paper, the embodiment's for small (learning.h).
  if (request.size == "small") {
    double nominal_v = 0, nominal_w = 0;
    for (const EpisodeData& e : data) {
      nominal_v = std::max(nominal_v, e.max_linear_mps);
      nominal_w = std::max(nominal_w, e.max_angular_rps);
    }
    config.max_linear_mps = request.max_linear_mps > 0 ? request.max_linear_mps
                                                       : nominal_v * kEmbodimentSpeedMargin;
    config.max_angular_rps = request.max_angular_rps > 0 ? request.max_angular_rps
                                                         : nominal_w * kEmbodimentTurnMargin;
    config.Validate();
  }
  const SamplingOptions train_sampling{.turn_oversample = request.turn_oversample,
                                       .mirror = request.mirror,
                                       .relabel_context = request.relabel_context,
                                       .max_linear_mps = config.max_linear_mps,
                                       .max_angular_rps = config.max_angular_rps};
  // Validation sees the samples as they are, with relabeling's context.
  SamplingOptions val_sampling = train_sampling;
  val_sampling.turn_oversample = 0;
  val_sampling.mirror = 0;
  val_sampling.relabel_context = 1;
  if (is_mbra && request.depth == "sim" && !sim_depth) {
    throw std::invalid_argument(
        "train: depth \"sim\" needs the simulator's depth source, which this program does not "
        "supply (use the worker or fleetctl)");
  }
  std::unique_ptr<DepthSource> depth =
      is_mbra && request.depth == "sim" ? sim_depth(data_dir) : NoDepth();
  std::optional<MbraDataset> mbra_train, mbra_val;
  std::optional<LogoNavDataset> logo_train, logo_val;
  std::unique_ptr<Objective> objective, validation;
  std::shared_ptr<torch::nn::Module> module_ptr;
  if (is_mbra) {
    MbraNet net(config);
    net->to(device);
    module_ptr = net.ptr();
    mbra_train.emplace(pointers(split.train), request.seed, depth.get(), train_sampling);
    objective = std::make_unique<MbraObjective>(net, &*mbra_train, device);
    if (!split.validation.empty()) {
      mbra_val.emplace(pointers(split.validation), request.seed, depth.get(), val_sampling);
      validation = std::make_unique<MbraObjective>(net, &*mbra_val, device);
    }
  } else {
    LogoNavNet net(config);
    net->to(device);
    module_ptr = net.ptr();
    logo_train.emplace(pointers(split.train), label_source, request.seed, mbra_for(split.train),
                       train_sampling);
    objective = std::make_unique<LogoNavObjective>(net, &*logo_train, device);
    if (!split.validation.empty()) {
      logo_val.emplace(pointers(split.validation), label_source, request.seed,
                       mbra_for(split.validation), val_sampling);
      validation = std::make_unique<LogoNavObjective>(net, &*logo_val, device);
    }
  }
  if (validation && validation->size() == 0) validation.reset();
  torch::nn::Module& module = *module_ptr;
  if (objective->size() == 0) {
    throw std::invalid_argument("train " + request.kind +
                                ": the training episodes give no samples");
  }
  torch::optim::AdamW optimizer(module.parameters(), torch::optim::AdamWOptions(hyper.lr));
  WeightAverage average(module, request.ema);

  // Resume.
  State state;
  bool resumed = false;
  if (saved) {
    state = *saved;
    LoadStateDict(module, work / state.weights);
    torch::load(optimizer, (work / state.optimizer).string(), device);
    if (average.enabled() && !state.ema.empty()) average.Load(work / state.ema, device);
    state.done = false;
    resumed = true;
    spdlog::info("train {}: resuming run {} at step {}", request.kind, run_key, state.step);
  }

  const std::string title = request.kind + "-" + request.size + " (" + run_key + ")";
  const int batch = hyper.batch_size;
  const std::int64_t steps_per_epoch = std::max<std::int64_t>(1, objective->size() / batch);
  const std::int64_t log_every = std::clamp<std::int64_t>(
      hyper.max_steps / 200, 1, static_cast<std::int64_t>(request.checkpoint_every));
  const double max_s = request.max_minutes * 60.0;
  module.train();

  TrainProgress p{.total_steps = hyper.max_steps};
  const auto fill = [&](double val_loss, const std::string& phase) {
    p.step = state.step;
    p.epoch = static_cast<int>(state.step / steps_per_epoch);
    p.train_loss = state.curves.train.empty() ? 0 : state.curves.train.back().loss;
    p.validation_loss = val_loss;
    p.elapsed_s = elapsed_s();
    p.phase = phase;
  };
  const auto validate = [&] {
    if (!validation) return -1.0;
    fill(-1, "validating");
    Report(progress, p);
    const AveragedWeights averaged(average);
    const double loss = Validate(*objective, *validation, batch, &state.last_terms);
    state.curves.validation.push_back({state.step, loss});
    return loss;
  };
  if (state.step == 0 && state.curves.validation.empty()) validate();  // the untrained baseline

  const auto t_train = Clock::now();
  std::int64_t samples_now = 0;
  const auto train_s = [&] {
    return std::chrono::duration<double>(Clock::now() - t_train).count();
  };
  const double seconds_before = state.train_seconds;
  const auto checkpoint = [&] {
    state.train_seconds = seconds_before + train_s();
    SaveCheckpoint(work, module, optimizer, average, &state, title);
  };
  // The schedule: without a time limit the cosine spans the run; with one, this call plans it.
  state.schedule = max_s > 0 ? Schedule{state.step, 0} : Schedule{0, hyper.max_steps};
  const std::int64_t first_step = state.step;
  double plan_t0_s = 0, plan_t1_s = 0;  // the planned part of a time-limited call (elapsed_s)
  const auto time_progress = [&] {
    if (max_s <= 0 || state.schedule.end <= 0) return -1.0;
    return (elapsed_s() - plan_t0_s) / std::max(1e-9, plan_t1_s - plan_t0_s);
  };
  double last_lr = hyper.lr;
  Hyper schedule_hyper = hyper;  // a time-limited call shortens its warm-up when it plans
  std::string stopped = "max_steps";
  int order_epoch = -1;
  std::vector<std::int64_t> order;
  double last_log_s = 0;
  while (state.step < hyper.max_steps &&
         (state.schedule.end <= 0 || state.step < state.schedule.end)) {
    if (cancel && cancel()) {
      checkpoint();
      throw TrainingCancelled("train " + request.kind + ": cancelled at step " +
                              std::to_string(state.step) + " (checkpoint kept)");
    }
    // At least one step per call, so that reruns under a time limit always progress.
    if (max_s > 0 && samples_now > 0 && elapsed_s() >= max_s) {
      stopped = "max_minutes";
      break;
    }
    // Plan the end of a time-limited call from its measured step rate (validation included,
    // as it will recur), so that the cosine has annealed when the budget ends.
    if (max_s > 0 && state.schedule.end <= 0 && state.step - first_step >= kPlanProbeSteps) {
      const double rate = static_cast<double>(state.step - first_step) / std::max(1e-9, train_s());
      const double left_s = std::max(0.0, 0.97 * max_s - elapsed_s());
      state.schedule.first = state.step;
      state.schedule.end = std::clamp<std::int64_t>(
          state.step + static_cast<std::int64_t>(rate * left_s), state.step + 1, hyper.max_steps);
      plan_t0_s = elapsed_s();
      plan_t1_s = 0.97 * max_s;
      // The warm-up takes at most a twentieth of what the budget allows.
      schedule_hyper.warmup_steps = std::clamp<std::int64_t>(
          state.schedule.end / 20, std::min<std::int64_t>(state.step, hyper.warmup_steps),
          hyper.warmup_steps);
      spdlog::info("train {}-{}: {:.2f} steps/s, {:.0f} s left: the schedule ends at step {}",
                   request.kind, request.size, rate, left_s, state.schedule.end);
    }
    const int epoch = static_cast<int>(state.step / steps_per_epoch);
    if (epoch != order_epoch) {
      order = objective->Order(epoch);
      order_epoch = epoch;
    }
    const std::int64_t first = (state.step % steps_per_epoch) * batch;
    const std::vector<std::int64_t> indices(
        order.begin() + first,
        order.begin() +
            std::min<std::int64_t>(first + batch, static_cast<std::int64_t>(order.size())));
    torch::manual_seed(
        rnd::MixSeed(request.seed, static_cast<std::uint64_t>(state.step), kStepSeedPurpose));
    const double tp = time_progress();
    if (tp >= 1) {
      stopped = "max_minutes";
      break;
    }
    const double lr = LearningRate(schedule_hyper, state.schedule, state.step, tp);
    last_lr = lr;
    for (auto& group : optimizer.param_groups()) {
      static_cast<torch::optim::AdamWOptions&>(group.options()).lr(lr);
    }
    std::map<std::string, double> terms;
    const torch::Tensor loss = objective->Loss(indices, epoch, is_mbra ? &terms : nullptr);
    const double loss_value = loss.item<double>();
    if (!std::isfinite(loss_value)) {
      // Deterministic: a retry would diverge again, so it is refused as a bad request.
      throw std::invalid_argument("train " + request.kind + ": the loss diverged (" +
                               std::to_string(loss_value) + ") at step " +
                               std::to_string(state.step));
    }
    optimizer.zero_grad();
    loss.backward();
    torch::nn::utils::clip_grad_norm_(module.parameters(), kGradClipNorm);
    optimizer.step();
    average.Update(state.step);
    ++state.step;
    state.samples += static_cast<std::int64_t>(indices.size());
    samples_now += static_cast<std::int64_t>(indices.size());
    state.window_sum += loss_value;
    ++state.window_n;
    if (!validation && is_mbra) state.last_terms = terms;

    const bool at_end = state.step == hyper.max_steps || state.step == state.schedule.end;
    const bool validate_now = state.step % request.checkpoint_every == 0 || at_end;
    if (state.step % log_every == 0 || validate_now) {
      state.curves.train.push_back(
          {state.step, state.window_sum / static_cast<double>(state.window_n)});
      state.window_sum = 0;
      state.window_n = 0;
      double val_loss = -1;
      if (validate_now) val_loss = validate();
      p.samples_per_s = samples_now / std::max(1e-9, train_s());
      fill(val_loss, "training");
      Report(progress, p);
    }
    if (state.step % request.checkpoint_every == 0 && !at_end) checkpoint();
    if (elapsed_s() - last_log_s >= kLogIntervalS) {
      last_log_s = elapsed_s();
      spdlog::info("train {}-{}: step {}/{} loss {:.4g} lr {:.3g} {:.1f} samples/s", request.kind,
                   request.size, state.step, hyper.max_steps, loss_value, lr,
                   samples_now / std::max(1e-9, train_s()));
    }
  }
  // The planned end of a time-limited call is the clock's stop too.
  if (stopped == "max_steps" && state.step < hyper.max_steps) stopped = "max_minutes";
  // Stopped by the clock: the curves end where it stopped.
  if (stopped == "max_minutes") {
    if (state.window_n > 0) {
      state.curves.train.push_back(
          {state.step, state.window_sum / static_cast<double>(state.window_n)});
      state.window_sum = 0;
      state.window_n = 0;
    }
    if (state.curves.validation.empty() || state.curves.validation.back().step != state.step) {
      validate();
    }
  }
  checkpoint();

  // Publish.
  fill(-1, "publishing");
  Report(progress, p);
  const double samples_per_s = samples_now / std::max(1e-9, train_s());
  ModelManifest m;
  m.kind = request.kind;
  m.size = request.size;
  m.architecture = Architecture(request.kind, config, CountParameters(module));
  m.normalization = Normalization(config);
  m.training = {{"request", request.ToJson()},
                {"run_key", run_key},
                {"steps", state.step},
                {"epochs", static_cast<double>(state.samples) / objective->size()},
                {"seconds", state.train_seconds},
                {"samples_per_s", samples_per_s},
                {"device", device.str()},
                {"resumed", resumed},
                {"stopped", stopped},
                {"batch_size", batch},
                {"lr", hyper.lr},
                {"max_steps", hyper.max_steps},
                {"warmup_steps", hyper.warmup_steps},
                {"schedule", max_s > 0 ? "linear warm-up, cosine to 1% planned for the time budget"
                                       : "linear warm-up, cosine to 1%"},
                {"schedule_span", {state.schedule.first, state.schedule.end}},
                {"final_lr", last_lr},
                {"ema", request.ema},
                {"optimizer", "AdamW"},
                {"grad_clip_norm", kGradClipNorm}};
  m.lineage = {{"episodes", {{"train", split.train}, {"validation", split.validation}}},
               {"labels", is_mbra ? std::string("ekf goal poses") : LabelSourceName(label_source)},
               {"label_versions", label_versions},
               {"depth", depth->name()}};
  m.metrics = {{"train_loss", CurveTail(state.curves.train)},
               {"validation_loss", CurveTail(state.curves.validation)},
               {"validation_loss_initial",  // of the untrained network (step 0)
                state.curves.validation.empty() || state.curves.validation.front().step != 0
                    ? json(nullptr)
                    : json(state.curves.validation.front().loss)},
               {"samples_per_s", samples_per_s}};
  if (is_mbra) m.metrics["loss_terms"] = state.last_terms;
  const fs::path staged = models.StagingDir();
  fs::path model_dir;
  try {
    const AveragedWeights averaged(average);
    m = WriteCheckpoint(module, m, staged);
    internal::WriteCurves(state.curves, m.id, staged);
    model_dir = models.Publish(staged, m.id);
  } catch (...) {
    std::error_code ec;
    fs::remove_all(staged, ec);
    throw;
  }
  state.done = true;
  state.model_id = m.id;
  state.stopped = stopped;
  WriteFileAtomic(work / "state.json", state.ToJson().dump());
  spdlog::info("train {}: published {} after {} steps ({:.0f} s, {:.1f} samples/s)", request.kind,
               m.id, state.step, state.train_seconds, samples_per_s);
  return {.model_id = m.id,
          .model_dir = model_dir,
          .steps = state.step,
          .resumed = resumed,
          .seconds = state.train_seconds,
          .samples_per_s = samples_per_s,
          .metrics = m.metrics};
}

}  // namespace erz::nav
