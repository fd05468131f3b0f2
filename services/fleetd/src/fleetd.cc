// fleetd: the control plane's HTTP API (fleetd/fleetd.h). The routes are one table (router.h)
// checked against proto/fleetd-openapi.json; bodies are read strictly (body.h); who drives
// which rover is the TeleopBook's (teleop_book.h). Two threads besides the HTTP loop: the DDS
// thread keeps the latest RobotState, camera frame and MissionStatus of every robot (and
// records mission reports in the Store), the tick thread runs the teleop dead-man.
#include "fleetd/fleetd.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <filesystem>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <stdexcept>
#include <thread>
#include <vector>

#include "auth/auth.h"
#include "body.h"
#include "common/clock.h"
#include "common/dds.h"
#include "common/files.h"
#include "common/http.h"
#include "common/metrics.h"
#include "openapi.h"
#include "pipeline/stages.h"
#include "router.h"
#include "storage/records_json.h"
#include "storage/store.h"
#include "teleop_book.h"

namespace erz::fleetd {
namespace {

using http::Json;
using http::Request;
using http::Response;

constexpr std::size_t kMaxUsernameChars = 64;
constexpr std::size_t kMaxWaypoints = 200;
// A robot not heard for this long is shown offline and gets no new mission or teleop session.
constexpr double kOfflineAfterS = 5;
constexpr std::string_view kSocketPath = "/api/v1/ws";

Json Num(double v) { return std::isfinite(v) ? Json(v) : Json(nullptr); }

// The server's TLS files, when both are given; one without the other is refused.
std::optional<http::ServerOptions::Tls> TlsOf(const FleetdOptions& o) {
  if (o.tls_cert_file.empty() && o.tls_key_file.empty()) return std::nullopt;
  if (o.tls_cert_file.empty() || o.tls_key_file.empty()) {
    throw std::invalid_argument("fleetd: TLS needs both a certificate file and a key file");
  }
  return http::ServerOptions::Tls{.cert_file = o.tls_cert_file, .key_file = o.tls_key_file};
}

Json RobotStateJson(const erz_fleet_RobotState& s) {
  Json issues = Json::array();
  for (std::uint32_t i = 0; i < s.issues._length; ++i)
    issues.push_back(dds::View(s.issues._buffer[i]));
  return {{"t_unix_s", Num(s.t_unix_s)},
          {"lat", Num(s.lat_deg)},
          {"lon", Num(s.lon_deg)},
          {"fix", dds::ToString(s.fix)},
          {"heading_rad", Num(s.heading_rad)},
          {"battery_pct", Num(s.battery_pct)},
          {"speed_mps", Num(s.speed_mps)},
          {"mode", dds::ToString(s.mode)},
          {"mission_id", dds::View(s.mission_id)},
          {"model_version", dds::View(s.model_version)},
          {"issues", issues},
          // The agent's measure of its latest teleop command: sent -> applied at the SDK.
          {"teleop_latency_s",
           s.teleop_latency_s > 0 && std::isfinite(s.teleop_latency_s) ? Json(s.teleop_latency_s)
                                                                       : Json(nullptr)},
          // The latest command the SDK accepted, beside speed_mps (commands vs applied).
          {"command",
           {{"linear", std::isfinite(s.cmd_linear) ? s.cmd_linear : 0.0},
            {"angular", std::isfinite(s.cmd_angular) ? s.cmd_angular : 0.0}}}};
}

// The Store's name for a MissionStatus state.
std::string MissionStateName(erz_fleet_MissionState s) {
  switch (s) {
    case erz_fleet_MISSION_QUEUED: return "queued";
    case erz_fleet_MISSION_UNDERWAY: return "underway";
    case erz_fleet_MISSION_COMPLETED: return "completed";
    case erz_fleet_MISSION_FAILED: return "failed";
    case erz_fleet_MISSION_CANCELED: return "canceled";
  }
  return "failed";
}

bool Final(const std::string& state) {
  return state == "completed" || state == "failed" || state == "canceled";
}

Json MissionJson(const storage::Mission& m) {
  return {{"id", m.id},
          {"robot", m.robot_id},
          {"waypoints", m.waypoints},
          {"dispatched_by", m.dispatched_by},
          {"created_unix_s", m.created_unix_s},
          {"state", m.state},
          {"message", m.message},
          {"policy", m.policy},
          {"waypoint_index", m.waypoint_index},
          {"progress", m.progress},
          {"distance_left_m", Num(m.distance_left_m)},
          {"updated_unix_s", Num(m.updated_unix_s)}};
}

// The Store's name for a GameStatus state.
std::string GameStateName(erz_fleet_GameState s) {
  switch (s) {
    case erz_fleet_GAME_STARTING: return "starting";
    case erz_fleet_GAME_PLAYING: return "playing";
    case erz_fleet_GAME_WON: return "won";
    case erz_fleet_GAME_ENDED: return "ended";
    case erz_fleet_GAME_FAILED: return "failed";
  }
  return "failed";
}

bool GameFinal(const std::string& state) {
  return state == "won" || state == "ended" || state == "failed";
}

// 100 points per checkpoint, and for a won game the seconds left of ten minutes.
double GameScore(std::int64_t reached, bool won, double duration_s) {
  return 100.0 * static_cast<double>(reached) + (won ? std::max(0.0, 600.0 - duration_s) : 0.0);
}

Json GameJson(const storage::Game& g) {
  return {{"id", g.id},
          {"robot", g.robot_id},
          {"player", g.player},
          {"state", g.state},
          {"checkpoints", g.checkpoints},
          {"total", g.total},
          {"reached", g.reached},
          {"duration_s", g.duration_s},
          {"score", g.score},
          {"message", g.message},
          {"created_unix_s", g.created_unix_s}};
}

Json TeleopJson(const TeleopSession& s, double now_s, double max_session_s) {
  return {{"id", s.id},
          {"robot", s.robot},
          {"driver", s.driver},
          {"age_s", now_s - s.began_s},
          {"max_session_s", max_session_s},
          {"commands", s.seq}};
}

// "?limit=N" within [1, max] (default `fallback`); BadRequest otherwise.
int LimitParam(const Request& req, int fallback, int max) {
  const auto it = req.query.find("limit");
  if (it == req.query.end()) return fallback;
  try {
    std::size_t used = 0;
    const int v = std::stoi(it->second, &used);
    if (used == it->second.size() && v >= 1 && v <= max) return v;
  } catch (const std::exception&) {
  }
  throw http::BadRequest("'limit' must be an integer within [1, " + std::to_string(max) + "]");
}

std::string NewId(const char* prefix) { return prefix + auth::NewToken().substr(0, 16); }

// The content type of a web file, by its extension.
std::string ContentType(const std::filesystem::path& p) {
  static const std::map<std::string, std::string> kTypes = {
      {".html", "text/html; charset=utf-8"}, {".js", "text/javascript; charset=utf-8"},
      {".mjs", "text/javascript; charset=utf-8"}, {".css", "text/css; charset=utf-8"},
      {".json", "application/json"}, {".svg", "image/svg+xml"}, {".png", "image/png"},
      {".jpg", "image/jpeg"}, {".ico", "image/x-icon"}, {".map", "application/json"},
      {".txt", "text/plain; charset=utf-8"}, {".woff2", "font/woff2"}};
  const auto it = kTypes.find(p.extension().string());
  return it == kTypes.end() ? "application/octet-stream" : it->second;
}

}  // namespace

struct Fleetd::Impl {
  explicit Impl(FleetdOptions o)
      : options(std::move(o)),
        clock(options.clock ? options.clock : MakeRealClock()),
        store(storage::OpenStore(storage::StoreLocationFromFlags(
            options.data_dir.string(), options.store, options.blobs_dir.string()))),
        authn(*store, auth::AuthenticatorOptions{.session_ttl_s = options.session_ttl_s}),
        participant(dds::ParticipantOptions{0, options.dds_config}),
        robot_states(participant),
        camera_frames(participant),
        mission_statuses(participant),
        mission_commands(participant),
        teleop_commands(participant),
        game_commands(participant),
        game_statuses(participant),
        model_releases(participant),
        teleop(TeleopOptions{.deadman_s = options.teleop_deadman_s,
                             .max_session_s = options.teleop_max_session_s}),
        router([this](const std::string& token) { return authn.Authenticate(token); }),
        loop(options.http_threads),
        server(loop, http::ServerOptions{
                         .address = options.address,
                         .port = options.port,
                         .max_body_bytes = 16 * 1024,
                         .tls = TlsOf(options),
                         .before = [this](const Request& req) { return SocketAuth(req); },
                         .observe =
                             [this](const Request& req, std::string_view route, int status,
                                    std::chrono::nanoseconds elapsed) {
                               http_metrics.Observe(req, RoutePattern(req, route), status, elapsed);
                             }}) {}

  // The API's own template for a request the "/api/v1/*" prefix route took ("unmatched" when
  // none fits), so that ids never become label values; other patterns as the server saw them.
  std::string RoutePattern(const Request& req, std::string_view route) const {
    if (route != "/api/v1/*") return std::string(route);
    const ApiRoute* any_method = nullptr;
    for (const ApiRoute& r : router.routes()) {
      if (!ApiRouter::Match(r.path, req.path, nullptr)) continue;
      if (r.method == req.method) return r.path;
      if (any_method == nullptr) any_method = &r;
    }
    return any_method ? any_method->path : "unmatched";
  }

  // /readyz: the store answers, and the registry does when fleetd is to use one.
  std::string NotReadyReason() {
    try {
      store->CountJobs();
    } catch (const std::exception& e) {
      return std::string("store: ") + e.what();
    }
    if (!options.registry_url.empty()) {
      try {
        http::Client client(
            options.registry_url,
            http::ClientOptions{.connect_timeout = std::chrono::milliseconds(500),
                                .request_timeout = std::chrono::milliseconds(1000),
                                .ca_file = options.tls_ca_file});
        client.Get("/healthz").Expect("registry /healthz");
      } catch (const std::exception&) {
        return "registry unreachable";
      }
    }
    return "";
  }

