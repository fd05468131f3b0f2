// Track and label quality against simulator ground truth (quality.h, EVALUATION.md), and the
// trajectory plot.
#include "pipeline/quality.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <numbers>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <system_error>
#include <vector>

#include "common/geodesy.h"
#include "common/se2.h"

namespace erz::pipeline {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kRadToDeg = 180.0 / std::numbers::pi;
// Truth comes at 10 Hz; a longer hole (a paused recorder) is not interpolated across.
constexpr double kTruthMaxGapS = 1.0;
// Ends of the truth are matched with this slack, so a label ending exactly on the last truth
// sample still counts despite rounding.
constexpr double kTimeSlackS = 1e-6;

// The filter's time repair (filter.h, step 1): plainly-millisecond stamps become seconds, so raw
// fixes line up with the segments' clock.
double RepairTime(double t) { return t > 1e11 ? t / 1000.0 : t; }

// Truth as a time series of poses that can be interpolated (position linearly, heading along
// the shorter arc).
class TruthTrack {
 public:
  void Add(double t, double x, double y, double theta) {
    if (!std::isfinite(t) || !std::isfinite(x) || !std::isfinite(y) || !std::isfinite(theta)) {
      return;
    }
    if (!t_.empty() && t < t_.back()) unsorted_ = true;
    t_.push_back(t);
    poses_.push_back({x, y, theta});
  }
  // Sorts by time when samples came out of order (ReadTruth sorts; hand-made input may not).
  void Finish() {
    if (!unsorted_) return;
    std::vector<std::size_t> order(t_.size());
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
    std::stable_sort(order.begin(), order.end(),
                     [&](std::size_t a, std::size_t b) { return t_[a] < t_[b]; });
    std::vector<double> t;
    std::vector<Pose2> p;
    for (std::size_t i : order) {
      t.push_back(t_[i]);
      p.push_back(poses_[i]);
    }
    t_.swap(t);
    poses_.swap(p);
    unsorted_ = false;
  }

  std::optional<Pose2> At(double t) const {
    if (t_.empty() || !std::isfinite(t)) return std::nullopt;
    if (t < t_.front() - kTimeSlackS || t > t_.back() + kTimeSlackS) return std::nullopt;
    if (t <= t_.front()) return poses_.front();
    if (t >= t_.back()) return poses_.back();
    const auto it = std::upper_bound(t_.begin(), t_.end(), t);
    const std::size_t hi = static_cast<std::size_t>(it - t_.begin());
    const std::size_t lo = hi - 1;
    const double span = t_[hi] - t_[lo];
    if (span > kTruthMaxGapS) return std::nullopt;
    if (span <= 0) return poses_[hi];
    const double a = (t - t_[lo]) / span;
    const Pose2& p = poses_[lo];
    const Pose2& q = poses_[hi];
    return Pose2{p.x_m + a * (q.x_m - p.x_m), p.y_m + a * (q.y_m - p.y_m),
                 WrapAngle(p.theta_rad + a * WrapAngle(q.theta_rad - p.theta_rad))};
  }

  const std::vector<double>& times() const { return t_; }
  const std::vector<Pose2>& poses() const { return poses_; }

