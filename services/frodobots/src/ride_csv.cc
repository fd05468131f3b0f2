// The FrodoBots-2K ride CSVs (see frodobots/ride_csv.h).
#include "frodobots/ride_csv.h"

#include <cerrno>
#include <cmath>
#include <cstring>
#include <stdexcept>

namespace erz::frodobots {
namespace {

namespace fs = std::filesystem;

fs::path RideFile(const fs::path& dir, const std::string& stem, const std::string& ride_id) {
  return dir / (stem + "_" + ride_id + ".csv");
}

// [[x, y, z, t], ...] with x, y, z in `f` (quoted as strings when `strings`) and t in `time`.
// Inside a CSV cell every double quote is doubled, and the cell itself is quoted.
std::string RecordsCell(const std::vector<ImuCsvRecord>& records, NumberFormat f, NumberFormat time,
                        bool strings) {
  std::string cell = "\"[";
  for (std::size_t i = 0; i < records.size(); ++i) {
    if (i) cell += ", ";
    cell += "[";
    for (int k = 0; k < 3; ++k) {
      if (strings) cell += "\"\"";
      cell += FormatNumber(records[i][k], f);
      if (strings) cell += "\"\"";
      cell += ", ";
    }
    cell += FormatNumber(records[i][3], time) + "]";
  }
  cell += "]\"";
  return cell;
}

}  // namespace

LineFile::LineFile(const fs::path& path, const std::string& first_line) : path_(path) {
  file_ = std::fopen(path.c_str(), "w");
  if (!file_) {
    throw std::runtime_error("cannot create " + path.string() + ": " + std::strerror(errno));
  }
  Line(first_line);
  lines_ = 0;
}

LineFile::~LineFile() {
  if (file_) std::fclose(file_);
}

void LineFile::Line(const std::string& line) {
  if (!file_) throw std::runtime_error("write after close: " + path_.string());
  if (std::fputs(line.c_str(), file_) < 0 || std::fputc('\n', file_) == EOF) {
    throw std::runtime_error("cannot write " + path_.string() + ": " + std::strerror(errno));
  }
  ++lines_;
}

void LineFile::Close() {
  if (!file_) return;
  const int rc = std::fclose(file_);
  file_ = nullptr;
  if (rc != 0) {
    throw std::runtime_error("cannot close " + path_.string() + ": " + std::strerror(errno));
  }
}

std::string FormatNumber(double v, NumberFormat f) {
  if (std::isnan(v)) return "nan";
  char buf[64];
  std::snprintf(buf, sizeof buf, f.style == NumberFormat::Style::kFixed ? "%.*f" : "%.*g", f.digits,
                v);
  return buf;
}

std::string FormatUnixMs(double unix_s) {
  return FormatNumber(std::round(unix_s * 1000.0), NumberFormat::Fixed(0));
}

RideCsvPrecision RideCsvPrecision::Export() {
  RideCsvPrecision p;
  p.command = p.rpm = NumberFormat::General(10);
  p.compass = p.accelerometer = p.gyroscope = NumberFormat::General(10);
  p.time_s = NumberFormat::Fixed(6);
  p.lat_lon_deg = NumberFormat::Fixed(9);
  return p;
}

ControlCsv::ControlCsv(const fs::path& ride_dir, const std::string& ride_id,
                       const RideCsvPrecision& precision)
    : file_(RideFile(ride_dir, "control_data", ride_id),
            "linear,angular,rpm_1,rpm_2,rpm_3,rpm_4,timestamp"),
      p_(precision) {}

void ControlCsv::Row(double linear, double angular, const std::array<double, 4>& rpm,
                     double unix_s) {
  file_.Line(FormatNumber(linear, p_.command) + "," + FormatNumber(angular, p_.command) + "," +
             FormatNumber(rpm[0], p_.rpm) + "," + FormatNumber(rpm[1], p_.rpm) + "," +
             FormatNumber(rpm[2], p_.rpm) + "," + FormatNumber(rpm[3], p_.rpm) + "," +
             FormatNumber(unix_s, p_.time_s));
}

GpsCsv::GpsCsv(const fs::path& ride_dir, const std::string& ride_id,
               const RideCsvPrecision& precision)
    : file_(RideFile(ride_dir, "gps_data", ride_id), "latitude,longitude,timestamp"),
      p_(precision) {}

void GpsCsv::Row(double lat_deg, double lon_deg, double unix_s) {
  file_.Line(FormatNumber(lat_deg, p_.lat_lon_deg) + "," + FormatNumber(lon_deg, p_.lat_lon_deg) +
             "," + FormatUnixMs(unix_s));
}

ImuCsv::ImuCsv(const fs::path& ride_dir, const std::string& ride_id,
               const RideCsvPrecision& precision)
    : file_(RideFile(ride_dir, "imu_data", ride_id), "compass,accelerometer,gyroscope,timestamp"),
      p_(precision) {}

void ImuCsv::Row(const std::vector<ImuCsvRecord>& compass,
                 const std::vector<ImuCsvRecord>& accelerometer,
                 const std::vector<ImuCsvRecord>& gyroscope, double unix_s) {
  file_.Line(RecordsCell(compass, p_.compass, p_.time_s, true) + "," +
             RecordsCell(accelerometer, p_.accelerometer, p_.time_s, false) + "," +
             RecordsCell(gyroscope, p_.gyroscope, p_.time_s, false) + "," + FormatUnixMs(unix_s));
}

CameraTimestampsCsv::CameraTimestampsCsv(const fs::path& ride_dir, const std::string& ride_id,
                                         const std::string& camera,
                                         const RideCsvPrecision& precision)
    : file_(RideFile(ride_dir, camera + "_camera_timestamps", ride_id), "frame_id,timestamp"),
      p_(precision) {}

void CameraTimestampsCsv::Row(int64_t frame_id, double unix_s) {
  file_.Line(std::to_string(frame_id) + "," + FormatNumber(unix_s, p_.time_s));
}

RideCsvs::RideCsvs(const fs::path& ride_dir, const std::string& ride_id,
                   const RideCsvPrecision& precision)
    : control(ride_dir, ride_id, precision),
      gps(ride_dir, ride_id, precision),
      imu(ride_dir, ride_id, precision),
      front(ride_dir, ride_id, "front", precision),
      rear(ride_dir, ride_id, "rear", precision) {}

void RideCsvs::Close() {
  control.Close();
  gps.Close();
  imu.Close();
  front.Close();
  rear.Close();
}

}  // namespace erz::frodobots