  // What fleetd knows at a scrape: the job queue and the missions from the store, the robots
  // heard, the WebSocket clients, and its DDS traffic.
  std::vector<prometheus::MetricFamily> Collect() {
    auto jobs = metrics::GaugeFamily("erz_jobs", "Jobs in the store's queue, by kind and state.");
    for (const auto& [kind, c] : store->CountJobsByKind()) {
      for (const auto& [state, n] : c.ByState()) {
        metrics::AddSample(jobs, {{"kind", kind}, {"state", state}}, static_cast<double>(n));
      }
    }
    std::map<std::string, int> by_state;
    for (const char* st : {"dispatched", "queued", "underway", "completed", "failed", "canceled"}) {
      by_state[st] = 0;
    }
    for (const storage::Mission& m : store->ListMissions(std::nullopt, 0)) ++by_state[m.state];
    auto missions = metrics::GaugeFamily("erz_missions", "Missions in the store, by state.");
    for (const auto& [st, n] : by_state) {
      metrics::AddSample(missions, {{"state", st}}, n);
    }
    auto robots_heard = metrics::GaugeFamily("erz_fleetd_robots", "Robots fleetd has heard from.");
    {
      std::lock_guard lock(mu);
      metrics::AddSample(robots_heard, {}, static_cast<double>(robots.size()));
    }
    auto clients = metrics::GaugeFamily("erz_fleetd_websocket_clients",
                                        "Open WebSocket connections to /api/v1/ws.");
    {
      std::lock_guard lock(ws_mu);
      metrics::AddSample(clients, {}, static_cast<double>(sockets.size()));
    }
    auto commandable_now = metrics::GaugeFamily(
        "erz_fleetd_commandable_robots",
        "Robots whose command writers fleetd has made (on the first RobotState heard from one).");
    metrics::AddSample(commandable_now, {},
                       static_cast<double>(command_writers_made.load(std::memory_order_relaxed)));
    return {jobs,    missions, robots_heard, clients, commandable_now,
            metrics::DdsTraffic(participant)};
  }

  // The latest of what a robot published.
  struct RobotView {
    Json state;
    double heard_s = -1e9;  // steady clock; -1e9: never
    double heard_unix_s = 0;
    std::string camera_jpeg;
    double camera_t_unix_s = 0;
    std::uint32_t camera_seq = 0;
    Json mission = nullptr;  // the latest MissionStatus
    bool mission_active = false;
  };

  FleetdOptions options;
  std::shared_ptr<const Clock> clock;
  std::unique_ptr<storage::Store> store;
  auth::Authenticator authn;
  dds::Participant participant;
  dds::Reader<erz_fleet_RobotState> robot_states;
  dds::Reader<erz_fleet_CameraFrame> camera_frames;
  dds::Reader<erz_fleet_MissionStatus> mission_statuses;
  dds::Writer<erz_fleet_MissionCommand> mission_commands;
  dds::Writer<erz_fleet_TeleopCommand> teleop_commands;
  dds::Writer<erz_fleet_GameCommand> game_commands;
  dds::Reader<erz_fleet_GameStatus> game_statuses;
  dds::Reader<erz_fleet_ModelRelease> model_releases;
  // The latest ModelRelease per (robot, model, channel): the rollout as the agents hear it.
  std::map<std::string, Json> releases;  // under mu
  std::condition_variable game_cv;  // a GameStatus was recorded: game_updates moved (with mu)
  std::uint64_t game_updates = 0;
  // Robots whose command writers (mission, teleop, game) are made: on the first RobotState
  // heard from a robot, so that its agent has matched them before the first command, an e-stop
  // above all (a writer made at the e-stop waits out discovery: seconds under load).
  std::atomic<std::size_t> command_writers_made{0};
  std::set<std::string> commandable;  // DDS thread only

  std::mutex mu;  // robots, teleop
  std::map<std::string, RobotView> robots;  // by id
  TeleopBook teleop;

  // ---- WebSocket clients ----
  struct SocketClient {
    std::shared_ptr<http::WebSocketConnection> conn;
    auth::Principal who;
    bool robots = false, missions = false, games = false;
    std::set<std::string> cameras;   // robot ids
    std::set<std::string> sessions;  // teleop sessions driven over this socket
  };
  std::mutex ws_mu;
  std::map<std::uint64_t, SocketClient> sockets;  // by connection id
  std::uint64_t robots_version = 0;  // bumped on every RobotState (under mu)
  std::uint64_t robots_sent = 0;     // the version last broadcast (tick thread)

  ApiRouter router;
  metrics::Metrics ops_metrics;
  metrics::HttpMetrics http_metrics{ops_metrics};
  http::EventLoop loop;
  http::Server server;

  std::mutex run_mu;
  std::condition_variable run_cv;
  bool running = false;
  std::thread dds_thread, tick_thread;

  double Now() const { return clock->SteadyS(); }

  void Audit(const auth::Principal& who, const std::string& action, const std::string& target,
             Json detail = Json::object()) {
    try {
      store->AppendAudit({.actor = who.name,
                          .action = action,
                          .target = target,
                          .detail = std::move(detail)});
    } catch (const std::exception& e) {
      spdlog::error("audit '{}' by {} on '{}' not recorded: {}", action, who.name, target,
                    e.what());
    }
  }

  // ---- DDS out ----

  void SendMission(const std::string& robot, const std::string& mission_id, erz_fleet_MissionOp op,
                   const std::vector<erz_fleet_Waypoint>& waypoints = {}, double deadline_s = 0) {
    dds::Owned<erz_fleet_MissionCommand> c;
    dds::Assign(c->robot_id, robot);
    dds::Assign(c->mission_id, mission_id);
    c->op = op;
    c->sent_unix_s = clock->UnixS();
    dds::Assign(c->waypoints, waypoints);
    c->deadline_s = deadline_s;
    mission_commands.Write(*c);
  }

  void SendTeleop(const TeleopDrive& d, double sent_unix_s = 0) {
    dds::Owned<erz_fleet_TeleopCommand> c;
    dds::Assign(c->robot_id, d.robot);
    dds::Assign(c->session_id, d.session);
    c->seq = d.seq;
    c->sent_unix_s = sent_unix_s > 0 ? sent_unix_s : clock->UnixS();
    c->linear = d.linear;
    c->angular = d.angular;
    c->lamp = false;
    try {
      teleop_commands.Write(*c);
    } catch (const std::exception& e) {
      spdlog::warn("teleop command to {} not sent: {}", d.robot, e.what());
    }
  }

  // ---- reads ----

  bool OnlineLocked(const std::string& robot) {
    const auto it = robots.find(robot);
    return it != robots.end() && Now() - it->second.heard_s < kOfflineAfterS;
  }

  Json RobotJsonLocked(const std::string& id, const RobotView* v) {
    const auto s = teleop.OnRobot(id);
    const bool heard = v && v->heard_s > -1e9;
    return {{"id", id},
            {"online", heard && Now() - v->heard_s < kOfflineAfterS},
            {"state", heard ? v->state : Json(nullptr)},
            {"last_seen_unix_s", heard ? Json(v->heard_unix_s) : Json(nullptr)},
            {"mission", v ? v->mission : Json(nullptr)},
            {"teleop_driver", s ? Json(s->driver) : Json(nullptr)},
            {"camera_unix_s", v && !v->camera_jpeg.empty() ? Json(v->camera_t_unix_s)
                                                           : Json(nullptr)}};
  }

  Json RobotsJson() {
    std::map<std::string, Json> out;
    std::vector<std::string> stored;
    for (const auto& r : store->ListRobots()) stored.push_back(r.id);
    std::lock_guard lock(mu);
    for (const auto& id : stored) out[id] = RobotJsonLocked(id, nullptr);
    for (const auto& [id, v] : robots) out[id] = RobotJsonLocked(id, &v);
    Json arr = Json::array();
    for (auto& [id, j] : out) arr.push_back(std::move(j));
    return arr;
  }

  // ---- handlers ----

  Response Login(const Request& req) {
    const Json b = body::Object(req, {"username", "password"});
    const std::string name = body::String(b, "username", kMaxUsernameChars);
    const std::string password = body::String(b, "password", auth::kMaxPasswordChars);
    try {
      const auth::Session s = authn.Login(name, password);
      spdlog::info("login: '{}' ({})", name, auth::RoleName(s.role));
      return Response::MakeJson({{"token", s.token},
                                 {"role", auth::RoleName(s.role)},
                                 {"expires_unix_s", s.expires_unix_s}});
    } catch (const auth::LoginRefused& e) {
      spdlog::warn("login refused for '{}': {}", name, e.what());
      if (e.retry_after_s > 0) {
        Response r = Response::Error(429, e.what());
        r.headers["Retry-After"] =
            std::to_string(static_cast<long long>(std::ceil(e.retry_after_s)));
        return r;
      }
      return Unauthorized(e.what());
    }
  }

  Response Camera(const std::string& id) {
    std::lock_guard lock(mu);
    const auto it = robots.find(id);
    if (it == robots.end() || it->second.camera_jpeg.empty()) {
      return Response::Error(404, "no camera frame from '" + id + "' yet");
    }
    Response r = Response::Bytes(it->second.camera_jpeg, "image/jpeg");
    r.headers["X-Capture-Unix-S"] = Json(it->second.camera_t_unix_s).dump();
    r.headers["Cache-Control"] = "no-store";
    return r;
  }