 private:
  std::vector<double> t_;
  std::vector<Pose2> poses_;
  bool unsorted_ = false;
};

// The truth in the simulator's own frame (x_m, y_m): enough for relative poses (labels).
TruthTrack TruthInWorld(const std::vector<storage::TruthSample>& truth) {
  TruthTrack track;
  for (const auto& s : truth) track.Add(s.t_unix_s, s.x_m, s.y_m, s.theta_rad);
  track.Finish();
  return track;
}

// A local frame for the filtered episode; an episode without any fix has a default origin,
// which may not be a valid position: then the truth's first position anchors the frame (there
// is nothing to compare positions against anyway).
geo::LocalFrame FrameFor(const FilteredEpisode& filtered,
                         const std::vector<storage::TruthSample>& truth) {
  if (geo::IsValidLatLon(filtered.origin.lat_deg, filtered.origin.lon_deg)) {
    return geo::LocalFrame(filtered.origin);
  }
  for (const auto& s : truth) {
    if (geo::IsValidLatLon(s.lat_deg, s.lon_deg)) return geo::LocalFrame({s.lat_deg, s.lon_deg});
  }
  return geo::LocalFrame({0, 0});
}

// The truth in the filtered episode's local frame: lat/lon put through the same ENU conversion
// as the GPS. Headings stay as they are: two ENU frames a few hundred metres apart differ in
// orientation by microradians.
TruthTrack TruthInFrame(const std::vector<storage::TruthSample>& truth,
                        const geo::LocalFrame& frame) {
  TruthTrack track;
  for (const auto& s : truth) {
    if (!geo::IsValidLatLon(s.lat_deg, s.lon_deg)) continue;
    const geo::Enu e = frame.ToEnu({s.lat_deg, s.lon_deg});
    track.Add(s.t_unix_s, e.east_m, e.north_m, s.theta_rad);
  }
  track.Finish();
  return track;
}

bool InsideSegments(const FilteredEpisode& filtered, double t) {
  for (const auto& seg : filtered.segments) {
    if (seg.t_unix_s.empty()) continue;
    if (t >= seg.t_unix_s.front() - kTimeSlackS && t <= seg.t_unix_s.back() + kTimeSlackS) {
      return true;
    }
  }
  return false;
}

double Rmse(double sum_sq, std::int64_t n) {
  return n > 0 ? std::sqrt(sum_sq / static_cast<double>(n)) : kNaN;
}

double Distance(const Pose2& a, const Pose2& b) { return std::hypot(a.x_m - b.x_m, a.y_m - b.y_m); }

nlohmann::json Number(double v) { return std::isfinite(v) ? nlohmann::json(v) : nullptr; }

nlohmann::json Ratio(double num, double den) {
  return std::isfinite(num) && std::isfinite(den) && den > 0 ? nlohmann::json(num / den) : nullptr;
}

}  // namespace

nlohmann::json QualityReport::ToJson() const {
  nlohmann::json j;
  j["episode"] = episode_id;
  j["position"] = {{"n", n_gps},
                   {"gps_rmse_m", Number(gps_rmse_m)},
                   {"ekf_rmse_m", Number(ekf_rmse_m)},
                   {"ratio", Ratio(ekf_rmse_m, gps_rmse_m)}};
  j["heading"] = {{"n", n_heading},
                  {"compass_rmse_deg", Number(compass_rmse_deg)},
                  {"ekf_rmse_deg", Number(ekf_heading_rmse_deg)},
                  {"ratio", Ratio(ekf_heading_rmse_deg, compass_rmse_deg)}};
  nlohmann::json labels_json = nlohmann::json::object();
  for (const auto& [name, e] : labels) {
    labels_json[name] = {{"n", e.n},
                         {"endpoint_error_m", Number(e.endpoint_error_m)},
                         {"ade_m", Number(e.ade_m)},
                         {"heading_error_deg", Number(e.heading_error_deg)}};
  }
  j["labels"] = std::move(labels_json);
  return j;
}

LabelError ScoreLabels(const std::vector<Label>& labels,
                       const std::vector<std::array<Pose2, kLabelSteps>>& poses,
                       const std::vector<storage::TruthSample>& truth, double dt_s) {
  if (poses.size() != labels.size()) {
    throw std::invalid_argument("ScoreLabels: " + std::to_string(poses.size()) + " pose sets for " +
                                std::to_string(labels.size()) + " labels");
  }
  if (!std::isfinite(dt_s) || dt_s <= 0) {
    throw std::invalid_argument("ScoreLabels: dt_s must be positive, got " + std::to_string(dt_s));
  }
  // Relative poses do not depend on where the frame is anchored, so the simulator's own x/y
  // serve as they are.
  const TruthTrack world = TruthInWorld(truth);
  LabelError e;
  double sum_end = 0, sum_ade = 0, sum_heading = 0;
  for (std::size_t i = 0; i < labels.size(); ++i) {
    const std::optional<Pose2> start = world.At(labels[i].t_unix_s);
    if (!start) continue;
    const Pose2 inv_start = start->Inverse();
    std::array<Pose2, kLabelSteps> q;
    bool complete = true;
    for (int k = 0; k < kLabelSteps && complete; ++k) {
      const std::optional<Pose2> at = world.At(labels[i].t_unix_s + (k + 1) * dt_s);
      if (!at) {
        complete = false;
      } else {
        q[k] = inv_start * *at;
      }
    }
    if (!complete) continue;
    const auto& p = poses[i];
    bool finite = true;
    for (const Pose2& pk : p) {
      finite =
          finite && std::isfinite(pk.x_m) && std::isfinite(pk.y_m) && std::isfinite(pk.theta_rad);
    }
    if (!finite) continue;  // a labeling that could not label this frame is not scored
    double ade = 0;
    for (int k = 0; k < kLabelSteps; ++k) ade += Distance(p[k], q[k]);
    sum_ade += ade / kLabelSteps;
    sum_end += Distance(p[kLabelSteps - 1], q[kLabelSteps - 1]);
    sum_heading +=
        std::abs(WrapAngle(p[kLabelSteps - 1].theta_rad - q[kLabelSteps - 1].theta_rad)) *
        kRadToDeg;
    ++e.n;
  }
  if (e.n > 0) {
    const double n = static_cast<double>(e.n);
    e.endpoint_error_m = sum_end / n;
    e.ade_m = sum_ade / n;
    e.heading_error_deg = sum_heading / n;
  } else {
    e.endpoint_error_m = e.ade_m = e.heading_error_deg = kNaN;
  }
  return e;
}

