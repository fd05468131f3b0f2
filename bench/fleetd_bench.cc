// fleetd under load, on this machine (figures, not a test):
//   api     GET /api/v1/robots with --rovers robots' RobotState arriving at 10 Hz over DDS:
//           requests/s and latency p50/p99 from --clients keep-alive clients for --seconds;
//   ws      WebSocket fan-out: --ws-clients sockets, each subscribed to the robots' state and one
//           robot's camera; --ws-rovers robots publish RobotState and a front CameraFrame (a
//           JPEG-sized payload) at 10 Hz: state messages and frames delivered per second per
//           client, and a frame's age at delivery (receive time - capture time) p50/p99;
//   teleop  the gamer's command to the SDK: real erz-sim, edge-agent, ingest and fleetd
//           processes on loopback; a WebSocket client drives at 10 Hz with its own send times,
//           and the agent's recorded apply times (the episode's control samples, once ingest
//           stored it) give sent -> applied p50/p99.
// api and ws run fleetd in this process (one HTTP thread per --threads) on loopback DDS with a
// discovery Tag of their own.
//
// Usage: fleetd_bench [--part api|ws|teleop|all] [--seconds S] [--rovers N] [--clients N]
//                     [--ws-clients N] [--ws-rovers N] [--threads N] [--bin DIR]
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "auth/auth.h"
#include "common/child_process.h"
#include "common/clock.h"
#include "common/dds.h"
#include "common/http.h"
#include "fleetd/fleetd.h"
#include "storage/store.h"

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using Json = nlohmann::json;
using namespace std::chrono_literals;

double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  const std::size_t i = std::min(v.size() - 1, static_cast<std::size_t>(p / 100.0 * v.size()));
  return v[i];
}

std::string Tag() {
  return "bench-fleetd-" + std::to_string(::getpid()) + "-" +
         std::to_string(std::random_device{}() % 100000);
}

std::string LoopbackDds(const std::string& tag) {
  return "<CycloneDDS><Domain Id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/>"
         "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
         "<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>100"
         "</MaxAutoParticipantIndex><Peers><Peer Address=\"127.0.0.1\"/></Peers><Tag>" +
         tag + "</Tag></Discovery></Domain></CycloneDDS>";
}

// fleetd in this process with an admin API token, and a publisher of robots on its domain.
struct InProcess {
  fs::path dir;
  std::string token;
  std::unique_ptr<erz::fleetd::Fleetd> fleetd;
  std::unique_ptr<erz::dds::Participant> participant;  // joins fleetd's domain (no config)
  std::atomic<bool> stop{false};
  std::thread publisher;

  InProcess(int threads) {
    dir = fs::temp_directory_path() / ("erz_fleetd_bench_" + std::to_string(::getpid()));
    fs::remove_all(dir);
    {
      auto store = erz::storage::OpenStore(dir);
      erz::auth::Authenticator authn(*store);
      token = authn.CreateApiToken("bench", erz::auth::Role::kAdmin, std::nullopt);
    }
    erz::fleetd::FleetdOptions o;
    o.data_dir = dir;
    o.dds_config = LoopbackDds(Tag());
    o.http_threads = threads;
    fleetd = std::make_unique<erz::fleetd::Fleetd>(o);
    fleetd->Start();
    participant = std::make_unique<erz::dds::Participant>();
  }
  ~InProcess() {
    stop = true;
    if (publisher.joinable()) publisher.join();
    fleetd.reset();
    fs::remove_all(dir);
  }

