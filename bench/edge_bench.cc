// Latency of the edge agent's control loop (a harness, not a test), for LogoNav small and paper
// on the CPU with `--threads` intra-op threads (1: one core; scripts/bench-edge also pins the
// process with taskset). It replays what the agent does at 10 Hz: every tick decodes a new
// 320x180 JPEG (each tick's image different), turns it into Frame96 in the history (FrameHistory::
// Add) and hands the newest frame to the policy (Prefetch, as MissionRunner does); on the 3 Hz
// policy ticks (the runner's deadlines, 0.3 or 0.4 s apart) it also takes the context, runs
// Predict and the controller. The whole step is such a policy tick: frame decode + policy +
// controller. Two policies of the same model run on the same frames, one with the per-frame
// cache (nav::LogoNavPolicyOptions::cache_frames) and one without (every step encodes its six
// frames, the code before the cache), each timed alone; their waypoints are compared (the
// largest difference, metres / radians, must stay within 1e-5). Besides the wall time, each
// step's CPU time (this thread's), which the other processes of a shared machine do not
// inflate. The weights are random
// (written with nav::WriteCheckpoint into a temporary model store and loaded back as the agent
// loads them): latency does not depend on their values.
//
//   edge_bench [--sizes small,paper] [--steps-small 200] [--steps-paper 60] [--threads 1]
//              [--json]
// With $ERZ_BENCH_REPORT set (scripts/bench), each figure is also a row of the report.
#include <sched.h>
#include <time.h>
#include <torch/torch.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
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
#include "report.h"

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

// This thread's CPU time (ms): on a shared machine the wall time of a step also counts the time
// other processes had the core; the CPU time does not.
double ThreadCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e3 + static_cast<double>(ts.tv_nsec) * 1e-6;
}

