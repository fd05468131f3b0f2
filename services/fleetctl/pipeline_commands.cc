// fleetctl's pipeline commands: stage status (for `episodes show`), scheduling after an import,
// `track` (a stage's track as CSV or JSON) and `quality` (against simulator ground truth).
//
//   fleetctl --data DIR track ID [--stage smooth|filter] [--format csv|json]
//   fleetctl --data DIR quality [ID...] [--json] [--plot|--plots DIR] [--no-plot]
//                                [--mbra-model ID]
#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <map>
#include <memory>
#include <set>

#include "commands.h"
#include "eval/quality.h"
#include "pipeline/stages.h"
#include "storage/eval_truth.h"

namespace erz::fleetctl {
namespace {

namespace fs = std::filesystem;

// A file name for the episode's plot: episode ids come from robots, so anything but letters,
// digits, '-', '_' and '.' becomes '_', and a leading '.' too (no "..", no hidden files).
std::string PlotFileName(const std::string& episode_id) {
  std::string name = episode_id;
  for (char& c : name) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '_' && c != '.') c = '_';
  }
  if (name.empty() || name[0] == '.') name.insert(name.begin(), '_');
  return name + ".png";
}

// The label-endpoint plot beside the trajectory plot: "<id>_labels.png".
std::string LabelPlotFileName(const std::string& episode_id) {
  std::string name = PlotFileName(episode_id);
  return name.substr(0, name.size() - 4) + "_labels.png";
}


// ---- track ----

// The column order of `track`: time and position first (what a map or a spreadsheet wants),
// then the table's own columns in their stored order.
std::vector<std::string> ColumnOrder(const pipeline::Table& table,
                                     const std::vector<std::string>& first) {
  std::vector<std::string> order;
  for (const std::string& c : first) {
    if (table.Has(c)) order.push_back(c);
  }
  for (const std::string& c : table.columns()) {
    if (std::find(order.begin(), order.end(), c) == order.end()) order.push_back(c);
  }
  return order;
}

std::string FormatValue(const std::string& column, double v) {
  if (!std::isfinite(v)) return "";
  char buf[48];
  if (column == "t") {
    std::snprintf(buf, sizeof buf, "%.3f", v);
  } else if (column == "lat" || column == "lon") {
    std::snprintf(buf, sizeof buf, "%.8f", v);
  } else if (v == std::floor(v) && std::abs(v) < 1e15) {
    std::snprintf(buf, sizeof buf, "%.0f", v);
  } else {
    std::snprintf(buf, sizeof buf, "%.7g", v);
  }
  return buf;
}

int Track(const DataLocation& data, const std::string& id, const std::string& stage,
          const std::string& format) {
  auto store = data.OpenStore();
  if (!store->GetEpisode(id)) {
    std::cerr << "fleetctl track: no episode '" << id << "'\n";
    return 1;
  }
  const std::optional<pipeline::Tables> tables = pipeline::LoadTables(*store, id, stage);
  if (!tables) {
    std::cerr << "fleetctl track: episode '" << id << "' has no '" << stage
              << "' output at version " << pipeline::StageVersion(stage)
              << " (has a worker run its pipeline? see 'fleetctl jobs list')\n";
    return 1;
  }
  // smooth: the 10 Hz smoothed track; filter: the 10 Hz resampled commands and wheel speeds.
  const std::string name = stage == "smooth" ? "track" : "samples";
  const auto it = tables->find(name);
  if (it == tables->end()) {
    std::cerr << "fleetctl track: the '" << stage << "' output of '" << id << "' has no table '"
              << name << "'\n";
    return 1;
  }
  const pipeline::Table& table = it->second;
  const std::vector<std::string> columns =
      ColumnOrder(table, {"t", "lat", "lon", "heading_cw_deg"});
  std::vector<const std::vector<double>*> values;
  for (const std::string& c : columns) values.push_back(&table.Col(c));
  const std::size_t rows = table.rows();
  if (format == "json") {
    nlohmann::json samples = nlohmann::json::array();
    for (std::size_t r = 0; r < rows; ++r) {
      nlohmann::json row = nlohmann::json::object();
      for (std::size_t c = 0; c < columns.size(); ++c) {
        const double v = (*values[c])[r];
        row[columns[c]] = std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr);
      }
      samples.push_back(std::move(row));
    }
    const auto out = store->GetStageOutput(id, stage, pipeline::StageVersion(stage));
    std::cout << nlohmann::json{{"episode", id},
                                {"stage", stage},
                                {"version", pipeline::StageVersion(stage)},
                                {"job", out ? out->job_id : 0},
                                {"columns", columns},
                                {"rows", rows},
                                {"samples", std::move(samples)}}
                     .dump()
              << std::endl;
    return 0;
  }
  std::string line;
  for (std::size_t c = 0; c < columns.size(); ++c) line += (c ? "," : "") + columns[c];
  std::cout << line << "\n";
  for (std::size_t r = 0; r < rows; ++r) {
    line.clear();
    for (std::size_t c = 0; c < columns.size(); ++c) {
      if (c) line += ',';
      line += FormatValue(columns[c], (*values[c])[r]);
    }
    std::cout << line << "\n";
  }
  std::cout.flush();
  return 0;
}

