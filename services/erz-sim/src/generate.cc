// Batch ride generation (see sim/generate.h): world, one-rover fleet, a scripted gamer on a
// direct SDK link, 10 Hz simulated steps with no sleeping, and the ride written in the
// FrodoBots-2K layout with its known faults plus simulator-only ground truth.
//
// Injected faults (GenerateOptions::faults), at rates chosen to be rare but present in every
// ride of a few minutes:
//   control rows: duplicate timestamps (0.3 %), backward steps of 0.05-0.5 s (0.2 %), NaN rows
//     (0.1 %), and logging jitter of a few ms;
//   GPS rows: NaN rows (0.4 %); no-fix 1000/1000 rows come from the rover's own dropouts;
//   cameras: the front stream starts 0.2-2 s late, its clock is off by up to 0.15 s, frames are
//     dropped now and then (so frame index and control row never line up); the rear stream
//     starts 1-4 s late at a variable rate around rear_fps;
//   video: with probability 0.3 per stream the recording loses its last 5-60 frames while the
//     timestamp file keeps them.
// With faults off, both cameras start at t = 0 on an exact clock and nothing is dropped.
#include "sim/generate.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <ctime>
#include <deque>
#include <fstream>
#include <functional>
#include <future>
#include <iostream>
#include <memory>
#include <numbers>
#include <numeric>
#include <optional>
#include <random>
#include <stdexcept>
#include <thread>

#include "common/files.h"
#include "common/geodesy.h"
#include "common/random.h"
#include "frodobots/ride_csv.h"
#include "hls_writer.h"
#include "sim/camera.h"
#include "sim/fleet.h"
#include "sim/gamer.h"
#include "sim/sdk.h"
#include "sim/world.h"

