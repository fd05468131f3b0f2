// Tests for the FrodoBots-2K ride CSV layout (frodobots/ride_csv.h): the exact bytes of each file
// in both precisions (the generator's and the export's), NaN cells, and that what it writes
// reads back through the ride reader's CSV helpers.
#include "frodobots/ride_csv.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>

#include "frodobots/ride_reader.h"

namespace erz::frodobots {
namespace {

namespace fs = std::filesystem;

class RideCsvTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("ride_csv_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string Read(const std::string& name) const {
    std::ifstream in(dir_ / name, std::ios::binary);
    std::ostringstream s;
    s << in.rdbuf();
    return s.str();
  }

  // The same rows through either precision.
  void WriteRows(const RideCsvPrecision& p) {
    RideCsvs csvs(dir_, "42", p);
    const double nan = std::nan("");
    csvs.control.Row(0.5, -0.25, {12.3, -5.0, 0.0, 99.99}, 1709280000.123456);
    csvs.control.Row(nan, nan, {nan, nan, nan, nan}, 1709280000.2);
    csvs.gps.Row(37.87190123456, -122.2585, 1709280000.1236);
    csvs.gps.Row(1000, 1000, 1709280001.0);
    csvs.imu.Row({{1.26, -2.0, 3.0, 1709280000.5}},
                 {{0.01, 0.02, -0.98, 1709280000.25}, {0.0, 0.0, -1.0, 1709280000.75}}, {},
                 1709280001.0);
    csvs.front.Row(7, 1709280000.0504);
    csvs.rear.Row(3, 1709280000.5);
    csvs.Close();
    EXPECT_EQ(csvs.control.rows(), 2);
    EXPECT_EQ(csvs.gps.rows(), 2);
    EXPECT_EQ(csvs.imu.rows(), 1);
  }

  fs::path dir_;
};

TEST_F(RideCsvTest, GeneratedPrecisionBytes) {
  WriteRows(RideCsvPrecision::Generated());
  EXPECT_EQ(Read("control_data_42.csv"),
            "linear,angular,rpm_1,rpm_2,rpm_3,rpm_4,timestamp\n"
            "0.5000,-0.2500,12.3,-5.0,0.0,100.0,1709280000.123\n"
            "nan,nan,nan,nan,nan,nan,1709280000.200\n");
  EXPECT_EQ(Read("gps_data_42.csv"),
            "latitude,longitude,timestamp\n"
            "37.87190123,-122.25850000,1709280000124\n"
            "1000.00000000,1000.00000000,1709280001000\n");
  EXPECT_EQ(Read("imu_data_42.csv"),
            "compass,accelerometer,gyroscope,timestamp\n"
            R"("[[""1.3"", ""-2.0"", ""3.0"", 1709280000.500]]",)"
            R"("[[0.0100, 0.0200, -0.9800, 1709280000.250], [0.0000, 0.0000, -1.0000, )"
            R"(1709280000.750]]","[]",1709280001000)"
            "\n");
  EXPECT_EQ(Read("front_camera_timestamps_42.csv"), "frame_id,timestamp\n7,1709280000.050\n");
  EXPECT_EQ(Read("rear_camera_timestamps_42.csv"), "frame_id,timestamp\n3,1709280000.500\n");
}

TEST_F(RideCsvTest, ExportPrecisionBytes) {
  WriteRows(RideCsvPrecision::Export());
  EXPECT_EQ(Read("control_data_42.csv"),
            "linear,angular,rpm_1,rpm_2,rpm_3,rpm_4,timestamp\n"
            "0.5,-0.25,12.3,-5,0,99.99,1709280000.123456\n"
            "nan,nan,nan,nan,nan,nan,1709280000.200000\n");
  EXPECT_EQ(Read("gps_data_42.csv"),
            "latitude,longitude,timestamp\n"
            "37.871901235,-122.258500000,1709280000124\n"
            "1000.000000000,1000.000000000,1709280001000\n");
  EXPECT_EQ(Read("imu_data_42.csv"),
            "compass,accelerometer,gyroscope,timestamp\n"
            R"("[[""1.26"", ""-2"", ""3"", 1709280000.500000]]",)"
            R"("[[0.01, 0.02, -0.98, 1709280000.250000], [0, 0, -1, 1709280000.750000]]",)"
            R"("[]",1709280001000)"
            "\n");
  EXPECT_EQ(Read("front_camera_timestamps_42.csv"), "frame_id,timestamp\n7,1709280000.050400\n");
  EXPECT_EQ(Read("rear_camera_timestamps_42.csv"), "frame_id,timestamp\n3,1709280000.500000\n");
}

TEST_F(RideCsvTest, CellsReadBackThroughTheReadersHelpers) {
  WriteRows(RideCsvPrecision::Export());
  std::istringstream imu(Read("imu_data_42.csv"));
  std::string header, row;
  std::getline(imu, header);
  std::getline(imu, row);
  const auto cells = internal::SplitCsvLine(row);
  ASSERT_EQ(cells.size(), 4u);
  std::vector<ImuCsvRecord> compass, accel, gyro;
  ASSERT_TRUE(internal::ParseImuCell(cells[0], &compass));
  ASSERT_TRUE(internal::ParseImuCell(cells[1], &accel));
  ASSERT_TRUE(internal::ParseImuCell(cells[2], &gyro));
  ASSERT_EQ(compass.size(), 1u);
  EXPECT_EQ(compass[0], (ImuCsvRecord{1.26, -2.0, 3.0, 1709280000.5}));
  ASSERT_EQ(accel.size(), 2u);
  EXPECT_EQ(accel[1], (ImuCsvRecord{0.0, 0.0, -1.0, 1709280000.75}));
  EXPECT_TRUE(gyro.empty());
}

TEST_F(RideCsvTest, LineFileReportsItsFileAndRefusesWritesAfterClose) {
  EXPECT_THROW(LineFile(dir_ / "no_such_dir" / "x.csv", "h"), std::runtime_error);
  LineFile f(dir_ / "x.csv", "header");
  f.Line("a");
  EXPECT_EQ(f.lines(), 1);
  f.Close();
  f.Close();  // a second close does nothing
  EXPECT_THROW(f.Line("b"), std::runtime_error);
  EXPECT_EQ(Read("x.csv"), "header\na\n");
}

TEST(NumberFormatTest, FixedGeneralNanAndMilliseconds) {
  EXPECT_EQ(FormatNumber(1.25, NumberFormat::Fixed(3)), "1.250");
  EXPECT_EQ(FormatNumber(1.0 / 3.0, NumberFormat::General(4)), "0.3333");
  EXPECT_EQ(FormatNumber(-std::nan(""), NumberFormat::Fixed(2)), "nan");
  EXPECT_EQ(FormatUnixMs(1709280000.0004), "1709280000000");
  EXPECT_EQ(FormatUnixMs(1709280000.0006), "1709280000001");
  EXPECT_EQ(FormatUnixMs(std::nan("")), "nan");
}

}  // namespace
}  // namespace erz::frodobots