  // RobotState of `rovers` robots at 10 Hz, and (frame_bytes > 0) a front frame of each.
  void Publish(int rovers, std::size_t frame_bytes) {
    publisher = std::thread([this, rovers, frame_bytes] {
      erz::dds::Writer<erz_fleet_RobotState> states(*participant);
      std::optional<erz::dds::Writer<erz_fleet_CameraFrame>> frames;
      if (frame_bytes > 0) frames.emplace(*participant);
      std::string jpeg(frame_bytes, 'j');
      if (jpeg.size() >= 2) jpeg[0] = '\xff', jpeg[1] = '\xd8';
      std::uint32_t seq = 0;
      auto next = Clock::now();
      while (!stop) {
        for (int i = 0; i < rovers; ++i) {
          erz::dds::Owned<erz_fleet_RobotState> s;
          const std::string id = "rover-" + std::to_string(i);
          erz::dds::Assign(s->robot_id, id);
          s->t_unix_s = erz::NowUnixS();
          s->lat_deg = 51.5 + i * 1e-4;
          s->lon_deg = -0.16;
          s->battery_pct = 80;
          s->fix = erz_fleet_FIX_GPS;
          states.Write(*s);
          if (frames) {
            erz::dds::Owned<erz_fleet_CameraFrame> f;
            erz::dds::Assign(f->robot_id, id);
            f->camera = erz_fleet_CAMERA_FRONT;
            f->t_unix_s = erz::NowUnixS();
            f->seq = seq;
            f->width = 320;
            f->height = 180;
            erz::dds::Assign(f->jpeg, std::string_view(jpeg));
            frames->Write(*f);
          }
        }
        ++seq;
        next += 100ms;
        std::this_thread::sleep_until(next);
      }
    });
  }

  std::string url() const { return "http://127.0.0.1:" + std::to_string(fleetd->port()); }
};

void Api(int rovers, int clients, double seconds, int threads) {
  InProcess f(threads);
  f.Publish(rovers, 0);
  // Wait until fleetd lists every robot.
  {
    erz::http::Client c(f.url());
    const auto deadline = Clock::now() + 20s;
    while (Clock::now() < deadline) {
      const auto r = c.Get("/api/v1/robots", {{"Authorization", "Bearer " + f.token}});
      if (r.status == 200 && Json::parse(r.body).size() == static_cast<std::size_t>(rovers)) break;
      std::this_thread::sleep_for(100ms);
    }
  }
  std::mutex mu;
  std::vector<double> latencies_ms;
  std::atomic<long> errors{0};
  std::size_t body_bytes = 0;
  std::vector<std::thread> workers;
  const auto end = Clock::now() + std::chrono::duration<double>(seconds);
  for (int i = 0; i < clients; ++i) {
    workers.emplace_back([&] {
      erz::http::Client c(f.url());
      std::vector<double> mine;
      std::size_t bytes = 0;
      while (Clock::now() < end) {
        const auto t0 = Clock::now();
        const auto r = c.Get("/api/v1/robots", {{"Authorization", "Bearer " + f.token}});
        mine.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
        if (r.status != 200) ++errors;
        bytes = r.body.size();
      }
      std::lock_guard lock(mu);
      latencies_ms.insert(latencies_ms.end(), mine.begin(), mine.end());
      body_bytes = bytes;
    });
  }
  for (auto& w : workers) w.join();
  std::printf(
      "api: GET /api/v1/robots, %d robots at 10 Hz, %d clients, %d HTTP threads, %.0f s: "
      "%.0f requests/s, latency p50 %.2f ms, p99 %.2f ms, %ld errors, %zu bytes per answer\n",
      rovers, clients, threads, seconds, latencies_ms.size() / seconds,
      Percentile(latencies_ms, 50), Percentile(latencies_ms, 99), errors.load(), body_bytes);
}

