// Track and label quality against simulator ground truth (definitions: shared/design/
// EVALUATION.md). For evaluation only: the truth comes from storage::EvalTruthStore and never
// flows back into the pipeline.
//
//  - Position RMSE, raw GPS: every valid fix of the raw stream inside the kept segments
//    (sentinels and NaN excluded, jumps included: that is what the sensor said) against the
//    true position at the fix time; EKF: the smoothed track at the same times.
//  - Heading RMSE (degrees): every heading reading of the filtered episode (the calibrated
//    compass or magnetometer, bias included) against the true heading at its time; EKF: the
//    smoothed heading at the same times.
//  - Labels: for every label whose 8 steps have truth, q_k = inv(T_t) * T_{t + k dt} from the
//    truth; endpoint error |p_8 - q_8| (m), average displacement error mean_k |p_k - q_k| (m),
//    heading error at k = 8 (degrees), each averaged over labels; raw, ekf and ekf_paper (and
//    any other labeling scored with ScoreLabels, e.g. "mbra" in fleetctl).
//  - ekf_paper: the paper variant's track (SmootherParams::Paper(): no bias states, no gates)
//    scored like ours, at the instants where it, ours and the truth all have a pose.
//  - Label error by condition: every scored label falls in exactly one condition of its window
//    [t, t + 8 dt] (8 dt = 8/3 s, the label horizon), tested in this order, first match wins:
//      blocked     the truth says in_collision at a truth sample in the window, or the true
//                  displacement D < still_m (0.1 m) while the mean wheel speed W >
//                  wheel_moving_mps (0.1 m/s): the wheels say moving, the rover does not move;
//      turning     |true heading change over the window| = |theta of q_8| > turn_rad (0.3 rad);
//      stationary  D < still_m (and, not blocked, W <= wheel_moving_mps: the wheels say still);
//      straight    the rest.
//    D = max over k = 1..8 of |translation of q_k| (the farthest the true rover gets from where
//    it was at t); W = mean over the 10 Hz grid samples of the label's filtered segment inside
//    the window of |wheel_v_mps| (the speed the recorded rpm says), unknown samples left out,
//    0 when none is known. Labels whose window the truth does not cover have no condition (and
//    are not scored at all).
// Truth positions come as lat/lon and are put in the filtered episode's local frame.
// A figure over no samples (n = 0) is NaN, and null in ToJson.
#pragma once

#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/filter.h"
#include "pipeline/labels.h"
#include "pipeline/smoother.h"
#include "storage/eval_truth.h"

