// The simulator's ground-truth depth as a depth source (nav/sim_depth.h): re-renders a simulated
// ride's front camera at the rover's true pose and back-projects the metric depth.
#include "nav/sim_depth.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <list>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <numbers>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "common/se2.h"
#include "sim/camera.h"
#include "sim/world.h"
#include "storage/eval_truth.h"

namespace erz::nav {
namespace {

using nlohmann::json;

// Depth never samples the ground texture, and the world's geometry does not depend on its
// resolution, so worlds are rebuilt with the coarsest raster World accepts (fast, small).
constexpr double kDepthRasterMPerPx = 2.0;

// A rendered pixel whose depth is the ground plane's at its row (to this relative tolerance) sees
// the ground: obstacles only ever write depths strictly nearer than the ground's.
constexpr float kGroundTol = 1e-5f;

[[noreturn]] void Bad(const std::string& episode, const std::string& field,
                      const std::string& problem) {
  throw std::runtime_error("SimulatorDepth: episode " + episode + ": info field \"" + field +
                           "\" " + problem);
}

// A number from an object: `fallback` when absent, an error when present but not a finite number.
double Number(const json& obj, const char* key, double fallback, const std::string& episode,
              const std::string& where) {
  if (!obj.contains(key)) return fallback;
  const json& v = obj[key];
  if (!v.is_number() || !std::isfinite(v.get<double>())) {
    Bad(episode, where + key, "must be a finite number, got " + v.dump());
  }
  return v.get<double>();
}

int Count(const json& obj, const char* key, int fallback, const std::string& episode,
          const std::string& where) {
  if (!obj.contains(key)) return fallback;
  const json& v = obj[key];
  if (!v.is_number_integer() || v.get<std::int64_t>() < 0 || v.get<std::int64_t>() > 1000000) {
    Bad(episode, where + key, "must be an integer in [0, 1000000], got " + v.dump());
  }
  return v.get<int>();
}

// A world and the cameras looking into it (a Camera holds a reference to its world).
struct WorldEntry {
  std::string key;
  std::unique_ptr<sim::World> world;
  std::map<std::string, std::unique_ptr<sim::Camera>> cameras;  // by camera key
};

struct EpisodeEntry {
  bool usable = false;  // has info and samples: renders
  std::string error;    // the info could not be used (thrown again on every call)
  std::vector<storage::TruthSample> truth;
  double epoch_unix_s = 0;  // simulated time 0
  std::string world_key;    // WorldEntry::key
  json world_json;          // the world to build ("world" with the raster replaced), or null
  std::uint64_t world_seed = 0;
  sim::WorldOptions world_options;
  sim::CameraOptions camera;
  std::string camera_key;
};

class SimDepthSource final : public DepthSource {
 public:
  SimDepthSource(std::filesystem::path data_dir, SimDepthOptions options)
      : data_dir_(std::move(data_dir)), options_(options) {}

  std::optional<std::vector<ObstaclePoint>> PointsAt(const std::string& episode_id,
                                                     double t_unix_s) override {
    if (!std::isfinite(t_unix_s)) {
      throw std::invalid_argument("SimulatorDepth: PointsAt(" + episode_id +
                                  "): t_unix_s must be finite");
    }
    std::lock_guard lock(mu_);
    EpisodeEntry* e = Episode(episode_id);
    if (!e) return std::nullopt;
    if (!e->error.empty()) throw std::runtime_error(e->error);
    if (!e->usable) return std::nullopt;
    const std::optional<Pose2> pose = PoseAt(e->truth, t_unix_s);
    if (!pose) return std::nullopt;

    const sim::Camera* camera_ptr = nullptr;
    try {
      camera_ptr = &Camera(*e);
    } catch (const std::exception& err) {
      e->error = "SimulatorDepth: episode " + episode_id + ": " + err.what();
      throw std::runtime_error(e->error);
    }
    const sim::Camera& camera = *camera_ptr;
    const sim::CameraFrame frame = camera.Render(*pose, t_unix_s - e->epoch_unix_s, true);
    cv::Mat depth = frame.depth_m;
    const sim::CameraOptions& o = camera.options();
    const double f = 0.5 * o.width_px / std::tan(0.5 * o.hfov_deg * std::numbers::pi / 180.0);
    const double cy_render = o.horizon_frac * o.height_px;  // the renderer's: centres at v + 0.5
    for (int v = 0; v < depth.rows; ++v) {
      const double dv = v + 0.5 - cy_render;
      if (dv <= 0) continue;  // at or above the horizon: no ground
      const float ground = static_cast<float>(o.height_m * f / dv);
      float* row = depth.ptr<float>(v);
      for (int u = 0; u < depth.cols; ++u) {
        if (row[u] >= ground * (1.0f - kGroundTol)) row[u] = 0.0f;  // no return
      }
    }
    CameraIntrinsics intrinsics;
    intrinsics.fx = intrinsics.fy = f;
    intrinsics.cx = 0.5 * o.width_px - 0.5;  // nav/depth.h: pixel centres at integers
    intrinsics.cy = cy_render - 0.5;
    intrinsics.height_m = o.height_m;
    intrinsics.forward_m = o.forward_m;
    return DepthToPoints(depth, intrinsics, options_.z_min_m, options_.z_max_m,
                         options_.max_depth_m, options_.max_points);
  }

