// The evaluation driver (eval/eval.h): worlds one after another (at most two in memory), their
// (trial, policy) runs on worker threads with per-thread policy instances, resumable result
// files, aggregates.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <deque>
#include <exception>
#include <fstream>
#include <mutex>
#include <set>
#include <stdexcept>
#include <thread>

#include "common/files.h"
#include "eval/eval.h"
#include "nav/model_store.h"

namespace erz::eval {
namespace {

namespace fs = std::filesystem;

// Bump when a change of this code changes results, so that old result files are not reused.
constexpr int kResultFormat = 3;

std::uint64_t Fnv1a64(const std::string& s) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  for (unsigned char c : s) {
    h ^= c;
    h *= 0x100000001b3ull;
  }
  return h;
}

nlohmann::json WorldOptionsJson(const sim::WorldOptions& w) {
  return {{"size_m", w.size_m},
          {"buildings", w.buildings},
          {"trees", w.trees},
          {"poles", w.poles},
          {"benches", w.benches},
          {"pedestrians", w.pedestrians},
          {"raster_m_per_px", w.raster_m_per_px}};
}

std::string ResultFileName(const std::string& trial_id, const std::string& policy) {
  return trial_id + "." + policy + ".json";
}

std::optional<TrialResult> LoadResult(const fs::path& file, const std::string& trial_id,
                                      const PolicySpec& p, bool frames) {
  std::error_code ec;
  if (!fs::is_regular_file(file, ec)) return std::nullopt;
  try {
    std::ifstream in(file);
    TrialResult r = TrialResult::FromJson(nlohmann::json::parse(in));
    // A result of another model or camera (an earlier run with other --model) is run again.
    if (r.trial_id != trial_id || r.policy != p.name || r.model_id != p.model_id) {
      return std::nullopt;
    }
    // Frames at another size (a policy without frames records none).
    if (frames && r.frame_width_px != 0 &&
        (r.frame_width_px != p.frame_width_px || r.frame_height_px != p.frame_height_px)) {
      return std::nullopt;
    }
    return r;
  } catch (const std::exception&) {
    return std::nullopt;  // a damaged file: run the trial again
  }
}

// Worker threads that keep their own policy instances across tasks.
struct WorkerContext {
  std::map<std::string, std::unique_ptr<nav::WaypointPolicy>> policies;
};

class Pool {
 public:
  using Task = std::function<void(WorkerContext&)>;
  explicit Pool(int threads) {
    for (int i = 0; i < threads; ++i) threads_.emplace_back([this] { Work(); });
  }
  // Drops the tasks not started (after Wait() there are none) and joins the running ones.
  ~Pool() {
    {
      std::lock_guard lock(mutex_);
      stop_ = true;
      pending_ -= static_cast<int>(tasks_.size());
      tasks_.clear();
    }
    wake_.notify_all();
    for (auto& t : threads_) t.join();
  }
  void Submit(Task task) {
    {
      std::lock_guard lock(mutex_);
      tasks_.push_back(std::move(task));
      ++pending_;
    }
    wake_.notify_one();
  }
  // Waits until every submitted task ran; rethrows the first task error. After an error the
  // remaining tasks are dropped.
  void Wait() {
    std::unique_lock lock(mutex_);
    idle_.wait(lock, [&] { return pending_ == 0; });
    if (error_) std::rethrow_exception(error_);
  }
  bool failed() {
    std::lock_guard lock(mutex_);
    return error_ != nullptr;
  }

 private:
  void Work() {
    WorkerContext context;
    for (;;) {
      Task task;
      {
        std::unique_lock lock(mutex_);
        wake_.wait(lock, [&] { return stop_ || !tasks_.empty(); });
        if (tasks_.empty()) return;
        task = std::move(tasks_.front());
        tasks_.pop_front();
        if (error_) {  // failing: drop what is left
          if (--pending_ == 0) idle_.notify_all();
          continue;
        }
      }
      try {
        task(context);
      } catch (...) {
        std::lock_guard lock(mutex_);
        if (!error_) error_ = std::current_exception();
      }
      std::lock_guard lock(mutex_);
      if (--pending_ == 0) idle_.notify_all();
    }
  }
  std::mutex mutex_;
  std::condition_variable wake_, idle_;
  std::deque<Task> tasks_;
  int pending_ = 0;
  bool stop_ = false;
  std::exception_ptr error_;
  std::vector<std::thread> threads_;
};

// Everything of one world that its tasks share; the last task to finish plots and frees it.
struct WorldRun {
  std::shared_ptr<const sim::World> world;
  std::vector<Trial> trials;
  std::size_t first_trial = 0;  // index of trials[0] in the report
  std::atomic<int> remaining{0};
};

}  // namespace

