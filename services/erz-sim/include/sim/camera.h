// Renders camera frames of the world from a rover's pose: pinhole perspective with a wide
// horizontal field of view, the ground plane texture-mapped by homography, and vertical
// obstacles (buildings, trees, poles, benches, pedestrians, other rovers) drawn column by column
// with a depth test. Also produces the matching metric depth image, which is simulator-only
// ground truth.
#pragma once

#include <vector>

#include <opencv2/core.hpp>

#include "common/se2.h"
#include "sim/world.h"

namespace erz::sim {

struct CameraOptions {
  int width_px = 320;
  int height_px = 180;
  double hfov_deg = 110.0;     // ERZ front camera is wide-angle
  double height_m = 0.30;      // lens height above ground
  double forward_m = 0.12;     // lens ahead of the rover's centre
  double yaw_offset_rad = 0;   // 0 front, pi rear
  double horizon_frac = 0.42;  // image row of the horizon as a fraction of the height
  double max_range_m = 80.0;   // beyond this, haze
};

// Geometry: focal length f = (width / 2) / tan(hfov / 2) pixels, principal point
// (width / 2, horizon_frac * height); pixel (u, v) has its centre at (u + 0.5, v + 0.5). The
// optical axis is horizontal, so the horizon is the row through the principal point, vertical
// edges stay vertical, and the ground seen at row v lies at depth height_m * f / (v + 0.5 - cy).
struct CameraFrame {
  cv::Mat bgr;      // CV_8UC3
  cv::Mat depth_m;  // CV_32F, metres along the optical axis; +inf for sky. Simulator-only truth.
};

// Other rovers appear as boxes of the ERZ's size, centred on their poses, long side along their
// heading, in a bright orange that nothing else in the world has.
inline constexpr double kRoverBodyLengthM = 0.35;
inline constexpr double kRoverBodyWidthM = 0.30;
inline constexpr double kRoverBodyHeightM = 0.25;

class Camera {
 public:
  Camera(const World& world, CameraOptions options);
  // Renders the view from `rover_pose` at simulated time t_s (for pedestrians). Thread-safe.
  // With want_depth false the depth image is left empty (faster). `other_rovers`, when given,
  // are drawn as rover boxes (with depth); the viewing rover itself must not be among them.
  CameraFrame Render(const Pose2& rover_pose, double t_s, bool want_depth = true,
                     const std::vector<Pose2>* other_rovers = nullptr) const;
  const CameraOptions& options() const { return options_; }

 private:
  const World& world_;
  CameraOptions options_;
  std::vector<cv::Mat> detail_levels_;  // periodic fine-grain tile (CV_32F) for near ground
};

}  // namespace erz::sim
