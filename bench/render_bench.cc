// Camera rendering speed: frames per second at the ERZ's 1024x576, at 320x180 (the recording
// default) and at 160x120, with and without the depth image. One thread, a generated world.
#include <benchmark/benchmark.h>

#include "sim/camera.h"
#include "sim/world.h"

namespace {

const erz::sim::World& SharedWorld() {
  static const erz::sim::World world = erz::sim::World::Generate(7);
  return world;
}

void BM_RenderFront(benchmark::State& state) {
  erz::sim::CameraOptions options;
  options.width_px = static_cast<int>(state.range(0));
  options.height_px = static_cast<int>(state.range(1));
  const bool want_depth = state.range(2) != 0;
  const auto& world = SharedWorld();
  erz::sim::Camera camera(world, options);
  erz::Pose2 pose = world.StartPose(0);
  double t_s = 0;
  for (auto _ : state) {
    // Move a little each frame, as a driving rover does, so no work is cached across frames.
    pose = erz::IntegrateUnicycle(pose, 0.8, 0.2, 0.1);
    t_s += 0.1;
    auto frame = camera.Render(pose, t_s, want_depth);
    benchmark::DoNotOptimize(frame.bgr.data);
  }
  state.counters["frames_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}

}  // namespace

BENCHMARK(BM_RenderFront)
    ->ArgNames({"w", "h", "depth"})
    ->Args({1024, 576, 0})
    ->Args({1024, 576, 1})
    ->Args({320, 180, 0})
    ->Args({160, 120, 0})
    ->Unit(benchmark::kMillisecond)
    ->MinTime(2.0);

BENCHMARK_MAIN();
