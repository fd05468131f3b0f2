// fleetctl's learning commands: training MBRA and LogoNav, MBRA relabeling, and the trained
// models on disk.
//
//   fleetctl --data DIR train mbra|logonav [--size small|paper] [--labels raw|ekf|mbra]
//            [--mbra-model ID] [--episode ID...] [--max-minutes M] [--max-steps N] [--batch B]
//            [--lr X] [--seed S] [--device auto|cpu|cuda] [--depth none|sim] [--enqueue] [--json]
//   fleetctl --data DIR relabel --model ID (--all | EPISODE...) [--enqueue] [--json]
//   fleetctl --data DIR models list [--json] | models show ID
//   fleetctl --data DIR models init logonav [--size small|paper] [--seed N] [--nan] [--json]
//            a randomly initialized LogoNav (untrained: for tests and benchmarks; its manifest's
//            training says "random init"); --nan fills its weights with NaN, a model that fails
//            the edge agent's smoke test (for rollback tests)
//
// train and relabel run here, in the foreground, through the same code the worker's
// train-mbra / train-logonav / relabel jobs run (nav/learning.h); rerunning an interrupted
// train resumes from its last checkpoint. With --enqueue they queue the jobs for the worker pool
// instead and print the job ids.
#include <cmath>
#include <cstdio>
#include <iostream>
#include <limits>
#include <memory>

#include "commands.h"
#include "common/clock.h"
#include "nav/model_store.h"
#include "nav/train_request.h"
#include "pipeline/stages.h"
#ifdef ERZ_HAVE_TORCH
#include "nav/checkpoint.h"
#include "nav/dataset.h"
#include "nav/learning.h"
#include "nav/networks.h"
#include "nav/sim_depth.h"
#endif

