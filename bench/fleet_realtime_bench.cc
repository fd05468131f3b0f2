// How many rovers erz-sim simulates in real time on this machine, with every rover's camera
// pulled at 3 Hz, as the edge agents do (plus /data and /control at 10 Hz each).
//
// For each fleet size N it starts the real build/bin/erz-sim, drives every rover from its own
// client thread for a fixed wall time, and reports: frames/s delivered per rover, /data latency
// p50/p99, and the simulator's clock lag (wall time elapsed minus simulated time elapsed, read
// from the simulator-only truth endpoint). A fleet size counts as "real time" when frames arrive
// at >= 2.85 Hz per rover, the clock lag stays under 0.5 s, and /data answers within 100 ms at
// the 99th percentile (slower telemetry would disturb a 10 Hz control loop).
//
// Usage: fleet_realtime_bench [--sim PATH] [--sizes 1,2,4,8] [--seconds 10] [--front-size WxH]
#include <fcntl.h>
#include <signal.h>
#include <unistd.h>
#include <spawn.h>
#include <sys/wait.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "common/http.h"

extern char** environ;

namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

struct RoverStats {
  int frames = 0;
  std::vector<double> data_latency_s;
  int errors = 0;
};

pid_t StartSim(const std::string& sim, int rovers, int port_base, const std::string& front_size) {
  std::vector<std::string> args = {sim,
                                   "--rovers", std::to_string(rovers),
                                   "--http-port-base", std::to_string(port_base),
                                   "--sim-port", std::to_string(port_base - 1),
                                   "--seed", "3",
                                   "--front-size", front_size,
                                   "--camera-fps", "3",
                                   "--log-level", "warn"};
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  // The simulator's "ready" lines would interleave with the table: send them to /dev/null.
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, "/dev/null", O_WRONLY, 0);
  pid_t pid = 0;
  const int rc = posix_spawn(&pid, sim.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) throw std::runtime_error("cannot start " + sim);
  return pid;
}

bool WaitReady(int port, double timeout_s) {
  const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
  while (Clock::now() < deadline) {
    try {
      erz::http::Client client("http://127.0.0.1:" + std::to_string(port));
      if (client.Get("/data").status == 200) return true;
    } catch (const std::exception&) {
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return false;
}

double SimTime(int sim_port) {
  erz::http::Client client("http://127.0.0.1:" + std::to_string(sim_port));
  return client.Get("/sim/truth?rover=0").JsonBody().at("t_s").get<double>();
}

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1))];
}

void DriveRover(int port, double seconds, RoverStats* stats) {
  erz::http::Client client("http://127.0.0.1:" + std::to_string(port));
  const auto start = Clock::now();
  auto next_tick = start;
  int tick = 0;
  std::mt19937 rng(static_cast<unsigned>(port));
  std::uniform_real_distribution<double> angular(-0.5, 0.5);
  while (Seconds(Clock::now() - start) < seconds) {
    try {
      erz::http::Json cmd = {{"command", {{"linear", 0.5}, {"angular", angular(rng)}, {"lamp", 0}}}};
      if (client.Post("/control", cmd).status != 200) ++stats->errors;
      const auto t0 = Clock::now();
      if (client.Get("/data").status != 200) ++stats->errors;
      stats->data_latency_s.push_back(Seconds(Clock::now() - t0));
      if (tick % 10 == 0 || tick % 10 == 3 || tick % 10 == 6) {  // 3 Hz
        auto r = client.Get("/v2/front");
        if (r.status == 200) ++stats->frames; else ++stats->errors;
      }
    } catch (const std::exception&) {
      ++stats->errors;
    }
    ++tick;
    next_tick += std::chrono::milliseconds(100);
    std::this_thread::sleep_until(next_tick);
  }
}

}  // namespace

int main(int argc, char** argv) {
  std::string sim = "build/bin/erz-sim";
  std::vector<int> sizes = {1, 2, 4, 8, 12};
  double seconds = 10;
  std::string front_size = "1024x576";
  for (int i = 1; i + 1 < argc; i += 2) {
    std::string flag = argv[i], value = argv[i + 1];
    if (flag == "--sim") sim = value;
    else if (flag == "--seconds") seconds = std::stod(value);
    else if (flag == "--front-size") front_size = value;
    else if (flag == "--sizes") {
      sizes.clear();
      std::stringstream ss(value);
      for (std::string s; std::getline(ss, s, ',');) sizes.push_back(std::stoi(s));
    } else {
      std::cerr << "unknown flag " << flag << "\n";
      return 2;
    }
  }
  std::printf("fleet_realtime_bench: front %s, camera pulled at 3 Hz, /data and /control at 10 Hz, %.0f s per size\n",
              front_size.c_str(), seconds);
  std::printf("%6s %12s %10s %10s %10s %8s %s\n", "rovers", "frames/s/rv", "data_p50", "data_p99",
              "clock_lag", "errors", "realtime");
  int best = 0;
  for (int n : sizes) {
    // A random port range can meet a port in use; try a few ranges.
    int port_base = 0;
    pid_t pid = -1;
    for (int attempt = 0; attempt < 3 && pid < 0; ++attempt) {
      port_base = 20000 + static_cast<int>(std::random_device{}() % 20000);
      pid = StartSim(sim, n, port_base, front_size);
      if (!WaitReady(port_base + n - 1, 20)) {
        kill(pid, SIGKILL);
        waitpid(pid, nullptr, 0);
        pid = -1;
      }
    }
    if (pid < 0) {
      std::printf("%6d simulator did not become ready\n", n);
      continue;
    }
    std::vector<RoverStats> stats(static_cast<std::size_t>(n));
    const double sim0 = SimTime(port_base - 1);
    const auto wall0 = Clock::now();
    std::vector<std::thread> threads;
    for (int i = 0; i < n; ++i) threads.emplace_back(DriveRover, port_base + i, seconds, &stats[static_cast<std::size_t>(i)]);
    for (auto& t : threads) t.join();
    const double lag_s = Seconds(Clock::now() - wall0) - (SimTime(port_base - 1) - sim0);
    kill(pid, SIGTERM);
    waitpid(pid, nullptr, 0);

    std::vector<double> latency;
    int frames = 0, errors = 0;
    for (auto& s : stats) {
      latency.insert(latency.end(), s.data_latency_s.begin(), s.data_latency_s.end());
      frames += s.frames;
      errors += s.errors;
    }
    const double fps = frames / seconds / n;
    const double p99_s = Percentile(latency, 0.99);
    const bool realtime = fps >= 2.85 && lag_s < 0.5 && p99_s < 0.1 && errors == 0;
    if (realtime) best = n;
    std::printf("%6d %12.2f %9.1fms %9.1fms %9.2fs %8d %s\n", n, fps, 1e3 * Percentile(latency, 0.5),
                1e3 * p99_s, lag_s, errors, realtime ? "yes" : "no");
    std::fflush(stdout);
  }
  std::printf("largest fleet simulated in real time with 3 Hz frames at %s: %d rovers\n", front_size.c_str(), best);
  return 0;
}
