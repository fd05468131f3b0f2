// What eval's map plots share (trial plots in plot.cc, track and label plots in quality.cc):
// north up, equal scale, a scale bar and a north arrow, PNGs written with a clear error.
#pragma once

#include <filesystem>
#include <opencv2/core.hpp>
#include <string>

namespace erz::eval::plot {

// The largest 1, 2 or 5 times a power of ten that is at most target_m (1 for a non-positive one).
double NiceLength(double target_m);
// "20 m", "0.5 m".
std::string FormatMetres(double m);
// A scale bar of about a fifth of span_m at the bottom left (on a white backing when asked) and
// a north arrow at the bottom right of a size_px square image drawn at px_per_m.
void DrawScaleBarAndNorth(cv::Mat& img, int size_px, double span_m, double px_per_m,
                          double font_scale, bool white_backing);
// Writes img as a PNG, creating its folder. Throws std::runtime_error("<who>: cannot write ...").
void WritePng(const std::filesystem::path& png, const cv::Mat& img, const std::string& who);

}  // namespace erz::eval::plot
