// fleetctl's diagnostics of the learning problem (simulated rides with ground truth only).
//
//   fleetctl --data DIR diagnose goal-fit [EPISODE...|--all] [--max-v X] [--max-w Y] [--min-v Z]
//       [--iterations N] [--goal frame|horizon] [--objective jmbl|endpoint] [--json]
//
// goal-fit (nav/goal_fit.h): per labeled frame, the 8 actions fitted directly to J_mbl's EKF goal
// through the forward model (no network, no truth in the fit), scored against the simulator's
// truth exactly as `fleetctl quality` scores MBRA labels (eval::ScoreLabels on the labels'
// times), next to the raw and ekf labels of the same frames scored the same way. Also the fits'
// final residual to their goal, and the fraction of goals the bounds cannot reach (> 0.1 m).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "commands.h"
#include "eval/quality.h"
#include "storage/eval_truth.h"
#if defined(ERZ_HAVE_TORCH)
#include "nav/goal_fit.h"
#endif

namespace erz::fleetctl {
namespace {

namespace fs = std::filesystem;

struct GoalFitArgs {
  std::vector<std::string> ids;
  bool all = false, json = false;
  double min_v = 0.0, max_v = 1.2, max_w = 2.0;
  int iterations = 300;
  std::string goal = "frame", objective = "jmbl";
};

constexpr double kUnreachableM = 0.1;  // a fit ending farther from its goal: out of the bounds

#if defined(ERZ_HAVE_TORCH)

// Label errors summed over samples (a mean of several episodes weighted by their n).
struct ErrorSum {
  std::int64_t n = 0;
  double endpoint = 0, ade = 0, heading = 0;
  void Add(const eval::LabelError& e) {
    if (e.n == 0) return;
    n += e.n;
    endpoint += e.endpoint_error_m * static_cast<double>(e.n);
    ade += e.ade_m * static_cast<double>(e.n);
    heading += e.heading_error_deg * static_cast<double>(e.n);
  }
  eval::LabelError Mean() const {
    if (n == 0) return {.n = 0, .endpoint_error_m = NAN, .ade_m = NAN, .heading_error_deg = NAN};
    const auto d = static_cast<double>(n);
    return {.n = n, .endpoint_error_m = endpoint / d, .ade_m = ade / d,
            .heading_error_deg = heading / d};
  }
};

struct ResidualSum {
  std::int64_t fits = 0, unreachable = 0;
  double sum_m = 0;
  std::vector<double> all_m;  // for the median
  void Add(double r) {
    ++fits;
    sum_m += r;
    all_m.push_back(r);
    if (r > kUnreachableM) ++unreachable;
  }
  void Add(const ResidualSum& o) {
    fits += o.fits;
    unreachable += o.unreachable;
    sum_m += o.sum_m;
    all_m.insert(all_m.end(), o.all_m.begin(), o.all_m.end());
  }
};

nlohmann::json Num(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }

nlohmann::json ErrorJson(const eval::LabelError& e) {
  return {{"n", e.n},
          {"endpoint_error_m", Num(e.endpoint_error_m)},
          {"ade_m", Num(e.ade_m)},
          {"heading_error_deg", Num(e.heading_error_deg)}};
}

double Median(std::vector<double> v) {
  if (v.empty()) return NAN;
  const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  return *mid;
}

nlohmann::json ResidualJson(const ResidualSum& r) {
  const double fits = static_cast<double>(r.fits);
  return {{"fits", r.fits},
          {"mean_m", Num(r.fits ? r.sum_m / fits : NAN)},
          {"median_m", Num(Median(r.all_m))},
          {"unreachable", r.unreachable},
          {"unreachable_fraction", Num(r.fits ? r.unreachable / fits : NAN)},
          {"unreachable_threshold_m", kUnreachableM}};
}

struct EpisodeRow {
  std::string id;
  std::int64_t labels = 0;
  eval::LabelError fit, raw, ekf;
  ResidualSum residual;
  double seconds = 0;
};

void PrintRow(const EpisodeRow& r) {
  const double frac = r.residual.fits
                          ? static_cast<double>(r.residual.unreachable) / r.residual.fits
                          : NAN;
  std::printf("%-36s %6lld %6lld %6lld  %7s %7s %7s  %7s %7s %7s  %6s %6s %6s  %7s %6s %6s\n",
              r.id.c_str(), static_cast<long long>(r.labels),
              static_cast<long long>(r.residual.fits), static_cast<long long>(r.fit.n),
              Fixed(r.fit.endpoint_error_m, 3).c_str(), Fixed(r.raw.endpoint_error_m, 3).c_str(),
              Fixed(r.ekf.endpoint_error_m, 3).c_str(), Fixed(r.fit.ade_m, 3).c_str(),
              Fixed(r.raw.ade_m, 3).c_str(), Fixed(r.ekf.ade_m, 3).c_str(),
              Fixed(r.fit.heading_error_deg, 1).c_str(), Fixed(r.raw.heading_error_deg, 1).c_str(),
              Fixed(r.ekf.heading_error_deg, 1).c_str(),
              Fixed(r.residual.fits ? r.residual.sum_m / r.residual.fits : NAN, 3).c_str(),
              Fixed(frac, 3).c_str(), Fixed(r.seconds, 1).c_str());
}

int GoalFit(const DataLocation& location, const GoalFitArgs& args) {
  if (args.ids.empty() == !args.all) {
    std::cerr << "fleetctl diagnose goal-fit: name episodes or give --all (not both)\n";
    return 2;
  }
  nav::GoalFitOptions options;
  options.min_v_mps = args.min_v;
  options.max_v_mps = args.max_v;
  options.max_w_rps = args.max_w;
  options.iterations = args.iterations;
  options.goal = nav::ParseGoalSource(args.goal);
  if (args.objective == "endpoint") {
    options.weights.goal_all = 0;
    options.weights.smooth = 0;
  }
  try {
    options.Validate();
  } catch (const std::invalid_argument& e) {
    std::cerr << "fleetctl diagnose goal-fit: " << e.what() << "\n";
    return 2;
  }

  const fs::path data = location.DataDir("diagnose goal-fit", "eval_truth.db and cache/");
  auto store = location.OpenStore();
  storage::EvalTruthStore truth_store(data);
  const std::vector<std::string> episodes = args.all ? truth_store.ListTruthEpisodes() : args.ids;
  const fs::path cache_dir = data / "cache" / "frames96";
  std::vector<EpisodeRow> rows;
  ErrorSum fit_all, raw_all, ekf_all;
  ResidualSum residual_all;
  std::int64_t labels_all = 0;
  double seconds_all = 0;
  int problems = 0;
  for (const std::string& id : episodes) {
    const auto skip = [&](const std::string& why) {
      std::cerr << "fleetctl diagnose goal-fit: " << id << ": " << why << "\n";
      if (!args.all) ++problems;
    };
    if (!store->GetEpisode(id)) {
      skip("no such episode");
      continue;
    }
    const std::vector<storage::TruthSample> truth = truth_store.ReadTruth(id);
    if (truth.empty()) {
      skip("no ground truth (only simulated rides imported with --ground-truth have it)");
      continue;
    }
    EpisodeRow row;
    row.id = id;
    try {
      std::cerr << "fleetctl diagnose goal-fit: " << id << ": loading and fitting\n";
      const nav::EpisodeGoalFit fit = nav::FitEpisodeGoals(*store, id, cache_dir, options);
      // The frames that have a fit, with the three labelings' poses, scored as `quality` scores
      // MBRA labels: by each label's time, segment and frame.
      std::vector<pipeline::Label> at;
      std::vector<std::array<Pose2, pipeline::kLabelSteps>> fit_poses, raw_poses, ekf_poses;
      for (std::size_t i = 0; i < fit.labels.size(); ++i) {
        if (!fit.fits[i]) continue;
        const pipeline::Label& l = fit.labels[i];
        at.push_back({.t_unix_s = l.t_unix_s, .frame_seq = l.frame_seq, .segment = l.segment});
        fit_poses.push_back(fit.fits[i]->action.poses);
        raw_poses.push_back(l.raw.poses);
        ekf_poses.push_back(l.ekf.poses);
        row.residual.Add(fit.fits[i]->residual_m);
      }
      row.labels = static_cast<std::int64_t>(fit.labels.size());
      row.seconds = fit.seconds;
      const eval::LabelError none{
          .n = 0, .endpoint_error_m = NAN, .ade_m = NAN, .heading_error_deg = NAN};
      row.fit = at.empty() ? none : eval::ScoreLabels(at, fit_poses, truth);
      row.raw = at.empty() ? none : eval::ScoreLabels(at, raw_poses, truth);
      row.ekf = at.empty() ? none : eval::ScoreLabels(at, ekf_poses, truth);
    } catch (const std::exception& e) {
      skip(e.what());
      continue;
    }
    fit_all.Add(row.fit);
    raw_all.Add(row.raw);
    ekf_all.Add(row.ekf);
    residual_all.Add(row.residual);
    labels_all += row.labels;
    seconds_all += row.seconds;
    rows.push_back(std::move(row));
  }
  if (rows.empty()) {
    std::cerr << "fleetctl diagnose goal-fit: no episode with ground truth and stage outputs\n";
    return 1;
  }

  if (args.json) {
    nlohmann::json eps = nlohmann::json::array();
    for (const EpisodeRow& r : rows) {
      eps.push_back({{"episode", r.id},
                     {"labels", r.labels},
                     {"fit", ErrorJson(r.fit)},
                     {"raw", ErrorJson(r.raw)},
                     {"ekf", ErrorJson(r.ekf)},
                     {"residual", ResidualJson(r.residual)},
                     {"fit_seconds", r.seconds}});
    }
    const nlohmann::json out = {
        {"episodes", std::move(eps)},
        {"overall",
         {{"labels", labels_all},
          {"fit", ErrorJson(fit_all.Mean())},
          {"raw", ErrorJson(raw_all.Mean())},
          {"ekf", ErrorJson(ekf_all.Mean())},
          {"residual", ResidualJson(residual_all)},
          {"fit_seconds", seconds_all}}},
        {"options",
         {{"min_v_mps", options.min_v_mps},
          {"max_v_mps", options.max_v_mps},
          {"max_w_rps", options.max_w_rps},
          {"iterations", options.iterations},
          {"goal", nav::GoalSourceName(options.goal)},
          {"objective", args.objective},
          {"weights",
           {{"goal_final", options.weights.goal_final},
            {"goal_all", options.weights.goal_all},
            {"smooth", options.weights.smooth},
            {"translation_scale", options.weights.translation_scale}}}}}};
    std::cout << out.dump() << std::endl;
  } else {
    std::printf("%-36s %6s %6s %6s  %7s %7s %7s  %7s %7s %7s  %6s %6s %6s  %7s %6s %6s\n",
                "EPISODE", "LABELS", "FITS", "N", "FIT_END", "RAW_END", "EKF_END", "FIT_ADE",
                "RAW_ADE", "EKF_ADE", "FIT_HD", "RAW_HD", "EKF_HD", "RES_M", "UNRCH", "FIT_S");
    for (const EpisodeRow& r : rows) PrintRow(r);
    if (rows.size() > 1) {
      EpisodeRow all{.id = "(all)",
                     .labels = labels_all,
                     .fit = fit_all.Mean(),
                     .raw = raw_all.Mean(),
                     .ekf = ekf_all.Mean(),
                     .residual = residual_all,
                     .seconds = seconds_all};
      PrintRow(all);
    }
    std::printf(
        "(fit: 8 (v, w) in v [%.2f, %.2f] m/s, w [-%.2f, %.2f] rad/s fitted to the EKF goal at "
        "the %s (objective %s, %d iterations); N: frames scored against truth; errors in metres, "
        "headings in degrees at k = 8; RES_M: mean |p_8 - goal| of the fits; UNRCH: fraction of "
        "fits ending more than %.1f m from their goal; median residual %s m)\n",
        options.min_v_mps, options.max_v_mps, options.max_w_rps, options.max_w_rps,
        options.goal == nav::GoalSource::kGoalFrame ? "goal frame" : "8/3 s horizon",
        args.objective.c_str(), options.iterations, kUnreachableM,
        Fixed(Median(residual_all.all_m), 3).c_str());
  }
  return problems == 0 ? 0 : 1;
}

#else

int GoalFit(const DataLocation&, const GoalFitArgs&) {
  std::cerr << "fleetctl diagnose goal-fit: this fleetctl was built without libtorch\n";
  return 1;
}

#endif

}  // namespace

Runner AddDiagnoseCommands(CLI::App& app) {
  auto args = std::make_shared<GoalFitArgs>();
  CLI::App* diagnose =
      app.add_subcommand("diagnose", "diagnostics of labels and learning (simulated rides)");
  diagnose->require_subcommand(1);
  CLI::App* gf = diagnose->add_subcommand(
      "goal-fit",
      "fit the 8 actions of each labeled frame directly to J_mbl's EKF goal (no network) and "
      "score them against ground truth next to the raw and ekf labels: what a relabeler trained "
      "on those goals can at best approach");
  gf->add_option("EPISODE", args->ids, "episodes to diagnose");
  gf->add_flag("--all", args->all, "every episode with ground truth");
  gf->add_option("--max-v", args->max_v,
                 "speed bound, m/s (the rovers reach 0.8-1.15; the paper's MBRA 0.5)")
      ->capture_default_str();
  gf->add_option("--min-v", args->min_v, "lower speed bound, m/s")->capture_default_str();
  gf->add_option("--max-w", args->max_w,
                 "turn-rate bound, rad/s, both ways (turns in place exceed 1; the paper's 1.0)")
      ->capture_default_str();
  gf->add_option("--iterations", args->iterations, "Adam iterations")->capture_default_str();
  gf->add_option("--goal", args->goal,
                 "frame: EKF pose at the goal frame 8 steps ahead (as MBRA); horizon: at t + 8/3 s")
      ->check(CLI::IsMember({"frame", "horizon"}))
      ->capture_default_str();
  gf->add_option("--objective", args->objective,
                 "jmbl: J_mbl's goal_final + goal_all + smoothness; endpoint: goal_final only")
      ->check(CLI::IsMember({"jmbl", "endpoint"}))
      ->capture_default_str();
  gf->add_flag("--json", args->json, "print JSON {episodes, overall: {fit, raw, ekf, residual}}");
  return [=](const DataLocation& data) -> std::optional<int> {
    if (*gf) return GoalFit(data, *args);
    return std::nullopt;
  };
}

}  // namespace erz::fleetctl
