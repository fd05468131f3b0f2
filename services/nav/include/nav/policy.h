// Driving policies as the edge agent and the evaluation run them (torch-free interface).
//
// A WaypointPolicy maps what the robot sees now (its last 6 front frames, 96x96, and the goal in
// its own frame) to 8 waypoints at 3 Hz in the robot frame (x forward, y left, metres): the
// LogoNav contract of the paper. LoadLogoNavPolicy (erz_nav, libtorch builds only:
// ERZ_HAVE_TORCH) wraps a trained LogoNav checkpoint; the GPS pure-pursuit fallback needs no
// model (mission/mission.h).
//
// Frames: Frame96 turns a decoded BGR camera image into exactly what training saw (nav/
// dataset.h): cv::INTER_AREA resize of the whole image to 96x96, CHW RGB uint8. Training and
// deployment share this one function, so the pixels agree.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace erz::nav {

inline constexpr int kFrameSide96 = 96;
using Frame96Pixels = std::array<std::uint8_t, 3 * kFrameSide96 * kFrameSide96>;  // CHW RGB

// Decoded BGR (CV_8UC3; CV_8UC1 is taken as grey) -> 96x96 CHW RGB. Throws
// std::invalid_argument for an empty image or another type.
void Frame96(const cv::Mat& bgr, std::uint8_t* out_chw_rgb);
Frame96Pixels Frame96(const cv::Mat& bgr);

struct PolicyInput {
  // The context: 6 frames, oldest first, the last one the current frame, spaced about 0.3 s
  // (dataset.h's kContextSpacingS). Pointers stay valid for the call; null for a policy whose
  // needs_frames() is false.
  std::array<const Frame96Pixels*, 6> frames{};
  // The goal in the robot frame: position (metres, already clipped by the caller) and heading
  // (radians, CCW, relative to the robot's heading).
  double goal_x_m = 0, goal_y_m = 0, goal_heading_rad = 0;
};

struct Waypoint2 {
  double x_m = 0, y_m = 0;  // robot frame
  double heading_rad = 0;   // atan2(sin, cos) of the prediction
};

class WaypointPolicy {
 public:
  virtual ~WaypointPolicy() = default;
  virtual std::string name() const = 0;     // "logonav" | "gps"
  virtual std::string version() const = 0;  // the model id, "" without a model
  virtual bool needs_frames() const = 0;    // false for the GPS fallback
  // 8 waypoints, at 1/3 s steps, metres in the robot frame. Throws std::runtime_error when the
  // model produced non-finite values, std::invalid_argument for a missing frame or a
  // non-finite goal (the caller treats any exception as a failed model).
  virtual std::vector<Waypoint2> Predict(const PolicyInput& input) = 0;
};

#if defined(ERZ_HAVE_TORCH)
// Loads models/<id> of `model_store_data_dir` (nav/model_store.h layout) as a LogoNav policy on
// the CPU with `threads` intra-op threads (0 keeps libtorch's setting; the thread count is
// process-wide in libtorch). Checks the manifest (kind logonav, sha256). Throws
// std::out_of_range (unknown id) or std::invalid_argument (not a LogoNav, bad weights).
std::unique_ptr<WaypointPolicy> LoadLogoNavPolicy(const std::string& model_store_data_dir,
                                                  const std::string& model_id, int threads = 1);
#endif

}  // namespace erz::nav
