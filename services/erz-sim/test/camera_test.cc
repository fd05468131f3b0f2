// Tests for the camera: pinhole geometry of obstacles and ground, depth image, sky, distinct
// appearance of scene classes, sizes, rear view, visible ego-motion and concurrent rendering.
#include "sim/camera.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <numbers>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <thread>

namespace erz::sim {
namespace {

double FocalPx(const CameraOptions& o) {
  return 0.5 * o.width_px / std::tan(0.5 * o.hfov_deg * std::numbers::pi / 180);
}

nlohmann::json EmptyWorldJson() {
  return {{"format", "erz-sim-world"},
          {"version", 1},
          {"seed", 1},
          {"options", {{"size_m", 120}, {"raster_m_per_px", 0.1}}},
          {"anchor", {{"lat_deg", 37.8719}, {"lon_deg", -122.2585}, {"alt_m", 90}}}};
}

// A path straight ahead of the origin (east), a building to the left, a pedestrian ahead right.
World SceneWorld() {
  nlohmann::json j = EmptyWorldJson();
  j["nodes"] = {{-10, 0}, {50, 0}};
  j["edges"] = {{{"a", 0}, {"b", 1}, {"width_m", 3.0}}};
  j["buildings"] = {{{"footprint", {{10, 6}, {30, 6}, {30, 20}, {10, 20}}},
                     {"height_m", 10},
                     {"color_bgr", {60, 70, 150}}}};
  // The walk line starts at (-10, 1), crosses to (-10, -1) and heads east 1 m right of the
  // centre line, so 20 m along it the pedestrian stands at (8, -1).
  j["pedestrians"] = {{{"loop", {0, 1}},
                       {"speed_mps", 1.0},
                       {"phase_m", 20.0},
                       {"radius_m", 0.3},
                       {"height_m", 1.7},
                       {"color_bgr", {200, 80, 30}}}};
  return World::FromJson(j);
}

cv::Vec3d MeanAround(const cv::Mat& bgr, double u, double v) {
  const cv::Rect r(static_cast<int>(u) - 1, static_cast<int>(v) - 1, 3, 3);
  const cv::Scalar m = cv::mean(bgr(r & cv::Rect(0, 0, bgr.cols, bgr.rows)));
  return {m[0], m[1], m[2]};
}

TEST(CameraTest, PoleAheadHasPinholeHeightAndDepth) {
  for (double d : {4.0, 10.0}) {
    nlohmann::json j = EmptyWorldJson();
    CameraOptions o;
    o.width_px = 640;
    o.height_px = 360;
    const double pole_h = 2.0, r = 0.05;  // short enough to fit the frame at 4 m
    j["props"] = {{{"kind", "pole"},
                   {"center", {o.forward_m + d, 0.0}},
                   {"radius_m", r},
                   {"height_m", pole_h}}};
    const World w = World::FromJson(j);
    const Camera cam(w, o);
    const CameraFrame f = cam.Render(Pose2{0, 0, 0}, 0);
    const double focal = FocalPx(o), cy = o.horizon_frac * o.height_px, s = d - r;
    // Rows of the centre column whose depth is the pole's.
    int rows = 0, first = -1;
    const int u = o.width_px / 2;
    for (int v = 0; v < o.height_px; ++v) {
      if (std::abs(f.depth_m.at<float>(v, u) - s) < 0.05) {
        ++rows;
        if (first < 0) first = v;
      }
    }
    EXPECT_NEAR(rows, pole_h * focal / s, 2.0) << "d = " << d;
    EXPECT_NEAR(first, cy - (pole_h - o.height_m) * focal / s, 2.0);
    EXPECT_NEAR(f.depth_m.at<float>(static_cast<int>(cy - 5), u), s, 0.02);
    // Centred: the pole's columns are symmetric about the principal point.
    int lo = o.width_px, hi = -1;
    for (int x = 0; x < o.width_px; ++x) {
      if (std::abs(f.depth_m.at<float>(static_cast<int>(cy - 5), x) - s) < 0.1)
        lo = std::min(lo, x), hi = std::max(hi, x);
    }
    ASSERT_GE(hi, lo);
    EXPECT_NEAR(0.5 * (lo + hi + 1), 0.5 * o.width_px, 1.0);
    // Pole pixels are grey, unlike the sky beside them.
    const cv::Vec3b pole = f.bgr.at<cv::Vec3b>(static_cast<int>(cy - 5), u);
    EXPECT_LT(std::abs(pole[0] - pole[2]), 25);
  }
}

TEST(CameraTest, GroundDepthFollowsThePinholeAndSkyIsInfinite) {
  nlohmann::json j = EmptyWorldJson();
  j["options"]["size_m"] = 400;  // the boundary hedge is beyond the camera's range
  j["options"]["raster_m_per_px"] = 0.4;
  const World w = World::FromJson(j);
  CameraOptions o;
  const Camera cam(w, o);
  const CameraFrame f = cam.Render(Pose2{0, 0, 0.7}, 0);
  ASSERT_EQ(f.depth_m.type(), CV_32F);
  const double focal = FocalPx(o), cy = o.horizon_frac * o.height_px;
  for (int v = static_cast<int>(cy) + 2; v < o.height_px; v += 7) {
    const double want = o.height_m * focal / (v + 0.5 - cy);
    for (int u : {0, o.width_px / 3, o.width_px - 1}) {
      EXPECT_NEAR(f.depth_m.at<float>(v, u), want, 1e-4 * want) << v;
    }
  }
  for (int v = 0; v + 0.5 < cy; ++v) {
    EXPECT_TRUE(std::isinf(f.depth_m.at<float>(v, 10)));
  }
  // Sky is bluer at the top than at the horizon.
  const cv::Vec3b top = f.bgr.at<cv::Vec3b>(0, 10),
                  low = f.bgr.at<cv::Vec3b>(static_cast<int>(cy) - 1, 10);
  EXPECT_GT(top[0] - top[2], low[0] - low[2]);
  // No depth when it is not wanted.
  EXPECT_TRUE(cam.Render(Pose2{}, 0, false).depth_m.empty());
}

TEST(CameraTest, PathGrassBuildingAndPedestrianLookDifferent) {
  const World w = SceneWorld();
  CameraOptions o;
  o.width_px = 640;
  o.height_px = 360;
  const Camera cam(w, o);
  const CameraFrame f = cam.Render(Pose2{0, 0, 0}, 0);
  const double focal = FocalPx(o), cx = 0.5 * o.width_px, cy = o.horizon_frac * o.height_px,
               h = o.height_m;
  auto ground_px = [&](double x, double y, double* u, double* v) {
    const double z = x - o.forward_m;
    *u = cx - focal * y / z;
    *v = cy + h * focal / z;
  };
  double u, v;
  ground_px(3.0, 0.0, &u, &v);
  const cv::Vec3d path = MeanAround(f.bgr, u, v);
  ground_px(4.0, -3.5, &u, &v);
  const cv::Vec3d grass = MeanAround(f.bgr, u, v);
  const double bz = 20 - o.forward_m;
  const cv::Vec3d building = MeanAround(f.bgr, cx - focal * 6 / bz, cy - (0.6 - h) * focal / bz);
  EXPECT_NEAR(f.depth_m.at<float>(static_cast<int>(cy - (0.6 - h) * focal / bz),
                                  static_cast<int>(cx - focal * 6 / bz)),
              bz, 0.3);
  const double pz = 8 - 0.3 - o.forward_m;
  const double pu = cx + focal * 1.0 / pz, pv = cy - (1.1 - h) * focal / pz;
  const cv::Vec3d ped = MeanAround(f.bgr, pu, pv);
  EXPECT_NEAR(f.depth_m.at<float>(static_cast<int>(pv), static_cast<int>(pu)), pz, 0.1);
  const std::vector<std::pair<const char*, cv::Vec3d>> classes = {
      {"path", path}, {"grass", grass}, {"building", building}, {"pedestrian", ped}};
  for (size_t a = 0; a < classes.size(); ++a) {
    for (size_t b = a + 1; b < classes.size(); ++b) {
      EXPECT_GT(cv::norm(classes[a].second - classes[b].second), 40.0)
          << classes[a].first << " " << classes[a].second << " vs " << classes[b].first << " "
          << classes[b].second;
    }
  }
  // Grass is green, the path is not.
  EXPECT_GT(grass[1], grass[0] + 20);
  EXPECT_GT(grass[1], grass[2] + 10);
  EXPECT_LT(std::abs(path[1] - path[0]), 30);
  cv::imwrite((std::filesystem::temp_directory_path() / "erz_camera_scene.png").string(), f.bgr);
}

TEST(CameraTest, OtherRoversAreOrangeBoxesWithDepth) {
  const World w = World::FromJson(EmptyWorldJson());
  CameraOptions o;
  o.width_px = 640;
  o.height_px = 360;
  const Camera cam(w, o);
  // Another rover 1 m ahead, broadside: its near face (half its width away) is 0.73 m from the
  // lens, its far edge 1.03 m.
  const std::vector<Pose2> others = {Pose2{1.0, 0.0, std::numbers::pi / 2}};
  const CameraFrame f = cam.Render(Pose2{0, 0, 0}, 0, true, &others);
  const CameraFrame bare = cam.Render(Pose2{0, 0, 0}, 0, true);
  const double focal = FocalPx(o), cy = o.horizon_frac * o.height_px;
  const double near_m = 1.0 - 0.5 * kRoverBodyWidthM - o.forward_m;
  const double far_m = near_m + kRoverBodyWidthM;
  const int u = o.width_px / 2;
  int face_rows = 0, lid_rows = 0;
  for (int v = 0; v < o.height_px; ++v) {
    const float d = f.depth_m.at<float>(v, u);
    if (!(d < bare.depth_m.at<float>(v, u) - 1e-4)) continue;  // not the rover
    if (std::abs(d - near_m) < 0.01) ++face_rows;
    if (d > near_m + 0.01 && d < far_m + 0.01) {
      ++lid_rows;
      // The lid is seen from above: its depth is where the row's ray falls to its height.
      EXPECT_NEAR(d, (o.height_m - kRoverBodyHeightM) * focal / (v + 0.5 - cy), 0.01) << v;
    }
  }
  EXPECT_NEAR(face_rows, kRoverBodyHeightM * focal / near_m, 2.0);
  EXPECT_NEAR(lid_rows, (o.height_m - kRoverBodyHeightM) * focal * (1 / near_m - 1 / far_m), 1.5);
  // Its columns at mid height span its length, centred.
  const int v_mid = static_cast<int>(cy + (o.height_m - 0.15) * focal / near_m);
  int lo = o.width_px, hi = -1;
  for (int x = 0; x < o.width_px; ++x) {
    if (std::abs(f.depth_m.at<float>(v_mid, x) - near_m) < 0.01)
      lo = std::min(lo, x), hi = std::max(hi, x);
  }
  EXPECT_NEAR(hi - lo + 1, kRoverBodyLengthM * focal / near_m, 2.0);
  EXPECT_NEAR(0.5 * (lo + hi + 1), 0.5 * o.width_px, 1.0);
  const cv::Vec3b body = f.bgr.at<cv::Vec3b>(v_mid, u);
  EXPECT_GT(body[2], 150) << "orange: strong red";
  EXPECT_LT(body[0], 60) << "orange: little blue";
  // Without other rovers that spot is ground, farther away.
  EXPECT_GT(bare.depth_m.at<float>(v_mid, u), 1.3);
}

TEST(CameraTest, RendersBothSizesAndRearDiffers) {
  const World w = SceneWorld();
  for (auto [width, height] : {std::pair{1024, 576}, std::pair{160, 120}}) {
    CameraOptions o;
    o.width_px = width;
    o.height_px = height;
    const Camera front(w, o);
    o.yaw_offset_rad = std::numbers::pi;
    const Camera rear(w, o);
    const CameraFrame a = front.Render(Pose2{0, 0, 0}, 0);
    const CameraFrame b = rear.Render(Pose2{0, 0, 0}, 0);
    EXPECT_EQ(a.bgr.size(), cv::Size(width, height));
    EXPECT_EQ(a.depth_m.size(), cv::Size(width, height));
    EXPECT_EQ(a.bgr.type(), CV_8UC3);
    EXPECT_EQ(b.bgr.size(), cv::Size(width, height));
    EXPECT_GT(cv::norm(a.bgr, b.bgr, cv::NORM_L1) / (width * height), 5.0);
  }
}

TEST(CameraTest, SmallForwardMotionChangesTheGroundImage) {
  const World w = World::Generate(
      5,
      WorldOptions{
          .size_m = 120, .buildings = 2, .trees = 10, .poles = 5, .benches = 3, .pedestrians = 0});
  const Camera cam(w, CameraOptions{});
  const Pose2 p = w.StartPose(0);
  const CameraFrame a = cam.Render(p, 0, false);
  const CameraFrame b = cam.Render(p * Pose2{0.05, 0, 0}, 0, false);
  const cv::Rect lower(0, a.bgr.rows * 3 / 4, a.bgr.cols, a.bgr.rows / 4);
  cv::Mat ga, gb, diff;
  cv::cvtColor(a.bgr(lower), ga, cv::COLOR_BGR2GRAY);
  cv::cvtColor(b.bgr(lower), gb, cv::COLOR_BGR2GRAY);
  cv::absdiff(ga, gb, diff);
  EXPECT_GT(cv::mean(diff)[0], 3.0) << "5 cm of motion should be visible near the rover";
  // Texture: the lower image is not flat.
  cv::Scalar mean, stddev;
  cv::meanStdDev(ga, mean, stddev);
  EXPECT_GT(stddev[0], 8.0);
}

TEST(CameraTest, ConcurrentRendersAgree) {
  const World w = SceneWorld();
  const Camera cam(w, CameraOptions{});
  CameraFrame a, b;
  std::thread t1([&] { a = cam.Render(Pose2{1, 0.5, 0.2}, 3.0); });
  std::thread t2([&] { b = cam.Render(Pose2{1, 0.5, 0.2}, 3.0); });
  t1.join();
  t2.join();
  EXPECT_EQ(cv::norm(a.bgr, b.bgr, cv::NORM_INF), 0.0);
}

TEST(CameraTest, SampleFrameOfAGeneratedWorld) {
  const World w = World::Generate(7);
  CameraOptions o;
  o.width_px = 1024;
  o.height_px = 576;
  const Camera cam(w, o);
  const CameraFrame f = cam.Render(w.StartPose(0), 0);
  const auto dir = std::filesystem::temp_directory_path();
  cv::imwrite((dir / "erz_camera_front.png").string(), f.bgr);
  cv::Mat depth_vis;
  cv::Mat clipped = cv::min(f.depth_m, 40.0);
  clipped.convertTo(depth_vis, CV_8U, 255.0 / 40.0);
  cv::imwrite((dir / "erz_camera_depth.png").string(), depth_vis);
  // Not a blank frame: several distinct colours.
  cv::Scalar mean, stddev;
  cv::meanStdDev(f.bgr, mean, stddev);
  EXPECT_GT(stddev[0] + stddev[1] + stddev[2], 30.0);
}

}  // namespace
}  // namespace erz::sim
