// Trajectory plots of trials (eval/eval.h PlotTrial), drawn like eval/src/quality.cc's: north
// up, equal scale, a legend, a scale bar.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "eval/eval.h"
#include "plot_parts.h"

namespace erz::eval {
namespace {

constexpr int kSize = 800;

cv::Scalar PolicyColour(const std::string& name, std::size_t index) {
  if (name == "raw") return {0, 140, 255};   // orange
  if (name == "ekf") return {220, 90, 0};    // blue
  if (name == "mbra") return {30, 160, 30};  // green
  if (name == "gps") return {200, 0, 200};   // magenta
  static const cv::Scalar kOthers[] = {{0, 0, 0}, {0, 200, 200}, {120, 60, 160}, {90, 90, 90}};
  return kOthers[index % 4];
}

const char* OutcomeLetter(Outcome o) {
  switch (o) {
    case Outcome::kReached:
      return "";
    case Outcome::kMissed:
      return "M";
    case Outcome::kCollision:
      return "C";
    case Outcome::kStuck:
      return "S";
    case Outcome::kGeofence:
      return "G";
    case Outcome::kTimeout:
      return "T";
    case Outcome::kMissionFailed:
      return "F";
  }
  return "?";
}

}  // namespace

void PlotTrial(const std::filesystem::path& png, const cv::Mat& map, const sim::MapGeoRef& georef,
               const Trial& trial, const std::vector<const TrialResult*>& results,
               double reach_radius_m) {
  // Bounds: the path, the trajectories, a margin; at least 30 m across.
  double min_x = std::numeric_limits<double>::infinity(), max_x = -min_x, min_y = min_x,
         max_y = -min_x;
  auto extend = [&](double x, double y) {
    if (!std::isfinite(x) || !std::isfinite(y)) return;
    min_x = std::min(min_x, x), max_x = std::max(max_x, x);
    min_y = std::min(min_y, y), max_y = std::max(max_y, y);
  };
  for (const auto& p : trial.path) extend(p.x(), p.y());
  extend(trial.start.x_m, trial.start.y_m);
  for (const TrialResult* r : results) {
    for (const TrajectoryPoint& q : r->trajectory) extend(q.x_m, q.y_m);
  }
  if (!std::isfinite(min_x)) extend(0, 0);
  const double span = std::max({max_x - min_x, max_y - min_y, 30.0}) + 20.0;
  const double cx = 0.5 * (min_x + max_x), cy = 0.5 * (min_y + max_y);
  const double x0 = cx - 0.5 * span, y1 = cy + 0.5 * span;
  const double scale = kSize / span;  // output pixels per metre
  auto P = [&](double x, double y) {
    return cv::Point(static_cast<int>(std::lround((x - x0) * scale)),
                     static_cast<int>(std::lround((y1 - y) * scale)));
  };

  // The map crop: output pixel (u, v) shows map pixel ((x0 - west) / mpp + u / (scale mpp), ...).
  cv::Mat img(kSize, kSize, CV_8UC3, cv::Scalar(255, 255, 255));
  if (!map.empty() && georef.m_per_px > 0) {
    const double k = 1.0 / (scale * georef.m_per_px);  // map pixels per output pixel
    const double u0 = (x0 - georef.west_m) / georef.m_per_px;
    const double v0 = (georef.north_m - y1) / georef.m_per_px;
    const cv::Mat inverse = (cv::Mat_<double>(2, 3) << k, 0, u0, 0, k, v0);
    cv::warpAffine(map, img, inverse, img.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                   cv::BORDER_CONSTANT, cv::Scalar(255, 255, 255));
    // Fade the map so that the lines stand out.
    cv::addWeighted(img, 0.6, cv::Mat(img.size(), img.type(), cv::Scalar(255, 255, 255)), 0.4, 0,
                    img);
  }
  const cv::Scalar kBlack(0, 0, 0), kRed(0, 0, 220), kBlueGoal(160, 60, 0), kGrey(110, 110, 110);
  const cv::Scalar kWhite(255, 255, 255), kPath(0, 215, 255);

  // The geofence (lat/lon corners to ENU through the map's geo-reference: linear over a map's
  // extent), a thin dark red line.
  if (trial.geofence.size() >= 3 && georef.width_px > 0 && georef.height_px > 0 &&
      georef.south_east.lon_deg != georef.north_west.lon_deg &&
      georef.south_east.lat_deg != georef.north_west.lat_deg) {
    std::vector<cv::Point> fence;
    for (const geo::LatLon& v : trial.geofence) {
      const double u = (v.lon_deg - georef.north_west.lon_deg) /
                       (georef.south_east.lon_deg - georef.north_west.lon_deg) * georef.width_px;
      const double w = (v.lat_deg - georef.north_west.lat_deg) /
                       (georef.south_east.lat_deg - georef.north_west.lat_deg) * georef.height_px;
      fence.push_back(P(georef.west_m + u * georef.m_per_px, georef.north_m - w * georef.m_per_px));
    }
    cv::polylines(img, fence, /*isClosed=*/true, cv::Scalar(40, 40, 150), 1, cv::LINE_AA);
  }
  // The trial's path: a wide band.
  for (std::size_t i = 1; i < trial.path.size(); ++i) {
    cv::line(img, P(trial.path[i - 1].x(), trial.path[i - 1].y()),
             P(trial.path[i].x(), trial.path[i].y()), kPath,
             std::max(4, static_cast<int>(2.0 * scale)), cv::LINE_AA);
  }
  // Subgoals (numbered) and the final goal with its reach radius.
  const int font = cv::FONT_HERSHEY_SIMPLEX;
  for (std::size_t i = 0; i + 1 < trial.goals.size(); ++i) {
    const cv::Point p = P(trial.goals[i].x(), trial.goals[i].y());
    cv::rectangle(img, p - cv::Point(5, 5), p + cv::Point(5, 5), kBlueGoal, cv::FILLED);
    cv::putText(img, std::to_string(i + 1), p + cv::Point(8, -6), font, 0.5, kBlueGoal, 1,
                cv::LINE_AA);
  }
  if (!trial.goals.empty()) {
    const cv::Point g = P(trial.goals.back().x(), trial.goals.back().y());
    cv::circle(img, g, std::max(3, static_cast<int>(std::lround(reach_radius_m * scale))), kRed, 2,
               cv::LINE_AA);
    cv::circle(img, g, 4, kRed, cv::FILLED, cv::LINE_AA);
  }
  // Trajectories, then failure markers over them.
  for (std::size_t k = 0; k < results.size(); ++k) {
    const TrialResult& r = *results[k];
    const cv::Scalar c = PolicyColour(r.policy, k);
    for (std::size_t i = 1; i < r.trajectory.size(); ++i) {
      cv::line(img, P(r.trajectory[i - 1].x_m, r.trajectory[i - 1].y_m),
               P(r.trajectory[i].x_m, r.trajectory[i].y_m), c, 2, cv::LINE_AA);
    }
  }
  for (std::size_t k = 0; k < results.size(); ++k) {
    const TrialResult& r = *results[k];
    if (r.reached() || r.trajectory.empty()) continue;
    const cv::Scalar c = PolicyColour(r.policy, k);
    const cv::Point e = P(r.trajectory.back().x_m, r.trajectory.back().y_m);
    cv::line(img, e - cv::Point(7, 7), e + cv::Point(7, 7), c, 3, cv::LINE_AA);
    cv::line(img, e - cv::Point(7, -7), e + cv::Point(7, -7), c, 3, cv::LINE_AA);
    cv::putText(img, OutcomeLetter(r.outcome), e + cv::Point(9, 5), font, 0.55, c, 2, cv::LINE_AA);
  }
  // The start: a dot and an arrow along the start heading.
  const cv::Point s = P(trial.start.x_m, trial.start.y_m);
  const cv::Point s2 =
      s + cv::Point(static_cast<int>(std::lround(20 * std::cos(trial.start.theta_rad))),
                    static_cast<int>(std::lround(-20 * std::sin(trial.start.theta_rad))));
  cv::arrowedLine(img, s, s2, kBlack, 2, cv::LINE_AA, 0, 0.35);
  cv::circle(img, s, 5, kBlack, cv::FILLED, cv::LINE_AA);

  // Legend, in a strip above the map (so that it never hides the goal): one line per result
  // and the key of the markers.
  const double fs = 0.45;
  const int rows = static_cast<int>(results.size());
  cv::Mat header(40 + 20 * rows + 36, kSize, CV_8UC3, kWhite);
  char title[160];
  std::snprintf(title, sizeof title, "%s  (%.0f m path, limit %.0f s)", trial.id.c_str(),
                trial.path_length_m, trial.time_limit_s);
  cv::putText(header, title, {16, 22}, font, 0.55, kBlack, 1, cv::LINE_AA);
  for (int k = 0; k < rows; ++k) {
    const TrialResult& r = *results[static_cast<std::size_t>(k)];
    const int y = 44 + 20 * k;
    cv::line(header, {16, y - 4}, {44, y - 4}, PolicyColour(r.policy, static_cast<std::size_t>(k)),
             3, cv::LINE_AA);
    char line[240];
    std::snprintf(line, sizeof line, "%s%s%s: %s, coverage %.2f, %.0f s, %.1f m from the goal",
                  r.policy.c_str(), r.model_id.empty() ? "" : " ", r.model_id.c_str(),
                  OutcomeName(r.outcome), r.coverage, r.time_s, r.goal_distance_m);
    cv::putText(header, line, {52, y}, font, fs, kBlack, 1, cv::LINE_AA);
  }
  char key[160];
  std::snprintf(key, sizeof key,
                "black dot: start (arrow: heading); blue squares: subgoals; red circle: %.0f m of "
                "the goal; dark red line: geofence",
                reach_radius_m);
  cv::putText(header, key, {16, header.rows - 26}, font, 0.4, kGrey, 1, cv::LINE_AA);
  cv::putText(header,
              "X: where a failed trial ended (C collision, S stuck, G geofence, T timeout, "
              "M missed, F mission failed)",
              {16, header.rows - 9}, font, 0.4, kGrey, 1, cv::LINE_AA);
  cv::line(header, {0, header.rows - 1}, {kSize, header.rows - 1}, kGrey, 1);
  // Scale bar, bottom left; north arrow, bottom right.
  plot::DrawScaleBarAndNorth(img, kSize, span, scale, fs, /*white_backing=*/true);

  cv::vconcat(header, img, img);

  plot::WritePng(png, img, "PlotTrial");
}

}  // namespace erz::eval
