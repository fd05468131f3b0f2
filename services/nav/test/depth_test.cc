// Tests for nav/depth.h: back-projection of synthetic depth images with the simulator's camera
// convention, filtering, subsampling, and the empty source.
#include "nav/depth.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace erz::nav {
namespace {

constexpr int kW = 64, kH = 48;

// Like the simulator's front camera: principal point mid-image horizontally, horizon at 0.42 of
// the height, pixel centres at integer coordinates (GET /sim/camera).
CameraIntrinsics TestCamera() {
  CameraIntrinsics c;
  c.fx = c.fy = 40.0;
  c.cx = 0.5 * kW - 0.5;
  c.cy = 0.42 * kH - 0.5;
  c.height_m = 0.3;
  c.forward_m = 0.12;
  return c;
}

constexpr double kAll = 1e9;

TEST(DepthToPoints, FlatWallAtKnownDistance) {
  const CameraIntrinsics cam = TestCamera();
  const double d = 3.0;
  const cv::Mat depth(kH, kW, CV_32F, cv::Scalar(d));
  const auto pts = DepthToPoints(depth, cam, -kAll, kAll, 100.0, kW * kH);
  ASSERT_EQ(pts.size(), static_cast<size_t>(kW * kH));
  float y_min = 1e9f, y_max = -1e9f, z_min = 1e9f, z_max = -1e9f;
  for (const ObstaclePoint& p : pts) {
    EXPECT_NEAR(p.x, d + cam.forward_m, 1e-5);
    EXPECT_NEAR(p.weight, d * d / (cam.fx * cam.fy), 1e-7);
    y_min = std::min(y_min, p.y);
    y_max = std::max(y_max, p.y);
    z_min = std::min(z_min, p.z);
    z_max = std::max(z_max, p.z);
  }
  // Column 0 is to the left (y > 0), row 0 at the top.
  EXPECT_NEAR(y_max, d * cam.cx / cam.fx, 1e-5);
  EXPECT_NEAR(y_min, -d * (kW - 1 - cam.cx) / cam.fx, 1e-5);
  EXPECT_NEAR(y_max, -y_min, 1e-5);  // principal point mid-image: symmetric
  EXPECT_NEAR(z_max, cam.height_m + d * cam.cy / cam.fy, 1e-5);
  EXPECT_NEAR(z_min, cam.height_m - d * (kH - 1 - cam.cy) / cam.fy, 1e-5);
  EXPECT_NEAR(pts.front().y, y_max, 1e-6);
  EXPECT_NEAR(pts.front().z, z_max, 1e-6);

  // The height band keeps the rows that see the wall between 0 and 0.3 m.
  const auto band = DepthToPoints(depth, cam, 0.0, 0.3, 100.0, kW * kH);
  ASSERT_FALSE(band.empty());
  size_t rows_in_band = 0;
  for (int v = 0; v < kH; ++v) {
    const double z = cam.height_m - d * (v - cam.cy) / cam.fy;
    rows_in_band += (z >= 0.0 && z <= 0.3) ? 1 : 0;
  }
  EXPECT_EQ(band.size(), rows_in_band * kW);
  for (const ObstaclePoint& p : band) {
    EXPECT_GE(p.z, -1e-6);
    EXPECT_LE(p.z, 0.3 + 1e-6);
  }
}

TEST(DepthToPoints, GroundPixelsLandAtZeroHeight) {
  const CameraIntrinsics cam = TestCamera();
  cv::Mat depth(kH, kW, CV_32F, cv::Scalar(std::numeric_limits<float>::infinity()));  // sky
  int ground_rows = 0;
  for (int v = 0; v < kH; ++v) {
    if (v - cam.cy <= 0) continue;
    // The simulator's ground formula: depth height * f / (v + 0.5 - cy_render), and
    // cy_render = cy + 0.5.
    depth.row(v).setTo(cam.height_m * cam.fy / (v - cam.cy));
    ++ground_rows;
  }
  ASSERT_GT(ground_rows, 10);
  const auto ground = DepthToPoints(depth, cam, -0.01, 0.01, 1000.0, kW * kH);
  EXPECT_EQ(ground.size(), static_cast<size_t>(ground_rows * kW));
  for (const ObstaclePoint& p : ground) EXPECT_NEAR(p.z, 0.0, 1e-5);
  // No ground point is an obstacle in the 5-30 cm band.
  EXPECT_TRUE(DepthToPoints(depth, cam, 0.05, 0.3, 1000.0, kW * kH).empty());
}

TEST(DepthToPoints, SkipsInvalidAndDistantDepth) {
  const CameraIntrinsics cam = TestCamera();
  cv::Mat depth(2, 4, CV_32F);
  depth.at<float>(0, 0) = 0.0f;
  depth.at<float>(0, 1) = std::numeric_limits<float>::quiet_NaN();
  depth.at<float>(0, 2) = std::numeric_limits<float>::infinity();
  depth.at<float>(0, 3) = -1.0f;
  depth.at<float>(1, 0) = 2.0f;   // kept
  depth.at<float>(1, 1) = 11.0f;  // beyond max_depth_m
  depth.at<float>(1, 2) = 10.0f;  // at max_depth_m: kept
  depth.at<float>(1, 3) = 1.0f;   // kept
  const auto pts = DepthToPoints(depth, cam, -kAll, kAll, 10.0, 100);
  ASSERT_EQ(pts.size(), 3u);
  EXPECT_NEAR(pts[0].x, 2.0 + cam.forward_m, 1e-6);
  EXPECT_NEAR(pts[1].x, 10.0 + cam.forward_m, 1e-6);
  EXPECT_NEAR(pts[2].x, 1.0 + cam.forward_m, 1e-6);
  EXPECT_NEAR(pts[2].y, -1.0 * (3 - cam.cx) / cam.fx, 1e-6);
}

TEST(DepthToPoints, SubsamplingIsEvenDeterministicAndKeepsTheArea) {
  const CameraIntrinsics cam = TestCamera();
  cv::Mat depth(kH, kW, CV_32F);
  cv::randu(depth, 1.0, 5.0);
  const auto all = DepthToPoints(depth, cam, -kAll, kAll, 100.0, kW * kH);
  const auto a = DepthToPoints(depth, cam, -kAll, kAll, 100.0, 500);
  const auto b = DepthToPoints(depth, cam, -kAll, kAll, 100.0, 500);
  ASSERT_EQ(all.size(), static_cast<size_t>(kW * kH));
  ASSERT_EQ(a.size(), 500u);
  ASSERT_EQ(b.size(), a.size());
  double area_all = 0, area_a = 0;
  for (const auto& p : all) area_all += p.weight;
  const double scale = static_cast<double>(all.size()) / a.size();
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].x, b[i].x);
    EXPECT_EQ(a[i].y, b[i].y);
    const ObstaclePoint& src = all[i * all.size() / a.size()];  // evenly spaced, in order
    EXPECT_EQ(a[i].x, src.x);
    EXPECT_EQ(a[i].z, src.z);
    EXPECT_NEAR(a[i].weight, src.weight * scale, 1e-6 * a[i].weight);
    area_a += a[i].weight;
  }
  EXPECT_NEAR(area_a, area_all, 0.05 * area_all);  // same total area, within sampling noise
  // Spread over the image: the first and the last rows are both represented.
  EXPECT_GT(a.front().z, a.back().z + 1.0);
}

