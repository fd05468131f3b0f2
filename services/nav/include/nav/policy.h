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
#include <cstddef>
#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace erz::nav {

inline constexpr int kFrameSide96 = 96;
inline constexpr std::size_t kContextFrameCount = 6;  // PolicyInput::frames
using Frame96Pixels = std::array<std::uint8_t, 3 * kFrameSide96 * kFrameSide96>;  // CHW RGB

// Decoded BGR (CV_8UC3; CV_8UC1 is taken as grey) -> 96x96 CHW RGB. Throws
// std::invalid_argument for an empty image or another type.
void Frame96(const cv::Mat& bgr, std::uint8_t* out_chw_rgb);
Frame96Pixels Frame96(const cv::Mat& bgr);

struct PolicyInput {
  // The context: 6 frames, oldest first, the last one the current frame, spaced about 0.3 s
  // (dataset.h's kContextSpacingS). Pointers stay valid for the call; null for a policy whose
  // needs_frames() is false.
  std::array<const Frame96Pixels*, kContextFrameCount> frames{};
  // The goal in the robot frame: position (metres, already clipped by the caller) and heading
  // (radians, CCW, relative to the robot's heading).
  double goal_x_m = 0, goal_y_m = 0, goal_heading_rad = 0;
};

struct Waypoint2 {
  double x_m = 0, y_m = 0;  // robot frame
  double heading_rad = 0;   // atan2(sin, cos) of the prediction
};

// How often a policy with a per-frame cache (LogoNav) encoded a frame and how often it reused
// one, since it was loaded (counts of frame encodings, both roles together).
struct FrameCacheStats {
  std::uint64_t encoded = 0, reused = 0;
  std::size_t entries = 0;  // frames held now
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
  // A frame that later contexts will probably hold (the newest one, on every control tick): a
  // policy may do its per-frame work now, so that Predict has less to do. Never changes what
  // Predict returns. Throws like Predict on a model failure.
  virtual void Prefetch(const Frame96Pixels& /*frame*/) {}
  // Forgets what it kept between calls (a new mission starts from nothing).
  virtual void Reset() {}
  virtual FrameCacheStats cache_stats() const { return {}; }
};

#if defined(ERZ_HAVE_TORCH)
struct LogoNavPolicyOptions {
  // Intra-op threads (0 keeps libtorch's setting; the thread count is process-wide in libtorch).
  int threads = 1;
  // Per-frame cache: each frame's encoding (LogoNavNetImpl::FrameTokens, per role) is computed
  // once and reused while the frame stays in the context, found by its pixels (a memcmp, so a
  // reused buffer, a dropped or repeated frame or a gap cannot hand back another frame's
  // features). The last kFrameCacheEntries frames are kept. Off: every Predict encodes all six
  // frames in one batch (LogoNavNet::forward), the reference the cached path is tested against.
  bool cache_frames = true;
  // One pass on zero inputs at load (first-call allocations and kernel selection), not counted
  // in cache_stats.
  bool warm_up = true;
};
inline constexpr std::size_t kFrameCacheEntries = 24;  // 2.4 s at 10 Hz; a context spans 1.5 s

// Loads models/<id> of `model_store_data_dir` (nav/model_store.h layout) as a LogoNav policy on
// the CPU, in inference mode (no autograd). Checks the manifest (kind logonav, sha256). Throws
// std::out_of_range (unknown id) or std::invalid_argument (not a LogoNav, bad weights, threads
// < 0).
std::unique_ptr<WaypointPolicy> LoadLogoNavPolicy(const std::string& model_store_data_dir,
                                                  const std::string& model_id,
                                                  const LogoNavPolicyOptions& options);
std::unique_ptr<WaypointPolicy> LoadLogoNavPolicy(const std::string& model_store_data_dir,
                                                  const std::string& model_id, int threads = 1);
#endif

}  // namespace erz::nav
