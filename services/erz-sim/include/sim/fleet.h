// The fleet engine: N rovers in one world on one simulated clock, their cameras, and the
// simulator-only ground-truth log. Two ways to run it: Step() for batch generation (as fast as
// the CPU goes), or StartRealtime() for serving, where a thread advances the clock at
// realtime_factor x wall time. All public methods are thread-safe.
#pragma once

#include <atomic>
#include <filesystem>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "sim/camera.h"
#include "sim/rover.h"
#include "sim/world.h"

namespace erz::sim {

struct FleetOptions {
  int rovers = 1;
  uint64_t seed = 1;
  double realtime_factor = 1.0;
  double physics_dt_s = 0.02;
  CameraOptions front{};               // defaults to 1024x576 in erz-sim serve
  CameraOptions rear{};                // yaw_offset_rad = pi
  double camera_fps = 10.0;            // a frame older than 1/fps is re-rendered on request
  int jpeg_quality = 80;
  std::filesystem::path truth_dir;     // when set, truth_rover-<i>.csv at 10 Hz (sim-only),
                                       // flushed about once a simulated second
  double epoch_unix_s = 0;             // unix time of t = 0; 0 means "now"
  double max_backlog_s = 0.5;          // realtime: wall-time backlog dropped instead of chased
  NoiseProfile noise = NoiseProfile::kErz;  // every rover's slip and sensor model (rover.h)
};

struct JpegFrame {
  std::string jpeg;            // encoded bytes
  double timestamp_unix_s = 0; // capture time
};

class Fleet {
 public:
  Fleet(const World& world, FleetOptions options);
  ~Fleet();  // stops the realtime thread and flushes the truth log

  const World& world() const { return world_; }
  const FleetOptions& options() const { return options_; }
  int size() const { return static_cast<int>(rovers_.size()); }
  double now_s() const;
  double epoch_unix_s() const { return epoch_unix_s_; }
  double UnixTime() const { return epoch_unix_s_ + now_s(); }

  // Runs f(rover) under that rover's lock. Throws std::out_of_range for a bad index.
  template <class F>
  auto WithRover(int i, F&& f) {
    auto& slot = *rovers_.at(static_cast<std::size_t>(i));
    std::lock_guard lock(slot.mutex);
    return f(slot.rover);
  }

  // Batch mode: advances every rover by dt_s (in physics_dt_s steps) and logs truth. Rovers
  // collide with each other (see Rover::Step).
  void Step(double dt_s);
  // Serving mode: starts/stops the clock thread. Hooks run after each physics step with the
  // current simulated time (the scripted gamers use one).
  void StartRealtime();
  void StopRealtime();
  void AddTickHook(std::function<void(double now_s)> hook);

  // Camera frames of rover i, rendered on demand and cached for 1/camera_fps simulated seconds;
  // the fleet's other rovers are in the picture. Throw (std::runtime_error or cv::Exception)
  // when rendering or JPEG encoding fails.
  JpegFrame Front(int i);
  JpegFrame Rear(int i);
  // Raw render of rover i's view with `options` and depth (simulator-only truth), not cached;
  // the other rovers are in it.
  CameraFrame RenderFront(int i, const CameraOptions& options);

  TruthSample Truth(int i);
  // Collision events of rover i so far (a copy).
  std::vector<CollisionEvent> Collisions(int i);
  // Age in simulated seconds of the front/rear frame a request for rover i would get now, in
  // [0, 1/camera_fps), for GET /status. Frames are rendered lazily, but the capture loop they
  // stand for is continuous: a request always gets a frame at most 1/camera_fps old. So this
  // is the age of the latest rendered frame when that is younger than 1/camera_fps, and
  // otherwise the time since the last tick of the capture loop's 1/camera_fps grid (which is
  // what the next request would see). Never blocks on a render in progress.
  double FrameAge_s(int i, bool rear);

  // Realtime clock health, for benchmarks and /sim/rovers. lag_s: how far (wall seconds) the
  // simulated clock was behind its wall-clock target after the last catch-up; dropped_s:
  // simulated time skipped because the engine fell too far behind (it never spirals: a backlog
  // beyond FleetOptions::max_backlog_s of wall time is dropped rather than chased).
  double lag_s() const { return lag_s_.load(); }
  double max_lag_s() const { return max_lag_s_.load(); }
  double dropped_s() const { return dropped_s_.load(); }
  bool realtime_running() const { return running_.load(); }

 private:
  struct Slot {
    explicit Slot(Rover r) : rover(std::move(r)) {}
    std::mutex mutex;
    Rover rover;
    std::mutex camera_mutex;
    JpegFrame front, rear;  // guarded by camera_mutex
    // Simulated capture times of front and rear; written under camera_mutex, read without it.
    std::atomic<double> front_t_s{-1e9}, rear_t_s{-1e9};
  };
  JpegFrame CachedFrame(int i, bool rear);
  // Every rover's pose, indexed by rover; locks the rovers one at a time.
  std::vector<Pose2> Poses();
  void StepOnce(double dt_s);  // one physics step; caller holds step_mutex_
  void LogTruth();
  void ClockLoop();

  const World& world_;
  FleetOptions options_;
  double epoch_unix_s_ = 0;
  std::vector<std::unique_ptr<Slot>> rovers_;
  double neighbour_reach_m_ = 1.0;  // rovers farther apart cannot touch within a step
  Camera front_camera_, rear_camera_;
  mutable std::mutex clock_mutex_;
  double now_s_ = 0;
  double next_truth_s_ = 0;
  std::mutex step_mutex_;   // serializes Step() and the clock thread
  std::mutex hooks_mutex_;
  std::vector<std::function<void(double)>> hooks_;
  std::atomic<double> lag_s_{0}, max_lag_s_{0}, dropped_s_{0};
  std::atomic<bool> running_{false};
  std::thread clock_thread_;
  struct TruthLog;
  std::unique_ptr<TruthLog> truth_log_;
};

}  // namespace erz::sim