// ---- quality ----

void PrintQualityRow(const eval::QualityReport& r) {
  const auto label = [&](const char* name) {
    const auto it = r.labels.find(name);
    return it == r.labels.end() ? eval::LabelError{.n = 0,
                                                       .endpoint_error_m = NAN,
                                                       .ade_m = NAN,
                                                       .heading_error_deg = NAN}
                                : it->second;
  };
  const eval::LabelError raw = label("raw"), ekf = label("ekf"), paper = label("ekf_paper"),
                            mbra = label("mbra");
  std::printf("%-36s %6lld %9s %9s %9s %6lld %9s %9s %9s %7lld %8s %8s %8s %8s %8s %8s\n",
              r.episode_id.c_str(), static_cast<long long>(r.n_gps), Fixed(r.gps_rmse_m, 2).c_str(),
              Fixed(r.ekf_rmse_m, 2).c_str(), Fixed(r.ekf_paper_rmse_m, 2).c_str(),
              static_cast<long long>(r.n_heading), Fixed(r.compass_rmse_deg, 1).c_str(),
              Fixed(r.ekf_heading_rmse_deg, 1).c_str(),
              Fixed(r.ekf_paper_heading_rmse_deg, 1).c_str(), static_cast<long long>(ekf.n),
              Fixed(raw.endpoint_error_m, 3).c_str(), Fixed(ekf.endpoint_error_m, 3).c_str(),
              Fixed(paper.endpoint_error_m, 3).c_str(), Fixed(mbra.endpoint_error_m, 3).c_str(),
              Fixed(raw.ade_m, 3).c_str(), Fixed(ekf.ade_m, 3).c_str());
}

// The per-condition breakdown (eval/quality.h has the definitions): one row per condition
// and labeling, of the combined report.
void PrintConditionTable(const eval::QualityReport& r) {
  std::printf("\nlabel error by condition (blocked: collision, or < 0.1 m true motion while the "
              "wheels say > 0.1 m/s; turning: |true heading change| > 0.3 rad over 8/3 s; "
              "stationary: < 0.1 m true motion; straight: the rest)\n");
  std::printf("%-11s %7s %-22s %7s %8s %8s %8s\n", "CONDITION", "FRAMES", "LABELING", "N",
              "END_M", "ADE_M", "HDG_DEG");
  for (const eval::Condition c : eval::kConditions) {
    const std::string name = eval::ConditionName(c);
    const auto frames = r.condition_frames.find(name);
    const long long n_frames = frames == r.condition_frames.end() ? 0 : frames->second;
    const auto it = r.by_condition.find(name);
    if (it == r.by_condition.end()) {
      std::printf("%-11s %7lld %-22s\n", name.c_str(), n_frames, "-");
      continue;
    }
    for (const auto& [labeling, e] : it->second) {
      std::printf("%-11s %7lld %-22s %7lld %8s %8s %8s\n", name.c_str(), n_frames,
                  labeling.c_str(), static_cast<long long>(e.n),
                  Fixed(e.endpoint_error_m, 3).c_str(), Fixed(e.ade_m, 3).c_str(),
                  Fixed(e.heading_error_deg, 1).c_str());
    }
  }
}

// The episode's MBRA labeling: of `model` when given, else the newest stored "mbra/<model>"
// output. nullopt when there is none.
std::optional<storage::StageOutput> MbraOutput(storage::Store& store, const std::string& id,
                                               const std::string& model) {
  if (!model.empty()) return store.GetStageOutput(id, "mbra/" + model, std::nullopt);
  std::optional<storage::StageOutput> newest;
  for (storage::StageOutput& o : store.ListStageOutputs(id)) {
    if (o.stage.rfind("mbra/", 0) != 0) continue;
    if (!newest || o.created_unix_s > newest->created_unix_s) newest = std::move(o);
  }
  // The listing leaves the data out.
  if (newest) return store.GetStageOutput(id, newest->stage, newest->version);
  return newest;
}

