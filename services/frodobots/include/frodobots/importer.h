// Importing FrodoBots-2K ride folders into the store: one ride becomes one episode.
//
//   auto store = erz::storage::OpenStore(data_dir);
//   erz::frodobots::ImportOptions options;
//   options.progress = [](const erz::frodobots::ImportProgress& p) { ... };
//   erz::frodobots::ImportSummary s =
//       erz::frodobots::ImportRides(*store, store->blobs(), nullptr, ride_dirs, options);
//
// Each ride is read with ReadRide (ride_reader.h: faults repaired or rejected and counted) and
// written in ONE store transaction: the robot, the episode (status "complete"), its control,
// GPS, IMU and frame rows. A crash or error leaves either the whole episode or nothing. The
// camera's HLS segments (or the old layout's .mp4) are put into the BlobStore as they are
// (content-addressed, not decoded); each frame row points at its segment blob and its index in
// it (media "hls-segment").
//
// Episode fields:
//   id          the ride folder name (e.g. "ride_16446_20240115123456"): deterministic, so that
//               importing the same ride again finds it (see ImportOptions::on_existing)
//   robot_id    the bot id when the layout names one (old layout's imu_<botid>.csv), else
//               "frodobots-<ride id>" (the new layout does not name the bot)
//   source      "frodobots"; status "complete"
//   started_unix_s / ended_unix_s / duration_s   span of the kept control rows
//   n_samples   control rows kept; n_frames: frames kept, all cameras
//   distance_m  length of the cleaned GPS track, robust to its noise (geo::GpsPathLengthM);
//               meta "distance_source" "gps" until the smoother's track replaces it
//   meta        {"layout", "ride_id", "bot_id", "ride_dir", "cameras": {...}, "import":
//               {rows_read, rows_rejected, rows_repaired, warnings}}
// Stored GPS rows are the cleaned fixes (rejected rows are counted, not stored).
//
// Ground truth (ImportOptions::ground_truth_dir): erz-sim's DIR/<ride folder name>.csv (see
// sim/generate.h) goes into the EvalTruthStore only, under the episode id, and its
// DIR/<ride folder name>.json (world seed, start pose, rover params, cameras) becomes the
// episode's info there (EvalTruthStore::PutEpisodeInfo); nothing of either reaches the Store, so
// the pipeline's inputs never see it. Truth an earlier import stored for the episode is deleted
// first. A ride with no (or an unreadable) truth file or info file gets a warning.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "frodobots/ride_reader.h"
#include "storage/blob_store.h"
#include "storage/eval_truth.h"
#include "storage/store.h"

namespace erz::frodobots {

// Where an import stands, passed to ImportOptions::progress.
struct ImportProgress {
  int ride_index = 0;      // 0-based
  int rides = 0;           // total
  std::string ride;        // folder name
  std::string stage;       // "reading", "storing", "done", "skipped", "failed"
  int64_t rows_read = 0;   // so far, all rides
  double ride_s_done = 0;  // ride seconds imported so far
};

struct ImportOptions {
  enum class OnExisting {
    kSkip,     // an episode with the ride's id is left as it is, and the ride is not read
    kReplace,  // the episode (and its truth) is deleted and the ride imported again
  };
  OnExisting on_existing = OnExisting::kSkip;
  std::filesystem::path ground_truth_dir;  // empty: none (needs a non-null EvalTruthStore)
  RideReadOptions read;
  std::function<void(const ImportProgress&)> progress;  // may be empty; called on this thread
};

struct ImportSummary {
  std::vector<std::string> episodes;  // the rides' episode ids: imported or already present
  std::vector<std::string> imported;  // written by this call
  std::vector<std::string> skipped;   // present already (OnExisting::kSkip)
  ImportReport report;                // counts over the rides read; errors of skipped rides
  int64_t truth_samples = 0;          // written to the EvalTruthStore
  double ride_s = 0;                  // summed duration of the imported episodes
  double wall_s = 0;

  // {"episodes":[ids],"imported":[..],"skipped":[..],"rows_read":n,"rows_rejected":{reason:n},
  //  "rows_repaired":{..},"rejected_by_stream":{..},"errors":[{"ride","message"}],
  //  "warnings":[..],"truth_samples":n,"ride_s":x,"wall_s":x}
  nlohmann::json ToJson() const;
};

// Imports `ride_dirs` in order. A ride that cannot be read (ReadRide returns nullopt) or whose
// store transaction fails is recorded in summary.report.errors and the import goes on with the
// next ride. Throws std::invalid_argument when ground_truth_dir is set but `truth` is null.
// Errors of the store itself that make going on pointless (e.g. the disk is full) are still
// caught per ride; the caller decides from report.errors.
ImportSummary ImportRides(storage::Store& store, storage::BlobStore& blobs,
                          storage::EvalTruthStore* truth,
                          const std::vector<std::filesystem::path>& ride_dirs,
                          const ImportOptions& options = {});

// Reads erz-sim's ground-truth CSV (timestamp unix s, x_m, y_m, theta_rad, lat, lon, v_mps,
// w_rps, in_collision, collisions). Throws std::runtime_error naming the file when it cannot be
// read or has no usable row; malformed rows are skipped.
std::vector<storage::TruthSample> ReadGroundTruthCsv(const std::filesystem::path& csv);

// Length of a GPS track in metres (geo::GpsPathLengthM of its fixes).
double TrackDistanceM(const std::vector<GpsRow>& gps);

}  // namespace erz::frodobots