  Response DispatchMission(const Request& req, const auth::Principal& who) {
    const Json b = body::Object(req, {"robot", "waypoints", "deadline_s"});
    const std::string robot = body::Id(b, "robot");
    const Json& wps = body::Array(b, "waypoints", 1, kMaxWaypoints);
    // Seconds after the mission starts; absent: the agent's default (3x the route at its
    // mission speed, at least 60 s).
    const double deadline_s = body::OptNumber(b, "deadline_s", 1, 86400).value_or(0);
    std::vector<erz_fleet_Waypoint> out;
    Json stored = Json::array();
    for (std::size_t i = 0; i < wps.size(); ++i) {
      const std::string what = "waypoints[" + std::to_string(i) + "]";
      const Json& w = body::Object(wps[i], what, {"lat", "lon", "heading_deg", "radius_m"});
      erz_fleet_Waypoint d{};
      try {
        d.lat_deg = body::Number(w, "lat", -90, 90);
        d.lon_deg = body::Number(w, "lon", -180, 180);
        const auto heading = body::OptNumber(w, "heading_deg", 0, 360);
        const auto radius = body::OptNumber(w, "radius_m", 0.5, 100);
        d.has_heading = heading.has_value();
        // Compass degrees (clockwise from north) to ENU radians.
        d.heading_rad = heading ? (90.0 - *heading) * M_PI / 180.0 : 0.0;
        d.radius_m = radius.value_or(1.0);
      } catch (const http::BadRequest& e) {
        throw http::BadRequest(what + ": " + e.what());
      }
      out.push_back(d);
      stored.push_back(w);
    }
    {
      std::lock_guard lock(mu);
      if (!OnlineLocked(robot)) {
        return Response::Error(409, "robot '" + robot + "' is not online (not heard for " +
                                        Json(kOfflineAfterS).dump() + " s)");
      }
      if (const auto s = teleop.OnRobot(robot)) {
        return Response::Error(409, "robot '" + robot + "' is driven by " + s->driver +
                                        " (teleop session " + s->id + "); end it first");
      }
    }
    const std::string id = NewId("m-");
    store->CreateMission({.id = id,
                          .robot_id = robot,
                          .waypoints = stored,
                          .dispatched_by = who.name,
                          .created_unix_s = clock->UnixS()});
    SendMission(robot, id, erz_fleet_MISSION_START, out, deadline_s);
    Audit(who, "mission.dispatch", id,
          {{"robot", robot},
           {"waypoints", stored.size()},
           {"deadline_s", deadline_s > 0 ? Json(deadline_s) : Json(nullptr)}});
    spdlog::info("mission {} to {} ({} waypoints) by {}", id, robot, out.size(), who.name);
    return Response::MakeJson({{"id", id}}, 201);
  }

  Response AbortMission(const std::string& id, const auth::Principal& who) {
    const auto m = store->GetMission(id);
    if (!m) return Response::Error(404, "no mission '" + id + "'");
    if (Final(m->state)) return Response::Error(409, "mission " + id + " is already " + m->state);
    SendMission(m->robot_id, id, erz_fleet_MISSION_ABORT);
    store->AppendMissionEvent({.mission_id = id,
                               .t_unix_s = clock->UnixS(),
                               .event = "abort requested",
                               .actor = who.name});
    Audit(who, "mission.abort", id, {{"robot", m->robot_id}});
    return Response::MakeJson({{"id", id}, {"abort", "sent"}}, 202);
  }

  Response EStop(const std::string& robot, bool clear, const auth::Principal& who) {
    if (!body::IsId(robot)) throw http::BadRequest("bad robot id");
    // Sent whether or not the robot is heard: an e-stop must never wait on bookkeeping.
    SendMission(robot, "", clear ? erz_fleet_MISSION_ESTOP_CLEAR : erz_fleet_MISSION_ESTOP);
    if (!clear) {
      // A teleop session on it ends too (its stop goes out after the e-stop).
      std::optional<TeleopDrive> stop;
      {
        std::lock_guard lock(mu);
        if (const auto s = teleop.OnRobot(robot)) stop = teleop.Close(s->id);
      }
      if (stop) SendTeleop(*stop);
    }
    Audit(who, clear ? "robot.estop_clear" : "robot.estop", robot);
    spdlog::warn("{} {} by {}", clear ? "e-stop cleared on" : "E-STOP", robot, who.name);
    bool online;
    {
      std::lock_guard lock(mu);
      online = OnlineLocked(robot);
    }
    return Response::MakeJson({{"robot", robot}, {"estop", !clear}, {"online", online}}, 202);
  }

  Response OpenTeleop(const Request& req, const auth::Principal& who) {
    const Json b = body::Object(req, {"robot", "takeover"});
    const std::string robot = body::Id(b, "robot");
    const bool takeover = body::OptBool(b, "takeover", false);
    if (takeover && !auth::RoleAllows(who.role, auth::Role::kOperator)) {
      return Response::Error(403, "only an operator may take a rover over from its mission");
    }
    std::string abort_mission;
    TeleopBook::Opened opened;
    {
      std::lock_guard lock(mu);
      if (!OnlineLocked(robot)) {
        return Response::Error(409, "robot '" + robot + "' is not online");
      }
      const RobotView& v = robots[robot];
      if (v.mission_active) {
        if (!takeover) {
          return Response::Error(409, "robot '" + robot + "' is running mission " +
                                          v.mission.value("mission_id", "") +
                                          "; an operator may take it over (\"takeover\": true)");
        }
        abort_mission = v.mission.value("mission_id", "");
      }
      opened = teleop.Open(robot, who.name, NewId("t-"), Now());
    }
    if (!opened.session) {
      Response r = Response::MakeJson(
          {{"detail", "robot '" + robot + "' is driven by " +
                          (opened.busy_driver.empty() ? "someone ahead in the queue"
                                                      : opened.busy_driver)},
           {"driver", opened.busy_driver},
           {"queue_position", opened.queue_position}},
          409);
      return r;
    }
    if (!abort_mission.empty()) {
      SendMission(robot, abort_mission, erz_fleet_MISSION_ABORT);
      store->AppendMissionEvent({.mission_id = abort_mission,
                                 .t_unix_s = clock->UnixS(),
                                 .event = "taken over",
                                 .actor = who.name});
      Audit(who, "mission.abort", abort_mission, {{"robot", robot}, {"reason", "takeover"}});
    }
    Audit(who, "teleop.begin", robot, {{"session", opened.session->id}});
    spdlog::info("teleop session {} on {} for {}", opened.session->id, robot, who.name);
    return Response::MakeJson(TeleopJson(*opened.session, Now(), options.teleop_max_session_s),
                              201);
  }

  Response CloseTeleop(const std::string& id, const auth::Principal& who) {
    std::optional<TeleopDrive> stop;
    std::string robot, driver;
    {
      std::lock_guard lock(mu);
      const auto s = teleop.Get(id);
      if (!s) return Response::Error(404, "no teleop session '" + id + "'");
      if (s->driver != who.name && !auth::RoleAllows(who.role, auth::Role::kOperator)) {
        return Response::Error(403, "session " + id + " is " + s->driver +
                                        "'s; only its driver or an operator may end it");
      }
      robot = s->robot;
      driver = s->driver;
      stop = teleop.Close(id);
    }
    if (stop) SendTeleop(*stop);
    EndGameOf(robot, driver);
    const bool revoked = driver != who.name;
    Audit(who, revoked ? "teleop.revoke" : "teleop.end", robot,
          {{"session", id}, {"driver", driver}});
    return Response::MakeJson({{"id", id}, {"ended", true}});
  }

  // A drive command of a session over HTTP (the WebSocket's "teleop" message does the same).
  Response TeleopCommand(const std::string& id, const Json& msg, const auth::Principal& who) {
    const double linear = body::Number(msg, "linear", -1, 1);
    const double angular = body::Number(msg, "angular", -1, 1);
    std::variant<TeleopDrive, std::string> r;
    {
      std::lock_guard lock(mu);
      r = teleop.Command(id, who.name, linear, angular, Now());
    }
    if (const auto* why = std::get_if<std::string>(&r)) return Response::Error(409, *why);
    const auto& d = std::get<TeleopDrive>(r);
    SendTeleop(d);
    return Response::MakeJson({{"seq", d.seq}});
  }

  Response EpisodeTrack(const std::string& id) {
    const auto e = store->GetEpisode(id);
    if (!e) return Response::Error(404, "no episode '" + id + "'");
    Json raw = Json::array();
    for (const auto& g : store->ReadGps(id)) {
      if (std::isfinite(g.lat_deg) && std::isfinite(g.lon_deg))
        raw.push_back({g.lon_deg, g.lat_deg});  // GeoJSON: longitude first
    }
    Json features = Json::array();
    features.push_back({{"type", "Feature"},
                        {"properties", {{"kind", "gps"}, {"points", raw.size()}}},
                        {"geometry", {{"type", "LineString"}, {"coordinates", raw}}}});
    if (const auto tables = pipeline::LoadTables(*store, id, "smooth")) {
      const auto it = tables->find("track");
      if (it != tables->end() && it->second.Has("lat") && it->second.Has("lon")) {
        Json smooth = Json::array();
        const auto& lat = it->second.Col("lat");
        const auto& lon = it->second.Col("lon");
        for (std::size_t i = 0; i < lat.size(); ++i) {
          if (std::isfinite(lat[i]) && std::isfinite(lon[i])) smooth.push_back({lon[i], lat[i]});
        }
        features.push_back({{"type", "Feature"},
                            {"properties", {{"kind", "smoothed"}, {"points", smooth.size()}}},
                            {"geometry", {{"type", "LineString"}, {"coordinates", smooth}}}});
      }
    }
    return Response::MakeJson({{"type", "FeatureCollection"}, {"features", features}});
  }

