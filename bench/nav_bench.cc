// Inference speed of the learning networks (a harness, not a test): frames per second of MBRA
// (relabeling) and LogoNav (the policy), small and paper, on the CPU with the given threads and
// on CUDA when this libtorch has it. A "frame" is one labeled frame: 6 context images (+ a goal
// image for MBRA) in, 8 actions out.
//
//   nav_bench [--threads N] [--batch B] [--iterations K] [--sizes small,paper] [--json]
#include <cstdio>
#include <iostream>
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
  bool json = false;
  app.add_option("--threads", threads, "torch intra-op threads")->check(CLI::Range(1, 256));
  app.add_option("--batch", batch, "frames per forward pass")->check(CLI::Range(1, 1024));
  app.add_option("--iterations", iterations, "timed batches")->check(CLI::Range(1, 10000));
  app.add_option("--sizes", sizes, "comma-separated sizes");
  app.add_flag("--json", json, "print JSON");
  CLI11_PARSE(app, argc, argv);
  torch::set_num_threads(threads);
  std::vector<std::string> devices = {"cpu"};
  if (torch::cuda::is_available()) devices.push_back("cuda");
  nlohmann::json out = nlohmann::json::array();
  std::stringstream list(sizes);
  for (std::string size; std::getline(list, size, ',');) {
    for (const std::string kind : {"mbra", "logonav"}) {
      for (const std::string& device : devices) {
        const int b = device == "cuda" ? std::max(batch, 64) : batch;
        const double fps = erz::nav::InferenceFramesPerSecond(kind, size, device, b, iterations);
        out.push_back({{"kind", kind}, {"size", size}, {"device", device}, {"batch", b},
                       {"threads", threads}, {"frames_per_s", fps}});
        if (!json) {
          std::printf("%-8s %-6s %-5s batch %4d threads %2d: %9.1f frames/s\n", kind.c_str(),
                      size.c_str(), device.c_str(), b, threads, fps);
          std::fflush(stdout);
        }
      }
    }
  }
  if (json) std::cout << out.dump() << std::endl;
  return 0;
}
