// The job handlers the worker binary registers (worker.h): the pipeline stages and "sleep".
#include <chrono>
#include <cmath>
#include <memory>
#include <string>

#include "common/clock.h"
#include "pipeline/stages.h"
#include "worker/worker.h"

namespace erz::worker {
namespace {

// The episode a stage job is for; PermanentJobError when the payload does not name one.
std::string EpisodeOf(const storage::Job& job) {
  const auto it = job.payload.find("episode");
  if (it == job.payload.end() || !it->is_string() || it->get<std::string>().empty()) {
    throw PermanentJobError("job " + std::to_string(job.id) + " (" + job.kind +
                            "): payload has no \"episode\" string: " + job.payload.dump());
  }
  return it->get<std::string>();
}

// A stage job made for another parameter version than this build's (scheduled by an older or
// newer build): running it would store the current version under the other job's name.
bool CurrentVersion(const storage::Job& job) {
  const auto it = job.payload.find("version");
  return it == job.payload.end() || !it->is_number_integer() ||
         it->get<int>() == pipeline::StageVersion(job.kind);
}

JobHandler StageHandler(const std::string& stage) {
  JobHandler h;
  h.run = [stage](JobContext& ctx) -> JobOutcome {
    const storage::Job& job = ctx.job();
    const std::string episode = EpisodeOf(job);
    if (!CurrentVersion(job)) {
      throw PermanentJobError("job " + std::to_string(job.id) + " (" + stage + ", " + episode +
                              ") is for version " + job.payload["version"].dump() +
                              "; this worker runs version " +
                              std::to_string(pipeline::StageVersion(stage)));
    }
    storage::Store& store = ctx.store();
    // For display only (fleetctl episodes show); the outcome itself lands with the job.
    store.RecordPipelineWork(
        {.episode_id = episode, .stage = stage, .state = "underway", .created_unix_s = NowUnixS()});
    auto result =
        std::make_shared<pipeline::StageResult>(pipeline::RunStage(store, stage, episode));
    ctx.ThrowIfCancelled();
    JobOutcome out;
    out.result = result->result;
    const std::int64_t job_id = job.id;
    out.commit = [&store, result, job_id] { pipeline::CommitStage(store, *result, job_id); };
    return out;
  };
  h.on_unfinished = [stage](storage::Store& store, const storage::Job& job) {
    if (!CurrentVersion(job)) return;
    const std::string episode = EpisodeOf(job);
    store.RecordPipelineWork({.episode_id = episode,
                              .stage = stage,
                              .state = job.state == "dead" ? "failed" : "queued",
                              .created_unix_s = NowUnixS()});
  };
  return h;
}

}  // namespace

JobHandler SleepHandler() {
  JobHandler h;
  h.run = [](JobContext& ctx) -> JobOutcome {
    const auto it = ctx.job().payload.find("seconds");
    if (it == ctx.job().payload.end() || !it->is_number()) {
      throw PermanentJobError("sleep: payload needs a number \"seconds\", got " +
                              ctx.job().payload.dump());
    }
    const double s = it->get<double>();
    if (!std::isfinite(s) || s < 0 || s > 86400) {
      throw PermanentJobError("sleep: \"seconds\" must be in [0, 86400], got " + it->dump());
    }
    if (!ctx.SleepFor(s)) ctx.ThrowIfCancelled();
    return {.result = {{"slept_s", s}}};
  };
  return h;
}

HandlerRegistry DefaultHandlers() {
  HandlerRegistry r;
  for (const std::string& stage : pipeline::StageNames()) r[stage] = StageHandler(stage);
  r["sleep"] = SleepHandler();
  AddLearningHandlers(r);
  return r;
}

}  // namespace erz::worker
