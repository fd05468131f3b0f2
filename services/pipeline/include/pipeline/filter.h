// Stage 1, "filter": turns an episode's raw streams into clean segments for the smoother.
//
// What it does, in order (every repair and rejection is counted in FilterReport):
//  1. Time repair, per stream: timestamps that are plainly milliseconds (> 1e11) become seconds
//     ("time_ms_repaired_<control|gps|imu>"); rows still not Unix seconds are dropped
//     ("<stream>_time_invalid"); rows with a non-finite time, command or position are dropped;
//     rows are sorted by time (stably; "<stream>_reordered" counts rows that came after a later
//     one); a row repeating an earlier row's time is dropped ("<stream>_duplicate"). Commands
//     outside [-1, 1] are clamped ("control_clamped"). A non-finite rpm is kept (wheel speeds
//     NaN there).
//  2. GPS: no-fix sentinels (lat = lon = 1000, and (0, 0)) "gps_no_fix", NaN "gps_nan" and
//     out-of-range "gps_out_of_range" fixes dropped. Speed gate: a fix farther from the last
//     accepted fix than gps_max_speed_mps * elapsed + gps_noise_allowance_m is held back as a
//     jump; held-back fixes consistent with each other form a run, and a run that lasts
//     gps_reanchor_s is the new truth ("gps_reanchored"): its fixes are accepted and segments
//     split at its first fix ("splits_gps_reanchor"), since the position is discontinuous there.
//     Fixes still held back in the end are "gps_jump". A fix reachable from both the last
//     accepted fix and the run joins whichever it fits better relative to the reach.
//     Accepted fixes are expressed in a local ENU frame (origin: the first accepted fix).
//  3. Heading: from "compass" IMU rows (SDK degrees, clockwise from north) when the episode has
//     them; otherwise from the magnetometer ("mag" rows: x up, y west, z south when facing north)
//     after a hard-iron calibration: an algebraic (Kasa) circle fit of (y, z), "mag_fit_circle";
//     (max+min)/2, "mag_fit_minmax", when the fit is degenerate or implausible (under 5 rows,
//     residuals over 20 % of the radius, or less than a quarter circle covered). Then compass
//     psi = atan2(y, -z). Non-finite rows "heading_nonfinite". The result is still biased: the
//     smoother estimates the bias.
//  4. Segments: split where control samples are more than control_gap_s apart
//     ("splits_control_gap") or no GPS fix came for gps_gap_s: a control sample with no
//     accepted fix within gps_gap_s / 2 is dropped ("control_no_gps"; "splits_gps_gap" counts
//     the holes this makes inside the episode). Long pauses (|linear| and |angular| below
//     pause_threshold for more than pause_min_s, timed until the next command) are cut out
//     ("pauses_cut", paused_cut_s) but for min(1 s, pause_min_s / 2) at each end, so the
//     smoother sees the robot stop and start. Segments shorter than min_segment_s
//     ("segments_dropped_short") or with less than min_motion_m of wheel odometry (with no wheel
//     data at all: the farthest fix from the segment's first) ("segments_dropped_still") are
//     dropped; "segments_kept" counts the rest.
//  5. Resampling: control and wheel speeds onto a uniform rate_hz grid per segment, from its
//     first sample to its last (commands held from the latest sample at or before each grid
//     time; wheel speeds interpolated). A segment's fixes and heading readings are those within
//     half a grid step of its grid, never across a re-anchor.
//     Labels later use the 3 Hz grid of LabelParams on top of this track.
// Wheel speeds: v = r * (mean rpm of the left and right sides) * 2 pi / 60, omega = r * (right -
// left) * 2 pi / 60 / track; NaN when the sample has no rpm.
// Deterministic: the same input gives the same output, bit for bit.
#pragma once

#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "common/geodesy.h"
#include "pipeline/table.h"
#include "storage/records.h"