// Scores an MBRA labeling (pipeline::DecodeLabeling rows) against the truth into report.labels
// ["mbra"] and report.by_condition[*]["mbra"]; adds it to `plotted` for the label plot; returns
// the model id.
std::string ScoreMbra(eval::QualityReport& report, const storage::StageOutput& output,
                      const pipeline::FilteredEpisode& filtered,
                      const std::vector<storage::TruthSample>& truth,
                      std::vector<eval::NamedLabeling>& plotted) {
  const std::vector<pipeline::LabelingRow> rows =
      pipeline::DecodeLabeling(pipeline::DecodeTables(output.data));
  std::vector<pipeline::Label> at;
  std::vector<std::array<Pose2, pipeline::kLabelSteps>> poses;
  at.reserve(rows.size());
  poses.reserve(rows.size());
  for (const pipeline::LabelingRow& r : rows) {
    at.push_back({.t_unix_s = r.t_unix_s, .frame_seq = r.frame_seq, .segment = r.segment});
    poses.push_back(r.action.poses);
  }
  report.labels["mbra"] = eval::ScoreLabels(at, poses, truth);
  const auto conditions = eval::ClassifyConditions(at, filtered, truth);
  for (auto& [condition, e] : eval::ScoreByCondition(at, poses, conditions, truth)) {
    report.by_condition[condition]["mbra"] = e;
  }
  const std::string model = output.stage.substr(std::string("mbra/").size());
  eval::NamedLabeling named{.name = "mbra/" + model, .t_unix_s = {}, .poses = poses};
  for (const pipeline::Label& l : at) named.t_unix_s.push_back(l.t_unix_s);
  plotted.push_back(std::move(named));
  return model;
}

// The stored labelings of the labels stage, for the label plot.
std::vector<eval::NamedLabeling> StageLabelings(const std::vector<pipeline::Label>& labels) {
  const std::pair<const char*, pipeline::ActionLabel pipeline::Label::*> members[] = {
      {"raw", &pipeline::Label::raw},
      {"ekf", &pipeline::Label::ekf},
      {"ekf_paper", &pipeline::Label::ekf_paper}};
  std::vector<eval::NamedLabeling> out;
  for (const auto& [name, member] : members) {
    eval::NamedLabeling l{.name = name, .t_unix_s = {}, .poses = {}};
    for (const pipeline::Label& label : labels) {
      l.t_unix_s.push_back(label.t_unix_s);
      l.poses.push_back((label.*member).poses);
    }
    out.push_back(std::move(l));
  }
  return out;
}

