// Evaluation-only ground truth from the simulator, kept apart from the fleet's data.
//
// The simulator knows where each rover really was; the evaluation compares labels against that.
// The pipeline must never see it, so it lives in its own file (DIR/eval_truth.db) behind its
// own class: code that only holds a Store cannot read it. Episodes are referred to by id only
// (there is no foreign key across the two files).
//
// Thread safety: as Store (one lock per EvalTruthStore; several processes may open the file).
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "storage/errors.h"

namespace erz::storage {

// The true state of a rover at one time. Pose in the world's local ENU frame (x east, y north,
// theta counter-clockwise from east).
struct TruthSample {
  double t_unix_s = 0;  // finite
  double x_m = 0;
  double y_m = 0;
  double theta_rad = 0;
  double lat_deg = 0;
  double lon_deg = 0;
  double v_mps = 0;  // forward speed
  double w_rps = 0;  // yaw rate, counter-clockwise positive
  bool in_collision = false;
};

class EvalTruthStore {
 public:
  // Opens (creating and migrating when needed) DIR/eval_truth.db under `data_dir`.
  // Throws SchemaTooNewError or StorageError as OpenStore does.
  explicit EvalTruthStore(const std::filesystem::path& data_dir);
  ~EvalTruthStore();
  EvalTruthStore(const EvalTruthStore&) = delete;
  EvalTruthStore& operator=(const EvalTruthStore&) = delete;

  // Appends samples for an episode in one transaction. Throws std::invalid_argument on an
  // empty episode id or a non-finite t_unix_s (naming the row), StorageError on failure.
  void AppendTruth(const std::string& episode_id, std::span<const TruthSample> samples);
  // The episode's samples ordered by time (ties in append order); empty when none.
  std::vector<TruthSample> ReadTruth(const std::string& episode_id);
  // Deletes an episode's samples and its info (below); returns how many samples were deleted.
  std::int64_t DeleteTruth(const std::string& episode_id);
  // Ids of the episodes that have truth, sorted.
  std::vector<std::string> ListTruthEpisodes();

  // Per-episode simulator metadata (erz-sim's ground_truth/<ride>.json: world seed, start pose,
  // rover params, cameras, ...), one JSON object per episode, independent of the samples.
  // Put replaces what the episode had. Throws std::invalid_argument on an empty episode id or an
  // info that is not a JSON object or cannot be serialized, StorageError on failure.
  void PutEpisodeInfo(const std::string& episode_id, const nlohmann::json& info);
  // The episode's info; nullopt when it has none (e.g. a real ride). Throws StorageError when
  // the stored text is not JSON.
  std::optional<nlohmann::json> GetEpisodeInfo(const std::string& episode_id);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace erz::storage