namespace erz::pipeline {

struct RawEpisode {
  std::vector<storage::ControlSample> control;
  std::vector<storage::GpsSample> gps;
  std::vector<storage::ImuSample> imu;
};

struct FilterParams {
  static constexpr int kVersion = 1;  // bump when any default below changes
  double rate_hz = 10.0;
  double pause_threshold = 0.05;
  double pause_min_s = 3.0;
  double control_gap_s = 1.0;
  double gps_gap_s = 30.0;
  double gps_max_speed_mps = 3.0;      // ERZ tops out near 1 m/s; fixes implying more are jumps
  double gps_noise_allowance_m = 6.0;  // added to the gate's reach (noise of two fixes)
  double gps_reanchor_s = 10.0;        // a "jump" that persists this long is the new truth
  double min_segment_s = 5.0;
  double min_motion_m = 1.0;
  double wheel_radius_m = 0.05;
  double track_m = 0.30;
  // {"version": kVersion, and every field above by name}.
  nlohmann::json ToJson() const;
};

struct GpsFix {
  double t_unix_s = 0;
  double east_m = 0, north_m = 0;  // in FilteredEpisode::origin's ENU frame
};

struct HeadingReading {
  double t_unix_s = 0;
  double heading_rad = 0;  // ENU (counter-clockwise from east), as measured: biased
};

struct FilteredSegment {
  // The uniform grid (rate_hz), all of equal length.
  std::vector<double> t_unix_s;
  std::vector<double> linear, angular;           // normalized commands, [-1, 1]
  std::vector<double> wheel_v_mps, wheel_w_rps;  // from rpm; NaN where unknown
  std::vector<GpsFix> gps;                       // accepted fixes inside the segment, by time
  std::vector<HeadingReading> heading;           // compass readings inside the segment
};

struct FilterReport {
  // Every reason listed above, zeros included, e.g. "gps_jump", "time_ms_repaired_gps".
  std::map<std::string, std::int64_t> counts;
  double input_s = 0;          // span of the control stream
  double kept_s = 0;           // total length of the kept segments
  double paused_cut_s = 0;     // removed as long pauses
  std::string heading_source;  // "compass", "mag" or "none"
  // {"counts": {...}, "input_s", "kept_s", "paused_cut_s", "heading_source"}.
  nlohmann::json ToJson() const;
};

struct FilteredEpisode {
  geo::LatLon origin;  // the local frame's origin
  std::vector<FilteredSegment> segments;
  FilterReport report;
};

// True for a fix that carries a position: finite, in range, and not a no-fix sentinel
// (1000, 1000) or (0, 0). What the filter keeps before its speed gate, and what quality scores.
bool IsUsableFix(double lat_deg, double lon_deg);

// Never throws on bad data (it is counted and dropped); an episode with nothing usable gives
// no segments. Throws std::invalid_argument only for bad params.
FilteredEpisode FilterEpisode(const RawEpisode& raw, const FilterParams& params = {});

// Stage output encoding and back, lossless (NaN included):
//   "segments": segment, n_samples, n_gps, n_heading (one row per segment, numbered 0, 1, ...);
//   "samples": segment, t, linear, angular, wheel_v_mps, wheel_w_rps;
//   "gps": segment, t, east_m, north_m;   "heading": segment, t, heading_rad;
//   "origin": lat, lon, alt (one row);
//   "report": input_s, kept_s, paused_cut_s, heading_source (0 "", 1 "none", 2 "compass",
//     3 "mag"), and "count:<name>" per count (one row).
// Rows of samples/gps/heading are grouped by segment in order. Encode throws
// std::invalid_argument for an unknown heading_source or grid columns of different lengths;
// Decode throws std::invalid_argument on tables that are missing or malformed.
Tables EncodeFiltered(const FilteredEpisode& episode);
FilteredEpisode DecodeFiltered(const Tables& tables);

}  // namespace erz::pipeline
