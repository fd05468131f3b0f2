// Stage 1, "filter": raw streams -> clean, uniformly resampled segments (see pipeline/filter.h).
#include "pipeline/filter.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>

#include "common/se2.h"

namespace erz::pipeline {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
// A time above this is not Unix seconds (year 5138); below it and above 1e11/1000 it is plainly
// milliseconds.
constexpr double kMsThreshold = 1e11;
// Of a long pause, this much (at most) is kept at each end so the smoother sees the robot stop
// and start from rest; only the middle is cut.
constexpr double kPauseKeepS = 1.0;

// Every reason FilterReport counts, so a report always lists all of them (zeros included).
const char* const kCountKeys[] = {"control_nonfinite",
                                  "control_time_invalid",
                                  "control_duplicate",
                                  "control_reordered",
                                  "control_clamped",
                                  "control_no_gps",
                                  "time_ms_repaired_control",
                                  "time_ms_repaired_gps",
                                  "time_ms_repaired_imu",
                                  "gps_nan",
                                  "gps_no_fix",
                                  "gps_out_of_range",
                                  "gps_time_invalid",
                                  "gps_duplicate",
                                  "gps_reordered",
                                  "gps_jump",
                                  "gps_reanchored",
                                  "imu_time_invalid",
                                  "imu_duplicate",
                                  "imu_reordered",
                                  "heading_nonfinite",
                                  "mag_fit_circle",
                                  "mag_fit_minmax",
                                  "pauses_cut",
                                  "splits_control_gap",
                                  "splits_gps_gap",
                                  "splits_gps_reanchor",
                                  "segments_dropped_short",
                                  "segments_dropped_still",
                                  "segments_kept"};

void CheckParams(const FilterParams& p) {
  const auto need = [](bool ok, const char* what) {
    if (!ok) throw std::invalid_argument(std::string("FilterParams: ") + what);
  };
  const auto finite = [](double v) { return std::isfinite(v); };
  need(finite(p.rate_hz) && p.rate_hz > 0, "rate_hz must be finite and > 0");
  need(finite(p.pause_threshold) && p.pause_threshold >= 0, "pause_threshold must be >= 0");
  need(finite(p.pause_min_s) && p.pause_min_s >= 0, "pause_min_s must be >= 0");
  need(finite(p.control_gap_s) && p.control_gap_s > 0, "control_gap_s must be > 0");
  need(finite(p.gps_gap_s) && p.gps_gap_s > 0, "gps_gap_s must be > 0");
  need(finite(p.gps_max_speed_mps) && p.gps_max_speed_mps > 0, "gps_max_speed_mps must be > 0");
  need(finite(p.gps_noise_allowance_m) && p.gps_noise_allowance_m >= 0,
       "gps_noise_allowance_m must be >= 0");
  need(finite(p.gps_reanchor_s) && p.gps_reanchor_s >= 0, "gps_reanchor_s must be >= 0");
  need(finite(p.min_segment_s) && p.min_segment_s >= 0, "min_segment_s must be >= 0");
  need(finite(p.min_motion_m) && p.min_motion_m >= 0, "min_motion_m must be >= 0");
  need(finite(p.wheel_radius_m) && p.wheel_radius_m > 0, "wheel_radius_m must be > 0");
  need(finite(p.track_m) && p.track_m > 0, "track_m must be > 0");
}

// Repairs one timestamp in place: false when it cannot be Unix seconds.
bool RepairTime(double* t, std::int64_t* ms_repaired) {
  if (!std::isfinite(*t) || *t < 0) return false;
  if (*t > kMsThreshold) {
    *t /= 1000.0;
    ++*ms_repaired;
  }
  return *t <= kMsThreshold;
}

// Sorts rows by time (stably, so the first of equal times wins), counting rows that came
// earlier than a row before them, then drops rows whose time repeats an earlier row's
// (`same_key` narrows "repeat", e.g. to the same IMU kind).
template <typename Row, typename SameKey>
void SortAndDedupe(std::vector<Row>* rows, std::int64_t* reordered, std::int64_t* duplicate,
                   SameKey same_key) {
  double latest = -std::numeric_limits<double>::infinity();
  for (const Row& r : *rows) {
    if (r.t_unix_s < latest) ++*reordered;
    latest = std::max(latest, r.t_unix_s);
  }
  std::stable_sort(rows->begin(), rows->end(),
                   [](const Row& a, const Row& b) { return a.t_unix_s < b.t_unix_s; });
  std::vector<Row> out;
  out.reserve(rows->size());
  for (const Row& r : *rows) {
    bool dup = false;
    for (auto it = out.rbegin(); it != out.rend() && it->t_unix_s == r.t_unix_s; ++it) {
      if (same_key(*it, r)) {
        dup = true;
        break;
      }
    }
    if (dup) {
      ++*duplicate;
    } else {
      out.push_back(r);
    }
  }
  *rows = std::move(out);
}

struct Counts {
  std::map<std::string, std::int64_t>& m;
  std::int64_t& operator[](const char* key) { return m.at(key); }
};

std::vector<storage::ControlSample> CleanControl(const std::vector<storage::ControlSample>& in,
                                                 Counts c) {
  std::vector<storage::ControlSample> out;
  out.reserve(in.size());
  for (storage::ControlSample s : in) {
    if (!std::isfinite(s.t_unix_s) || !std::isfinite(s.linear) || !std::isfinite(s.angular)) {
      ++c["control_nonfinite"];
      continue;
    }
    if (!RepairTime(&s.t_unix_s, &c["time_ms_repaired_control"])) {
      ++c["control_time_invalid"];
      continue;
    }
    if (std::abs(s.linear) > 1 || std::abs(s.angular) > 1) {
      ++c["control_clamped"];
      s.linear = std::clamp(s.linear, -1.0, 1.0);
      s.angular = std::clamp(s.angular, -1.0, 1.0);
    }
    out.push_back(s);
  }
  SortAndDedupe(&out, &c["control_reordered"], &c["control_duplicate"],
                [](const auto&, const auto&) { return true; });
  return out;
}

std::vector<storage::GpsSample> CleanGps(const std::vector<storage::GpsSample>& in, Counts c) {
  std::vector<storage::GpsSample> out;
  out.reserve(in.size());
  for (storage::GpsSample s : in) {
    if (s.lat_deg == 1000.0 && s.lon_deg == 1000.0) {
      ++c["gps_no_fix"];
      continue;
    }
    if (!std::isfinite(s.t_unix_s) || !std::isfinite(s.lat_deg) || !std::isfinite(s.lon_deg)) {
      ++c["gps_nan"];
      continue;
    }
    // (0, 0) is what receivers without a fix report too; no rover drives in the Gulf of Guinea.
    if (s.lat_deg == 0.0 && s.lon_deg == 0.0) {
      ++c["gps_no_fix"];
      continue;
    }
    if (!geo::IsValidLatLon(s.lat_deg, s.lon_deg)) {
      ++c["gps_out_of_range"];
      continue;
    }
    if (!RepairTime(&s.t_unix_s, &c["time_ms_repaired_gps"])) {
      ++c["gps_time_invalid"];
      continue;
    }
    out.push_back(s);
  }
  SortAndDedupe(&out, &c["gps_reordered"], &c["gps_duplicate"],
                [](const auto&, const auto&) { return true; });
  return out;
}

// The speed gate. A fix beyond the reach of the last accepted fix (max speed * elapsed time +
// noise allowance) starts or extends a "jump run" of mutually consistent rejected fixes; a run
// that persists gps_reanchor_s is the new truth: its fixes are accepted and the time of its first
// fix is returned in `reanchors` (segments split there: the position is discontinuous). A fix
// reachable from both the last accepted fix and the run goes to whichever it fits better
// relative to the reach, so a long jump does not leak in once the reach has grown past it.
std::vector<GpsFix> GateJumps(const std::vector<GpsFix>& fixes, const FilterParams& p, Counts c,
                              std::vector<double>* reanchors) {
  std::vector<GpsFix> accepted, run;
  const auto dist = [](const GpsFix& a, const GpsFix& b) {
    return std::hypot(a.east_m - b.east_m, a.north_m - b.north_m);
  };
  const auto reach = [&](const GpsFix& from, const GpsFix& to) {
    return p.gps_max_speed_mps * (to.t_unix_s - from.t_unix_s) + p.gps_noise_allowance_m;
  };
  for (const GpsFix& f : fixes) {
    if (accepted.empty()) {
      accepted.push_back(f);
      continue;
    }
    const double reach_acc = reach(accepted.back(), f);
    const double d_acc = dist(accepted.back(), f);
    const bool ok_acc = d_acc <= reach_acc;
    bool ok_run = false;
    double fit_run = 0;
    if (!run.empty()) {
      const double reach_run = reach(run.back(), f);
      const double d_run = dist(run.back(), f);
      ok_run = d_run <= reach_run;
      fit_run = reach_run > 0 ? d_run / reach_run : 0;
    }
    const double fit_acc = reach_acc > 0 ? d_acc / reach_acc : 0;
    if (ok_acc && (!ok_run || fit_acc <= fit_run)) {
      c["gps_jump"] += static_cast<std::int64_t>(run.size());
      run.clear();
      accepted.push_back(f);
      continue;
    }
    if (!ok_run) {
      c["gps_jump"] += static_cast<std::int64_t>(run.size());
      run.clear();
    }
    run.push_back(f);
    if (run.back().t_unix_s - run.front().t_unix_s >= p.gps_reanchor_s) {
      ++c["gps_reanchored"];
      reanchors->push_back(run.front().t_unix_s);
      accepted.insert(accepted.end(), run.begin(), run.end());
      run.clear();
    }
  }
  c["gps_jump"] += static_cast<std::int64_t>(run.size());
  return accepted;
}

// Hard-iron centre of the horizontal magnetometer axes (y, z). Returns false when the algebraic
// (Kasa) circle fit is degenerate or implausible.
bool FitCircle(const std::vector<Eigen::Vector2d>& pts, Eigen::Vector2d* centre) {
  if (pts.size() < 5) return false;
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (const auto& q : pts) mean += q;
  mean /= static_cast<double>(pts.size());
  // Centred: (u - a)^2 + (w - b)^2 = r^2  <=>  u^2 + w^2 = 2a u + 2b w + (r^2 - a^2 - b^2).
  Eigen::Matrix3d ata = Eigen::Matrix3d::Zero();
  Eigen::Vector3d atb = Eigen::Vector3d::Zero();
  for (const auto& q : pts) {
    const Eigen::Vector2d d = q - mean;
    const Eigen::Vector3d row(2 * d.x(), 2 * d.y(), 1.0);
    ata += row * row.transpose();
    atb += row * d.squaredNorm();
  }
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(ata, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const auto& sv = svd.singularValues();
  if (!(sv(0) > 0) || sv(2) < 1e-9 * sv(0)) return false;
  const Eigen::Vector3d sol = svd.solve(atb);
  const Eigen::Vector2d ab(sol(0), sol(1));
  const double r2 = sol(2) + ab.squaredNorm();
  if (!std::isfinite(r2) || r2 <= 0) return false;
  const double r = std::sqrt(r2);
  // Plausible: points near the circle, and spread over enough of it to pin the centre down.
  double sq = 0;
  std::vector<double> angles;
  angles.reserve(pts.size());
  for (const auto& q : pts) {
    const Eigen::Vector2d d = q - mean - ab;
    sq += std::pow(d.norm() - r, 2);
    angles.push_back(std::atan2(d.y(), d.x()));
  }
  if (std::sqrt(sq / static_cast<double>(pts.size())) > 0.2 * r) return false;
  std::sort(angles.begin(), angles.end());
  double max_gap = angles.front() + 2 * kPi - angles.back();
  for (std::size_t i = 1; i < angles.size(); ++i)
    max_gap = std::max(max_gap, angles[i] - angles[i - 1]);
  if (max_gap > 1.5 * kPi) return false;  // less than a quarter circle covered
  *centre = mean + ab;
  return true;
}

std::vector<HeadingReading> Headings(const std::vector<storage::ImuSample>& in, Counts c,
                                     std::string* source) {
  std::vector<storage::ImuSample> compass, mag;
  for (storage::ImuSample s : in) {
    const bool is_compass = s.kind == "compass";
    if (!is_compass && s.kind != "mag") continue;
    if (!RepairTime(&s.t_unix_s, &c["time_ms_repaired_imu"])) {
      ++c["imu_time_invalid"];
      continue;
    }
    if (!std::isfinite(s.x) || (!is_compass && (!std::isfinite(s.y) || !std::isfinite(s.z)))) {
      ++c["heading_nonfinite"];
      continue;
    }
    (is_compass ? compass : mag).push_back(s);
  }
  const auto any = [](const auto&, const auto&) { return true; };
  SortAndDedupe(&compass, &c["imu_reordered"], &c["imu_duplicate"], any);
  SortAndDedupe(&mag, &c["imu_reordered"], &c["imu_duplicate"], any);

  std::vector<HeadingReading> out;
  if (!compass.empty()) {
    *source = "compass";
    for (const auto& s : compass) out.push_back({s.t_unix_s, geo::CompassDegToEnuRad(s.x)});
    return out;
  }
  if (mag.empty()) {
    *source = "none";
    return out;
  }
  *source = "mag";
  std::vector<Eigen::Vector2d> pts;
  pts.reserve(mag.size());
  for (const auto& s : mag) pts.emplace_back(s.y, s.z);
  Eigen::Vector2d centre;
  if (FitCircle(pts, &centre)) {
    ++c["mag_fit_circle"];
  } else {
    ++c["mag_fit_minmax"];
    Eigen::Vector2d lo = pts.front(), hi = pts.front();
    for (const auto& q : pts) {
      lo = lo.cwiseMin(q);
      hi = hi.cwiseMax(q);
    }
    centre = 0.5 * (lo + hi);
  }
  // Facing compass heading psi, north in the body is y = h sin(psi), z = -h cos(psi).
  for (std::size_t i = 0; i < mag.size(); ++i) {
    const Eigen::Vector2d h = pts[i] - centre;
    const double psi_deg = std::atan2(h.x(), -h.y()) * 180.0 / kPi;
    if (!std::isfinite(psi_deg)) {  // absurd counts (overflowing the fit)
      ++c["heading_nonfinite"];
      continue;
    }
    out.push_back({mag[i].t_unix_s, geo::CompassDegToEnuRad(psi_deg)});
  }
  return out;
}

// Wheel speeds of one control sample (NaN without a full set of rpm).
void WheelSpeeds(const storage::ControlSample& s, const FilterParams& p, double* v, double* w) {
  for (double r : s.rpm) {
    if (!std::isfinite(r)) {
      *v = *w = kNaN;
      return;
    }
  }
  const double k = p.wheel_radius_m * 2 * kPi / 60.0;
  const double left = 0.5 * (s.rpm[0] + s.rpm[2]);
  const double right = 0.5 * (s.rpm[1] + s.rpm[3]);
  *v = k * 0.5 * (left + right);
  *w = k * (right - left) / p.track_m;
}

// Resamples control samples [a, b] (indices) onto the rate_hz grid.
FilteredSegment Resample(const std::vector<storage::ControlSample>& ctl, std::size_t a,
                         std::size_t b, const FilterParams& p) {
  FilteredSegment seg;
  const double step = 1.0 / p.rate_hz;
  const double t0 = ctl[a].t_unix_s;
  const auto n =
      static_cast<std::size_t>(std::floor((ctl[b].t_unix_s - t0) * p.rate_hz + 1e-3)) + 1;
  std::vector<double> v(b - a + 1), w(b - a + 1);
  for (std::size_t i = a; i <= b; ++i) WheelSpeeds(ctl[i], p, &v[i - a], &w[i - a]);
  std::size_t j = a;  // the latest sample at or before the grid time
  for (std::size_t k = 0; k < n; ++k) {
    const double t = t0 + static_cast<double>(k) * step;
    while (j < b && ctl[j + 1].t_unix_s <= t) ++j;
    seg.t_unix_s.push_back(t);
    seg.linear.push_back(ctl[j].linear);
    seg.angular.push_back(ctl[j].angular);
    const std::size_t i = j - a;
    if (j < b) {
      const double f = (t - ctl[j].t_unix_s) / (ctl[j + 1].t_unix_s - ctl[j].t_unix_s);
      const auto lerp = [&](const std::vector<double>& x) {
        if (std::isfinite(x[i]) && std::isfinite(x[i + 1])) return x[i] + f * (x[i + 1] - x[i]);
        return f < 0.5 ? x[i] : x[i + 1];
      };
      seg.wheel_v_mps.push_back(lerp(v));
      seg.wheel_w_rps.push_back(lerp(w));
    } else {
      seg.wheel_v_mps.push_back(v[i]);
      seg.wheel_w_rps.push_back(w[i]);
    }
  }
  return seg;
}

// Distance travelled: wheel odometry where known; with no wheel data at all, the farthest GPS fix
// from the segment's first one.
double Motion(const FilteredSegment& seg, double step) {
  double d = 0;
  bool any = false;
  for (double v : seg.wheel_v_mps) {
    if (std::isfinite(v)) {
      d += std::abs(v) * step;
      any = true;
    }
  }
  if (any) return d;
  for (const auto& f : seg.gps) {
    d = std::max(
        d, std::hypot(f.east_m - seg.gps.front().east_m, f.north_m - seg.gps.front().north_m));
  }
  return d;
}

// Indices [lo, hi) of the time-sorted `rows` with lo_t <= t < hi_t.
template <typename Row>
std::pair<std::size_t, std::size_t> TimeRange(const std::vector<Row>& rows, double lo_t,
                                              double hi_t) {
  const auto cmp = [](const Row& r, double t) { return r.t_unix_s < t; };
  const auto lo = std::lower_bound(rows.begin(), rows.end(), lo_t, cmp);
  const auto hi = std::lower_bound(lo, rows.end(), hi_t, cmp);
  return {static_cast<std::size_t>(lo - rows.begin()), static_cast<std::size_t>(hi - rows.begin())};
}

}  // namespace

nlohmann::json FilterParams::ToJson() const {
  return {{"version", kVersion},
          {"rate_hz", rate_hz},
          {"pause_threshold", pause_threshold},
          {"pause_min_s", pause_min_s},
          {"control_gap_s", control_gap_s},
          {"gps_gap_s", gps_gap_s},
          {"gps_max_speed_mps", gps_max_speed_mps},
          {"gps_noise_allowance_m", gps_noise_allowance_m},
          {"gps_reanchor_s", gps_reanchor_s},
          {"min_segment_s", min_segment_s},
          {"min_motion_m", min_motion_m},
          {"wheel_radius_m", wheel_radius_m},
          {"track_m", track_m}};
}

nlohmann::json FilterReport::ToJson() const {
  return {{"counts", counts},
          {"input_s", input_s},
          {"kept_s", kept_s},
          {"paused_cut_s", paused_cut_s},
          {"heading_source", heading_source}};
}

bool IsUsableFix(double lat_deg, double lon_deg) {
  // (0, 0) is what receivers without a fix report too; no rover drives in the Gulf of Guinea.
  return geo::IsValidLatLon(lat_deg, lon_deg) && !(lat_deg == 0.0 && lon_deg == 0.0);
}

FilteredEpisode FilterEpisode(const RawEpisode& raw, const FilterParams& params) {
  CheckParams(params);
  FilteredEpisode ep;
  FilterReport& report = ep.report;
  for (const char* key : kCountKeys) report.counts[key] = 0;
  Counts c{report.counts};

  // 1-2. Times, GPS.
  const std::vector<storage::ControlSample> ctl = CleanControl(raw.control, c);
  const std::vector<storage::GpsSample> gps_raw = CleanGps(raw.gps, c);
  std::vector<GpsFix> gps;
  std::vector<double> reanchors;
  if (!gps_raw.empty()) {
    ep.origin = {gps_raw.front().lat_deg, gps_raw.front().lon_deg, 0.0};
    const geo::LocalFrame frame(ep.origin);
    std::vector<GpsFix> fixes;
    fixes.reserve(gps_raw.size());
    for (const auto& s : gps_raw) {
      const geo::Enu e = frame.ToEnu({s.lat_deg, s.lon_deg, 0.0});
      fixes.push_back({s.t_unix_s, e.east_m, e.north_m});
    }
    gps = GateJumps(fixes, params, c, &reanchors);
  }
  // 3. Heading.
  const std::vector<HeadingReading> heading = Headings(raw.imu, c, &report.heading_source);

  if (ctl.empty()) return ep;
  const std::size_t n = ctl.size();
  report.input_s = ctl.back().t_unix_s - ctl.front().t_unix_s;

  // 4. Which control samples are kept, and where segments split.
  std::vector<bool> keep(n, true), split_before(n, false);
  for (std::size_t i = 1; i < n; ++i) {
    if (ctl[i].t_unix_s - ctl[i - 1].t_unix_s > params.control_gap_s) {
      split_before[i] = true;
      ++c["splits_control_gap"];
    }
  }
  for (const double tr : reanchors) {
    const auto it = std::lower_bound(ctl.begin(), ctl.end(), tr,
                                     [](const auto& s, double t) { return s.t_unix_s < t; });
    if (it != ctl.begin() && it != ctl.end()) {
      split_before[static_cast<std::size_t>(it - ctl.begin())] = true;
      ++c["splits_gps_reanchor"];
    }
  }
  // GPS coverage: a sample is kept when a fix lies within half the gap limit of it, so a GPS
  // gap longer than gps_gap_s loses its middle and splits there.
  {
    const double half = 0.5 * params.gps_gap_s;
    std::size_t f = 0;
    bool in_gap = false, kept_before = false;
    for (std::size_t i = 0; i < n; ++i) {
      const double t = ctl[i].t_unix_s;
      while (f < gps.size() && gps[f].t_unix_s < t - half) ++f;
      const bool covered = f < gps.size() && gps[f].t_unix_s <= t + half;
      if (!covered) {
        keep[i] = false;
        ++c["control_no_gps"];
        if (!in_gap && kept_before) ++c["splits_gps_gap"];
        in_gap = true;
      } else {
        in_gap = false;
        kept_before = true;
      }
    }
    // A gap at the very end split nothing.
    if (in_gap && kept_before) --c["splits_gps_gap"];
  }
  // Long pauses: runs of near-zero commands (not across a control gap), timed until the next
  // command.
  for (std::size_t i = 0; i < n;) {
    const auto still = [&](std::size_t k) {
      return std::abs(ctl[k].linear) < params.pause_threshold &&
             std::abs(ctl[k].angular) < params.pause_threshold;
    };
    if (!still(i)) {
      ++i;
      continue;
    }
    std::size_t j = i;
    while (j + 1 < n && !split_before[j + 1] && still(j + 1)) ++j;
    const double start = ctl[i].t_unix_s;
    const double end = j + 1 < n && !split_before[j + 1] ? ctl[j + 1].t_unix_s : ctl[j].t_unix_s;
    if (end - start > params.pause_min_s) {
      const double margin = std::min(kPauseKeepS, 0.5 * params.pause_min_s);
      std::int64_t cut = 0;
      for (std::size_t k = i; k <= j; ++k) {
        const double t = ctl[k].t_unix_s;
        if (t >= start + margin && t <= end - margin) {
          keep[k] = false;
          ++cut;
        }
      }
      if (cut > 0) {
        ++c["pauses_cut"];
        report.paused_cut_s += end - start - 2 * margin;
      }
    }
    i = j + 1;
  }

  // Segments: maximal runs of kept samples with no split between them; then 5. resampling.
  const double step = 1.0 / params.rate_hz;
  for (std::size_t i = 0; i < n;) {
    if (!keep[i]) {
      ++i;
      continue;
    }
    std::size_t j = i;
    while (j + 1 < n && keep[j + 1] && !split_before[j + 1]) ++j;
    const std::size_t a = i, b = j;
    i = j + 1;
    if (ctl[b].t_unix_s - ctl[a].t_unix_s < params.min_segment_s) {
      ++c["segments_dropped_short"];
      continue;
    }
    FilteredSegment seg = Resample(ctl, a, b, params);
    // Fixes and readings within half a step of the grid; never across a re-anchor.
    double lo = seg.t_unix_s.front() - 0.5 * step;
    double hi = seg.t_unix_s.back() + 0.5 * step + 1e-9;
    for (const double tr : reanchors) {
      if (tr <= seg.t_unix_s.front()) lo = std::max(lo, tr);
      if (tr > seg.t_unix_s.front()) hi = std::min(hi, tr);
    }
    const auto [g0, g1] = TimeRange(gps, lo, hi);
    seg.gps.assign(gps.begin() + static_cast<std::ptrdiff_t>(g0),
                   gps.begin() + static_cast<std::ptrdiff_t>(g1));
    const auto [h0, h1] = TimeRange(heading, lo, hi);
    seg.heading.assign(heading.begin() + static_cast<std::ptrdiff_t>(h0),
                       heading.begin() + static_cast<std::ptrdiff_t>(h1));
    if (Motion(seg, step) < params.min_motion_m) {
      ++c["segments_dropped_still"];
      continue;
    }
    report.kept_s += seg.t_unix_s.back() - seg.t_unix_s.front();
    ++c["segments_kept"];
    ep.segments.push_back(std::move(seg));
  }
  return ep;
}

// ---- Encoding ----

namespace {

const std::vector<std::string>& HeadingSources() {
  static const std::vector<std::string> s = {"", "none", "compass", "mag"};
  return s;
}

[[noreturn]] void FilteredDecodeFail(const std::string& what) {
  throw std::invalid_argument("DecodeFiltered: " + what);
}

const Table& Need(const Tables& tables, const std::string& name,
                  const std::vector<std::string>& columns) {
  const auto it = tables.find(name);
  if (it == tables.end()) FilteredDecodeFail("no table '" + name + "'");
  for (const auto& col : columns) {
    if (!it->second.Has(col))
      FilteredDecodeFail("table '" + name + "' has no column '" + col + "'");
  }
  try {
    it->second.Validate();
  } catch (const std::invalid_argument& e) {
    FilteredDecodeFail("table '" + name + "': " + e.what());
  }
  return it->second;
}

// A column value that must be a whole number in [lo, hi].
std::int64_t WholeNumber(double v, double lo, double hi, const std::string& what) {
  if (!(v >= lo && v <= hi) || v != std::floor(v)) {
    FilteredDecodeFail(what + " is " + std::to_string(v) + ", expected a whole number in [" +
                       std::to_string(static_cast<std::int64_t>(lo)) + ", " +
                       std::to_string(static_cast<std::int64_t>(hi)) + "]");
  }
  return static_cast<std::int64_t>(v);
}

// Checks that a per-row "segment" column is sorted and matches the per-segment counts, and
// returns each segment's first row.
std::vector<std::size_t> SegmentStarts(const Table& t, const std::string& name,
                                       const std::vector<std::int64_t>& counts) {
  const auto& seg = t.Col("segment");
  std::vector<std::size_t> starts(counts.size() + 1, 0);
  std::size_t row = 0;
  for (std::size_t s = 0; s < counts.size(); ++s) {
    starts[s] = row;
    for (std::int64_t k = 0; k < counts[s]; ++k, ++row) {
      if (row >= seg.size() || seg[row] != static_cast<double>(s)) {
        FilteredDecodeFail("table '" + name + "' row " + std::to_string(row) +
                           " does not belong to segment " + std::to_string(s) +
                           " as table 'segments' says");
      }
    }
  }
  if (row != seg.size()) {
    FilteredDecodeFail("table '" + name + "' has " + std::to_string(seg.size()) + " rows, table " +
                       "'segments' accounts for " + std::to_string(row));
  }
  starts.back() = row;
  return starts;
}

}  // namespace

Tables EncodeFiltered(const FilteredEpisode& episode) {
  Tables out;
  Table& segments = out["segments"];
  Table& samples = out["samples"];
  Table& gps = out["gps"];
  Table& heading = out["heading"];
  auto& s_seg = segments.Add("segment");
  auto& s_ns = segments.Add("n_samples");
  auto& s_ng = segments.Add("n_gps");
  auto& s_nh = segments.Add("n_heading");
  auto& x_seg = samples.Add("segment");
  auto& x_t = samples.Add("t");
  auto& x_lin = samples.Add("linear");
  auto& x_ang = samples.Add("angular");
  auto& x_v = samples.Add("wheel_v_mps");
  auto& x_w = samples.Add("wheel_w_rps");
  auto& g_seg = gps.Add("segment");
  auto& g_t = gps.Add("t");
  auto& g_e = gps.Add("east_m");
  auto& g_n = gps.Add("north_m");
  auto& h_seg = heading.Add("segment");
  auto& h_t = heading.Add("t");
  auto& h_h = heading.Add("heading_rad");
  for (std::size_t i = 0; i < episode.segments.size(); ++i) {
    const FilteredSegment& s = episode.segments[i];
    const std::size_t n = s.t_unix_s.size();
    if (s.linear.size() != n || s.angular.size() != n || s.wheel_v_mps.size() != n ||
        s.wheel_w_rps.size() != n) {
      throw std::invalid_argument("EncodeFiltered: segment " + std::to_string(i) +
                                  " has grid columns of different lengths");
    }
    const auto si = static_cast<double>(i);
    s_seg.push_back(si);
    s_ns.push_back(static_cast<double>(n));
    s_ng.push_back(static_cast<double>(s.gps.size()));
    s_nh.push_back(static_cast<double>(s.heading.size()));
    for (std::size_t k = 0; k < n; ++k) {
      x_seg.push_back(si);
      x_t.push_back(s.t_unix_s[k]);
      x_lin.push_back(s.linear[k]);
      x_ang.push_back(s.angular[k]);
      x_v.push_back(s.wheel_v_mps[k]);
      x_w.push_back(s.wheel_w_rps[k]);
    }
    for (const auto& f : s.gps) {
      g_seg.push_back(si);
      g_t.push_back(f.t_unix_s);
      g_e.push_back(f.east_m);
      g_n.push_back(f.north_m);
    }
    for (const auto& h : s.heading) {
      h_seg.push_back(si);
      h_t.push_back(h.t_unix_s);
      h_h.push_back(h.heading_rad);
    }
  }
  Table& origin = out["origin"];
  origin.Add("lat") = {episode.origin.lat_deg};
  origin.Add("lon") = {episode.origin.lon_deg};
  origin.Add("alt") = {episode.origin.alt_m};

  const FilterReport& r = episode.report;
  const auto& sources = HeadingSources();
  const auto src = std::find(sources.begin(), sources.end(), r.heading_source);
  if (src == sources.end()) {
    throw std::invalid_argument("EncodeFiltered: unknown heading_source '" + r.heading_source +
                                "'");
  }
  Table& rep = out["report"];
  rep.Add("input_s") = {r.input_s};
  rep.Add("kept_s") = {r.kept_s};
  rep.Add("paused_cut_s") = {r.paused_cut_s};
  rep.Add("heading_source") = {static_cast<double>(src - sources.begin())};
  for (const auto& [key, count] : r.counts) {
    if (key.empty()) throw std::invalid_argument("EncodeFiltered: empty count name");
    rep.Add("count:" + key) = {static_cast<double>(count)};
  }
  return out;
}

FilteredEpisode DecodeFiltered(const Tables& tables) {
  FilteredEpisode ep;
  const Table& segments = Need(tables, "segments", {"segment", "n_samples", "n_gps", "n_heading"});
  const Table& samples =
      Need(tables, "samples", {"segment", "t", "linear", "angular", "wheel_v_mps", "wheel_w_rps"});
  const Table& gps = Need(tables, "gps", {"segment", "t", "east_m", "north_m"});
  const Table& heading = Need(tables, "heading", {"segment", "t", "heading_rad"});
  const Table& origin = Need(tables, "origin", {"lat", "lon", "alt"});
  const Table& rep =
      Need(tables, "report", {"input_s", "kept_s", "paused_cut_s", "heading_source"});
  if (origin.rows() != 1) FilteredDecodeFail("table 'origin' must have 1 row");
  if (rep.rows() != 1) FilteredDecodeFail("table 'report' must have 1 row");

  const std::size_t n_seg = segments.rows();
  constexpr double kMaxRows = 1e12;
  std::vector<std::int64_t> ns(n_seg), ng(n_seg), nh(n_seg);
  for (std::size_t s = 0; s < n_seg; ++s) {
    const std::string where = "segments row " + std::to_string(s);
    if (WholeNumber(segments.Col("segment")[s], 0, kMaxRows, where + " segment") !=
        static_cast<std::int64_t>(s)) {
      FilteredDecodeFail(where + ": segments must be numbered 0, 1, ... in order");
    }
    ns[s] = WholeNumber(segments.Col("n_samples")[s], 1, kMaxRows, where + " n_samples");
    ng[s] = WholeNumber(segments.Col("n_gps")[s], 0, kMaxRows, where + " n_gps");
    nh[s] = WholeNumber(segments.Col("n_heading")[s], 0, kMaxRows, where + " n_heading");
  }
  const auto xs = SegmentStarts(samples, "samples", ns);
  const auto gs = SegmentStarts(gps, "gps", ng);
  const auto hs = SegmentStarts(heading, "heading", nh);
  ep.segments.resize(n_seg);
  const auto slice = [](const std::vector<double>& v, std::size_t a, std::size_t b) {
    return std::vector<double>(v.begin() + static_cast<std::ptrdiff_t>(a),
                               v.begin() + static_cast<std::ptrdiff_t>(b));
  };
  for (std::size_t s = 0; s < n_seg; ++s) {
    FilteredSegment& seg = ep.segments[s];
    seg.t_unix_s = slice(samples.Col("t"), xs[s], xs[s + 1]);
    seg.linear = slice(samples.Col("linear"), xs[s], xs[s + 1]);
    seg.angular = slice(samples.Col("angular"), xs[s], xs[s + 1]);
    seg.wheel_v_mps = slice(samples.Col("wheel_v_mps"), xs[s], xs[s + 1]);
    seg.wheel_w_rps = slice(samples.Col("wheel_w_rps"), xs[s], xs[s + 1]);
    for (std::size_t k = 1; k < seg.t_unix_s.size(); ++k) {
      if (!(seg.t_unix_s[k] > seg.t_unix_s[k - 1])) {
        FilteredDecodeFail("segment " + std::to_string(s) + ": grid times not increasing");
      }
    }
    for (std::size_t k = gs[s]; k < gs[s + 1]; ++k) {
      seg.gps.push_back({gps.Col("t")[k], gps.Col("east_m")[k], gps.Col("north_m")[k]});
    }
    for (std::size_t k = hs[s]; k < hs[s + 1]; ++k) {
      seg.heading.push_back({heading.Col("t")[k], heading.Col("heading_rad")[k]});
    }
  }
  ep.origin = {origin.Col("lat")[0], origin.Col("lon")[0], origin.Col("alt")[0]};

  FilterReport& r = ep.report;
  r.input_s = rep.Col("input_s")[0];
  r.kept_s = rep.Col("kept_s")[0];
  r.paused_cut_s = rep.Col("paused_cut_s")[0];
  const auto& sources = HeadingSources();
  r.heading_source = sources[static_cast<std::size_t>(
      WholeNumber(rep.Col("heading_source")[0], 0, static_cast<double>(sources.size() - 1),
                  "report heading_source"))];
  const std::string prefix = "count:";
  for (const auto& col : rep.columns()) {
    if (col.rfind(prefix, 0) != 0) continue;
    r.counts[col.substr(prefix.size())] =
        WholeNumber(rep.Col(col)[0], -9.0e15, 9.0e15, "report " + col);
  }
  return ep;
}

}  // namespace erz::pipeline
