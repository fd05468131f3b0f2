// Tests for the ride reader: cell and time helpers, frame counting without decoding (checked
// against OpenCV's decoder), a hand-made ride with every known fault, broken and missing files,
// and the old layout.
#include "frodobots/ride_reader.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/videoio.hpp>
#include <sstream>

#include "test_rides.h"

namespace erz::frodobots {
namespace {

namespace fs = std::filesystem;

using testing::CountDataLines;
using testing::Get;
using testing::Rides;
using testing::TempDir;
using testing::WriteFile;

// Frames OpenCV decodes from a video file (an independent count).
int DecodedFrames(const fs::path& video) {
  cv::VideoCapture cap(video.string(), cv::CAP_FFMPEG);
  if (!cap.isOpened()) return -1;
  int n = 0;
  while (cap.grab()) ++n;
  return n;
}

TEST(RideReaderHelpers, TimestampUnitByMagnitude) {
  double scale = 0;
  EXPECT_EQ(*internal::TimestampToNs(1709280000.5, &scale), 1709280000500000000LL);
  EXPECT_EQ(scale, 1.0);
  EXPECT_EQ(*internal::TimestampToNs(1709280000500.0, &scale), 1709280000500000000LL);
  EXPECT_EQ(scale, 1e-3);
  EXPECT_EQ(*internal::TimestampToNs(1709280000500000.0, &scale), 1709280000500000000LL);
  EXPECT_EQ(scale, 1e-6);
  EXPECT_FALSE(internal::TimestampToNs(std::nan("")));
  EXPECT_FALSE(internal::TimestampToNs(-1));
}

TEST(RideReaderHelpers, CsvAndImuCells) {
  const auto cells = internal::SplitCsvLine(R"("[[""1.5"", ""2"", ""3"", 10.0]]",x,"a,b")");
  ASSERT_EQ(cells.size(), 3u);
  EXPECT_EQ(cells[0], R"([["1.5", "2", "3", 10.0]])");
  EXPECT_EQ(cells[2], "a,b");
  std::vector<std::array<double, 4>> r;
  ASSERT_TRUE(internal::ParseImuCell(cells[0], &r));
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0][0], 1.5);
  EXPECT_EQ(r[0][3], 10.0);
  ASSERT_TRUE(internal::ParseImuCell("[[1, 2, 3, 4], ['5', '6', '7', 8]]", &r));
  EXPECT_EQ(r.size(), 2u);
  EXPECT_EQ(r[1][1], 6.0);
  ASSERT_TRUE(internal::ParseImuCell("[]", &r));
  EXPECT_TRUE(r.empty());
  EXPECT_FALSE(internal::ParseImuCell("[[1, 2, 3]]", &r));
  EXPECT_FALSE(internal::ParseImuCell("[[1, 2, x, 4]]", &r));
  EXPECT_FALSE(internal::ParseImuCell("[[1, 2, 3, 4]", &r));
  EXPECT_FALSE(internal::ParseImuCell("garbage", &r));
}

TEST(RideReaderVideo, SegmentFrameCountsMatchTheDecoder) {
  const auto& gen = Rides();
  int checked = 0;
  for (const auto& f : fs::directory_iterator(gen.rides[0] / "recordings")) {
    if (f.path().extension() != ".ts") continue;
    const auto n = internal::CountTsFrames(f.path());
    ASSERT_TRUE(n) << f.path();
    EXPECT_EQ(*n, DecodedFrames(f.path())) << f.path();
    ++checked;
  }
  EXPECT_GE(checked, 4);  // 2 cameras x 2+ segments of 10 s
  EXPECT_FALSE(internal::CountTsFrames(gen.rides[0] / "no_such.ts"));
}

