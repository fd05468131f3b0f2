// Latency of the edge agent's control step (a harness, not a test): per policy step, the
// context from the frame history, LogoNav's forward pass (nav/policy.h) and the controller
// (mission/mission.h), and separately the per-frame work (JPEG decode of a 320x180 frame, Frame96,
// FrameHistory::Add), for LogoNav small and paper on the CPU with `--threads` intra-op threads
// (1: one core; scripts/bench-edge also pins the process with taskset). The weights are random
// (written with nav::WriteCheckpoint into a temporary model store and loaded back as the agent
// loads them): latency does not depend on their values.
//
//   edge_bench [--sizes small,paper] [--steps-small 200] [--steps-paper 30] [--threads 1]
//              [--json]
#include <torch/torch.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "mission/mission.h"
#include "nav/checkpoint.h"
#include "nav/networks.h"
#include "nav/policy.h"

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

constexpr double kBudgetMs = 1000.0 / 3;  // the policy's 3 Hz

struct Stats {
  double p50 = 0, p99 = 0, max = 0, mean = 0;
};

Stats Summarize(std::vector<double> ms) {
  std::sort(ms.begin(), ms.end());
  Stats s;
  const auto at = [&](double q) {
    const std::size_t i = static_cast<std::size_t>(std::ceil(q * static_cast<double>(ms.size())));
    return ms[std::min(ms.size() - 1, i == 0 ? 0 : i - 1)];
  };
  s.p50 = at(0.5);
  s.p99 = at(0.99);
  s.max = ms.back();
  for (double v : ms) s.mean += v / static_cast<double>(ms.size());
  return s;
}

double Ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