  // The smoother's own quality figures over time, for the episode's plots (no truth: what the
  // pipeline estimated): speed and turn rate, the position's 1-sigma, the compass and GPS biases
  // it found; at most kMaxSeriesPoints rows, evenly picked. 404 before the smoother has run.
  Response EpisodeSeries(const std::string& id) {
    constexpr std::size_t kMaxSeriesPoints = 2000;
    if (!store->GetEpisode(id)) return Response::Error(404, "no episode '" + id + "'");
    const auto tables = pipeline::LoadTables(*store, id, "smooth");
    if (!tables || tables->count("track") == 0 || !tables->at("track").Has("t")) {
      return Response::Error(404, "episode '" + id + "' has no smoothed track yet");
    }
    const auto& tab = tables->at("track");
    const auto col = [&](const char* name) -> const std::vector<double>* {
      return tab.Has(name) ? &tab.Col(name) : nullptr;
    };
    const std::vector<double>& t = tab.Col("t");
    const std::size_t n = t.size();
    const std::size_t step = std::max<std::size_t>(1, (n + kMaxSeriesPoints - 1) / kMaxSeriesPoints);
    const auto finite = [](double v) { return std::isfinite(v) ? Json(v) : Json(nullptr); };
    Json out = {{"episode", id}, {"stage", "smooth"}, {"rows", n}};
    const auto* vx = col("var_x");
    const auto* vy = col("var_y");
    const auto* bias = col("compass_bias_rad");
    struct Pick {
      const char* out;
      const std::vector<double>* in;
    };
    const Pick picks[] = {{"v_mps", col("v_mps")},
                          {"w_rps", col("w_rps")},
                          {"gps_bias_e_m", col("gps_bias_e_m")},
                          {"gps_bias_n_m", col("gps_bias_n_m")}};
    Json ts = Json::array(), sigma = Json::array(), bias_deg = Json::array();
    std::map<std::string, Json> series;
    for (std::size_t i = 0; i < n; i += step) {
      ts.push_back(t[i]);
      sigma.push_back(vx && vy ? finite(std::sqrt((*vx)[i] + (*vy)[i])) : Json(nullptr));
      bias_deg.push_back(bias ? finite((*bias)[i] * 180 / M_PI) : Json(nullptr));
      for (const Pick& p : picks) {
        if (p.in) series[p.out].push_back(finite((*p.in)[i]));
      }
    }
    out["t"] = std::move(ts);
    out["sigma_pos_m"] = std::move(sigma);
    out["compass_bias_deg"] = std::move(bias_deg);
    for (auto& [k, v] : series) out[k] = std::move(v);
    return Response::MakeJson(out);
  }

  // ---- checkpoint games ----

  void SendGame(const std::string& robot, const std::string& id, erz_fleet_GameOp op,
                const std::string& player) {
    dds::Owned<erz_fleet_GameCommand> c;
    dds::Assign(c->robot_id, robot);
    dds::Assign(c->game_id, id);
    c->op = op;
    dds::Assign(c->player, player);
    c->sent_unix_s = clock->UnixS();
    game_commands.Write(*c);
  }

  // The game running on `robot`, if any.
  std::optional<storage::Game> RunningGame(const std::string& robot) {
    for (const auto& g : store->ListGames(50)) {
      if (g.robot_id == robot && !GameFinal(g.state)) return g;
    }
    return std::nullopt;
  }

  Response StartGame(const Request& req, const auth::Principal& who) {
    const Json b = body::Object(req, {"robot"});
    const std::string robot = body::Id(b, "robot");
    {
      std::lock_guard lock(mu);
      const auto s = teleop.OnRobot(robot);
      if (!s || s->driver != who.name) {
        return Response::Error(409, "drive '" + robot +
                                        "' first (POST /api/v1/teleop/sessions): the player of a "
                                        "game is its driver");
      }
    }
    if (const auto running = RunningGame(robot)) {
      return Response::Error(409, "game " + running->id + " of " + running->player +
                                      " runs on '" + robot + "'");
    }
    const std::string id = NewId("g-");
    store->CreateGame(
        {.id = id, .robot_id = robot, .player = who.name, .created_unix_s = clock->UnixS()});
    SendGame(robot, id, erz_fleet_GAME_START, who.name);
    Audit(who, "game.start", id, {{"robot", robot}});
    // The agent starts the SDK's mission and lists its checkpoints: answer with them when they
    // come within a few seconds (else the client reads them from GET games/{id} or the socket).
    std::optional<storage::Game> g;
    {
      std::unique_lock lock(mu);
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(3);
      while (true) {
        const std::uint64_t seen = game_updates;
        lock.unlock();
        g = store->GetGame(id);
        lock.lock();
        if (g && g->state != "starting") break;
        if (!game_cv.wait_until(lock, deadline, [&] { return game_updates != seen; })) break;
      }
    }
    if (!g) g = store->GetGame(id);
    return Response::MakeJson(GameJson(*g), 201);
  }

  Response EndGame(const std::string& id, const auth::Principal& who) {
    const auto g = store->GetGame(id);
    if (!g) return Response::Error(404, "no game '" + id + "'");
    if (g->player != who.name && !auth::RoleAllows(who.role, auth::Role::kOperator)) {
      return Response::Error(403, "game " + id + " is " + g->player +
                                      "'s; only its player or an operator may end it");
    }
    if (GameFinal(g->state)) return Response::Error(409, "game " + id + " is already " + g->state);
    SendGame(g->robot_id, id, erz_fleet_GAME_END, g->player);
    Audit(who, "game.end", id, {{"robot", g->robot_id}});
    return Response::MakeJson({{"id", id}, {"end", "sent"}}, 202);
  }

  // The player says the next checkpoint is reached: the agent claims it at once, and the SDK's
  // 15 m rule decides; its answer comes in the game's next status (message, reached, score).
  Response ClaimCheckpoint(const std::string& id, const auth::Principal& who) {
    const auto g = store->GetGame(id);
    if (!g) return Response::Error(404, "no game '" + id + "'");
    if (g->player != who.name) {
      return Response::Error(403, "game " + id + " is " + g->player + "'s; only its player claims");
    }
    if (g->state != "playing") {
      return Response::Error(409, "game " + id + " is " + g->state + ", not playing");
    }
    SendGame(g->robot_id, id, erz_fleet_GAME_CLAIM, g->player);
    return Response::MakeJson({{"id", id}, {"claim", "sent"}, {"reached", g->reached}}, 202);
  }

  // A teleop session on `robot` ended: its driver's game there ends with it.
  void EndGameOf(const std::string& robot, const std::string& driver) {
    try {
      if (const auto g = RunningGame(robot); g && g->player == driver) {
        SendGame(robot, g->id, erz_fleet_GAME_END, driver);
      }
    } catch (const std::exception& e) {
      spdlog::warn("ending the game on {}: {}", robot, e.what());
    }
  }

  void OnGameStatus(const erz_fleet_GameStatus& gs) {
    const std::string id(dds::View(gs.game_id));
    if (id.empty()) return;
    storage::Game r;
    r.state = GameStateName(gs.state);
    for (std::uint32_t i = 0; i < gs.checkpoints._length; ++i) {
      const auto& c = gs.checkpoints._buffer[i];
      r.checkpoints.push_back(
          {{"seq", c.seq}, {"lat", c.lat_deg}, {"lon", c.lon_deg}, {"reached", c.reached}});
    }
    r.total = gs.checkpoints._length;
    r.reached = gs.reached;
    r.duration_s = std::isfinite(gs.t_unix_s) && std::isfinite(gs.started_unix_s) &&
                           gs.started_unix_s > 0
                       ? std::max(0.0, gs.t_unix_s - gs.started_unix_s)
                       : 0.0;
    r.score = GameScore(r.reached, r.state == "won", r.duration_s);
    r.message = std::string(dds::View(gs.message));
    try {
      if (!store->UpdateGame(id, r)) return;  // not a game of this fleetd
    } catch (const std::exception& e) {
      spdlog::warn("game {} status not recorded: {}", id, e.what());
      return;
    }
    {
      std::lock_guard lock(mu);
      ++game_updates;
    }
    game_cv.notify_all();
    const auto g = store->GetGame(id);
    if (!g) return;
    const auto to = Subscribers([](const SocketClient& sc) { return sc.games; });
    const std::string msg = Json{{"type", "game"}, {"game", GameJson(*g)}}.dump();
    for (const auto& c : to) c->SendText(msg);
  }

  // ---- evaluation reports (DATA/eval/<run>/report.json and plots/*.png, from fleetctl eval) ----

  std::filesystem::path EvalDir() const { return options.data_dir / "eval"; }

  // The run's report with the names of its plots; nullopt when there is no such run.
  std::optional<Json> EvalRun(const std::string& run) {
    namespace fs = std::filesystem;
    if (!body::IsId(run)) return std::nullopt;
    const fs::path dir = EvalDir() / run;
    std::error_code ec;
    if (!fs::is_regular_file(dir / "report.json", ec)) return std::nullopt;
    Json report;
    try {
      report = Json::parse(ReadFile(dir / "report.json"));
    } catch (const std::exception& e) {
      return Json{{"run", run}, {"error", std::string("unreadable report: ") + e.what()}};
    }
    Json plots = Json::array();
    for (const auto& f : fs::directory_iterator(dir / "plots", ec)) {
      if (f.path().extension() == ".png") plots.push_back(f.path().filename().string());
    }
    std::sort(plots.begin(), plots.end());
    return Json{{"run", run},
                {"modified_unix_s",
                 std::chrono::duration<double>(
                     fs::last_write_time(dir / "report.json", ec).time_since_epoch())
                         .count()},
                {"report", std::move(report)},
                {"plots", std::move(plots)}};
  }

  Json EvalRuns() {
    namespace fs = std::filesystem;
    Json out = Json::array();
    std::error_code ec;
    for (const auto& d : fs::directory_iterator(EvalDir(), ec)) {
      const std::string run = d.path().filename().string();
      auto r = EvalRun(run);
      if (!r) continue;
      Json summary = {{"run", run},
                      {"modified_unix_s", (*r)["modified_unix_s"]},
                      {"plots", (*r)["plots"].size()}};
      if ((*r).contains("report") && (*r)["report"].contains("policies")) {
        summary["policies"] = (*r)["report"]["policies"];
      }
      out.push_back(std::move(summary));
    }
    return out;
  }

  Response EvalPlot(const std::string& run, const std::string& file, const Request& req) {
    namespace fs = std::filesystem;
    // Names only: no separators, no "..", a .png.
    if (!body::IsId(run) || !body::IsId(file) || file.find("..") != std::string::npos ||
        fs::path(file).extension() != ".png") {
      return Response::Error(404, "no plot '" + file + "' in run '" + run + "'");
    }
    const fs::path p = EvalDir() / run / "plots" / file;
    std::error_code ec;
    if (!fs::is_regular_file(p, ec)) {
      return Response::Error(404, "no plot '" + file + "' in run '" + run + "'");
    }
    const std::string etag = "\"" + std::to_string(fs::file_size(p, ec)) + "-" +
                             std::to_string(fs::last_write_time(p, ec).time_since_epoch().count()) +
                             "\"";
    return http::ServeFile(req, p, etag, "image/png");
  }

