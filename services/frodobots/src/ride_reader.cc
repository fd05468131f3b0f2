// FrodoBots-2K ride folder reader (see frodobots/ride_reader.h): the ride logic (which files,
// which columns, time bases, stream cleaning, cameras). Its CSV helpers are in csv.cc, the HLS
// playlist and MPEG-TS indexing in hls_index.cc.
#include "frodobots/ride_reader.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <opencv2/videoio.hpp>
#include <set>
#include <stdexcept>
#include <system_error>

#include "common/geodesy.h"
#include "csv.h"

namespace erz::frodobots {
namespace {

namespace fs = std::filesystem;
using internal::Columns;
using internal::ParseDouble;
using internal::ReadLines;

// Epoch times of plausible rides: 2000-01-01 .. 2100-01-01 UTC.
constexpr int64_t kMinEpochNs = 946684800LL * 1'000'000'000LL;
constexpr int64_t kMaxEpochNs = 4102444800LL * 1'000'000'000LL;

// The time unit of one file: the unit of the median raw value, so that a file written in one
// unit with a few rows in another is read right and the odd rows are counted.
class TimeBase {
 public:
  explicit TimeBase(std::vector<double> raw) {
    raw.erase(std::remove_if(raw.begin(), raw.end(),
                             [](double v) { return !(v > 0) || !std::isfinite(v); }),
              raw.end());
    if (raw.empty()) return;
    std::nth_element(raw.begin(), raw.begin() + raw.size() / 2, raw.end());
    const double median = raw[raw.size() / 2];
    epoch_ = median >= 1e8;
    internal::TimestampToNs(median, &scale_);
  }
  // The value in ns, or nullopt (with the reason) when unusable.
  std::optional<int64_t> ToNs(double raw, ImportReport* report, const char** reason) const {
    if (!std::isfinite(raw)) {
      *reason = "nan_row";
      return std::nullopt;
    }
    if (!epoch_) {
      if (!(raw >= 0)) {
        *reason = "bad_timestamp";
        return std::nullopt;
      }
      return static_cast<int64_t>(std::llround(raw * 1e9));
    }
    double scale = 0;
    const auto ns = internal::TimestampToNs(raw, &scale);
    if (!ns || *ns < kMinEpochNs || *ns > kMaxEpochNs) {
      *reason = "bad_timestamp";
      return std::nullopt;
    }
    if (scale != scale_) report->Repair("mixed_time_unit");
    return ns;
  }

 private:
  bool epoch_ = true;
  double scale_ = 1;
};

// Keeps a stream strictly increasing in time: the first row of a time is kept, later ones are
// duplicates; a row earlier than the last kept one is a backward step.
class TimeOrder {
 public:
  // nullptr when the row is in order (and becomes the last kept), else the rejection reason.
  const char* Check(int64_t t_ns) const {
    if (!have_) return nullptr;
    if (t_ns == last_) return "duplicate_timestamp";
    if (t_ns < last_) return "backward_timestamp";
    return nullptr;
  }
  void Keep(int64_t t_ns) {
    last_ = t_ns;
    have_ = true;
  }