namespace erz::sim {
namespace {

namespace fs = std::filesystem;
using frodobots::LineFile;
using frodobots::RideCsvs;
using internal::HlsWriter;

constexpr double kTickS = 0.1;                    // gamer and SDK logging rate: 10 Hz
constexpr double kBaseEpochUnixS = 1709280000.0;  // 2024-03-01 08:00:00 UTC
constexpr int kStartRovers = 8;                   // start poses cycled through within one world
constexpr int kRecordFormat = 1;                  // version of DIR/generate.json

// Ride ids (see RideName in sim/generate.h): block(seed) * kRidesPerSeed + i.
constexpr int64_t kRidesPerSeed = 1'000'000;
constexpr uint64_t kSeedBlocks = 900'000'000;     // blocks 100'000'000 .. 999'999'999
constexpr uint64_t kBlockScramble = 123'456'791;  // multiplier of a bijection mod kSeedBlocks
static_assert(std::gcd(kBlockScramble, kSeedBlocks) == 1);

using rnd::Chance;
using rnd::Gauss;
using rnd::Uniform;

struct RidePlan {
  int index = 0;
  int64_t id = 0;
  std::string name;
  uint64_t world_seed = 0;
  int rover = 0;
  uint64_t seed = 0;  // the ride's own randomness (rover noise, gamer, faults)
  double epoch_unix_s = 0;
};

// The 9-digit id block of a seed. Below kSeedBlocks the map is one-to-one (multiplication by a
// number coprime with the modulus), so distinct seeds never share ids; a larger seed is hashed
// into that range first (it shares a block with another seed with probability ~1e-9).
uint64_t SeedBlock(uint64_t seed) {
  const uint64_t s = seed < kSeedBlocks ? seed : rnd::MixSeed(seed, 0x1D5EEDull) % kSeedBlocks;
  return 100'000'000 + (s * kBlockScramble) % kSeedBlocks;  // s * k < 2^57: no overflow
}

// Consecutive rides share a world (one world in memory at a time): ride i of `rides` runs in
// world seed + WorldIndex(i, worlds, rides).
int64_t WorldIndex(int i, int worlds, int rides) {
  return static_cast<int64_t>(i) * worlds / std::max(1, rides);
}

RidePlan PlanRide(const GenerateOptions& o, int i) {
  RidePlan p;
  p.index = i;
  p.id = static_cast<int64_t>(SeedBlock(o.seed)) * kRidesPerSeed + i;
  p.world_seed = o.seed + static_cast<uint64_t>(WorldIndex(i, o.worlds, o.rides));
  p.rover = i % kStartRovers;
  p.seed = rnd::MixSeed(o.seed, static_cast<uint64_t>(i));
  p.epoch_unix_s = kBaseEpochUnixS + static_cast<double>(o.seed % 365) * 86400.0 +
                   i * (std::ceil(o.seconds) + 300.0);
  const std::time_t t = static_cast<std::time_t>(p.epoch_unix_s);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char stamp[32];
  std::strftime(stamp, sizeof stamp, "%Y%m%d%H%M%S", &tm);
  p.name = "ride_" + std::to_string(p.id) + "_" + stamp;
  return p;
}

void Validate(const GenerateOptions& o) {
  auto fail = [](const std::string& m) { throw std::invalid_argument("generate: " + m); };
  if (o.rides < 1 || o.rides > kRidesPerSeed) {
    fail("rides must be in [1, " + std::to_string(kRidesPerSeed) + "], got " +
         std::to_string(o.rides));
  }
  if (!(o.seconds > 0)) fail("seconds must be > 0");
  if (o.worlds < 1) fail("worlds must be >= 1");
  if (o.out_dir.empty()) fail("out dir must be given");
  for (auto [w, h, what] : {std::tuple{o.front_width_px, o.front_height_px, "front size"},
                            std::tuple{o.rear_width_px, o.rear_height_px, "rear size"}}) {
    if (w <= 0 || h <= 0 || w % 2 || h % 2) {
      fail(std::string(what) + " must be positive and even (H.264), got " + std::to_string(w) +
           "x" + std::to_string(h));
    }
  }
  if (!(o.front_fps > 0) || !(o.rear_fps > 0)) fail("fps must be > 0");
}

// The options that decide what a ride holds, as recorded in DIR/generate.json.
nlohmann::json RecordOf(const GenerateOptions& o) {
  return {
      {"format", kRecordFormat},
      {"seed", o.seed},
      {"worlds", o.worlds},
      {"seconds", o.seconds},
      {"rides", o.rides},
      {"front",
       {{"width_px", o.front_width_px}, {"height_px", o.front_height_px}, {"fps", o.front_fps}}},
      {"rear",
       {{"width_px", o.rear_width_px}, {"height_px", o.rear_height_px}, {"fps", o.rear_fps}}},
      {"faults", o.faults},
      {"video", o.video},
      {"noise", NoiseProfileName(o.noise)}};
}

void WriteText(const fs::path& file, const std::string& text) {
  std::FILE* f = std::fopen(file.c_str(), "w");
  if (!f) throw std::runtime_error("cannot create " + file.string());
  const bool ok = std::fwrite(text.data(), 1, text.size(), f) == text.size();
  if (std::fclose(f) != 0 || !ok) throw std::runtime_error("cannot write " + file.string());
}

// Records the options in DIR/generate.json on the first run, and on a rerun checks that they
// match the recorded ones, so that a ride found finished is the ride these options would make.
// Only the ride count may change, and only while every recorded ride keeps its world (always
// with one world; with more, the blocks move with the count). Throws std::invalid_argument
// naming what differs.
void CheckOrRecordOptions(const GenerateOptions& o) {
  const fs::path file = o.out_dir / "generate.json";
  const nlohmann::json now = RecordOf(o);
  const std::string dir = o.out_dir.string();
  int was_rides = 0;
  if (fs::exists(file)) {
    nlohmann::json recorded;
    std::ifstream in(file);
    try {
      recorded = nlohmann::json::parse(in);
      if (!recorded.is_object()) throw std::runtime_error("not a JSON object");
    } catch (const std::exception& e) {
      throw std::runtime_error("cannot read " + file.string() + ": " + e.what());
    }
    std::string differences;
    // A record from before the noise profiles made its rides with what is now "clean".
    if (!recorded.contains("noise")) recorded["noise"] = NoiseProfileName(NoiseProfile::kClean);
    for (const char* key :
         {"format", "seed", "worlds", "seconds", "front", "rear", "faults", "video", "noise"}) {
      const nlohmann::json was = recorded.value(key, nlohmann::json());
      if (was != now[key]) {
        differences += std::string(differences.empty() ? "" : ", ") + key + " " + was.dump() +
                       " (now " + now[key].dump() + ")";
      }
    }
    if (!differences.empty()) {
      throw std::invalid_argument("generate: " + dir + " holds rides made with other options: " +
                                  differences + "; rerun with those options or use another --out");
    }
    was_rides = recorded.value("rides", 0);
    for (int i = 0; i < std::min(was_rides, o.rides); ++i) {
      if (WorldIndex(i, o.worlds, was_rides) != WorldIndex(i, o.worlds, o.rides)) {
        throw std::invalid_argument(
            "generate: " + dir + " holds " + std::to_string(was_rides) + " rides over " +
            std::to_string(o.worlds) + " worlds; with --rides " + std::to_string(o.rides) +
            " ride " + std::to_string(i) + " would move to another world; use --rides " +
            std::to_string(was_rides) + " or another --out");
      }
    }
    if (o.rides <= was_rides) return;
  } else {
    // Rides without a record (an older erz-sim, or files put there by hand) cannot be checked.
    for (const auto& e : fs::directory_iterator(o.out_dir / "output_rides_0")) {
      if (e.path().filename().string().starts_with("ride_")) {
        throw std::invalid_argument("generate: " + dir +
                                    " holds rides but no generate.json to tell which options "
                                    "made them; use another --out");
      }
    }
  }
  nlohmann::json record = now;
  record["rides"] = std::max(o.rides, was_rides);
  WriteFileAtomic(file, record.dump(2) + "\n");
}

// Frame capture times (simulated seconds) of one camera stream over [0, duration).
std::vector<double> FrameSchedule(double start_s, double fps, double duration_s, bool variable,
                                  bool drops, std::mt19937_64& rng) {
  std::vector<double> t;
  const double period = 1.0 / fps;
  for (double s = start_s; s < duration_s;) {
    t.push_back(s);
    double step = period;
    if (variable) step *= Uniform(rng, 0.6, 1.6);
    if (drops && Chance(rng, 0.01)) step += period * std::uniform_int_distribution<int>(1, 5)(rng);
    s += step;
  }
  return t;
}

Pose2 Interpolate(const Pose2& a, const Pose2& b, double u) {
  return {a.x_m + u * (b.x_m - a.x_m), a.y_m + u * (b.y_m - a.y_m),
          WrapAngle(a.theta_rad + u * WrapAngle(b.theta_rad - a.theta_rad))};
}

nlohmann::json ParamsJson(const RoverParams& p) {
  return {{"max_linear_mps", p.max_linear_mps},
          {"max_angular_rps", p.max_angular_rps},
          {"motor_gain", p.motor_gain},
          {"steering_bias", p.steering_bias},
          {"deadband", p.deadband},
          {"latency_s", p.latency_s},
          {"latency_jitter_s", p.latency_jitter_s},
          {"motor_tau_s", p.motor_tau_s},
          {"slip_at_full_turn", p.slip_at_full_turn},
          {"radius_m", p.radius_m},
          {"wheel_radius_m", p.wheel_radius_m},
          {"track_m", p.track_m},
          {"compass_bias_deg", p.compass_bias_deg},
          {"compass_noise_deg", p.compass_noise_deg},
          {"gps_noise_m", p.gps_noise_m},
          {"gps_bias_sigma_m", p.gps_bias_sigma_m},
          {"gps_bias_tau_s", p.gps_bias_tau_s},
          {"gps_jump_per_s", p.gps_jump_per_s},
          {"gps_dropout_per_s", p.gps_dropout_per_s},
          {"battery_drain_pct_per_s", p.battery_drain_pct_per_s}};
}

// The erz profile's hidden parameters (null under clean, which has none).
nlohmann::json NoiseJson(const RoverParams& p) {
  if (p.profile == NoiseProfile::kClean) return nullptr;
  return {{"slip_long_base", p.slip_long_base},
          {"slip_long_sigma", p.slip_long_sigma},
          {"slip_tau_s", p.slip_tau_s},
          {"slip_long_turn", p.slip_long_turn},
          {"slip_grass", p.slip_grass},
          {"slip_yaw_sigma", p.slip_yaw_sigma},
          {"rpm_lag_s", p.rpm_lag_s},
          {"rpm_lag_sigma_s", p.rpm_lag_sigma_s},
          {"rpm_stale_per_s", p.rpm_stale_per_s},
          {"rpm_zero_per_s", p.rpm_zero_per_s},
          {"rpm_missing", p.rpm_missing},
          {"compass_soft1_deg", p.compass_soft1_deg},
          {"compass_soft1_phase_rad", p.compass_soft1_phase_rad},
          {"compass_soft2_deg", p.compass_soft2_deg},
          {"compass_soft2_phase_rad", p.compass_soft2_phase_rad},
          {"compass_motor_deg", p.compass_motor_deg},
          {"compass_vibration_deg", p.compass_vibration_deg},
          {"latency_sigma_s", p.latency_sigma_s},
          {"latency_tau_s", p.latency_tau_s}};
}

// Worker threads that render camera frames while the main thread steps the simulation
// (Camera::Render is thread-safe). Results come back through futures, consumed in order.
class RenderPool {
 public:
  explicit RenderPool(int threads) {
    for (int i = 0; i < threads; ++i) workers_.emplace_back([this] { Work(); });
  }
  ~RenderPool() {
    {
      std::lock_guard lock(mutex_);
      stop_ = true;
    }
    wake_.notify_all();
    for (auto& w : workers_) w.join();
  }
  std::future<cv::Mat> Submit(std::function<cv::Mat()> job) {
    std::packaged_task<cv::Mat()> task(std::move(job));
    auto future = task.get_future();
    {
      std::lock_guard lock(mutex_);
      jobs_.push_back(std::move(task));
    }
    wake_.notify_one();
    return future;
  }
  int size() const { return static_cast<int>(workers_.size()); }

