// The pipeline stages as jobs (stages.h): versions, dedupe keys, scheduling, and RunStage.
#include "pipeline/stages.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "common/clock.h"

namespace erz::pipeline {
namespace {

const std::string& NextStage(const std::string& stage) {
  static const std::string none;
  const auto& names = StageNames();
  for (std::size_t i = 0; i + 1 < names.size(); ++i) {
    if (names[i] == stage) return names[i + 1];
  }
  return none;
}

// The input stage's output at its current version, decoded; NotFoundError when missing. Notes
// which output it was in `inputs` (checked again by CommitStage).
Tables RequireInput(storage::Store& store, const std::string& episode_id,
                    const std::string& stage, const std::string& for_stage,
                    nlohmann::json* inputs) {
  const int version = StageVersion(stage);
  std::optional<storage::StageOutput> out = store.GetStageOutput(episode_id, stage, version);
  if (!out) {
    throw storage::NotFoundError(for_stage + "(" + episode_id + "): no '" + stage +
                                 "' output at version " + std::to_string(version) +
                                 " (run that stage first)");
  }
  (*inputs)[stage] = {{"version", version},
                      {"job_id", out->job_id},
                      {"created_unix_s", out->created_unix_s}};
  try {
    return DecodeTables(out->data);
  } catch (const std::invalid_argument& e) {
    throw storage::StorageError("stored '" + stage + "' output of " + episode_id +
                                " is malformed: " + e.what());
  }
}

// The smoothed position's path length over every segment's track (m).
double TrackLengthM(const std::vector<Track>& tracks) {
  double total = 0;
  for (const Track& t : tracks) {
    for (std::size_t i = 1; i < t.samples.size(); ++i) {
      total += std::hypot(t.samples[i].x[kX] - t.samples[i - 1].x[kX],
                          t.samples[i].x[kY] - t.samples[i - 1].x[kY]);
    }
  }
  return total;
}

std::vector<Track> SmoothAll(const FilteredEpisode& filtered, const SmootherParams& params,
                             nlohmann::json* summary) {
  std::vector<Track> tracks;
  SmootherStats total;
  std::int64_t samples = 0;
  int empty = 0;
  for (const FilteredSegment& segment : filtered.segments) {
    tracks.push_back(SmoothSegment(segment, params));
    const SmootherStats& s = tracks.back().stats;
    total.gps_used += s.gps_used;
    total.gps_gated += s.gps_gated;
    total.compass_used += s.compass_used;
    total.compass_gated += s.compass_gated;
    total.wheel_used += s.wheel_used;
    samples += static_cast<std::int64_t>(tracks.back().samples.size());
    if (tracks.back().samples.empty()) ++empty;
  }
  *summary = total.ToJson();
  (*summary)["samples"] = samples;
  (*summary)["segments"] = filtered.segments.size();
  (*summary)["segments_without_track"] = empty;
  return tracks;
}

}  // namespace

int StageVersion(const std::string& stage) {
  if (stage == "filter") return FilterParams::kVersion;
  if (stage == "smooth") return SmootherParams::kVersion;
  if (stage == "labels") return LabelParams::kVersion;
  throw std::invalid_argument("unknown pipeline stage '" + stage +
                              "'; expected filter, smooth or labels");
}

std::string StageDedupeKey(const std::string& stage, const std::string& episode_id) {
  return stage + ":" + episode_id + ":v" + std::to_string(StageVersion(stage));
}

storage::JobSpec StageJob(const std::string& stage, const std::string& episode_id, int priority) {
  if (episode_id.empty()) throw std::invalid_argument("StageJob: episode id must not be empty");
  return {.kind = stage,
          .payload = {{"episode", episode_id}, {"version", StageVersion(stage)}},
          .priority = priority,
          .dedupe_key = StageDedupeKey(stage, episode_id)};
}

storage::EnqueueResult ScheduleEpisode(storage::Store& store, const std::string& episode_id,
                                       int priority, bool data_changed) {
  const std::string& first = StageNames().front();
  storage::EnqueueResult r;
  store.WithTransaction([&] {
    r = store.EnqueueJob(StageJob(first, episode_id, priority));
    bool queued = r.created;
    if (!r.created && data_changed) {
      // The same episode id with new data (re-imported, or deleted and received again): its
      // finished pipeline runs again. A queued or running filter job reads the new data anyway.
      const std::optional<storage::Job> job = store.GetJob(r.id);
      if (job && job->state != "queued" && job->state != "running") {
        store.RetryJob(r.id);
        queued = true;
      }
    }
    if (queued) {
      store.RecordPipelineWork({.episode_id = episode_id,
                                .stage = first,
                                .state = "queued",
                                .created_unix_s = NowUnixS()});
    }
  });
  return r;
}

StageResult RunStage(storage::Store& store, const std::string& stage,
                     const std::string& episode_id) {
  const int version = StageVersion(stage);  // throws for an unknown stage
  if (!store.GetEpisode(episode_id)) {
    throw storage::NotFoundError(stage + "(" + episode_id + "): no such episode");
  }
  StageResult r;
  r.output.episode_id = episode_id;
  r.output.stage = stage;
  r.output.version = version;
  if (stage == "filter") {
    const FilterParams params;
    RawEpisode raw{.control = store.ReadControl(episode_id),
                   .gps = store.ReadGps(episode_id),
                   .imu = store.ReadImu(episode_id)};
    const FilteredEpisode filtered = FilterEpisode(raw, params);
    r.output.params = params.ToJson();
    r.output.summary = filtered.report.ToJson();
    r.output.summary["segments"] = filtered.segments.size();
    r.output.data = EncodeTables(EncodeFiltered(filtered));
  } else if (stage == "smooth") {
    // Ours, and the paper's plain EKF beside it (smoother.h).
    const SmootherParams params;
    const SmootherParams paper = SmootherParams::Paper();
    nlohmann::json inputs = nlohmann::json::object();
    const FilteredEpisode filtered =
        DecodeFiltered(RequireInput(store, episode_id, "filter", stage, &inputs));
    nlohmann::json summary, paper_summary;
    const std::vector<Track> tracks = SmoothAll(filtered, params, &summary);
    const std::vector<Track> paper_tracks = SmoothAll(filtered, paper, &paper_summary);
    r.output.params = params.ToJson();
    r.output.params["paper"] = paper.ToJson();
    r.output.params["input"] = inputs;
    r.output.summary = summary;
    r.output.summary["paper"] = paper_summary;
    r.output.summary["distance_m"] = TrackLengthM(tracks);
    Tables tables = EncodeTrack(tracks, filtered.origin);
    EncodePaperTrack(paper_tracks, filtered.origin, tables);
    r.output.data = EncodeTables(tables);
  } else {  // labels
    const LabelParams params;
    nlohmann::json inputs = nlohmann::json::object();
    const FilteredEpisode filtered =
        DecodeFiltered(RequireInput(store, episode_id, "filter", stage, &inputs));
    const Tables smoothed = RequireInput(store, episode_id, "smooth", stage, &inputs);
    const std::vector<TrackPoint> track = DecodeTrackPoints(smoothed);
    const std::vector<TrackPoint> paper_track = DecodeTrackPoints(smoothed, kPaperTrackTable);
    const std::vector<Label> labels =
        MakeLabels(filtered, track, store.ReadFrames(episode_id), params, &paper_track);
    r.output.params = params.ToJson();
    r.output.params["input"] = inputs;
    r.output.summary = {{"labels", labels.size()}};
    r.output.data = EncodeTables(EncodeLabels(labels));
  }
  r.result = r.output.summary;
  r.result["stage"] = stage;
  r.result["version"] = version;
  if (const std::string& next = NextStage(stage); !next.empty()) {
    r.next = StageJob(next, episode_id);
  }
  return r;
}

void CommitStage(storage::Store& store, const StageResult& result, std::int64_t job_id) {
  // The inputs must still be the ones the stage read: an upstream rerun may have replaced them
  // meanwhile, and then this result is stale (the job fails and runs again on the new input).
  if (const auto it = result.output.params.find("input"); it != result.output.params.end()) {
    const std::vector<storage::StageOutput> now = store.ListStageOutputs(result.output.episode_id);
    for (const auto& entry : it->items()) {
      // Named, not a structured binding: the lambda below captures them (Clang 14, which
      // builds the sanitizer pass, cannot capture structured bindings).
      const std::string& stage = entry.key();
      const nlohmann::json& used = entry.value();
      const auto same = [&](const storage::StageOutput& o) {
        return o.stage == stage && o.version == used.value("version", 0) &&
               o.job_id == used.value("job_id", std::int64_t{-1}) &&
               o.created_unix_s == used.value("created_unix_s", -1.0);
      };
      if (std::none_of(now.begin(), now.end(), same)) {
        throw std::runtime_error(result.output.stage + "(" + result.output.episode_id +
                                 "): its input '" + stage +
                                 "' was rewritten while it ran; the stage runs again");
      }
    }
  }
  storage::StageOutput output = result.output;
  output.job_id = job_id;
  store.WithTransaction([&] {
    store.PutStageOutput(output);
    // The smoothed track's length replaces the raw GPS estimate as the episode's distance.
    const auto distance = output.summary.find("distance_m");
    if (output.stage == "smooth" && distance != output.summary.end() && distance->is_number()) {
      if (std::optional<storage::Episode> e = store.GetEpisode(output.episode_id)) {
        nlohmann::json meta = e->meta;
        meta["distance_source"] = "smoothed";
        store.UpdateEpisode(e->id, {.distance_m = distance->get<double>(), .meta = meta});
      }
    }
  });
  const double now = NowUnixS();
  store.RecordPipelineWork({.episode_id = output.episode_id,
                            .stage = output.stage,
                            .state = "completed",
                            .created_unix_s = now});
  if (!result.next) return;
  const storage::EnqueueResult next = store.EnqueueJob(*result.next);
  if (!next.created) {
    const std::optional<storage::Job> job = store.GetJob(next.id);
    if (job && job->state != "queued" && job->state != "running") store.RetryJob(next.id);
  }
  store.RecordPipelineWork({.episode_id = output.episode_id,
                            .stage = result.next->kind,
                            .state = "queued",
                            .created_unix_s = now});
}

std::optional<Tables> LoadTables(storage::Store& store, const std::string& episode_id,
                                 const std::string& stage) {
  std::optional<storage::StageOutput> out =
      store.GetStageOutput(episode_id, stage, StageVersion(stage));
  if (!out) return std::nullopt;
  try {
    return DecodeTables(out->data);
  } catch (const std::invalid_argument& e) {
    throw storage::StorageError("stored '" + stage + "' output of " + episode_id +
                                " is malformed: " + e.what());
  }
}

std::optional<FilteredEpisode> LoadFiltered(storage::Store& store,
                                            const std::string& episode_id) {
  std::optional<Tables> t = LoadTables(store, episode_id, "filter");
  if (!t) return std::nullopt;
  return DecodeFiltered(*t);
}

std::optional<std::vector<TrackPoint>> LoadTrack(storage::Store& store,
                                                 const std::string& episode_id) {
  std::optional<Tables> t = LoadTables(store, episode_id, "smooth");
  if (!t) return std::nullopt;
  return DecodeTrackPoints(*t);
}

std::optional<std::vector<TrackPoint>> LoadPaperTrack(storage::Store& store,
                                                      const std::string& episode_id) {
  std::optional<Tables> t = LoadTables(store, episode_id, "smooth");
  if (!t) return std::nullopt;
  return DecodeTrackPoints(*t, kPaperTrackTable);
}

std::optional<std::vector<Label>> LoadLabels(storage::Store& store,
                                             const std::string& episode_id) {
  std::optional<Tables> t = LoadTables(store, episode_id, "labels");
  if (!t) return std::nullopt;
  return DecodeLabels(*t);
}

}  // namespace erz::pipeline
