// eval's shared plot parts (plot_parts.h).
#include "plot_parts.h"

#include <cmath>
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <system_error>

namespace erz::eval::plot {

double NiceLength(double target_m) {
  if (!(target_m > 0)) return 1;
  const double p = std::pow(10.0, std::floor(std::log10(target_m)));
  for (double m : {5.0, 2.0, 1.0}) {
    if (m * p <= target_m) return m * p;
  }
  return p;
}

std::string FormatMetres(double m) {
  char buf[32];
  if (m >= 1) {
    std::snprintf(buf, sizeof buf, "%.0f m", m);
  } else {
    std::snprintf(buf, sizeof buf, "%.2g m", m);
  }
  return buf;
}

void DrawScaleBarAndNorth(cv::Mat& img, int size_px, double span_m, double px_per_m,
                          double font_scale, bool white_backing) {
  const cv::Scalar kBlack(0, 0, 0), kWhite(255, 255, 255);
  constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
  const double bar_m = NiceLength(span_m / 5.0);
  const int bar_px = static_cast<int>(std::lround(bar_m * px_per_m));
  const int bx = 20, by = size_px - 25;
  if (white_backing) {
    cv::rectangle(img, {bx - 8, by - 18}, {bx + bar_px + 70, by + 12}, kWhite, cv::FILLED);
  }
  cv::line(img, {bx, by}, {bx + bar_px, by}, kBlack, 2);
  cv::line(img, {bx, by - 6}, {bx, by + 6}, kBlack, 2);
  cv::line(img, {bx + bar_px, by - 6}, {bx + bar_px, by + 6}, kBlack, 2);
  cv::putText(img, FormatMetres(bar_m), {bx + bar_px + 10, by + 5}, kFont, font_scale, kBlack, 1,
              cv::LINE_AA);
  cv::arrowedLine(img, {size_px - 30, size_px - 20}, {size_px - 30, size_px - 60}, kBlack, 2,
                  cv::LINE_AA, 0, 0.3);
  cv::putText(img, "N", {size_px - 36, size_px - 66}, kFont, font_scale, kBlack, 1, cv::LINE_AA);
}

void WritePng(const std::filesystem::path& png, const cv::Mat& img, const std::string& who) {
  std::error_code ec;
  if (png.has_parent_path()) std::filesystem::create_directories(png.parent_path(), ec);
  bool ok = false;
  try {
    ok = cv::imwrite(png.string(), img);
  } catch (const cv::Exception& e) {
    throw std::runtime_error(who + ": cannot write " + png.string() + ": " + e.what());
  }
  if (!ok) throw std::runtime_error(who + ": cannot write " + png.string());
}

}  // namespace erz::eval::plot