QualityReport AssessQuality(const std::string& episode_id, const FilteredEpisode& filtered,
                            const std::vector<storage::GpsSample>& raw_gps,
                            const std::vector<TrackPoint>& track, const std::vector<Label>& labels,
                            const std::vector<storage::TruthSample>& truth) {
  if (truth.empty()) {
    throw std::invalid_argument("AssessQuality(" + episode_id + "): no ground truth");
  }
  QualityReport r;
  r.episode_id = episode_id;
  const geo::LocalFrame frame = FrameFor(filtered, truth);
  const TruthTrack truth_local = TruthInFrame(truth, frame);

  // Position: every valid raw fix inside the kept segments, with truth and a smoothed pose at
  // its time, so both figures are over the same instants.
  double gps_sq = 0, ekf_sq = 0;
  for (const auto& g : raw_gps) {
    if (!IsUsableFix(g.lat_deg, g.lon_deg)) continue;
    const double t = RepairTime(g.t_unix_s);
    if (!std::isfinite(t) || !InsideSegments(filtered, t)) continue;
    const std::optional<Pose2> true_pose = truth_local.At(t);
    const std::optional<Pose2> ekf = InterpolatePose(track, t);
    if (!true_pose || !ekf) continue;
    const geo::Enu e = frame.ToEnu({g.lat_deg, g.lon_deg});
    gps_sq += std::pow(std::hypot(e.east_m - true_pose->x_m, e.north_m - true_pose->y_m), 2);
    ekf_sq += std::pow(Distance(*ekf, *true_pose), 2);
    ++r.n_gps;
  }
  r.gps_rmse_m = Rmse(gps_sq, r.n_gps);
  r.ekf_rmse_m = Rmse(ekf_sq, r.n_gps);

  // Heading: the filtered readings (calibrated, still biased) against the truth; the smoothed
  // heading at the same times.
  double compass_sq = 0, ekf_heading_sq = 0;
  for (const auto& seg : filtered.segments) {
    for (const auto& h : seg.heading) {
      if (!std::isfinite(h.heading_rad)) continue;
      const std::optional<Pose2> true_pose = truth_local.At(h.t_unix_s);
      const std::optional<Pose2> ekf = InterpolatePose(track, h.t_unix_s);
      if (!true_pose || !ekf) continue;
      compass_sq += std::pow(WrapAngle(h.heading_rad - true_pose->theta_rad) * kRadToDeg, 2);
      ekf_heading_sq += std::pow(WrapAngle(ekf->theta_rad - true_pose->theta_rad) * kRadToDeg, 2);
      ++r.n_heading;
    }
  }
  r.compass_rmse_deg = Rmse(compass_sq, r.n_heading);
  r.ekf_heading_rmse_deg = Rmse(ekf_heading_sq, r.n_heading);

  const double dt_s = LabelParams{}.dt_s;
  std::vector<std::array<Pose2, kLabelSteps>> raw_poses, ekf_poses;
  raw_poses.reserve(labels.size());
  ekf_poses.reserve(labels.size());
  for (const Label& l : labels) {
    raw_poses.push_back(l.raw.poses);
    ekf_poses.push_back(l.ekf.poses);
  }
  r.labels["raw"] = ScoreLabels(labels, raw_poses, truth, dt_s);
  r.labels["ekf"] = ScoreLabels(labels, ekf_poses, truth, dt_s);
  return r;
}