nlohmann::json EvalOptions::ResultOptionsJson() const {
  return {{"format", kResultFormat},
          {"world_seeds", world_seeds},
          {"world", WorldOptionsJson(world)},
          {"trials", trials.ToJson()},
          {"runner", runner.ToJson()}};
}

std::string RunKey(const EvalOptions& o) {
  char hex[32];
  std::snprintf(
      hex, sizeof hex, "%012llx",
      static_cast<unsigned long long>(Fnv1a64(o.ResultOptionsJson().dump()) & 0xffffffffffffull));
  const std::string first = o.world_seeds.empty() ? "0" : std::to_string(o.world_seeds.front());
  return first + "-" + std::to_string(o.world_seeds.size()) + "w-" + hex;
}

nlohmann::json PolicySummary::ToJson() const {
  return {{"policy", policy},
          {"model", model_id},
          {"trials", trials},
          {"reached", reached},
          {"goal_success", goal_success},
          {"coverage", coverage},
          {"missed", missed},
          {"collisions", collisions},
          {"stuck", stuck},
          {"timeouts", timeouts},
          {"geofence", geofence},
          {"mission_failed", mission_failed},
          {"interventions", interventions},
          {"mean_time_to_goal_s",
           mean_time_to_goal_s ? nlohmann::json(*mean_time_to_goal_s) : nlohmann::json(nullptr)},
          {"safety_holds", safety_holds}};
}

PolicySummary Summarize(const std::string& policy, const std::string& model_id,
                        const std::vector<TrialResult>& results) {
  PolicySummary s;
  s.policy = policy;
  s.model_id = model_id;
  double coverage = 0, time = 0;
  for (const TrialResult& r : results) {
    if (r.policy != policy) continue;
    ++s.trials;
    coverage += r.coverage;
    s.safety_holds += r.holds;
    if (r.intervention()) ++s.interventions;
    switch (r.outcome) {
      case Outcome::kReached:
        ++s.reached;
        time += r.time_s;
        break;
      case Outcome::kMissed:
        ++s.missed;
        break;
      case Outcome::kCollision:
        ++s.collisions;
        break;
      case Outcome::kStuck:
        ++s.stuck;
        break;
      case Outcome::kGeofence:
        ++s.geofence;
        break;
      case Outcome::kTimeout:
        ++s.timeouts;
        break;
      case Outcome::kMissionFailed:
        ++s.mission_failed;
        break;
    }
  }
  if (s.trials > 0) {
    s.goal_success = static_cast<double>(s.reached) / s.trials;
    s.coverage = coverage / s.trials;
  }
  if (s.reached > 0) s.mean_time_to_goal_s = time / s.reached;
  return s;
}

nlohmann::json EvalReport::ToJson() const {
  nlohmann::json policies = nlohmann::json::object();
  for (const PolicySummary& s : summaries) policies[s.policy] = s.ToJson();
  nlohmann::json trials_json = nlohmann::json::array();
  for (const Trial& t : trials) {
    nlohmann::json j = t.ToJson();
    j["results"] = nlohmann::json::object();
    for (const TrialResult& r : results) {
      if (r.trial_id == t.id) j["results"][r.policy] = r.ToJson(/*with_trajectory=*/false);
    }
    trials_json.push_back(std::move(j));
  }
  nlohmann::json worlds_json = nlohmann::json::array();
  for (const WorldInfo& w : worlds) {
    worlds_json.push_back({{"seed", w.seed},
                           {"origin", {{"lat", w.origin.lat_deg}, {"lon", w.origin.lon_deg}}},
                           {"trials", w.trials},
                           {"generate_s", w.generate_s}});
  }
  return {{"policies", policies},
          {"trials", trials_json},
          {"worlds", worlds_json},
          {"seed", worlds.empty() ? nlohmann::json(nullptr) : nlohmann::json(worlds.front().seed)},
          {"run", run_key},
          {"resumed", resumed}};
}