TEST(RideReader, GeneratedRideMatchesItsFiles) {
  const auto& gen = Rides();
  for (int i = 0; i < 2; ++i) {
    ImportReport report;
    const auto ride = ReadRide(gen.rides[i], &report);
    ASSERT_TRUE(ride) << (report.errors.empty() ? "" : report.errors[0].message);
    const nlohmann::json meta = gen.Meta(i);
    EXPECT_EQ(ride->layout, RideLayout::kNew);
    EXPECT_EQ(ride->ride_id, std::to_string(meta["ride_id"].get<int64_t>()));
    const int control_rows =
        CountDataLines(gen.rides[i] / ("control_data_" + ride->ride_id + ".csv"));
    EXPECT_EQ(static_cast<int64_t>(ride->control.size()) +
                  Get(report.rejected_by_stream, "control.nan_row") +
                  Get(report.rejected_by_stream, "control.duplicate_timestamp") +
                  Get(report.rejected_by_stream, "control.backward_timestamp"),
              control_rows);
    EXPECT_EQ(Get(report.rejected_by_stream, "control.nan_row"), meta["faults"]["control_nan"]);
    EXPECT_NEAR(Get(report.rejected_by_stream, "control.duplicate_timestamp") +
                    Get(report.rejected_by_stream, "control.backward_timestamp"),
                meta["faults"]["control_duplicate"].get<int>() +
                    meta["faults"]["control_backward"].get<int>(),
                1);
    EXPECT_EQ(Get(report.rejected_by_stream, "gps.gps_sentinel"), meta["faults"]["gps_no_fix"]);
    EXPECT_EQ(Get(report.rejected_by_stream, "gps.nan_row"), meta["faults"]["gps_nan"]);
    for (std::size_t k = 1; k < ride->control.size(); ++k) {
      ASSERT_GT(ride->control[k].t_ns, ride->control[k - 1].t_ns);
    }
    EXPECT_FALSE(ride->imu.accelerometer.empty());
    EXPECT_FALSE(ride->imu.compass.empty());
    ASSERT_EQ(ride->cameras.size(), 2u);
    for (const CameraStream& cam : ride->cameras) {
      const auto& m = meta["cameras"][cam.camera];
      const int ts = m["timestamps"], video = m["video_frames"];
      EXPECT_EQ(cam.timestamp_rows, ts) << cam.camera;
      EXPECT_EQ(cam.video_frames, video) << cam.camera;
      EXPECT_EQ(static_cast<int>(cam.frames.size()), std::min(ts, video)) << cam.camera;
      EXPECT_EQ(Get(report.rejected_by_stream, cam.camera + "_frames.frame_without_video"),
                std::max(0, ts - video));
      EXPECT_EQ(cam.width_px, 160);
      EXPECT_EQ(cam.height_px, 120);
      // Wall-clock alignment: the stream starts late by its recorded offset.
      const double first_s =
          static_cast<double>(cam.frames.front().t_ns) * 1e-9 - meta["epoch_unix_s"].get<double>();
      EXPECT_NEAR(first_s, m["start_offset_s"].get<double>() + m["clock_offset_s"].get<double>(),
                  0.02);
    }
  }
}

// ---- A hand-made ride with every known fault ----

constexpr double kT0 = 1709280000.0;

std::string Num(double v) {
  std::ostringstream s;
  s.precision(15);
  s << v;
  return s.str();
}

struct FaultRide {
  fs::path dir;
  int front_rows = 0, front_frames_kept_video = 0;
};

