// The fleet engine: steps every rover on one simulated clock (batch or realtime), renders and
// caches camera frames, and writes the simulator-only truth log.
#include "sim/fleet.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <numbers>
#include <opencv2/imgcodecs.hpp>
#include <stdexcept>

namespace erz::sim {

namespace {

double WallUnixNow() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// Key of the square cell (cx, cy) of the rovers' neighbour grid.
uint64_t CellKey(int64_t cx, int64_t cy) {
  return (static_cast<uint64_t>(cx) << 32) | static_cast<uint32_t>(cy);
}

CameraOptions RearDefaults(CameraOptions o) {
  // A rear camera looking forward would duplicate the front one; nobody means that.
  if (o.yaw_offset_rad == 0.0) o.yaw_offset_rad = std::numbers::pi;
  return o;
}

}  // namespace

struct Fleet::TruthLog {
  std::vector<std::ofstream> files;
  // Flushed about once a simulated second, so that a crashed or killed run keeps its log and a
  // live reader sees it grow; per-row flushing would cost a syscall per row.
  double next_flush_s = 0;
};

Fleet::Fleet(const World& world, FleetOptions options)
    : world_(world),
      options_(std::move(options)),
      front_camera_(world, options_.front),
      rear_camera_(world, RearDefaults(options_.rear)) {
  if (options_.rovers < 1) {
    throw std::invalid_argument("Fleet needs at least one rover, got " +
                                std::to_string(options_.rovers));
  }
  if (!(options_.physics_dt_s > 0) || options_.physics_dt_s > 0.1) {
    throw std::invalid_argument("FleetOptions::physics_dt_s must be in (0, 0.1], got " +
                                std::to_string(options_.physics_dt_s));
  }
  if (!(options_.realtime_factor > 0)) {
    throw std::invalid_argument("FleetOptions::realtime_factor must be > 0, got " +
                                std::to_string(options_.realtime_factor));
  }
  if (!(options_.camera_fps > 0)) {
    throw std::invalid_argument("FleetOptions::camera_fps must be > 0, got " +
                                std::to_string(options_.camera_fps));
  }
  options_.rear = rear_camera_.options();
  epoch_unix_s_ = options_.epoch_unix_s > 0 ? options_.epoch_unix_s : WallUnixNow();
  rovers_.reserve(static_cast<std::size_t>(options_.rovers));
  for (int i = 0; i < options_.rovers; ++i) {
    rovers_.push_back(std::make_unique<Slot>(
        Rover(world_, i, options_.seed, world_.StartPose(i), epoch_unix_s_, options_.noise)));
  }
  // Two rovers farther apart than this cannot touch within one physics step: two bodies, the
  // contact margin (5 cm), both rovers' travel in a step, and slack.
  double radius_m = 0, speed_mps = 0;
  for (const auto& slot : rovers_) {
    radius_m = std::max(radius_m, slot->rover.params().radius_m);
    speed_mps = std::max(speed_mps, slot->rover.params().max_linear_mps);
  }
  neighbour_reach_m_ = 2 * radius_m + 0.05 + 2 * speed_mps * options_.physics_dt_s + 0.1;
  if (!options_.truth_dir.empty()) {
    std::filesystem::create_directories(options_.truth_dir);
    truth_log_ = std::make_unique<TruthLog>();
    for (int i = 0; i < options_.rovers; ++i) {
      const auto file = options_.truth_dir / ("truth_rover-" + std::to_string(i) + ".csv");
      std::ofstream out(file);
      if (!out) throw std::runtime_error("cannot write truth log " + file.string());
      out << "t_s,unix_s,x_m,y_m,theta_rad,lat,lon,v_mps,w_rps,in_collision,collisions\n";
      out.precision(15);
      truth_log_->files.push_back(std::move(out));
    }
    LogTruth();
  }
}

Fleet::~Fleet() {
  StopRealtime();
  if (truth_log_) {
    for (auto& f : truth_log_->files) f.flush();
  }
}

double Fleet::now_s() const {
  std::lock_guard lock(clock_mutex_);
  return now_s_;
}

void Fleet::Step(double dt_s) {
  std::lock_guard lock(step_mutex_);
  while (dt_s > 1e-12) {
    const double h = std::min(options_.physics_dt_s, dt_s);
    StepOnce(h);
    dt_s -= h;
  }
}

std::vector<Pose2> Fleet::Poses() {
  std::vector<Pose2> poses;
  poses.reserve(rovers_.size());
  for (auto& slot : rovers_) {
    std::lock_guard lock(slot->mutex);
    poses.push_back(slot->rover.truth().pose);
  }
  return poses;
}

void Fleet::StepOnce(double dt_s) {
  // Rovers are locked one at a time, so each steps against a snapshot of the others. A rover's
  // entry is updated as soon as it has moved: of two rovers driving at each other, the second
  // sees where the first went and neither ends the step overlapping.
  std::vector<Pose2> poses = Poses();
  // A sorted grid of the snapshot with cells of neighbour_reach_m_, so that each rover is given
  // only the rovers in its own and the 8 surrounding cells: the step stays O(N log N) in fleet
  // size. Rovers move far less than a cell in a step, so the snapshot's cells stay good.
  const double cell_m = neighbour_reach_m_;
  auto cell_of = [cell_m](double v_m) { return static_cast<int64_t>(std::floor(v_m / cell_m)); };
  std::vector<std::pair<uint64_t, int>> grid;
  if (poses.size() > 1) {
    grid.reserve(poses.size());
    for (std::size_t k = 0; k < poses.size(); ++k) {
      grid.push_back({CellKey(cell_of(poses[k].x_m), cell_of(poses[k].y_m)), static_cast<int>(k)});
    }
    std::sort(grid.begin(), grid.end());
  }
  std::vector<OtherRover> near;
  for (std::size_t k = 0; k < rovers_.size(); ++k) {
    near.clear();
    if (!grid.empty()) {
      const int64_t cx = cell_of(poses[k].x_m), cy = cell_of(poses[k].y_m);
      for (int64_t gy = cy - 1; gy <= cy + 1; ++gy) {
        for (int64_t gx = cx - 1; gx <= cx + 1; ++gx) {
          const uint64_t key = CellKey(gx, gy);
          auto it = std::lower_bound(grid.begin(), grid.end(), std::pair{key, -1});
          for (; it != grid.end() && it->first == key; ++it) {
            const auto j = static_cast<std::size_t>(it->second);
            if (j != k) near.push_back({it->second, poses[j].translation()});
          }
        }
      }
    }
    auto& slot = *rovers_[k];
    std::lock_guard lock(slot.mutex);
    slot.rover.Step(dt_s, near.empty() ? nullptr : &near);
    poses[k] = slot.rover.truth().pose;
  }
  double now = 0;
  {
    std::lock_guard lock(clock_mutex_);
    now_s_ += dt_s;
    now = now_s_;
  }
  {
    std::lock_guard lock(hooks_mutex_);
    for (auto& hook : hooks_) hook(now);
  }
  if (truth_log_ && now >= next_truth_s_ - 1e-9) LogTruth();
}

void Fleet::LogTruth() {
  double now = 0;
  for (std::size_t i = 0; i < rovers_.size(); ++i) {
    TruthSample t;
    {
      std::lock_guard lock(rovers_[i]->mutex);
      t = rovers_[i]->rover.truth();
    }
    now = t.t_s;
    const geo::LatLon ll = world_.frame().ToLatLon({t.pose.x_m, t.pose.y_m, 0.0});
    auto& out = truth_log_->files[i];
    out << t.t_s << ',' << epoch_unix_s_ + t.t_s << ',' << t.pose.x_m << ',' << t.pose.y_m << ','
        << t.pose.theta_rad << ',' << ll.lat_deg << ',' << ll.lon_deg << ',' << t.v_mps << ','
        << t.w_rps << ',' << (t.in_collision ? 1 : 0) << ',' << t.collisions << '\n';
  }
  // Keep a fixed 10 Hz grid even if a step straddles it.
  next_truth_s_ = std::floor(now * 10.0 + 1e-6) / 10.0 + 0.1;
  if (now >= truth_log_->next_flush_s - 1e-9) {
    for (auto& f : truth_log_->files) f.flush();
    truth_log_->next_flush_s = now + 1.0;
  }
}

void Fleet::StartRealtime() {
  if (running_.exchange(true)) return;
  clock_thread_ = std::thread([this] { ClockLoop(); });
}

void Fleet::StopRealtime() {
  running_ = false;
  if (clock_thread_.joinable()) clock_thread_.join();
}

void Fleet::ClockLoop() {
  using Clock = std::chrono::steady_clock;
  const double factor = options_.realtime_factor;
  const double h = options_.physics_dt_s;
  auto wall0 = Clock::now();
  double sim0 = now_s();
  while (running_) {
    const auto wake = Clock::now();
    const double target = sim0 + factor * std::chrono::duration<double>(wake - wall0).count();
    double now = now_s();
    {
      std::lock_guard lock(step_mutex_);
      // Catch up to the target, but never work longer than the backlog allowance in one go:
      // at a factor the CPU cannot sustain, chasing the target would stall the loop.
      const auto budget = std::chrono::duration<double>(options_.max_backlog_s);
      int steps = 0;
      while (now + 0.5 * h < target && running_) {
        StepOnce(h);
        now += h;
        if (++steps % 16 == 0 && Clock::now() - wake > budget) break;
      }
    }
    const auto after = Clock::now();
    const double target_after =
        sim0 + factor * std::chrono::duration<double>(after - wall0).count();
    const double behind_wall_s = std::max(0.0, (target_after - now) / factor);
    lag_s_ = behind_wall_s;
    if (behind_wall_s > max_lag_s_) max_lag_s_ = behind_wall_s;
    if (behind_wall_s > options_.max_backlog_s) {
      // Too slow for this factor: give up the backlog instead of chasing it (which would make
      // every later step later still). The skipped simulated time is recorded.
      dropped_s_ = dropped_s_ + (target_after - now);
      sim0 = now;
      wall0 = after;
    }
    const auto next_wall = wall0 + std::chrono::duration_cast<Clock::duration>(
                                       std::chrono::duration<double>((now + h - sim0) / factor));
    std::this_thread::sleep_until(next_wall);
  }
}

void Fleet::AddTickHook(std::function<void(double now_s)> hook) {
  std::lock_guard lock(hooks_mutex_);
  hooks_.push_back(std::move(hook));
}

JpegFrame Fleet::Front(int i) { return CachedFrame(i, false); }
JpegFrame Fleet::Rear(int i) { return CachedFrame(i, true); }

JpegFrame Fleet::CachedFrame(int i, bool rear) {
  auto& slot = *rovers_.at(static_cast<std::size_t>(i));
  std::lock_guard camera_lock(slot.camera_mutex);
  const double now = now_s();
  std::atomic<double>& cached_t = rear ? slot.rear_t_s : slot.front_t_s;
  JpegFrame& cached = rear ? slot.rear : slot.front;
  if (now - cached_t.load() < 1.0 / options_.camera_fps && !cached.jpeg.empty()) return cached;
  std::vector<Pose2> others = Poses();
  others.erase(others.begin() + i);
  Pose2 pose;
  double t_s = 0;
  {
    std::lock_guard lock(slot.mutex);
    pose = slot.rover.truth().pose;
    t_s = slot.rover.now_s();
  }
  const Camera& camera = rear ? rear_camera_ : front_camera_;
  const CameraFrame frame = camera.Render(pose, t_s, /*want_depth=*/false, &others);
  std::vector<uchar> buf;
  if (!cv::imencode(".jpg", frame.bgr, buf, {cv::IMWRITE_JPEG_QUALITY, options_.jpeg_quality})) {
    throw std::runtime_error("JPEG encoding of rover " + std::to_string(i) + " " +
                             (rear ? "rear" : "front") + " frame failed");
  }
  cached.jpeg.assign(buf.begin(), buf.end());
  cached.timestamp_unix_s = epoch_unix_s_ + t_s;
  cached_t = t_s;
  return cached;
}

double Fleet::FrameAge_s(int i, bool rear) {
  // Lock-free on purpose: /status must not wait behind a render holding the camera mutex.
  const auto& slot = *rovers_.at(static_cast<std::size_t>(i));
  const double period_s = 1.0 / options_.camera_fps;
  const double now = now_s();
  const double latest_age_s = now - (rear ? slot.rear_t_s : slot.front_t_s).load();
  // The rover's clock may run a rounding error ahead of the fleet's: that frame is just new.
  if (latest_age_s < period_s) return std::max(0.0, latest_age_s);
  const double since_tick_s = now - period_s * std::floor(now / period_s);
  return since_tick_s >= 0 && since_tick_s < period_s ? since_tick_s : 0.0;
}

CameraFrame Fleet::RenderFront(int i, const CameraOptions& options) {
  std::vector<Pose2> others = Poses();
  others.erase(others.begin() + i);
  Pose2 pose;
  double t_s = 0;
  WithRover(i, [&](Rover& r) {
    pose = r.truth().pose;
    t_s = r.now_s();
  });
  return Camera(world_, options).Render(pose, t_s, /*want_depth=*/true, &others);
}

TruthSample Fleet::Truth(int i) {
  return WithRover(i, [](Rover& r) { return r.truth(); });
}

std::vector<CollisionEvent> Fleet::Collisions(int i) {
  return WithRover(i, [](Rover& r) { return r.collisions(); });
}

}  // namespace erz::sim
