// Depth sources for MBRA's collision term (nav/depth.h): pinhole back-projection of a metric
// depth image and the empty source.
#include "nav/depth.h"

#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>

namespace erz::nav {
namespace {

class NoDepthSource final : public DepthSource {
 public:
  std::optional<std::vector<ObstaclePoint>> PointsAt(const std::string& /*episode_id*/,
                                                     double /*t_unix_s*/) override {
    return std::nullopt;
  }
  std::string name() const override { return "none"; }
};

}  // namespace

std::vector<ObstaclePoint> DepthToPoints(const cv::Mat& depth_m, const CameraIntrinsics& camera,
                                         double z_min_m, double z_max_m, double max_depth_m,
                                         int max_points) {
  if (depth_m.empty()) throw std::invalid_argument("DepthToPoints: empty depth image");
  if (depth_m.type() != CV_32FC1) {
    throw std::invalid_argument(
        "DepthToPoints: depth image must be CV_32F with one channel, got "
        "type " +
        std::to_string(depth_m.type()));
  }
  if (!(std::isfinite(camera.fx) && camera.fx > 0 && std::isfinite(camera.fy) && camera.fy > 0)) {
    throw std::invalid_argument("DepthToPoints: focal lengths must be positive, got fx = " +
                                std::to_string(camera.fx) + ", fy = " + std::to_string(camera.fy));
  }
  if (!(z_min_m <= z_max_m)) {
    throw std::invalid_argument("DepthToPoints: z_min_m must not exceed z_max_m");
  }
  if (!(max_depth_m > 0)) throw std::invalid_argument("DepthToPoints: max_depth_m must be > 0");
  if (max_points <= 0) throw std::invalid_argument("DepthToPoints: max_points must be > 0");

  std::vector<ObstaclePoint> points;
  for (int v = 0; v < depth_m.rows; ++v) {
    const float* row = depth_m.ptr<float>(v);
    const double down_per_m = (v - camera.cy) / camera.fy;  // metres below the lens per metre
    for (int u = 0; u < depth_m.cols; ++u) {
      const double d = row[u];
      if (!(d > 0) || !std::isfinite(d) || d > max_depth_m) continue;  // NaN fails d > 0
      const double z = camera.height_m - d * down_per_m;
      if (z < z_min_m || z > z_max_m) continue;
      ObstaclePoint p;
      p.x = static_cast<float>(camera.forward_m + d);
      p.y = static_cast<float>(-d * (u - camera.cx) / camera.fx);
      p.z = static_cast<float>(z);
      p.weight = static_cast<float>((d / camera.fx) * (d / camera.fy));
      points.push_back(p);
    }
  }
  const auto n = static_cast<int64_t>(points.size());
  if (n <= max_points) return points;

  // Even, deterministic subsampling; weights scaled so the total area is kept.
  const float scale = static_cast<float>(static_cast<double>(n) / max_points);
  std::vector<ObstaclePoint> kept;
  kept.reserve(static_cast<size_t>(max_points));
  for (int64_t i = 0; i < max_points; ++i) {
    ObstaclePoint p = points[static_cast<size_t>(i * n / max_points)];
    p.weight *= scale;
    kept.push_back(p);
  }
  return kept;
}

std::unique_ptr<DepthSource> NoDepth() { return std::make_unique<NoDepthSource>(); }

}  // namespace erz::nav
