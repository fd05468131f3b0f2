// Pipeline smoother speed: grid samples per second of SmoothSegment (forward EKF + RTS pass) and
// of ForwardFilter alone, on a synthetic 10-minute segment (6000 samples at 10 Hz, wheel speeds
// at every sample, GPS and compass at 1 Hz). One thread; scripts/bench pins it to one core. With
// $ERZ_BENCH_REPORT set, adds the best (fastest) repetition of each to the benchmark report
// (bench/report.h), with the issue 18 target as the anchor, and the counted flop per sample.
// --write_tracks=FILE writes the segment's smoothed and forward tracks (every state and covariance
// entry, exactly) to FILE and exits; --compare_tracks=FILE prints the largest differences of this
// build's tracks from FILE's and exits (to check that a change to smoother.cc keeps its results).
#include <benchmark/benchmark.h>
#include <sched.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <memory>
#include <numbers>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include "report.h"

#include "common/random.h"
#include "common/se2.h"
#include "pipeline/smoother.h"

namespace {

using erz::pipeline::FilteredSegment;

// A rover driven by smooth random commands (with a 0.6 s delay and a 0.9 gain the filter does
// not know), its wheel speeds, a biased noisy GPS and a biased noisy compass.
FilteredSegment MakeSegment(std::size_t samples, std::uint64_t seed) {
  using erz::rnd::Gauss;
  using erz::rnd::Uniform;
  constexpr double kDt = 0.1, kT0 = 1.7e9, kPi = std::numbers::pi;
  std::mt19937_64 rng(erz::rnd::MixSeed(seed, 0, 0));
  FilteredSegment s;
  erz::Pose2 pose{0, 0, Uniform(rng, -kPi, kPi)};
  double lin = 0, ang = 0, target_lin = 0, target_ang = 0, until = 0, v = 0, w = 0;
  const double compass_bias = 0.2, lag = 1 - std::exp(-kDt / 0.15);
  const std::size_t delay = 6;
  for (std::size_t k = 0; k < samples; ++k) {
    const double t = kDt * static_cast<double>(k);
    if (t >= until) {
      target_lin = Uniform(rng, 0.3, 1.0);
      target_ang = Uniform(rng, -0.7, 0.7);
      until = t + Uniform(rng, 2, 6);
    }
    lin += std::clamp(target_lin - lin, -0.06, 0.06);
    ang += std::clamp(target_ang - ang, -0.1, 0.1);
    s.t_unix_s.push_back(kT0 + t);
    s.linear.push_back(lin);
    s.angular.push_back(ang);
    s.wheel_v_mps.push_back(v + Gauss(rng, 0.01));
    s.wheel_w_rps.push_back(w * 1.2 + Gauss(rng, 0.02));  // slip: wheels over-report turning
    if (k % 10 == 0) {
      s.gps.push_back(
          {kT0 + t + 0.03, pose.x_m + 2 + Gauss(rng, 1.2), pose.y_m - 1 + Gauss(rng, 1.2)});
    }
    if (k % 10 == 4) {
      s.heading.push_back(
          {kT0 + t, erz::WrapAngle(pose.theta_rad + compass_bias + Gauss(rng, 0.05))});
    }
    const std::size_t j = k >= delay ? k - delay : 0;
    const double cmd_lin = k >= delay ? s.linear[j] : 0.0,
                 cmd_ang = k >= delay ? s.angular[j] : 0.0;
    v += lag * (0.9 * 0.9 * cmd_lin - v);
    w += lag * (0.9 * 1.6 * cmd_ang - w);
    pose = erz::IntegrateUnicycle(pose, v, w, kDt);
  }
  return s;
}

const FilteredSegment& TenMinuteSegment() {
  static const FilteredSegment segment = MakeSegment(6000, 1);
  return segment;
}

void BM_SmoothSegment(benchmark::State& state) {
  const FilteredSegment& segment = TenMinuteSegment();
  for (auto _ : state) {
    erz::pipeline::Track track = erz::pipeline::SmoothSegment(segment);
    benchmark::DoNotOptimize(track.samples.data());
  }
  state.counters["samples_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations() * segment.t_unix_s.size()),
                         benchmark::Counter::kIsRate);
}

void BM_ForwardFilter(benchmark::State& state) {
  const FilteredSegment& segment = TenMinuteSegment();
  for (auto _ : state) {
    erz::pipeline::Track track = erz::pipeline::ForwardFilter(segment);
    benchmark::DoNotOptimize(track.samples.data());
  }
  state.counters["samples_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations() * segment.t_unix_s.size()),
                         benchmark::Counter::kIsRate);
}

// Floating-point operations per smoothed sample of this segment, counted from smoother.cc: the
// forward pass about 630 (2.3 scalar updates, P - g g', of about 155 each: 2 wheel speeds a
// sample, a GPS fix (2, and its gate) and a compass reading every 10; the prediction, P F' and
// one triangle of F (P F') + Q, 200; the process step, 70 and a sin and cos), the RTS pass about
// 3200 (the prediction again, 200; the L D L' factors of the gain, 230, and its two substitution
// sweeps, 960; C (P_k+1|N - P_k+1|k) C' with one triangle of the outer product, 1600; the mean,
// 140; the difference, 64). Issue 18 estimated about 500; the RTS's 8x8 products alone (the
// gain's sweeps and C D C') take about 2600.
constexpr double kFlopPerSmoothedSample = 3800;

// Keeps the fastest rate of each benchmark over its repetitions, and hands every report on to the
// display reporter that --benchmark_format chose.
class BestRateReporter : public benchmark::BenchmarkReporter {
 public:
  explicit BestRateReporter(benchmark::BenchmarkReporter* display) : display_(display) {}
  bool ReportContext(const Context& context) override {
    display_->SetOutputStream(&GetOutputStream());
    display_->SetErrorStream(&GetErrorStream());
    return display_->ReportContext(context);
  }
  void ReportRuns(const std::vector<Run>& runs) override {
    for (const Run& run : runs) {
      if (run.run_type != Run::RT_Iteration) continue;
      const auto it = run.counters.find("samples_per_s");
      if (it == run.counters.end()) continue;
      double& best = best_[run.run_name.function_name];
      best = std::max(best, it->second.value);
    }
    display_->ReportRuns(runs);
  }
  void Finalize() override { display_->Finalize(); }
  double Best(const std::string& name) const {
    const auto it = best_.find(name);
    return it == best_.end() ? 0.0 : it->second;
  }