int Quality(const DataLocation& location, const std::vector<std::string>& ids, bool json,
            const std::string& plot_dir, bool plot, const std::string& mbra_model) {
  const fs::path data = location.DataDir("quality", "eval_truth.db and plots/");
  auto store = location.OpenStore();
  storage::EvalTruthStore truth_store(data);
  const bool named = !ids.empty();
  const std::vector<std::string> episodes = named ? ids : truth_store.ListTruthEpisodes();
  const fs::path plots = plot_dir.empty() ? data / "plots" / "quality" : fs::path(plot_dir);
  std::vector<eval::QualityReport> reports;
  nlohmann::json per_episode = nlohmann::json::array();
  std::vector<std::string> plot_paths, label_plot_paths;
  std::set<std::string> mbra_models;  // whose MBRA labels were scored
  int problems = 0;
  for (const std::string& id : episodes) {
    const auto skip = [&](const std::string& why) {
      std::cerr << "fleetctl quality: " << id << ": " << why << "\n";
      if (named) ++problems;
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
    const auto filtered = pipeline::LoadFiltered(*store, id);
    const auto track = pipeline::LoadTrack(*store, id);
    const auto paper_track = pipeline::LoadPaperTrack(*store, id);
    const auto labels = pipeline::LoadLabels(*store, id);
    if (!filtered || !track || !labels) {
      std::string missing;
      if (!filtered) missing += " filter";
      if (!track) missing += " smooth";
      if (!labels) missing += " labels";
      skip("no stage output yet for" + missing + " (run a worker; see 'fleetctl jobs list')");
      continue;
    }
    const std::vector<storage::GpsSample> gps = store->ReadGps(id);
    nlohmann::json j;
    try {
      eval::QualityReport report =
          eval::AssessQuality(id, *filtered, gps, *track, *labels, truth,
                                  paper_track ? &*paper_track : nullptr);
      std::vector<eval::NamedLabeling> plotted = StageLabelings(*labels);
      if (const auto mbra = MbraOutput(*store, id, mbra_model)) {
        mbra_models.insert(ScoreMbra(report, *mbra, *filtered, truth, plotted));
      } else if (!mbra_model.empty()) {
        // Still reported (raw and EKF), but a named model's absence is an error.
        std::cerr << "fleetctl quality: " << id << ": no MBRA labels of model " << mbra_model
                  << " (run 'fleetctl relabel')\n";
        ++problems;
      }
      j = report.ToJson();
      if (plot) {
        const fs::path png = plots / PlotFileName(id);
        eval::PlotTrajectories(png, *filtered, gps, *track, truth);
        plot_paths.push_back(png.string());
        j["plot"] = png.string();
        const fs::path label_png = plots / LabelPlotFileName(id);
        eval::PlotLabelEndpoints(label_png, *filtered, truth, plotted);
        label_plot_paths.push_back(label_png.string());
        j["label_plot"] = label_png.string();
      }
      reports.push_back(std::move(report));
    } catch (const std::exception& e) {
      skip(e.what());
      continue;
    }
    per_episode.push_back(std::move(j));
  }
  if (reports.empty()) {
    std::cerr << "fleetctl quality: no episode with ground truth and stage outputs"
              << (named ? "" : " (import simulated rides with --ground-truth, run a worker)")
              << "\n";
    return 1;
  }
  const eval::QualityReport all = eval::CombineQuality(reports);
  if (json) {
    // The combined figures at the top level, so one episode or many read the same way.
    nlohmann::json out = all.ToJson();
    out["episodes"] = std::move(per_episode);
    out["all"] = all.ToJson();
    out["mbra_models"] = mbra_models;
    std::cout << out.dump() << std::endl;
  } else {
    std::printf("%-36s %6s %9s %9s %9s %6s %9s %9s %9s %7s %8s %8s %8s %8s %8s %8s\n", "EPISODE",
                "GPS_N", "GPS_RMSE", "EKF_RMSE", "EKFP_RMSE", "HDG_N", "CMP_DEG", "EKF_DEG",
                "EKFP_DEG", "LABELS", "RAW_END", "EKF_END", "EKFP_END", "MBRA_END", "RAW_ADE",
                "EKF_ADE");
    for (const auto& r : reports) PrintQualityRow(r);
    if (reports.size() > 1) PrintQualityRow(all);
    std::printf(
        "(positions and label errors in metres, headings in degrees; RMSE over GPS fix "
        "and compass times, label errors averaged over labeled frames; EKFP: the paper's plain "
        "EKF, no bias states, no gates)\n");
    PrintConditionTable(all);
    for (const std::string& p : plot_paths) std::printf("plot: %s\n", p.c_str());
    for (const std::string& p : label_plot_paths) std::printf("label plot: %s\n", p.c_str());
    for (const std::string& m : mbra_models) std::printf("MBRA labels of model %s\n", m.c_str());
  }
  if (json) {
    for (const std::string& p : plot_paths) std::cerr << "plot: " << p << "\n";
    for (const std::string& p : label_plot_paths) std::cerr << "label plot: " << p << "\n";
  }
  return problems == 0 ? 0 : 1;
}

}  // namespace

