// FrodoBots-2K ride CSVs (see frodobots_writer.h).
#include "frodobots_writer.h"

#include <cerrno>
#include <cmath>
#include <cstring>
#include <stdexcept>

namespace erz::sim::internal {
namespace {

std::string Num(double v, int decimals) {
  if (std::isnan(v)) return "nan";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

// [[x, y, z, t], ...] with x, y, z at `decimals` (quoted as strings when `strings`) and t in s.
// Inside a CSV cell every double quote is doubled, and the cell itself is quoted.
std::string RecordsCell(const std::vector<std::array<double, 4>>& records, int decimals,
                        bool strings) {
  std::string cell = "\"[";
  for (std::size_t i = 0; i < records.size(); ++i) {
    if (i) cell += ", ";
    cell += "[";
    for (int k = 0; k < 3; ++k) {
      if (strings) cell += "\"\"";
      cell += Num(records[i][k], decimals);
      if (strings) cell += "\"\"";
      cell += ", ";
    }
    cell += Num(records[i][3], 3) + "]";
  }
  cell += "]\"";
  return cell;
}

}  // namespace

CsvFile::CsvFile(const std::filesystem::path& path, const std::string& header) : path_(path) {
  file_ = std::fopen(path.c_str(), "w");
  if (!file_) {
    throw std::runtime_error("cannot create " + path.string() + ": " + std::strerror(errno));
  }
  Line(header);
  rows_ = 0;
}

CsvFile::~CsvFile() {
  if (file_) std::fclose(file_);
}

void CsvFile::Line(const std::string& line) {
  if (!file_) throw std::runtime_error("write after close: " + path_.string());
  if (std::fputs(line.c_str(), file_) < 0 || std::fputc('\n', file_) == EOF) {
    throw std::runtime_error("cannot write " + path_.string() + ": " + std::strerror(errno));
  }
  ++rows_;
}

void CsvFile::Close() {
  if (!file_) return;
  const int rc = std::fclose(file_);
  file_ = nullptr;
  if (rc != 0) {
    throw std::runtime_error("cannot close " + path_.string() + ": " + std::strerror(errno));
  }
}

RideCsvs::RideCsvs(const std::filesystem::path& dir, int64_t id)
    : control(dir / ("control_data_" + std::to_string(id) + ".csv"),
              "linear,angular,rpm_1,rpm_2,rpm_3,rpm_4,timestamp"),
      gps(dir / ("gps_data_" + std::to_string(id) + ".csv"), "latitude,longitude,timestamp"),
      imu(dir / ("imu_data_" + std::to_string(id) + ".csv"),
          "compass,accelerometer,gyroscope,timestamp"),
      front(dir / ("front_camera_timestamps_" + std::to_string(id) + ".csv"), "frame_id,timestamp"),
      rear(dir / ("rear_camera_timestamps_" + std::to_string(id) + ".csv"), "frame_id,timestamp") {}

void RideCsvs::Control(double linear, double angular, const std::array<double, 4>& rpm,
                       double unix_s) {
  control.Line(Num(linear, 4) + "," + Num(angular, 4) + "," + Num(rpm[0], 1) + "," +
               Num(rpm[1], 1) + "," + Num(rpm[2], 1) + "," + Num(rpm[3], 1) + "," + Num(unix_s, 3));
}

void RideCsvs::Gps(double lat_deg, double lon_deg, double unix_s) {
  gps.Line(Num(lat_deg, 8) + "," + Num(lon_deg, 8) + "," + Num(std::round(unix_s * 1000), 0));
}

void RideCsvs::Imu(const std::vector<std::array<double, 4>>& compass,
                   const std::vector<std::array<double, 4>>& accelerometer,
                   const std::vector<std::array<double, 4>>& gyroscope, double unix_s) {
  imu.Line(RecordsCell(compass, 1, true) + "," + RecordsCell(accelerometer, 4, false) + "," +
           RecordsCell(gyroscope, 3, false) + "," + Num(std::round(unix_s * 1000), 0));
}

void RideCsvs::FrontFrame(int frame_id, double unix_s) {
  front.Line(std::to_string(frame_id) + "," + Num(unix_s, 3));
}

void RideCsvs::RearFrame(int frame_id, double unix_s) {
  rear.Line(std::to_string(frame_id) + "," + Num(unix_s, 3));
}

void RideCsvs::Close() {
  control.Close();
  gps.Close();
  imu.Close();
  front.Close();
  rear.Close();
}

}  // namespace erz::sim::internal
