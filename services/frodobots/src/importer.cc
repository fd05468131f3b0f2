// FrodoBots-2K import into the store (see frodobots/importer.h).
#include "frodobots/importer.h"

#include <chrono>
#include <cmath>
#include <fstream>
#include <map>
#include <stdexcept>

#include "common/geodesy.h"

namespace erz::frodobots {
namespace {

namespace fs = std::filesystem;
using storage::ControlSample;
using storage::Episode;
using storage::Frame;
using storage::GpsSample;
using storage::ImuSample;

double Sec(int64_t t_ns) { return static_cast<double>(t_ns) * 1e-9; }

nlohmann::json CountsJson(const std::map<std::string, int64_t>& m) {
  nlohmann::json j = nlohmann::json::object();
  for (const auto& [k, v] : m) j[k] = v;
  return j;
}

std::string RobotId(const RideData& ride) {
  return ride.bot_id.empty() ? "frodobots-" + ride.ride_id : ride.bot_id;
}

// Writes one ride as one episode, in one transaction. Returns the episode's duration.
double StoreRide(storage::Store& store, storage::BlobStore& blobs, const RideData& ride,
                 const ImportReport& ride_report, bool replace) {
  // Blobs first (outside the transaction: content-addressed, harmless when left over).
  std::vector<Frame> frames;
  nlohmann::json cameras = nlohmann::json::object();
  for (const CameraStream& cam : ride.cameras) {
    std::vector<std::string> sha(cam.segments.size());
    for (std::size_t s = 0; s < cam.segments.size(); ++s) {
      if (!cam.segments[s].missing && cam.segments[s].frames > 0) {
        sha[s] = blobs.PutFile(cam.segments[s].file);
      }
    }
    int kept = 0;
    for (const FrameRef& f : cam.frames) {
      if (sha[f.segment].empty()) continue;
      Frame fr;
      fr.camera = cam.camera;
      fr.seq = f.frame_id;
      fr.t_unix_s = Sec(f.t_ns);
      fr.blob_sha256 = sha[f.segment];
      fr.media = "hls-segment";
      fr.index_in_blob = f.index_in_segment;
      fr.width = cam.width_px;
      fr.height = cam.height_px;
      frames.push_back(std::move(fr));
      ++kept;
    }
    nlohmann::json segs = nlohmann::json::array();
    for (std::size_t s = 0; s < cam.segments.size(); ++s) {
      segs.push_back({{"file", cam.segments[s].file.filename().string()},
                      {"frames", cam.segments[s].frames},
                      {"duration_s", cam.segments[s].duration_s},
                      {"discontinuity_before", cam.segments[s].discontinuity_before},
                      {"missing", cam.segments[s].missing},
                      {"sha256", sha[s]}});
    }
    cameras[cam.camera] = {
        {"timestamp_rows", cam.timestamp_rows},
        {"video_frames", cam.video_frames},
        {"frames", kept},
        {"width_px", cam.width_px},
        {"height_px", cam.height_px},
        {"container",
         cam.segments.size() == 1 && cam.segments[0].file.extension() == ".mp4" ? "mp4" : "mpegts"},
        {"segments", segs}};
  }

  std::vector<ControlSample> control;
  control.reserve(ride.control.size());
  for (const ControlRow& r : ride.control) {
    ControlSample c;
    c.t_unix_s = Sec(r.t_ns);
    c.linear = r.linear;
    c.angular = r.angular;
    c.rpm = r.rpm;
    control.push_back(c);
  }
  std::vector<GpsSample> gps;
  gps.reserve(ride.gps.size());
  for (const GpsRow& g : ride.gps) {
    GpsSample s;
    s.t_unix_s = Sec(g.t_ns);
    s.lat_deg = g.lat_deg;
    s.lon_deg = g.lon_deg;
    gps.push_back(s);
  }
  std::vector<ImuSample> imu;
  imu.reserve(ride.imu.compass.size() + ride.imu.accelerometer.size() + ride.imu.gyroscope.size());
  for (const auto& [kind, records] :
       {std::pair{"mag", &ride.imu.compass}, std::pair{"accel", &ride.imu.accelerometer},
        std::pair{"gyro", &ride.imu.gyroscope}}) {
    for (const ImuRecord& r : *records) {
      ImuSample s;
      s.t_unix_s = Sec(r.t_ns);
      s.kind = kind;
      s.x = r.x;
      s.y = r.y;
      s.z = r.z;
      imu.push_back(std::move(s));
    }
  }

  Episode ep;
  ep.id = ride.name;
  ep.robot_id = RobotId(ride);
  ep.source = "frodobots";
  ep.status = "complete";
  ep.started_unix_s = Sec(ride.start_ns);
  ep.ended_unix_s = Sec(ride.end_ns);
  ep.duration_s = Sec(ride.end_ns - ride.start_ns);
  ep.n_samples = static_cast<int64_t>(control.size());
  ep.n_frames = static_cast<int64_t>(frames.size());
  ep.distance_m = TrackDistanceM(ride.gps);
  ep.meta = {{"layout", LayoutName(ride.layout)},
             {"distance_source", "gps"},
             {"ride_id", ride.ride_id},
             {"bot_id", ride.bot_id},
             {"ride_dir", fs::absolute(ride.dir).lexically_normal().string()},
             {"cameras", cameras},
             {"import",
              {{"rows_read", ride_report.rows_read},
               {"rows_rejected", CountsJson(ride_report.rows_rejected)},
               {"rows_repaired", CountsJson(ride_report.rows_repaired)},
               {"rejected_by_stream", CountsJson(ride_report.rejected_by_stream)},
               {"warnings", ride_report.warnings}}}};

  store.WithTransaction([&] {
    if (replace) store.DeleteEpisode(ep.id);
    storage::Robot robot;
    robot.id = ep.robot_id;
    if (auto existing = store.GetRobot(robot.id)) {
      robot = *existing;
    } else {
      robot.meta = {{"source", "frodobots"}};
    }
    store.UpsertRobot(robot);
    store.CreateEpisode(ep);
    store.AppendControl(ep.id, control);
    store.AppendGps(ep.id, gps);
    store.AppendImu(ep.id, imu);
    store.AppendFrames(ep.id, frames);
  });
  return ep.duration_s;
}

}  // namespace

double TrackDistanceM(const std::vector<GpsRow>& gps) {
  std::vector<geo::TimedFix> fixes;
  fixes.reserve(gps.size());
  for (const GpsRow& g : gps)
    fixes.push_back({static_cast<double>(g.t_ns) * 1e-9, g.lat_deg, g.lon_deg});
  return geo::GpsPathLengthM(std::move(fixes));
}

std::vector<storage::TruthSample> ReadGroundTruthCsv(const fs::path& csv) {
  std::ifstream in(csv);
  if (!in) throw std::runtime_error("cannot read ground truth " + csv.string());
  std::string line;
  std::getline(in, line);  // header
  std::vector<storage::TruthSample> out;
  while (std::getline(in, line)) {
    const auto cells = internal::SplitCsvLine(line);
    if (cells.size() < 9) continue;
    double v[9];
    bool ok = true;
    for (int k = 0; k < 9 && ok; ++k) {
      try {
        std::size_t used = 0;
        v[k] = std::stod(cells[k], &used);
        ok = used > 0;
      } catch (const std::exception&) {
        ok = false;
      }
    }
    if (!ok || !std::isfinite(v[0])) continue;
    storage::TruthSample s;
    s.t_unix_s = v[0];
    s.x_m = v[1];
    s.y_m = v[2];
    s.theta_rad = v[3];
    s.lat_deg = v[4];
    s.lon_deg = v[5];
    s.v_mps = v[6];
    s.w_rps = v[7];
    s.in_collision = v[8] != 0;
    out.push_back(s);
  }
  if (out.empty()) throw std::runtime_error("no usable row in ground truth " + csv.string());
  return out;
}

nlohmann::json ImportSummary::ToJson() const {
  nlohmann::json errors = nlohmann::json::array();
  for (const auto& e : report.errors) errors.push_back({{"ride", e.ride}, {"message", e.message}});
  return {{"episodes", episodes},
          {"imported", imported},
          {"skipped", skipped},
          {"rows_read", report.rows_read},
          {"rows_rejected", CountsJson(report.rows_rejected)},
          {"rows_repaired", CountsJson(report.rows_repaired)},
          {"rejected_by_stream", CountsJson(report.rejected_by_stream)},
          {"errors", errors},
          {"warnings", report.warnings},
          {"truth_samples", truth_samples},
          {"stage_s", report.stage_s},
          {"ride_s", ride_s},
          {"wall_s", wall_s}};
}

namespace {

// Puts the ride's ground truth into the eval store: the samples (<ride>.csv) and the simulator's
// metadata (<ride>.json) as the episode's info. What an earlier import stored is dropped first,
// so a replaced ride never keeps stale truth. Problems are warnings: the episode is imported.
void StoreGroundTruth(storage::EvalTruthStore& truth, const fs::path& dir,
                      const std::string& episode_id, const std::string& name,
                      ImportSummary& summary) {
  try {
    truth.DeleteTruth(episode_id);
  } catch (const std::exception& e) {
    summary.report.warnings.push_back(name + ": ground truth not stored: " + e.what());
    return;
  }
  const fs::path csv = dir / (episode_id + ".csv");
  std::error_code ec;
  if (fs::exists(csv, ec)) {
    try {
      const auto samples = ReadGroundTruthCsv(csv);
      truth.AppendTruth(episode_id, samples);
      summary.truth_samples += static_cast<int64_t>(samples.size());
    } catch (const std::exception& e) {
      summary.report.warnings.push_back(name + ": ground truth not stored: " + e.what());
    }
  } else {
    summary.report.warnings.push_back(name + ": no ground truth " + csv.string());
  }
  const fs::path json = dir / (episode_id + ".json");
  if (!fs::exists(json, ec)) {
    summary.report.warnings.push_back(name + ": no ground truth info " + json.string());
    return;
  }
  try {
    std::ifstream in(json);
    if (!in) throw std::runtime_error("cannot read " + json.string());
    nlohmann::json info;
    try {
      info = nlohmann::json::parse(in);
    } catch (const nlohmann::json::exception& e) {
      throw std::runtime_error(json.string() + " is not JSON: " + e.what());
    }
    truth.PutEpisodeInfo(episode_id, info);
  } catch (const std::exception& e) {
    summary.report.warnings.push_back(name + ": ground truth info not stored: " + e.what());
  }
}

}  // namespace

ImportSummary ImportRides(storage::Store& store, storage::BlobStore& blobs,
                          storage::EvalTruthStore* truth, const std::vector<fs::path>& ride_dirs,
                          const ImportOptions& options) {
  if (!options.ground_truth_dir.empty() && !truth) {
    throw std::invalid_argument("ImportRides: ground_truth_dir is set but no EvalTruthStore given");
  }
  const auto t0 = std::chrono::steady_clock::now();
  ImportSummary summary;
  ImportProgress progress;
  progress.rides = static_cast<int>(ride_dirs.size());
  auto tell = [&](const std::string& stage) {
    if (!options.progress) return;
    progress.stage = stage;
    progress.rows_read = summary.report.rows_read;
    progress.ride_s_done = summary.ride_s;
    options.progress(progress);
  };
  for (std::size_t i = 0; i < ride_dirs.size(); ++i) {
    const fs::path& dir = ride_dirs[i];
    std::string name = dir.filename().string();
    if (name.empty()) name = dir.parent_path().filename().string();
    progress.ride_index = static_cast<int>(i);
    progress.ride = name;
    try {
      const auto existing = store.GetEpisode(name);
      const bool replace = existing && options.on_existing == ImportOptions::OnExisting::kReplace;
      if (existing && !replace) {
        summary.skipped.push_back(name);
        summary.episodes.push_back(name);
        tell("skipped");
        continue;
      }
      tell("reading");
      ImportReport ride_report;
      const std::optional<RideData> ride = ReadRide(dir, &ride_report, options.read);
      if (!ride) {
        summary.report.Merge(ride_report);
        tell("failed");
        continue;
      }
      tell("storing");
      auto stage_from = std::chrono::steady_clock::now();
      auto stage_done = [&](const char* stage) {
        const auto now = std::chrono::steady_clock::now();
        ride_report.stage_s[stage] += std::chrono::duration<double>(now - stage_from).count();
        stage_from = now;
      };
      const double duration = StoreRide(store, blobs, *ride, ride_report, replace);
      stage_done("store");
      summary.report.Merge(ride_report);
      summary.imported.push_back(ride->name);
      summary.episodes.push_back(ride->name);
      summary.ride_s += duration;
      if (truth && !options.ground_truth_dir.empty()) {
        StoreGroundTruth(*truth, options.ground_truth_dir, ride->name, name, summary);
        summary.report.stage_s["truth"] +=
            std::chrono::duration<double>(std::chrono::steady_clock::now() - stage_from).count();
      }
      tell("done");
    } catch (const std::exception& e) {
      summary.report.errors.push_back({name, std::string("import failed: ") + e.what()});
      tell("failed");
    }
  }
  summary.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return summary;
}

}  // namespace erz::frodobots
