// What a training job asks for (TrainRequest) and where relabeled labels are stored
// (MbraStage): torch- and storage-free, so that the worker and fleetctl parse and refuse requests
// in every build (erz_nav_core). The jobs themselves are nav/learning.h.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace erz::nav {

// The embodiment's MBRA output range over its nominal top speeds (TrainRequest::max_linear_mps).
inline constexpr double kEmbodimentSpeedMargin = 1.3;
inline constexpr double kEmbodimentTurnMargin = 1.25;
// Steps a time-limited call trains at lr before it plans the end of its cosine (learning.h top).
inline constexpr int kPlanProbeSteps = 20;

struct TrainRequest {
  std::string kind = "mbra";    // "mbra" | "logonav"
  std::string size = "small";   // "small" | "paper"
  std::string labels = "mbra";  // logonav: raw | ekf | ekf_paper | mbra
  std::string mbra_model;       // logonav on mbra labels: whose (empty: newest MBRA with labels)
  // Empty: every episode with a labels output at the current version (for LogoNav on MBRA
  // labels, those of them the MBRA model relabeled). Episodes that fail to load are skipped.
  std::vector<std::string> episodes;
  double max_minutes = 0;      // 0: no time limit (stops at max_steps); at least 1 step a call
  std::int64_t max_steps = 0;  // 0: the size's default (small 2000, paper 20000)
  // 0: the size's default: small 32, paper 100 on CUDA and 16 on CPU (the release's 100 is
  // hours per epoch on two cores).
  int batch_size = 0;
  // 0: the release's (MBRA 1e-5 paper, LogoNav 1e-4 paper) or, for small, 1e-3.
  double lr = 0;
  std::uint64_t seed = 1;
  double validation_fraction = 0.2;
  int checkpoint_every = 100;   // steps
  std::string device = "auto";  // auto (CUDA when available) | cpu | cuda
  // MBRA's collision term: "none" (off) or "sim" (nav/sim_depth.h: the simulator's depth for
  // simulated rides, training-time supervision of the relabeler only; real rides get none).
  std::string depth = "none";
  int threads = 0;  // torch intra-op threads (process-wide); 0: leave as is
  // MBRA's output range (m/s, rad/s). 0: paper keeps the release's 0.5 / 1.0; small takes the
  // embodiment's: the episodes' nominal top speeds (the labels stage's LabelParams) times
  // kEmbodimentSpeedMargin / kEmbodimentTurnMargin, since a rover's motor gain reaches 1.15 of
  // nominal and a sigmoid output cannot reach its bound. Recorded in the manifest
  // (architecture.net and normalization); relabeling and LogoNav read it from there.
  double max_linear_mps = 0;
  double max_angular_rps = 0;
  // Exponential moving average of the weights (decay; 0: off), what validation and the
  // published model use; the effective decay is min(ema, (1 + n) / (10 + n)) at step n.
  double ema = 0.999;
  // Sampling (nav/dataset.h SamplingOptions): probabilities of turn oversampling, of a
  // left-right mirror and (MBRA) of relabeling's past-command context.
  double turn_oversample = 0.5;
  double mirror = 0.5;
  double relabel_context = 0.5;

  nlohmann::json ToJson() const;
  // Missing fields keep their defaults; throws std::invalid_argument naming a bad field/value
  // (an unknown field too, so that a typo is not silently a default).
  static TrainRequest FromJson(const nlohmann::json& j);
  // Throws std::invalid_argument naming the first bad field (kind, size, labels, ranges).
  void Validate() const;
};

// The stage name under which a model's labels are stored (torch-free: erz_nav_core). Throws
// std::invalid_argument for a malformed id.
std::string MbraStage(const std::string& model_id);  // "mbra/<id>"

}  // namespace erz::nav
