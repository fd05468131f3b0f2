// fleetctl: the operator's command-line tool over a data directory (the store of storage/).
// The store may live elsewhere: `--store DIR|postgresql://... --blobs DIR` instead of (or beside)
// `--data DIR`, as the services take them (data_location.h); the commands that use the data
// directory's other files (models, evaluations, ground truth) still need --data then.
//
//   fleetctl --data DIR import frodobots RIDE_DIR... [--json] [--ground-truth DIR] [--replace]
//   fleetctl --data DIR episodes list [--json]
//   fleetctl --data DIR episodes show ID [--json]      (with the status of its pipeline stages)
//   fleetctl --data DIR export ID OUT_DIR
//   fleetctl --data DIR jobs list|show|retry|wait|enqueue ...        (jobs.cc)
//   fleetctl --data DIR track ID [--stage smooth|filter] [--format csv|json]
//   fleetctl --data DIR quality [ID...] [--json] [--plot DIR]        (pipeline_commands.cc)
//   fleetctl --data DIR diagnose goal-fit [ID...|--all] [--json]     (diagnose_commands.cc)
//   fleetctl --data DIR pki init | issue NAME --role R | list        (pki_commands.cc)
//
// An import schedules the pipeline (filter -> smooth -> labels) of every episode it imported;
// a worker (`worker --data DIR`) runs it.
// A RIDE_DIR may also be a folder of ride folders (ride_*) or of output_rides_* folders (as
// erz-sim generate writes them). Progress goes to stderr, results to stdout. Exit status: 0 ok,
// 1 an error (a ride that could not be imported, an unknown episode, a failed write), 2 a bad
// command line.
#include <chrono>
#include <cmath>
#include <ctime>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "commands.h"
#include "common/config.h"
#include "common/log.h"
#include "frodobots/importer.h"
#include "frodobots/ride_writer.h"
#include "storage/eval_truth.h"
#include "storage/records_json.h"
#include "storage/store.h"

namespace erz::fleetctl {

std::string Fixed(double v, int digits) {
  if (!std::isfinite(v)) return "-";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.*f", digits, v);
  return buf;
}

}  // namespace erz::fleetctl

