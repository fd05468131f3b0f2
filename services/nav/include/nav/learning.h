// The learning jobs, torch-free at this interface so that the worker and fleetctl include it
// without libtorch's headers (it is implemented by erz_nav, which exists only where libtorch
// was found: ERZ_HAVE_TORCH).
//
//   train-mbra     J_mbl on the EKF goal poses of stored episodes      -> models/<mbra id>
//   relabel        MBRA labels for every labeled frame of one episode  -> stage output
//                  "mbra/<model id>" (version 1), a label table (pipeline::EncodeLabeling)
//   train-logonav  J_il on raw, EKF or MBRA labels                      -> models/<logonav id>
//
// Training is resumable: the run key (a hash of the request without max_minutes, device,
// threads and checkpoint_every, of the resolved episodes, step count, batch size and learning
// rate, and of the label versions) names DIR/models/.work/<key>/ where a checkpoint (weights,
// AdamW state, step, curves) is written every checkpoint_every steps, on cancel and at the end.
// A rerun of the same request continues from it; a run that reached max_steps returns its
// published model again (already_done); one stopped by max_minutes published what it had and
// continues on a rerun. torch's generator is reseeded from (seed, step) before every step and
// batches come from the datasets' deterministic epoch order, so an interrupted and resumed run
// ends with the same weights as an uninterrupted one (same device and thread count).
// Episode frames are cached under DIR/cache/frames96. Progress is reported through the callback
// (and logged every ~10 s). Loss curves go to curves.json and curves.png in the work dir and in
// the published model.
//
// The loop: AdamW (torch's defaults but lr), linear warm-up over max_steps / 20 steps (1..500)
// then cosine decay to 1% of lr, gradients clipped to norm 1; a step is one batch; validation
// (eval mode, no grad) on up to 512 samples of the validation episodes at step 0, every
// checkpoint_every steps and at the end, with the EMA weights when `ema` is on (those are what
// is published). With max_minutes the schedule is sized to the time budget, so that a run
// stopped by the clock has annealed: after kPlanProbeSteps steps of a call (at lr, after the
// warm-up), the call measures its step rate and plans its end step (at most max_steps) to finish
// inside the budget; the cosine runs from the call's first step to that end (recorded in the
// checkpoint; a rerun plans its own, a warm restart). Runs without max_minutes are unchanged.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "nav/dataset.h"
#include "nav/depth.h"
#include "nav/train_request.h"
#include "storage/store.h"