void Ws(int ws_clients, int rovers, double seconds, int threads, std::size_t frame_bytes) {
  InProcess f(threads);
  f.Publish(rovers, frame_bytes);
  const std::uint16_t port = f.fleetd->port();
  std::mutex mu;
  std::vector<double> ages_ms;
  std::atomic<long> frames{0}, states{0}, closed{0};
  std::vector<std::thread> clients;
  std::atomic<int> ready{0};
  const auto start_by = Clock::now() + 10s;
  for (int i = 0; i < ws_clients; ++i) {
    clients.emplace_back([&, i] {
      try {
        erz::http::WebSocketClient ws;
        ws.Connect("127.0.0.1", port, "/api/v1/ws?token=" + f.token);
        ws.SendText(Json{{"type", "subscribe"},
                         {"topics", {"robots", "camera:rover-" + std::to_string(i % rovers)}}}
                        .dump());
        ++ready;
        while (ready < ws_clients && Clock::now() < start_by) std::this_thread::sleep_for(5ms);
        const auto end = Clock::now() + std::chrono::duration<double>(seconds);
        std::vector<double> mine;
        long my_frames = 0, my_states = 0;
        while (Clock::now() < end) {
          const auto m = ws.Read(100ms);
          if (!m) continue;
          if (m->binary) {
            const std::size_t n = (static_cast<unsigned char>(m->data[0]) << 8) |
                                  static_cast<unsigned char>(m->data[1]);
            const Json h = Json::parse(m->data.substr(2, n));
            mine.push_back((erz::NowUnixS() - h["t_unix_s"].get<double>()) * 1000);
            ++my_frames;
          } else if (m->data.compare(0, 17, "{\"robots\":") == 0 ||
                     m->data.find("\"type\":\"robots\"") != std::string::npos) {
            ++my_states;
          }
        }
        frames += my_frames;
        states += my_states;
        std::lock_guard lock(mu);
        ages_ms.insert(ages_ms.end(), mine.begin(), mine.end());
      } catch (const std::exception& e) {
        ++closed;
        std::fprintf(stderr, "ws client %d: %s\n", i, e.what());
      }
    });
  }
  for (auto& c : clients) c.join();
  std::printf(
      "ws: %d clients x (robots state + 1 camera), %d robots publishing state and %zu-byte "
      "frames at 10 Hz, %d HTTP threads, %.0f s: %.1f frames/s and %.1f state messages/s per "
      "client (%.0f frames/s in all), frame age at delivery p50 %.1f ms, p99 %.1f ms, %ld "
      "clients dropped\n",
      ws_clients, rovers, frame_bytes, threads, seconds, frames / seconds / ws_clients,
      states / seconds / ws_clients, frames / seconds, Percentile(ages_ms, 50),
      Percentile(ages_ms, 99), closed.load());
}

