// erz-sim: a simulated fleet of Earth Rover Zero rovers, each serving the real Earth Rovers SDK
// HTTP API on its own port, plus a simulator-only API (truth, collisions, world, map).
//
//   erz-sim [serve] --rovers N --http-port-base P --seed S [--gamers K] [--world FILE]
//           [--realtime-factor F] [--api-key KEY] [--sim-port Q] [--truth-dir DIR]
//           [--front-size 1024x576] [--camera-fps 10] [--http-threads T] [--config FILE]
//           [--teleop http|dds] [--dds-config FILE] [--noise erz|clean] [--log-level info]
//   erz-sim generate ...   batch rides in the FrodoBots-2K layout (sim/generate.h)
//   erz-sim route ...      GPS waypoints along the paths of a world (sim/route.h)
//   erz-sim world ...      writes a generated world (and optionally its map) to files
//
// Rover i is named rover-i and served on 127.0.0.1:P+i; the simulator API is on Q (default P-1),
// never on a rover's port. With --teleop dds the gamers' commands go out as DDS TeleopCommands
// (robot id rover-i) that an edge agent per gamer rover must relay to the SDK; erz-sim starts no
// agents and prints which robot ids expect one. Runs until SIGINT or SIGTERM.
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "common/config.h"
#include "common/dds.h"
#include "common/http.h"
#include "common/log.h"
#include "common/signals.h"
#include "sim/fleet.h"
#include "sim/gamer.h"
#include "sim/generate.h"
#include "sim/route.h"
#include "sim/sdk.h"
#include "sim/sim_server.h"
#include "sim/world.h"

