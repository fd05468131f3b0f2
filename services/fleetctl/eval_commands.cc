// fleetctl eval: the closed-loop evaluation of driving policies in held-out simulated worlds
// (eval/eval.h, shared/design/EVALUATION.md).
//
//   fleetctl --data DIR eval [--policies raw,ekf,mbra,gps] [--worlds K] [--seed S]
//            [--goals-per-world N] [--routes-per-world M] [--model raw=ID,...] [--json]
//            [--plots DIR | --no-plots] [--jobs J] [--frame-size WxH] [--jpeg-quality Q]
//            [--noise erz|clean] [--fresh]
//
// raw, ekf and mbra are LogoNav models trained on that label source (default: the newest such
// model in DIR/models; --model names one); gps is the GPS pure-pursuit fallback (no model).
// World seeds S..S+K-1 must be held out: a world that an evaluated model (or the MBRA model
// that labeled its data) trained or validated on, by the simulator info stored with its
// episodes at import, is refused. The camera renders at the frame size of the model's training
// episodes (their stored front camera size), JPEG at --jpeg-quality (the edge agent's 80).
// Results: DIR/eval/<run key>/trials/*.json (a rerun skips finished trials unless --fresh),
// DIR/eval/<run key>/report.json (what --json prints), plots in DIR/eval/<run key>/plots or
// --plots. Progress on stderr, the table (or the JSON) on stdout.
#include <algorithm>
#include <cstdio>
#include <iostream>
#include <map>
#include <memory>
#include <set>
#include <sstream>

#include "commands.h"
#include "common/files.h"
#include "eval/eval.h"
#include "nav/model_store.h"
#include "sim/rover.h"
#include "storage/eval_truth.h"
#include "storage/store.h"