 private:
  bool have_ = false;
  int64_t last_ = 0;
};

std::vector<double> RawTimes(const std::vector<std::string>& lines, int column) {
  std::vector<double> raw;
  raw.reserve(lines.size());
  for (const auto& line : lines) {
    const auto cells = internal::SplitCsvLine(line);
    double v;
    if (column < static_cast<int>(cells.size()) && ParseDouble(cells[column], &v)) raw.push_back(v);
  }
  return raw;
}

// ---- control ----

bool ReadControl(const fs::path& file, RideData* ride, ImportReport* report, std::string* error) {
  std::string header;
  std::vector<std::string> lines;
  if (!ReadLines(file, &header, &lines)) {
    *error = "cannot read " + file.string();
    return false;
  }
  const Columns cols(header);
  const int c_lin = cols.Find({"linear", "speed"});
  const int c_ang = cols.Find({"angular"});
  const int c_t = cols.Find({"timestamp", "time", "t"});
  const int c_rpm[4] = {cols.Find({"rpm_1"}), cols.Find({"rpm_2"}), cols.Find({"rpm_3"}),
                        cols.Find({"rpm_4"})};
  if (c_lin < 0 || c_ang < 0 || c_t < 0) {
    *error = file.string() + ": header '" + header.substr(0, 120) +
             "' lacks linear (or speed), angular and timestamp columns";
    return false;
  }
  const TimeBase base(RawTimes(lines, c_t));
  TimeOrder order;
  ride->control.reserve(lines.size());
  for (const auto& line : lines) {
    ++report->rows_read;
    const auto cells = internal::SplitCsvLine(line);
    ControlRow row;
    double t_raw;
    const auto cell = [&](int c, double* v) {
      return c < static_cast<int>(cells.size()) && ParseDouble(cells[c], v);
    };
    bool ok = cell(c_lin, &row.linear) && cell(c_ang, &row.angular) && cell(c_t, &t_raw);
    for (int k = 0; k < 4 && ok; ++k) {
      if (c_rpm[k] >= 0) ok = cell(c_rpm[k], &row.rpm[k]);
    }
    if (!ok || static_cast<int>(cells.size()) > cols.count()) {
      report->Reject("control", "malformed_row");
      continue;
    }
    bool finite = std::isfinite(row.linear) && std::isfinite(row.angular) && std::isfinite(t_raw);
    for (double r : row.rpm) finite = finite && std::isfinite(r);
    if (!finite) {
      report->Reject("control", "nan_row");
      continue;
    }
    const char* reason = nullptr;
    const auto t = base.ToNs(t_raw, report, &reason);
    if (!t) {
      report->Reject("control", reason);
      continue;
    }
    if (const char* r = order.Check(*t)) {
      report->Reject("control", r);
      continue;
    }
    order.Keep(*t);
    row.t_ns = *t;
    ride->control.push_back(row);
  }
  if (ride->control.empty()) {
    *error = file.string() + ": no usable control row (of " + std::to_string(lines.size()) + ")";
    return false;
  }
  return true;
}

// ---- GPS ----

void ReadGps(const fs::path& file, const RideReadOptions& options, RideData* ride,
             ImportReport* report) {
  std::string header;
  std::vector<std::string> lines;
  if (!ReadLines(file, &header, &lines)) {
    report->warnings.push_back(ride->name + ": cannot read " + file.string() + " (no GPS)");
    return;
  }
  const Columns cols(header);
  const int c_lat = cols.Find({"latitude", "lat"});
  const int c_lon = cols.Find({"longitude", "lon", "lng", "long"});
  const int c_t = cols.Find({"timestamp", "time", "t"});
  if (c_lat < 0 || c_lon < 0 || c_t < 0) {
    report->warnings.push_back(ride->name + ": " + file.string() +
                               " lacks latitude, longitude and timestamp columns (no GPS)");
    report->rows_read += static_cast<int64_t>(lines.size());
    report->Reject("gps", "malformed_row", static_cast<int64_t>(lines.size()));
    return;
  }
  const TimeBase base(RawTimes(lines, c_t));
  TimeOrder order;
  std::vector<GpsRow> jumped;  // consecutive rejected jump fixes, consistent with each other
  auto speed = [](const GpsRow& a, const GpsRow& b) {
    const double dt = static_cast<double>(b.t_ns - a.t_ns) * 1e-9;
    const double d = geo::GeodesicDistanceM({a.lat_deg, a.lon_deg, 0}, {b.lat_deg, b.lon_deg, 0});
    return dt > 0 ? d / dt : INFINITY;
  };
  for (const auto& line : lines) {
    ++report->rows_read;
    const auto cells = internal::SplitCsvLine(line);
    GpsRow row;
    double t_raw;
    const auto cell = [&](int c, double* v) {
      return c < static_cast<int>(cells.size()) && ParseDouble(cells[c], v);
    };
    if (!cell(c_lat, &row.lat_deg) || !cell(c_lon, &row.lon_deg) || !cell(c_t, &t_raw) ||
        static_cast<int>(cells.size()) > cols.count()) {
      report->Reject("gps", "malformed_row");
      continue;
    }
    if (!std::isfinite(row.lat_deg) || !std::isfinite(row.lon_deg) || !std::isfinite(t_raw)) {
      report->Reject("gps", "nan_row");
      continue;
    }
    if (!geo::IsValidLatLon(row.lat_deg, row.lon_deg)) {
      report->Reject("gps", "gps_sentinel");
      continue;
    }
    const char* reason = nullptr;
    const auto t = base.ToNs(t_raw, report, &reason);
    if (!t) {
      report->Reject("gps", reason);
      continue;
    }
    row.t_ns = *t;
    if (const char* r = order.Check(*t)) {
      report->Reject("gps", r);
      continue;
    }
    if (!ride->gps.empty() && speed(ride->gps.back(), row) > options.gps_jump_speed_mps) {
      if (!jumped.empty() && speed(jumped.back(), row) > options.gps_jump_speed_mps) jumped.clear();
      jumped.push_back(row);
      order.Keep(*t);
      if (static_cast<int>(jumped.size()) < options.gps_reanchor_fixes) {
        report->Reject("gps", "gps_jump");
        continue;
      }
      // The "jump" has lasted: the track really is here (the earlier anchor was the outlier).
      jumped.clear();
      report->Repair("gps_reanchored");
    } else {
      jumped.clear();
    }
    order.Keep(*t);
    ride->gps.push_back(row);
  }
}

// ---- IMU ----

void ReadImu(const fs::path& file, RideData* ride, ImportReport* report) {
  std::string header;
  std::vector<std::string> lines;
  if (!ReadLines(file, &header, &lines)) {
    report->warnings.push_back(ride->name + ": cannot read " + file.string() + " (no IMU)");
    return;
  }
  const Columns cols(header);
  const int c_cells[3] = {cols.Find({"compass", "magnetometer", "mag"}),
                          cols.Find({"accelerometer", "accel", "acc"}),
                          cols.Find({"gyroscope", "gyro"})};
  const int c_t = cols.Find({"timestamp", "time", "t"});
  if (c_t < 0 || (c_cells[0] < 0 && c_cells[1] < 0 && c_cells[2] < 0)) {
    report->warnings.push_back(
        ride->name + ": " + file.string() +
        " lacks compass/accelerometer/gyroscope and timestamp columns (no IMU)");
    report->rows_read += static_cast<int64_t>(lines.size());
    report->Reject("imu", "malformed_row", static_cast<int64_t>(lines.size()));
    return;
  }
  std::vector<ImuRecord>* out[3] = {&ride->imu.compass, &ride->imu.accelerometer,
                                    &ride->imu.gyroscope};
  const TimeBase outer(RawTimes(lines, c_t));
  // Inner times: one base per sensor, from a sample of the records.
  std::vector<std::vector<std::array<double, 4>>> parsed[3];
  for (auto& p : parsed) p.resize(lines.size());
  std::vector<bool> row_ok(lines.size(), false);
  std::vector<double> inner_raw[3];
  for (std::size_t i = 0; i < lines.size(); ++i) {
    ++report->rows_read;
    const auto cells = internal::SplitCsvLine(lines[i]);
    double t_raw;
    if (c_t >= static_cast<int>(cells.size()) || !ParseDouble(cells[c_t], &t_raw) ||
        static_cast<int>(cells.size()) > cols.count()) {
      report->Reject("imu", "malformed_row");
      continue;
    }
    bool ok = true;
    for (int k = 0; k < 3 && ok; ++k) {
      if (c_cells[k] < 0) continue;
      ok = c_cells[k] < static_cast<int>(cells.size()) &&
           internal::ParseImuCell(cells[c_cells[k]], &parsed[k][i]);
    }
    if (!ok) {
      report->Reject("imu", "malformed_row");
      continue;
    }
    const char* reason = nullptr;
    if (!outer.ToNs(t_raw, report, &reason)) {
      report->Reject("imu", reason);
      continue;
    }
    row_ok[i] = true;
    for (int k = 0; k < 3; ++k) {
      for (const auto& r : parsed[k][i]) inner_raw[k].push_back(r[3]);
    }
  }
  ImportReport scratch;  // inner unit repairs are per record, not per row: counted below
  for (int k = 0; k < 3; ++k) {
    const TimeBase base(std::move(inner_raw[k]));
    TimeOrder order;
    for (std::size_t i = 0; i < lines.size(); ++i) {
      if (!row_ok[i]) continue;
      for (const auto& r : parsed[k][i]) {
        const char* reason = nullptr;
        if (!std::isfinite(r[0]) || !std::isfinite(r[1]) || !std::isfinite(r[2])) {
          report->Repair("imu_record_nan_dropped");
          continue;
        }
        const auto t = base.ToNs(r[3], &scratch, &reason);
        if (!t) {
          report->Repair("imu_record_bad_time_dropped");
          continue;
        }
        if (order.Check(*t)) continue;  // repeated record (by design) or out of order
        order.Keep(*t);
        out[k]->push_back({*t, r[0], r[1], r[2]});
      }
    }
  }
}

// ---- cameras ----

std::vector<fs::path> ListDir(const fs::path& dir) {
  std::vector<fs::path> files;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    std::error_code ec2;
    if (it->is_regular_file(ec2)) files.push_back(it->path());
  }
  std::sort(files.begin(), files.end());
  return files;
}

// Reads a timestamp file into frames mapped onto `cam->segments` (already filled).
void ReadFrameTimes(const fs::path& file, CameraStream* cam, const std::string& ride_name,
                    ImportReport* report) {
  const std::string stream = cam->camera + "_frames";
  std::string header;
  std::vector<std::string> lines;
  if (!ReadLines(file, &header, &lines)) {
    report->warnings.push_back(ride_name + ": cannot read " + file.string() + " (no " +
                               cam->camera + " frames)");
    return;
  }
  const Columns cols(header);
  const int c_id = cols.Find({"frame_id", "frame", "id"});
  const int c_t = cols.Find({"timestamp", "time", "t"});
  if (c_t < 0) {
    report->warnings.push_back(ride_name + ": " + file.string() + " lacks a timestamp column");
    report->rows_read += static_cast<int64_t>(lines.size());
    report->Reject(stream, "malformed_row", static_cast<int64_t>(lines.size()));
    return;
  }
  cam->timestamp_rows = static_cast<int>(lines.size());

  // Video frame index -> (segment, index in it). A missing segment keeps its estimated place
  // (EXTINF x the stream's frame rate) so that later frames stay aligned.
  const TimeBase base(RawTimes(lines, c_t));
  double fps = 0;
  {
    ImportReport scratch;
    std::vector<int64_t> ns;
    for (double v : RawTimes(lines, c_t)) {
      const char* reason = nullptr;
      if (const auto t = base.ToNs(v, &scratch, &reason)) ns.push_back(*t);
    }
    if (ns.size() > 1) {
      const auto [lo, hi] = std::minmax_element(ns.begin(), ns.end());
      if (*hi > *lo)
        fps = static_cast<double>(ns.size() - 1) / (static_cast<double>(*hi - *lo) * 1e-9);
    }
  }
  std::vector<std::pair<int, int>> where;  // (segment, index) or (-1, -1) for no picture
  for (std::size_t s = 0; s < cam->segments.size(); ++s) {
    VideoSegment& seg = cam->segments[s];
    if (seg.missing) {
      const int est = static_cast<int>(std::lround(seg.duration_s * fps));
      where.insert(where.end(), std::max(0, est), {-1, -1});
      continue;
    }
    for (int i = 0; i < seg.frames; ++i) where.emplace_back(static_cast<int>(s), i);
  }

  TimeOrder order;
  std::set<int> ids_with_video;
  int ordinal = -1;
  for (const auto& line : lines) {
    ++ordinal;
    ++report->rows_read;
    const auto cells = internal::SplitCsvLine(line);
    double t_raw, id_raw = ordinal;
    if (c_t >= static_cast<int>(cells.size()) || !ParseDouble(cells[c_t], &t_raw) ||
        static_cast<int>(cells.size()) > cols.count() ||
        (c_id >= 0 &&
         (c_id >= static_cast<int>(cells.size()) || !ParseDouble(cells[c_id], &id_raw) ||
          !(id_raw >= 0 && id_raw < 1e9) || id_raw != std::floor(id_raw)))) {
      report->Reject(stream, "malformed_row");
      continue;
    }
    if (!std::isfinite(t_raw)) {
      report->Reject(stream, "nan_row");
      continue;
    }
    const char* reason = nullptr;
    const auto t = base.ToNs(t_raw, report, &reason);
    if (!t) {
      report->Reject(stream, reason);
      continue;
    }
    const int id = static_cast<int>(id_raw);
    if (id >= static_cast<int>(where.size()) || where[id].first < 0) {
      report->Reject(stream, "frame_without_video");
      continue;
    }
    if (const char* r = order.Check(*t)) {
      report->Reject(stream, r);
      continue;
    }
    if (!ids_with_video.insert(id).second) {
      report->Reject(stream, "duplicate_frame_id");
      continue;
    }
    order.Keep(*t);
    cam->frames.push_back({*t, id, where[id].first, where[id].second});
  }
  int untimed = 0;
  for (std::size_t i = 0; i < where.size(); ++i) {
    if (where[i].first >= 0 && !ids_with_video.count(static_cast<int>(i))) ++untimed;
  }
  if (untimed > 0) report->Repair("video_without_timestamp", untimed);
}

std::optional<CameraStream> ReadHlsCamera(const fs::path& ride_dir, const std::string& camera,
                                          const std::string& uid, const fs::path& timestamps,
                                          const std::string& ride_name, ImportReport* report) {
  CameraStream cam;
  cam.camera = camera;
  std::vector<fs::path> playlists;
  for (const auto& f : ListDir(ride_dir / "recordings")) {
    const std::string n = f.filename().string();
    if (f.extension() == ".m3u8" && n.find("uid_s_" + uid) != std::string::npos &&
        n.find("video") != std::string::npos) {
      playlists.push_back(f);
    }
  }
  std::error_code ec;
  const bool have_times = fs::exists(timestamps, ec);
  if (playlists.empty() && !have_times) return std::nullopt;
  for (const auto& p : playlists) {
    auto segs = internal::ReadPlaylist(p);
    if (!segs) {
      report->warnings.push_back(ride_name + ": cannot read playlist " + p.string());
      continue;
    }
    if (!cam.segments.empty() && !segs->empty()) segs->front().discontinuity_before = true;
    cam.segments.insert(cam.segments.end(), segs->begin(), segs->end());
  }
  for (const auto& s : cam.segments) {
    if (s.missing) report->Repair("missing_segment");
    cam.video_frames += s.frames;
  }
  for (const auto& s : cam.segments) {
    if (s.missing || s.frames == 0) continue;
    try {
      cv::VideoCapture cap(s.file.string(), cv::CAP_FFMPEG);
      if (cap.isOpened()) {
        cam.width_px = static_cast<int>(cap.get(cv::CAP_PROP_FRAME_WIDTH));
        cam.height_px = static_cast<int>(cap.get(cv::CAP_PROP_FRAME_HEIGHT));
      }
    } catch (const std::exception&) {
    }
    break;
  }
  if (playlists.empty()) {
    report->warnings.push_back(ride_name + ": no " + camera + " recording (recordings/*uid_s_" +
                               uid + "*video*.m3u8): its frames are dropped");
  }
  if (have_times) {
    ReadFrameTimes(timestamps, &cam, ride_name, report);
  } else {
    report->warnings.push_back(ride_name + ": no " + timestamps.filename().string() + ": " +
                               camera + " video not indexed");
  }
  return cam;
}

std::optional<CameraStream> ReadMp4Camera(const fs::path& mp4, const fs::path& ride_dir,
                                          const RideData& ride, ImportReport* report) {
  CameraStream cam;
  cam.camera = "front";
  VideoSegment seg;
  seg.file = mp4;
  double fps = 0;
  try {
    cv::VideoCapture cap(mp4.string(), cv::CAP_FFMPEG);
    if (cap.isOpened()) {
      seg.frames = std::max(0, static_cast<int>(cap.get(cv::CAP_PROP_FRAME_COUNT)));
      fps = cap.get(cv::CAP_PROP_FPS);
      cam.width_px = static_cast<int>(cap.get(cv::CAP_PROP_FRAME_WIDTH));
      cam.height_px = static_cast<int>(cap.get(cv::CAP_PROP_FRAME_HEIGHT));
    }
  } catch (const std::exception&) {
  }
  if (seg.frames <= 0) {
    seg.missing = true;
    report->warnings.push_back(ride.name + ": cannot read video " + mp4.string());
    return std::nullopt;
  }
  cam.segments.push_back(seg);
  cam.video_frames = seg.frames;

  // A timestamp file, when the folder has one; otherwise frames are spaced at the container's
  // rate from the first control row (the old layout has no per-frame times).
  for (const auto& f : ListDir(ride_dir)) {
    const std::string n = f.filename().string();
    if (n.find("front_camera_timestamps") == 0 || n.find("camera_timestamps") == 0) {
      ReadFrameTimes(f, &cam, ride.name, report);
      return cam;
    }
  }
  if (!(fps > 0) || ride.control.empty()) return std::nullopt;
  report->warnings.push_back(ride.name + ": " + mp4.filename().string() +
                             " has no timestamp file; frame times estimated at " +
                             std::to_string(fps) + " fps from the first control row");
  report->Repair("frame_times_estimated", seg.frames);
  for (int i = 0; i < seg.frames; ++i) {
    cam.frames.push_back(
        {ride.control.front().t_ns + static_cast<int64_t>(std::llround(i / fps * 1e9)), i, 0, i});
  }
  return cam;
}

std::optional<RideData> ReadRideUnsafe(const fs::path& dir, ImportReport* report,
                                       const RideReadOptions& options) {
  RideData ride;
  ride.dir = dir;
  ride.name = dir.filename().string();
  if (ride.name.empty()) ride.name = dir.parent_path().filename().string();
  auto fail = [&](const std::string& message) -> std::optional<RideData> {
    report->errors.push_back({ride.name, message});
    return std::nullopt;
  };
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return fail("not a directory: " + dir.string());
  const std::vector<fs::path> files = ListDir(dir);
  fs::path control, gps, imu, mp4;
  for (const auto& f : files) {
    const std::string n = f.filename().string();
    if (f.extension() == ".csv" && n.rfind("control_data_", 0) == 0) {
      control = f;
      ride.layout = RideLayout::kNew;
      ride.ride_id = n.substr(13, n.size() - 13 - 4);
    }
  }
  if (control.empty()) {
    for (const auto& f : files) {
      const std::string n = f.filename().string();
      if (f.extension() == ".csv" && n.rfind("control_", 0) == 0) {
        control = f;
        ride.layout = RideLayout::kOld;
      } else if (f.extension() == ".csv" && n.rfind("imu_", 0) == 0) {
        imu = f;
        ride.bot_id = n.substr(4, n.size() - 4 - 4);
      } else if (n == "gps_streams_output.csv") {
        gps = f;
      } else if (f.extension() == ".mp4" && mp4.empty()) {
        mp4 = f;
      }
    }
    if (mp4.empty()) {
      for (const auto& f : ListDir(dir / "recordings")) {
        if (f.extension() == ".mp4" && mp4.empty()) mp4 = f;
      }
    }
  }
  if (control.empty()) {
    return fail("not a FrodoBots-2K ride folder: " + dir.string() +
                " has no control_data_<id>.csv (new layout) or control_<datetime>.csv (old)");
  }
  if (ride.ride_id.empty()) {
    // ride_<id>_<datetime> -> <id>; otherwise the whole folder name.
    ride.ride_id = ride.name;
    if (ride.name.rfind("ride_", 0) == 0) {
      const std::string rest = ride.name.substr(5);
      ride.ride_id = rest.substr(0, rest.find('_'));
    }
  }
  std::string error;
  auto stage_from = std::chrono::steady_clock::now();
  auto stage_done = [&](const char* stage) {
    const auto now = std::chrono::steady_clock::now();
    report->stage_s[stage] += std::chrono::duration<double>(now - stage_from).count();
    stage_from = now;
  };
  if (!ReadControl(control, &ride, report, &error)) return fail(error);
  ride.start_ns = ride.control.front().t_ns;
  ride.end_ns = ride.control.back().t_ns;

  if (ride.layout == RideLayout::kNew) {
    gps = dir / ("gps_data_" + ride.ride_id + ".csv");
    imu = dir / ("imu_data_" + ride.ride_id + ".csv");
  }
  if (!gps.empty() && fs::exists(gps, ec)) {
    ReadGps(gps, options, &ride, report);
  } else {
    report->warnings.push_back(ride.name + ": no GPS file");
  }
  if (!imu.empty() && fs::exists(imu, ec)) {
    ReadImu(imu, &ride, report);
  } else {
    report->warnings.push_back(ride.name + ": no IMU file");
  }
  stage_done("csv");
  if (ride.layout == RideLayout::kNew) {
    for (const auto& [camera, uid] : {std::pair{"front", "1000"}, std::pair{"rear", "1001"}}) {
      const fs::path ts =
          dir / (std::string(camera) + "_camera_timestamps_" + ride.ride_id + ".csv");
      if (auto cam = ReadHlsCamera(dir, camera, uid, ts, ride.name, report)) {
        ride.cameras.push_back(std::move(*cam));
      }
    }
  } else if (!mp4.empty()) {
    if (auto cam = ReadMp4Camera(mp4, dir, ride, report)) ride.cameras.push_back(std::move(*cam));
  }
  stage_done("video_index");
  return ride;
}

}  // namespace