  // ---- the map's base layer: the simulator's geo-referenced image, or a tile URL ----

  // The simulator's map image and georeference, fetched once from --sim and kept (the world
  // does not change while the simulator runs); a failed fetch is retried at most every 5 s.
  struct MapCache {
    std::mutex mu;
    std::string png;
    Json georef;  // null until fetched
    double failed_at_s = -1e9;
    std::string error;
  };
  MapCache map_cache;

  // Fills map_cache when it can; returns "" or why the image is not there.
  std::string EnsureMap() {
    std::lock_guard lock(map_cache.mu);
    if (!map_cache.georef.is_null()) return "";
    if (options.sim_url.empty()) return "fleetd runs without --sim: no map image";
    const double now = Now();
    if (now - map_cache.failed_at_s < 5) return map_cache.error;
    try {
      http::Client client(options.sim_url, {.request_timeout = std::chrono::seconds(10),
                                            .ca_file = options.tls_ca_file});
      Json georef = client.Get("/sim/map.json").Expect("the simulator's map georeference").JsonBody();
      for (const char* k : {"north_west", "south_east"}) {
        body::Number(georef[k], "lat_deg", -90, 90);
        body::Number(georef[k], "lon_deg", -180, 180);
      }
      std::string png = client.Get("/sim/map.png").Expect("the simulator's map image").body;
      if (png.size() < 8 || png.compare(0, 4, "\x89PNG") != 0) {
        throw std::runtime_error("/sim/map.png is not a PNG");
      }
      map_cache.png = std::move(png);
      map_cache.georef = std::move(georef);
      return "";
    } catch (const std::exception& e) {
      map_cache.failed_at_s = now;
      map_cache.error = std::string("the simulator's map cannot be fetched: ") + e.what();
      spdlog::warn("{}", map_cache.error);
      return map_cache.error;
    }
  }

  Json MapJson() {
    const std::string why = EnsureMap();
    Json image = nullptr;
    if (why.empty()) {
      std::lock_guard lock(map_cache.mu);
      const Json& g = map_cache.georef;
      image = {{"url", "/api/v1/map/image"},
               {"north_west", g["north_west"]},
               {"south_east", g["south_east"]},
               {"width_px", g.value("width_px", 0)},
               {"height_px", g.value("height_px", 0)},
               {"m_per_px", g.value("m_per_px", 0.0)}};
    }
    return {{"image", image},
            {"image_error", why.empty() || options.sim_url.empty() ? Json(nullptr) : Json(why)},
            {"tile_url", options.tile_url.empty() ? Json(nullptr) : Json(options.tile_url)},
            {"attribution", options.tile_attribution}};
  }

  Response MapImage() {
    const std::string why = EnsureMap();
    if (!why.empty()) return Response::Error(404, why);
    std::lock_guard lock(map_cache.mu);
    Response r = Response::Bytes(map_cache.png, "image/png");
    r.headers["Cache-Control"] = "private, max-age=3600";
    return r;
  }

  // ---- the registry (models and aliases) ----

  // Calls the registry; its answer (status and body) is passed on, a registry that is away
  // answers 502, one that is not configured 503.
  Response Registry(const std::string& method, const std::string& target,
                    const std::string& body = "") {
    if (options.registry_url.empty()) {
      return Response::Error(503, "fleetd runs without --registry: no model information");
    }
    try {
      http::Client client(options.registry_url, {.ca_file = options.tls_ca_file});
      std::map<std::string, std::string> headers;
      if (method != "GET") headers["Authorization"] = "Bearer " + options.registry_token;
      const auto r = method == "GET" ? client.Get(target)
                                     : client.Send(method, target, body, "application/json",
                                                   headers);
      if (r.status == 401 || r.status == 403) {
        spdlog::error("the registry refused fleetd's token ({}): check --registry-token-file",
                      r.status);
        return Response::Error(502, "the registry refused fleetd's own token");
      }
      return Response::Bytes(r.body, "application/json", r.status);
    } catch (const http::TransportError& e) {
      return Response::Error(502, std::string("the registry cannot be reached: ") + e.what());
    }
  }

  Response SetAlias(const Request& req, const std::string& alias, const auth::Principal& who) {
    const Json b = body::Object(req, {"version", "rollout_percent", "note"});
    const std::string version = body::String(b, "version", 128);
    const double percent = body::OptNumber(b, "rollout_percent", 0, 100).value_or(100);
    Json out = {{"version", version}, {"rollout_percent", percent}};
    if (b.contains("note")) out["note"] = body::String(b, "note", 500);
    const std::string note = out.value("note", "");
    out["note"] = "by " + who.name + (note.empty() ? "" : ": " + note);
    Response r = Registry("PUT", "/v1/aliases/" + alias, out.dump());
    if (r.status == 200) {
      Audit(who, "alias.set", alias, {{"version", version}, {"rollout_percent", percent}});
    }
    return r;
  }

  // ---- the web dashboard's files ----

  Response WebFile(const Request& req) {
    namespace fs = std::filesystem;
    const std::string rel = req.path.substr(1);
    std::error_code ec;
    const fs::path root = fs::weakly_canonical(options.web_dir, ec);
    fs::path p = fs::weakly_canonical(root / rel, ec);
    // Inside the folder only: ".." and symbolic links out of it are refused.
    const auto [end, _] = std::mismatch(root.begin(), root.end(), p.begin(), p.end());
    if (ec || end != root.end()) return Response::Error(404, "no file " + req.path);
    if (fs::is_directory(p, ec)) p /= "index.html";
    if (!fs::is_regular_file(p, ec)) return Response::Error(404, "no file " + req.path);
    const auto size = fs::file_size(p, ec);
    const auto mtime = fs::last_write_time(p, ec).time_since_epoch().count();
    const std::string etag = "\"" + std::to_string(size) + "-" + std::to_string(mtime) + "\"";
    Response r = http::ServeFile(req, p, etag, ContentType(p));
    r.headers["X-Content-Type-Options"] = "nosniff";
    return r;
  }

  // ---- the WebSocket, /api/v1/ws ----

  // The socket's authentication, ahead of the upgrade (so a plain GET without a token is a 401
  // like every other route, not a 426): a token in the header or ?token=, role viewer.
  std::optional<Response> SocketAuth(const Request& req) {
    if (req.path != kSocketPath) return std::nullopt;
    auth::Principal who;
    return router.Check(BearerToken(req, true), auth::Role::kViewer, &who);
  }

  std::variant<Response, http::WebSocketHandlers> AcceptSocket(const Request& req) {
    auth::Principal who;
    if (auto refused = router.Check(BearerToken(req, true), auth::Role::kViewer, &who)) {
      return *refused;
    }
    http::WebSocketHandlers h;
    h.on_open = [this, who](const std::shared_ptr<http::WebSocketConnection>& c) {
      std::lock_guard lock(ws_mu);
      sockets[c->id()] = SocketClient{c, who};
    };
    h.on_message = [this](const std::shared_ptr<http::WebSocketConnection>& c,
                          std::string_view message, bool binary) {
      OnSocketMessage(c, message, binary);
    };
    h.on_close = [this](const std::shared_ptr<http::WebSocketConnection>& c) { OnSocketClose(c); };
    return h;
  }

  static void SendError(http::WebSocketConnection& c, const std::string& detail,
                        Json extra = Json::object()) {
    extra["type"] = "error";
    extra["detail"] = detail;
    c.SendText(extra.dump());
  }

  void OnSocketMessage(const std::shared_ptr<http::WebSocketConnection>& c,
                       std::string_view message, bool binary) {
    if (binary) {
      c->Close(1003, "binary messages are not accepted");
      return;
    }
    Json m;
    try {
      m = Json::parse(message);
    } catch (const Json::exception&) {
      SendError(*c, "a message must be a JSON object");
      return;
    }
    try {
      if (!m.is_object() || !m.contains("type") || !m["type"].is_string()) {
        throw http::BadRequest("a message must be a JSON object with a string 'type'");
      }
      const std::string type = m["type"];
      if (type == "teleop") {
        SocketTeleop(c, body::Object(m, "teleop", {"type", "session", "linear", "angular",
                                                   "sent_unix_s"}));
      } else if (type == "subscribe" || type == "unsubscribe") {
        Subscribe(c, body::Object(m, type, {"type", "topics"}), type == "subscribe");
      } else if (type == "ping") {
        body::Object(m, "ping", {"type", "id", "t"});
        c->SendText(Json{{"type", "pong"},
                         {"id", m.value("id", Json(nullptr))},
                         {"t", m.value("t", Json(nullptr))},
                         {"server_unix_s", clock->UnixS()}}
                        .dump());
      } else {
        throw http::BadRequest("unknown message type '" + type +
                               "' (expected subscribe, unsubscribe, teleop, ping)");
      }
    } catch (const http::BadRequest& e) {
      SendError(*c, e.what());
    }
  }