namespace {

namespace fs = std::filesystem;
using erz::storage::DistanceSource;
using erz::storage::Episode;
using erz::storage::EpisodeJson;
using erz::storage::IsoTime;

// Ride folders named on the command line, with folders of rides expanded.
std::vector<fs::path> ExpandRides(const std::vector<std::string>& args) {
  std::vector<fs::path> rides;
  for (const std::string& a : args) {
    const fs::path p(a);
    std::error_code ec;
    bool is_ride = false;
    std::vector<fs::path> subs;
    for (fs::directory_iterator it(p, ec), end; !ec && it != end; it.increment(ec)) {
      const std::string n = it->path().filename().string();
      if (n.rfind("control", 0) == 0) is_ride = true;
      if (it->is_directory() && (n.rfind("ride_", 0) == 0 || n.rfind("output_rides_", 0) == 0)) {
        subs.push_back(it->path());
      }
    }
    if (is_ride || subs.empty()) {
      rides.push_back(p);  // a ride (or something ReadRide will report as not one)
      continue;
    }
    std::sort(subs.begin(), subs.end());
    std::vector<std::string> names;
    for (const auto& s : subs) names.push_back(s.string());
    if (subs.front().filename().string().rfind("output_rides_", 0) == 0 ||
        subs.back().filename().string().rfind("output_rides_", 0) == 0) {
      for (const auto& r : ExpandRides(names)) rides.push_back(r);
    } else {
      rides.insert(rides.end(), subs.begin(), subs.end());
    }
  }
  return rides;
}

void PrintCounts(const char* title, const std::map<std::string, int64_t>& m) {
  if (m.empty()) return;
  std::cout << title << ":\n";
  for (const auto& [k, v] : m) std::cout << "  " << k << ": " << v << "\n";
}

int Import(const erz::fleetctl::DataLocation& data, const std::vector<std::string>& args, bool json,
           const std::string& truth_dir, bool replace) {
  auto store = data.OpenStore();
  std::unique_ptr<erz::storage::EvalTruthStore> truth;
  erz::frodobots::ImportOptions options;
  if (!truth_dir.empty()) {
    if (!fs::is_directory(truth_dir)) {
      std::cerr << "fleetctl import: --ground-truth " << truth_dir << " is not a directory\n";
      return 1;
    }
    truth = std::make_unique<erz::storage::EvalTruthStore>(
        data.DataDir("import --ground-truth", "eval_truth.db"));
    options.ground_truth_dir = truth_dir;
  }
  if (replace) options.on_existing = erz::frodobots::ImportOptions::OnExisting::kReplace;
  const auto rides = ExpandRides(args);
  options.progress = [](const erz::frodobots::ImportProgress& p) {
    if (p.stage == "storing") return;
    std::cerr << "[import] ride " << p.ride_index + 1 << "/" << p.rides << " " << p.ride << ": "
              << p.stage << " (" << p.rows_read << " rows read)" << std::endl;
  };
  const auto s = erz::frodobots::ImportRides(*store, store->blobs(), truth.get(), rides, options);
  // The worker picks these up (`worker --data DIR`).
  const std::vector<std::string> scheduled = erz::fleetctl::SchedulePipeline(*store, s.imported);
  if (!scheduled.empty()) {
    std::cerr << "[import] pipeline scheduled for " << scheduled.size() << " episode(s)"
              << std::endl;
  }
  if (json) {
    nlohmann::json j = s.ToJson();
    j["scheduled"] = scheduled;
    std::cout << j.dump() << std::endl;
  } else {
    std::cout << "imported " << s.imported.size() << " ride(s), skipped " << s.skipped.size()
              << " already present, " << s.report.errors.size() << " failed\n";
    for (const auto& id : s.episodes) std::cout << "  episode " << id << "\n";
    std::cout << "rows read: " << s.report.rows_read << ", rejected: " << s.report.RejectedTotal()
              << "\n";
    PrintCounts("rejected by reason", s.report.rows_rejected);
    PrintCounts("repaired / other events", s.report.rows_repaired);
    if (s.truth_samples)
      std::cout << "ground truth samples (eval only): " << s.truth_samples << "\n";
    for (const auto& e : s.report.errors)
      std::cout << "error: " << e.ride << ": " << e.message << "\n";
    for (const auto& w : s.report.warnings) std::cout << "warning: " << w << "\n";
    if (s.wall_s > 0) {
      std::cout << "ride time " << s.ride_s << " s in " << s.wall_s << " s wall ("
                << s.ride_s / 3600.0 / (s.wall_s / 60.0) << " ride-hours per minute)\n";
    }
  }
  return s.report.errors.empty() ? 0 : 1;
}

int EpisodesList(const erz::fleetctl::DataLocation& data, bool json) {
  auto store = data.OpenStore();
  const auto episodes = store->ListEpisodes();
  if (json) {
    nlohmann::json arr = nlohmann::json::array();
    for (const auto& e : episodes) arr.push_back(EpisodeJson(e, false));
    std::cout << arr.dump() << std::endl;
    return 0;
  }
  std::printf("%-34s %-22s %-10s %-9s %-24s %9s %8s %8s %10s %-8s\n", "ID", "ROBOT", "SOURCE",
              "STATUS", "STARTED", "DURATION", "SAMPLES", "FRAMES", "DISTANCE", "FROM");
  for (const auto& e : episodes) {
    std::printf("%-34s %-22s %-10s %-9s %-24s %8.1fs %8lld %8lld %9.1fm %-8s\n", e.id.c_str(),
                e.robot_id.c_str(), e.source.c_str(), e.status.c_str(),
                IsoTime(e.started_unix_s).c_str(), e.duration_s,
                static_cast<long long>(e.n_samples), static_cast<long long>(e.n_frames),
                e.distance_m, DistanceSource(e).c_str());
  }
  std::printf(
      "%zu episode(s); DISTANCE FROM: smoothed = the EKF track, gps = running medians "
      "of the raw fixes\n",
      episodes.size());
  return 0;
}

int EpisodesShow(const erz::fleetctl::DataLocation& data, const std::string& id, bool json) {
  auto store = data.OpenStore();
  const auto e = store->GetEpisode(id);
  if (!e) {
    std::cerr << "fleetctl episodes show: no episode '" << id << "'\n";
    return 1;
  }
  nlohmann::json j = EpisodeJson(*e, true);
  j["stages"] = erz::fleetctl::StagesJson(*store, id);
  if (json) {
    std::cout << j.dump() << std::endl;
  } else {
    for (const auto& [k, v] : j.items()) {
      if (k != "meta" && k != "stages")
        std::cout << k << ": " << (v.is_string() ? v.get<std::string>() : v.dump()) << "\n";
    }
    std::cout << "meta: " << j["meta"].dump(2) << "\n";
    std::cout << "stages:\n";
    for (const auto& st : j["stages"]) {
      const std::string state = st["state"].is_string() ? st["state"].get<std::string>() : "-";
      const std::string version =
          st["version"].is_number() ? "v" + std::to_string(st["version"].get<int>()) : "-";
      std::printf("  %-8s %-10s %-4s %s\n", st["stage"].get<std::string>().c_str(), state.c_str(),
                  version.c_str(), st["summary"].is_null() ? "" : st["summary"].dump().c_str());
    }
  }
  return 0;
}

int Export(const erz::fleetctl::DataLocation& data, const std::string& id, const fs::path& out) {
  auto store = data.OpenStore();
  if (!store->GetEpisode(id)) {
    std::cerr << "fleetctl export: no episode '" << id << "'\n";
    return 1;
  }
  const auto r = erz::frodobots::ExportEpisode(*store, store->blobs(), id, out);
  std::cout << "exported " << id << " to " << r.ride_dir.string() << ": " << r.control_rows
            << " control rows, " << r.gps_rows << " GPS rows, " << r.imu_rows << " IMU rows, "
            << r.frames << " frames in " << r.segments << " segments";
  if (r.frames_not_exported)
    std::cout << " (" << r.frames_not_exported << " frames not exportable)";
  std::cout << "\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"fleetctl: operate the ERZ fleet's data"};
  erz::config::CommonOptions common;
  erz::fleetctl::StoreFlags store_flags;
  erz::fleetctl::AddStoreFlags(app, store_flags);
  erz::config::AddCommonOptions(app, common);
  app.require_subcommand(1);

  CLI::App* import = app.add_subcommand("import", "import recorded rides");
  import->require_subcommand(1);
  CLI::App* frodobots = import->add_subcommand("frodobots", "import FrodoBots-2K ride folders");
  std::vector<std::string> ride_args;
  bool import_json = false, replace = false;
  std::string truth_dir;
  frodobots->add_option("RIDE_DIR", ride_args, "ride folders (or folders of them)")->required();
  frodobots->add_flag("--json", import_json, "print the report as JSON");
  frodobots->add_option("--ground-truth", truth_dir,
                        "erz-sim ground_truth folder: stored for evaluation only");
  frodobots->add_flag("--replace", replace, "re-import rides already stored (default: skip them)");

  CLI::App* episodes = app.add_subcommand("episodes", "list and inspect episodes");
  episodes->require_subcommand(1);
  CLI::App* list = episodes->add_subcommand("list", "list episodes, newest first");
  bool list_json = false;
  list->add_flag("--json", list_json, "print JSON");
  CLI::App* show = episodes->add_subcommand("show", "show one episode");
  std::string show_id;
  bool show_json = false;
  show->add_option("ID", show_id, "episode id")->required();
  show->add_flag("--json", show_json, "print JSON");

  CLI::App* exp =
      app.add_subcommand("export", "write an episode out as a FrodoBots-2K ride folder");
  std::string export_id, export_dir;
  exp->add_option("ID", export_id, "episode id")->required();
  exp->add_option("DIR", export_dir, "output folder (the ride goes to DIR/ID)")->required();

  const erz::fleetctl::Runner jobs = erz::fleetctl::AddJobsCommands(app);
  const erz::fleetctl::Runner pipeline = erz::fleetctl::AddPipelineCommands(app);
  const erz::fleetctl::Runner learning = erz::fleetctl::AddLearningCommands(app);
  const erz::fleetctl::Runner registry = erz::fleetctl::AddRegistryCommands(app);
  const erz::fleetctl::Runner mission = erz::fleetctl::AddMissionCommands(app);
  const erz::fleetctl::Runner eval = erz::fleetctl::AddEvalCommands(app);
  const erz::fleetctl::Runner diagnose = erz::fleetctl::AddDiagnoseCommands(app);
  const erz::fleetctl::Runner users = erz::fleetctl::AddUsersCommands(app);
  const erz::fleetctl::Runner pki = erz::fleetctl::AddPkiCommands(app);

  std::optional<erz::fleetctl::DataLocation> location;
  try {
    if (!erz::config::ParseCommandLine(app, argc, argv)) return 0;
    location.emplace(store_flags);
  } catch (const erz::config::ConfigError& e) {
    std::cerr << "fleetctl: " << e.what() << "\n"
              << "run 'fleetctl --help' for usage\n";
    return 2;
  } catch (const erz::fleetctl::StoreFlagsError& e) {
    std::cerr << "fleetctl: " << e.what() << "\n"
              << "run 'fleetctl --help' for usage\n";
    return 2;
  }
  const erz::fleetctl::DataLocation& data = *location;
  try {
    erz::log::SetupLogging("fleetctl", common.log_level, common.log_format);
    if (*frodobots) return Import(data, ride_args, import_json, truth_dir, replace);
    if (*list) return EpisodesList(data, list_json);
    if (*show) return EpisodesShow(data, show_id, show_json);
    if (*exp) return Export(data, export_id, export_dir);
    if (const auto rc = jobs(data)) return *rc;
    if (const auto rc = pipeline(data)) return *rc;
    if (const auto rc = learning(data)) return *rc;
    if (const auto rc = registry(data)) return *rc;
    if (const auto rc = mission(data)) return *rc;
    if (const auto rc = eval(data)) return *rc;
    if (const auto rc = diagnose(data)) return *rc;
    if (const auto rc = users(data)) return *rc;
    if (const auto rc = pki(data)) return *rc;
  } catch (const erz::fleetctl::StoreFlagsError& e) {  // a command that needs --data
    std::cerr << "fleetctl: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "fleetctl: " << e.what() << "\n";
    return 1;
  }
  return 2;
}