QualityReport CombineQuality(const std::vector<QualityReport>& reports) {
  QualityReport all;
  all.episode_id = "all";
  double gps_sq = 0, ekf_sq = 0, compass_sq = 0, ekf_heading_sq = 0;
  struct Sums {
    std::int64_t n = 0;
    double end = 0, ade = 0, heading = 0;
  };
  std::map<std::string, Sums> label_sums;
  for (const QualityReport& r : reports) {
    if (r.n_gps > 0) {
      const double n = static_cast<double>(r.n_gps);
      gps_sq += n * r.gps_rmse_m * r.gps_rmse_m;
      ekf_sq += n * r.ekf_rmse_m * r.ekf_rmse_m;
      all.n_gps += r.n_gps;
    }
    if (r.n_heading > 0) {
      const double n = static_cast<double>(r.n_heading);
      compass_sq += n * r.compass_rmse_deg * r.compass_rmse_deg;
      ekf_heading_sq += n * r.ekf_heading_rmse_deg * r.ekf_heading_rmse_deg;
      all.n_heading += r.n_heading;
    }
    for (const auto& [name, e] : r.labels) {
      Sums& s = label_sums[name];
      if (e.n <= 0) continue;
      const double n = static_cast<double>(e.n);
      s.n += e.n;
      s.end += n * e.endpoint_error_m;
      s.ade += n * e.ade_m;
      s.heading += n * e.heading_error_deg;
    }
  }
  all.gps_rmse_m = Rmse(gps_sq, all.n_gps);
  all.ekf_rmse_m = Rmse(ekf_sq, all.n_gps);
  all.compass_rmse_deg = Rmse(compass_sq, all.n_heading);
  all.ekf_heading_rmse_deg = Rmse(ekf_heading_sq, all.n_heading);
  for (const auto& [name, s] : label_sums) {
    LabelError e;
    e.n = s.n;
    const double n = static_cast<double>(s.n);
    e.endpoint_error_m = s.n > 0 ? s.end / n : kNaN;
    e.ade_m = s.n > 0 ? s.ade / n : kNaN;
    e.heading_error_deg = s.n > 0 ? s.heading / n : kNaN;
    all.labels[name] = e;
  }
  return all;
}

namespace {

// The world-to-pixel map of the plot: equal scale on both axes, north up.
struct PlotMap {
  double min_x = 0, max_y = 0, scale = 1;  // pixels per metre
  int offset_x = 0, offset_y = 0;
  cv::Point operator()(double x, double y) const {
    return {offset_x + static_cast<int>(std::lround((x - min_x) * scale)),
            offset_y + static_cast<int>(std::lround((max_y - y) * scale))};
  }
};

// A "nice" scale-bar length (1, 2 or 5 times a power of ten) close to `target_m`, not above.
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

}  // namespace

