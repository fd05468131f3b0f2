// Stage 3, "labels": action labels for every front-camera frame, in the robot frame, from the
// raw commands and from the smoothed track.
//
// A label at time t is N = 8 poses p_k (k = 1..8) at t + k * dt (dt = 1/3 s), each the pose at
// t + k dt expressed in the robot frame at t (x forward, y left, heading relative), plus the 8
// velocities (v_k, w_k) that carry p_{k-1} to p_k (p_0 = identity) by an exact unicycle step.
//  - raw: the 10 Hz commands integrated as the robot was told (linear * max_linear_mps,
//    angular * max_angular_rps), exact unicycle steps; velocities are the mean command over
//    each step;
//  - ekf: inv(T_t) * T_{t + k dt} from the smoothed track (interpolated: position linearly,
//    heading along the shorter arc); velocities inverted from consecutive poses;
//  - ekf_paper: the same from the paper variant's track (SmootherParams::Paper(), table
//    "track_paper"); NaN poses and velocities where that track does not cover the window (or
//    none is given). Which frames are labeled is decided by the ekf track alone, so the three
//    labelings are over the same frames.
// Frames within end_margin_s (2.7 s, EVALUATION.md; at least N dt) of their segment's end are
// not labeled, nor frames while the robot is stationary for the whole window (all |wheel v| <
// stationary_v_mps and |wheel w| < stationary_w_rps, or, with no wheel data, the smoothed track
// moving less than stationary_motion_m); these are the frames EVALUATION.md scores.
// Nor frames whose window [t, t + N dt] the track does not cover (a segment the smoother left
// empty, a hole in the track); "moving" by the track counts rotation too (more than
// stationary_w_rps * N dt). Windows are taken from the frame's own segment only.
// An episode without front frames is labeled on a 3 Hz grid instead (frame_seq = -1), starting
// at each segment's first sample. Labels come sorted by time. Throws std::invalid_argument for
// bad params or a malformed filtered segment (grid columns of different lengths).
#pragma once

#include <array>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "common/se2.h"
#include "pipeline/filter.h"
#include "pipeline/smoother.h"
#include "pipeline/table.h"
#include "storage/records.h"

namespace erz::pipeline {

inline constexpr int kLabelSteps = 8;

struct LabelParams {
  static constexpr int kVersion = 2;  // 2: the ekf_paper labeling
  double dt_s = 1.0 / 3.0;
  double max_linear_mps = 0.9;  // as SmootherParams
  double max_angular_rps = 1.6;
  double stationary_v_mps = 0.03;
  double stationary_w_rps = 0.03;
  double stationary_motion_m = 0.05;
  double end_margin_s = 2.7;  // no label this close to a segment's end (at least N dt)
  std::string camera = "front";
  // {"version": kVersion, "steps": kLabelSteps, and every field above by name}.
  nlohmann::json ToJson() const;
};

// One labeling of the N future steps.
struct ActionLabel {
  std::array<Pose2, kLabelSteps> poses;  // robot frame at t
  std::array<double, kLabelSteps> v_mps{}, w_rps{};
};

struct Label {
  double t_unix_s = 0;
  std::int64_t frame_seq = -1;
  int segment = 0;
  ActionLabel raw, ekf, ekf_paper;
};

// `paper_track`: the paper variant's track for ekf_paper (nullptr: ekf_paper is all NaN).
std::vector<Label> MakeLabels(const FilteredEpisode& filtered, const std::vector<TrackPoint>& track,
                              const std::vector<storage::Frame>& frames,
                              const LabelParams& params = {},
                              const std::vector<TrackPoint>* paper_track = nullptr);

// Stage output: table "labels" with columns t, frame_seq, segment and, for s in {raw, ekf,
// ekf_paper} and k in 1..8: s_x<k>, s_y<k>, s_theta<k>, s_v<k>, s_w<k> (the raw_ and ekf_
// columns as in version 1, which consumers read by name). Decode throws std::invalid_argument on
// a malformed table; a table without the ekf_paper_ columns (version 1) decodes with ekf_paper
// all NaN.
Tables EncodeLabels(const std::vector<Label>& labels);
std::vector<Label> DecodeLabels(const Tables& tables);

// One more labeling of labeled frames (MBRA's, stored by the relabel job as stage
// "mbra/<model>"): table "labeling" with columns t, frame_seq, segment and, for k in 1..8,
// x<k>, y<k>, theta<k>, v<k>, w<k>. Decode throws std::invalid_argument on a malformed table.
struct LabelingRow {
  double t_unix_s = 0;
  std::int64_t frame_seq = -1;
  int segment = 0;
  ActionLabel action;
};
Tables EncodeLabeling(const std::vector<LabelingRow>& rows);
std::vector<LabelingRow> DecodeLabeling(const Tables& tables);

// The pose of a track at time t by interpolation (position linear, heading the shorter arc);
// nullopt before the first point, after the last, between two segments, or across a gap of more
// than max_gap_s between neighbouring points (default: 2 steps of the 10 Hz grid). A point at
// exactly t is returned as is. `track` sorted by time.
std::optional<Pose2> InterpolatePose(const std::vector<TrackPoint>& track, double t_unix_s,
                                     double max_gap_s = 0.2);

}  // namespace erz::pipeline
