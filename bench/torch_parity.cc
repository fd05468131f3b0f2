// The C++ half of the parity and speed check against PyTorch (issue 18 item 5; a benchmark, not a
// test: Python's torch is not a project dependency). For each of the `paper` networks (MBRA,
// LogoNav) it makes random weights, BatchNorm statistics included (so that eval mode's batch
// norm is not the identity), saves them as torch.save(model.state_dict()) would
// (nav::SaveStateDict), runs fixed random inputs through the network in eval mode, and writes
// the inputs, the outputs and the time per forward pass. bench/torch_parity.py then loads the same
// weights.pt into Python transcriptions of the release's classes, runs the same inputs at the same
// batch and threads, and reports the largest output difference and the speed ratio.
//
//   torch_parity --out DIR [--nets mbra,logonav] [--size paper] [--batch 8] [--threads 1]
//                [--iterations 5] [--seed 1] [--malloc reuse|default] [--profile]
// writes DIR/<net>/weights.pt, DIR/<net>/io.pt (a dict of tensors: the inputs by the forward's
// argument names, the outputs as out_*) and DIR/<net>/cpp.json (size, batch, threads, the median
// and best seconds per forward pass, and `parts`: the median seconds of each part of the forward
// pass on its own, through the split forwards of nav/networks.h: obs_encoder = the 6B context
// frames through obs_encoder + compress_obs_enc, goal_encoder = goal_encoder +
// compress_goal_enc (MBRA), decoder = tokens -> outputs, which torch_parity.py times the same
// way to tell where a difference in speed comes from). --profile adds DIR/<net>/profile.json, a
// Chrome trace of one forward pass by libtorch's profiler (every ATen op with its time), to set
// beside torch.autograd.profiler's of the Python side.
//
// --malloc reuse (the default) sets glibc's allocator up as relabeling does
// (nav::ReuseLargeAllocations: large blocks reused, not mapped and unmapped per tensor, whose page
// faults were half of a paper forward pass on the 2-core VM); cpp.json says so and
// torch_parity.py sets the Python process up the same way, so that the ratio compares the
// networks' code, not two allocator settings. --malloc default leaves both processes as they are.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <torch/torch.h>

#include "nav/learning.h"
#include "nav/networks.h"
#include "nav/state_dict.h"

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

// Random BatchNorm statistics and affine parameters, so that eval-mode batch norm does work.
void RandomizeNormalization(torch::nn::Module& net) {
  torch::NoGradGuard no_grad;
  for (auto& b : net.named_buffers()) {
    const std::string& name = b.key();
    if (name.ends_with("running_mean")) b.value().uniform_(-0.2, 0.2);
    if (name.ends_with("running_var")) b.value().uniform_(0.5, 1.5);
  }
  for (auto& p : net.named_parameters()) {
    const std::string& name = p.key();
    const bool norm = name.find("_bn") != std::string::npos || name.find(".bn") != std::string::npos ||
                      name.find("norm") != std::string::npos;
    if (norm && name.ends_with(".weight")) p.value().uniform_(0.8, 1.2);
    if (norm && name.ends_with(".bias")) p.value().uniform_(-0.1, 0.1);
  }
}

// A module holding named tensors as buffers: saved with SaveStateDict it is a torch.save'd dict.
struct TensorsImpl : torch::nn::Module {
  void Add(const std::string& name, const torch::Tensor& t) { register_buffer(name, t.contiguous()); }
};
TORCH_MODULE(Tensors);

struct Timing {
  double median_s = 0, best_s = 0;
};

// The context frames of obs [B, 18, H, W] as one batch [6B, 3, H, W], frame-major (the order
// the forward pass encodes them in).
torch::Tensor FrameMajor(const torch::Tensor& obs) {
  const int64_t b = obs.size(0), k = erz::nav::kContextFrames;
  return obs.reshape({b, k, 3, obs.size(2), obs.size(3)})
      .transpose(0, 1)
      .reshape({k * b, 3, obs.size(2), obs.size(3)});
}

// tokens [6B, d] frame-major -> [B, 6, d]
torch::Tensor SampleMajor(const torch::Tensor& tokens, int64_t b) {
  return tokens.reshape({erz::nav::kContextFrames, b, tokens.size(1)}).transpose(0, 1);
}

template <typename F>
Timing Time(int iterations, F&& forward) {
  forward();  // warm-up: allocator, kernels' first-call work
  std::vector<double> s;
  for (int i = 0; i < iterations; ++i) {
    const auto t0 = Clock::now();
    forward();
    s.push_back(std::chrono::duration<double>(Clock::now() - t0).count());
  }
  std::sort(s.begin(), s.end());
  return {s[s.size() / 2], s.front()};
}