 private:
  void Work() {
    for (;;) {
      std::packaged_task<cv::Mat()> task;
      {
        std::unique_lock lock(mutex_);
        wake_.wait(lock, [&] { return stop_ || !jobs_.empty(); });
        if (jobs_.empty()) return;
        task = std::move(jobs_.front());
        jobs_.pop_front();
      }
      task();
    }
  }
  std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<std::packaged_task<cv::Mat()>> jobs_;
  bool stop_ = false;
  std::vector<std::thread> workers_;
};

// One camera stream of a ride: its schedule, clock, renderer and encoder.
struct Stream {
  std::vector<double> times_s;  // simulated capture times
  std::size_t next = 0;         // next frame to capture
  int video_frames = 0;         // frames that go into the video (the rest are the lost tail)
  double clock_offset_s = 0;
  std::unique_ptr<Camera> camera;
  std::unique_ptr<HlsWriter> writer;
  std::deque<std::future<cv::Mat>> rendering;  // frames in flight, in capture order

  Stream() = default;
  Stream(Stream&&) = default;
  // Workers may still hold `camera`: wait for them (an exception may end the ride early).
  ~Stream() {
    for (auto& f : rendering) {
      if (f.valid()) f.wait();
    }
  }

  nlohmann::json ToJson(double fps, int w, int h) const {
    return {{"fps", fps},
            {"width_px", w},
            {"height_px", h},
            {"start_offset_s", times_s.empty() ? 0.0 : times_s.front()},
            {"clock_offset_s", clock_offset_s},
            {"timestamps", times_s.size()},
            {"video_frames", video_frames}};
  }
};

struct RideResult {
  double simulated_s = 0;
};

class RideGenerator {
 public:
  // `pool` (may be null: render inline) must outlive the generator.
  RideGenerator(const GenerateOptions& o, const RidePlan& plan, const World& world,
                RenderPool* pool)
      : o_(o),
        plan_(plan),
        world_(world),
        pool_(pool),
        rng_(rnd::MixSeed(plan.seed, 0xFA0175ull)) {}

