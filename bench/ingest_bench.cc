// Ingest throughput: how fast the real `ingest` process persists realistic episode chunks that
// arrive over DDS, as frames persisted per second and MB/s, for several fleet sizes in one run,
// beside the disk's bandwidth for 1 MiB writes each synced (`dd oflag=dsync`, run by this program
// in the directory that holds ingest's data, so on the same file system).
//
// The chunks are what edge agents send: each robot's episode is recorded with the real Spool from
// a simulated rover (10 Hz teleop commands, 10 Hz GET /data answers, 10 Hz 320x180 JPEG front
// frames rendered by erz-sim), then every robot's chunks are published at once, with up to 16
// unacknowledged per robot, to build/bin/ingest on loopback, a fresh store for each fleet size.
// Afterwards the store is opened and every episode must be complete with all its frames (the
// "0 loss" of the target). scripts/bench prints ddsperf at the same payload size beside it.
//
// Sizing: rendering is what recording costs (about 1 ms a frame on one core), so every fleet
// size records the same robot-seconds in all (--robot-seconds, default 480: 4 robots x 120 s,
// 32 x 15 s, 128 x 3.75 s; about 100 MB of chunks each), not the same seconds per robot.
//
// --backends postgresql (or sqlite,postgresql: each fleet size's episodes are recorded once for
// both) stores into a private PostgreSQL server (storage/test/pg_test_server.h,
// with fsync and synchronous_commit on, as a deployment has them) through `ingest --store URI
// --blobs DIR` instead of the embedded SQLite store under `--data`.
//
// Usage: ingest_bench [--ingest PATH] [--robots 4,32,128] [--robot-seconds 480] [--source-dir DIR]
//                     [--backends sqlite,postgresql]
#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <iostream>
#include <map>
#include <random>
#include <sstream>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "common/dds.h"
#include "edge/spool.h"
#include "sim/fleet.h"
#include "sim/sdk.h"
#include "sim/world.h"
#include "pg_test_server.h"
#include "report.h"
#include "storage/blob_store.h"
#include "storage/store.h"

extern char** environ;

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

struct RobotChunks {
  std::string robot_id;
  std::string episode_id;
  std::vector<erz::edge::SealedChunk> chunks;
  int frames = 0;
};

// Records `seconds` of a simulated teleop episode for each robot into its own spool.
std::vector<RobotChunks> RecordEpisodes(const fs::path& dir, int robots, double seconds) {
  const erz::sim::World world = erz::sim::World::Generate(5);
  erz::sim::FleetOptions fo;
  fo.rovers = robots;
  fo.seed = 5;
  fo.front.width_px = 320;
  fo.front.height_px = 180;
  fo.camera_fps = 10;
  erz::sim::Fleet fleet(world, fo);
  std::vector<std::unique_ptr<erz::sim::SdkService>> sdks;
  std::vector<std::unique_ptr<erz::edge::Spool>> spools;
  std::vector<RobotChunks> out(static_cast<std::size_t>(robots));
  for (int i = 0; i < robots; ++i) {
    sdks.push_back(std::make_unique<erz::sim::SdkService>(fleet, i, erz::sim::SdkOptions{}));
    spools.push_back(std::make_unique<erz::edge::Spool>(dir / ("spool-" + std::to_string(i)),
                                                        erz::edge::SpoolOptions{1 << 20, false}));
    out[static_cast<std::size_t>(i)].robot_id = "rover-" + std::to_string(i);
    out[static_cast<std::size_t>(i)].episode_id = "bench-" + std::to_string(i);
    spools.back()->BeginEpisode(out[static_cast<std::size_t>(i)].episode_id,
                                {{"robot_id", out[static_cast<std::size_t>(i)].robot_id},
                                 {"session_id", "bench"},
                                 {"started_unix_s", fleet.UnixTime()},
                                 {"source", "teleop"}});
  }
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> turn(-0.6, 0.6);
  for (int step = 0; step * 0.1 < seconds; ++step) {
    for (int i = 0; i < robots; ++i) {
      auto& spool = *spools[static_cast<std::size_t>(i)];
      const double t = fleet.UnixTime();
      erz::http::Request req;
      req.method = "POST";
      req.path = req.target = "/control";
      const double angular = turn(rng);
      req.body = erz::http::Json{{"command", {{"linear", 0.6}, {"angular", angular}, {"lamp", 0}}}}.dump();
      sdks[static_cast<std::size_t>(i)]->Handle(req);
      spool.Append(erz::edge::RecordType::kControl, t,
                   erz::http::Json{{"session_id", "bench"}, {"seq", step}, {"sent_unix_s", t},
                                   {"applied_unix_s", t + 0.002}, {"linear", 0.6},
                                   {"angular", angular}, {"lamp", false}}
                       .dump());
      erz::http::Request data;
      data.method = "GET";
      data.path = data.target = "/data";
      spool.Append(erz::edge::RecordType::kTelemetry, t, sdks[static_cast<std::size_t>(i)]->Handle(data).body);
      spool.Append(erz::edge::RecordType::kFrame, t, fleet.Front(i).jpeg);
      ++out[static_cast<std::size_t>(i)].frames;
    }
    fleet.Step(0.1);
  }
  for (int i = 0; i < robots; ++i) {
    spools[static_cast<std::size_t>(i)]->EndEpisode();
    out[static_cast<std::size_t>(i)].chunks = spools[static_cast<std::size_t>(i)]->Pending();
  }
  return out;
}

