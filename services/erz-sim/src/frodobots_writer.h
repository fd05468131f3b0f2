// The CSV files of one FrodoBots-2K ride folder, written in the published layout and units
// (shared/reference/frodobots-2k-format.md). Internal to erz-sim's generator.
#pragma once

#include <array>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

namespace erz::sim::internal {

// One CSV file opened for writing, with its header line. Throws std::runtime_error naming the
// file when it cannot be opened, written or closed.
class CsvFile {
 public:
  CsvFile(const std::filesystem::path& path, const std::string& header);
  ~CsvFile();
  CsvFile(const CsvFile&) = delete;
  CsvFile& operator=(const CsvFile&) = delete;
  void Line(const std::string& line);  // without the newline
  void Close();
  int64_t rows() const { return rows_; }

 private:
  std::filesystem::path path_;
  std::FILE* file_ = nullptr;
  int64_t rows_ = 0;
};

// The five CSVs of ride `<id>` in `ride_dir`.
class RideCsvs {
 public:
  RideCsvs(const std::filesystem::path& ride_dir, int64_t ride_id);

  // control_data: linear, angular normalized; rpm front-left, front-right, rear-left, rear-right;
  // timestamp in unix seconds. NaN values are written as "nan".
  void Control(double linear, double angular, const std::array<double, 4>& rpm, double unix_s);
  // gps_data: degrees (1000, 1000 = no fix; NaN allowed); timestamp in unix milliseconds.
  void Gps(double lat_deg, double lon_deg, double unix_s);
  // imu_data: each cell a JSON-like array of [x, y, z, t] records (t unix seconds); the compass
  // values are written as strings, as the dataset sometimes has them. Outer timestamp in ms.
  void Imu(const std::vector<std::array<double, 4>>& compass,
           const std::vector<std::array<double, 4>>& accelerometer,
           const std::vector<std::array<double, 4>>& gyroscope, double unix_s);
  // camera timestamp files: frame_id, unix seconds.
  void FrontFrame(int frame_id, double unix_s);
  void RearFrame(int frame_id, double unix_s);
  void Close();

  CsvFile control, gps, imu, front, rear;
};

}  // namespace erz::sim::internal