void PlotTrajectories(const std::filesystem::path& png, const FilteredEpisode& filtered,
                      const std::vector<storage::GpsSample>& raw_gps,
                      const std::vector<TrackPoint>& track,
                      const std::vector<storage::TruthSample>& truth) {
  constexpr int kSize = 800;
  constexpr int kMargin = 50;
  const cv::Scalar kBlack(0, 0, 0), kRed(0, 0, 230), kBlue(220, 60, 0), kGrey(120, 120, 120);
  const cv::Scalar kWhite(255, 255, 255);

  const geo::LocalFrame frame = FrameFor(filtered, truth);
  const TruthTrack truth_local = TruthInFrame(truth, frame);
  std::vector<cv::Point2d> gps;
  for (const auto& g : raw_gps) {
    if (!IsUsableFix(g.lat_deg, g.lon_deg)) continue;
    const geo::Enu e = frame.ToEnu({g.lat_deg, g.lon_deg});
    gps.emplace_back(e.east_m, e.north_m);
  }

  // Bounds from the truth and the track: a GPS jump hundreds of metres off would otherwise
  // shrink the trajectories to a dot. Fixes outside are counted in the legend.
  double min_x = std::numeric_limits<double>::infinity(), max_x = -min_x;
  double min_y = min_x, max_y = -min_x;
  auto extend = [&](double x, double y) {
    if (!std::isfinite(x) || !std::isfinite(y)) return;
    min_x = std::min(min_x, x);
    max_x = std::max(max_x, x);
    min_y = std::min(min_y, y);
    max_y = std::max(max_y, y);
  };
  for (const Pose2& p : truth_local.poses()) extend(p.x_m, p.y_m);
  for (const TrackPoint& p : track) extend(p.pose.x_m, p.pose.y_m);
  if (!std::isfinite(min_x)) {
    for (const auto& g : gps) extend(g.x, g.y);
  }
  if (!std::isfinite(min_x)) extend(0, 0);
  // At least 10 m across, centred, so a stationary episode is not magnified into noise.
  const double span = std::max({max_x - min_x, max_y - min_y, 10.0});
  const double cx = 0.5 * (min_x + max_x), cy = 0.5 * (min_y + max_y);
  PlotMap map;
  map.scale = (kSize - 2 * kMargin) / span;
  map.min_x = cx - 0.5 * span;
  map.max_y = cy + 0.5 * span;
  map.offset_x = kMargin;
  map.offset_y = kMargin;

  cv::Mat img(kSize, kSize, CV_8UC3, kWhite);
  const cv::Rect inside(0, 0, kSize, kSize);

  // Truth: a black line, broken where the truth has a hole.
  const auto& tt = truth_local.times();
  const auto& tp = truth_local.poses();
  for (std::size_t i = 1; i < tp.size(); ++i) {
    if (tt[i] - tt[i - 1] > kTruthMaxGapS) continue;
    cv::line(img, map(tp[i - 1].x_m, tp[i - 1].y_m), map(tp[i].x_m, tp[i].y_m), kBlack, 2,
             cv::LINE_AA);
  }
  // EKF: a blue line per segment, over the truth so their difference shows.
  for (std::size_t i = 1; i < track.size(); ++i) {
    if (track[i].segment != track[i - 1].segment) continue;
    cv::line(img, map(track[i - 1].pose.x_m, track[i - 1].pose.y_m),
             map(track[i].pose.x_m, track[i].pose.y_m), kBlue, 2, cv::LINE_AA);
  }
  int gps_outside = 0;
  for (const auto& g : gps) {
    const cv::Point p = map(g.x, g.y);
    if (!inside.contains(p)) {
      ++gps_outside;
      continue;
    }
    cv::circle(img, p, 3, kRed, cv::FILLED, cv::LINE_AA);
  }

  // Legend, top left.
  const int font = cv::FONT_HERSHEY_SIMPLEX;
  const double font_scale = 0.5;
  cv::rectangle(img, {10, 10}, {260, 92}, kWhite, cv::FILLED);
  cv::rectangle(img, {10, 10}, {260, 92}, kGrey, 1);
  cv::line(img, {20, 28}, {50, 28}, kBlack, 2, cv::LINE_AA);
  cv::putText(img, "truth", {60, 33}, font, font_scale, kBlack, 1, cv::LINE_AA);
  cv::circle(img, {35, 51}, 3, kRed, cv::FILLED, cv::LINE_AA);
  std::string gps_label = "GPS fixes (" + std::to_string(gps.size());
  if (gps_outside > 0) gps_label += ", " + std::to_string(gps_outside) + " off the plot";
  gps_label += ")";
  cv::putText(img, gps_label, {60, 56}, font, font_scale, kBlack, 1, cv::LINE_AA);
  cv::line(img, {20, 74}, {50, 74}, kBlue, 2, cv::LINE_AA);
  cv::putText(img, "EKF (smoothed)", {60, 79}, font, font_scale, kBlack, 1, cv::LINE_AA);

  // Title (the file's name: the episode id when fleetctl writes it), top right.
  const std::string title = png.stem().string();
  int baseline = 0;
  const cv::Size ts = cv::getTextSize(title, font, font_scale, 1, &baseline);
  cv::putText(img, title, {std::max(270, kSize - 10 - ts.width), 28}, font, font_scale, kBlack, 1,
              cv::LINE_AA);

  // Scale bar, bottom left: about a fifth of the width.
  const double bar_m = NiceLength(span / 5.0);
  const int bar_px = static_cast<int>(std::lround(bar_m * map.scale));
  const int bx = 20, by = kSize - 25;
  cv::line(img, {bx, by}, {bx + bar_px, by}, kBlack, 2);
  cv::line(img, {bx, by - 6}, {bx, by + 6}, kBlack, 2);
  cv::line(img, {bx + bar_px, by - 6}, {bx + bar_px, by + 6}, kBlack, 2);
  cv::putText(img, FormatMetres(bar_m), {bx + bar_px + 10, by + 5}, font, font_scale, kBlack, 1,
              cv::LINE_AA);
  // North arrow, bottom right.
  cv::arrowedLine(img, {kSize - 30, kSize - 20}, {kSize - 30, kSize - 60}, kBlack, 2, cv::LINE_AA,
                  0, 0.3);
  cv::putText(img, "N", {kSize - 36, kSize - 66}, font, font_scale, kBlack, 1, cv::LINE_AA);

  std::error_code ec;
  if (png.has_parent_path()) std::filesystem::create_directories(png.parent_path(), ec);
  bool ok = false;
  try {
    ok = cv::imwrite(png.string(), img);
  } catch (const cv::Exception& e) {
    throw std::runtime_error("PlotTrajectories: cannot write " + png.string() + ": " + e.what());
  }
  if (!ok) throw std::runtime_error("PlotTrajectories: cannot write " + png.string());
}

}  // namespace erz::pipeline