void WriteJson(const fs::path& path, const nlohmann::json& j) {
  std::ofstream out(path);
  out << j.dump(1) << '\n';
  if (!out) throw std::runtime_error("cannot write " + path.string());
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"torch_parity: the C++ side of the PyTorch parity and speed check"};
  std::string out_dir, nets = "mbra,logonav", size = "paper";
  int batch = 8, threads = 1, iterations = 5;
  std::uint64_t seed = 1;
  bool profile = false;
  std::string malloc_mode = "reuse";
  app.add_option("--out", out_dir, "output folder")->required();
  app.add_option("--nets", nets, "comma-separated: mbra, logonav");
  app.add_option("--size", size, "network size: paper or small");
  app.add_option("--batch", batch, "frames per forward pass")->check(CLI::Range(1, 256));
  app.add_option("--threads", threads, "torch intra-op threads")->check(CLI::Range(1, 256));
  app.add_option("--iterations", iterations, "timed forward passes")->check(CLI::Range(1, 1000));
  app.add_option("--seed", seed, "random seed of the weights and inputs");
  app.add_flag("--profile", profile, "also write <net>/profile.json, a trace of one forward pass");
  app.add_option("--malloc", malloc_mode, "glibc allocator setup of both sides: reuse or default")
      ->check(CLI::IsMember({"reuse", "default"}));
  CLI11_PARSE(app, argc, argv);
  try {
    if (malloc_mode == "reuse") erz::nav::ReuseLargeAllocations();
    torch::set_num_threads(threads);
    torch::manual_seed(seed);
    const erz::nav::NetConfig config = erz::nav::NetConfig::For(erz::nav::ParseNetSize(size));
    const int64_t b = batch, f = 3 * erz::nav::kContextFrames, px = erz::nav::kImageSize;
    std::stringstream list(nets);
    for (std::string net; std::getline(list, net, ',');) {
      const fs::path dir = fs::path(out_dir) / net;
      fs::create_directories(dir);
      Tensors io;
      const torch::Tensor obs = erz::nav::NormalizeImages(torch::rand({b, f, px, px}));
      io->Add("obs", obs);
      Timing timing;
      nlohmann::json parts;
      const auto newest = erz::nav::FrameRole::kNewest;  // paper: the roles are one encoding
      const torch::Tensor frames = FrameMajor(obs);
      if (net == "mbra") {
        erz::nav::MbraNet model(config);
        RandomizeNormalization(*model);
        model->eval();
        erz::nav::SaveStateDict(*model, dir / "weights.pt");
        const torch::Tensor goal = erz::nav::NormalizeImages(torch::rand({b, 3, px, px}));
        const torch::Tensor radius = torch::rand({b, 1, 1}) * 0.3 + 0.1;
        const torch::Tensor delay = torch::randint(0, 4, {b, 1, 1}).to(torch::kFloat);
        const torch::Tensor past = torch::rand({b, 2 * erz::nav::kPastCommands, 1}) - 0.3;
        io->Add("goal_img", goal);
        io->Add("robot_size", radius);
        io->Add("delay", delay);
        io->Add("vel_past", past);
        torch::InferenceMode guard;
        erz::nav::MbraOutput y = model->forward(obs, goal, radius, delay, past);
        io->Add("out_v", y.v);
        io->Add("out_w", y.w);
        io->Add("out_dist", y.dist);
        timing = Time(iterations, [&] { model->forward(obs, goal, radius, delay, past); });
        if (profile) {
          torch::autograd::profiler::RecordProfile trace((dir / "profile.json").string());
          model->forward(obs, goal, radius, delay, past);
        }
        const int64_t newest_channel = 3 * (erz::nav::kContextFrames - 1);
        const torch::Tensor pair =
            torch::cat({obs.slice(1, newest_channel, newest_channel + 3), goal}, 1);
        const torch::Tensor tokens = SampleMajor(model->ObsTokens(frames, newest), b);
        const torch::Tensor goal_tokens = model->GoalTokens(pair);
        parts["obs_encoder"] = Time(iterations, [&] { model->ObsTokens(frames, newest); }).median_s;
        parts["goal_encoder"] = Time(iterations, [&] { model->GoalTokens(pair); }).median_s;
        parts["decoder"] = Time(iterations, [&] {
                             model->ForwardFromTokens(tokens, goal_tokens, radius, delay, past);
                           }).median_s;
      } else if (net == "logonav") {
        erz::nav::LogoNavNet model(config);
        RandomizeNormalization(*model);
        model->eval();
        erz::nav::SaveStateDict(*model, dir / "weights.pt");
        torch::Tensor goal = torch::randn({b, 4});
        goal.slice(1, 2, 4).copy_(torch::nn::functional::normalize(
            goal.slice(1, 2, 4), torch::nn::functional::NormalizeFuncOptions().dim(1)));
        io->Add("goal_pose", goal);
        torch::InferenceMode guard;
        io->Add("out_actions", model->forward(obs, goal));
        timing = Time(iterations, [&] { model->forward(obs, goal); });
        if (profile) {
          torch::autograd::profiler::RecordProfile trace((dir / "profile.json").string());
          model->forward(obs, goal);
        }
        const torch::Tensor tokens = SampleMajor(model->FrameTokens(frames, newest), b);
        parts["obs_encoder"] =
            Time(iterations, [&] { model->FrameTokens(frames, newest); }).median_s;
        parts["decoder"] =
            Time(iterations, [&] {
              erz::nav::LogoNavActionsFromRaw(model->RawActionsFromTokens(tokens, goal));
            }).median_s;
      } else {
        throw std::invalid_argument("unknown net '" + net + "' (expected mbra or logonav)");
      }
      erz::nav::SaveStateDict(*io, dir / "io.pt");
      WriteJson(dir / "cpp.json", {{"net", net},
                                   {"size", size},
                                   {"batch", batch},
                                   {"threads", threads},
                                   {"iterations", iterations},
                                   {"median_s", timing.median_s},
                                   {"best_s", timing.best_s},
                                   {"parts", parts},
                                   {"malloc", malloc_mode}});
      std::printf("%s %s: batch %d, %d threads: C++ %.1f ms per forward pass (median of %d)\n",
                  net.c_str(), size.c_str(), batch, threads, timing.median_s * 1e3, iterations);
      std::fflush(stdout);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "torch_parity: %s\n", e.what());
    return 1;
  }
  return 0;
}