namespace {

using namespace erz;
using namespace erz::sim;

struct ServeArgs {
  int rovers = 1;
  int http_port_base = 8000;
  uint64_t seed = 1;
  int gamers = 0;
  std::string world_file;
  double realtime_factor = 1.0;
  std::string api_key;
  int sim_port = -1;  // -1: http_port_base - 1
  std::string truth_dir;
  std::string front_size = "1024x576";
  std::string rear_size = "540x360";
  double camera_fps = 10.0;
  // Threads of the one event loop behind every rover's SDK server and the sim API. Handlers
  // such as GET /v2/front render on these threads, so a few rovers' clients must not queue
  // behind one render.
  int http_threads = std::max(4, static_cast<int>(std::thread::hardware_concurrency()));
  std::string teleop = "http";  // how gamers send /control: "http" (SDK) or "dds" (edge agent)
  std::string dds_config;       // Cyclone XML file for --teleop dds ("" : CYCLONEDDS_URI)
  std::string noise = "erz";    // the rovers' NoiseProfile (sim/rover.h)
};

// "WxH" -> (W, H); throws CLI::ValidationError naming the flag.
std::pair<int, int> ParseSize(const std::string& flag, const std::string& s) {
  int w = 0, h = 0;
  char x = 0, extra = 0;
  if (std::sscanf(s.c_str(), "%d%c%d%c", &w, &x, &h, &extra) != 3 || (x != 'x' && x != 'X') ||
      w < 16 || h < 16 || w > 4096 || h > 4096) {
    throw CLI::ValidationError(flag,
                               "expected WIDTHxHEIGHT (16..4096), e.g. 1024x576, got '" + s + "'");
  }
  return {w, h};
}

int Serve(const ServeArgs& a) {
  if (a.rovers < 1 || a.rovers > 1000) {
    throw std::invalid_argument("--rovers must be in [1, 1000], got " + std::to_string(a.rovers));
  }
  // 0: every rover and the sim API bind port 0 (the OS picks free ports; they are printed), what
  // tests use instead of guessing free ports.
  const bool any_ports = a.http_port_base == 0;
  if (!any_ports && (a.http_port_base < 1 || a.http_port_base + a.rovers - 1 > 65535)) {
    throw std::invalid_argument("--http-port-base " + std::to_string(a.http_port_base) +
                                " leaves no room for " + std::to_string(a.rovers) + " ports");
  }
  if (a.gamers < 0 || a.gamers > a.rovers) {
    throw std::invalid_argument("--gamers must be in [0, --rovers], got " +
                                std::to_string(a.gamers));
  }
  if (!a.api_key.empty() && a.api_key.size() < 32) {
    // The SDK itself refuses to start with a short key.
    throw std::invalid_argument("--api-key must be at least 32 characters");
  }
  const int sim_port = a.sim_port >= 0 ? a.sim_port : any_ports ? 0 : a.http_port_base - 1;
  const bool sim_port_ok = any_ports ? sim_port >= 0 && sim_port <= 65535
                                     : sim_port >= 1 && sim_port <= 65535 &&
                                           !(sim_port >= a.http_port_base &&
                                             sim_port < a.http_port_base + a.rovers);
  if (!sim_port_ok) {
    throw std::invalid_argument("--sim-port " + std::to_string(sim_port) +
                                " must be a valid port outside the rovers' SDK ports");
  }
  if (a.http_threads < 1 || a.http_threads > 256) {
    throw std::invalid_argument("--http-threads must be in [1, 256], got " +
                                std::to_string(a.http_threads));
  }
  const auto [front_w, front_h] = ParseSize("--front-size", a.front_size);
  const auto [rear_w, rear_h] = ParseSize("--rear-size", a.rear_size);

  // Block the stop signals before any thread starts, so that only sigwait below sees them.
  const erz::StopSignals stop;

  const World world = a.world_file.empty() ? World::Generate(a.seed) : World::Load(a.world_file);
  FleetOptions fo;
  fo.rovers = a.rovers;
  fo.seed = a.seed;
  fo.realtime_factor = a.realtime_factor;
  fo.front.width_px = front_w;
  fo.front.height_px = front_h;
  fo.rear.width_px = rear_w;
  fo.rear.height_px = rear_h;
  fo.camera_fps = a.camera_fps;
  fo.truth_dir = a.truth_dir;
  fo.noise = *ParseNoiseProfile(a.noise);  // CLI::IsMember checked the name
  Fleet fleet(world, fo);

  http::EventLoop loop(a.http_threads);
  std::vector<std::unique_ptr<SdkService>> services;
  std::vector<std::unique_ptr<http::Server>> servers;
  std::vector<SimRoverEndpoint> endpoints;
  for (int i = 0; i < a.rovers; ++i) {
    auto sdk = std::make_unique<SdkService>(fleet, i, SdkOptions{a.api_key});
    http::ServerOptions so;
    so.address = "127.0.0.1";
    so.port = static_cast<uint16_t>(any_ports ? 0 : a.http_port_base + i);
    so.before = [svc = *sdk](const http::Request& r) { return svc.Authorize(r); };
    auto server = std::make_unique<http::Server>(loop, so);
    sdk->RegisterRoutes(*server);
    server->Start();
    endpoints.push_back({i, "rover-" + std::to_string(i), server->port()});
    services.push_back(std::move(sdk));
    servers.push_back(std::move(server));
  }
  http::ServerOptions sim_options;
  sim_options.address = "127.0.0.1";
  sim_options.port = static_cast<uint16_t>(sim_port);
  SimServer sim(loop, fleet, endpoints, sim_options);
  sim.Start();

  // Teleop over DDS: one participant for the process (declared before the gamers, so it
  // outlives their writer).
  const bool teleop_dds = a.teleop == "dds";
  std::unique_ptr<dds::Participant> participant;
  std::shared_ptr<DdsTeleopLink::TeleopWriter> teleop_writer;
  if (teleop_dds && a.gamers > 0) {
    dds::ParticipantOptions po;
    if (!a.dds_config.empty()) po.config = dds::CycloneUri(a.dds_config);
    participant = std::make_unique<dds::Participant>(po);
    teleop_writer = std::make_shared<DdsTeleopLink::TeleopWriter>(*participant);
  }

  fleet.StartRealtime();
  std::unique_ptr<GamerPool> gamers;
  if (a.gamers > 0) {
    std::vector<SdkService*> sdks;
    for (auto& s : services) sdks.push_back(s.get());
    // Gamers play through the rovers' real HTTP SDK API, as a FrodoBots player's client does.
    GamerPoolOptions gamer_options;
    for (const auto& e : endpoints) gamer_options.http_ports.push_back(e.port);
    gamer_options.api_key = a.api_key;
    gamer_options.teleop_writer = teleop_writer;
    gamers = std::make_unique<GamerPool>(fleet, sdks, a.gamers, a.seed, gamer_options);
    gamers->Start();
  }

  for (const auto& e : endpoints) {
    std::printf("%s http://127.0.0.1:%u%s\n", e.id.c_str(), e.port,
                e.index >= a.gamers ? ""
                : teleop_dds        ? " (scripted gamer, teleop over DDS)"
                                    : " (scripted gamer)");
  }
  if (teleop_dds) {
    for (const auto& e : endpoints) {
      if (e.index >= a.gamers) continue;
      std::printf(
          "%s expects an edge agent: edge-agent --robot-id %s --sdk-url "
          "http://127.0.0.1:%u\n",
          e.id.c_str(), e.id.c_str(), e.port);
    }
  }
  std::printf("sim http://127.0.0.1:%u\n", sim.port());
  std::printf("erz-sim ready: %d rovers, world seed %llu, realtime factor %g\n", a.rovers,
              static_cast<unsigned long long>(world.seed()), a.realtime_factor);
  std::fflush(stdout);
  spdlog::info("serving {} rovers on ports {}-{}, sim API on {}", a.rovers, endpoints.front().port,
               endpoints.back().port, sim.port());

  const int signal_number = stop.Wait();
  spdlog::info("signal {}: shutting down", signal_number);

  if (gamers) gamers->Stop();
  gamers.reset();
  teleop_writer.reset();
  participant.reset();
  for (auto& s : servers) s->Stop();
  sim.Stop();
  fleet.StopRealtime();
  loop.Stop();
  spdlog::info("stopped cleanly (sim time {:.1f} s, max clock lag {:.3f} s, dropped {:.3f} s)",
               fleet.now_s(), fleet.max_lag_s(), fleet.dropped_s());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"erz-sim: a simulated Earth Rover Zero fleet serving the Earth Rovers SDK API"};
  app.option_defaults()->always_capture_default();  // show every default in --help
  config::CommonOptions common;