// Builds the ride: control in seconds with one row in ms, a duplicate, a backward step, a NaN
// row and garbage; GPS in ms with a no-fix row, a NaN row, a 40 m jump and a row in seconds;
// IMU with string values and a broken cell; front video from a generated ride with its
// playlist truncated to two segments (plus a discontinuity and a garbage line); a rear
// timestamp file without any video.
FaultRide MakeFaultRide(const fs::path& root) {
  FaultRide f;
  f.dir = root / "ride_99_20240301080000";
  std::string control = "linear,angular,rpm_1,rpm_2,rpm_3,rpm_4,timestamp\n";
  for (int i = 0; i < 100; ++i) {
    const double t = kT0 + 0.1 * i;
    const std::string lin = Num(0.01 * (i % 50)), ang = "-0.25", rpm = "10,11,12,13";
    if (i == 10) {
      control += lin + "," + ang + "," + rpm + "," + Num(std::round(t * 1000)) + "\n";  // ms
    } else if (i == 20) {
      control += lin + "," + ang + "," + rpm + "," + Num(kT0 + 0.1 * 19) + "\n";  // duplicate
    } else if (i == 30) {
      control += lin + "," + ang + "," + rpm + "," + Num(t - 0.35) + "\n";  // backward
    } else if (i == 40) {
      control += "nan,nan,nan,nan,nan,nan," + Num(t) + "\n";
    } else {
      control += lin + "," + ang + "," + rpm + "," + Num(t) + "\n";
    }
    if (i == 50)
      control += "###garbage###\n\x01\x02\xff\n0.1,0.2\n0.1,0.2,1,2,3,4," + Num(t) + ",extra\n";
  }
  WriteFile(f.dir / "control_data_99.csv", control);

  std::string gps = "latitude,longitude,timestamp\n";
  const double lat0 = 1.3, lon0 = 103.8, m_per_deg = 111320.0;
  for (int i = 0; i < 30; ++i) {
    const double t_ms = (kT0 + i) * 1000.0;
    double lat = lat0, lon = lon0 + i * 1.0 / (m_per_deg * std::cos(lat0 * M_PI / 180));
    if (i == 5) {
      gps += "1000,1000," + Num(t_ms) + "\n";
    } else if (i == 8) {
      gps += "nan,nan," + Num(t_ms) + "\n";
    } else if (i == 12) {
      lat += 40.0 / m_per_deg;  // a 40 m jump for one fix
      gps += Num(lat) + "," + Num(lon) + "," + Num(t_ms) + "\n";
    } else if (i == 15) {
      gps += Num(lat) + "," + Num(lon) + "," + Num(kT0 + i) + "\n";  // seconds
    } else {
      gps += Num(lat) + "," + Num(lon) + "," + Num(t_ms) + "\n";
    }
  }
  gps += "not,a,row\n";
  WriteFile(f.dir / "gps_data_99.csv", gps);

  std::string imu = "compass,accelerometer,gyroscope,timestamp\n";
  for (int i = 0; i < 5; ++i) {
    const double t = kT0 + i;
    imu += "\"[[\"\"-1450.9\"\", \"\"732.3\"\", \"\"-189.8\"\", " + Num(t) +
           "]]\",\"[[0.98, 0.01, -0.01, " + Num(t + 0.01) + "], [0.99, 0.0, 0.0, " + Num(t + 0.02) +
           "]]\",\"[[1.0, 2.0, 3.0, " + Num(t) + "]]\"," + Num(t * 1000) + "\n";
  }
  imu += "\"[[broken\",\"[]\",\"[]\"," + Num((kT0 + 6) * 1000) + "\n";
  WriteFile(f.dir / "imu_data_99.csv", imu);

  // Front video: a generated ride's, without faults (timestamps and video agree there).
  const auto& gen = Rides(11, false, 25);
  fs::create_directories(f.dir / "recordings");
  fs::path playlist;
  for (const auto& e : fs::directory_iterator(gen.rides[0] / "recordings")) {
    const std::string n = e.path().filename().string();
    if (n.find("uid_s_1000") == std::string::npos) continue;
    fs::copy_file(e.path(), f.dir / "recordings" / n);
    if (e.path().extension() == ".m3u8") playlist = f.dir / "recordings" / n;
  }
  std::ifstream in(playlist);
  std::string line, kept;
  int segments = 0;
  std::vector<fs::path> kept_segments;
  while (std::getline(in, line)) {
    if (line.rfind("#EXTINF", 0) == 0 && segments == 1) kept += "#EXT-X-DISCONTINUITY\n";
    if (!line.empty() && line[0] != '#') {
      if (segments == 2) break;  // truncated: the rest of the playlist is lost
      kept_segments.push_back(playlist.parent_path() / line);
      ++segments;
    }
    kept += line + "\n";
  }
  kept += "garbage line that names no file\n";
  in.close();
  WriteFile(playlist, kept);
  // The garbage line is taken as a segment URI (as players do) and found missing; it has no
  // EXTINF, so no frames are set aside for it.
  for (const auto& s : kept_segments) f.front_frames_kept_video += DecodedFrames(s);
  const fs::path gen_ts =
      gen.rides[0] / ("front_camera_timestamps_" + gen.Meta(0)["ride_id"].dump() + ".csv");
  fs::copy_file(gen_ts, f.dir / "front_camera_timestamps_99.csv");
  f.front_rows = CountDataLines(gen_ts);
  WriteFile(f.dir / "rear_camera_timestamps_99.csv",
            "frame_id,timestamp\n0," + Num(kT0 + 1) + "\n1," + Num(kT0 + 1.1) + "\n");
  return f;
}

