// The CSV files of a FrodoBots-2K ride folder (shared/reference/frodobots-2k-format.md), written
// in one place: file names, header lines, column order, cell syntax and number formatting. Both
// writers of ride folders use it: erz-sim's generator (library erz_sim) and the episode export
// (frodobots/ride_writer.h). It is its own small library, erz_frodobots_csv, with no
// dependencies, so that the simulator can use it without linking the store.
//
//   control_data_<id>.csv             linear,angular,rpm_1,rpm_2,rpm_3,rpm_4,timestamp (unix s)
//   gps_data_<id>.csv                 latitude,longitude,timestamp (unix ms)
//   imu_data_<id>.csv                 compass,accelerometer,gyroscope,timestamp (unix ms): each
//                                     cell a quoted "[[x, y, z, t], ...]" (t unix s), compass
//                                     values as strings, as the dataset sometimes has them
//   front/rear_camera_timestamps_<id>.csv  frame_id,timestamp (unix s)
//
// Numbers are written with a per-column precision (RideCsvPrecision); NaN is written "nan".
// Not thread-safe: one writer per file.
#pragma once

#include <array>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

namespace erz::frodobots {

// A text file written line by line (a CSV with its header line, or a playlist). Throws
// std::runtime_error naming the file when it cannot be created, written or closed, and on a
// write after Close(). The destructor closes a file not closed yet, ignoring errors.
class LineFile {
 public:
  // Creates (or truncates) `path` and writes `first_line` (the header).
  LineFile(const std::filesystem::path& path, const std::string& first_line);
  ~LineFile();
  LineFile(const LineFile&) = delete;
  LineFile& operator=(const LineFile&) = delete;

  void Line(const std::string& line);       // without the newline
  void Close();                             // flushes; a second Close() does nothing
  int64_t lines() const { return lines_; }  // lines written after the first

 private:
  std::filesystem::path path_;
  std::FILE* file_ = nullptr;
  int64_t lines_ = 0;
};

// How a number is written: printf "%.<digits>f" (fixed) or "%.<digits>g" (general).
struct NumberFormat {
  enum class Style : uint8_t { kFixed, kGeneral };
  Style style = Style::kFixed;
  int digits = 3;

  static NumberFormat Fixed(int decimals) { return {Style::kFixed, decimals}; }
  static NumberFormat General(int significant) { return {Style::kGeneral, significant}; }
};

// `v` in format `f`; "nan" for any NaN.
std::string FormatNumber(double v, NumberFormat f);
// A unix time in seconds as whole unix milliseconds (rounded half away from zero), "nan" for NaN.
std::string FormatUnixMs(double unix_s);

// The precision of each column. The defaults are what erz-sim's generator writes (the
// dataset's own resolution); Export() keeps a stored episode's values through a round trip.
struct RideCsvPrecision {
  NumberFormat command = NumberFormat::Fixed(4);        // control: linear, angular
  NumberFormat rpm = NumberFormat::Fixed(1);            // control: rpm_1..4
  NumberFormat time_s = NumberFormat::Fixed(3);         // control and camera timestamps, IMU t
  NumberFormat lat_lon_deg = NumberFormat::Fixed(8);    // gps
  NumberFormat compass = NumberFormat::Fixed(1);        // imu compass x, y, z
  NumberFormat accelerometer = NumberFormat::Fixed(4);  // imu accelerometer x, y, z
  NumberFormat gyroscope = NumberFormat::Fixed(3);      // imu gyroscope x, y, z

  static RideCsvPrecision Generated() { return {}; }
  // 10 significant digits for values, 6 decimals for times in s, 9 for degrees.
  static RideCsvPrecision Export();
};

// One IMU record: x, y, z, then t in unix seconds.
using ImuCsvRecord = std::array<double, 4>;

// control_data_<id>.csv in `ride_dir`.
class ControlCsv {
 public:
  ControlCsv(const std::filesystem::path& ride_dir, const std::string& ride_id,
             const RideCsvPrecision& precision);
  // linear, angular normalized; rpm front-left, front-right, rear-left, rear-right.
  void Row(double linear, double angular, const std::array<double, 4>& rpm, double unix_s);
  void Close() { file_.Close(); }
  int64_t rows() const { return file_.lines(); }

 private:
  LineFile file_;
  RideCsvPrecision p_;
};

// gps_data_<id>.csv in `ride_dir`: degrees (1000, 1000 = no fix).
class GpsCsv {
 public:
  GpsCsv(const std::filesystem::path& ride_dir, const std::string& ride_id,
         const RideCsvPrecision& precision);
  void Row(double lat_deg, double lon_deg, double unix_s);
  void Close() { file_.Close(); }
  int64_t rows() const { return file_.lines(); }

 private:
  LineFile file_;
  RideCsvPrecision p_;
};

// imu_data_<id>.csv in `ride_dir`: one row per batch of records, `unix_s` its outer timestamp.
class ImuCsv {
 public:
  ImuCsv(const std::filesystem::path& ride_dir, const std::string& ride_id,
         const RideCsvPrecision& precision);
  void Row(const std::vector<ImuCsvRecord>& compass, const std::vector<ImuCsvRecord>& accelerometer,
           const std::vector<ImuCsvRecord>& gyroscope, double unix_s);
  void Close() { file_.Close(); }
  int64_t rows() const { return file_.lines(); }

 private:
  LineFile file_;
  RideCsvPrecision p_;
};

// <camera>_camera_timestamps_<id>.csv in `ride_dir`; camera is "front" or "rear".
class CameraTimestampsCsv {
 public:
  CameraTimestampsCsv(const std::filesystem::path& ride_dir, const std::string& ride_id,
                      const std::string& camera, const RideCsvPrecision& precision);
  void Row(int64_t frame_id, double unix_s);
  void Close() { file_.Close(); }
  int64_t rows() const { return file_.lines(); }

 private:
  LineFile file_;
  RideCsvPrecision p_;
};

// All five CSVs of ride `<id>` in `ride_dir`, created in the order control, gps, imu, front,
// rear (erz-sim's generator writes them side by side as the ride runs).
class RideCsvs {
 public:
  RideCsvs(const std::filesystem::path& ride_dir, const std::string& ride_id,
           const RideCsvPrecision& precision = RideCsvPrecision::Generated());
  void Close();  // each file, in the order above

  ControlCsv control;
  GpsCsv gps;
  ImuCsv imu;
  CameraTimestampsCsv front, rear;
};

}  // namespace erz::frodobots