  ServeArgs serve;
  app.add_option("--rovers", serve.rovers, "number of rovers");
  app.add_option("--http-port-base", serve.http_port_base,
                 "rover i serves on port P+i; 0: free ports the OS picks (printed at start)");
  app.add_option("--seed", serve.seed, "world and fleet seed");
  app.add_option("--gamers", serve.gamers, "the first K rovers are driven by scripted gamers");
  app.add_option("--world", serve.world_file, "world JSON file (default: generated from --seed)")
      ->check(CLI::ExistingFile);
  app.add_option("--realtime-factor", serve.realtime_factor, "simulated seconds per wall second")
      ->check(CLI::PositiveNumber);
  app.add_option("--api-key", serve.api_key, "require 'Authorization: Bearer KEY' (>= 32 chars)");
  app.add_option("--sim-port", serve.sim_port, "simulator-only API port (default P-1)");
  app.add_option("--truth-dir", serve.truth_dir, "write 10 Hz ground truth CSVs here");
  app.add_option("--front-size", serve.front_size, "front camera WxH");
  app.add_option("--rear-size", serve.rear_size, "rear camera WxH");
  app.add_option("--camera-fps", serve.camera_fps, "frames are re-rendered at most this often")
      ->check(CLI::PositiveNumber);
  app.add_option("--http-threads", serve.http_threads,
                 "threads serving every rover's SDK API and the sim API (frames render on them)")
      ->capture_default_str();
  app.add_option("--teleop", serve.teleop,
                 "how gamers send /control: http (to the SDK) or dds (TeleopCommands that an "
                 "edge agent per gamer rover relays)")
      ->check(CLI::IsMember({"http", "dds"}));
  app.add_option("--dds-config", serve.dds_config,
                 "Cyclone DDS XML file for --teleop dds (discovery Tag from ERZ_DDS_TAG); "
                 "default: CYCLONEDDS_URI")
      ->check(CLI::ExistingFile);
  app.add_option("--noise", serve.noise,
                 "rover noise profile: erz (slip, rpm, compass and latency faults of real rides) "
                 "or clean (the first, near-exact model)")
      ->check(CLI::IsMember({"erz", "clean"}));
  app.add_subcommand("serve", "serve the fleet (the default)")->fallthrough();

  GenerateOptions gen;
  std::string gen_front = "1024x576", gen_rear = "540x360", gen_out, gen_noise = "erz";
  bool no_faults = false, no_video = false, quiet = false;
  CLI::App* generate = app.add_subcommand("generate", "batch rides in the FrodoBots-2K layout");
  generate->add_option("--rides", gen.rides, "number of rides")->check(CLI::PositiveNumber);
  generate->add_option("--seconds", gen.seconds, "simulated seconds per ride")
      ->check(CLI::PositiveNumber);
  generate->add_option("--seed", gen.seed, "base seed");
  generate
      ->add_option("--worlds", gen.worlds,
                   "worlds seed .. seed+W-1, in consecutive blocks: ride i of N runs in "
                   "world seed + floor(i*W/N)")
      ->check(CLI::PositiveNumber);
  generate->add_option("--out", gen_out, "output folder")->required();
  generate->add_option("--front-size", gen_front, "front video WxH");
  generate->add_option("--front-fps", gen.front_fps, "front video fps");
  generate->add_option("--rear-size", gen_rear, "rear video WxH");
  generate->add_option("--rear-fps", gen.rear_fps, "nominal rear video fps");
  generate->add_flag("--no-faults", no_faults, "do not inject the dataset's known faults");
  generate->add_flag("--no-video", no_video, "skip rendering and ffmpeg");
  generate->add_flag("--quiet", quiet, "no progress lines");
  generate->add_option("--ffmpeg", gen.ffmpeg, "ffmpeg executable");
  generate->add_option("--render-threads", gen.render_threads, "camera threads (0: cores - 1)");
  generate
      ->add_option("--noise", gen_noise,
                   "rover noise profile: erz (slip, rpm, compass and latency faults of real "
                   "rides) or clean (the first, near-exact model)")
      ->check(CLI::IsMember({"erz", "clean"}));