TEST(RideReader, EveryKnownFaultIsCountedAndNothingCrashes) {
  TempDir tmp;
  const FaultRide f = MakeFaultRide(tmp.path());
  ImportReport report;
  const auto ride = ReadRide(f.dir, &report);
  ASSERT_TRUE(ride) << (report.errors.empty() ? "" : report.errors[0].message);
  EXPECT_TRUE(report.errors.empty());
  const auto& by = report.rejected_by_stream;
  // Control: 100 rows + 4 garbage lines.
  EXPECT_EQ(Get(by, "control.duplicate_timestamp"), 1);
  EXPECT_EQ(Get(by, "control.backward_timestamp"), 1);
  EXPECT_EQ(Get(by, "control.nan_row"), 1);
  EXPECT_EQ(Get(by, "control.malformed_row"), 4);
  EXPECT_EQ(ride->control.size(), 97u);
  EXPECT_EQ(ride->control[10].t_ns, 1709280001000000000LL);  // the ms row, read in ms
  // GPS: 30 rows + 1 garbage.
  EXPECT_EQ(Get(by, "gps.gps_sentinel"), 1);
  EXPECT_EQ(Get(by, "gps.nan_row"), 1);
  EXPECT_EQ(Get(by, "gps.gps_jump"), 1);
  EXPECT_EQ(Get(by, "gps.malformed_row"), 1);
  EXPECT_EQ(ride->gps.size(), 27u);
  EXPECT_EQ(Get(report.rows_repaired, "mixed_time_unit"), 2);  // control row 10, GPS row 15
  // IMU: one broken row; the compass values were strings.
  EXPECT_EQ(Get(by, "imu.malformed_row"), 1);
  EXPECT_EQ(ride->imu.compass.size(), 5u);
  EXPECT_EQ(ride->imu.accelerometer.size(), 10u);
  EXPECT_DOUBLE_EQ(ride->imu.compass[0].x, -1450.9);
  // Front: a truncated playlist; rear: no video at all.
  ASSERT_EQ(ride->cameras.size(), 2u);
  const CameraStream& front = ride->cameras[0];
  EXPECT_EQ(front.camera, "front");
  ASSERT_EQ(front.segments.size(), 3u);
  EXPECT_TRUE(front.segments[1].discontinuity_before);
  EXPECT_TRUE(front.segments[2].missing);
  EXPECT_EQ(front.video_frames, f.front_frames_kept_video);
  EXPECT_EQ(static_cast<int>(front.frames.size()), f.front_frames_kept_video);
  EXPECT_EQ(Get(by, "front_frames.frame_without_video"), f.front_rows - f.front_frames_kept_video);
  EXPECT_GT(f.front_rows - f.front_frames_kept_video, 0);
  EXPECT_EQ(Get(by, "rear_frames.frame_without_video"), 2);
  EXPECT_EQ(report.rows_read, 104 + 31 + 6 + f.front_rows + 2);
}

