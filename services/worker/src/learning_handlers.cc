// The learning jobs (train-mbra, train-logonav, relabel) for the pool: thin adapters from a job
// to nav/learning.h, compiled in where libtorch exists.
#include <memory>
#include <stdexcept>
#include <string>

#include <spdlog/spdlog.h>

#include "common/clock.h"
#include "worker/worker.h"
#ifdef ERZ_HAVE_TORCH
#include "nav/learning.h"
#include "nav/sim_depth.h"
#include "pipeline/stages.h"
#include "storage/errors.h"
#endif

namespace erz::worker {

#ifdef ERZ_HAVE_TORCH
namespace {

// A payload string field; PermanentJobError naming it when missing or not a string.
std::string Field(const storage::Job& job, const char* name) {
  const auto it = job.payload.find(name);
  if (it == job.payload.end() || !it->is_string() || it->get<std::string>().empty()) {
    throw PermanentJobError("job " + std::to_string(job.id) + " (" + job.kind +
                            "): payload needs a string \"" + name + "\": " + job.payload.dump());
  }
  return it->get<std::string>();
}

JobHandler TrainHandler(const std::string& kind) {
  JobHandler h;
  h.run = [kind](JobContext& ctx) -> JobOutcome {
    const storage::Job& job = ctx.job();
    nlohmann::json payload = job.payload;
    payload["kind"] = kind;
    nav::TrainRequest request;
    try {
      request = nav::TrainRequest::FromJson(payload);
    } catch (const std::invalid_argument& e) {
      throw PermanentJobError("job " + std::to_string(job.id) + " (" + job.kind + "): " + e.what());
    }
    double last_log = -1e9;
    const auto progress = [&](const nav::TrainProgress& p) {
      if (p.elapsed_s - last_log < 10 && p.step != p.total_steps) return;
      last_log = p.elapsed_s;
      spdlog::info("job {} ({}): {} step {}/{} loss {:.4f}{} {:.1f} samples/s", job.id, job.kind,
                   p.phase, p.step, p.total_steps, p.train_loss,
                   p.validation_loss >= 0 ? fmt::format(" val {:.4f}", p.validation_loss) : "",
                   p.samples_per_s);
    };
    nav::TrainResult r;
    try {
      r = nav::Train(
          ctx.store(), ctx.data_dir(), request, progress, [&ctx] { return ctx.cancelled(); },
          [](const std::filesystem::path& dir) { return nav::SimulatorDepth(dir); });
    } catch (const nav::TrainingCancelled&) {
      throw JobCancelled("job " + std::to_string(job.id) + ": training stopped at a checkpoint");
    } catch (const std::invalid_argument& e) {
      // A request that can never run (no data, bad model): retrying will not help.
      throw PermanentJobError(e.what());
    }
    return {.result = {{"model", r.model_id},
                       {"steps", r.steps},
                       {"resumed", r.resumed},
                       {"already_done", r.already_done},
                       {"seconds", r.seconds},
                       {"metrics", r.metrics}}};
  };
  return h;
}

JobHandler RelabelHandler() {
  JobHandler h;
  h.run = [](JobContext& ctx) -> JobOutcome {
    const storage::Job& job = ctx.job();
    const std::string model = Field(job, "model");
    const std::string episode = Field(job, "episode");
    const std::string device = job.payload.value("device", std::string("auto"));
    std::shared_ptr<nav::RelabelResult> r;
    try {
      r = std::make_shared<nav::RelabelResult>(
          nav::Relabel(ctx.store(), ctx.data_dir(), model, episode, device));
    } catch (const std::out_of_range& e) {
      throw PermanentJobError(e.what());
    } catch (const std::invalid_argument& e) {
      throw PermanentJobError(e.what());
    } catch (const storage::NotFoundError& e) {
      throw PermanentJobError(e.what());
    }
    ctx.ThrowIfCancelled();
    storage::Store& store = ctx.store();
    const std::int64_t job_id = job.id;
    JobOutcome out;
    out.result = {{"model", model},
                  {"episode", episode},
                  {"labels", r->labels},
                  {"skipped", r->skipped},
                  {"seconds", r->seconds}};
    // Through CommitStage: a labeling made from labels that were rewritten meanwhile (the
    // episode re-imported, its labels rerun) is refused, and the job runs again.
    out.commit = [&store, r, job_id] {
      r->output.created_unix_s = NowUnixS();
      pipeline::CommitStage(store, {.output = r->output}, job_id);
    };
    return out;
  };
  return h;
}

}  // namespace

bool AddLearningHandlers(HandlerRegistry& r) {
  r["train-mbra"] = TrainHandler("mbra");
  r["train-logonav"] = TrainHandler("logonav");
  r["relabel"] = RelabelHandler();
  return true;
}
#else
bool AddLearningHandlers(HandlerRegistry&) { return false; }
#endif

}  // namespace erz::worker