  // Writes the ride into temporary names and renames them into place at the end.
  template <class Progress>
  void Run(Progress&& progress) {
    const fs::path rides_dir = o_.out_dir / "output_rides_0";
    const fs::path truth_dir = o_.out_dir / "ground_truth";
    const fs::path tmp = rides_dir / (".tmp_" + plan_.name);
    const fs::path gt_csv_tmp = truth_dir / (".tmp_" + plan_.name + ".csv");
    const fs::path gt_json_tmp = truth_dir / (".tmp_" + plan_.name + ".json");
    fs::remove_all(tmp);
    fs::create_directories(tmp / "recordings");
    fs::create_directories(truth_dir);

    FleetOptions fo;
    fo.rovers = plan_.rover + 1;
    fo.seed = plan_.seed;
    fo.epoch_unix_s = plan_.epoch_unix_s;
    fo.noise = o_.noise;
    // The fleet's own cameras are not used here (frames are rendered below, without JPEG).
    fo.front.width_px = 64;
    fo.front.height_px = 36;
    fo.rear = fo.front;
    Fleet fleet(world_, fo);
    const int k = plan_.rover;
    SdkService sdk(fleet, k, SdkOptions{});
    const GamerSkill skill = GamerSkill::Draw(o_.seed, plan_.index);
    Gamer gamer(fleet, k, std::make_unique<DirectRoverLink>(sdk), skill, plan_.seed);

    const std::string session = [&] {
      char buf[32];
      std::snprintf(buf, sizeof buf, "%016llx",
                    static_cast<unsigned long long>(rnd::MixSeed(plan_.seed, 0x5E55ull)));
      return std::string(buf);
    }();
    Stream front = MakeStream(false, tmp / "recordings", session);
    Stream rear = MakeStream(true, tmp / "recordings", session);

    RideCsvs csvs(tmp, std::to_string(plan_.id), frodobots::RideCsvPrecision::Generated());
    LineFile truth_csv(gt_csv_tmp,
                       "timestamp,x_m,y_m,theta_rad,lat,lon,v_mps,w_rps,in_collision,collisions");
    auto write_truth = [&](const TruthSample& s) {
      const geo::LatLon ll = world_.frame().ToLatLon({s.pose.x_m, s.pose.y_m, 0});
      char line[256];
      std::snprintf(line, sizeof line, "%.3f,%.4f,%.4f,%.5f,%.9f,%.9f,%.4f,%.4f,%d,%d",
                    plan_.epoch_unix_s + s.t_s, s.pose.x_m, s.pose.y_m, s.pose.theta_rad,
                    ll.lat_deg, ll.lon_deg, s.v_mps, s.w_rps, s.in_collision ? 1 : 0, s.collisions);
      truth_csv.Line(line);
    };

    nlohmann::json faults = {{"enabled", o_.faults},  {"control_duplicate", 0},
                             {"control_backward", 0}, {"control_nan", 0},
                             {"gps_nan", 0},          {"gps_no_fix", 0}};
    double last_control_unix = -1;
    double accel_t = -1, gyro_t = -1, mag_t = -1;
    std::vector<std::array<double, 4>> accel_buffer;
    std::optional<std::array<double, 4>> last_gyro, last_mag;
    double next_gps_s = Uniform(rng_, 0.3, 1.0), next_imu_s = Uniform(rng_, 0.3, 1.0);

    const int steps = static_cast<int>(std::ceil(o_.seconds / kTickS - 1e-9));
    TruthSample prev = fleet.Truth(k);
    write_truth(prev);
    for (int step = 0; step < steps; ++step) {
      const double t0 = fleet.now_s();
      const Telemetry before = fleet.WithRover(k, [](Rover& r) { return r.telemetry(); });
      if (const auto cmd = gamer.Tick(t0)) {
        std::array<double, 4> rpm{0, 0, 0, 0};
        if (!before.rpms.empty()) {
          const auto& r = before.rpms.back();
          rpm = {r[0], r[1], r[2], r[3]};
        }
        double linear = cmd->linear, angular = cmd->angular;
        double stamp = plan_.epoch_unix_s + t0 + (o_.faults ? Gauss(rng_, 0.004) : 0.0);
        if (o_.faults && last_control_unix > 0) {
          const double u = Uniform(rng_, 0, 1);
          if (u < 0.003) {
            stamp = last_control_unix;
            faults["control_duplicate"] = faults["control_duplicate"].get<int>() + 1;
          } else if (u < 0.005) {
            stamp = last_control_unix - Uniform(rng_, 0.05, 0.5);
            faults["control_backward"] = faults["control_backward"].get<int>() + 1;
          } else if (u < 0.006) {
            linear = angular = std::nan("");
            rpm = {std::nan(""), std::nan(""), std::nan(""), std::nan("")};
            faults["control_nan"] = faults["control_nan"].get<int>() + 1;
          }
        }
        csvs.control.Row(linear, angular, rpm, stamp);
        last_control_unix = stamp;
      }

      fleet.Step(kTickS);
      const double t1 = fleet.now_s();
      const TruthSample cur = fleet.Truth(k);
      Capture(front, false, prev, cur, t0, t1, csvs);
      Capture(rear, true, prev, cur, t0, t1, csvs);
      write_truth(cur);
      prev = cur;

      const Telemetry tel = fleet.WithRover(k, [](Rover& r) { return r.telemetry(); });
      for (const auto& a : tel.accels) {
        if (a[3] > accel_t) {
          accel_buffer.push_back(a);
          accel_t = a[3];
        }
      }
      for (const auto& g : tel.gyros) {
        if (g[3] > gyro_t) {
          last_gyro = g;
          gyro_t = g[3];
        }
      }
      for (const auto& m : tel.mags) {
        if (m[3] > mag_t) {
          last_mag = m;
          mag_t = m[3];
        }
      }
      if (t1 >= next_gps_s) {
        next_gps_s += Uniform(rng_, 0.9, 1.1);
        double lat = tel.latitude, lon = tel.longitude;
        if (!geo::IsValidLatLon(lat, lon)) {
          faults["gps_no_fix"] = faults["gps_no_fix"].get<int>() + 1;
        } else if (o_.faults && Chance(rng_, 0.004)) {
          lat = lon = std::nan("");
          faults["gps_nan"] = faults["gps_nan"].get<int>() + 1;
        }
        csvs.gps.Row(lat, lon, plan_.epoch_unix_s + t1);
      }
      if (t1 >= next_imu_s) {
        next_imu_s += Uniform(rng_, 0.9, 1.1);
        std::vector<std::array<double, 4>> compass, gyro;
        if (last_mag) compass.push_back(*last_mag);
        if (last_gyro) gyro.push_back(*last_gyro);
        csvs.imu.Row(compass, accel_buffer, gyro, plan_.epoch_unix_s + t1);
        accel_buffer.clear();
      }
      progress(t1);
    }
    result_.simulated_s = fleet.now_s();

    if (front.writer) {
      Drain(front, -1);
      front.writer->Close();
    }
    if (rear.writer) {
      Drain(rear, -1);
      rear.writer->Close();
    }
    csvs.Close();
    truth_csv.Close();

    nlohmann::json collisions = nlohmann::json::array();
    for (const CollisionEvent& c : fleet.Collisions(k)) {
      collisions.push_back({{"t_s", c.t_s},
                            {"timestamp", plan_.epoch_unix_s + c.t_s},
                            {"x_m", c.pose.x_m},
                            {"y_m", c.pose.y_m},
                            {"theta_rad", c.pose.theta_rad},
                            {"kind", c.contact.kind},
                            {"index", c.contact.index}});
    }
    const Pose2 start = world_.StartPose(k);
    const geo::LatLon start_ll = world_.frame().ToLatLon({start.x_m, start.y_m, 0});
    const RoverParams params = fleet.WithRover(k, [](Rover& r) { return r.params(); });
    nlohmann::json meta = {
        {"ride_id", plan_.id},
        {"ride", plan_.name},
        {"world_seed", plan_.world_seed},
        {"rover_index", k},
        {"ride_seed", plan_.seed},
        {"epoch_unix_s", plan_.epoch_unix_s},
        {"seconds", result_.simulated_s},
        {"start",
         {{"x_m", start.x_m},
          {"y_m", start.y_m},
          {"theta_rad", start.theta_rad},
          {"lat", start_ll.lat_deg},
          {"lon", start_ll.lon_deg}}},
        {"world_origin",
         {{"lat", world_.frame().origin().lat_deg}, {"lon", world_.frame().origin().lon_deg}}},
        {"noise_profile", NoiseProfileName(params.profile)},
        {"rover_params", ParamsJson(params)},
        {"rover_noise", NoiseJson(params)},
        {"gamer", {{"skill", skill.ToJson()}, {"stats", gamer.stats().ToJson()}}},
        {"collisions", collisions},
        {"faults", faults},
        {"cameras",
         {{"front", front.ToJson(o_.front_fps, o_.front_width_px, o_.front_height_px)},
          {"rear", rear.ToJson(o_.rear_fps, o_.rear_width_px, o_.rear_height_px)}}}};
    WriteText(gt_json_tmp, meta.dump(2) + "\n");
    fs::remove(rides_dir / (".tmp_" + plan_.name + ".front.log"));
    fs::remove(rides_dir / (".tmp_" + plan_.name + ".rear.log"));
    // Ground truth first, the ride folder last: the folder's presence marks a finished ride.
    fs::rename(gt_csv_tmp, truth_dir / (plan_.name + ".csv"));
    fs::rename(gt_json_tmp, truth_dir / (plan_.name + ".json"));
    fs::rename(tmp, rides_dir / plan_.name);
  }

