// Stage 3, "labels": raw, EKF and paper-EKF action labels per front frame (see pipeline/labels.h).
#include "pipeline/labels.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <utility>

namespace erz::pipeline {
namespace {

// Slack for comparing times computed along different paths (well below a microsecond).
constexpr double kTimeEps = 1e-6;

void CheckParams(const LabelParams& p) {
  const auto need = [](bool ok, const char* what) {
    if (!ok) throw std::invalid_argument(std::string("LabelParams: ") + what);
  };
  need(std::isfinite(p.dt_s) && p.dt_s > 0, "dt_s must be finite and > 0");
  need(std::isfinite(p.max_linear_mps) && p.max_linear_mps > 0, "max_linear_mps must be > 0");
  need(std::isfinite(p.max_angular_rps) && p.max_angular_rps > 0, "max_angular_rps must be > 0");
  need(std::isfinite(p.stationary_v_mps) && p.stationary_v_mps >= 0,
       "stationary_v_mps must be >= 0");
  need(std::isfinite(p.stationary_w_rps) && p.stationary_w_rps >= 0,
       "stationary_w_rps must be >= 0");
  need(std::isfinite(p.stationary_motion_m) && p.stationary_motion_m >= 0,
       "stationary_motion_m must be >= 0");
  need(std::isfinite(p.end_margin_s) && p.end_margin_s >= 0, "end_margin_s must be >= 0");
  need(!p.camera.empty(), "camera must not be empty");
}

// The step of a segment's uniform grid (10 Hz when it has a single sample).
double GridStep(const FilteredSegment& seg) {
  const std::size_t n = seg.t_unix_s.size();
  return n > 1 ? (seg.t_unix_s.back() - seg.t_unix_s.front()) / static_cast<double>(n - 1) : 0.1;
}

// The grid sample in force at t: the latest at or before it.
std::size_t SampleAt(const FilteredSegment& seg, double t) {
  const auto it = std::upper_bound(seg.t_unix_s.begin(), seg.t_unix_s.end(), t + kTimeEps * 1e-3);
  return it == seg.t_unix_s.begin() ? 0 : static_cast<std::size_t>(it - seg.t_unix_s.begin()) - 1;
}

// The commands as the robot was told, each grid sample's command held until the next sample,
// integrated exactly piece by piece. Times relative to t: Unix seconds carry only 0.24 us, while
// a grid time minus t is exact.
ActionLabel RawLabel(const FilteredSegment& seg, double t, const LabelParams& p) {
  ActionLabel out;
  const std::size_t n = seg.t_unix_s.size();
  std::size_t i = SampleAt(seg, t);
  Pose2 pose;
  double tau = 0;
  for (int k = 1; k <= kLabelSteps; ++k) {
    const double t_end = k * p.dt_s;
    double sum_v = 0, sum_w = 0;
    while (tau < t_end) {
      const double next = i + 1 < n ? std::min(seg.t_unix_s[i + 1] - t, t_end) : t_end;
      const double h = next - tau;
      const double v = seg.linear[i] * p.max_linear_mps;
      const double w = seg.angular[i] * p.max_angular_rps;
      pose = pose * UnicycleStep(v, w, h);
      sum_v += v * h;
      sum_w += w * h;
      tau = next;
      while (i + 1 < n && seg.t_unix_s[i + 1] - t <= tau) ++i;
    }
    out.poses[k - 1] = pose;
    out.v_mps[k - 1] = sum_v / p.dt_s;
    out.w_rps[k - 1] = sum_w / p.dt_s;
  }
  return out;
}

// The constant (v, w) whose exact unicycle step over dt carries a to b: w = dtheta / dt, and v
// from the chord, |chord| = v dt sinc(dtheta / 2), signed by whether b lies ahead of a.
std::pair<double, double> InvertStep(const Pose2& a, const Pose2& b, double dt) {
  const Pose2 rel = a.Inverse() * b;
  const double half = 0.5 * rel.theta_rad;
  const double sinc = std::abs(half) < 1e-6 ? 1.0 - half * half / 6.0 : std::sin(half) / half;
  const double chord = std::hypot(rel.x_m, rel.y_m);
  const double ahead = rel.x_m * std::cos(half) + rel.y_m * std::sin(half);
  const double v = chord / (dt * sinc);
  return {ahead < 0 ? -v : v, rel.theta_rad / dt};
}

// Whether the robot stands still over the window of grid samples [i0, i1]: by the wheels where
// any sample has wheel data, else by the smoothed poses (translation and rotation).
bool Stationary(const FilteredSegment& seg, std::size_t i0, std::size_t i1,
                const std::array<Pose2, kLabelSteps + 1>& world, const LabelParams& p) {
  bool any_wheel = false;
  for (std::size_t i = i0; i <= i1; ++i) {
    const double v = seg.wheel_v_mps[i], w = seg.wheel_w_rps[i];
    if (!std::isfinite(v) || !std::isfinite(w)) continue;
    any_wheel = true;
    if (std::abs(v) >= p.stationary_v_mps || std::abs(w) >= p.stationary_w_rps) return false;
  }
  if (any_wheel) return true;
  const Pose2 inv0 = world[0].Inverse();
  const double max_turn = p.stationary_w_rps * kLabelSteps * p.dt_s;
  for (const Pose2& q : world) {
    const Pose2 rel = inv0 * q;
    if (std::hypot(rel.x_m, rel.y_m) >= p.stationary_motion_m ||
        std::abs(rel.theta_rad) >= max_turn) {
      return false;
    }
  }
  return true;
}

// The label of a track's poses world[0..N] (at t, t + dt, ...): poses relative to world[0] and
// the velocities between them.
ActionLabel TrackLabel(const std::array<Pose2, kLabelSteps + 1>& world, double dt_s) {
  ActionLabel out;
  const Pose2 inv0 = world[0].Inverse();
  Pose2 prev;
  for (int k = 0; k < kLabelSteps; ++k) {
    const Pose2 p = inv0 * world[k + 1];
    const auto [v, w] = InvertStep(prev, p, dt_s);
    out.poses[k] = p;
    out.v_mps[k] = v;
    out.w_rps[k] = w;
    prev = p;
  }
  return out;
}

ActionLabel NanLabel() {
  constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  ActionLabel out;
  out.poses.fill(Pose2{kNaN, kNaN, kNaN});
  out.v_mps.fill(kNaN);
  out.w_rps.fill(kNaN);
  return out;
}

// The track's poses at t, t + dt, ..., t + N dt; false where the track does not cover them.
bool WindowPoses(const std::vector<TrackPoint>& track, double t, double dt_s, double max_gap,
                 std::array<Pose2, kLabelSteps + 1>& world) {
  for (int k = 0; k <= kLabelSteps; ++k) {
    const auto pose = InterpolatePose(track, t + k * dt_s, max_gap);
    if (!pose) return false;
    world[k] = *pose;
  }
  return true;
}

[[noreturn]] void LabelsDecodeFail(const std::string& what) {
  throw std::invalid_argument("decoding labels: " + what);
}

}  // namespace

nlohmann::json LabelParams::ToJson() const {
  return {{"version", kVersion},
          {"dt_s", dt_s},
          {"steps", kLabelSteps},
          {"max_linear_mps", max_linear_mps},
          {"max_angular_rps", max_angular_rps},
          {"stationary_v_mps", stationary_v_mps},
          {"stationary_w_rps", stationary_w_rps},
          {"stationary_motion_m", stationary_motion_m},
          {"end_margin_s", end_margin_s},
          {"camera", camera}};
}

std::optional<Pose2> InterpolatePose(const std::vector<TrackPoint>& track, double t_unix_s,
                                     double max_gap_s) {
  if (track.empty() || !std::isfinite(t_unix_s)) return std::nullopt;
  const auto it = std::lower_bound(track.begin(), track.end(), t_unix_s,
                                   [](const TrackPoint& p, double t) { return p.t_unix_s < t; });
  if (it == track.end()) return std::nullopt;
  if (it->t_unix_s == t_unix_s) return it->pose;
  if (it == track.begin()) return std::nullopt;
  const TrackPoint& a = *(it - 1);
  const TrackPoint& b = *it;
  const double gap = b.t_unix_s - a.t_unix_s;
  if (a.segment != b.segment || gap > max_gap_s + kTimeEps) return std::nullopt;
  const double f = (t_unix_s - a.t_unix_s) / gap;
  return Pose2{a.pose.x_m + f * (b.pose.x_m - a.pose.x_m),
               a.pose.y_m + f * (b.pose.y_m - a.pose.y_m),
               WrapAngle(a.pose.theta_rad + f * WrapAngle(b.pose.theta_rad - a.pose.theta_rad))};
}

std::vector<Label> MakeLabels(const FilteredEpisode& filtered, const std::vector<TrackPoint>& track,
                              const std::vector<storage::Frame>& frames, const LabelParams& params,
                              const std::vector<TrackPoint>* paper_track) {
  CheckParams(params);
  const auto& segments = filtered.segments;
  for (std::size_t s = 0; s < segments.size(); ++s) {
    const auto& seg = segments[s];
    const std::size_t n = seg.t_unix_s.size();
    if (n == 0 || seg.linear.size() != n || seg.angular.size() != n ||
        seg.wheel_v_mps.size() != n || seg.wheel_w_rps.size() != n) {
      throw std::invalid_argument("MakeLabels: filtered segment " + std::to_string(s) +
                                  " is empty or has grid columns of different lengths");
    }
  }
  const double window = kLabelSteps * params.dt_s;
  // No label this close to a segment's end (EVALUATION.md: 2.7 s), and never without a window.
  const double margin = std::max(window, params.end_margin_s);

  // When to label: every frame of the camera, else a dt grid over each segment.
  std::vector<std::pair<double, std::int64_t>> when;
  for (const auto& f : frames) {
    if (f.camera == params.camera && std::isfinite(f.t_unix_s))
      when.emplace_back(f.t_unix_s, f.seq);
  }
  std::sort(when.begin(), when.end());
  when.erase(std::unique(when.begin(), when.end()), when.end());
  if (when.empty()) {
    for (const auto& seg : segments) {
      const double t0 = seg.t_unix_s.front();
      for (int j = 0; t0 + j * params.dt_s + margin <= seg.t_unix_s.back() + kTimeEps; ++j) {
        when.emplace_back(t0 + j * params.dt_s, -1);
      }
    }
  }

  std::vector<Label> out;
  std::size_t s = 0;  // `when` is sorted and segments are in time order
  for (const auto& [t, seq] : when) {
    while (s < segments.size() && segments[s].t_unix_s.back() < t + margin - kTimeEps) ++s;
    if (s == segments.size()) break;
    const FilteredSegment& seg = segments[s];
    if (t < seg.t_unix_s.front()) continue;  // before the segment, or between two
    // The smoothed poses at t, t + dt, ..., t + N dt.
    const double max_gap = 2 * GridStep(seg);
    std::array<Pose2, kLabelSteps + 1> world;
    if (!WindowPoses(track, t, params.dt_s, max_gap, world)) continue;
    if (Stationary(seg, SampleAt(seg, t), SampleAt(seg, t + window), world, params)) continue;

    Label label;
    label.t_unix_s = t;
    label.frame_seq = seq;
    label.segment = static_cast<int>(s);
    label.raw = RawLabel(seg, t, params);
    label.ekf = TrackLabel(world, params.dt_s);
    std::array<Pose2, kLabelSteps + 1> paper;
    label.ekf_paper = paper_track && WindowPoses(*paper_track, t, params.dt_s, max_gap, paper)
                          ? TrackLabel(paper, params.dt_s)
                          : NanLabel();
    out.push_back(label);
  }
  return out;
}

namespace {

// The columns every labeling table shares (t, frame_seq, segment), then one action set's
// columns <prefix>x<k>, y, theta, v, w for k in 1..8 ("raw_x1", or "x1" with no prefix).
template <typename Row>
void EncodeKeys(Table& t, const std::vector<Row>& rows) {
  auto& c_t = t.Add("t");
  auto& c_seq = t.Add("frame_seq");
  auto& c_seg = t.Add("segment");
  for (const Row& r : rows) {
    c_t.push_back(r.t_unix_s);
    c_seq.push_back(static_cast<double>(r.frame_seq));
    c_seg.push_back(static_cast<double>(r.segment));
  }
}

std::string ActionColumn(const std::string& prefix, const char* what, int k) {
  return prefix + what + std::to_string(k);
}

template <typename Row, typename Get>
void EncodeActions(Table& t, const std::vector<Row>& rows, const std::string& prefix, Get get) {
  for (int k = 1; k <= kLabelSteps; ++k) {
    auto& x = t.Add(ActionColumn(prefix, "x", k));
    auto& y = t.Add(ActionColumn(prefix, "y", k));
    auto& th = t.Add(ActionColumn(prefix, "theta", k));
    auto& v = t.Add(ActionColumn(prefix, "v", k));
    auto& w = t.Add(ActionColumn(prefix, "w", k));
    for (const Row& r : rows) {
      const ActionLabel& a = get(r);
      x.push_back(a.poses[k - 1].x_m);
      y.push_back(a.poses[k - 1].y_m);
      th.push_back(a.poses[k - 1].theta_rad);
      v.push_back(a.v_mps[k - 1]);
      w.push_back(a.w_rps[k - 1]);
    }
  }
}

// Validates table `name` and returns it with a column getter that fails naming what is missing.
struct TableReader {
  const Table& t;
  std::string name;
  const std::vector<double>& col(const std::string& column) const {
    if (!t.Has(column)) LabelsDecodeFail("table '" + name + "' has no column '" + column + "'");
    return t.Col(column);
  }
};

TableReader OpenTable(const Tables& tables, const std::string& name) {
  const auto it = tables.find(name);
  if (it == tables.end()) LabelsDecodeFail("no table '" + name + "'");
  try {
    it->second.Validate();
  } catch (const std::invalid_argument& e) {
    LabelsDecodeFail("table '" + name + "': " + e.what());
  }
  return {it->second, name};
}

template <typename Row>
std::vector<Row> DecodeKeys(const TableReader& r) {
  const auto& c_t = r.col("t");
  const auto& c_seq = r.col("frame_seq");
  const auto& c_seg = r.col("segment");
  const std::size_t n = r.t.rows();
  std::vector<Row> out(n);
  for (std::size_t i = 0; i < n; ++i) {
    const std::string row = "row " + std::to_string(i);
    if (!std::isfinite(c_t[i])) LabelsDecodeFail(row + ": t is not finite");
    // Whole numbers that a double holds exactly.
    if (!(c_seq[i] >= -1 && c_seq[i] <= 9.0e15) || c_seq[i] != std::floor(c_seq[i])) {
      LabelsDecodeFail(row + ": frame_seq " + std::to_string(c_seq[i]) +
                       " is not a whole number >= -1");
    }
    if (!(c_seg[i] >= 0 && c_seg[i] <= 2.0e9) || c_seg[i] != std::floor(c_seg[i])) {
      LabelsDecodeFail(row + ": segment " + std::to_string(c_seg[i]) +
                       " is not a whole number >= 0");
    }
    out[i].t_unix_s = c_t[i];
    out[i].frame_seq = static_cast<std::int64_t>(c_seq[i]);
    out[i].segment = static_cast<int>(c_seg[i]);
  }
  return out;
}

template <typename Row, typename Get>
void DecodeActions(const TableReader& r, std::vector<Row>& rows, const std::string& prefix,
                   Get get) {
  for (int k = 1; k <= kLabelSteps; ++k) {
    const auto& x = r.col(ActionColumn(prefix, "x", k));
    const auto& y = r.col(ActionColumn(prefix, "y", k));
    const auto& th = r.col(ActionColumn(prefix, "theta", k));
    const auto& v = r.col(ActionColumn(prefix, "v", k));
    const auto& w = r.col(ActionColumn(prefix, "w", k));
    for (std::size_t i = 0; i < rows.size(); ++i) {
      ActionLabel& a = get(rows[i]);
      a.poses[k - 1] = {x[i], y[i], th[i]};
      a.v_mps[k - 1] = v[i];
      a.w_rps[k - 1] = w[i];
    }
  }
}

}  // namespace

Tables EncodeLabels(const std::vector<Label>& labels) {
  Tables out;
  Table& t = out["labels"];
  EncodeKeys(t, labels);
  EncodeActions(t, labels, "raw_", [](const Label& l) -> const ActionLabel& { return l.raw; });
  EncodeActions(t, labels, "ekf_", [](const Label& l) -> const ActionLabel& { return l.ekf; });
  EncodeActions(t, labels, "ekf_paper_",
                [](const Label& l) -> const ActionLabel& { return l.ekf_paper; });
  return out;
}

std::vector<Label> DecodeLabels(const Tables& tables) {
  const TableReader r = OpenTable(tables, "labels");
  std::vector<Label> out = DecodeKeys<Label>(r);
  DecodeActions(r, out, "raw_", [](Label& l) -> ActionLabel& { return l.raw; });
  DecodeActions(r, out, "ekf_", [](Label& l) -> ActionLabel& { return l.ekf; });
  if (r.t.Has("ekf_paper_x1")) {
    DecodeActions(r, out, "ekf_paper_", [](Label& l) -> ActionLabel& { return l.ekf_paper; });
  } else {  // version 1: no paper labeling
    for (Label& l : out) l.ekf_paper = NanLabel();
  }
  return out;
}

Tables EncodeLabeling(const std::vector<LabelingRow>& rows) {
  Tables out;
  Table& t = out["labeling"];
  EncodeKeys(t, rows);
  EncodeActions(t, rows, "", [](const LabelingRow& l) -> const ActionLabel& { return l.action; });
  return out;
}

std::vector<LabelingRow> DecodeLabeling(const Tables& tables) {
  const TableReader r = OpenTable(tables, "labeling");
  std::vector<LabelingRow> out = DecodeKeys<LabelingRow>(r);
  DecodeActions(r, out, "", [](LabelingRow& l) -> ActionLabel& { return l.action; });
  return out;
}

}  // namespace erz::pipeline
