// fleetctl jobs: list, show, retry, wait for and enqueue jobs of the store's queue (the store of
// --data DIR, or of --store DIR|URI --blobs DIR: data_location.h).
//
//   fleetctl --data DIR jobs list [--json] [--state S] [--kind K]
//   fleetctl --data DIR jobs show ID [--json]
//   fleetctl --data DIR jobs retry ID
//   fleetctl --data DIR jobs wait [--timeout S]
//   fleetctl --data DIR jobs enqueue KIND [--payload JSON] [--priority N] [--dedupe-key K]
//                                         [--max-attempts N] [--json]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <thread>

#include "common/clock.h"
#include "commands.h"
#include "pipeline/stages.h"

namespace erz::fleetctl {
namespace {

using storage::Job;

// The episode a job is for, or null.
nlohmann::json EpisodeOf(const Job& j) { return storage::JobJson(j, false)["episode"]; }

std::string CountsLine(const storage::JobCounts& c) {
  char buf[160];
  std::snprintf(buf, sizeof buf, "%lld queued, %lld running, %lld failed, %lld done, %lld dead",
                static_cast<long long>(c.queued), static_cast<long long>(c.running),
                static_cast<long long>(c.failed), static_cast<long long>(c.done),
                static_cast<long long>(c.dead));
  return buf;
}

std::optional<std::int64_t> ParseId(const std::string& s) {
  try {
    std::size_t used = 0;
    const long long id = std::stoll(s, &used);
    if (used == s.size() && id > 0) return id;
  } catch (const std::exception&) {
  }
  return std::nullopt;
}

int List(const DataLocation& data, bool json, const std::string& state, const std::string& kind) {
  auto store = data.OpenStore();
  storage::JobFilter filter;
  if (!state.empty()) filter.state = state;
  if (!kind.empty()) filter.kind = kind;
  const std::vector<Job> jobs = store->ListJobs(filter);
  if (json) {
    nlohmann::json arr = nlohmann::json::array();
    for (const Job& j : jobs) arr.push_back(storage::JobJson(j, false));
    std::cout << arr.dump() << std::endl;
    return 0;
  }
  std::printf("%6s %-8s %-8s %8s %4s %-36s %-24s %s\n", "ID", "KIND", "STATE", "ATTEMPTS", "PRIO",
              "EPISODE", "UPDATED", "ERROR");
  for (const Job& j : jobs) {
    const nlohmann::json ep = EpisodeOf(j);
    const std::string attempts = std::to_string(j.attempts) + "/" + std::to_string(j.max_attempts);
    std::printf("%6lld %-8s %-8s %8s %4d %-36s %-24s %s\n", static_cast<long long>(j.id),
                j.kind.c_str(), j.state.c_str(), attempts.c_str(), j.priority,
                ep.is_string() ? ep.get<std::string>().c_str() : "-",
                IsoTime(j.updated_unix_s).c_str(), j.error.c_str());
  }
  std::printf("%zu job(s); all jobs: %s\n", jobs.size(), CountsLine(store->CountJobs()).c_str());
  return 0;
}

int Show(const DataLocation& data, const std::string& id_text, bool json) {
  const auto id = ParseId(id_text);
  if (!id) {
    std::cerr << "fleetctl jobs show: '" << id_text << "' is not a job id\n";
    return 1;
  }
  auto store = data.OpenStore();
  const std::optional<Job> j = store->GetJob(*id);
  if (!j) {
    std::cerr << "fleetctl jobs show: no job " << *id << "\n";
    return 1;
  }
  const nlohmann::json out = storage::JobJson(*j, true);
  if (json) {
    std::cout << out.dump() << std::endl;
    return 0;
  }
  for (const auto& [k, v] : out.items()) {
    std::cout << k << ": " << (v.is_string() ? v.get<std::string>() : v.dump()) << "\n";
  }
  return 0;
}

int Retry(const DataLocation& data, const std::string& id_text) {
  const auto id = ParseId(id_text);
  if (!id) {
    std::cerr << "fleetctl jobs retry: '" << id_text << "' is not a job id\n";
    return 1;
  }
  auto store = data.OpenStore();
  try {
    if (!store->RetryJob(*id)) {
      std::cerr << "fleetctl jobs retry: no job " << *id << "\n";
      return 1;
    }
  } catch (const std::invalid_argument& e) {
    std::cerr << "fleetctl jobs retry: " << e.what() << "\n";
    return 1;
  }
  const std::optional<Job> j = store->GetJob(*id);
  // A stage job: show the stage as queued again in `episodes show`.
  if (j) {
    const nlohmann::json ep = EpisodeOf(*j);
    const auto& stages = pipeline::StageNames();
    if (ep.is_string() && std::find(stages.begin(), stages.end(), j->kind) != stages.end()) {
      try {
        store->RecordPipelineWork({.episode_id = ep.get<std::string>(),
                                   .stage = j->kind,
                                   .state = "queued",
                                   .created_unix_s = NowUnixS()});
      } catch (const storage::NotFoundError&) {
        // The episode is gone; the job will fail on its own.
      }
    }
  }
  std::cout << "job " << *id << " queued again\n";
  return 0;
}

int Wait(const DataLocation& data, double timeout_s, double poll_s) {
  auto store = data.OpenStore();
  using Clock = std::chrono::steady_clock;
  const auto start = Clock::now();
  auto last_progress = start;
  while (true) {
    const storage::JobCounts c = store->CountJobs();
    if (c.queued + c.running == 0 && c.failed == 0) {
      std::cerr << "[jobs] all finished: " << CountsLine(c) << std::endl;
      if (c.dead > 0) {
        std::cerr << "fleetctl jobs wait: " << c.dead
                  << " job(s) are dead; see 'fleetctl jobs list --state dead'\n";
      }
      return 0;
    }
    const auto now = Clock::now();
    const double waited = std::chrono::duration<double>(now - start).count();
    if (timeout_s > 0 && waited >= timeout_s) {
      std::cerr << "fleetctl jobs wait: timed out after " << timeout_s << " s: " << CountsLine(c)
                << "\n";
      return 1;
    }
    if (now - last_progress >= std::chrono::seconds(3)) {
      std::cerr << "[jobs] " << CountsLine(c) << std::endl;
      last_progress = now;
    }
    double sleep_s = poll_s;
    if (timeout_s > 0) sleep_s = std::min(sleep_s, std::max(0.01, timeout_s - waited));
    std::this_thread::sleep_for(std::chrono::duration<double>(sleep_s));
  }
}

int Enqueue(const DataLocation& data, const std::string& kind, const std::string& payload_text,
            int priority, const std::string& dedupe_key, int max_attempts, bool json) {
  nlohmann::json payload;
  try {
    payload = nlohmann::json::parse(payload_text);
  } catch (const nlohmann::json::exception& e) {  // parse_error, or out_of_range (1e400)
    std::cerr << "fleetctl jobs enqueue: --payload is not JSON: " << e.what() << "\n";
    return 1;
  }
  auto store = data.OpenStore();
  storage::EnqueueResult r;
  try {
    r = store->EnqueueJob({.kind = kind,
                           .payload = payload,
                           .priority = priority,
                           .dedupe_key = dedupe_key,
                           .max_attempts = max_attempts});
  } catch (const std::invalid_argument& e) {
    std::cerr << "fleetctl jobs enqueue: " << e.what() << "\n";
    return 1;
  }
  if (json) {
    std::cout << nlohmann::json{{"id", r.id}, {"created", r.created}}.dump() << std::endl;
  } else if (r.created) {
    std::cout << "enqueued job " << r.id << "\n";
  } else {
    std::cout << "job " << r.id << " exists already (dedupe key '" << dedupe_key << "')\n";
  }
  return 0;
}

int Archive(const DataLocation& data, double older_than_s, bool json) {
  auto store = data.OpenStore();
  const std::int64_t n = store->ArchiveJobs(erz::NowUnixS() - older_than_s);
  if (json) {
    std::cout << nlohmann::json{{"archived", n}}.dump() << std::endl;
  } else {
    std::cout << "archived " << n << " done jobs finished more than " << older_than_s
              << " s ago\n";
  }
  return 0;
}

}  // namespace

Runner AddJobsCommands(CLI::App& app) {
  struct Options {
    bool json = false;
    std::string state, kind, id, payload = "{}", dedupe_key;
    double timeout_s = 0, poll_s = 0.5, older_than_s = 86400;
    int priority = 0, max_attempts = 3;
  };
  auto o = std::make_shared<Options>();
  CLI::App* jobs = app.add_subcommand("jobs", "the job queue (pipeline stages and more)");
  jobs->require_subcommand(1);

  CLI::App* list = jobs->add_subcommand("list", "list jobs, by id");
  list->add_flag("--json", o->json, "print JSON");
  list->add_option("--state", o->state, "only jobs in this state")
      ->check(CLI::IsMember({"queued", "running", "done", "failed", "dead"}));
  list->add_option("--kind", o->kind, "only jobs of this kind (filter, smooth, labels, ...)");

  CLI::App* show = jobs->add_subcommand("show", "show one job: payload, lease, error, result");
  show->add_option("ID", o->id, "job id")->required();
  show->add_flag("--json", o->json, "print JSON");

  CLI::App* retry =
      jobs->add_subcommand("retry", "queue a failed, dead or done job again (attempts reset)");
  retry->add_option("ID", o->id, "job id")->required();

  CLI::App* archive = jobs->add_subcommand(
      "archive", "move done jobs out of the live queue into the archive (workers do it too: "
                 "worker --archive-after-s); archived jobs are still listed and counted");
  archive->add_option("--older-than-s", o->older_than_s,
                      "only jobs finished at least this long ago, seconds")
      ->check(CLI::Range(0.0, 1e9))
      ->capture_default_str();
  archive->add_flag("--json", o->json, "print {\"archived\": N}");

  CLI::App* wait = jobs->add_subcommand(
      "wait", "wait until no job is queued or running and none awaits a retry");
  wait->add_option("--timeout", o->timeout_s, "give up (exit 1) after this many seconds; 0: never")
      ->check(CLI::Range(0.0, 86400.0 * 365))
      ->capture_default_str();
  wait->add_option("--poll-s", o->poll_s, "how often to look, seconds")
      ->check(CLI::Range(0.01, 3600.0))
      ->capture_default_str();

  CLI::App* enqueue = jobs->add_subcommand(
      "enqueue", "add a job (e.g. 'sleep' with --payload '{\"seconds\": 5}' to test workers)");
  enqueue->add_option("KIND", o->kind, "job kind")->required();
  enqueue->add_option("--payload", o->payload, "payload, a JSON object")->capture_default_str();
  enqueue->add_option("--priority", o->priority, "higher is claimed first")->capture_default_str();
  enqueue->add_option("--dedupe-key", o->dedupe_key, "add nothing when a job with this key exists");
  enqueue->add_option("--max-attempts", o->max_attempts, "attempts before the job is dead")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  enqueue->add_flag("--json", o->json, "print {\"id\", \"created\"}");

  return [=](const DataLocation& data) -> std::optional<int> {
    if (*list) return List(data, o->json, o->state, o->kind);
    if (*show) return Show(data, o->id, o->json);
    if (*retry) return Retry(data, o->id);
    if (*wait) return Wait(data, o->timeout_s, o->poll_s);
    if (*archive) return Archive(data, o->older_than_s, o->json);
    if (*enqueue) {
      return Enqueue(data, o->kind, o->payload, o->priority, o->dedupe_key, o->max_attempts,
                     o->json);
    }
    return std::nullopt;
  };
}

}  // namespace erz::fleetctl