// A 320x180 JPEG with texture (noise over gradients), as the agent receives from /v2/front.
std::vector<std::uint8_t> TestJpeg(int width, int height) {
  cv::Mat img(height, width, CV_8UC3);
  std::mt19937 rng(7);
  for (int y = 0; y < height; ++y) {
    auto* row = img.ptr<cv::Vec3b>(y);
    for (int x = 0; x < width; ++x) {
      const int n = static_cast<int>(rng() % 40);
      row[x] = cv::Vec3b(static_cast<std::uint8_t>((x * 255 / width + n) % 256),
                         static_cast<std::uint8_t>((y * 255 / height + n) % 256),
                         static_cast<std::uint8_t>((x + y + n) % 256));
    }
  }
  std::vector<std::uint8_t> jpeg;
  cv::imencode(".jpg", img, jpeg, {cv::IMWRITE_JPEG_QUALITY, 80});
  return jpeg;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"edge_bench: edge control step latency (LogoNav on the CPU)"};
  std::string sizes = "small,paper";
  int steps_small = 200, steps_paper = 30, threads = 1;
  bool json = false;
  app.add_option("--sizes", sizes, "comma-separated LogoNav sizes");
  app.add_option("--steps-small", steps_small, "timed steps, small")->check(CLI::Range(1, 100000));
  app.add_option("--steps-paper", steps_paper, "timed steps, paper")->check(CLI::Range(1, 100000));
  app.add_option("--threads", threads, "torch intra-op threads")->check(CLI::Range(1, 256));
  app.add_flag("--json", json, "print JSON");
  CLI11_PARSE(app, argc, argv);

  const fs::path dir = fs::temp_directory_path() / ("erz_edge_bench_" + std::to_string(::getpid()) +
                                                    "_" + std::to_string(std::random_device{}()));
  nlohmann::json out = nlohmann::json::array();
  const std::vector<std::uint8_t> jpeg = TestJpeg(320, 180);
  int rc = 0;
  try {
    std::stringstream list(sizes);
    for (std::string size; std::getline(list, size, ',');) {
      const erz::nav::NetSize net_size = erz::nav::ParseNetSize(size);
      const int steps = net_size == erz::nav::NetSize::kPaper ? steps_paper : steps_small;
      // A random-init model in a temporary store, loaded back as the agent loads one.
      erz::nav::ModelStore models(dir);
      std::string id;
      {
        torch::manual_seed(1);
        erz::nav::LogoNavNet net(erz::nav::NetConfig::For(net_size));
        erz::nav::ModelManifest m;
        m.kind = "logonav";
        m.size = size;
        m.architecture = {{"net", net->config().ToJson()}};
        const fs::path staged = models.StagingDir();
        m = erz::nav::WriteCheckpoint(*net, m, staged);
        models.Publish(staged, m.id);
        id = m.id;
      }
      const auto policy = erz::nav::LoadLogoNavPolicy(dir.string(), id, threads);

      erz::mission::FrameHistory history;
      const erz::mission::ControllerOptions controller;
      double t_s = 0;
      std::vector<double> frame_ms, control_ms, predict_ms, total_ms;
      double sink = 0;
      const auto add_frame = [&] {
        const auto a = Clock::now();
        const cv::Mat bgr = cv::imdecode(jpeg, cv::IMREAD_COLOR);
        history.Add(t_s, bgr);  // Frame96 + copy into the history
        const auto b = Clock::now();
        t_s += 0.1;
        return Ms(a, b);
      };
      for (int i = 0; i < 20; ++i) add_frame();  // 2 s of 10 Hz history
      const int warmup = 3;
      for (int i = 0; i < warmup + steps; ++i) {
        // At 10 Hz the agent decodes 3 frames per policy step: one core's work per 1/3 s is the
        // step plus those 3 frames.
        const double f_ms = add_frame();
        const double f3_ms = f_ms + add_frame() + add_frame();
        const auto a = Clock::now();
        const auto context = history.Context();
        if (!context) throw std::runtime_error("no context");
        erz::nav::PolicyInput in;
        in.frames = *context;
        in.goal_x_m = 20;
        in.goal_y_m = -3;
        in.goal_heading_rad = -0.1;
        const auto b = Clock::now();
        const std::vector<erz::nav::Waypoint2> w = policy->Predict(in);
        const auto c = Clock::now();
        const erz::mission::DriveCommand cmd =
            erz::mission::WaypointToCommand(w[2].x_m, w[2].y_m, controller);
        const auto d = Clock::now();
        sink += cmd.linear + cmd.angular;
        if (i < warmup) continue;
        frame_ms.push_back(f_ms);
        predict_ms.push_back(Ms(b, c));
        control_ms.push_back(Ms(a, d));
        total_ms.push_back(Ms(a, d) + f3_ms);
      }
      const Stats f = Summarize(frame_ms), p = Summarize(predict_ms), s = Summarize(control_ms);
      const Stats t = Summarize(total_ms);
      const double headroom = kBudgetMs - t.p99;
      out.push_back(
          {{"size", size},
           {"model", id},
           {"threads", threads},
           {"steps", steps},
           {"step_ms", {{"p50", s.p50}, {"p99", s.p99}, {"max", s.max}, {"mean", s.mean}}},
           {"predict_ms", {{"p50", p.p50}, {"p99", p.p99}, {"max", p.max}}},
           {"frame_ms", {{"p50", f.p50}, {"p99", f.p99}, {"max", f.max}}},
           {"step_plus_3_frames_ms", {{"p50", t.p50}, {"p99", t.p99}, {"max", t.max}}},
           {"budget_ms", kBudgetMs},
           {"headroom_ms", headroom},
           {"sink", sink}});
      if (!json) {
        std::printf(
            "logonav %-5s threads %d, %d steps\n"
            "  control step (context + predict + controller) p50 %8.2f  p99 %8.2f  max %8.2f ms"
            " (predict alone p50 %.2f)\n"
            "  frame (320x180 JPEG decode + Frame96 + Add)   p50 %8.2f  p99 %8.2f  max %8.2f ms\n"
            "  step + 3 frames (one core's work per 1/3 s)   p50 %8.2f  p99 %8.2f  max %8.2f ms\n"
            "  3 Hz budget %.0f ms: headroom at p99 %.0f ms (%.0f%% used)\n",
            size.c_str(), threads, steps, s.p50, s.p99, s.max, p.p50, f.p50, f.p99, f.max, t.p50,
            t.p99, t.max, kBudgetMs, headroom, 100 * t.p99 / kBudgetMs);
        std::fflush(stdout);
      }
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "edge_bench: %s\n", e.what());
    rc = 1;
  }
  std::error_code ec;
  fs::remove_all(dir, ec);
  if (json && rc == 0) std::cout << out.dump() << std::endl;
  return rc;
}
