// The simulated outdoor world: a campus/park-like area anchored at a real latitude/longitude,
// generated deterministically from a seed, saved to and loaded from a JSON file.
//
// Contents: a network of paths over grass, buildings (extruded convex footprints), trees, poles
// and benches (static obstacles), and pedestrians walking along the paths (moving obstacles whose
// positions are a pure function of simulated time). All geometry is in the world's local ENU
// frame (x east, y north, metres); see common/se2.h for the conventions.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "common/geodesy.h"
#include "common/se2.h"

namespace erz::sim {

enum class Surface : uint8_t { kGrass = 0, kPath = 1, kPlaza = 2, kBuilding = 3 };

struct PathNode {
  Eigen::Vector2d p;
};

struct PathEdge {
  int a = 0;  // node indices
  int b = 0;
  double width_m = 2.5;
};

// An open paved area around a path junction (drawn as Surface::kPlaza).
struct Plaza {
  Eigen::Vector2d center;
  double radius_m = 8.0;
};

struct Building {
  std::vector<Eigen::Vector2d> footprint;  // convex, counter-clockwise
  double height_m = 8.0;
  cv::Vec3b color{150, 150, 160};  // BGR wall colour
};

enum class PropKind : uint8_t { kTree = 0, kPole = 1, kBench = 2 };

struct Prop {
  PropKind kind = PropKind::kTree;
  Eigen::Vector2d center;
  double radius_m = 0.2;   // collision radius (tree trunk, pole); benches use length/width
  double height_m = 3.0;   // visual height (tree crown top, pole top, bench seat back)
  double heading_rad = 0;  // benches: direction of the long side
  double length_m = 0;     // benches
  double width_m = 0;      // benches
};

struct Pedestrian {
  std::vector<int> loop;  // node indices of a closed walk along path edges
  double speed_mps = 1.2;
  double phase_m = 0;     // offset along the loop at t = 0
  double radius_m = 0.3;
  double height_m = 1.7;
  cv::Vec3b color{40, 40, 200};  // BGR clothing colour
};

struct WorldOptions {
  double size_m = 400.0;  // square area [-size/2, size/2]^2 around the anchor
  int buildings = 14;
  int trees = 160;
  int poles = 50;
  int benches = 30;
  int pedestrians = 25;
  double raster_m_per_px = 0.1;  // resolution of the ground texture
};

// The obstacle a disc hit, for collision records.
struct Contact {
  // "building", "tree", "pole", "bench", "pedestrian", "boundary"; "rover" (another rover of
  // the fleet, found by Rover::Step, never by World::Collision).
  std::string kind;
  int index = -1;    // index into the matching vector; for "rover", the rover's index
  Eigen::Vector2d point;
};

// Geo-reference of a top-down image: pixel (0,0) is the north-west corner.
struct MapGeoRef {
  double m_per_px = 0.5;
  double west_m = 0, north_m = 0;  // ENU of the image's top-left corner
  int width_px = 0, height_px = 0;
  geo::LatLon north_west, south_east;
  nlohmann::json ToJson() const;
};

class World {
 public:
  // Generates the world for `seed`; the same seed and options give the same world.
  static World Generate(uint64_t seed, const WorldOptions& options = {});
  // Loads a file written by Save. Throws std::runtime_error naming the file and the problem.
  static World Load(const std::filesystem::path& file);
  void Save(const std::filesystem::path& file) const;
  nlohmann::json ToJson() const;
  static World FromJson(const nlohmann::json& j);

  uint64_t seed() const { return seed_; }
  const WorldOptions& options() const { return options_; }
  const geo::LocalFrame& frame() const { return frame_; }
  const std::vector<PathNode>& nodes() const { return nodes_; }
  const std::vector<PathEdge>& edges() const { return edges_; }
  const std::vector<Plaza>& plazas() const { return plazas_; }
  const std::vector<Building>& buildings() const { return buildings_; }
  const std::vector<Prop>& props() const { return props_; }
  const std::vector<Pedestrian>& pedestrians() const { return pedestrians_; }

  Surface SurfaceAt(const Eigen::Vector2d& p) const;
  // Position of pedestrian i at simulated time t_s (seconds since the world's epoch).
  Eigen::Vector2d PedestrianPosition(int i, double t_s) const;
  // First obstacle a disc of radius r at p overlaps at time t_s (buildings, props, pedestrians,
  // the world's boundary), or nullopt when free.
  std::optional<Contact> Collision(const Eigen::Vector2d& p, double radius_m, double t_s) const;
  // Distance from p to the nearest static obstacle surface (for gamers' and tests' clearance).
  // Includes the world's boundary; negative inside an obstacle (penetration depth).
  double StaticClearance(const Eigen::Vector2d& p) const;
  // Indices of the buildings and props whose bounding boxes overlap the axis-aligned box
  // [lo, hi], each listed once (uniform grid index; cost grows with the box's area). Either
  // output may be null. Thread-safe.
  void StaticObstaclesInBox(const Eigen::Vector2d& lo, const Eigen::Vector2d& hi,
                            std::vector<int>* building_indices,
                            std::vector<int>* prop_indices) const;

  // Start pose of rover i: on a path, heading along it, clear of obstacles (0.8 m static
  // clearance, no pedestrian within 2 m at t = 0), at least 4 m from the poses of rovers
  // 0..i-1; deterministic. A world without paths gives the origin; throws std::runtime_error
  // when no clear spot exists.
  Pose2 StartPose(int rover_index) const;
  // A walk along path edges from the node nearest `from`, about `length_m` long, as a dense
  // polyline (points about 1 m apart), never turning straight back unless at a dead end.
  std::vector<Eigen::Vector2d> PathWalk(const Eigen::Vector2d& from, double length_m,
                                        std::mt19937_64& rng) const;

  // The ground texture (BGR, CV_8UC3): grass, paths, plazas and building floors with fine
  // texture so that motion is visible in camera frames. Pixel (0,0) is the north-west corner.
  const cv::Mat& ground_texture() const { return ground_; }
  double ground_m_per_px() const { return options_.raster_m_per_px; }
  // The ground texture's image pyramid (cv::pyrDown): level k has 2^k * ground_m_per_px()
  // metres per pixel and its pixel 0 is centred where level 0's pixel 0 is; level 0 is
  // ground_texture(). Used by the camera to filter distant ground.
  const std::vector<cv::Mat>& ground_pyramid() const { return ground_levels_; }
  // A top-down map image (paths, buildings, props) at `m_per_px`, with its geo-reference.
  cv::Mat MapImage(double m_per_px, MapGeoRef* georef) const;

 private:
  void Rasterize();
  void BuildIndex();  // the spatial grid and pedestrian loop polylines (world_index.cc)
  struct Index;
  uint64_t seed_ = 0;
  WorldOptions options_;
  geo::LocalFrame frame_{geo::LatLon{37.8719, -122.2585, 0}};
  std::vector<PathNode> nodes_;
  std::vector<PathEdge> edges_;
  std::vector<Plaza> plazas_;
  std::vector<Building> buildings_;
  std::vector<Prop> props_;
  std::vector<Pedestrian> pedestrians_;
  cv::Mat ground_;
  std::vector<cv::Mat> ground_levels_;
  std::shared_ptr<const Index> index_;  // immutable once built; shared by copies
  cv::Mat surface_;  // CV_8U Surface per ground pixel
};

}  // namespace erz::sim