  void Subscribe(const std::shared_ptr<http::WebSocketConnection>& c, const Json& m, bool add) {
    const Json& topics = body::Array(m, "topics", 1, 64);
    // Checked whole before anything changes.
    for (const Json& t : topics) {
      if (!t.is_string()) throw http::BadRequest("'topics' must be strings");
      const std::string& s = t.get_ref<const std::string&>();
      const bool camera = s.rfind("camera:", 0) == 0 && body::IsId(s.substr(7));
      if (s != "robots" && s != "missions" && s != "games" && !camera) {
        throw http::BadRequest("unknown topic '" + s.substr(0, 80) +
                               "' (expected robots, missions, games, camera:ROBOT)");
      }
    }
    Json now = Json::array();
    {
      std::lock_guard lock(ws_mu);
      const auto it = sockets.find(c->id());
      if (it == sockets.end()) return;
      SocketClient& sc = it->second;
      for (const Json& t : topics) {
        const std::string& s = t.get_ref<const std::string&>();
        if (s == "robots") {
          sc.robots = add;
        } else if (s == "missions") {
          sc.missions = add;
        } else if (s == "games") {
          sc.games = add;
        } else if (add) {
          sc.cameras.insert(s.substr(7));
        } else {
          sc.cameras.erase(s.substr(7));
        }
      }
      if (sc.robots) now.push_back("robots");
      if (sc.missions) now.push_back("missions");
      if (sc.games) now.push_back("games");
      for (const auto& id : sc.cameras) now.push_back("camera:" + id);
    }
    c->SendText(Json{{"type", "subscribed"}, {"topics", now}}.dump());
    // A new robots subscriber gets the state at once, not at the next change.
    if (add) {
      for (const Json& t : topics) {
        if (t == "robots") {
          c->SendText(Json{{"type", "robots"}, {"robots", RobotsJson()}}.dump());
        }
      }
    }
  }

  void SocketTeleop(const std::shared_ptr<http::WebSocketConnection>& c, const Json& m) {
    const std::string session = body::Id(m, "session");
    const double linear = body::Number(m, "linear", -1, 1);
    const double angular = body::Number(m, "angular", -1, 1);
    const auto sent = body::OptNumber(m, "sent_unix_s", 0, 1e10);
    auth::Principal who;
    {
      std::lock_guard lock(ws_mu);
      const auto it = sockets.find(c->id());
      if (it == sockets.end()) return;
      who = it->second.who;
    }
    std::variant<TeleopDrive, std::string> r;
    {
      std::lock_guard lock(mu);
      r = teleop.Command(session, who.name, linear, angular, Now());
    }
    if (const auto* why = std::get_if<std::string>(&r)) {
      SendError(*c, *why, {{"session", session}});
      return;
    }
    {
      std::lock_guard lock(ws_mu);
      const auto it = sockets.find(c->id());
      if (it != sockets.end()) it->second.sessions.insert(session);
    }
    // The client's own send time, when it is plausible, so the agent's recorded latency runs
    // from the gamer's key press; fleetd's clock otherwise.
    const double now = clock->UnixS();
    SendTeleop(std::get<TeleopDrive>(r), sent && std::abs(*sent - now) < 5 ? *sent : now);
  }

  // The socket went away: the sessions driven over it end (each with a stop).
  void OnSocketClose(const std::shared_ptr<http::WebSocketConnection>& c) {
    SocketClient gone;
    {
      std::lock_guard lock(ws_mu);
      const auto it = sockets.find(c->id());
      if (it == sockets.end()) return;
      gone = std::move(it->second);
      sockets.erase(it);
    }
    for (const std::string& id : gone.sessions) {
      std::optional<TeleopDrive> stop;
      std::string robot;
      {
        std::lock_guard lock(mu);
        const auto s = teleop.Get(id);
        if (!s) continue;
        robot = s->robot;
        stop = teleop.Close(id);
      }
      if (stop) SendTeleop(*stop);
      EndGameOf(robot, gone.who.name);
      Audit(gone.who, "teleop.end", robot, {{"session", id}, {"reason", "socket closed"}});
      spdlog::info("teleop session {} of {} ended: its socket closed", id, gone.who.name);
    }
  }

  std::vector<std::shared_ptr<http::WebSocketConnection>> Subscribers(
      const std::function<bool(const SocketClient&)>& wants) {
    std::vector<std::shared_ptr<http::WebSocketConnection>> out;
    std::lock_guard lock(ws_mu);
    for (const auto& [id, sc] : sockets) {
      if (wants(sc)) out.push_back(sc.conn);
    }
    return out;
  }

  // A camera frame to its subscribers: a binary message of a 2-byte big-endian header length,
  // the header (JSON {"robot", "t_unix_s", "seq"}) and the JPEG. One replace-latest slot per
  // robot: a slow client gets fewer frames, never older ones.
  void BroadcastFrame(const std::string& robot, double t_unix_s, std::uint32_t seq,
                      const std::string& jpeg) {
    const auto to = Subscribers([&](const SocketClient& sc) { return sc.cameras.count(robot); });
    if (to.empty()) return;
    const std::string header =
        Json{{"robot", robot}, {"t_unix_s", t_unix_s}, {"seq", seq}}.dump();
    std::string msg;
    msg.reserve(2 + header.size() + jpeg.size());
    msg.push_back(static_cast<char>((header.size() >> 8) & 0xff));
    msg.push_back(static_cast<char>(header.size() & 0xff));
    msg += header;
    msg += jpeg;
    for (const auto& c : to) c->SendLatest("camera:" + robot, msg);
  }

  void BroadcastMission(const std::string& robot, const Json& status) {
    const auto to = Subscribers([](const SocketClient& sc) { return sc.missions; });
    if (to.empty()) return;
    const std::string msg = Json{{"type", "mission"}, {"robot", robot}, {"status", status}}.dump();
    for (const auto& c : to) c->SendText(msg);
  }

  // The robots' state to its subscribers when it changed, at most once per tick (10 Hz).
  void BroadcastRobots() {
    std::uint64_t version;
    {
      std::lock_guard lock(mu);
      version = robots_version;
    }
    if (version == robots_sent) return;
    robots_sent = version;
    const auto to = Subscribers([](const SocketClient& sc) { return sc.robots; });
    if (to.empty()) return;
    const std::string msg = Json{{"type", "robots"}, {"robots", RobotsJson()}}.dump();
    for (const auto& c : to) c->SendText(msg);
  }

  void Routes();

  // ---- threads ----

  bool Running() {
    std::lock_guard lock(run_mu);
    return running;
  }

  // Makes robot `id`'s command writers ahead of its first command (see command_writers_made).
  void MakeCommandWriters(const std::string& id) {
    try {
      mission_commands.AddRobot(id);
      teleop_commands.AddRobot(id);
      game_commands.AddRobot(id);
    } catch (const std::invalid_argument& e) {  // past kMaxRobotsPerWriter: made on first write
      spdlog::warn("no command writers for robot '{}' ahead: {}", id, e.what());
    }
    commandable.insert(id);
    command_writers_made.store(commandable.size(), std::memory_order_relaxed);
  }

  // The DDS thread: the latest RobotState, camera frame and MissionStatus per robot; mission
  // reports go to the Store.
  void DdsLoop() {
    while (Running()) {
      try {
        bool any = false;
        for (auto& s : robot_states.Take()) {
          const std::string id(dds::View(s->robot_id));
          if (id.empty()) continue;
          any = true;
          if (!commandable.contains(id)) MakeCommandWriters(id);
          std::lock_guard lock(mu);
          RobotView& v = robots[id];
          v.state = RobotStateJson(*s);
          v.heard_s = Now();
          v.heard_unix_s = clock->UnixS();
          ++robots_version;
        }
        for (auto& f : camera_frames.Take(16)) {
          const std::string id(dds::View(f->robot_id));
          if (id.empty() || f->camera != erz_fleet_CAMERA_FRONT) continue;
          any = true;
          std::string jpeg(reinterpret_cast<const char*>(f->jpeg._buffer), f->jpeg._length);
          {
            std::lock_guard lock(mu);
            RobotView& v = robots[id];
            if (f->t_unix_s < v.camera_t_unix_s) continue;  // older than what we have
            v.camera_jpeg = jpeg;
            v.camera_t_unix_s = f->t_unix_s;
            v.camera_seq = f->seq;
          }
          BroadcastFrame(id, f->t_unix_s, f->seq, jpeg);
        }
        for (auto& m : mission_statuses.Take()) {
          any = true;
          OnMissionStatus(*m);
        }
        for (auto& g : game_statuses.Take()) {
          any = true;
          OnGameStatus(*g);
        }
        for (auto& r : model_releases.Take()) {
          any = true;
          OnModelRelease(*r);
        }
        if (!any) robot_states.WaitForData(std::chrono::milliseconds(20));
      } catch (const std::exception& e) {
        spdlog::warn("DDS readers: {}", e.what());
        std::unique_lock lock(run_mu);
        run_cv.wait_for(lock, std::chrono::seconds(1), [&] { return !running; });
      }
    }
  }

  void OnModelRelease(const erz_fleet_ModelRelease& r) {
    Json j = {{"robot_id", dds::View(r.robot_id)},
              {"model_name", dds::View(r.model_name)},
              {"channel", dds::View(r.channel)},
              {"version", dds::View(r.version)},
              {"sha256", dds::View(r.sha256)},
              {"size_bytes", r.size_bytes},
              {"rollout_percent", r.rollout_percent},
              {"heard_unix_s", clock->UnixS()}};
    const std::string key = j["robot_id"].get<std::string>() + "\n" +
                            j["model_name"].get<std::string>() + "\n" +
                            j["channel"].get<std::string>();
    std::lock_guard lock(mu);
    releases[key] = std::move(j);
  }

  void OnMissionStatus(const erz_fleet_MissionStatus& m) {
    const std::string robot(dds::View(m.robot_id));
    const std::string id(dds::View(m.mission_id));
    if (robot.empty()) return;
    const std::string state = MissionStateName(m.state);
    Json status;
    {
      std::lock_guard lock(mu);
      RobotView& v = robots[robot];
      // History (transient local) may bring older statuses after newer ones.
      if (v.mission.is_object() && v.mission.value("t_unix_s", 0.0) > m.t_unix_s) return;
      v.mission = {{"mission_id", id},
                   {"state", state},
                   {"waypoint_index", m.waypoint_index},
                   {"distance_left_m", Num(m.distance_left_m)},
                   {"progress", Num(m.progress)},
                   {"message", dds::View(m.message)},
                   {"policy", dds::View(m.policy)},
                   {"holds", m.holds},
                   {"t_unix_s", Num(m.t_unix_s)},
                   // <= 0 before the start: no deadline yet.
                   {"deadline_s", m.deadline_s > 0 ? Num(m.deadline_s) : Json(nullptr)},
                   {"elapsed_s", Num(m.elapsed_s)},
                   {"speed_cap_mps", Num(m.speed_cap_mps)}};
      v.mission_active = !Final(state);
      status = v.mission;
    }
    BroadcastMission(robot, status);
    if (id.empty()) return;
    try {
      store->UpdateMission(id, {.state = state,
                                .message = std::string(dds::View(m.message)),
                                .policy = std::string(dds::View(m.policy)),
                                .waypoint_index = m.waypoint_index,
                                .progress = std::isfinite(m.progress) ? m.progress : 0.0,
                                .distance_left_m = m.distance_left_m,
                                .t_unix_s = std::isfinite(m.t_unix_s) && m.t_unix_s > 0
                                                ? m.t_unix_s
                                                : clock->UnixS()});
    } catch (const std::exception& e) {
      spdlog::warn("mission {} status from {} not recorded: {}", id, robot, e.what());
    }
  }

