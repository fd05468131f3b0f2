// Track and label quality against simulator ground truth (quality.h, EVALUATION.md), and the
// trajectory plot.
#include "eval/quality.h"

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
#include "plot_parts.h"

namespace erz::eval {

// The pipeline's episode, track and label types are what this file scores.
using namespace erz::pipeline;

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

nlohmann::json ErrorJson(const LabelError& e) {
  return {{"n", e.n},
          {"endpoint_error_m", Number(e.endpoint_error_m)},
          {"ade_m", Number(e.ade_m)},
          {"heading_error_deg", Number(e.heading_error_deg)}};
}

void CheckScoreArgs(std::size_t labels, std::size_t poses, double dt_s) {
  if (poses != labels) {
    throw std::invalid_argument("ScoreLabels: " + std::to_string(poses) + " pose sets for " +
                                std::to_string(labels) + " labels");
  }
  if (!std::isfinite(dt_s) || dt_s <= 0) {
    throw std::invalid_argument("ScoreLabels: dt_s must be positive, got " + std::to_string(dt_s));
  }
}

// The truth's q_k = inv(T_t) * T_{t + k dt}, k = 1..8; nullopt where the truth does not cover
// the window. Relative poses do not depend on where the frame is anchored, so the simulator's
// own x/y serve as they are.
std::optional<std::array<Pose2, kLabelSteps>> TrueRelative(const TruthTrack& world, double t,
                                                           double dt_s) {
  const std::optional<Pose2> start = world.At(t);
  if (!start) return std::nullopt;
  const Pose2 inv_start = start->Inverse();
  std::array<Pose2, kLabelSteps> q;
  for (int k = 0; k < kLabelSteps; ++k) {
    const std::optional<Pose2> at = world.At(t + (k + 1) * dt_s);
    if (!at) return std::nullopt;
    q[k] = inv_start * *at;
  }
  return q;
}

// Sums of label errors, to average over several reports or labelings.
struct ErrorSums {
  std::int64_t n = 0;
  double end = 0, ade = 0, heading = 0;
  void Add(const LabelError& e) {
    if (e.n <= 0) return;
    const double w = static_cast<double>(e.n);
    n += e.n;
    end += w * e.endpoint_error_m;
    ade += w * e.ade_m;
    heading += w * e.heading_error_deg;
  }
  LabelError Mean() const {
    const double w = static_cast<double>(n);
    return {.n = n,
            .endpoint_error_m = n > 0 ? end / w : kNaN,
            .ade_m = n > 0 ? ade / w : kNaN,
            .heading_error_deg = n > 0 ? heading / w : kNaN};
  }
};

// ScoreLabels over the labels i with keep(i).
template <typename Keep>
LabelError ScoreWhere(const TruthTrack& world, const std::vector<Label>& labels,
                      const std::vector<std::array<Pose2, kLabelSteps>>& poses, double dt_s,
                      Keep keep) {
  LabelError e;
  double sum_end = 0, sum_ade = 0, sum_heading = 0;
  for (std::size_t i = 0; i < labels.size(); ++i) {
    if (!keep(i)) continue;
    const auto q_opt = TrueRelative(world, labels[i].t_unix_s, dt_s);
    if (!q_opt) continue;
    const std::array<Pose2, kLabelSteps>& q = *q_opt;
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

}  // namespace

const char* ConditionName(Condition c) {
  switch (c) {
    case Condition::kStraight:
      return "straight";
    case Condition::kTurning:
      return "turning";
    case Condition::kBlocked:
      return "blocked";
    case Condition::kStationary:
      return "stationary";
  }
  return "unknown";
}

nlohmann::json QualityReport::ToJson() const {
  nlohmann::json j;
  j["episode"] = episode_id;
  j["position"] = {{"n", n_gps},
                   {"gps_rmse_m", Number(gps_rmse_m)},
                   {"ekf_rmse_m", Number(ekf_rmse_m)},
                   {"ratio", Ratio(ekf_rmse_m, gps_rmse_m)},
                   {"ekf_paper_n", n_gps_paper},
                   {"ekf_paper_rmse_m", Number(ekf_paper_rmse_m)}};
  j["heading"] = {{"n", n_heading},
                  {"compass_rmse_deg", Number(compass_rmse_deg)},
                  {"ekf_rmse_deg", Number(ekf_heading_rmse_deg)},
                  {"ratio", Ratio(ekf_heading_rmse_deg, compass_rmse_deg)},
                  {"ekf_paper_n", n_heading_paper},
                  {"ekf_paper_rmse_deg", Number(ekf_paper_heading_rmse_deg)}};
  nlohmann::json labels_json = nlohmann::json::object();
  for (const auto& [name, e] : labels) labels_json[name] = ErrorJson(e);
  j["labels"] = std::move(labels_json);
  nlohmann::json by = nlohmann::json::object();
  for (const Condition c : kConditions) {
    const std::string name = ConditionName(c);
    const auto frames = condition_frames.find(name);
    nlohmann::json per_labeling = nlohmann::json::object();
    if (const auto it = by_condition.find(name); it != by_condition.end()) {
      for (const auto& [labeling, e] : it->second) per_labeling[labeling] = ErrorJson(e);
    }
    by[name] = {{"frames", frames == condition_frames.end() ? 0 : frames->second},
                {"labels", std::move(per_labeling)}};
  }
  j["by_condition"] = std::move(by);
  return j;
}

LabelError ScoreLabels(const std::vector<Label>& labels,
                       const std::vector<std::array<Pose2, kLabelSteps>>& poses,
                       const std::vector<storage::TruthSample>& truth, double dt_s) {
  CheckScoreArgs(labels.size(), poses.size(), dt_s);
  return ScoreWhere(TruthInWorld(truth), labels, poses, dt_s, [](std::size_t) { return true; });
}

std::vector<std::optional<Condition>> ClassifyConditions(
    const std::vector<Label>& labels, const FilteredEpisode& filtered,
    const std::vector<storage::TruthSample>& truth, const ConditionParams& params) {
  if (!std::isfinite(params.dt_s) || params.dt_s <= 0) {
    throw std::invalid_argument("ClassifyConditions: dt_s must be positive");
  }
  const TruthTrack world = TruthInWorld(truth);
  std::vector<double> collisions;  // times the truth says in_collision, sorted
  for (const auto& s : truth) {
    if (s.in_collision && std::isfinite(s.t_unix_s)) collisions.push_back(s.t_unix_s);
  }
  std::sort(collisions.begin(), collisions.end());
  const double window = kLabelSteps * params.dt_s;

  std::vector<std::optional<Condition>> out;
  out.reserve(labels.size());
  for (const Label& l : labels) {
    const double t0 = l.t_unix_s, t1 = l.t_unix_s + window;
    const auto q = TrueRelative(world, t0, params.dt_s);
    if (!q) {
      out.emplace_back();
      continue;
    }
    double displacement = 0;
    for (const Pose2& p : *q) displacement = std::max(displacement, std::hypot(p.x_m, p.y_m));
    const double turn = std::abs(q->back().theta_rad);
    const auto c = std::lower_bound(collisions.begin(), collisions.end(), t0 - kTimeSlackS);
    const bool collided = c != collisions.end() && *c <= t1 + kTimeSlackS;
    double wheel_sum = 0;
    int wheel_n = 0;
    if (l.segment >= 0 && static_cast<std::size_t>(l.segment) < filtered.segments.size()) {
      const FilteredSegment& seg = filtered.segments[static_cast<std::size_t>(l.segment)];
      const std::size_t n = std::min(seg.t_unix_s.size(), seg.wheel_v_mps.size());
      const auto first = std::lower_bound(seg.t_unix_s.begin(), seg.t_unix_s.begin() + n,
                                          t0 - kTimeSlackS) - seg.t_unix_s.begin();
      for (auto i = static_cast<std::size_t>(first); i < n && seg.t_unix_s[i] <= t1 + kTimeSlackS;
           ++i) {
        if (!std::isfinite(seg.wheel_v_mps[i])) continue;
        wheel_sum += std::abs(seg.wheel_v_mps[i]);
        ++wheel_n;
      }
    }
    const double wheel_mps = wheel_n > 0 ? wheel_sum / wheel_n : 0.0;
    const bool still = displacement < params.still_m;
    if (collided || (still && wheel_mps > params.wheel_moving_mps)) {
      out.emplace_back(Condition::kBlocked);
    } else if (turn > params.turn_rad) {
      out.emplace_back(Condition::kTurning);
    } else if (still) {
      out.emplace_back(Condition::kStationary);
    } else {
      out.emplace_back(Condition::kStraight);
    }
  }
  return out;
}

std::map<std::string, LabelError> ScoreByCondition(
    const std::vector<Label>& labels, const std::vector<std::array<Pose2, kLabelSteps>>& poses,
    const std::vector<std::optional<Condition>>& conditions,
    const std::vector<storage::TruthSample>& truth, double dt_s) {
  CheckScoreArgs(labels.size(), poses.size(), dt_s);
  if (conditions.size() != labels.size()) {
    throw std::invalid_argument("ScoreByCondition: " + std::to_string(conditions.size()) +
                                " conditions for " + std::to_string(labels.size()) + " labels");
  }
  const TruthTrack world = TruthInWorld(truth);
  std::map<std::string, LabelError> out;
  for (const Condition c : kConditions) {
    out[ConditionName(c)] = ScoreWhere(world, labels, poses, dt_s, [&](std::size_t i) {
      return conditions[i] && *conditions[i] == c;
    });
  }
  return out;
}

QualityReport AssessQuality(const std::string& episode_id, const FilteredEpisode& filtered,
                            const std::vector<storage::GpsSample>& raw_gps,
                            const std::vector<TrackPoint>& track, const std::vector<Label>& labels,
                            const std::vector<storage::TruthSample>& truth,
                            const std::vector<TrackPoint>* paper_track) {
  if (truth.empty()) {
    throw std::invalid_argument("AssessQuality(" + episode_id + "): no ground truth");
  }
  QualityReport r;
  r.episode_id = episode_id;
  const geo::LocalFrame frame = FrameFor(filtered, truth);
  const TruthTrack truth_local = TruthInFrame(truth, frame);

  // Position: every valid raw fix inside the kept segments, with truth and a smoothed pose at
  // its time, so both figures are over the same instants.
  // The paper variant's pose at t, where it has one.
  const auto paper_at = [&](double t) -> std::optional<Pose2> {
    return paper_track ? InterpolatePose(*paper_track, t) : std::nullopt;
  };
  double gps_sq = 0, ekf_sq = 0, paper_sq = 0;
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
    if (const auto paper = paper_at(t)) {
      paper_sq += std::pow(Distance(*paper, *true_pose), 2);
      ++r.n_gps_paper;
    }
  }
  r.gps_rmse_m = Rmse(gps_sq, r.n_gps);
  r.ekf_rmse_m = Rmse(ekf_sq, r.n_gps);
  r.ekf_paper_rmse_m = Rmse(paper_sq, r.n_gps_paper);

  // Heading: the filtered readings (calibrated, still biased) against the truth; the smoothed
  // heading at the same times.
  double compass_sq = 0, ekf_heading_sq = 0, paper_heading_sq = 0;
  for (const auto& seg : filtered.segments) {
    for (const auto& h : seg.heading) {
      if (!std::isfinite(h.heading_rad)) continue;
      const std::optional<Pose2> true_pose = truth_local.At(h.t_unix_s);
      const std::optional<Pose2> ekf = InterpolatePose(track, h.t_unix_s);
      if (!true_pose || !ekf) continue;
      compass_sq += std::pow(WrapAngle(h.heading_rad - true_pose->theta_rad) * kRadToDeg, 2);
      ekf_heading_sq += std::pow(WrapAngle(ekf->theta_rad - true_pose->theta_rad) * kRadToDeg, 2);
      ++r.n_heading;
      if (const auto paper = paper_at(h.t_unix_s)) {
        paper_heading_sq +=
            std::pow(WrapAngle(paper->theta_rad - true_pose->theta_rad) * kRadToDeg, 2);
        ++r.n_heading_paper;
      }
    }
  }
  r.compass_rmse_deg = Rmse(compass_sq, r.n_heading);
  r.ekf_heading_rmse_deg = Rmse(ekf_heading_sq, r.n_heading);
  r.ekf_paper_heading_rmse_deg = Rmse(paper_heading_sq, r.n_heading_paper);

  const ConditionParams condition_params{.dt_s = LabelParams{}.dt_s};
  const double dt_s = condition_params.dt_s;
  const std::vector<std::optional<Condition>> conditions =
      ClassifyConditions(labels, filtered, truth, condition_params);
  for (const auto& c : conditions) {
    if (c) ++r.condition_frames[ConditionName(*c)];
  }
  const std::pair<const char*, ActionLabel Label::*> labelings[] = {
      {"raw", &Label::raw}, {"ekf", &Label::ekf}, {"ekf_paper", &Label::ekf_paper}};
  for (const auto& [name, member] : labelings) {
    std::vector<std::array<Pose2, kLabelSteps>> poses;
    poses.reserve(labels.size());
    for (const Label& l : labels) poses.push_back((l.*member).poses);
    r.labels[name] = ScoreLabels(labels, poses, truth, dt_s);
    for (auto& [condition, e] : ScoreByCondition(labels, poses, conditions, truth, dt_s)) {
      r.by_condition[condition][name] = e;
    }
  }
  return r;
}

QualityReport CombineQuality(const std::vector<QualityReport>& reports) {
  QualityReport all;
  all.episode_id = "all";
  double gps_sq = 0, ekf_sq = 0, compass_sq = 0, ekf_heading_sq = 0;
  double paper_sq = 0, paper_heading_sq = 0;
  std::map<std::string, ErrorSums> label_sums;
  std::map<std::string, std::map<std::string, ErrorSums>> condition_sums;
  for (const QualityReport& r : reports) {
    if (r.n_gps_paper > 0) {
      paper_sq += static_cast<double>(r.n_gps_paper) * r.ekf_paper_rmse_m * r.ekf_paper_rmse_m;
      all.n_gps_paper += r.n_gps_paper;
    }
    if (r.n_heading_paper > 0) {
      paper_heading_sq += static_cast<double>(r.n_heading_paper) * r.ekf_paper_heading_rmse_deg *
                          r.ekf_paper_heading_rmse_deg;
      all.n_heading_paper += r.n_heading_paper;
    }
    for (const auto& [condition, n] : r.condition_frames) all.condition_frames[condition] += n;
    for (const auto& [condition, per_labeling] : r.by_condition) {
      for (const auto& [name, e] : per_labeling) condition_sums[condition][name].Add(e);
    }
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
    for (const auto& [name, e] : r.labels) label_sums[name].Add(e);
  }
  all.gps_rmse_m = Rmse(gps_sq, all.n_gps);
  all.ekf_rmse_m = Rmse(ekf_sq, all.n_gps);
  all.compass_rmse_deg = Rmse(compass_sq, all.n_heading);
  all.ekf_heading_rmse_deg = Rmse(ekf_heading_sq, all.n_heading);
  all.ekf_paper_rmse_m = Rmse(paper_sq, all.n_gps_paper);
  all.ekf_paper_heading_rmse_deg = Rmse(paper_heading_sq, all.n_heading_paper);
  for (const auto& [name, sums] : label_sums) all.labels[name] = sums.Mean();
  for (const auto& [condition, per_labeling] : condition_sums) {
    for (const auto& [name, sums] : per_labeling) all.by_condition[condition][name] = sums.Mean();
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

constexpr int kPlotSize = 800;
constexpr int kPlotMargin = 50;
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
constexpr double kFontScale = 0.5;
const cv::Scalar kBlack(0, 0, 0), kGrey(120, 120, 120), kWhite(255, 255, 255);

// A plot being drawn: the image and its world-to-pixel map.
struct Canvas {
  cv::Mat img;
  PlotMap map;
  double span_m = 10;
};

// A white canvas that shows the bounding box of `points` (at least 10 m across, centred, so a
// stationary episode is not magnified into noise).
Canvas MakeCanvas(const std::vector<cv::Point2d>& points) {
  double min_x = std::numeric_limits<double>::infinity(), max_x = -min_x;
  double min_y = min_x, max_y = -min_x;
  for (const cv::Point2d& p : points) {
    if (!std::isfinite(p.x) || !std::isfinite(p.y)) continue;
    min_x = std::min(min_x, p.x);
    max_x = std::max(max_x, p.x);
    min_y = std::min(min_y, p.y);
    max_y = std::max(max_y, p.y);
  }
  if (!std::isfinite(min_x)) min_x = max_x = min_y = max_y = 0;
  Canvas c;
  c.span_m = std::max({max_x - min_x, max_y - min_y, 10.0});
  const double cx = 0.5 * (min_x + max_x), cy = 0.5 * (min_y + max_y);
  c.map.scale = (kPlotSize - 2 * kPlotMargin) / c.span_m;
  c.map.min_x = cx - 0.5 * c.span_m;
  c.map.max_y = cy + 0.5 * c.span_m;
  c.map.offset_x = kPlotMargin;
  c.map.offset_y = kPlotMargin;
  c.img = cv::Mat(kPlotSize, kPlotSize, CV_8UC3, kWhite);
  return c;
}

// The truth: a black line, broken where the truth has a hole.
void DrawTruth(Canvas& c, const TruthTrack& truth) {
  const auto& tt = truth.times();
  const auto& tp = truth.poses();
  for (std::size_t i = 1; i < tp.size(); ++i) {
    if (tt[i] - tt[i - 1] > kTruthMaxGapS) continue;
    cv::line(c.img, c.map(tp[i - 1].x_m, tp[i - 1].y_m), c.map(tp[i].x_m, tp[i].y_m), kBlack, 2,
             cv::LINE_AA);
  }
}

struct LegendEntry {
  cv::Scalar colour;
  bool line;  // a line, else a dot
  std::string text;
};

// The legend (top left), the title (top right), a scale bar (bottom left) and a north arrow.
void DrawFrame(Canvas& c, const std::string& title, const std::vector<LegendEntry>& legend) {
  constexpr int kRow = 23;
  int width = 250;
  for (const LegendEntry& e : legend) {
    int baseline = 0;
    width = std::max(width, 60 + cv::getTextSize(e.text, kFont, kFontScale, 1, &baseline).width);
  }
  const int bottom = 28 + kRow * static_cast<int>(legend.size() - 1) + 18;
  cv::rectangle(c.img, {10, 10}, {10 + width, bottom}, kWhite, cv::FILLED);
  cv::rectangle(c.img, {10, 10}, {10 + width, bottom}, kGrey, 1);
  for (std::size_t i = 0; i < legend.size(); ++i) {
    const int y = 28 + kRow * static_cast<int>(i);
    if (legend[i].line) {
      cv::line(c.img, {20, y}, {50, y}, legend[i].colour, 2, cv::LINE_AA);
    } else {
      cv::circle(c.img, {35, y}, 3, legend[i].colour, cv::FILLED, cv::LINE_AA);
    }
    cv::putText(c.img, legend[i].text, {60, y + 5}, kFont, kFontScale, kBlack, 1, cv::LINE_AA);
  }

  int baseline = 0;
  const cv::Size ts = cv::getTextSize(title, kFont, kFontScale, 1, &baseline);
  cv::putText(c.img, title, {std::max(20 + width, kPlotSize - 10 - ts.width), 28}, kFont,
              kFontScale, kBlack, 1, cv::LINE_AA);

  // Scale bar: about a fifth of the width; north arrow.
  plot::DrawScaleBarAndNorth(c.img, kPlotSize, c.span_m, c.map.scale, kFontScale,
                             /*white_backing=*/false);
}


}  // namespace

void PlotTrajectories(const std::filesystem::path& png, const FilteredEpisode& filtered,
                      const std::vector<storage::GpsSample>& raw_gps,
                      const std::vector<TrackPoint>& track,
                      const std::vector<storage::TruthSample>& truth) {
  const cv::Scalar kRed(0, 0, 230), kBlue(220, 60, 0);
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
  std::vector<cv::Point2d> bounds;
  for (const Pose2& p : truth_local.poses()) bounds.emplace_back(p.x_m, p.y_m);
  for (const TrackPoint& p : track) bounds.emplace_back(p.pose.x_m, p.pose.y_m);
  Canvas c = MakeCanvas(bounds.empty() ? gps : bounds);
  DrawTruth(c, truth_local);
  // EKF: a blue line per segment, over the truth so their difference shows.
  for (std::size_t i = 1; i < track.size(); ++i) {
    if (track[i].segment != track[i - 1].segment) continue;
    cv::line(c.img, c.map(track[i - 1].pose.x_m, track[i - 1].pose.y_m),
             c.map(track[i].pose.x_m, track[i].pose.y_m), kBlue, 2, cv::LINE_AA);
  }
  const cv::Rect inside(0, 0, kPlotSize, kPlotSize);
  int gps_outside = 0;
  for (const auto& g : gps) {
    const cv::Point p = c.map(g.x, g.y);
    if (!inside.contains(p)) {
      ++gps_outside;
      continue;
    }
    cv::circle(c.img, p, 3, kRed, cv::FILLED, cv::LINE_AA);
  }
  std::string gps_label = "GPS fixes (" + std::to_string(gps.size());
  if (gps_outside > 0) gps_label += ", " + std::to_string(gps_outside) + " off the plot";
  gps_label += ")";
  // Title: the file's name (the episode id when fleetctl writes it).
  DrawFrame(c, png.stem().string(),
            {{kBlack, true, "truth"}, {kRed, false, gps_label}, {kBlue, true, "EKF (smoothed)"}});
  plot::WritePng(png, c.img, "PlotTrajectories");
}

void PlotLabelEndpoints(const std::filesystem::path& png, const FilteredEpisode& filtered,
                        const std::vector<storage::TruthSample>& truth,
                        const std::vector<NamedLabeling>& labelings, double dt_s,
                        int max_per_labeling) {
  if (!std::isfinite(dt_s) || dt_s <= 0) {
    throw std::invalid_argument("PlotLabelEndpoints: dt_s must be positive");
  }
  for (const NamedLabeling& l : labelings) {
    if (l.t_unix_s.size() != l.poses.size()) {
      throw std::invalid_argument("PlotLabelEndpoints: labeling '" + l.name + "' has " +
                                  std::to_string(l.t_unix_s.size()) + " times and " +
                                  std::to_string(l.poses.size()) + " pose sets");
    }
  }
  // BGR: orange, blue, green, magenta, teal, brown.
  const cv::Scalar kColours[] = {{0, 140, 255}, {220, 60, 0},  {40, 160, 40},
                                 {200, 0, 200}, {160, 160, 0}, {30, 60, 120}};
  const geo::LocalFrame frame = FrameFor(filtered, truth);
  const TruthTrack truth_local = TruthInFrame(truth, frame);

  // Endpoints per labeling: T_t * p_8 in the local frame.
  std::vector<std::vector<cv::Point2d>> ends(labelings.size());
  std::vector<cv::Point2d> bounds;
  for (const Pose2& p : truth_local.poses()) bounds.emplace_back(p.x_m, p.y_m);
  for (std::size_t l = 0; l < labelings.size(); ++l) {
    const NamedLabeling& lab = labelings[l];
    const std::size_t n = lab.poses.size();
    const std::size_t stride =
        max_per_labeling > 0
            ? std::max<std::size_t>(1, (n + static_cast<std::size_t>(max_per_labeling) - 1) /
                                           static_cast<std::size_t>(max_per_labeling))
            : 1;
    for (std::size_t i = 0; i < n; i += stride) {
      const Pose2& p8 = lab.poses[i][kLabelSteps - 1];
      if (!std::isfinite(p8.x_m) || !std::isfinite(p8.y_m)) continue;
      const std::optional<Pose2> at = truth_local.At(lab.t_unix_s[i]);
      if (!at) continue;
      const Eigen::Vector2d e = at->Apply({p8.x_m, p8.y_m});
      ends[l].emplace_back(e.x(), e.y());
    }
  }
  Canvas c = MakeCanvas(bounds);
  DrawTruth(c, truth_local);
  std::vector<LegendEntry> legend = {{kBlack, true, "truth"}};
  for (std::size_t l = 0; l < labelings.size(); ++l) {
    const cv::Scalar& colour = kColours[l % std::size(kColours)];
    for (const cv::Point2d& e : ends[l]) {
      cv::circle(c.img, c.map(e.x, e.y), 2, colour, cv::FILLED, cv::LINE_AA);
    }
    legend.push_back({colour, false,
                      labelings[l].name + " p_8 (" + std::to_string(ends[l].size()) + ")"});
  }
  DrawFrame(c, png.stem().string(), legend);
  plot::WritePng(png, c.img, "PlotLabelEndpoints");
}

}  // namespace erz::eval
