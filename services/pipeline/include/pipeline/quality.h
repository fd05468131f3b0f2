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
//    heading error at k = 8 (degrees), each averaged over labels; raw and ekf (and any other
//    labeling passed in, e.g. "mbra" later).
// Truth positions come as lat/lon and are put in the filtered episode's local frame.
// A figure over no samples (n = 0) is NaN, and null in ToJson.
#pragma once

#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/filter.h"
#include "pipeline/labels.h"
#include "pipeline/smoother.h"
#include "storage/eval_truth.h"

namespace erz::pipeline {

struct LabelError {
  std::int64_t n = 0;
  double endpoint_error_m = 0;
  double ade_m = 0;
  double heading_error_deg = 0;
};

struct QualityReport {
  std::string episode_id;
  std::int64_t n_gps = 0;
  double gps_rmse_m = 0, ekf_rmse_m = 0;
  std::int64_t n_heading = 0;
  double compass_rmse_deg = 0, ekf_heading_rmse_deg = 0;
  std::map<std::string, LabelError> labels;  // "raw", "ekf", ...
  // {"episode", "position": {"n", "gps_rmse_m", "ekf_rmse_m", "ratio"}, "heading": {...},
  //  "labels": {"raw": {"n", "endpoint_error_m", "ade_m", "heading_error_deg"}, "ekf": {...}}}
  nlohmann::json ToJson() const;
};

// `raw_gps` is the episode's stored GPS stream (for the raw RMSE). Throws std::invalid_argument
// when the truth is empty.
QualityReport AssessQuality(const std::string& episode_id, const FilteredEpisode& filtered,
                            const std::vector<storage::GpsSample>& raw_gps,
                            const std::vector<TrackPoint>& track, const std::vector<Label>& labels,
                            const std::vector<storage::TruthSample>& truth);

// Label error of one labeling (poses per label, same order as `labels`) against the truth.
LabelError ScoreLabels(const std::vector<Label>& labels,
                       const std::vector<std::array<Pose2, kLabelSteps>>& poses,
                       const std::vector<storage::TruthSample>& truth, double dt_s = 1.0 / 3.0);

// Several reports combined (sums over all samples, not a mean of means).
QualityReport CombineQuality(const std::vector<QualityReport>& reports);

// Writes a PNG (OpenCV) of the true, GPS and EKF trajectories in the local frame, with a scale
// bar and a legend. Throws std::runtime_error when the file cannot be written.
void PlotTrajectories(const std::filesystem::path& png, const FilteredEpisode& filtered,
                      const std::vector<storage::GpsSample>& raw_gps,
                      const std::vector<TrackPoint>& track,
                      const std::vector<storage::TruthSample>& truth);

}  // namespace erz::pipeline