pid_t Spawn(const std::vector<std::string>& args) {
  std::vector<char*> argv;
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, "/dev/null", O_WRONLY, 0);
  pid_t pid = 0;
  const int rc = posix_spawn(&pid, argv[0], &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) throw std::runtime_error("cannot start " + args[0]);
  return pid;
}

// What one fleet size measured.
struct Run {
  int robots = 0;
  std::size_t chunks = 0, payload_bytes = 0;
  int frames = 0;
  double wall_s = 0;
  int rejected = 0;
  std::int64_t stored_frames = 0;
  int complete_episodes = 0;
  bool ok = false;
};

// Sends the recorded `episodes` to a fresh `ingest` on `backend` (its data under `dir`) and waits
// for every ack; then checks the store holds them all.
Run Measure(const std::string& ingest, const std::string& source_dir, const std::string& backend,
            const fs::path& dir, const std::vector<RobotChunks>& episodes) {
  Run run;
  const int robots = static_cast<int>(episodes.size());
  run.robots = robots;
  fs::create_directories(dir);
  for (const auto& e : episodes) {
    run.chunks += e.chunks.size();
    run.frames += e.frames;
    for (const auto& c : e.chunks) run.payload_bytes += c.size_bytes;
  }
  std::printf("  %s: %zu chunks, %.1f MB, %d frames (mean chunk %.0f KiB)\n", backend.c_str(),
              run.chunks, run.payload_bytes / 1e6, run.frames,
              run.payload_bytes / 1024.0 / static_cast<double>(run.chunks));

  const std::string tag =
      "erz-bench-" + std::to_string(::getpid()) + "-" + std::to_string(robots) + "-" + backend;
  const std::string config = (fs::path(source_dir) / "deploy/dds/loopback.xml").string();
  ::setenv("ERZ_DDS_TAG", tag.c_str(), 1);
  erz::storage::StoreLocation location{.store = (dir / "data").string(), .blobs = {}};
  if (backend == "postgresql") {
    auto& server = erz::storage::testing::PgTestServer::Get();
    server.MakeDurable();
    location = {.store = server.NewSchemaUri(), .blobs = dir / "blobs"};
  }
  std::vector<std::string> ingest_args = {ingest, "--store", location.store};
  if (!location.blobs.empty()) {
    ingest_args.push_back("--blobs");
    ingest_args.push_back(location.blobs.string());
  }
  for (const char* a : {"--dds-config", config.c_str(), "--log-level", "warn"}) ingest_args.push_back(a);
  const pid_t pid = Spawn(ingest_args);
  {
    erz::dds::Participant participant({.config = erz::dds::CycloneUri(config, tag)});
    erz::dds::Writer<erz_fleet_EpisodeChunk> writer(participant);
    erz::dds::Reader<erz_fleet_ChunkAck> acks(participant);
    // A DDS writer per robot (its partition, as each robot's agent has one), all matched first.
    std::set<std::string> robots;
    for (const auto& e : episodes) robots.insert(e.robot_id);
    for (const std::string& robot : robots) writer.AddRobot(robot);
    if (!writer.WaitForReaders(static_cast<uint32_t>(robots.size()), std::chrono::seconds(20))) {
      std::fprintf(stderr, "ingest did not come up\n");
    } else {
      // Every robot sends with up to 16 chunks in flight, as the edge agent does.
      constexpr std::size_t kWindow = 16;
      std::vector<std::size_t> next(episodes.size(), 0), acked(episodes.size(), 0);
      std::map<std::string, std::size_t> robot_index;
      for (std::size_t r = 0; r < episodes.size(); ++r) robot_index[episodes[r].robot_id] = r;
      const auto start = Clock::now();
      std::size_t total_acked = 0;
      bool stalled = false;
      while (total_acked < run.chunks) {
        for (std::size_t r = 0; r < episodes.size(); ++r) {
          while (next[r] < episodes[r].chunks.size() && next[r] - acked[r] < kWindow) {
            const auto& c = episodes[r].chunks[next[r]++];
            std::ifstream in(c.path, std::ios::binary);
            const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
            erz::dds::Owned<erz_fleet_EpisodeChunk> s;
            erz::dds::Assign(s->robot_id, episodes[r].robot_id);
            erz::dds::Assign(s->episode_id, c.episode_id);
            s->seq = c.seq;
            s->last = c.last;
            s->total_chunks = c.last ? c.seq + 1 : 0;
            erz::dds::Assign(s->sha256, erz::storage::Sha256Hex(bytes));
            erz::dds::Assign(s->payload, std::string_view(bytes));
            writer.Write(*s);
          }
        }
        if (!acks.WaitForData(std::chrono::seconds(30))) {
          std::fprintf(stderr, "no acks for 30 s (%zu of %zu acked)\n", total_acked, run.chunks);
          stalled = true;
          break;
        }
        for (const auto& a : acks.Take(256)) {
          if (!a.info.valid_data) continue;
          auto it = robot_index.find(a->robot_id);
          if (it == robot_index.end()) continue;
          if (a->status == erz_fleet_CHUNK_REJECTED) ++run.rejected;
          ++acked[it->second];
          ++total_acked;
        }
      }
      run.wall_s = std::chrono::duration<double>(Clock::now() - start).count();
      run.ok = !stalled;
    }
  }
  ::kill(pid, SIGTERM);
  ::waitpid(pid, nullptr, 0);
  // 0 loss: every episode complete, with every frame, as a reader of the store finds them.
  if (run.ok) {
    auto store = erz::storage::OpenStore(location);
    for (const auto& e : episodes) {
      const auto stored = store->GetEpisode(e.episode_id);
      if (!stored) continue;
      if (stored->status == "complete") ++run.complete_episodes;
      run.stored_frames += static_cast<std::int64_t>(store->ReadFrames(stored->id).size());
    }
  }
  std::printf("  ingest: %zu chunks in %.2f s = %.1f chunks/s, %.1f MB/s, %.0f frames persisted/s "
              "(%d rejected; stored: %d of %d episodes complete, %lld of %d frames)\n",
              run.chunks, run.wall_s, run.chunks / run.wall_s, run.payload_bytes / 1e6 / run.wall_s,
              run.frames / run.wall_s, run.rejected, run.complete_episodes, robots,
              static_cast<long long>(run.stored_frames), run.frames);
  std::fflush(stdout);
  fs::remove_all(dir);
  return run;
}

