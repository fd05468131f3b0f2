// Reading one FrodoBots-2K ride folder (shared/reference/frodobots-2k-format.md) into clean,
// time-ordered streams, with every known data fault repaired or the row rejected and counted.
//
// Both published layouts are read:
//   new: control_data_<id>.csv, gps_data_<id>.csv, imu_data_<id>.csv,
//        front_camera_timestamps_<id>.csv, rear_camera_timestamps_<id>.csv,
//        recordings/*uid_s_1000*video*.m3u8 (front) and *uid_s_1001* (rear) with their .ts
//   old: control_<datetime>.csv (speed,angular,rpm_1..4,timestamp), gps_streams_output.csv,
//        imu_<botid>.csv, one .mp4 (front camera)
//
// Time: every timestamp becomes unix nanoseconds (t_ns). The unit of each value is decided by its
// magnitude (s, ms, us or ns since the epoch), not by the file it is in, so files and single rows
// in another unit than documented are read correctly (each such value is counted as the repair
// "mixed_time_unit"). Cameras and control rows are aligned by these wall-clock times, never by
// row index.
//
// Rejected rows, by reason (the keys of ImportReport::rows_rejected):
//   malformed_row         a line that does not parse (wrong cell count, not numbers, garbage)
//   nan_row               a NaN or infinite value where a number is required
//   bad_timestamp         a timestamp <= 0, not finite, or outside 2000..2100 for epoch files
//   duplicate_timestamp   the same time as the last kept row of that stream
//   backward_timestamp    earlier than the last kept row of that stream
//   gps_sentinel          latitude/longitude outside the globe, e.g. the no-fix 1000, 1000
//   gps_jump              a fix implying more than GpsJumpSpeedMps from the last kept fix
//                         (a jump that persists for RideReadOptions::gps_reanchor_fixes
//                         consistent fixes is taken as the true position from there on)
//   frame_without_video   a camera timestamp row past the end of the recorded video
//   video_without_timestamp  a recorded frame with no timestamp row (not kept)
//   missing_segment       a playlist entry whose .ts file is missing or unreadable (its
//                         frames, unknown in number, are lost; later frames still align)
// IMU records inside a cell are kept per sensor in time order; a record that repeats or goes
// back in time is dropped silently (the dataset repeats the latest compass/gyro record in every
// row by design).
//
// Video is NOT decoded. Each playlist segment is kept as a file with its frame count, counted
// from the MPEG-TS packets (one PES packet per video frame, no decoding), and frame i of the
// timestamp file is frame i of the concatenated segments; #EXT-X-DISCONTINUITY only restarts
// the segments' own clocks, which are not used.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace erz::frodobots {

// Faster apparent motion between fixes is a GPS jump. The format's doc quotes 30 m/s, but an ERZ
// tops out near 1 m/s, so at 1 Hz a 10-30 m jump would pass that limit; 5 m/s leaves room for
// noise between fixes and still catches those.
constexpr double kGpsJumpSpeedMps = 5.0;

enum class RideLayout { kNew, kOld };
const char* LayoutName(RideLayout layout);  // "new" / "old"

struct ControlRow {
  int64_t t_ns = 0;
  double linear = 0;                      // normalized [-1, 1], +1 forward
  double angular = 0;                     // normalized [-1, 1], +1 left
  std::array<double, 4> rpm{0, 0, 0, 0};  // front-left, front-right, rear-left, rear-right
};

struct GpsRow {
  int64_t t_ns = 0;
  double lat_deg = 0;
  double lon_deg = 0;
};

// One IMU record in the dataset's raw units and axes (see the format doc): compass in raw
// magnetometer counts, accelerometer in g, gyroscope in deg/s.
struct ImuRecord {
  int64_t t_ns = 0;
  double x = 0, y = 0, z = 0;
};

struct ImuStreams {
  std::vector<ImuRecord> compass, accelerometer, gyroscope;  // each in increasing t_ns
};

// One stored piece of a camera's video: an HLS .ts segment, or the old layout's whole .mp4.
struct VideoSegment {
  std::filesystem::path file;
  int frames = 0;                     // video frames in the file (0 when missing)
  double duration_s = 0;              // from #EXTINF (0 for .mp4)
  bool discontinuity_before = false;  // #EXT-X-DISCONTINUITY preceded it
  bool missing = false;               // listed but not readable
};

// One kept frame: its capture time and where its picture is.
struct FrameRef {
  int64_t t_ns = 0;
  int frame_id = 0;  // row ordinal in the timestamp file (= index in the whole video)
  int segment = 0;   // index into CameraStream::segments
  int index_in_segment = 0;
};

