// Where MBRA's collision term gets its obstacle points: a depth source gives, for a frame of an
// episode, points in the robot frame (x forward, y left, z up from the ground) with an area
// weight each. For real rides there is none (the term is off) unless a depth model is loaded;
// for simulated rides the simulator's depth images stand in for a depth network (training-time
// supervision of the relabeler only; nothing of it reaches the policy's inputs or the labels'
// scoring).
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace erz::nav {

struct ObstaclePoint {
  float x = 0, y = 0, z = 0;  // m, robot frame at the frame's time
  float weight = 0;           // area weight (m^2 the pixel covers at its depth)
};

// A pinhole camera whose optical axis is horizontal and points along the robot's x axis (the
// front camera). Pixel convention: the one of the simulator's GET /sim/camera, pixel centres at
// integer coordinates, so pixel (u, v) (column u, row v) is centred at (u, v) and an image W
// pixels wide with its principal point in the middle has cx = W / 2 - 0.5. (The renderer's
// internal "(u + 0.5 - W / 2)" is the same ray.)
struct CameraIntrinsics {
  double fx = 0, fy = 0, cx = 0, cy = 0;  // pixels
  double height_m = 0.2;                  // lens height above the ground
  double forward_m = 0.0;                 // lens ahead of the robot's origin
};

// Back-projects a metric depth image (CV_32F, one channel, metres along the horizontal optical
// axis; 0, negative, inf or NaN = no return). Pixel (u, v) with depth d becomes the point
//   x = forward_m + d,  y = -d (u - cx) / fx  (left positive),  z = height_m - d (v - cy) / fy
// (z up from the ground) with area weight (d / fx) (d / fy). Points are kept when
// z_min_m <= z <= z_max_m and d <= max_depth_m, in row-major pixel order; when more than max_points
// remain, max_points of them are taken evenly (index floor(i n / max_points), deterministic) and
// each kept weight is multiplied by n / max_points so that the total area (and so the collision
// term's scale) does not depend on the subsampling. Throws std::invalid_argument for an empty,
// multi-channel or non-CV_32F image, non-positive or non-finite focal lengths, z_min_m > z_max_m, a
// non-positive max_depth_m or a non-positive max_points.
std::vector<ObstaclePoint> DepthToPoints(const cv::Mat& depth_m, const CameraIntrinsics& camera,
                                         double z_min_m, double z_max_m, double max_depth_m,
                                         int max_points);

class DepthSource {
 public:
  virtual ~DepthSource() = default;
  // Points for the frame at t_unix_s of the episode; nullopt when this source has none for it.
  virtual std::optional<std::vector<ObstaclePoint>> PointsAt(const std::string& episode_id,
                                                             double t_unix_s) = 0;
  virtual std::string name() const = 0;  // recorded in the manifest ("none", ...)
};

// The source with no points (PointsAt always answers nullopt), name "none": the collision term
// is off.
std::unique_ptr<DepthSource> NoDepth();

}  // namespace erz::nav