std::vector<std::string> Split(const std::string& text) {
  std::vector<std::string> items;
  std::stringstream in(text);
  for (std::string item; std::getline(in, item, ',');) items.push_back(item);
  return items;
}

// `dd if=/dev/zero of=DIR/dd bs=1M count=256 oflag=dsync`, timed: the file system's bandwidth
// for 1 MiB writes each synced. Returns MB/s, or 0 when dd failed.
double DdDsyncMbps(const fs::path& dir) {
  const fs::path out = dir / "dd.bin";
  const auto start = Clock::now();
  const pid_t pid = Spawn({"/usr/bin/dd", "if=/dev/zero", "of=" + out.string(), "bs=1M", "count=256",
                           "oflag=dsync", "status=none"});
  int status = 0;
  ::waitpid(pid, &status, 0);
  const double wall_s = std::chrono::duration<double>(Clock::now() - start).count();
  std::error_code ec;
  fs::remove(out, ec);
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) return 0;
  return 256.0 * 1048576 / 1e6 / wall_s;
}

std::vector<int> ParseCounts(const std::string& text) {
  std::vector<int> counts;
  for (const std::string& item : Split(text)) {
    const int n = std::stoi(item);
    if (n < 1) throw std::invalid_argument("--robots: counts must be at least 1, got " + item);
    counts.push_back(n);
  }
  if (counts.empty()) throw std::invalid_argument("--robots: no count given");
  return counts;
}

}  // namespace