  const RideResult& result() const { return result_; }

 private:
  Stream MakeStream(bool rear, const fs::path& recordings, const std::string& session) {
    Stream s;
    const double fps = rear ? o_.rear_fps : o_.front_fps;
    double start_s = 0;
    if (o_.faults) {
      start_s = rear ? Uniform(rng_, 1.0, 4.0) : Uniform(rng_, 0.2, 2.0);
      s.clock_offset_s = rear ? Uniform(rng_, -0.3, 0.3) : Uniform(rng_, -0.15, 0.15);
    }
    s.times_s = FrameSchedule(start_s, fps, o_.seconds, rear && o_.faults, o_.faults, rng_);
    s.video_frames = static_cast<int>(s.times_s.size());
    if (o_.faults && Chance(rng_, 0.3)) {
      const int lost = std::uniform_int_distribution<int>(5, 60)(rng_);
      s.video_frames = std::max(1, s.video_frames - lost);
    }
    if (!o_.video) return s;
    CameraOptions co;
    co.width_px = rear ? o_.rear_width_px : o_.front_width_px;
    co.height_px = rear ? o_.rear_height_px : o_.front_height_px;
    if (rear) co.yaw_offset_rad = std::numbers::pi;
    s.camera = std::make_unique<Camera>(world_, co);
    const std::string uid = rear ? "1001" : "1000";
    const fs::path playlist = recordings / (session + "_uid_s_" + uid + "__uid_e_video.m3u8");
    const fs::path log = o_.out_dir / "output_rides_0" /
                         (".tmp_" + plan_.name + (rear ? ".rear.log" : ".front.log"));
    s.writer =
        std::make_unique<HlsWriter>(playlist, co.width_px, co.height_px, fps, o_.ffmpeg, log);
    return s;
  }