namespace erz::fleetctl {
namespace {

namespace fs = std::filesystem;

struct EvalArgs {
  std::string policies = "raw,ekf,mbra,gps";
  std::vector<std::string> models;  // "raw=ID", ...
  int worlds = 2;
  std::uint64_t seed = 1000;
  int goals_per_world = 4, routes_per_world = 1;
  bool json = false, no_plots = false, fresh = false;
  std::string plots, frame_size, noise = "erz";
  int jobs = 2, jpeg_quality = 80;
  // Test and tuning options (hidden).
  double goal_min_m = 25, goal_max_m = 100, route_length_m = 300, subgoal_spacing_m = 80;
  double world_size_m = 0;  // 0: the default world (as erz-sim generate uses)
};

std::vector<std::string> SplitList(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream in(text);
  for (std::string item; std::getline(in, item, ',');) {
    item.erase(0, item.find_first_not_of(" \t"));
    item.erase(item.find_last_not_of(" \t") + 1);
    if (!item.empty()) out.push_back(item);
  }
  return out;
}

bool ParseSize(const std::string& text, int* w, int* h) {
  const auto x = text.find('x');
  if (x == std::string::npos) return false;
  try {
    std::size_t a = 0, b = 0;
    *w = std::stoi(text.substr(0, x), &a);
    *h = std::stoi(text.substr(x + 1), &b);
    return a == x && b == text.size() - x - 1 && *w >= 8 && *h >= 8 && *w <= 4096 && *h <= 4096;
  } catch (const std::exception&) {
    return false;
  }
}

// Every episode a model learned from: its own training and validation episodes, and for MBRA
// labels those of the MBRA model that made them.
std::vector<std::string> LineageEpisodes(const nav::ModelStore& models, const nav::ModelManifest& m,
                                         int depth = 0) {
  std::vector<std::string> ids;
  const nlohmann::json& eps = m.lineage.value("episodes", nlohmann::json::object());
  for (const char* part : {"train", "validation"}) {
    if (eps.contains(part) && eps[part].is_array()) {
      for (const auto& e : eps[part]) {
        if (e.is_string()) ids.push_back(e.get<std::string>());
      }
    }
  }
  const nlohmann::json lv = m.lineage.value("label_versions", nlohmann::json::object());
  if (depth == 0 && lv.contains("mbra_model") && lv["mbra_model"].is_string()) {
    try {
      const nav::ModelManifest mbra = models.Read(lv["mbra_model"].get<std::string>());
      for (auto& e : LineageEpisodes(models, mbra, 1)) ids.push_back(std::move(e));
    } catch (const std::exception& e) {
      std::cerr << "fleetctl eval: warning: model " << m.id << "'s MBRA model "
                << lv["mbra_model"].get<std::string>() << " cannot be read (" << e.what()
                << "); its training worlds are not checked\n";
    }
  }
  std::sort(ids.begin(), ids.end());
  ids.erase(std::unique(ids.begin(), ids.end()), ids.end());
  return ids;
}

struct ModelCheck {
  std::map<std::uint64_t, std::string> world_episodes;  // world seed -> one episode in it
  int unknown = 0;                                      // episodes without simulator info
  std::map<std::pair<int, int>, int> frame_sizes;       // front camera size -> episodes
};

ModelCheck CheckLineage(storage::Store& store, storage::EvalTruthStore* truth,
                        const std::vector<std::string>& episodes) {
  ModelCheck c;
  for (const std::string& id : episodes) {
    std::optional<nlohmann::json> info;
    if (truth) info = truth->GetEpisodeInfo(id);
    const nlohmann::json seed =
        info ? info->value("world_seed", nlohmann::json()) : nlohmann::json();
    if (seed.is_number_unsigned() || (seed.is_number_integer() && seed.get<std::int64_t>() >= 0)) {
      c.world_episodes.emplace(seed.get<std::uint64_t>(), id);
    } else {
      ++c.unknown;
    }
    // The frame size training saw: the stored episode's front camera, else the simulator's.
    int w = 0, h = 0;
    if (const auto e = store.GetEpisode(id)) {
      const nlohmann::json front =
          e->meta.value("cameras", nlohmann::json::object()).value("front", nlohmann::json());
      if (front.is_object()) {
        w = front.value("width_px", 0);
        h = front.value("height_px", 0);
      }
    }
    if ((w <= 0 || h <= 0) && info && info->contains("cameras")) {
      const nlohmann::json front = (*info)["cameras"].value("front", nlohmann::json());
      if (front.is_object()) {
        w = front.value("width_px", 0);
        h = front.value("height_px", 0);
      }
    }
    if (w > 0 && h > 0) ++c.frame_sizes[{w, h}];
  }
  return c;
}

void PrintTable(const eval::EvalReport& report) {
  std::printf("%-6s %-32s %6s %6s %6s %8s %5s %5s %8s %8s %6s %6s %6s %10s %6s\n", "POLICY",
              "MODEL", "TRIALS", "GS", "COV", "REACHED", "COLL", "STUCK", "TIMEOUT", "GEOFENCE",
              "MISSED", "FAILED", "INTERV", "MEAN_TIME", "HOLDS");
  for (const eval::PolicySummary& s : report.summaries) {
    char time[32] = "-";
    if (s.mean_time_to_goal_s) std::snprintf(time, sizeof time, "%.1f s", *s.mean_time_to_goal_s);
    std::printf("%-6s %-32s %6d %6.3f %6.3f %8d %5d %5d %8d %8d %6d %6d %6d %10s %6d\n",
                s.policy.c_str(), s.model_id.empty() ? "-" : s.model_id.c_str(), s.trials,
                s.goal_success, s.coverage, s.reached, s.collisions, s.stuck, s.timeouts,
                s.geofence, s.missed, s.mission_failed, s.interventions, time, s.safety_holds);
  }
}

int RunEval(const DataLocation& location, const EvalArgs& a) {
  const fs::path data = location.DataDir("eval", "models/, eval/ and eval_truth.db");
  const std::vector<std::string> names = SplitList(a.policies);
  if (names.empty()) {
    std::cerr << "fleetctl eval: --policies names no policy\n";
    return 2;
  }
  std::map<std::string, std::string> chosen;  // policy -> model id from --model
  for (const std::string& m : a.models) {
    for (const std::string& item : SplitList(m)) {
      const auto eq = item.find('=');
      if (eq == std::string::npos || eq == 0 || eq + 1 == item.size()) {
        std::cerr << "fleetctl eval: --model '" << item << "' is not POLICY=MODEL_ID\n";
        return 2;
      }
      chosen[item.substr(0, eq)] = item.substr(eq + 1);
    }
  }
  std::set<std::string> seen;
  for (const std::string& n : names) {
    if (n != "raw" && n != "ekf" && n != "ekf_paper" && n != "mbra" && n != "gps") {
      std::cerr << "fleetctl eval: unknown policy '" << n
                << "' (raw, ekf, ekf_paper, mbra or gps)\n";
      return 2;
    }
    if (!seen.insert(n).second) {
      std::cerr << "fleetctl eval: policy '" << n << "' given twice\n";
      return 2;
    }
  }
  for (const auto& [p, id] : chosen) {
    if (!seen.count(p) || p == "gps") {
      std::cerr << "fleetctl eval: --model " << p << "=" << id
                << " names no evaluated LogoNav policy\n";
      return 2;
    }
  }
  int forced_w = 0, forced_h = 0;
  if (!a.frame_size.empty() && !ParseSize(a.frame_size, &forced_w, &forced_h)) {
    std::cerr << "fleetctl eval: --frame-size '" << a.frame_size << "' is not WxH, e.g. 160x120\n";
    return 2;
  }

  eval::EvalOptions o;
  for (int k = 0; k < a.worlds; ++k)
    o.world_seeds.push_back(a.seed + static_cast<std::uint64_t>(k));
  if (a.world_size_m > 0) o.world.size_m = a.world_size_m;
  o.trials.goals_per_world = a.goals_per_world;
  o.trials.routes_per_world = a.routes_per_world;
  o.trials.goal_min_m = a.goal_min_m;
  o.trials.goal_max_m = a.goal_max_m;
  o.trials.route_length_m = a.route_length_m;
  o.trials.subgoal_spacing_m = a.subgoal_spacing_m;
  o.trials.Validate();
  o.runner.jpeg_quality = a.jpeg_quality;
  o.runner.noise = *sim::ParseNoiseProfile(a.noise);  // checked by the option
  o.jobs = a.jobs;
  o.resume = !a.fresh;

  // The policies, their models, frame sizes, and the held-out check.
  const nav::ModelStore models(data);
  std::vector<nav::ModelManifest> all_models;
  std::unique_ptr<storage::Store> store;
  std::unique_ptr<storage::EvalTruthStore> truth;
  std::vector<eval::PolicySpec> specs;
  for (const std::string& n : names) {
    eval::PolicySpec spec;
    spec.name = n;
    if (n == "gps") {
      specs.push_back(spec);
      continue;
    }
    nav::ModelManifest m;
    if (const auto it = chosen.find(n); it != chosen.end()) {
      m = models.Read(it->second);  // names the id when absent or malformed
      if (m.kind != "logonav") {
        std::cerr << "fleetctl eval: --model " << n << "=" << m.id << " is a " << m.kind
                  << " model, not logonav\n";
        return 1;
      }
      const std::string labels = m.lineage.value("labels", std::string());
      if (labels != n) {
        std::cerr << "fleetctl eval: warning: model " << m.id << " was trained on '" << labels
                  << "' labels, evaluated as policy " << n << "\n";
      }
    } else {
      if (all_models.empty()) all_models = models.List();
      const auto newest = std::find_if(all_models.begin(), all_models.end(), [&](const auto& x) {
        return x.kind == "logonav" && x.lineage.value("labels", std::string()) == n;
      });
      if (newest == all_models.end()) {
        std::cerr << "fleetctl eval: policy " << n << ": no LogoNav model trained on " << n
                  << " labels in " << models.root().string()
                  << " (train one: fleetctl train logonav --labels " << n
                  << ", or name one with --model " << n << "=ID)\n";
        return 1;
      }
      m = *newest;
    }
    spec.model_id = m.id;
    if (!store) store = location.OpenStore();
    // Opened only when it exists: evaluation must not create the truth store.
    if (!truth && fs::exists(data / "eval_truth.db")) {
      truth = std::make_unique<storage::EvalTruthStore>(data);
    }
    const std::vector<std::string> lineage = LineageEpisodes(models, m);
    const ModelCheck check = CheckLineage(*store, truth.get(), lineage);
    for (const std::uint64_t seed : o.world_seeds) {
      if (const auto it = check.world_episodes.find(seed); it != check.world_episodes.end()) {
        std::string seeds;
        for (const auto& [s, e] : check.world_episodes) {
          seeds += (seeds.empty() ? "" : ", ") + std::to_string(s);
        }
        std::cerr << "fleetctl eval: world seed " << seed << " is not held out: policy " << n
                  << " (model " << m.id << ") learned from episode " << it->second
                  << " in that world (its worlds: " << seeds
                  << "); choose --seed/--worlds outside them\n";
        return 1;
      }
    }
    if (!lineage.empty() && check.unknown == static_cast<int>(lineage.size())) {
      std::cerr << "fleetctl eval: warning: policy " << n << " (model " << m.id
                << "): no simulator info for its training episodes; cannot check that the "
                   "evaluation worlds are held out\n";
    } else if (check.unknown > 0) {
      std::cerr << "fleetctl eval: warning: policy " << n << ": " << check.unknown << " of "
                << lineage.size() << " training episodes have no simulator info (not checked)\n";
    }
    if (forced_w > 0) {
      spec.frame_width_px = forced_w;
      spec.frame_height_px = forced_h;
    } else if (!check.frame_sizes.empty()) {
      const auto most =
          std::max_element(check.frame_sizes.begin(), check.frame_sizes.end(),
                           [](const auto& x, const auto& y) { return x.second < y.second; });
      spec.frame_width_px = most->first.first;
      spec.frame_height_px = most->first.second;
      if (check.frame_sizes.size() > 1) {
        std::cerr << "fleetctl eval: warning: policy " << n
                  << "'s training episodes have several front camera sizes; evaluating at "
                  << spec.frame_width_px << "x" << spec.frame_height_px << "\n";
      }
    } else {
      std::cerr << "fleetctl eval: policy " << n << " (model " << m.id
                << "): the frame size of its training episodes is unknown; give --frame-size "
                   "WxH\n";
      return 1;
    }
#if !defined(ERZ_HAVE_TORCH)
    std::cerr << "fleetctl eval: policy " << n << " (model " << m.id
              << ") is a LogoNav model and this build has no libtorch; only gps can be "
                 "evaluated here\n";
    return 1;
#else
    const std::string dir = data.string(), id = m.id;
    spec.make = [dir, id] { return nav::LoadLogoNavPolicy(dir, id, /*threads=*/1); };
    try {
      (void)spec.make();  // fail now, naming the model, rather than in a worker
    } catch (const std::exception& e) {
      std::cerr << "fleetctl eval: policy " << n << ": cannot load model " << id << ": " << e.what()
                << "\n";
      return 1;
    }
#endif
    std::cerr << "[eval] policy " << n << ": model " << m.id << ", frames " << spec.frame_width_px
              << "x" << spec.frame_height_px << " JPEG q" << a.jpeg_quality << "\n";
    specs.push_back(std::move(spec));
  }

  const std::string key = eval::RunKey(o);
  o.out_dir = data / "eval" / key;
  if (!a.no_plots) o.plots_dir = a.plots.empty() ? o.out_dir / "plots" : fs::path(a.plots);
  o.progress = [](const std::string& line) { std::cerr << line << std::endl; };
  std::cerr << "[eval] run " << key << ": " << a.worlds << " world(s) from seed " << a.seed << ", "
            << a.goals_per_world << " goal + " << a.routes_per_world << " route trial(s) each, "
            << specs.size() << " polic" << (specs.size() == 1 ? "y" : "ies") << ", " << a.jobs
            << " job(s)\n";

  const eval::EvalReport report = eval::Evaluate(specs, o);
  const nlohmann::json j = report.ToJson();
  const fs::path report_file = o.out_dir / "report.json";
  erz::WriteFileAtomic(report_file, j.dump(2) + "\n");
  if (a.json) {
    std::cout << j.dump() << std::endl;
  } else {
    PrintTable(report);
  }
  std::cerr << "[eval] report " << report_file.string();
  if (!o.plots_dir.empty()) std::cerr << ", plots " << o.plots_dir.string();
  std::cerr << (report.resumed ? " (" + std::to_string(report.resumed) + " results reused)" : "")
            << std::endl;
  return 0;
}

}  // namespace

Runner AddEvalCommands(CLI::App& app) {
  auto args = std::make_shared<EvalArgs>();
  CLI::App* e = app.add_subcommand(
      "eval", "closed-loop evaluation of driving policies in held-out simulated worlds");
  e->add_option("--policies", args->policies, "comma-separated: raw, ekf, ekf_paper, mbra, gps")
      ->capture_default_str();
  e->add_option("--model", args->models,
                "POLICY=MODEL_ID[,...]: the LogoNav model of a policy (default: the newest "
                "trained on that label source)");
  e->add_option("--worlds", args->worlds, "number of held-out worlds K")
      ->check(CLI::Range(1, 10000))
      ->capture_default_str();
  e->add_option("--seed", args->seed, "first world seed S (worlds S..S+K-1)")
      ->capture_default_str();
  e->add_option("--goals-per-world", args->goals_per_world, "goal trials (25-100 m) per world")
      ->check(CLI::Range(0, 1000))
      ->capture_default_str();
  e->add_option("--routes-per-world", args->routes_per_world,
                "route trials (about 300 m, subgoals 80 m apart) per world")
      ->check(CLI::Range(0, 1000))
      ->capture_default_str();
  e->add_flag("--json", args->json, "print the report as JSON");
  e->add_option("--plots", args->plots, "trajectory plots here (default DATA/eval/RUN/plots)");
  e->add_flag("--no-plots", args->no_plots, "no trajectory plots");
  e->add_option("--jobs", args->jobs, "worker threads")
      ->check(CLI::Range(1, 256))
      ->capture_default_str();
  e->add_option("--frame-size", args->frame_size,
                "camera WxH (default: the front camera size of each model's training episodes)");
  e->add_option("--noise", args->noise,
                "the simulated rovers' noise: erz (as real rides) or clean (the earlier model)")
      ->check(CLI::IsMember({"erz", "clean"}))
      ->capture_default_str();
  e->add_option("--jpeg-quality", args->jpeg_quality, "JPEG quality of the camera frames")
      ->check(CLI::Range(1, 100))
      ->capture_default_str();
  e->add_flag("--fresh", args->fresh, "run every trial again (ignore saved results)");
  // Test and tuning knobs, not in --help: they change the trials away from EVALUATION.md's.
  e->add_option("--goal-min-m", args->goal_min_m)->group("");
  e->add_option("--goal-max-m", args->goal_max_m)->group("");
  e->add_option("--route-length-m", args->route_length_m)->group("");
  e->add_option("--subgoal-spacing-m", args->subgoal_spacing_m)->group("");
  e->add_option("--world-size-m", args->world_size_m)->group("");
  return [=](const DataLocation& data) -> std::optional<int> {
    if (!*e) return std::nullopt;
    return RunEval(data, *args);
  };
}

}  // namespace erz::fleetctl