void Teleop(const std::string& bin, double seconds) {
  const std::string tag = Tag();
  const fs::path dir = fs::temp_directory_path() / tag;
  fs::create_directories(dir);
  const std::string dds = (fs::path(ERZ_SOURCE_DIR) / "deploy" / "dds" / "loopback.xml").string();
  erz::ChildOptions o;
  o.env = {{"ERZ_DDS_TAG", tag}};
  o.unset_env = {"CYCLONEDDS_URI"};
  o.capture_stdout = true;
  o.log_file = dir / "log";
  std::ofstream(dir / "pw") << "bench password 123\n";
  erz::ChildProcess add({bin + "/fleetctl", "--data", (dir / "data").string(), "users", "add",
                         "gus", "--role", "gamer", "--password-file", (dir / "pw").string()},
                        o);
  if (add.WaitExit(60s) != 0) throw std::runtime_error("fleetctl users add failed");
  erz::ChildProcess ingest({bin + "/ingest", "--data", (dir / "data").string(), "--dds-config",
                            dds, "--log-level", "warn"},
                           o);
  erz::ChildProcess sim({bin + "/erz-sim", "--rovers", "1", "--http-port-base", "0", "--seed",
                         "4", "--front-size", "320x180", "--log-level", "warn"},
                        o);
  std::string out;
  if (!sim.WaitForLine("erz-sim ready", 30s, &out)) throw std::runtime_error("erz-sim: " + out);
  const auto at = out.find("http://127.0.0.1:");
  const std::string sdk = out.substr(at, out.find_first_of(" \n", at) - at);
  erz::ChildProcess agent({bin + "/edge-agent", "--robot-id", "rover-0", "--sdk-url", sdk,
                           "--spool", (dir / "spool").string(), "--dds-config", dds,
                           "--log-level", "warn"},
                          o);
  if (!agent.WaitForLine("edge-agent ready", 30s, &out)) throw std::runtime_error("agent");
  erz::ChildProcess fleetd({bin + "/fleetd", "--data", (dir / "data").string(), "--port", "0",
                            "--dds-config", dds, "--log-level", "warn"},
                           o);
  if (!fleetd.WaitForLine("fleetd ready on port ", 30s, &out)) throw std::runtime_error("fleetd");
  const int port = std::stoi(out.substr(out.find("fleetd ready on port ") + 21));
  erz::http::Client api("http://127.0.0.1:" + std::to_string(port));
  const std::string token =
      api.Post("/api/v1/login", {{"username", "gus"}, {"password", "bench password 123"}})
          .JsonBody()["token"];
  const std::map<std::string, std::string> bearer = {{"Authorization", "Bearer " + token}};
  std::string session;
  for (const auto deadline = Clock::now() + 20s; session.empty() && Clock::now() < deadline;) {
    const auto r = api.Post("/api/v1/teleop/sessions", {{"robot", "rover-0"}}, bearer);
    if (r.status == 201) session = r.JsonBody()["id"];
    std::this_thread::sleep_for(200ms);  // until fleetd hears the rover
  }
  if (session.empty()) throw std::runtime_error("no teleop session");
  erz::http::WebSocketClient ws;
  ws.Connect("127.0.0.1", static_cast<std::uint16_t>(port), "/api/v1/ws?token=" + token);
  const auto end = Clock::now() + std::chrono::duration<double>(seconds);
  auto next = Clock::now();
  int sent = 0;
  while (Clock::now() < end) {
    // Alternate turning left and right so the rover stays near where it started.
    const double angular = (sent / 20) % 2 ? 0.4 : -0.4;
    ws.SendText(Json{{"type", "teleop"},
                     {"session", session},
                     {"linear", 0.3},
                     {"angular", angular},
                     {"sent_unix_s", erz::NowUnixS()}}
                    .dump());
    ++sent;
    while (ws.Read(0ms)) {
    }
    next += 100ms;
    std::this_thread::sleep_until(next);
  }
  ws.Close();
  // The agent seals the episode after its silence timeout; ingest stores it.
  std::vector<double> lat_ms;
  for (const auto deadline = Clock::now() + 60s; lat_ms.empty() && Clock::now() < deadline;) {
    std::this_thread::sleep_for(500ms);
    auto store = erz::storage::OpenStore(dir / "data");
    for (const auto& e : store->ListEpisodes()) {
      if (e.source != "teleop" || e.status != "complete") continue;
      // The agent records every 10 Hz tick, repeating the latest command: a command's latency
      // is to its first application.
      std::map<double, double> first_applied;  // by sent time
      for (const auto& c : store->ReadControl(e.id)) {
        if (!std::isfinite(c.sent_unix_s) || !std::isfinite(c.applied_unix_s)) continue;
        auto [it, fresh] = first_applied.emplace(c.sent_unix_s, c.applied_unix_s);
        if (!fresh) it->second = std::min(it->second, c.applied_unix_s);
      }
      for (const auto& [sent_s, applied_s] : first_applied)
        lat_ms.push_back((applied_s - sent_s) * 1000);
    }
  }
  std::printf(
      "teleop: %d commands at 10 Hz over the WebSocket -> fleetd -> DDS -> edge-agent -> SDK "
      "(erz-sim) on loopback: %zu applied, sent -> first applied p50 %.1f ms, p99 %.1f ms\n",
      sent, lat_ms.size(), Percentile(lat_ms, 50), Percentile(lat_ms, 99));
  fleetd.Terminate(10s);
  agent.Terminate(10s);
  sim.Terminate(10s);
  ingest.Terminate(10s);
  fs::remove_all(dir);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"fleetd_bench: fleetd's API and WebSocket under load, and teleop latency"};
  std::string part = "all", bin = ERZ_BIN_DIR;
  double seconds = 10;
  int rovers = 100, clients = 8, ws_clients = 50, ws_rovers = 20, threads = 2;
  std::size_t frame_bytes = 20000;
  app.add_option("--part", part)->check(CLI::IsMember({"api", "ws", "teleop", "all"}));
  app.add_option("--seconds", seconds)->check(CLI::PositiveNumber);
  app.add_option("--rovers", rovers, "robots for the api part")->check(CLI::Range(1, 1000));
  app.add_option("--clients", clients, "HTTP clients for the api part")->check(CLI::Range(1, 256));
  app.add_option("--ws-clients", ws_clients)->check(CLI::Range(1, 1000));
  app.add_option("--ws-rovers", ws_rovers)->check(CLI::Range(1, 1000));
  app.add_option("--frame-bytes", frame_bytes)->check(CLI::Range(2, 1 << 20));
  app.add_option("--threads", threads, "fleetd's HTTP threads")->check(CLI::Range(1, 64));
  app.add_option("--bin", bin, "where the programs are (teleop part)");
  CLI11_PARSE(app, argc, argv);
  try {
    if (part == "api" || part == "all") Api(rovers, clients, seconds, threads);
    if (part == "ws" || part == "all") Ws(ws_clients, ws_rovers, seconds, threads, frame_bytes);
    if (part == "teleop" || part == "all") Teleop(bin, seconds);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "fleetd_bench: %s\n", e.what());
    return 1;
  }
  return 0;
}