  // Captures every frame of `s` scheduled in [t0, t1), at the pose interpolated between the
  // truth samples at t0 and t1.
  void Capture(Stream& s, bool rear, const TruthSample& a, const TruthSample& b, double t0,
               double t1, RideCsvs& csvs) {
    while (s.next < s.times_s.size() && s.times_s[s.next] < t1) {
      const double tf = s.times_s[s.next];
      const int id = static_cast<int>(s.next);
      const double stamp =
          plan_.epoch_unix_s + tf + s.clock_offset_s + (o_.faults ? Gauss(rng_, 0.002) : 0.0);
      if (rear) {
        csvs.rear.Row(id, stamp);
      } else {
        csvs.front.Row(id, stamp);
      }
      if (s.writer && id < s.video_frames) {
        const double u = t1 > t0 ? std::clamp((tf - t0) / (t1 - t0), 0.0, 1.0) : 0.0;
        const Pose2 pose = Interpolate(a.pose, b.pose, u);
        const Camera* camera = s.camera.get();
        if (pool_) {
          s.rendering.push_back(
              pool_->Submit([camera, pose, tf] { return camera->Render(pose, tf, false).bgr; }));
          // Bound the frames in flight (memory) while keeping every worker busy.
          while (static_cast<int>(s.rendering.size()) > 3 * pool_->size()) Drain(s, 1);
        } else {
          s.writer->Write(camera->Render(pose, tf, false).bgr);
        }
      }
      ++s.next;
    }
  }