nlohmann::json StagesJson(storage::Store& store, const std::string& episode_id) {
  std::vector<std::string> names = pipeline::StageNames();
  std::map<std::string, std::string> states;
  for (const auto& w : store.ListPipelineWork(episode_id)) {
    states[w.stage] = w.state;
    if (std::find(names.begin(), names.end(), w.stage) == names.end()) names.push_back(w.stage);
  }
  std::map<std::string, storage::StageOutput> outputs;  // the one shown per stage
  for (auto& o : store.ListStageOutputs(episode_id)) {
    if (std::find(names.begin(), names.end(), o.stage) == names.end()) names.push_back(o.stage);
    int current = 0;
    try {
      current = pipeline::StageVersion(o.stage);
    } catch (const std::invalid_argument&) {
    }
    auto it = outputs.find(o.stage);
    // The current version wins; otherwise the newest.
    if (it == outputs.end() || (it->second.version != current &&
                                (o.version == current || o.version > it->second.version))) {
      outputs[o.stage] = o;
    }
  }
  nlohmann::json arr = nlohmann::json::array();
  for (const std::string& stage : names) {
    nlohmann::json j = {{"stage", stage}};
    const auto s = states.find(stage);
    j["state"] = s == states.end() ? nlohmann::json(nullptr) : nlohmann::json(s->second);
    // The stage's current job, when there is one, says best where it stands (a job the queue
    // declared dead after a crashed worker leaves its pipeline work "underway").
    if (std::find(pipeline::StageNames().begin(), pipeline::StageNames().end(), stage) !=
        pipeline::StageNames().end()) {
      const std::vector<storage::Job> jobs =
          store.ListJobs({.dedupe_key = pipeline::StageDedupeKey(stage, episode_id)});
      if (!jobs.empty()) {
        const std::string& js = jobs.front().state;
        j["state"] = js == "done"      ? "completed"
                     : js == "running" ? "underway"
                     : js == "dead"    ? "failed"
                                       : "queued";  // queued, or failed awaiting its retry
        j["job_state"] = js;
        j["job_id"] = jobs.front().id;
      }
    }
    const auto o = outputs.find(stage);
    if (o == outputs.end()) {
      j["version"] = nullptr;
      j["summary"] = nullptr;
      j["created_at"] = nullptr;
      j["job"] = nullptr;
    } else {
      j["version"] = o->second.version;
      j["summary"] = o->second.summary;
      j["created_at"] = IsoTime(o->second.created_unix_s);
      j["job"] = o->second.job_id;
    }
    arr.push_back(std::move(j));
  }
  return arr;
}

std::vector<std::string> SchedulePipeline(storage::Store& store,
                                          const std::vector<std::string>& episode_ids) {
  std::vector<std::string> scheduled;
  for (const std::string& id : episode_ids) {
    const std::optional<storage::Episode> e = store.GetEpisode(id);
    if (!e || e->status != "complete") continue;
    // Imported now: new data, even when an earlier import of this id ran its pipeline.
    pipeline::ScheduleEpisode(store, id, 0, /*data_changed=*/true);
    scheduled.push_back(id);
  }
  return scheduled;
}

Runner AddPipelineCommands(CLI::App& app) {
  struct Options {
    std::string track_id, stage = "smooth", format = "csv";
    std::vector<std::string> ids;
    bool json = false, no_plot = false;
    std::string plot_dir, mbra_model;
  };
  auto o = std::make_shared<Options>();
  CLI::App* track = app.add_subcommand(
      "track", "print an episode's 10 Hz track: smoothed poses (smooth) or filtered samples");
  track->add_option("ID", o->track_id, "episode id")->required();
  track->add_option("--stage", o->stage, "smooth: the EKF/RTS track; filter: the filtered samples")
      ->check(CLI::IsMember({"smooth", "filter"}))
      ->capture_default_str();
  track->add_option("--format", o->format, "csv (with a header) or json")
      ->check(CLI::IsMember({"csv", "json"}))
      ->capture_default_str();

  CLI::App* quality = app.add_subcommand(
      "quality",
      "track and label quality against simulator ground truth (GPS vs EKF position and heading "
      "RMSE, raw vs EKF vs paper-EKF vs MBRA label errors, in total and by condition: straight, "
      "turning, blocked, stationary), with a trajectory and a label-endpoint plot per episode");
  quality->add_option("ID", o->ids, "episodes (default: every episode with ground truth)");
  quality->add_flag("--json", o->json, "print JSON (the combined figures at the top level)");
  quality->add_option("--plot,--plots", o->plot_dir,
                      "folder for the PNG plots: per episode ID.png (true, GPS and EKF tracks) and "
                      "ID_labels.png (each labeling's label endpoints p_8 on the true track) "
                      "(default: DATA/plots/quality)");
  quality->add_flag("--no-plot", o->no_plot, "do not write plots");
  quality->add_option("--mbra-model", o->mbra_model,
                      "score this MBRA model's labels (default: each episode's newest)");

  return [=](const DataLocation& data) -> std::optional<int> {
    if (*track) return Track(data, o->track_id, o->stage, o->format);
    if (*quality) return Quality(data, o->ids, o->json, o->plot_dir, !o->no_plot, o->mbra_model);
    return std::nullopt;
  };
}

}  // namespace erz::fleetctl
