// The pipeline's stages as jobs: filter -> smooth -> labels, per episode.
//
// Each stage is a job of kind = stage name with payload {"episode": ID}, deduplicated by
// "<stage>:<episode>:v<version>", so scheduling twice does nothing, and a new parameter version
// makes a new job whose output is stored beside the old one. A stage reads its input (raw
// streams, or the previous stage's output at the current version), computes, and returns its
// output and the next stage's job; the worker commits both with the job (Store::CompleteJob), so
// a rerun is idempotent: it replaces its own (episode, stage, version) row.
//
//   filter   raw control/GPS/IMU  -> tables of FilteredEpisode        (FilterParams::kVersion)
//   smooth   filter output        -> track tables, pose + covariance   (SmootherParams::kVersion)
//            ("track": ours; "track_paper": the paper's plain EKF, SmootherParams::Paper())
//   labels   filter + smooth + frames -> label table: raw, ekf, ekf_paper (LabelParams::kVersion)
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/filter.h"
#include "pipeline/labels.h"
#include "pipeline/smoother.h"
#include "storage/store.h"

namespace erz::pipeline {

inline const std::vector<std::string>& StageNames() {
  static const std::vector<std::string> names = {"filter", "smooth", "labels"};
  return names;
}
// The current parameter version of a stage; throws std::invalid_argument for an unknown stage.
int StageVersion(const std::string& stage);
std::string StageDedupeKey(const std::string& stage, const std::string& episode_id);
// The job that runs `stage` for the episode.
storage::JobSpec StageJob(const std::string& stage, const std::string& episode_id,
                          int priority = 0);

// Enqueues the first stage for a complete episode and marks it queued in pipeline work
// (ingest, fleetctl import, worker --schedule). Returns the job id; nothing new when the job
// exists already, unless `data_changed` (the episode was stored anew under the same id:
// re-imported, or deleted and received again): then a finished first job is retried, and as
// each stage finishes, CommitStage reruns the next.
storage::EnqueueResult ScheduleEpisode(storage::Store& store, const std::string& episode_id,
                                       int priority = 0, bool data_changed = false);

struct StageResult {
  storage::StageOutput output;
  std::optional<storage::JobSpec> next;  // the following stage, if any
  nlohmann::json result;                 // a short summary for the job's result
};

// Runs `stage` for the episode, reading what it needs from `store`, writing nothing. Throws
// std::invalid_argument for an unknown stage, storage::NotFoundError when the episode or the
// input stage's output is missing.
StageResult RunStage(storage::Store& store, const std::string& stage,
                     const std::string& episode_id);

// Writes what RunStage returned, for the worker to call inside Store::CompleteJob's commit
// function (so it lands with the job's "done"): the output (with job_id), the stage's pipeline
// work "completed", and the next stage's job. When that job exists already and is finished
// (a rerun of this stage), it is retried, since its input has just been rewritten. Throws
// std::runtime_error (a retryable failure) when an input output the stage read (recorded in
// output.params["input"]) was replaced meanwhile: the result is stale.
void CommitStage(storage::Store& store, const StageResult& result, std::int64_t job_id);

// Reading stage outputs back at the current versions; nullopt when not there.
std::optional<FilteredEpisode> LoadFiltered(storage::Store& store, const std::string& episode_id);
std::optional<std::vector<TrackPoint>> LoadTrack(storage::Store& store,
                                                 const std::string& episode_id);
// The paper variant's track (table "track_paper" of the smooth output).
std::optional<std::vector<TrackPoint>> LoadPaperTrack(storage::Store& store,
                                                      const std::string& episode_id);
std::optional<std::vector<Label>> LoadLabels(storage::Store& store, const std::string& episode_id);
std::optional<Tables> LoadTables(storage::Store& store, const std::string& episode_id,
                                 const std::string& stage);

}  // namespace erz::pipeline
