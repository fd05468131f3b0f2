// Ingest throughput: how fast the real `ingest` process persists realistic episode chunks that
// arrive over DDS, as frames persisted per second and MB/s.
//
// The chunks are what edge agents send: each robot's episode is recorded with the real Spool from
// a simulated rover (10 Hz teleop commands, 10 Hz GET /data answers, 10 Hz 320x180 JPEG front
// frames rendered by erz-sim), then every robot's chunks are published at once, with up to 16
// unacknowledged per robot, to build/bin/ingest on loopback. scripts/bench prints ddsperf at the
// same payload size and the disk's fdatasync bandwidth beside it.
//
// --backend postgresql stores into a private PostgreSQL server (storage/test/pg_test_server.h,
// with fsync and synchronous_commit on, as a deployment has them) through `ingest --store URI
// --blobs DIR` instead of the embedded SQLite store under `--data`.
//
// Usage: ingest_bench [--ingest PATH] [--robots 4] [--seconds 120] [--source-dir DIR]
//                     [--backend sqlite|postgresql]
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
#include <string>
#include <thread>
#include <vector>

#include "common/dds.h"
#include "edge/spool.h"
#include "sim/fleet.h"
#include "sim/sdk.h"
#include "sim/world.h"
#include "pg_test_server.h"
#include "storage/blob_store.h"

extern char** environ;

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

struct RobotChunks {
  std::string robot_id;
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
    spools.back()->BeginEpisode("bench-" + std::to_string(i),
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

}  // namespace

int main(int argc, char** argv) {
  std::string ingest = "build/bin/ingest";
  std::string source_dir = ".";
  int robots = 4;
  double seconds = 120;
  std::string backend = "sqlite";
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string flag = argv[i], value = argv[i + 1];
    if (flag == "--ingest") ingest = value;
    else if (flag == "--robots") robots = std::stoi(value);
    else if (flag == "--seconds") seconds = std::stod(value);
    else if (flag == "--source-dir") source_dir = value;
    else if (flag == "--backend") backend = value;
    else {
      std::cerr << "unknown flag " << flag << "\n";
      return 2;
    }
  }
  if (backend != "sqlite" && backend != "postgresql") {
    std::cerr << "--backend must be sqlite or postgresql, got " << backend << "\n";
    return 2;
  }
  const fs::path dir = fs::temp_directory_path() / ("erz_ingest_bench_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  std::printf("recording %d episodes of %.0f s (10 Hz control, telemetry and 320x180 frames)...\n", robots, seconds);
  std::fflush(stdout);
  const auto episodes = RecordEpisodes(dir, robots, seconds);
  std::size_t chunk_count = 0, payload_bytes = 0;
  int frames = 0;
  for (const auto& e : episodes) {
    chunk_count += e.chunks.size();
    frames += e.frames;
    for (const auto& c : e.chunks) payload_bytes += c.size_bytes;
  }
  std::printf("%zu chunks, %.1f MB, %d frames (mean chunk %.0f KiB)\n", chunk_count, payload_bytes / 1e6,
              frames, payload_bytes / 1024.0 / static_cast<double>(chunk_count));

  const std::string tag = "erz-bench-" + std::to_string(::getpid());
  const std::string config = (fs::path(source_dir) / "deploy/dds/loopback.xml").string();
  ::setenv("ERZ_DDS_TAG", tag.c_str(), 1);
  std::vector<std::string> store_args = {"--data", (dir / "data").string()};
  if (backend == "postgresql") {
    auto& server = erz::storage::testing::PgTestServer::Get();
    server.MakeDurable();
    store_args = {"--store", server.NewSchemaUri(), "--blobs", (dir / "blobs").string()};
  }
  std::vector<std::string> ingest_args = {ingest};
  ingest_args.insert(ingest_args.end(), store_args.begin(), store_args.end());
  for (const char* a : {"--dds-config", config.c_str(), "--log-level", "warn"}) ingest_args.push_back(a);
  std::printf("backend: %s\n", backend.c_str());
  const pid_t pid = Spawn(ingest_args);

  int rc = 0;
  {
    erz::dds::Participant participant({.config = erz::dds::CycloneUri(config, tag)});
    erz::dds::Writer<erz_fleet_EpisodeChunk> writer(participant);
    erz::dds::Reader<erz_fleet_ChunkAck> acks(participant);
    if (!writer.WaitForReaders(1, std::chrono::seconds(20))) {
      std::fprintf(stderr, "ingest did not come up\n");
      rc = 1;
    } else {
      // Every robot sends with up to 16 chunks in flight, as the edge agent does.
      constexpr std::size_t kWindow = 16;
      std::vector<std::size_t> next(episodes.size(), 0), acked(episodes.size(), 0);
      std::map<std::string, std::size_t> robot_index;
      for (std::size_t r = 0; r < episodes.size(); ++r) robot_index[episodes[r].robot_id] = r;
      const auto start = Clock::now();
      std::size_t total_acked = 0;
      int rejected = 0;
      while (total_acked < chunk_count) {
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
          std::fprintf(stderr, "no acks for 30 s (%zu of %zu acked)\n", total_acked, chunk_count);
          rc = 1;
          break;
        }
        for (const auto& a : acks.Take(256)) {
          if (!a.info.valid_data) continue;
          auto it = robot_index.find(a->robot_id);
          if (it == robot_index.end()) continue;
          if (a->status == erz_fleet_CHUNK_REJECTED) ++rejected;
          ++acked[it->second];
          ++total_acked;
        }
      }
      const double wall_s = std::chrono::duration<double>(Clock::now() - start).count();
      std::printf("ingest: %zu chunks in %.2f s = %.1f chunks/s, %.1f MB/s, %.0f frames persisted/s (%d rejected)\n",
                  chunk_count, wall_s, chunk_count / wall_s, payload_bytes / 1e6 / wall_s, frames / wall_s, rejected);
      std::printf("        = %.0fx the data rate of one rover recording at 10 Hz\n", frames / wall_s / 10.0);
    }
  }
  ::kill(pid, SIGTERM);
  ::waitpid(pid, nullptr, 0);
  fs::remove_all(dir);
  return rc;
}
