// The one 96x96 conversion of camera frames that training and deployment share (nav/policy.h).
// Torch-free: part of erz_nav_core, so the edge agent's mission code uses it without libtorch.
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

#include "nav/policy.h"

namespace erz::nav {

void Frame96(const cv::Mat& bgr, std::uint8_t* out_chw_rgb) {
  if (bgr.empty()) throw std::invalid_argument("Frame96: empty image");
  if (bgr.type() != CV_8UC3 && bgr.type() != CV_8UC1) {
    throw std::invalid_argument(
        "Frame96: expected an 8-bit BGR (CV_8UC3) or grey (CV_8UC1) image, "
        "got OpenCV type " +
        std::to_string(bgr.type()));
  }
  if (out_chw_rgb == nullptr) throw std::invalid_argument("Frame96: null output buffer");
  cv::Mat small;
  cv::resize(bgr, small, cv::Size(kFrameSide96, kFrameSide96), 0, 0, cv::INTER_AREA);
  constexpr int kPlane = kFrameSide96 * kFrameSide96;
  if (small.type() == CV_8UC1) {
    for (int y = 0; y < kFrameSide96; ++y) {
      const auto* row = small.ptr<std::uint8_t>(y);
      for (int x = 0; x < kFrameSide96; ++x) {
        const int i = y * kFrameSide96 + x;
        out_chw_rgb[i] = out_chw_rgb[kPlane + i] = out_chw_rgb[2 * kPlane + i] = row[x];
      }
    }
    return;
  }
  for (int y = 0; y < kFrameSide96; ++y) {
    const auto* row = small.ptr<cv::Vec3b>(y);
    for (int x = 0; x < kFrameSide96; ++x) {
      const int i = y * kFrameSide96 + x;
      out_chw_rgb[i] = row[x][2];               // R
      out_chw_rgb[kPlane + i] = row[x][1];      // G
      out_chw_rgb[2 * kPlane + i] = row[x][0];  // B
    }
  }
}

Frame96Pixels Frame96(const cv::Mat& bgr) {
  Frame96Pixels out;
  Frame96(bgr, out.data());
  return out;
}

}  // namespace erz::nav
