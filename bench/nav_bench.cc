// Inference speed of the learning networks (a harness, not a test): frames per second of MBRA
// (relabeling) and LogoNav (the policy), small and paper, on the CPU with the given threads and
// on CUDA when this libtorch has it. A "frame" is one labeled frame: 6 context images (+ a goal
// image for MBRA) in, 8 actions out.
//
//   nav_bench [--threads N] [--batch B] [--iterations K] [--sizes small,paper] [--json]
//   nav_bench --train [--sizes small-v1,small] ...   training samples/s (forward, loss,
//             backward, AdamW; no data loading), with the ratio of each size to the first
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

int main(int argc, char** argv) {
  CLI::App app{"nav_bench: MBRA / LogoNav inference frames per second"};
  int threads = 1, batch = 16, iterations = 5;
  std::string sizes = "small,paper";
  bool json = false, train = false;
  app.add_option("--threads", threads, "torch intra-op threads")->check(CLI::Range(1, 256));
  app.add_option("--batch", batch, "frames per forward pass")->check(CLI::Range(1, 1024));
  app.add_option("--iterations", iterations, "timed batches")->check(CLI::Range(1, 10000));
  app.add_option("--sizes", sizes, "comma-separated sizes");
  app.add_flag("--json", json, "print JSON");
  app.add_flag("--train", train,
               "training samples/s instead of inference (small-v1: the small design before "
               "issue 12, the baseline)");
  CLI11_PARSE(app, argc, argv);
  torch::set_num_threads(threads);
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