int main(int argc, char** argv) {
  std::string ingest = "build/bin/ingest";
  std::string source_dir = ".";
  std::string robots_arg = "4,32,128";
  double robot_seconds = 480;
  std::string backends_arg = "sqlite";
  std::string command = "ingest_bench";
  for (int i = 1; i < argc; ++i) command += std::string(" ") + argv[i];
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string flag = argv[i], value = argv[i + 1];
    if (flag == "--ingest") ingest = value;
    else if (flag == "--robots") robots_arg = value;
    else if (flag == "--robot-seconds") robot_seconds = std::stod(value);
    else if (flag == "--source-dir") source_dir = value;
    else if (flag == "--backends") backends_arg = value;
    else {
      std::cerr << "unknown flag " << flag << "\n";
      return 2;
    }
  }
  const std::vector<std::string> backends = Split(backends_arg);
  for (const std::string& b : backends) {
    if (b != "sqlite" && b != "postgresql") {
      std::cerr << "--backends: each must be sqlite or postgresql, got '" << b << "'\n";
      return 2;
    }
  }
  std::vector<int> counts;
  try {
    counts = ParseCounts(robots_arg);
  } catch (const std::exception& e) {
    std::cerr << e.what() << "\n";
    return 2;
  }
  const fs::path dir = fs::temp_directory_path() / ("erz_ingest_bench_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  std::printf("backends: %s; %.0f robot-seconds per fleet size\n", backends_arg.c_str(), robot_seconds);
  std::vector<std::pair<std::string, Run>> runs;
  for (int robots : counts) {
    const double seconds = robot_seconds / robots;
    const fs::path spools = dir / ("spools-" + std::to_string(robots));
    std::printf("%d robots: recording %d episodes of %.2f s (10 Hz control, telemetry and 320x180 frames)...\n",
                robots, robots, seconds);
    std::fflush(stdout);
    const auto record_start = Clock::now();
    const auto episodes = RecordEpisodes(spools, robots, seconds);
    std::printf("  recorded in %.1f s\n", std::chrono::duration<double>(Clock::now() - record_start).count());
    for (const std::string& backend : backends) {
      runs.emplace_back(backend, Measure(ingest, source_dir, backend,
                                         dir / ("data-" + std::to_string(robots) + "-" + backend), episodes));
    }
    fs::remove_all(spools);
  }
  const double dd_mbps = DdDsyncMbps(dir);
  fs::remove_all(dir);
  std::printf("dd oflag=dsync, 1 MiB writes, in %s: %.1f MB/s\n", dir.parent_path().c_str(), dd_mbps);
  std::printf("%-11s %-8s %10s %10s %12s %10s %s\n", "backend", "robots", "MB/s", "frames/s", "x dd dsync",
              "rejected", "stored");
  int rc = 0;
  for (const auto& [backend, r] : runs) {
    const double mbps = r.wall_s > 0 ? r.payload_bytes / 1e6 / r.wall_s : 0;
    const double fps = r.wall_s > 0 ? r.frames / r.wall_s : 0;
    const bool lossless = r.ok && r.rejected == 0 && r.complete_episodes == r.robots &&
                          r.stored_frames == r.frames;
    if (!lossless) rc = 1;
    std::printf("%-11s %-8d %10.1f %10.0f %12.2f %10d %s\n", backend.c_str(), r.robots, mbps, fps,
                dd_mbps > 0 ? mbps / dd_mbps : 0.0, r.rejected, lossless ? "all" : "LOSS");
    const std::string what = "ingest over DDS (" + backend + "), " + std::to_string(r.robots) + " robots";
    erz::bench::AddReportRow({.path = what + ": MB/s",
                              .value = mbps,
                              .unit = "MB/s",
                              .anchor = "dd oflag=dsync, 1 MiB writes, same file system",
                              .anchor_value = dd_mbps,
                              .target = ">= 50 % of the dsync bandwidth, 0 loss",
                              .command = command});
    erz::bench::AddReportRow({.path = what + ": frames/s",
                              .value = fps,
                              .unit = "frames/s",
                              .anchor = "",
                              .anchor_value = std::nullopt,
                              .target = lossless ? "0 loss: every frame stored" : "LOSS: frames missing",
                              .command = command});
  }
  erz::bench::AddReportRow({.path = "disk: dd oflag=dsync, 1 MiB writes",
                            .value = dd_mbps,
                            .unit = "MB/s",
                            .anchor = "",
                            .anchor_value = std::nullopt,
                            .target = "-",
                            .command = command});
  return rc;
}