  std::string name() const override { return "sim"; }

 private:
  // The episode's cached entry, read on first use; null when the data dir has no eval store.
  EpisodeEntry* Episode(const std::string& episode_id) {
    if (auto it = episodes_.find(episode_id); it != episodes_.end()) return &it->second;
    if (!store_) {
      // Opening would create the file: a data dir of real rides only stays as it is.
      std::error_code ec;
      if (!std::filesystem::exists(data_dir_ / "eval_truth.db", ec)) return nullptr;
      store_ = std::make_unique<storage::EvalTruthStore>(data_dir_);
    }
    EpisodeEntry e;
    const std::optional<json> info = store_->GetEpisodeInfo(episode_id);
    if (info) {
      e.truth = store_->ReadTruth(episode_id);  // storage errors are not the info's fault
      try {
        ReadInfo(episode_id, *info, &e);
      } catch (const std::exception& err) {  // including the JSON library's type errors
        e = EpisodeEntry{};
        e.error = err.what();
        if (e.error.rfind("SimulatorDepth:", 0) != 0) {
          e.error = "SimulatorDepth: episode " + episode_id + ": bad info: " + e.error;
        }
      }
      e.usable = e.error.empty() && !e.truth.empty();
      if (e.usable && !info->contains("epoch_unix_s")) e.epoch_unix_s = e.truth.front().t_unix_s;
    }
    return &episodes_.emplace(episode_id, std::move(e)).first->second;
  }

  void ReadInfo(const std::string& id, const json& info, EpisodeEntry* e) const {
    if (info.contains("world")) {
      const json& w = info["world"];
      if (!w.is_object()) Bad(id, "world", "must be a world JSON object");
      e->world_json = w;
      e->world_json["options"]["raster_m_per_px"] = kDepthRasterMPerPx;
      const std::string text = e->world_json.dump();
      e->world_key = "json:" + std::to_string(std::hash<std::string>{}(text)) + ":" +
                     std::to_string(text.size());
    } else if (info.contains("world_seed")) {
      const json& s = info["world_seed"];
      if (!s.is_number_unsigned() && !(s.is_number_integer() && s.get<std::int64_t>() >= 0)) {
        Bad(id, "world_seed", "must be a non-negative integer, got " + s.dump());
      }
      e->world_seed = s.get<std::uint64_t>();
      sim::WorldOptions& wo = e->world_options;
      if (info.contains("world_options")) {
        const json& o = info["world_options"];
        if (!o.is_object()) Bad(id, "world_options", "must be an object, got " + o.dump());
        wo.size_m = Number(o, "size_m", wo.size_m, id, "world_options.");
        wo.buildings = Count(o, "buildings", wo.buildings, id, "world_options.");
        wo.trees = Count(o, "trees", wo.trees, id, "world_options.");
        wo.poles = Count(o, "poles", wo.poles, id, "world_options.");
        wo.benches = Count(o, "benches", wo.benches, id, "world_options.");
        wo.pedestrians = Count(o, "pedestrians", wo.pedestrians, id, "world_options.");
      }
      wo.raster_m_per_px = kDepthRasterMPerPx;
      char key[256];
      std::snprintf(key, sizeof key, "seed:%llu:%.17g:%d:%d:%d:%d:%d",
                    static_cast<unsigned long long>(e->world_seed), wo.size_m, wo.buildings,
                    wo.trees, wo.poles, wo.benches, wo.pedestrians);
      e->world_key = key;
    } else {
      Bad(id, "world_seed", "is missing (and there is no \"world\")");
    }
    e->epoch_unix_s = Number(info, "epoch_unix_s", 0.0, id, "");

    // The front camera: the ride's aspect ratio at the render width, the same field of view.
    sim::CameraOptions& c = e->camera;
    json front = json::object();
    if (info.contains("cameras")) {
      const json& cams = info["cameras"];
      if (!cams.is_object()) Bad(id, "cameras", "must be an object");
      if (cams.contains("front")) front = cams["front"];
      if (!front.is_object()) Bad(id, "cameras.front", "must be an object");
    }
    const double w = Number(front, "width_px", c.width_px, id, "cameras.front.");
    const double h = Number(front, "height_px", c.height_px, id, "cameras.front.");
    if (!(w >= 1 && h >= 1)) Bad(id, "cameras.front", "width_px and height_px must be >= 1");
    c.width_px = options_.render_width_px;
    c.height_px = std::max(8, static_cast<int>(std::lround(options_.render_width_px * h / w)));
    c.hfov_deg = Number(front, "hfov_deg", c.hfov_deg, id, "cameras.front.");
    c.height_m = Number(front, "height_m", c.height_m, id, "cameras.front.");
    c.forward_m = Number(front, "forward_m", c.forward_m, id, "cameras.front.");
    c.horizon_frac = Number(front, "horizon_frac", c.horizon_frac, id, "cameras.front.");
    c.yaw_offset_rad = 0;  // the front camera
    // Obstacles beyond max_depth_m are dropped anyway; not drawing them saves the work.
    c.max_range_m = options_.max_depth_m + 1.0;
    char key[256];
    std::snprintf(key, sizeof key, "%d:%d:%.17g:%.17g:%.17g:%.17g:%.17g", c.width_px, c.height_px,
                  c.hfov_deg, c.height_m, c.forward_m, c.horizon_frac, c.max_range_m);
    e->camera_key = key;
  }