namespace erz::eval {

struct LabelError {
  std::int64_t n = 0;
  double endpoint_error_m = 0;
  double ade_m = 0;
  double heading_error_deg = 0;
};

// The condition of a label's window (definitions above).
enum class Condition { kStraight = 0, kTurning, kBlocked, kStationary };
inline constexpr Condition kConditions[] = {Condition::kStraight, Condition::kTurning,
                                            Condition::kBlocked, Condition::kStationary};
// "straight", "turning", "blocked", "stationary".
const char* ConditionName(Condition c);

struct ConditionParams {
  double turn_rad = 0.3;
  double still_m = 0.1;
  double wheel_moving_mps = 0.1;
  double dt_s = 1.0 / 3.0;  // the label step (LabelParams::dt_s)
};

struct QualityReport {
  std::string episode_id;
  std::int64_t n_gps = 0;
  double gps_rmse_m = 0, ekf_rmse_m = 0;
  std::int64_t n_heading = 0;
  double compass_rmse_deg = 0, ekf_heading_rmse_deg = 0;
  // The paper variant's track, over its own instants (n_*_paper).
  std::int64_t n_gps_paper = 0, n_heading_paper = 0;
  double ekf_paper_rmse_m = 0, ekf_paper_heading_rmse_deg = 0;
  std::map<std::string, LabelError> labels;  // "raw", "ekf", "ekf_paper", ...
  // Condition name -> labeled frames in it (those with truth over their window).
  std::map<std::string, std::int64_t> condition_frames;
  // Condition name -> labeling -> error over the labels in that condition.
  std::map<std::string, std::map<std::string, LabelError>> by_condition;
  // {"episode", "position": {"n", "gps_rmse_m", "ekf_rmse_m", "ratio", "ekf_paper_n",
  //  "ekf_paper_rmse_m"}, "heading": {..., "ekf_paper_n", "ekf_paper_rmse_deg"},
  //  "labels": {"raw": {"n", "endpoint_error_m", "ade_m", "heading_error_deg"}, "ekf": {...}},
  //  "by_condition": {"straight": {"frames": n, "labels": {"raw": {...}, ...}}, "turning": ...}}
  // (every condition present, frames 0 when none).
  nlohmann::json ToJson() const;
};

// `raw_gps` is the episode's stored GPS stream (for the raw RMSE); `paper_track` the paper
// variant's track (nullptr: its figures are NaN with n 0). Labels: raw, ekf and ekf_paper, in
// total and by condition. Throws std::invalid_argument when the truth is empty.
QualityReport AssessQuality(const std::string& episode_id, const pipeline::FilteredEpisode& filtered,
                            const std::vector<storage::GpsSample>& raw_gps,
                            const std::vector<pipeline::TrackPoint>& track, const std::vector<pipeline::Label>& labels,
                            const std::vector<storage::TruthSample>& truth,
                            const std::vector<pipeline::TrackPoint>* paper_track = nullptr);

// Label error of one labeling (poses per label, same order as `labels`) against the truth.
LabelError ScoreLabels(const std::vector<pipeline::Label>& labels,
                       const std::vector<std::array<Pose2, pipeline::kLabelSteps>>& poses,
                       const std::vector<storage::TruthSample>& truth, double dt_s = 1.0 / 3.0);

// The condition of each label's window (same order as `labels`; only t_unix_s and segment are
// read); nullopt where the truth does not cover the window. A label's segment out of range of
// `filtered` has no wheel data (W = 0).
std::vector<std::optional<Condition>> ClassifyConditions(
    const std::vector<pipeline::Label>& labels, const pipeline::FilteredEpisode& filtered,
    const std::vector<storage::TruthSample>& truth, const ConditionParams& params = {});

// ScoreLabels over the labels of each condition (`conditions` from ClassifyConditions, same
// order): condition name -> error, every condition present (n 0, NaN when none).
std::map<std::string, LabelError> ScoreByCondition(
    const std::vector<pipeline::Label>& labels, const std::vector<std::array<Pose2, pipeline::kLabelSteps>>& poses,
    const std::vector<std::optional<Condition>>& conditions,
    const std::vector<storage::TruthSample>& truth, double dt_s = 1.0 / 3.0);

// Several reports combined (sums over all samples, not a mean of means), by condition too.
QualityReport CombineQuality(const std::vector<QualityReport>& reports);

// Writes a PNG (OpenCV) of the true, GPS and EKF trajectories in the local frame, with a scale
// bar and a legend. Throws std::runtime_error when the file cannot be written.
void PlotTrajectories(const std::filesystem::path& png, const pipeline::FilteredEpisode& filtered,
                      const std::vector<storage::GpsSample>& raw_gps,
                      const std::vector<pipeline::TrackPoint>& track,
                      const std::vector<storage::TruthSample>& truth);

// One labeling for PlotLabelEndpoints: its name (the legend's text) and, per label, the time and
// the 8 poses.
struct NamedLabeling {
  std::string name;
  std::vector<double> t_unix_s;
  std::vector<std::array<Pose2, pipeline::kLabelSteps>> poses;
};

// Writes a PNG (OpenCV) of the true track with each labeling's label endpoints: p_8 placed at
// the true pose at the label's time, T_t * p_8, so a perfect label lands on the true track where
// the rover was 8 dt later. One colour per labeling (up to 6; more reuse them), a legend with
// each name and the number of endpoints drawn, a scale bar. At most max_per_labeling endpoints
// per labeling, evenly spread over its labels; labels without truth or with non-finite poses
// are left out. Throws std::invalid_argument when a labeling's times and poses differ in count,
// std::runtime_error when the file cannot be written.
void PlotLabelEndpoints(const std::filesystem::path& png, const pipeline::FilteredEpisode& filtered,
                        const std::vector<storage::TruthSample>& truth,
                        const std::vector<NamedLabeling>& labelings, double dt_s = 1.0 / 3.0,
                        int max_per_labeling = 400);

}  // namespace erz::eval