 private:
  std::unique_ptr<benchmark::BenchmarkReporter> display_;
  std::map<std::string, double> best_;
};

// The smoothed then the forward track of the bench segment, sample by sample: t, x, P.
std::vector<double> TrackValues() {
  std::vector<double> out;
  for (const erz::pipeline::Track& track : {erz::pipeline::SmoothSegment(TenMinuteSegment()),
                                            erz::pipeline::ForwardFilter(TenMinuteSegment())}) {
    for (const erz::pipeline::TrackSample& s : track.samples) {
      out.push_back(s.t_unix_s);
      out.insert(out.end(), s.x.data(), s.x.data() + s.x.size());
      out.insert(out.end(), s.P.data(), s.P.data() + s.P.size());
    }
  }
  return out;
}

int WriteTracks(const std::string& path) {
  const std::vector<double> values = TrackValues();
  std::ofstream out(path, std::ios::binary);
  out.write(reinterpret_cast<const char*>(values.data()),
            static_cast<std::streamsize>(values.size() * sizeof(double)));
  if (!out.flush()) {
    std::cerr << "pipeline_bench: cannot write " << path << "\n";
    return 1;
  }
  std::cout << "wrote " << values.size() << " values to " << path << "\n";
  return 0;
}

// Largest absolute difference of a state entry (the heading's wrapped) and of a covariance entry
// relative to the largest entry of that covariance, over both tracks.
int CompareTracks(const std::string& path) {
  const std::vector<double> mine = TrackValues();
  std::vector<double> theirs(mine.size());
  std::ifstream in(path, std::ios::binary);
  in.read(reinterpret_cast<char*>(theirs.data()),
          static_cast<std::streamsize>(theirs.size() * sizeof(double)));
  if (!in || in.peek() != std::ifstream::traits_type::eof()) {
    std::cerr << "pipeline_bench: " << path << " does not hold " << mine.size() << " values\n";
    return 1;
  }
  constexpr std::size_t kN = erz::pipeline::kStateDim, kRecord = 1 + kN + kN * kN;
  double dt = 0, dx = 0, dP = 0;
  for (std::size_t r = 0; r < mine.size(); r += kRecord) {
    dt = std::max(dt, std::abs(mine[r] - theirs[r]));
    for (std::size_t i = 0; i < kN; ++i) {
      double e = mine[r + 1 + i] - theirs[r + 1 + i];
      if (i == erz::pipeline::kTheta) e = erz::WrapAngle(e);
      dx = std::max(dx, std::abs(e));
    }
    double scale = 0, diff = 0;
    for (std::size_t i = r + 1 + kN; i < r + kRecord; ++i) {
      scale = std::max(scale, std::abs(theirs[i]));
      diff = std::max(diff, std::abs(mine[i] - theirs[i]));
    }
    dP = std::max(dP, scale > 0 ? diff / scale : diff);
  }
  std::printf(
      "against %s: %zu samples, max time difference %g s, max state difference %g, "
      "max relative covariance difference %g\n",
      path.c_str(), mine.size() / kRecord, dt, dx, dP);
  return 0;
}

}  // namespace