namespace erz::fleetctl {
namespace {

namespace fs = std::filesystem;

struct TrainArgs {
  std::string kind, size = "small", labels = "mbra", mbra_model, device = "auto", depth = "none";
  std::vector<std::string> episodes;
  double max_minutes = 0, lr = 0;
  double max_linear_mps = 0, max_angular_rps = 0;
  double ema = 0.999, turn_oversample = 0.5, mirror = 0.5, relabel_context = 0.5;
  std::int64_t max_steps = 0;
  int batch = 0;
  std::uint64_t seed = 1;
  bool enqueue = false, json = false;
};

struct RelabelArgs {
  std::string model, device = "auto";
  std::vector<std::string> episodes;
  bool all = false, enqueue = false, json = false;
};

nlohmann::json RequestJson(const TrainArgs& a) {
  nlohmann::json j = {{"kind", a.kind},          {"size", a.size},
                      {"labels", a.labels},      {"mbra_model", a.mbra_model},
                      {"episodes", a.episodes},  {"max_minutes", a.max_minutes},
                      {"max_steps", a.max_steps}, {"batch_size", a.batch},
                      {"lr", a.lr},              {"seed", a.seed},
                      {"device", a.device},      {"depth", a.depth},
                      {"max_linear_mps", a.max_linear_mps},
                      {"max_angular_rps", a.max_angular_rps},
                      {"ema", a.ema},
                      {"turn_oversample", a.turn_oversample},
                      {"mirror", a.mirror},
                      {"relabel_context", a.relabel_context}};
  return j;
}

std::string TrainJobKind(const std::string& kind) { return "train-" + kind; }

// Enqueues; when the same job (dedupe key) exists and has finished (done, or dead), it is run
// again: a train continues or returns its model, a relabel sees the episode's current labels.
storage::EnqueueResult EnqueueOrRetry(storage::Store& store, const storage::JobSpec& spec) {
  storage::EnqueueResult r = store.EnqueueJob(spec);
  if (!r.created) {
    const std::optional<storage::Job> job = store.GetJob(r.id);
    if (job && (job->state == "done" || job->state == "dead")) {
      store.RetryJob(r.id);
      r.created = true;
    }
  }
  return r;
}

// Episodes to relabel: the named ones, or with --all every episode whose labels stage has run.
std::vector<std::string> RelabelEpisodes(storage::Store& store, const RelabelArgs& a) {
  if (!a.all) return a.episodes;
  std::vector<std::string> ids;
  for (const storage::Episode& e : store.ListEpisodes()) {
    if (store.GetStageOutput(e.id, "labels", pipeline::StageVersion("labels"))) {
      ids.push_back(e.id);
    }
  }
  return ids;
}

int Train(const DataLocation& data, const TrainArgs& a) {
  // A queued job trains on its worker's --data; training here writes models/ into ours.
  const fs::path data_dir = a.enqueue ? fs::path() : data.DataDir("train", "models/");
  auto store = data.OpenStore();
  const nlohmann::json request = RequestJson(a);
  // Checked here (torch-free) so that a bad request is refused now, not queued.
  const nav::TrainRequest checked = nav::TrainRequest::FromJson(request);
  if (a.enqueue) {
    const std::string key = TrainJobKind(a.kind) + ":" + request.dump();
    const storage::EnqueueResult r = EnqueueOrRetry(
        *store,
        {.kind = TrainJobKind(a.kind), .payload = request, .dedupe_key = key, .max_attempts = 3});
    if (a.json) {
      std::cout << nlohmann::json{{"job", r.id}, {"created", r.created}}.dump() << std::endl;
    } else {
      std::printf("job %lld %s (%s)\n", static_cast<long long>(r.id),
                  r.created ? "queued" : "exists already", TrainJobKind(a.kind).c_str());
    }
    return 0;
  }
#ifdef ERZ_HAVE_TORCH
  const nav::TrainRequest& req = checked;
  double last_print = -1;
  const auto progress = [&](const nav::TrainProgress& p) {
    if (p.elapsed_s - last_print < 2.0 && p.step != p.total_steps && p.phase == "training") return;
    last_print = p.elapsed_s;
    std::fprintf(stderr, "train %s: %-10s step %lld/%lld epoch %d loss %.4f", a.kind.c_str(),
                 p.phase.c_str(), static_cast<long long>(p.step),
                 static_cast<long long>(p.total_steps), p.epoch, p.train_loss);
    if (p.validation_loss >= 0) std::fprintf(stderr, " val %.4f", p.validation_loss);
    std::fprintf(stderr, " %.1f samples/s %.0f s\n", p.samples_per_s, p.elapsed_s);
  };
  const nav::TrainResult r =
      nav::Train(*store, data_dir, req, progress, {},
                 [](const fs::path& dir) { return nav::SimulatorDepth(dir); });
  if (a.json) {
    std::cout << nlohmann::json{{"model", r.model_id},
                                {"model_dir", r.model_dir.string()},
                                {"steps", r.steps},
                                {"resumed", r.resumed},
                                {"already_done", r.already_done},
                                {"seconds", r.seconds},
                                {"samples_per_s", r.samples_per_s},
                                {"metrics", r.metrics}}
                     .dump()
              << std::endl;
  } else {
    std::printf("model %s (%lld steps%s, %.0f s, %.1f samples/s)\n  %s\n", r.model_id.c_str(),
                static_cast<long long>(r.steps),
                r.already_done ? ", trained before" : (r.resumed ? ", resumed" : ""), r.seconds,
                r.samples_per_s, r.model_dir.string().c_str());
  }
  return 0;
#else
  (void)checked;
  (void)data_dir;
  std::cerr << "fleetctl train: this build has no libtorch; use --enqueue for a worker built "
               "with it\n";
  return 1;
#endif
}

int Relabel(const DataLocation& data, const RelabelArgs& a) {
  if (a.all == !a.episodes.empty()) {
    std::cerr << "fleetctl relabel: give either --all or episode ids\n";
    return 2;
  }
  const fs::path data_dir = data.DataDir("relabel", "models/");
  nav::ModelStore models(data_dir);
  const nav::ModelManifest manifest = models.Read(a.model);  // fails early on a bad id
  if (manifest.kind != "mbra") {
    std::cerr << "fleetctl relabel: model " << a.model << " is a " << manifest.kind
              << " model; relabeling needs an MBRA model\n";
    return 1;
  }
  auto store = data.OpenStore();
  const std::vector<std::string> ids = RelabelEpisodes(*store, a);
  if (ids.empty()) {
    std::cerr << "fleetctl relabel: no episode with labels (run a worker first)\n";
    return 1;
  }
  nlohmann::json out = {{"model", a.model}, {"episodes", nlohmann::json::array()}};
  if (a.enqueue) {
    for (const std::string& id : ids) {
      const storage::EnqueueResult r =
          EnqueueOrRetry(*store, {.kind = "relabel",
                             .payload = {{"model", a.model}, {"episode", id}, {"device", a.device}},
                             .dedupe_key = "relabel:" + a.model + ":" + id});
      out["episodes"].push_back({{"episode", id}, {"job", r.id}, {"created", r.created}});
      if (!a.json) std::printf("job %lld relabel %s\n", static_cast<long long>(r.id), id.c_str());
    }
    if (a.json) std::cout << out.dump() << std::endl;
    return 0;
  }
#ifdef ERZ_HAVE_TORCH
  int failed = 0;
  std::int64_t total = 0;
  const double start = NowUnixS();
  for (std::size_t i = 0; i < ids.size(); ++i) {
    try {
      nav::RelabelResult r = nav::Relabel(*store, data_dir, a.model, ids[i], a.device);
      r.output.created_unix_s = NowUnixS();
      pipeline::CommitStage(*store, {.output = r.output}, 0);
      total += r.labels;
      std::fprintf(stderr, "relabel [%zu/%zu] %s: %lld labels (%lld skipped) in %.1f s\n", i + 1,
                   ids.size(), ids[i].c_str(), static_cast<long long>(r.labels),
                   static_cast<long long>(r.skipped), r.seconds);
      out["episodes"].push_back({{"episode", ids[i]},
                                 {"labels", r.labels},
                                 {"skipped", r.skipped},
                                 {"stage", r.output.stage}});
    } catch (const std::exception& e) {
      ++failed;
      std::fprintf(stderr, "relabel [%zu/%zu] %s: %s\n", i + 1, ids.size(), ids[i].c_str(),
                   e.what());
      out["episodes"].push_back({{"episode", ids[i]}, {"error", e.what()}});
    }
  }
  const double seconds = NowUnixS() - start;
  out["labels"] = total;
  out["seconds"] = seconds;
  out["frames_per_s"] = seconds > 0 ? total / seconds : 0.0;
  if (a.json) {
    std::cout << out.dump() << std::endl;
  } else {
    std::printf("relabeled %lld frames of %zu episodes with %s in %.1f s%s\n",
                static_cast<long long>(total), ids.size() - failed, a.model.c_str(), seconds,
                failed ? " (some failed, see above)" : "");
  }
  return failed ? 1 : 0;
#else
  std::cerr << "fleetctl relabel: this build has no libtorch; use --enqueue for a worker built "
               "with it\n";
  return 1;
#endif
}

int ModelsList(const fs::path& data, bool json) {
  const nav::ModelStore models(data);
  const std::vector<nav::ModelManifest> all = models.List();
  if (json) {
    nlohmann::json out = nlohmann::json::array();
    for (const auto& m : all) out.push_back(m.ToJson());
    std::cout << out.dump() << std::endl;
    return 0;
  }
  std::printf("%-32s %-8s %-6s %-8s %8s %24s\n", "MODEL", "KIND", "SIZE", "LABELS", "STEPS",
              "CREATED");
  for (const auto& m : all) {
    const std::string labels = m.lineage.value("labels", std::string(m.kind == "mbra" ? "-" : "?"));
    const long long steps = m.training.value("steps", 0LL);
    std::printf("%-32s %-8s %-6s %-8s %8lld %24s\n", m.id.c_str(), m.kind.c_str(), m.size.c_str(),
                labels.c_str(), steps, IsoTime(m.created_unix_s).c_str());
  }
  return 0;
}

int ModelsShow(const fs::path& data, const std::string& id) {
  const nav::ModelStore models(data);
  const nav::ModelManifest m = models.Read(id);
  nlohmann::json j = m.ToJson();
  j["path"] = models.ModelDir(id).string();
  j["weights_verified"] = models.Verify(m);
  std::cout << j.dump(2) << std::endl;
  return 0;
}

struct InitArgs {
  std::string kind, size = "small";
  std::uint64_t seed = 1;
  bool nan = false, json = false;
};

int ModelsInit(const fs::path& data, const InitArgs& a) {
#ifdef ERZ_HAVE_TORCH
  torch::manual_seed(a.seed);
  const nav::NetConfig config = nav::NetConfig::For(nav::ParseNetSize(a.size));
  nav::LogoNavNet net(config);
  net->eval();
  if (a.nan) {
    torch::NoGradGuard no_grad;
    for (auto& p : net->parameters()) p.fill_(std::numeric_limits<float>::quiet_NaN());
  }
  nav::ModelManifest m;
  m.kind = "logonav";
  m.size = a.size;
  // As training writes them (training.cc), so that the policy loader checks them the same way.
  m.architecture = {{"net", config.ToJson()},
                    {"parameters", nav::CountParameters(*net)},
                    {"inputs",
                     {{"obs", {-1, 3 * nav::kContextFrames, nav::kImageSize, nav::kImageSize}},
                      {"goal_pose", {-1, 4}}}},
                    {"outputs", {{"waypoints", {-1, nav::kActionSteps, 4}}}}};
  m.normalization = {{"image_mean", {0.485, 0.456, 0.406}},
                     {"image_std", {0.229, 0.224, 0.225}},
                     {"image_size", nav::kImageSize},
                     {"context_frames", nav::kContextFrames},
                     {"context_spacing_s", nav::kContextSpacingS},
                     {"goal_unit_m", nav::kGoalUnitM},
                     {"label_unit_m", nav::kLabelUnitM},
                     {"dt_s", nav::kStepDtS},
                     {"steps", nav::kActionSteps},
                     {"max_linear_mps", nav::kMaxLinearMps},
                     {"max_angular_rps", nav::kMaxAngularRps}};
  m.training = {{"method", a.nan ? "random init, weights set to NaN" : "random init"},
                {"seed", a.seed},
                {"steps", 0}};
  m.lineage = {{"episodes", {{"train", nlohmann::json::array()},
                             {"validation", nlohmann::json::array()}}},
               {"labels", "none"}};
  m.metrics = nlohmann::json::object();
  nav::ModelStore models(data);
  const fs::path staged = models.StagingDir();
  fs::path dir;
  try {
    m = nav::WriteCheckpoint(*net, m, staged);
    dir = models.Publish(staged, m.id);
  } catch (...) {
    std::error_code ec;
    fs::remove_all(staged, ec);
    throw;
  }
  if (a.json) {
    std::cout << nlohmann::json{{"model", m.id},
                                {"model_dir", dir.string()},
                                {"size", m.size},
                                {"parameters", nav::CountParameters(*net)},
                                {"training", m.training}}
                     .dump()
              << std::endl;
  } else {
    std::printf("model %s (random init, %lld parameters)\n  %s\n", m.id.c_str(),
                static_cast<long long>(nav::CountParameters(*net)), dir.string().c_str());
  }
  return 0;
#else
  (void)data;
  (void)a;
  std::cerr << "fleetctl models init: this build has no libtorch\n";
  return 1;
#endif
}

}  // namespace

Runner AddLearningCommands(CLI::App& app) {
  auto train = std::make_shared<TrainArgs>();
  auto relabel = std::make_shared<RelabelArgs>();
  auto models_json = std::make_shared<bool>(false);
  auto show_id = std::make_shared<std::string>();

  CLI::App* t = app.add_subcommand("train", "train MBRA (the relabeler) or LogoNav (the policy)");
  t->add_option("KIND", train->kind, "mbra | logonav")
      ->required()
      ->check(CLI::IsMember({"mbra", "logonav"}));
  t->add_option("--size", train->size, "network size")
      ->check(CLI::IsMember({"small", "paper"}))
      ->capture_default_str();
  t->add_option("--labels", train->labels, "LogoNav's labels: raw, ekf, ekf_paper or mbra")
      ->check(CLI::IsMember({"raw", "ekf", "ekf_paper", "mbra"}))
      ->capture_default_str();
  t->add_option("--mbra-model", train->mbra_model,
                "with --labels mbra: whose labels (default: the newest MBRA with labels)");
  t->add_option("--episode", train->episodes, "train on these episodes (default: all labeled)");
  t->add_option("--max-minutes", train->max_minutes, "stop after this long (0: no limit)")
      ->check(CLI::Range(0.0, 1e6));
  t->add_option("--max-steps", train->max_steps, "optimizer steps (0: the size's default)")
      ->check(CLI::Range(std::int64_t{0}, std::int64_t{100'000'000}));
  t->add_option("--batch", train->batch, "batch size (0: the size's default)")
      ->check(CLI::Range(0, 4096));
  t->add_option("--lr", train->lr, "peak learning rate (0: default)")->check(CLI::Range(0.0, 1.0));
  t->add_option("--seed", train->seed, "seed (data order, splits, init)")->capture_default_str();
  t->add_option("--device", train->device, "auto, cpu or cuda")
      ->check(CLI::IsMember({"auto", "cpu", "cuda"}))
      ->capture_default_str();
  t->add_option("--depth", train->depth,
                "MBRA's collision points: none (term off) or sim (the simulator's depth, for "
                "simulated rides imported with ground truth)")
      ->check(CLI::IsMember({"none", "sim"}))
      ->capture_default_str();
  t->add_option("--max-linear-mps", train->max_linear_mps,
                "MBRA's output range, m/s (0: the embodiment's for small, 0.5 for paper)")
      ->check(CLI::Range(0.0, 5.0));
  t->add_option("--max-angular-rps", train->max_angular_rps,
                "MBRA's output range, rad/s (0: the embodiment's for small, 1.0 for paper)")
      ->check(CLI::Range(0.0, 10.0));
  t->add_option("--ema", train->ema, "decay of the weights' moving average (0: off)")
      ->check(CLI::Range(0.0, 0.99999))
      ->capture_default_str();
  t->add_option("--turn-oversample", train->turn_oversample,
                "probability a sample is redrawn among the turning ones")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  t->add_option("--mirror", train->mirror, "probability of a left-right mirror")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  t->add_option("--relabel-context", train->relabel_context,
                "MBRA: probability a sample's past commands are relabeling's (else random)")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  t->add_flag("--enqueue", train->enqueue, "queue a job for the worker pool instead");
  t->add_flag("--json", train->json, "print JSON ({\"model\": ID, ...})");

  CLI::App* r = app.add_subcommand("relabel", "MBRA labels for stored episodes");
  r->add_option("--model", relabel->model, "MBRA model id")->required();
  r->add_option("EPISODE", relabel->episodes, "episodes to relabel");
  r->add_flag("--all", relabel->all, "every episode with labels");
  r->add_option("--device", relabel->device, "auto, cpu or cuda")
      ->check(CLI::IsMember({"auto", "cpu", "cuda"}))
      ->capture_default_str();
  r->add_flag("--enqueue", relabel->enqueue, "queue one relabel job per episode instead");
  r->add_flag("--json", relabel->json, "print JSON");

  CLI::App* m = app.add_subcommand("models", "trained models (DATA/models)");
  m->require_subcommand(1);
  CLI::App* ml = m->add_subcommand("list", "list models, newest first");
  ml->add_flag("--json", *models_json, "print JSON (the manifests)");
  CLI::App* ms = m->add_subcommand("show", "print a model's manifest");
  ms->add_option("ID", *show_id, "model id")->required();
  auto init = std::make_shared<InitArgs>();
  CLI::App* mi = m->add_subcommand("init", "write a randomly initialized model (tests, benchmarks)");
  mi->add_option("KIND", init->kind, "logonav")->required()->check(CLI::IsMember({"logonav"}));
  mi->add_option("--size", init->size, "network size")
      ->check(CLI::IsMember({"small", "paper"}))
      ->capture_default_str();
  mi->add_option("--seed", init->seed, "seed of the initialization")->capture_default_str();
  mi->add_flag("--nan", init->nan, "fill the weights with NaN (a model that must be refused)");
  mi->add_flag("--json", init->json, "print JSON ({\"model\": ID, ...})");

  return [=](const DataLocation& data) -> std::optional<int> {
    if (*t) return Train(data, *train);
    if (*r) return Relabel(data, *relabel);
    if (*ml) return ModelsList(data.DataDir("models list", "models/"), *models_json);
    if (*ms) return ModelsShow(data.DataDir("models show", "models/"), *show_id);
    if (*mi) return ModelsInit(data.DataDir("models init", "models/"), *init);
    return std::nullopt;
  };
}

}  // namespace erz::fleetctl
