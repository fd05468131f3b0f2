// Inference speed of the learning networks (a harness, not a test): frames per second of MBRA
// (relabeling) and LogoNav (the policy), small and paper, on the CPU with the given threads and
// on CUDA when this libtorch has it. A "frame" is one labeled frame: 6 context images (+ a goal
// image for MBRA) in, 8 actions out.
//
//   nav_bench [--threads N] [--batch B] [--iterations K] [--sizes small,paper] [--json]
//   nav_bench --train [--sizes small-v1,small] ...   training samples/s (forward, loss,
//             backward, AdamW; no data loading), with the ratio of each size to the first
//   nav_bench --relabel [--sizes small,paper] [--episode-s 60] ...   MBRA relabel labels/s of a
//             synthetic episode (nav::RunMbraOnEpisode; 10 Hz frames, one label per frame),
//             each frame encoded once for all the labels that use it, and every label's own
//             forward pass (the code before), in the same run
// With $ERZ_BENCH_REPORT set (scripts/bench), the relabel figures are rows of the report.
#include <sched.h>

#include <cstdio>
#include <iostream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <torch/torch.h>

#include "nav/learning.h"
#include "report.h"

int main(int argc, char** argv) {
  CLI::App app{"nav_bench: MBRA / LogoNav inference frames per second"};
  int threads = 1, batch = 16, iterations = 5;
  std::string sizes = "small,paper";
  bool json = false, train = false, relabel = false;
  double episode_s = 60;
  app.add_option("--threads", threads, "torch intra-op threads")->check(CLI::Range(1, 256));
  app.add_option("--batch", batch, "frames per forward pass")->check(CLI::Range(1, 1024));
  app.add_option("--iterations", iterations, "timed batches")->check(CLI::Range(1, 10000));
  app.add_option("--sizes", sizes, "comma-separated sizes");
  app.add_flag("--json", json, "print JSON");
  app.add_flag("--train", train,
               "training samples/s instead of inference (small-v1: the small design before "
               "issue 12, the baseline)");
  app.add_flag("--relabel", relabel, "MBRA relabel labels/s, frames reused and not");
  app.add_option("--episode-s", episode_s, "relabel: synthetic episode length")
      ->check(CLI::Range(1.0, 3600.0));
  CLI11_PARSE(app, argc, argv);
  torch::set_num_threads(threads);
  if (relabel) {
    erz::nav::ReuseLargeAllocations();
    // The command as run, with the CPU pinning in effect (scripts/bench runs it under taskset).
    std::string command;
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof set, &set) == 0 && CPU_COUNT(&set) == 1) {
      for (int c = 0; c < CPU_SETSIZE; ++c) {
        if (CPU_ISSET(c, &set)) command = "taskset -c " + std::to_string(c) + " ";
      }
    }
    command += "nav_bench";
    for (int i = 1; i < argc; ++i) command += std::string(" ") + argv[i];
    nlohmann::json rows = nlohmann::json::array();
    std::stringstream relabel_sizes(sizes);
    for (std::string size; std::getline(relabel_sizes, size, ',');) {
      const double before = erz::nav::RelabelFramesPerSecond(size, "cpu", batch, false, episode_s);
      const double after = erz::nav::RelabelFramesPerSecond(size, "cpu", batch, true, episode_s);
      rows.push_back({{"size", size}, {"batch", batch}, {"threads", threads},
                      {"episode_s", episode_s}, {"per_label_frames_per_s", before},
                      {"reused_frames_per_s", after}});
      if (!json) {
        std::printf("relabel  %-8s cpu   batch %4d threads %2d: %9.1f frames per CPU-second, "
                    "frames encoded once (%.1f every label's own, x%.2f)\n",
                    size.c_str(), batch, threads, after, before, after / before);
        std::fflush(stdout);
      }
      const std::string target = size == "paper" ? ">= 1.0x PyTorch eager, CPU"
                                                 : ">= 2000 frames/s/core";
      const std::string per = threads == 1 ? "/core" : " (" + std::to_string(threads) + " threads)";
      erz::bench::AddReportRow({.path = "`" + size + "` MBRA relabel, frames encoded once: frames/s" + per,
                                .value = after,
                                .unit = "frames/s",
                                .anchor = "every label's own forward pass, same run",
                                .anchor_value = before,
                                .target = target,
                                .command = command});
    }
    if (json) std::cout << rows.dump() << std::endl;
    return 0;
  }
  std::vector<std::string> devices = {"cpu"};
  if (torch::cuda::is_available()) devices.push_back("cuda");
  nlohmann::json out = nlohmann::json::array();
  std::stringstream list(sizes);
  std::map<std::string, double> first;  // kind/device -> the first size's figure
  for (std::string size; std::getline(list, size, ',');) {
    for (const std::string kind : {"mbra", "logonav"}) {
      for (const std::string& device : devices) {
        const int b = device == "cuda" ? std::max(batch, 64) : batch;
        const double fps =
            train ? erz::nav::TrainingSamplesPerSecond(kind, size, device, b, iterations)
                  : erz::nav::InferenceFramesPerSecond(kind, size, device, b, iterations);
        const std::string key = kind + "/" + device;
        if (!first.count(key)) first[key] = fps;
        out.push_back({{"kind", kind}, {"size", size}, {"device", device}, {"batch", b},
                       {"threads", threads}, {train ? "train_samples_per_s" : "frames_per_s", fps},
                       {"ratio_to_first", fps / first[key]}});
        if (!json) {
          std::printf("%-8s %-8s %-5s batch %4d threads %2d: %9.1f %s (x%.2f)\n", kind.c_str(),
                      size.c_str(), device.c_str(), b, threads, fps,
                      train ? "training samples/s" : "frames/s", fps / first[key]);
          std::fflush(stdout);
        }
      }
    }
  }
  if (json) std::cout << out.dump() << std::endl;
  return 0;
}