namespace erz::nav {

struct TrainProgress {
  std::int64_t step = 0, total_steps = 0;
  int epoch = 0;
  double train_loss = 0;
  double validation_loss = -1;  // < 0: not evaluated at this step
  double samples_per_s = 0;
  double elapsed_s = 0;
  std::string phase;  // "loading", "training", "validating", "publishing"
};

struct TrainResult {
  std::string model_id;
  std::filesystem::path model_dir;
  std::int64_t steps = 0;
  bool resumed = false;       // continued from a checkpoint
  bool already_done = false;  // the same request had finished before
  double seconds = 0;         // training time, all calls of the run together
  double samples_per_s = 0;   // this call's
  nlohmann::json metrics;     // as in the manifest
};

// Called at each logged step (every max_steps / 200 steps, at least every checkpoint_every) and
// on phase changes.
using ProgressFn = std::function<void(const TrainProgress&)>;
// Asked before every step (keep it cheap); true: stop now (a checkpoint is written and kept).
using CancelFn = std::function<bool()>;

// Thrown when cancelled; the work dir keeps the last checkpoint.
class TrainingCancelled : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// The depth source behind TrainRequest::depth "sim", supplied by the program that trains: nav
// does not link the simulator. The worker and fleetctl pass nav/sim_depth.h's SimulatorDepth
// (target erz_sim_depth); given the data dir, it returns the source.
using DepthFactory =
    std::function<std::unique_ptr<DepthSource>(const std::filesystem::path& data_dir)>;

// Trains. Throws std::invalid_argument for a bad request, for an MBRA request with depth "sim"
// and no sim_depth factory, or when no usable episode (or, for LogoNav on MBRA labels, no
// relabeled episode) exists; TrainingCancelled.
TrainResult Train(storage::Store& store, const std::filesystem::path& data_dir,
                  const TrainRequest& request, const ProgressFn& progress = {},
                  const CancelFn& cancel = {}, const DepthFactory& sim_depth = {});

struct RelabelResult {
  std::string episode_id;
  std::string model_id;
  std::int64_t labels = 0;   // labeled frames given MBRA labels
  std::int64_t skipped = 0;  // labeled frames without a goal frame in their segment
  double seconds = 0;
  storage::StageOutput output;  // stage "mbra/<model>", to be written (PutStageOutput)
};

// Runs a trained MBRA over one episode's labeled frames (batched), writing nothing. Inputs as
// the release annotates: radius 0.3 m, delay 0, past commands v 0.5 and w 0; each label's 8
// poses integrate its 8 (v, w) by exact unicycle steps of 1/3 s. The output's params record
// the model and, as params["input"]["labels"], the labels output read (pipeline::CommitStage
// refuses the result if that was rewritten meanwhile).
// Loaded models are cached per process (by id). Throws std::out_of_range/invalid_argument for an
// unknown or non-MBRA model (or a weights file that fails its sha256), storage::NotFoundError
// when the episode's pipeline outputs are missing.
RelabelResult Relabel(storage::Store& store, const std::filesystem::path& data_dir,
                      const std::string& model_id, const std::string& episode_id,
                      const std::string& device = "auto", int batch_size = 32);


// Process setup for batch inference and training (call from main, or before the first batch):
// glibc's allocator keeps freed memory for reuse (no mmap for large blocks, no trimming below
// 1 GiB) instead of mapping and unmapping each large activation tensor per batch, a page fault
// per 4 KiB touched. On the 2-core VM that was most of relabel's time (MBRA small, every label's
// own forward, batch 32: 88 -> 225 labels/s). Freed memory then stays with the process.
// Idempotent; Relabel calls it.
void ReuseLargeAllocations();

// MBRA's actions for every label of an episode that has relabel inputs (RelabelFramesOf), in
// label order, with the relabel inputs (radius 0.3 m, delay 0, past commands v 0.5 w 0), on
// `device`, the network in eval mode, no autograd. With reuse_frames, each frame is encoded
// once per role (MbraNetImpl::ObsTokens, batches of batch_size frames) for all the labels whose
// context holds it, then the goal pairs and the decoder run batch_size labels at a time;
// without, each batch of labels goes through forward (six frames per label, the reference).
// Both give the same actions up to float rounding of batching. Throws std::invalid_argument for
// batch_size < 1 or an inconsistent episode.
struct MbraActions {
  std::vector<int> labels;  // label indices with inputs, ascending
  torch::Tensor v, w;       // [labels.size(), 8] float on the CPU (m/s, rad/s)
};
MbraActions RunMbraOnEpisode(MbraNetImpl& net, const EpisodeData& episode, torch::Device device,
                             int batch_size, bool reuse_frames = true);

// Relabel throughput (benchmarks): labels per second of the process's CPU time (all its threads:
// frames/s/core, which the other processes of a shared machine do not change) of
// RunMbraOnEpisode on a synthetic episode of `seconds` of 10 Hz frames (random pixels, one label
// per frame, one segment) with a fresh network of `size`, after a warm-up pass over a short
// episode. Throws std::invalid_argument as
// InferenceFramesPerSecond.
double RelabelFramesPerSecond(const std::string& size, const std::string& device, int batch,
                              bool reuse_frames, double seconds);

// Frames per second of inference (benchmarks): runs `iterations` batches of `batch` random
// inputs through a fresh network of `kind`/`size` on `device` (eval mode, no grad), after one
// warm-up batch. Throws std::invalid_argument for a bad kind, size, device or count.
double InferenceFramesPerSecond(const std::string& kind, const std::string& size,
                                const std::string& device, int batch, int iterations);
// Training samples per second (benchmarks): `iterations` optimizer steps (forward, the kind's
// loss, backward, AdamW) on random batches of `batch` through a fresh network of `kind`/`size`,
// after one warm-up step; data loading not included. size may also be "small-v1", the small
// design before spatial features, half-resolution context and packed scalars (issue 12's
// baseline). Throws std::invalid_argument as InferenceFramesPerSecond.
double TrainingSamplesPerSecond(const std::string& kind, const std::string& size,
                                const std::string& device, int batch, int iterations);

}  // namespace erz::nav