BENCHMARK(BM_SmoothSegment)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ForwardFilter)->Unit(benchmark::kMillisecond);

int main(int argc, char** argv) {
  // The command as run, with the core it was pinned to (scripts/bench: taskset -c 0).
  std::string command = "pipeline_bench";
  for (int i = 1; i < argc; ++i) command += std::string(" ") + argv[i];
  cpu_set_t cpus;
  if (sched_getaffinity(0, sizeof cpus, &cpus) == 0 && CPU_COUNT(&cpus) == 1) {
    for (int c = 0; c < CPU_SETSIZE; ++c) {
      if (CPU_ISSET(c, &cpus)) command = "taskset -c " + std::to_string(c) + " " + command;
    }
  }
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    if (arg.starts_with("--write_tracks=")) return WriteTracks(std::string(arg.substr(15)));
    if (arg.starts_with("--compare_tracks=")) return CompareTracks(std::string(arg.substr(17)));
  }
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  BestRateReporter reporter(benchmark::CreateDefaultDisplayReporter());
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();

  const std::string target = ">= 2M samples/s/core, smoothed";
  const double smoothed = reporter.Best("BM_SmoothSegment");
  const double forward = reporter.Best("BM_ForwardFilter");
  if (smoothed > 0) {
    erz::bench::AddReportRow({"EKF + RTS smoother: smoothed samples/s/core", smoothed, "samples/s",
                              "issue 18 target", 2e6, target, command});
    erz::bench::AddReportRow({"EKF + RTS smoother: flop per sample (counted)",
                              kFlopPerSmoothedSample, "flop", "issue 18 estimate", 500.0, "-",
                              "pipeline_bench (count in bench/pipeline_bench.cc)"});
    erz::bench::AddReportRow({"EKF + RTS smoother: GFLOP/s at that rate",
                              smoothed * kFlopPerSmoothedSample / 1e9, "GFLOP/s", "", std::nullopt,
                              "-", command});
  }
  if (forward > 0) {
    erz::bench::AddReportRow({"EKF forward filter alone: samples/s/core", forward, "samples/s",
                              "issue 18 target (smoothed)", 2e6, "- (1.80M before issue 18)",
                              command});
  }
  return 0;
}
