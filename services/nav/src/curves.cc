// Loss curves to JSON and PNG (curves.h).
#include "curves.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "nav/model_store.h"

namespace erz::nav::internal {
namespace {

using nlohmann::json;

json Series(const std::vector<CurvePoint>& points) {
  json steps = json::array(), losses = json::array();
  for (const CurvePoint& p : points) {
    steps.push_back(p.step);
    // JSON has no NaN or infinity: a diverged loss is written as null.
    losses.push_back(std::isfinite(p.loss) ? json(p.loss) : json(nullptr));
  }
  return {{"step", steps}, {"loss", losses}};
}

std::vector<CurvePoint> ParseSeries(const json& j, const char* name) {
  const auto bad = [&](const std::string& why) {
    return std::invalid_argument(std::string("curves: '") + name + "' " + why);
  };
  if (!j.contains(name)) return {};
  const json& s = j.at(name);
  if (!s.is_object() || !s.contains("step") || !s.contains("loss") || !s["step"].is_array() ||
      !s["loss"].is_array()) {
    throw bad("must be {\"step\": [...], \"loss\": [...]}");
  }
  if (s["step"].size() != s["loss"].size()) throw bad("has columns of different lengths");
  std::vector<CurvePoint> out;
  for (std::size_t i = 0; i < s["step"].size(); ++i) {
    const json& step = s["step"][i];
    const json& loss = s["loss"][i];
    if (!step.is_number_integer()) throw bad("has a non-integer step");
    if (!loss.is_number() && !loss.is_null()) throw bad("has a non-numeric loss");
    out.push_back({step.get<std::int64_t>(),
                   loss.is_null() ? std::numeric_limits<double>::quiet_NaN() : loss.get<double>()});
  }
  return out;
}

std::string TickLabel(double v) {
  char buf[32];
  if (v != 0 && (std::abs(v) >= 1e4 || std::abs(v) < 1e-2)) {
    std::snprintf(buf, sizeof buf, "%.0e", v);
  } else {
    std::snprintf(buf, sizeof buf, "%.3g", v);
  }
  return buf;
}

// "Nice" tick values covering [lo, hi]: steps of 1, 2 or 5 times a power of ten.
std::vector<double> LinearTicks(double lo, double hi, int target = 6) {
  const double span = hi - lo;
  if (!(span > 0)) return {lo};
  const double raw = span / target;
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  double step = mag;
  for (double m : {1.0, 2.0, 5.0, 10.0}) {
    if (m * mag >= raw) {
      step = m * mag;
      break;
    }
  }
  std::vector<double> ticks;
  for (double t = std::ceil(lo / step) * step; t <= hi + 1e-9 * span; t += step) {
    ticks.push_back(std::abs(t) < 1e-12 * span ? 0.0 : t);
  }
  return ticks;
}

}  // namespace

json LossCurves::ToJson() const {
  return {{"train", Series(train)}, {"validation", Series(validation)}};
}

LossCurves LossCurves::FromJson(const json& j) {
  if (!j.is_object()) throw std::invalid_argument("curves: not a JSON object");
  LossCurves c;
  c.train = ParseSeries(j, "train");
  c.validation = ParseSeries(j, "validation");
  return c;
}

void DrawCurvesPng(const LossCurves& curves, const std::string& title,
                   const std::filesystem::path& path, int width, int height) {
  width = std::max(width, 200);
  height = std::max(height, 150);
  cv::Mat img(height, width, CV_8UC3, cv::Scalar(255, 255, 255));
  const int left = 80, right = 20, top = 40, bottom = 60;
  const cv::Rect plot(left, top, width - left - right, height - top - bottom);

  // Ranges over both series; log-y when positive losses span more than a decade.
  double x_max = 1, y_min = std::numeric_limits<double>::infinity(), y_max = -y_min;
  double pos_min = y_min;
  for (const auto* s : {&curves.train, &curves.validation}) {
    for (const CurvePoint& p : *s) {
      x_max = std::max(x_max, static_cast<double>(p.step));
      if (!std::isfinite(p.loss)) continue;
      y_min = std::min(y_min, p.loss);
      y_max = std::max(y_max, p.loss);
      if (p.loss > 0) pos_min = std::min(pos_min, p.loss);
    }
  }
  const bool have = std::isfinite(y_min);
  const bool log_y = have && y_min > 0 && y_max / y_min > 10;
  double lo = have ? y_min : 0, hi = have ? y_max : 1;
  if (log_y) {
    lo = std::floor(std::log10(pos_min));
    hi = std::ceil(std::log10(y_max));
    if (hi <= lo) hi = lo + 1;
  } else {
    const double pad = hi > lo ? 0.05 * (hi - lo) : std::max(1e-3, 0.1 * std::abs(hi));
    lo = lo >= 0 ? std::max(0.0, lo - pad) : lo - pad;
    hi += pad;
  }
  const auto px = [&](double step) {
    return plot.x + static_cast<int>(std::lround(step / x_max * plot.width));
  };
  const auto py = [&](double loss) {
    const double v = log_y ? std::log10(loss) : loss;
    return plot.y + plot.height - static_cast<int>(std::lround((v - lo) / (hi - lo) * plot.height));
  };

  const cv::Scalar black(0, 0, 0), grid(225, 225, 225);
  const int font = cv::FONT_HERSHEY_SIMPLEX;
  // Y ticks and grid.
  std::vector<double> y_ticks;
  if (log_y) {
    // Decades, and 2x and 5x between them when there are few.
    for (double e = lo; e <= hi + 1e-9; e += 1) {
      y_ticks.push_back(std::pow(10.0, e));
      if (hi - lo <= 2 && e < hi) {
        y_ticks.push_back(2 * std::pow(10.0, e));
        y_ticks.push_back(5 * std::pow(10.0, e));
      }
    }
  } else {
    y_ticks = LinearTicks(lo, hi);
  }
  for (double t : y_ticks) {
    const int y = py(t);
    if (y < plot.y - 1 || y > plot.y + plot.height + 1) continue;
    cv::line(img, {plot.x, y}, {plot.x + plot.width, y}, grid, 1);
    cv::line(img, {plot.x - 5, y}, {plot.x, y}, black, 1);
    const std::string label = TickLabel(t);
    int baseline = 0;
    const cv::Size size = cv::getTextSize(label, font, 0.4, 1, &baseline);
    cv::putText(img, label, {plot.x - 8 - size.width, y + size.height / 2}, font, 0.4, black, 1,
                cv::LINE_AA);
  }
  // X ticks and grid.
  for (double t : LinearTicks(0, x_max)) {
    const int x = px(t);
    cv::line(img, {x, plot.y}, {x, plot.y + plot.height}, grid, 1);
    cv::line(img, {x, plot.y + plot.height}, {x, plot.y + plot.height + 5}, black, 1);
    const std::string label = TickLabel(t);
    int baseline = 0;
    const cv::Size size = cv::getTextSize(label, font, 0.4, 1, &baseline);
    cv::putText(img, label, {x - size.width / 2, plot.y + plot.height + 20}, font, 0.4, black, 1,
                cv::LINE_AA);
  }
  cv::rectangle(img, plot, black, 1);
  cv::putText(img, "step", {plot.x + plot.width / 2 - 15, height - 15}, font, 0.5, black, 1,
              cv::LINE_AA);
  cv::putText(img, log_y ? "loss (log)" : "loss", {5, top - 10}, font, 0.45, black, 1, cv::LINE_AA);
  cv::putText(img, title, {left, 25}, font, 0.55, black, 1, cv::LINE_AA);

  // Series: train blue, validation orange (BGR).
  const auto draw = [&](const std::vector<CurvePoint>& s, const cv::Scalar& color) {
    std::vector<cv::Point> pts;
    for (const CurvePoint& p : s) {
      if (!std::isfinite(p.loss) || (log_y && p.loss <= 0)) continue;
      pts.emplace_back(px(static_cast<double>(p.step)), py(p.loss));
    }
    if (pts.size() >= 2) cv::polylines(img, pts, false, color, 2, cv::LINE_AA);
    for (const cv::Point& p : pts) cv::circle(img, p, pts.size() > 60 ? 1 : 3, color, -1);
  };
  const cv::Scalar train_color(180, 119, 31), val_color(14, 127, 255);
  draw(curves.train, train_color);
  draw(curves.validation, val_color);
  // Legend.
  const int lx = plot.x + plot.width - 130;
  cv::line(img, {lx, plot.y + 15}, {lx + 25, plot.y + 15}, train_color, 2);
  cv::putText(img, "train", {lx + 32, plot.y + 19}, font, 0.45, black, 1, cv::LINE_AA);
  cv::line(img, {lx, plot.y + 35}, {lx + 25, plot.y + 35}, val_color, 2);
  cv::putText(img, "validation", {lx + 32, plot.y + 39}, font, 0.45, black, 1, cv::LINE_AA);

  std::vector<unsigned char> png;
  if (!cv::imencode(".png", img, png)) {
    throw std::runtime_error("DrawCurvesPng: cannot encode " + path.string());
  }
  WriteFileAtomic(path, std::string_view(reinterpret_cast<const char*>(png.data()), png.size()));
}

void WriteCurves(const LossCurves& curves, const std::string& title,
                 const std::filesystem::path& dir) {
  WriteFileAtomic(dir / "curves.json", curves.ToJson().dump(1));
  DrawCurvesPng(curves, title, dir / "curves.png");
}

}  // namespace erz::nav::internal