struct CameraStream {
  std::string camera;  // "front" or "rear"
  std::vector<VideoSegment> segments;
  std::vector<FrameRef> frames;     // in increasing t_ns
  int timestamp_rows = 0;           // rows in the timestamp file
  int video_frames = 0;             // sum of segments' frames
  int width_px = 0, height_px = 0;  // of the video, 0 when unknown
};

// Counts of one ride's (or many rides') import, for the operator's report.
struct ImportReport {
  int64_t rows_read = 0;                         // data rows of every CSV (headers excluded)
  std::map<std::string, int64_t> rows_rejected;  // reason -> rows (see the file comment)
  // Repairs and events that are not rejected rows: mixed_time_unit (a value read in another
  // unit than its file's), gps_reanchored, missing_segment, video_without_timestamp (recorded
  // frames with no timestamp row, not kept), imu_record_*_dropped, frame_times_estimated.
  std::map<std::string, int64_t> rows_repaired;
  std::map<std::string, int64_t> rejected_by_stream;  // "control.nan_row", "gps.gps_jump", ...
  struct RideError {
    std::string ride;     // ride folder name
    std::string message;  // what was wrong, naming the file
  };
  std::vector<RideError> errors;      // rides that could not be read (and were skipped)
  std::vector<std::string> warnings;  // per-ride problems that did not stop the ride
  // Wall seconds per stage, summed over the rides (the import's speed per stage): "csv"
  // (control, GPS and IMU files read and checked), "video_index" (camera timestamps and the
  // HLS/MP4 frame index); ImportRides adds "store" (the Store's writes) and "truth".
  std::map<std::string, double> stage_s;

  void Reject(const std::string& stream, const std::string& reason, int64_t n = 1);
  void Repair(const std::string& reason, int64_t n = 1);
  void Merge(const ImportReport& other);
  int64_t RejectedTotal() const;
};

// What was read from one ride folder.
struct RideData {
  std::filesystem::path dir;
  std::string name;     // folder name, e.g. "ride_16446_20240115123456"
  std::string ride_id;  // "<id>" from the file names (new layout) or the folder name
  std::string bot_id;   // old layout's imu_<botid>.csv; "" when the layout does not name one
  RideLayout layout = RideLayout::kNew;
  std::vector<ControlRow> control;  // in strictly increasing t_ns
  std::vector<GpsRow> gps;          // cleaned fixes, strictly increasing t_ns
  ImuStreams imu;
  std::vector<CameraStream> cameras;  // front first when present
  int64_t start_ns = 0, end_ns = 0;   // span of the kept control rows
};

struct RideReadOptions {
  double gps_jump_speed_mps = kGpsJumpSpeedMps;
  int gps_reanchor_fixes = 10;  // consistent jumped fixes after which the jump is accepted
};

// Reads the ride in `ride_dir`. Never throws for bad content: rows that cannot be used are
// counted in `report` (which must not be null and is added to, not reset). Returns nullopt, with
// an entry in report->errors naming the file, when the folder is not a ride of either layout,
// or its control file is missing, unreadable or has no usable row; a missing or bad GPS, IMU or
// camera file only adds a warning. Throws std::invalid_argument only when report is null.
std::optional<RideData> ReadRide(const std::filesystem::path& ride_dir, ImportReport* report,
                                 const RideReadOptions& options = {});

namespace internal {

// Converts a timestamp in s, ms, us or ns since the epoch (decided by magnitude) to ns. Values
// below 1e8 are taken as seconds. Returns nullopt for values <= 0 or not finite. `unit_scale`,
// if given, receives the detected seconds-per-unit (1, 1e-3, 1e-6, 1e-9).
std::optional<int64_t> TimestampToNs(double value, double* unit_scale = nullptr);

// Splits one CSV line into cells: commas inside double quotes do not split, a doubled quote
// inside quotes is one quote, and the surrounding quotes are removed.
std::vector<std::string> SplitCsvLine(const std::string& line);

// Parses a JSON-like IMU cell "[[x, y, z, t], ...]" whose values may be quoted strings (also a
// single flat "[x, y, z, t]"). Returns false when the cell is not of that shape.
bool ParseImuCell(const std::string& cell, std::vector<std::array<double, 4>>* records);

// Video frames in one MPEG-TS file, counted from its PES packets without decoding. Returns
// nullopt when the file cannot be read or holds no MPEG-TS video stream.
std::optional<int> CountTsFrames(const std::filesystem::path& ts_file);

// Reads an HLS media playlist's segments (EXTINF, EXT-X-DISCONTINUITY; other tags ignored),
// counting each segment's frames. Segments whose file is missing are marked missing. Returns
// nullopt when the playlist cannot be read.
std::optional<std::vector<VideoSegment>> ReadPlaylist(const std::filesystem::path& m3u8);

}  // namespace internal

}  // namespace erz::frodobots