  // Writes the oldest `count` rendered frames of `s` (all of them for count < 0).
  static void Drain(Stream& s, int count) {
    while (!s.rendering.empty() && count-- != 0) {
      cv::Mat frame = s.rendering.front().get();
      s.rendering.pop_front();
      s.writer->Write(frame);
    }
  }

  const GenerateOptions& o_;
  const RidePlan& plan_;
  const World& world_;
  RenderPool* pool_;
  std::mt19937_64 rng_;
  RideResult result_;
};

}  // namespace

std::string RideName(const GenerateOptions& options, int index) {
  return PlanRide(options, index).name;
}

nlohmann::json GenerateSummary::ToJson() const {
  return {{"rides", rides},
          {"generated", generated},
          {"skipped", skipped},
          {"simulated_s", std::round(simulated_s * 1000) / 1000},
          {"wall_s", std::round(wall_s * 1000) / 1000},
          {"speed_x", wall_s > 0 ? simulated_s / wall_s : 0.0}};
}

GenerateSummary GenerateRides(const GenerateOptions& options) {
  Validate(options);
  const auto t_start = std::chrono::steady_clock::now();
  auto wall = [&] {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  };
  GenerateSummary summary;
  summary.rides = options.rides;
  const fs::path rides_dir = options.out_dir / "output_rides_0";
  fs::create_directories(rides_dir);
  fs::create_directories(options.out_dir / "ground_truth");
  CheckOrRecordOptions(options);

  int threads = options.render_threads;
  if (threads <= 0)
    threads = std::max(1, static_cast<int>(std::thread::hardware_concurrency()) - 1);
  std::unique_ptr<RenderPool> pool;
  if (options.video && threads > 1) pool = std::make_unique<RenderPool>(threads);

  std::optional<World> world;
  double last_report = -1e9;
  for (int i = 0; i < options.rides; ++i) {
    const RidePlan plan = PlanRide(options, i);
    const fs::path final_dir = rides_dir / plan.name;
    summary.ride_dirs.push_back(final_dir);
    if (fs::is_directory(final_dir)) {
      ++summary.skipped;
      if (options.progress) {
        std::cerr << "[generate] ride " << i + 1 << "/" << options.rides << " " << plan.name
                  << ": already complete, skipped\n";
      }
      continue;
    }
    if (!world || world->seed() != plan.world_seed) {
      world.reset();  // free the previous world's rasters first
      world.emplace(World::Generate(plan.world_seed));
    }
    RideGenerator ride(options, plan, *world, pool.get());
    const double done_before = summary.simulated_s;
    ride.Run([&](double sim_s) {
      if (!options.progress) return;
      const double w = wall();
      if (w - last_report < 2.0) return;
      last_report = w;
      char line[256];
      std::snprintf(line, sizeof line,
                    "[generate] ride %d/%d %s: sim %.1f/%.0f s, %.1fx real time\n", i + 1,
                    options.rides, plan.name.c_str(), sim_s, options.seconds,
                    w > 0 ? (done_before + sim_s) / w : 0.0);
      std::cerr << line;
    });
    summary.simulated_s += ride.result().simulated_s;
    ++summary.generated;
    if (options.progress) {
      char line[256];
      std::snprintf(line, sizeof line, "[generate] ride %d/%d %s: done (%.1f s simulated)\n", i + 1,
                    options.rides, plan.name.c_str(), ride.result().simulated_s);
      std::cerr << line;
    }
  }
  summary.wall_s = wall();
  return summary;
}

int RunGenerate(const GenerateOptions& options) {
  try {
    const GenerateSummary summary = GenerateRides(options);
    std::cout << summary.ToJson().dump() << std::endl;
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "erz-sim generate: " << e.what() << std::endl;
    return 1;
  }
}

}  // namespace erz::sim