  // The tick thread: fleetd's teleop dead-man and session limit every 50 ms, the robots' state
  // to its subscribers every other tick (10 Hz).
  void TickLoop() {
    std::unique_lock lock(run_mu);
    for (std::uint64_t tick = 0; running; ++tick) {
      lock.unlock();
      if (tick % 2 == 0) BroadcastRobots();
      TeleopBook::Tick t;
      {
        std::lock_guard g(mu);
        t = teleop.Step(Now());
      }
      for (const TeleopDrive& d : t.stops) SendTeleop(d);
      for (const TeleopSession& s : t.expired) {
        EndGameOf(s.robot, s.driver);
        spdlog::info("teleop session {} of {} on {} reached its maximum length", s.id, s.driver,
                     s.robot);
        store->AppendAudit({.actor = "fleetd",
                            .action = "teleop.expire",
                            .target = s.robot,
                            .detail = {{"session", s.id}, {"driver", s.driver}}});
      }
      lock.lock();
      run_cv.wait_for(lock, std::chrono::milliseconds(50), [&] { return !running; });
    }
  }
};

void Fleetd::Impl::Routes() {
  using auth::Role;
  const auto add = [this](std::string method, std::string path, std::optional<Role> role,
                          ApiHandler h) {
    router.Add({std::move(method), std::move(path), role, std::move(h)});
  };
  // The principal of a guarded route (the router checked it).
  const auto who = [](const Caller& c) -> const auth::Principal& { return *c; };

  add("POST", "/api/v1/login", std::nullopt,
      [this](const Request& req, const Caller&, const PathParams&) { return Login(req); });
  add("GET", "/api/v1/openapi.json", std::nullopt,
      [](const Request&, const Caller&, const PathParams&) {
        return Response::Bytes(std::string(OpenApiDocument()), "application/json");
      });
  add("POST", "/api/v1/logout", Role::kViewer,
      [this](const Request& req, const Caller&, const PathParams&) {
        authn.Revoke(BearerToken(req));
        return Response::MakeJson({{"ok", true}});
      });
  add("GET", "/api/v1/me", Role::kViewer,
      [who](const Request&, const Caller& c, const PathParams&) {
        const auto& p = who(c);
        return Response::MakeJson(
            {{"name", p.name}, {"role", auth::RoleName(p.role)}, {"kind", p.kind}});
      });

  // Robots.
  add("GET", "/api/v1/robots", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams&) {
        return Response::MakeJson(RobotsJson());
      });
  add("GET", "/api/v1/robots/{id}", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams& p) {
        for (auto& r : RobotsJson()) {
          if (r["id"] == p.at("id")) return Response::MakeJson(r);
        }
        return Response::Error(404, "no robot '" + p.at("id") + "'");
      });
  add("GET", "/api/v1/robots/{id}/camera", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams& p) { return Camera(p.at("id")); });
  add("POST", "/api/v1/robots/{id}/estop", Role::kOperator,
      [this, who](const Request&, const Caller& c, const PathParams& p) {
        return EStop(p.at("id"), false, who(c));
      });
  add("POST", "/api/v1/robots/{id}/estop/clear", Role::kOperator,
      [this, who](const Request&, const Caller& c, const PathParams& p) {
        return EStop(p.at("id"), true, who(c));
      });

  // Missions.
  add("POST", "/api/v1/missions", Role::kOperator,
      [this, who](const Request& req, const Caller& c, const PathParams&) {
        return DispatchMission(req, who(c));
      });
  add("GET", "/api/v1/missions", Role::kViewer,
      [this](const Request& req, const Caller&, const PathParams&) {
        std::optional<std::string> robot;
        if (const auto it = req.query.find("robot"); it != req.query.end()) robot = it->second;
        Json arr = Json::array();
        for (const auto& m : store->ListMissions(robot, LimitParam(req, 100, 1000)))
          arr.push_back(MissionJson(m));
        return Response::MakeJson(arr);
      });
  add("GET", "/api/v1/missions/{id}", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams& p) {
        const auto m = store->GetMission(p.at("id"));
        if (!m) return Response::Error(404, "no mission '" + p.at("id") + "'");
        Json j = MissionJson(*m);
        // The watchdog's numbers are the robot's latest status of this mission (the store
        // keeps progress only): null when fleetd has none (restarted since, or the robot has
        // run another mission).
        j["deadline_s"] = j["elapsed_s"] = j["speed_cap_mps"] = nullptr;
        {
          std::lock_guard lock(mu);
          const auto it = robots.find(m->robot_id);
          if (it != robots.end() && it->second.mission.is_object() &&
              it->second.mission.value("mission_id", "") == m->id) {
            for (const char* k : {"deadline_s", "elapsed_s", "speed_cap_mps"}) {
              j[k] = it->second.mission.value(std::string(k), Json(nullptr));
            }
          }
        }
        Json history = Json::array();
        for (const auto& e : store->ListMissionEvents(m->id)) {
          history.push_back({{"t_unix_s", e.t_unix_s},
                             {"event", e.event},
                             {"actor", e.actor},
                             {"message", e.message}});
        }
        j["history"] = std::move(history);
        return Response::MakeJson(j);
      });
  add("POST", "/api/v1/missions/{id}/abort", Role::kOperator,
      [this, who](const Request&, const Caller& c, const PathParams& p) {
        return AbortMission(p.at("id"), who(c));
      });

  // Teleop.
  add("POST", "/api/v1/teleop/sessions", Role::kGamer,
      [this, who](const Request& req, const Caller& c, const PathParams&) {
        return OpenTeleop(req, who(c));
      });
  add("GET", "/api/v1/teleop/sessions", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams&) {
        Json arr = Json::array();
        std::lock_guard lock(mu);
        for (const auto& s : teleop.List())
          arr.push_back(TeleopJson(s, Now(), options.teleop_max_session_s));
        return Response::MakeJson(arr);
      });
  add("DELETE", "/api/v1/teleop/sessions/{id}", Role::kGamer,
      [this, who](const Request&, const Caller& c, const PathParams& p) {
        return CloseTeleop(p.at("id"), who(c));
      });
  add("POST", "/api/v1/teleop/sessions/{id}/command", Role::kGamer,
      [this, who](const Request& req, const Caller& c, const PathParams& p) {
        return TeleopCommand(p.at("id"), body::Object(req, {"linear", "angular"}), who(c));
      });

  // Checkpoint games.
  add("POST", "/api/v1/games", Role::kGamer,
      [this, who](const Request& req, const Caller& c, const PathParams&) {
        return StartGame(req, who(c));
      });
  add("GET", "/api/v1/games", Role::kViewer,
      [this](const Request& req, const Caller&, const PathParams&) {
        Json arr = Json::array();
        for (const auto& g : store->ListGames(LimitParam(req, 100, 1000)))
          arr.push_back(GameJson(g));
        return Response::MakeJson(arr);
      });
  add("GET", "/api/v1/games/leaderboard", Role::kViewer,
      [this](const Request& req, const Caller&, const PathParams&) {
        Json arr = Json::array();
        int rank = 0;
        for (const auto& g : store->Leaderboard(LimitParam(req, 20, 1000))) {
          Json j = GameJson(g);
          j.erase("checkpoints");
          j["rank"] = ++rank;
          arr.push_back(std::move(j));
        }
        return Response::MakeJson(arr);
      });
  add("GET", "/api/v1/games/{id}", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams& p) {
        const auto g = store->GetGame(p.at("id"));
        if (!g) return Response::Error(404, "no game '" + p.at("id") + "'");
        return Response::MakeJson(GameJson(*g));
      });
  add("POST", "/api/v1/games/{id}/end", Role::kGamer,
      [this, who](const Request&, const Caller& c, const PathParams& p) {
        return EndGame(p.at("id"), who(c));
      });
  add("POST", "/api/v1/games/{id}/claim", Role::kGamer,
      [this, who](const Request&, const Caller& c, const PathParams& p) {
        return ClaimCheckpoint(p.at("id"), who(c));
      });

  // The Store's records.
  add("GET", "/api/v1/episodes", Role::kViewer,
      [this](const Request& req, const Caller&, const PathParams&) {
        Json arr = Json::array();
        storage::EpisodeFilter f;
        f.limit = LimitParam(req, 500, 10000);
        for (const auto& e : store->ListEpisodes(f)) arr.push_back(storage::EpisodeJson(e, false));
        return Response::MakeJson(arr);
      });
  add("GET", "/api/v1/episodes/{id}", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams& p) {
        const auto e = store->GetEpisode(p.at("id"));
        if (!e) return Response::Error(404, "no episode '" + p.at("id") + "'");
        Json j = storage::EpisodeJson(*e, true);
        Json stages = Json::object();
        for (const auto& w : store->ListPipelineWork(e->id)) {
          stages[w.stage] = {{"state", w.state}, {"created_unix_s", Num(w.created_unix_s)}};
        }
        j["stages"] = std::move(stages);
        return Response::MakeJson(j);
      });
  add("GET", "/api/v1/episodes/{id}/track", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams& p) { return EpisodeTrack(p.at("id")); });
  add("GET", "/api/v1/episodes/{id}/series", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams& p) { return EpisodeSeries(p.at("id")); });
  add("GET", "/api/v1/jobs", Role::kViewer,
      [this](const Request& req, const Caller&, const PathParams&) {
        Json arr = Json::array();
        for (const auto& j : store->ListJobs({.limit = LimitParam(req, 500, 10000)}))
          arr.push_back(storage::JobJson(j, false));
        return Response::MakeJson(arr);
      });

  // The map's base layer.
  add("GET", "/api/v1/map", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams&) {
        return Response::MakeJson(MapJson());
      });
  add("GET", "/api/v1/map/image", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams&) { return MapImage(); });

  // Evaluation reports.
  add("GET", "/api/v1/eval", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams&) {
        return Response::MakeJson(EvalRuns());
      });
  add("GET", "/api/v1/eval/{run}", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams& p) {
        const auto r = EvalRun(p.at("run"));
        if (!r) return Response::Error(404, "no evaluation run '" + p.at("run") + "'");
        return Response::MakeJson(*r);
      });
  add("GET", "/api/v1/eval/{run}/plots/{file}", Role::kViewer,
      [this](const Request& req, const Caller&, const PathParams& p) {
        return EvalPlot(p.at("run"), p.at("file"), req);
      });

  // The model releases heard on DDS (what the agents are told to install).
  add("GET", "/api/v1/releases", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams&) {
        Json out = Json::array();
        std::lock_guard lock(mu);
        for (const auto& [key, r] : releases) out.push_back(r);
        return Response::MakeJson(out);
      });

  // Models and aliases (the registry's).
  add("GET", "/api/v1/models", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams&) {
        return Registry("GET", "/v1/models");
      });
  add("GET", "/api/v1/models/{id}", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams& p) {
        return Registry("GET", "/v1/models/" + p.at("id"));
      });
  add("GET", "/api/v1/aliases", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams&) {
        return Registry("GET", "/v1/aliases");
      });
  add("GET", "/api/v1/aliases/{alias}/log", Role::kViewer,
      [this](const Request&, const Caller&, const PathParams& p) {
        return Registry("GET", "/v1/aliases/" + p.at("alias") + "/log");
      });
  add("PUT", "/api/v1/aliases/{alias}", Role::kOperator,
      [this, who](const Request& req, const Caller& c, const PathParams& p) {
        return SetAlias(req, p.at("alias"), who(c));
      });

  // Administration.
  add("GET", "/api/v1/users", Role::kAdmin,
      [this](const Request&, const Caller&, const PathParams&) {
        Json arr = Json::array();
        for (const auto& u : store->ListUsers()) {
          arr.push_back({{"name", u.name}, {"role", u.role}, {"created_unix_s", u.created_unix_s}});
        }
        return Response::MakeJson(arr);
      });
  // API tokens for scripts (and the sessions of people), by their 12-digit id; the secret is
  // shown once, when it is made.
  add("GET", "/api/v1/tokens", Role::kAdmin,
      [this](const Request&, const Caller&, const PathParams&) {
        Json arr = Json::array();
        for (const auto& t : store->ListAccessTokens()) arr.push_back(auth::AccessTokenJson(t));
        return Response::MakeJson(arr);
      });
  add("POST", "/api/v1/tokens", Role::kAdmin,
      [this, who](const Request& req, const Caller& c, const PathParams&) {
        const Json b = body::Object(req, {"name", "role", "ttl_s"});
        const std::string name = body::Id(b, "name");
        auth::Role role;
        try {
          role = auth::ParseRole(body::String(b, "role", 16));
        } catch (const std::invalid_argument& e) {
          throw http::BadRequest(std::string("role: ") + e.what());
        }
        const std::optional<double> ttl = body::OptNumber(b, "ttl_s", 60, 10 * 365 * 86400.0);
        const std::string token = authn.CreateApiToken(name, role, ttl);
        const std::string id = auth::TokenHash(token).substr(0, 12);
        Audit(who(c), "token.create", id, {{"name", name}, {"role", auth::RoleName(role)}});
        return Response::MakeJson({{"token", token},
                                   {"id", id},
                                   {"name", name},
                                   {"role", auth::RoleName(role)},
                                   {"expires_unix_s", ttl ? Json(clock->UnixS() + *ttl) : Json()}},
                                  201);
      });
  add("DELETE", "/api/v1/tokens/{id}", Role::kAdmin,
      [this, who](const Request&, const Caller& c, const PathParams& p) {
        const std::string& id = p.at("id");
        std::vector<std::string> match;
        if (id.size() >= 12) {
          for (const auto& t : store->ListAccessTokens()) {
            if (t.hash.rfind(id, 0) == 0) match.push_back(t.hash);
          }
        }
        if (match.size() != 1) return Response::Error(404, "no token '" + id + "'");
        store->DeleteAccessToken(match[0]);
        Audit(who(c), "token.revoke", id, Json::object());
        return Response::MakeJson({{"id", id}, {"revoked", true}});
      });
  add("GET", "/api/v1/audit", Role::kAdmin,
      [this](const Request& req, const Caller&, const PathParams&) {
        std::int64_t after = 0;
        if (const auto it = req.query.find("after"); it != req.query.end()) {
          try {
            std::size_t used = 0;
            after = std::stoll(it->second, &used);
            if (used != it->second.size() || after < 0) throw std::invalid_argument("after");
          } catch (const std::exception&) {
            throw http::BadRequest("'after' must be a non-negative integer (an audit id)");
          }
        }
        Json arr = Json::array();
        for (const auto& a : store->ListAudit(after, LimitParam(req, 500, 10000))) {
          arr.push_back({{"id", a.id},
                         {"t_unix_s", a.t_unix_s},
                         {"actor", a.actor},
                         {"action", a.action},
                         {"target", a.target},
                         {"detail", a.detail}});
        }
        return Response::MakeJson(arr);
      });

  http::WebSocketOptions socket;
  socket.max_message_bytes = 4096;  // subscribe, teleop and ping are small
  server.WebSocketRoute(
      std::string(kSocketPath), [this](const Request& req) { return AcceptSocket(req); }, socket);

  ops_metrics.AddCollector([this] { return Collect(); });
  metrics::AddOpsRoutes(server, ops_metrics, [this] { return NotReadyReason(); });

  // Every API path goes through the router (its 404 and 405 included).
  for (const std::string& m : router.methods()) {
    server.RoutePrefix(m, "/api/v1/", [this](const Request& req) { return router.Dispatch(req); });
  }
  if (!options.web_dir.empty()) {
    for (const char* m : {"GET", "HEAD"}) {
      server.RoutePrefix(m, "/", [this](const Request& req) { return WebFile(req); });
    }
  }
}