TEST(DepthToPoints, RejectsBadInput) {
  const CameraIntrinsics cam = TestCamera();
  const cv::Mat ok(4, 4, CV_32F, cv::Scalar(1.0));
  EXPECT_THROW(DepthToPoints(cv::Mat(), cam, 0, 1, 10, 10), std::invalid_argument);
  EXPECT_THROW(DepthToPoints(cv::Mat(4, 4, CV_64F, cv::Scalar(1.0)), cam, 0, 1, 10, 10),
               std::invalid_argument);
  EXPECT_THROW(DepthToPoints(cv::Mat(4, 4, CV_32FC3), cam, 0, 1, 10, 10), std::invalid_argument);
  EXPECT_THROW(DepthToPoints(cv::Mat(4, 4, CV_16U), cam, 0, 1, 10, 10), std::invalid_argument);
  CameraIntrinsics bad = cam;
  bad.fx = 0;
  EXPECT_THROW(DepthToPoints(ok, bad, 0, 1, 10, 10), std::invalid_argument);
  bad = cam;
  bad.fy = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(DepthToPoints(ok, bad, 0, 1, 10, 10), std::invalid_argument);
  EXPECT_THROW(DepthToPoints(ok, cam, 1, 0, 10, 10), std::invalid_argument);
  EXPECT_THROW(DepthToPoints(ok, cam, 0, 1, 0, 10), std::invalid_argument);
  EXPECT_THROW(DepthToPoints(ok, cam, 0, 1, 10, 0), std::invalid_argument);
}

TEST(NoDepth, HasNoPoints) {
  const auto source = NoDepth();
  EXPECT_EQ(source->name(), "none");
  EXPECT_FALSE(source->PointsAt("episode-1", 1.7e9).has_value());
}

}  // namespace
}  // namespace erz::nav