TEST(RideReader, BrokenOrMissingFilesAreReportedNotFatal) {
  TempDir tmp;
  {
    ImportReport report;
    EXPECT_FALSE(ReadRide(tmp.path() / "no_such_ride", &report));
    ASSERT_EQ(report.errors.size(), 1u);
    EXPECT_NE(report.errors[0].message.find("not a directory"), std::string::npos);
  }
  {
    const fs::path d = tmp.path() / "ride_1_20240101000000";
    WriteFile(d / "gps_data_1.csv", "latitude,longitude,timestamp\n");
    ImportReport report;
    EXPECT_FALSE(ReadRide(d, &report));
    ASSERT_EQ(report.errors.size(), 1u);
    EXPECT_NE(report.errors[0].message.find("control_data_"), std::string::npos);
  }
  {
    const fs::path d = tmp.path() / "ride_2_20240101000000";
    WriteFile(d / "control_data_2.csv", std::string("\x7f"
                                                    "ELF\0\0\x01garbage\n\xff\xfe,,,\n",
                                                    20));
    ImportReport report;
    EXPECT_FALSE(ReadRide(d, &report));
    ASSERT_EQ(report.errors.size(), 1u);
    EXPECT_NE(report.errors[0].message.find("control_data_2.csv"), std::string::npos);
  }
  {
    // Usable control, but corrupt GPS/IMU/video files: the ride is read with warnings.
    const fs::path d = tmp.path() / "ride_3_20240101000000";
    WriteFile(d / "control_data_3.csv",
              "linear,angular,rpm_1,rpm_2,rpm_3,rpm_4,timestamp\n0.5,0,1,1,1,1,1709280000.0\n"
              "0.5,0,1,1,1,1,1709280000.1\n");
    WriteFile(d / "gps_data_3.csv", "\xff\xfe garbage\n1,2\n");
    WriteFile(d / "imu_data_3.csv", "");
    WriteFile(d / "recordings/x_uid_s_1000__uid_e_video.m3u8", "not a playlist\n");
    WriteFile(d / "recordings/y_uid_s_1001__uid_e_video.m3u8", "#EXTM3U\n#EXTINF:10,\nbad.ts\n");
    WriteFile(d / "recordings/bad.ts", "this is not MPEG-TS");
    WriteFile(d / "front_camera_timestamps_3.csv", "frame_id,timestamp\n0,1709280000.0\n");
    ImportReport report;
    const auto ride = ReadRide(d, &report);
    ASSERT_TRUE(ride);
    EXPECT_EQ(ride->control.size(), 2u);
    EXPECT_TRUE(ride->gps.empty());
    EXPECT_FALSE(report.warnings.empty());
    EXPECT_EQ(Get(report.rows_repaired, "missing_segment"), 1);
  }
  EXPECT_THROW(ReadRide(tmp.path(), nullptr), std::invalid_argument);
}

TEST(RideReader, OldLayout) {
  TempDir tmp;
  const fs::path d = tmp.path() / "ride_old_20230101120000";
  std::string control = "speed,angular,rpm_1,rpm_2,rpm_3,rpm_4,timestamp\n";
  for (int i = 0; i < 50; ++i) control += "0.5,0.1,5,5,5,5," + Num(kT0 + 0.1 * i) + "\n";
  WriteFile(d / "control_20230101120000.csv", control);
  std::string gps = "latitude,longitude,timestamp\n";
  for (int i = 0; i < 5; ++i) gps += "1.3," + Num(103.8 + i * 1e-5) + "," + Num(kT0 + i) + "\n";
  WriteFile(d / "gps_streams_output.csv", gps);
  WriteFile(d / "imu_bot42.csv", "compass,accelerometer,gyroscope,timestamp\n\"[[1, 2, 3, " +
                                     Num(kT0) + "]]\",\"[]\",\"[]\"," + Num(kT0) + "\n");
  const fs::path mp4 = d / "video.mp4";
  int written = 0;
  {
    cv::VideoWriter w(mp4.string(), cv::CAP_FFMPEG, cv::VideoWriter::fourcc('m', 'p', '4', 'v'), 10,
                      cv::Size(64, 48));
    if (w.isOpened()) {
      for (; written < 12; ++written)
        w.write(cv::Mat(48, 64, CV_8UC3, cv::Scalar(written * 10, 0, 0)));
    }
  }
  ImportReport report;
  const auto ride = ReadRide(d, &report);
  ASSERT_TRUE(ride) << (report.errors.empty() ? "" : report.errors[0].message);
  EXPECT_EQ(ride->layout, RideLayout::kOld);
  EXPECT_EQ(ride->bot_id, "bot42");
  EXPECT_EQ(ride->ride_id, "old");
  EXPECT_EQ(ride->control.size(), 50u);
  EXPECT_DOUBLE_EQ(ride->control[0].linear, 0.5);
  EXPECT_EQ(ride->gps.size(), 5u);
  EXPECT_EQ(ride->imu.compass.size(), 1u);
  RecordProperty("mp4_frames_written", written);
  if (written > 0) {
    ASSERT_EQ(ride->cameras.size(), 1u);
    EXPECT_EQ(ride->cameras[0].video_frames, DecodedFrames(mp4));
    EXPECT_EQ(static_cast<int>(ride->cameras[0].frames.size()), ride->cameras[0].video_frames);
    EXPECT_EQ(ride->cameras[0].width_px, 64);
  }
}

}  // namespace
}  // namespace erz::frodobots