const char* LayoutName(RideLayout layout) { return layout == RideLayout::kNew ? "new" : "old"; }

void ImportReport::Reject(const std::string& stream, const std::string& reason, int64_t n) {
  rows_rejected[reason] += n;
  rejected_by_stream[stream + "." + reason] += n;
}

void ImportReport::Repair(const std::string& reason, int64_t n) { rows_repaired[reason] += n; }

void ImportReport::Merge(const ImportReport& o) {
  rows_read += o.rows_read;
  for (const auto& [k, v] : o.rows_rejected) rows_rejected[k] += v;
  for (const auto& [k, v] : o.rows_repaired) rows_repaired[k] += v;
  for (const auto& [k, v] : o.rejected_by_stream) rejected_by_stream[k] += v;
  for (const auto& [k, v] : o.stage_s) stage_s[k] += v;
  errors.insert(errors.end(), o.errors.begin(), o.errors.end());
  warnings.insert(warnings.end(), o.warnings.begin(), o.warnings.end());
}

int64_t ImportReport::RejectedTotal() const {
  int64_t n = 0;
  for (const auto& [k, v] : rows_rejected) n += v;
  return n;
}

std::optional<RideData> ReadRide(const fs::path& ride_dir, ImportReport* report,
                                 const RideReadOptions& options) {
  if (!report) throw std::invalid_argument("ReadRide: report must not be null");
  // Count into a scratch report so that a ride that fails half-way adds its error only.
  ImportReport mine;
  std::optional<RideData> ride;
  try {
    ride = ReadRideUnsafe(ride_dir, &mine, options);
  } catch (const std::exception& e) {
    mine.errors.push_back({ride_dir.filename().string(),
                           "unexpected error reading " + ride_dir.string() + ": " + e.what()});
    ride.reset();
  }
  report->Merge(mine);
  return ride;
}

}  // namespace erz::frodobots