// A 320x180 JPEG with texture (noise over gradients), as the agent receives from /v2/front; each
// seed a different image.
std::vector<std::uint8_t> TestJpeg(int width, int height, std::uint32_t seed) {
  cv::Mat img(height, width, CV_8UC3);
  std::mt19937 rng(seed);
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

// Per tick of one policy: its own work (prefetch, and on policy ticks context + predict +
// controller) plus the shared frame decode.
struct Series {
  std::vector<double> step_ms, tick_ms, predict_ms, step_cpu_ms;
  double sink = 0;
};

// The command line as run, with the CPU pinning that was in effect.
std::string CommandLine(int argc, char** argv) {
  std::string cmd;
  cpu_set_t set;
  if (sched_getaffinity(0, sizeof set, &set) == 0 && CPU_COUNT(&set) == 1) {
    for (int c = 0; c < CPU_SETSIZE; ++c) {
      if (CPU_ISSET(c, &set)) cmd = "taskset -c " + std::to_string(c) + " ";
    }
  }
  for (int i = 0; i < argc; ++i) cmd += (i ? " " : "") + std::string(i ? argv[i] : "edge_bench");
  return cmd;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"edge_bench: edge control step latency (LogoNav on the CPU), cached and uncached"};
  std::string sizes = "small,paper";
  int steps_small = 200, steps_paper = 60, threads = 1;
  bool json = false;
  app.add_option("--sizes", sizes, "comma-separated LogoNav sizes");
  app.add_option("--steps-small", steps_small, "timed steps, small")->check(CLI::Range(1, 100000));
  app.add_option("--steps-paper", steps_paper, "timed steps, paper")->check(CLI::Range(1, 100000));
  app.add_option("--threads", threads, "torch intra-op threads")->check(CLI::Range(1, 256));
  app.add_flag("--json", json, "print JSON");
  CLI11_PARSE(app, argc, argv);
  const std::string command = CommandLine(argc, argv);

  const fs::path dir = fs::temp_directory_path() / ("erz_edge_bench_" + std::to_string(::getpid()) +
                                                    "_" + std::to_string(std::random_device{}()));
  nlohmann::json out = nlohmann::json::array();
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
      erz::nav::LogoNavPolicyOptions cached_options, uncached_options;
      cached_options.threads = uncached_options.threads = threads;
      uncached_options.cache_frames = false;
      const auto cached = erz::nav::LoadLogoNavPolicy(dir.string(), id, cached_options);
      const auto uncached = erz::nav::LoadLogoNavPolicy(dir.string(), id, uncached_options);

      // Every tick a different image: a cache must not profit from repeated pixels.
      constexpr int kPreRollTicks = 20;  // 2 s of 10 Hz history before the first step
      const int ticks = kPreRollTicks + (steps + 6) * 10 / 3 + 2;
      std::vector<std::vector<std::uint8_t>> jpegs;
      for (int i = 0; i < ticks; ++i) jpegs.push_back(TestJpeg(320, 180, 7 + i));

      erz::mission::FrameHistory history;
      const erz::mission::ControllerOptions controller;
      Series with_cache, without_cache;
      double max_diff = 0;
      // The first steps find frames from before the first prefetch; from the 5th on, a step's
      // context was all handed over on earlier ticks, as in a mission under way.
      const int warmup = 5;
      int step = 0;
      double next_run_tick = kPreRollTicks;
      for (int tick = 0; tick < ticks && step < warmup + steps; ++tick) {
        const double t_s = 0.1 * tick;
        const auto a = Clock::now();
        const double a_cpu = ThreadCpuMs();
        const cv::Mat bgr = cv::imdecode(jpegs[static_cast<std::size_t>(tick)], cv::IMREAD_COLOR);
        history.Add(t_s, bgr);  // Frame96 + copy into the history
        const double decode_ms = Ms(a, Clock::now());
        const double decode_cpu_ms = ThreadCpuMs() - a_cpu;
        if (!history.Context()) continue;  // the runner holds until the context is complete
        const bool policy_tick = tick >= kPreRollTicks && tick + 1e-9 >= next_run_tick;
        if (policy_tick) next_run_tick += 10.0 / 3;
        const bool timed = policy_tick ? step++ >= warmup : step > warmup;
        std::vector<erz::nav::Waypoint2> results[2];
        int which = 0;
        for (auto* policy : {cached.get(), uncached.get()}) {
          Series& series = which == 0 ? with_cache : without_cache;
          const auto b = Clock::now();
          const double b_cpu = ThreadCpuMs();
          const auto context = history.Context();
          if (!context) throw std::runtime_error("no context at tick " + std::to_string(tick));
          policy->Prefetch(*(*context)[5]);
          double predict_ms = 0;
          if (policy_tick) {
            erz::nav::PolicyInput in;
            in.frames = *context;
            in.goal_x_m = 20 - 0.05 * tick;
            in.goal_y_m = -3;
            in.goal_heading_rad = -0.1;
            const auto c = Clock::now();
            results[which] = policy->Predict(in);
            predict_ms = Ms(c, Clock::now());
            const erz::mission::DriveCommand cmd =
                erz::mission::WaypointToCommand(results[which][2].x_m, results[which][2].y_m,
                                                controller);
            series.sink += cmd.linear + cmd.angular;
          }
          const double own_ms = Ms(b, Clock::now());
          const double own_cpu_ms = ThreadCpuMs() - b_cpu;
          if (timed) {
            (policy_tick ? series.step_ms : series.tick_ms).push_back(decode_ms + own_ms);
            if (policy_tick) {
              series.predict_ms.push_back(predict_ms);
              series.step_cpu_ms.push_back(decode_cpu_ms + own_cpu_ms);
            }
          }
          ++which;
        }
        if (policy_tick) {
          for (std::size_t k = 0; k < results[0].size(); ++k) {
            max_diff = std::max({max_diff, std::abs(results[0][k].x_m - results[1][k].x_m),
                                 std::abs(results[0][k].y_m - results[1][k].y_m),
                                 std::abs(results[0][k].heading_rad - results[1][k].heading_rad)});
          }
        }
      }
      const erz::nav::FrameCacheStats cache = cached->cache_stats();
      nlohmann::json row = {{"size", size},          {"model", id},
                            {"threads", threads},    {"steps", steps},
                            {"budget_ms", kBudgetMs}, {"max_abs_diff", max_diff},
                            {"frames_encoded", cache.encoded}, {"frames_reused", cache.reused}};
      for (const auto& [name, series] :
           {std::pair<const char*, const Series*>{"cached", &with_cache},
            std::pair<const char*, const Series*>{"uncached", &without_cache}}) {
        const Stats st = Summarize(series->step_ms), tk = Summarize(series->tick_ms);
        const Stats pr = Summarize(series->predict_ms), cpu = Summarize(series->step_cpu_ms);
        row[name] = {{"step_ms", {{"p50", st.p50}, {"p99", st.p99}, {"max", st.max}, {"mean", st.mean}}},
                     {"other_tick_ms", {{"p50", tk.p50}, {"p99", tk.p99}, {"max", tk.max}}},
                     {"predict_ms", {{"p50", pr.p50}, {"p99", pr.p99}, {"max", pr.max}}},
                     {"step_cpu_ms", {{"p50", cpu.p50}, {"p99", cpu.p99}, {"max", cpu.max}}},
                     {"sink", series->sink}};
        if (!json) {
          std::printf(
              "logonav %-5s %-8s threads %d, %d steps\n"
              "  whole step (JPEG decode + Frame96 + policy + controller)  p50 %8.2f  p99 %8.2f"
              "  max %8.2f ms (predict alone p50 %.2f)\n"
              "  the same steps' CPU time (this thread)                    p50 %8.2f  p99 %8.2f"
              "  max %8.2f ms\n"
              "  other ticks (JPEG decode + Frame96 + prefetch)             p50 %8.2f  p99 %8.2f"
              "  max %8.2f ms\n",
              size.c_str(), name, threads, steps, st.p50, st.p99, st.max, pr.p50, cpu.p50,
              cpu.p99, cpu.max, tk.p50, tk.p99, tk.max);
        }
        const std::string what = "edge LogoNav " + size + " whole step on 1 core, " + name;
        const std::string target = size == "paper" ? "p99 <= 30 ms" : "-";
        for (const auto& [q, v] : {std::pair<const char*, double>{"p50", st.p50},
                                   std::pair<const char*, double>{"p99", st.p99},
                                   std::pair<const char*, double>{"max", st.max}}) {
          erz::bench::AddReportRow({.path = what + ": " + q,
                                    .value = v,
                                    .unit = "ms",
                                    .anchor = "the 333 ms tick at 3 Hz",
                                    .anchor_value = kBudgetMs,
                                    .target = target,
                                    .command = command});
        }
        erz::bench::AddReportRow({.path = what + ", CPU time: p99",
                                  .value = cpu.p99,
                                  .unit = "ms",
                                  .anchor = "the 333 ms tick at 3 Hz",
                                  .anchor_value = kBudgetMs,
                                  .target = target,
                                  .command = command});
      }
      erz::bench::AddReportRow({.path = "edge LogoNav " + size + ": largest cached vs uncached waypoint difference",
                                .value = max_diff,
                                .unit = "m or rad",
                                .target = "<= 1e-5",
                                .command = command});
      if (!json) {
        std::printf("  cached vs uncached waypoints: max difference %.3g; frames encoded %llu, "
                    "reused %llu; 3 Hz budget %.0f ms\n",
                    max_diff, static_cast<unsigned long long>(cache.encoded),
                    static_cast<unsigned long long>(cache.reused), kBudgetMs);
        std::fflush(stdout);
      }
      if (max_diff > 1e-5) {
        std::fprintf(stderr, "edge_bench: %s: cached and uncached waypoints differ by %g\n",
                     size.c_str(), max_diff);
        rc = 1;
      }
      out.push_back(row);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "edge_bench: %s\n", e.what());
    rc = 1;
  }
  std::error_code ec;
  fs::remove_all(dir, ec);
  if (json) std::cout << out.dump() << std::endl;
  return rc;
}