  // The camera for the episode, building (and caching) its world first.
  const sim::Camera& Camera(const EpisodeEntry& e) {
    auto it = std::find_if(worlds_.begin(), worlds_.end(),
                           [&](const WorldEntry& w) { return w.key == e.world_key; });
    if (it == worlds_.end()) {
      WorldEntry w;
      w.key = e.world_key;
      try {
        w.world = std::make_unique<sim::World>(
            e.world_json.is_null() ? sim::World::Generate(e.world_seed, e.world_options)
                                   : sim::World::FromJson(e.world_json));
      } catch (const std::exception& err) {
        throw std::runtime_error("cannot build its world (" + e.world_key + "): " + err.what());
      }
      worlds_.push_front(std::move(w));
      while (static_cast<int>(worlds_.size()) > options_.max_cached_worlds) worlds_.pop_back();
      it = worlds_.begin();
    } else if (it != worlds_.begin()) {
      worlds_.splice(worlds_.begin(), worlds_, it);  // most recently used first
      it = worlds_.begin();
    }
    auto& camera = it->cameras[e.camera_key];
    if (!camera) {
      try {
        camera = std::make_unique<sim::Camera>(*it->world, e.camera);
      } catch (const std::invalid_argument& err) {
        it->cameras.erase(e.camera_key);
        throw std::runtime_error(std::string("bad front camera in its info: ") + err.what());
      }
    }
    return *camera;
  }

  // The true pose at t, linear between the samples around it; nullopt outside them.
  static std::optional<Pose2> PoseAt(const std::vector<storage::TruthSample>& truth, double t) {
    if (truth.empty() || t < truth.front().t_unix_s || t > truth.back().t_unix_s) {
      return std::nullopt;
    }
    auto hi =
        std::lower_bound(truth.begin(), truth.end(), t,
                         [](const storage::TruthSample& s, double tt) { return s.t_unix_s < tt; });
    if (hi == truth.begin()) return Pose2{hi->x_m, hi->y_m, hi->theta_rad};
    const auto lo = hi - 1;
    const double span = hi->t_unix_s - lo->t_unix_s;
    const double u = span > 0 ? (t - lo->t_unix_s) / span : 1.0;
    return Pose2{lo->x_m + u * (hi->x_m - lo->x_m), lo->y_m + u * (hi->y_m - lo->y_m),
                 WrapAngle(lo->theta_rad + u * WrapAngle(hi->theta_rad - lo->theta_rad))};
  }

  const std::filesystem::path data_dir_;
  const SimDepthOptions options_;
  std::mutex mu_;
  std::unique_ptr<storage::EvalTruthStore> store_;  // opened on first use
  std::map<std::string, EpisodeEntry> episodes_;
  std::list<WorldEntry> worlds_;  // most recently used first
};

}  // namespace

std::unique_ptr<DepthSource> SimulatorDepth(const std::filesystem::path& data_dir,
                                            SimDepthOptions options) {
  if (options.render_width_px < 8 || options.render_width_px > 4096) {
    throw std::invalid_argument("SimulatorDepth: render_width_px must be in [8, 4096], got " +
                                std::to_string(options.render_width_px));
  }
  if (!(options.z_min_m <= options.z_max_m)) {
    throw std::invalid_argument("SimulatorDepth: z_min_m must not exceed z_max_m");
  }
  if (!(options.max_depth_m > 0) || !std::isfinite(options.max_depth_m)) {
    throw std::invalid_argument("SimulatorDepth: max_depth_m must be a positive number");
  }
  if (options.max_points <= 0) {
    throw std::invalid_argument("SimulatorDepth: max_points must be > 0");
  }
  if (options.max_cached_worlds <= 0) {
    throw std::invalid_argument("SimulatorDepth: max_cached_worlds must be > 0");
  }
  return std::make_unique<SimDepthSource>(data_dir, options);
}

}  // namespace erz::nav