  uint64_t route_seed = 1;
  int route_rover = 0, route_waypoints = 4;
  double route_length_m = 300;
  std::string route_world;
  CLI::App* route = app.add_subcommand("route", "GPS waypoints along a world's paths (JSON)");
  route->add_option("--seed", route_seed, "world seed (ignored with --world)");
  route
      ->add_option("--world", route_world,
                   "world JSON file, as given to the fleet's --world (default: from --seed)")
      ->check(CLI::ExistingFile);
  route->add_option("--rover", route_rover, "start at this rover's start pose");
  route->add_option("--length", route_length_m, "walk length, metres")->check(CLI::PositiveNumber);
  bool route_json = true;  // JSON is the default output format; the flag is accepted for scripts
  route->add_flag("--json", route_json, "print the route as JSON (the default)");
  std::string route_format = "json";
  route->add_option("--format", route_format,
                    "json, or waypoints: 'lat,lon;lat,lon;...' as fleetctl mission start takes")
      ->check(CLI::IsMember({"json", "waypoints"}))
      ->capture_default_str();
  route->add_option("--waypoints", route_waypoints, "number of waypoints")
      ->check(CLI::PositiveNumber);

  uint64_t world_seed = 1;
  std::string world_out, world_map;
  double world_map_m_per_px = 0.5;
  CLI::App* world_cmd = app.add_subcommand("world", "write a generated world to a JSON file");
  world_cmd->add_option("--seed", world_seed, "world seed");
  world_cmd->add_option("--out", world_out, "world JSON file")->required();
  world_cmd->add_option("--map", world_map, "also write a top-down map PNG (+ .json georef)");
  world_cmd->add_option("--map-m-per-px", world_map_m_per_px, "map resolution")
      ->check(CLI::PositiveNumber);

  app.require_subcommand(0, 1);
  config::AddCommonOptions(app, common);

  try {
    if (!config::ParseCommandLine(app, argc, argv)) return 0;
    log::SetupLogging("erz-sim", common.log_level, common.log_format);
    if (generate->parsed()) {
      std::tie(gen.front_width_px, gen.front_height_px) = ParseSize("--front-size", gen_front);
      std::tie(gen.rear_width_px, gen.rear_height_px) = ParseSize("--rear-size", gen_rear);
      gen.out_dir = gen_out;
      gen.faults = !no_faults;
      gen.video = !no_video;
      gen.progress = !quiet;
      gen.noise = *ParseNoiseProfile(gen_noise);
      return RunGenerate(gen);
    }
    if (route->parsed()) {
      // With --world, the route runs in the very world a fleet served with that file uses.
      const nlohmann::json r =
          route_world.empty()
              ? MakeRoute(route_seed, route_rover, route_length_m, route_waypoints)
              : MakeRoute(World::Load(route_world), route_rover, route_length_m, route_waypoints);
      if (route_format == "waypoints") {
        std::string text;
        char buf[64];
        for (const nlohmann::json& w : r.at("waypoints")) {
          std::snprintf(buf, sizeof buf, "%s%.8f,%.8f", text.empty() ? "" : ";",
                        w.at("lat").get<double>(), w.at("lon").get<double>());
          text += buf;
        }
        std::cout << text << "\n";
      } else {
        std::cout << r.dump(2) << "\n";
      }
      return 0;
    }
    if (world_cmd->parsed()) {
      const World world = World::Generate(world_seed);
      world.Save(world_out);
      if (!world_map.empty()) {
        MapGeoRef georef;
        const cv::Mat img = world.MapImage(world_map_m_per_px, &georef);
        if (!cv::imwrite(world_map, img)) throw std::runtime_error("cannot write " + world_map);
        std::ofstream(world_map + ".json") << georef.ToJson().dump(2) << "\n";
      }
      std::cout << world_out << "\n";
      return 0;
    }
    return Serve(serve);
  } catch (const std::exception& e) {
    std::cerr << "erz-sim: " << e.what() << "\n";
    return 1;
  }
}