Fleetd::Fleetd(FleetdOptions options) {
  if (options.data_dir.empty()) throw std::invalid_argument("fleetd: --data is required");
  if (options.http_threads < 1) throw std::invalid_argument("fleetd: http_threads must be >= 1");
  if (!options.web_dir.empty() && !std::filesystem::is_directory(options.web_dir)) {
    throw std::invalid_argument("fleetd: --web " + options.web_dir.string() +
                                " is not a folder");
  }
  if (!options.sim_url.empty() && options.sim_url.rfind("http://", 0) != 0) {
    throw std::invalid_argument("fleetd: --sim must be an http:// URL, got '" + options.sim_url +
                                "'");
  }
  if (!options.tile_url.empty() &&
      (options.tile_url.rfind("https://", 0) != 0 && options.tile_url.rfind("http://", 0) != 0 ||
       options.tile_url.find("{z}") == std::string::npos ||
       options.tile_url.find("{x}") == std::string::npos ||
       options.tile_url.find("{y}") == std::string::npos)) {
    throw std::invalid_argument(
        "fleetd: --tile-url must be an http(s) URL with {z}, {x} and {y}, got '" +
        options.tile_url + "'");
  }
  if (!options.registry_url.empty() && options.registry_url.rfind("http://", 0) != 0 &&
      options.registry_url.rfind("https://", 0) != 0) {
    throw std::invalid_argument("fleetd: --registry must be an http:// or https:// URL, got '" +
                                options.registry_url + "'");
  }
  if (!(options.teleop_deadman_s > 0) || !(options.teleop_max_session_s > 0)) {
    throw std::invalid_argument("fleetd: the teleop dead-man and session length must be > 0");
  }
  impl_ = std::make_unique<Impl>(std::move(options));
  impl_->Routes();
}

Fleetd::~Fleetd() { Stop(); }

void Fleetd::Start() {
  {
    std::lock_guard lock(impl_->run_mu);
    if (impl_->running) return;
    impl_->running = true;
  }
  impl_->store->DeleteExpiredAccessTokens(NowUnixS());
  impl_->server.Start();
  impl_->dds_thread = std::thread([this] { impl_->DdsLoop(); });
  impl_->tick_thread = std::thread([this] { impl_->TickLoop(); });
}

void Fleetd::Stop() {
  if (!impl_) return;
  {
    std::lock_guard lock(impl_->run_mu);
    impl_->running = false;
  }
  impl_->run_cv.notify_all();
  if (impl_->dds_thread.joinable()) impl_->dds_thread.join();
  if (impl_->tick_thread.joinable()) impl_->tick_thread.join();
  impl_->loop.Stop();
  // Whoever still drove gets a stop: fleetd going away must not leave a rover rolling.
  for (const TeleopSession& s : impl_->teleop.List()) {
    if (const auto stop = impl_->teleop.Close(s.id)) impl_->SendTeleop(*stop);
  }
}

std::uint16_t Fleetd::port() const { return impl_->server.port(); }

std::vector<std::pair<std::string, std::string>> Fleetd::Routes() const {
  std::vector<std::pair<std::string, std::string>> out;
  for (const ApiRoute& r : impl_->router.routes()) out.emplace_back(r.method, r.path);
  out.emplace_back("GET", std::string(kSocketPath));  // the WebSocket's upgrade
  return out;
}

}  // namespace erz::fleetd