EvalReport Evaluate(const std::vector<PolicySpec>& policies, const EvalOptions& o) {
  if (o.world_seeds.empty()) throw std::invalid_argument("Evaluate: no world seeds");
  if (policies.empty()) throw std::invalid_argument("Evaluate: no policies");
  if (o.jobs < 1) throw std::invalid_argument("Evaluate: jobs must be >= 1");
  o.trials.Validate();
  std::set<std::string> names;
  for (const PolicySpec& p : policies) {
    if (p.name.empty() || p.name.find_first_of("/. \\") != std::string::npos) {
      throw std::invalid_argument("Evaluate: policy name '" + p.name +
                                  "' must be non-empty without '/', '.', spaces");
    }
    if (!names.insert(p.name).second) {
      throw std::invalid_argument("Evaluate: policy '" + p.name + "' given twice");
    }
    if (p.make && (p.frame_width_px < 8 || p.frame_height_px < 8)) {
      throw std::invalid_argument("Evaluate: policy '" + p.name + "' needs a frame size");
    }
  }

  EvalReport report;
  report.run_key = RunKey(o);
  const fs::path trials_dir = o.out_dir.empty() ? fs::path() : o.out_dir / "trials";
  if (!o.out_dir.empty()) {
    fs::create_directories(trials_dir);
    erz::WriteFileAtomic(o.out_dir / "run.json", o.ResultOptionsJson().dump(2) + "\n");
  }
  std::mutex mutex;  // guards report.results, progress output
  auto say = [&](const std::string& line) {
    if (!o.progress) return;
    std::lock_guard lock(mutex);
    o.progress(line);
  };

  // (trial, policy) in report order, sized up front: workers write into it while the main
  // thread adds the next world's trials, so it must never reallocate.
  const std::size_t per_world =
      static_cast<std::size_t>(o.trials.goals_per_world + o.trials.routes_per_world);
  std::vector<std::optional<TrialResult>> slots(o.world_seeds.size() * per_world * policies.size());
  std::atomic<int> done{0};
  const int total = static_cast<int>(slots.size());
  const auto wall0 = std::chrono::steady_clock::now();

  auto plot_world = [&](const WorldRun& wr) {
    if (o.plots_dir.empty()) return;
    sim::MapGeoRef georef;
    const cv::Mat map = wr.world->MapImage(0.25, &georef);
    for (std::size_t i = 0; i < wr.trials.size(); ++i) {
      std::vector<const TrialResult*> results;
      for (std::size_t p = 0; p < policies.size(); ++p) {
        const auto& slot = slots[(wr.first_trial + i) * policies.size() + p];
        if (slot) results.push_back(&*slot);
      }
      PlotTrial(o.plots_dir / (wr.trials[i].id + ".png"), map, georef, wr.trials[i], results,
                o.runner.reach_radius_m);
    }
  };

  {
    Pool pool(o.jobs);
    std::vector<std::shared_ptr<WorldRun>> runs;
    std::mutex world_mutex;
    std::condition_variable world_done;
    int alive = 0;  // worlds whose tasks are not all finished
    for (std::size_t w = 0; w < o.world_seeds.size(); ++w) {
      {
        // At most two worlds in memory: generate the next while the current one runs. (Polled:
        // a failed task never finishes its world.)
        std::unique_lock lock(world_mutex);
        while (alive >= 2 && !pool.failed()) {
          world_done.wait_for(lock, std::chrono::milliseconds(200));
        }
      }
      if (pool.failed()) break;
      const std::uint64_t seed = o.world_seeds[w];
      const auto g0 = std::chrono::steady_clock::now();
      auto wr = std::make_shared<WorldRun>();
      wr->world = std::make_shared<const sim::World>(sim::World::Generate(seed, o.world));
      wr->trials = MakeTrials(*wr->world, o.trials);
      if (wr->trials.size() != per_world) {
        throw std::logic_error("Evaluate: MakeTrials gave " + std::to_string(wr->trials.size()) +
                               " trials, expected " + std::to_string(per_world));
      }
      WorldInfo info;
      info.seed = seed;
      info.origin = wr->world->frame().origin();
      info.trials = static_cast<int>(wr->trials.size());
      info.generate_s =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - g0).count();
      say("[eval] world " + std::to_string(seed) + " (" + std::to_string(w + 1) + "/" +
          std::to_string(o.world_seeds.size()) + "): " + std::to_string(wr->trials.size()) +
          " trials");
      std::vector<std::pair<std::size_t, std::size_t>> todo;  // (slot, policy)
      {
        std::lock_guard lock(mutex);
        report.worlds.push_back(info);
        wr->first_trial = report.trials.size();
        for (std::size_t i = 0; i < wr->trials.size(); ++i) {
          report.trials.push_back(wr->trials[i]);
          for (std::size_t p = 0; p < policies.size(); ++p) {
            const std::size_t slot = (wr->first_trial + i) * policies.size() + p;
            const PolicySpec& spec = policies[p];
            if (o.resume && !trials_dir.empty()) {
              slots[slot] = LoadResult(trials_dir / ResultFileName(wr->trials[i].id, spec.name),
                                       wr->trials[i].id, spec, static_cast<bool>(spec.make));
            }
            if (slots[slot]) {
              ++report.resumed;
              ++done;
            } else {
              todo.push_back({slot, p});
            }
          }
        }
      }
      if (report.resumed > 0 && todo.empty()) {
        say("[eval] world " + std::to_string(seed) + ": every result loaded from " +
            trials_dir.string());
      }
      if (todo.empty()) {
        plot_world(*wr);
        continue;
      }
      wr->remaining = static_cast<int>(todo.size());
      {
        std::lock_guard lock(world_mutex);
        ++alive;
      }
      for (const auto& [slot, p] : todo) {
        const std::size_t trial_index = slot / policies.size() - wr->first_trial;
        pool.Submit([&, wr, slot = slot, p = p, trial_index](WorkerContext& ctx) {
          const PolicySpec& spec = policies[p];
          const Trial& trial = wr->trials[trial_index];
          nav::WaypointPolicy* policy = nullptr;
          if (spec.make) {
            auto& instance = ctx.policies[spec.name];
            if (!instance) {
              try {
                instance = spec.make();
              } catch (const std::exception& e) {
                throw std::runtime_error("policy " + spec.name + " (" + spec.model_id +
                                         "): " + e.what());
              }
              if (!instance) throw std::runtime_error("policy " + spec.name + ": no instance");
            }
            policy = instance.get();
          }
          RunnerOptions ro = o.runner;
          ro.camera.width_px = spec.frame_width_px;
          ro.camera.height_px = spec.frame_height_px;
          TrialResult r = RunTrial(*wr->world, trial, policy, spec.name, spec.model_id, ro);
          if (!trials_dir.empty()) {
            erz::WriteFileAtomic(trials_dir / ResultFileName(trial.id, spec.name),
                                 r.ToJson().dump() + "\n");
          }
          const int n = ++done;
          char line[512];
          std::snprintf(
              line, sizeof line,
              "[eval] %d/%d %s %s: %s, coverage %.2f, %.0f s simulated (%.1f s wall, "
              "%.0f s elapsed)",
              n, total, trial.id.c_str(), spec.name.c_str(), OutcomeName(r.outcome), r.coverage,
              r.time_s, r.wall_s,
              std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count());
          {
            std::lock_guard lock(mutex);
            slots[slot] = std::move(r);
          }
          say(line);
          if (--wr->remaining == 0) {
            plot_world(*wr);
            {
              std::lock_guard lock(world_mutex);
              --alive;
            }
            world_done.notify_all();
          }
        });
      }
    }
    // A failed pool never finishes a world's count: Wait() returns once the queue drains.
    pool.Wait();
  }

  for (auto& s : slots) {
    if (s) report.results.push_back(std::move(*s));
  }
  for (const PolicySpec& p : policies) {
    report.summaries.push_back(Summarize(p.name, p.model_id, report.results));
  }
  return report;
}

}  // namespace erz::eval
