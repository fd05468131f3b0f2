// fleetd's first part: sign-in and the read side of the API (fleetd/fleetd.h).
#include "fleetd/fleetd.h"

#include <spdlog/spdlog.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <map>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <thread>
#include <vector>

#include "auth/auth.h"
#include "common/clock.h"
#include "common/dds.h"
#include "common/http.h"
#include "storage/records_json.h"
#include "storage/store.h"

namespace erz::fleetd {
namespace {

using http::Json;
using http::Request;
using http::Response;

constexpr std::size_t kMaxUsernameChars = 64;
constexpr std::string_view kApi = "/api/v1/";

// A robot as RobotState last told it.
struct RobotView {
  Json state;
  double heard_unix_s = 0;
};

Json RobotStateJson(const erz_fleet_RobotState& s) {
  Json issues = Json::array();
  for (std::uint32_t i = 0; i < s.issues._length; ++i)
    issues.push_back(dds::View(s.issues._buffer[i]));
  const auto num = [](double v) { return std::isfinite(v) ? Json(v) : Json(nullptr); };
  return {{"id", dds::View(s.robot_id)},
          {"t_unix_s", num(s.t_unix_s)},
          {"lat", num(s.lat_deg)},
          {"lon", num(s.lon_deg)},
          {"fix", dds::ToString(s.fix)},
          {"heading_rad", num(s.heading_rad)},
          {"battery_pct", num(s.battery_pct)},
          {"speed_mps", num(s.speed_mps)},
          {"mode", dds::ToString(s.mode)},
          {"mission_id", dds::View(s.mission_id)},
          {"model_version", dds::View(s.model_version)},
          {"issues", issues}};
}

// The bearer token of a request: "Authorization: Bearer TOKEN" ("" when there is none).
std::string BearerToken(const Request& req) {
  const std::string h = req.Header("authorization");
  constexpr std::string_view kScheme = "Bearer ";
  if (h.size() <= kScheme.size() || h.compare(0, kScheme.size(), kScheme) != 0) return "";
  return h.substr(kScheme.size());
}

Response Unauthorized(const std::string& why) {
  Response r = Response::Error(401, why);
  r.headers["WWW-Authenticate"] = "Bearer";
  return r;
}

// The one string field `key` of a login body; BadRequest naming it otherwise.
std::string StringField(const Json& body, const char* key, std::size_t max_chars) {
  const auto it = body.find(key);
  if (it == body.end() || !it->is_string()) {
    throw http::BadRequest(std::string("'") + key + "' must be a string");
  }
  const std::string& v = it->get_ref<const std::string&>();
  if (v.empty() || v.size() > max_chars) {
    throw http::BadRequest(std::string("'") + key + "' must have 1 to " +
                           std::to_string(max_chars) + " characters");
  }
  return v;
}

}  // namespace

struct Fleetd::Impl {
  explicit Impl(FleetdOptions o)
      : options(std::move(o)),
        store(storage::OpenStore(options.data_dir)),
        authn(*store, auth::AuthenticatorOptions{.session_ttl_s = options.session_ttl_s}),
        participant(dds::ParticipantOptions{0, options.dds_config}),
        robot_states(participant),
        loop(options.http_threads),
        server(loop, http::ServerOptions{.address = options.address,
                                         .port = options.port,
                                         .max_body_bytes = 16 * 1024}) {}

  FleetdOptions options;
  std::unique_ptr<storage::Store> store;
  auth::Authenticator authn;
  dds::Participant participant;
  dds::Reader<erz_fleet_RobotState> robot_states;
  http::EventLoop loop;
  http::Server server;

  std::mutex mu;
  std::map<std::string, RobotView> robots;  // by id
  std::mutex run_mu;
  std::condition_variable run_cv;
  bool running = false;
  std::thread dds_thread;

  // A handler that runs only for a valid token whose role allows `need`.
  http::Handler Guard(auth::Role need,
                      std::function<Response(const Request&, const auth::Principal&)> fn) {
    return [this, need, fn = std::move(fn)](const Request& req) -> Response {
      const std::string token = BearerToken(req);
      if (token.empty()) return Unauthorized("this route needs Authorization: Bearer TOKEN");
      const auto who = authn.Authenticate(token);
      if (!who) return Unauthorized("the token is not valid (expired, revoked or unknown)");
      if (!auth::RoleAllows(who->role, need)) {
        return Response::Error(403, "role '" + auth::RoleName(who->role) +
                                        "' may not do this (needs " + auth::RoleName(need) + ")");
      }
      return fn(req, *who);
    };
  }

  Response Login(const Request& req) {
    const Json body = req.JsonBody();
    if (!body.is_object()) throw http::BadRequest("the body must be a JSON object");
    const std::string name = StringField(body, "username", kMaxUsernameChars);
    const std::string password = StringField(body, "password", auth::kMaxPasswordChars);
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

  Json RobotsJson() {
    std::map<std::string, Json> out;
    for (const auto& r : store->ListRobots()) {
      out[r.id] = {
          {"id", r.id}, {"online", false}, {"state", nullptr}, {"last_seen_unix_s", nullptr}};
    }
    std::lock_guard lock(mu);
    for (const auto& [id, v] : robots) {
      out[id] = {
          {"id", id}, {"online", true}, {"state", v.state}, {"last_seen_unix_s", v.heard_unix_s}};
    }
    Json arr = Json::array();
    for (auto& [id, j] : out) arr.push_back(std::move(j));
    return arr;
  }

  void Routes() {
    server.Route("POST", "/api/v1/login", [this](const Request& req) { return Login(req); });
    server.Route("POST", "/api/v1/logout",
                 Guard(auth::Role::kViewer, [this](const Request& req, const auth::Principal&) {
                   authn.Revoke(BearerToken(req));
                   return Response::MakeJson({{"ok", true}});
                 }));
    server.Route("GET", "/api/v1/me",
                 Guard(auth::Role::kViewer, [](const Request&, const auth::Principal& p) {
                   return Response::MakeJson(
                       {{"name", p.name}, {"role", auth::RoleName(p.role)}, {"kind", p.kind}});
                 }));
    server.Route("GET", "/api/v1/robots",
                 Guard(auth::Role::kViewer, [this](const Request&, const auth::Principal&) {
                   return Response::MakeJson(RobotsJson());
                 }));
    server.RoutePrefix(
        "GET", "/api/v1/robots/",
        Guard(auth::Role::kViewer, [this](const Request& req, const auth::Principal&) {
          const std::string id = req.path.substr(std::string("/api/v1/robots/").size());
          for (auto& r : RobotsJson()) {
            if (r["id"] == id) return Response::MakeJson(r);
          }
          return Response::Error(404, "no robot '" + id + "'");
        }));
    server.Route("GET", "/api/v1/episodes",
                 Guard(auth::Role::kViewer, [this](const Request&, const auth::Principal&) {
                   Json arr = Json::array();
                   for (const auto& e : store->ListEpisodes())
                     arr.push_back(storage::EpisodeJson(e, false));
                   return Response::MakeJson(arr);
                 }));
    server.RoutePrefix(
        "GET", "/api/v1/episodes/",
        Guard(auth::Role::kViewer, [this](const Request& req, const auth::Principal&) {
          const std::string id = req.path.substr(std::string("/api/v1/episodes/").size());
          const auto e = store->GetEpisode(id);
          if (!e) return Response::Error(404, "no episode '" + id + "'");
          return Response::MakeJson(storage::EpisodeJson(*e, true));
        }));
    server.Route("GET", "/api/v1/jobs",
                 Guard(auth::Role::kViewer, [this](const Request&, const auth::Principal&) {
                   Json arr = Json::array();
                   for (const auto& j : store->ListJobs({.limit = 500}))
                     arr.push_back(storage::JobJson(j, false));
                   return Response::MakeJson(arr);
                 }));
    server.Route(
        "GET", "/api/v1/users",
        Guard(auth::Role::kAdmin, [this](const Request&, const auth::Principal&) {
          Json arr = Json::array();
          for (const auto& u : store->ListUsers()) {
            arr.push_back(
                {{"name", u.name}, {"role", u.role}, {"created_unix_s", u.created_unix_s}});
          }
          return Response::MakeJson(arr);
        }));
  }

  // Keeps the latest RobotState of every robot heard (the DDS thread).
  void DdsLoop() {
    while (true) {
      {
        std::unique_lock lock(run_mu);
        if (!running) return;
      }
      try {
        if (robot_states.WaitForData(std::chrono::milliseconds(100))) {
          for (auto& s : robot_states.Take()) {
            const std::string id(dds::View(s->robot_id));
            if (id.empty()) continue;
            std::lock_guard lock(mu);
            robots[id] = {RobotStateJson(*s), NowUnixS()};
          }
        }
      } catch (const std::exception& e) {
        spdlog::warn("RobotState reader: {}", e.what());
        std::unique_lock lock(run_mu);
        run_cv.wait_for(lock, std::chrono::seconds(1), [&] { return !running; });
      }
    }
  }
};

Fleetd::Fleetd(FleetdOptions options) {
  if (options.data_dir.empty()) throw std::invalid_argument("fleetd: --data is required");
  if (options.http_threads < 1) throw std::invalid_argument("fleetd: http_threads must be >= 1");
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
}

void Fleetd::Stop() {
  if (!impl_) return;
  {
    std::lock_guard lock(impl_->run_mu);
    impl_->running = false;
  }
  impl_->run_cv.notify_all();
  if (impl_->dds_thread.joinable()) impl_->dds_thread.join();
  impl_->loop.Stop();
}

std::uint16_t Fleetd::port() const { return impl_->server.port(); }

}  // namespace erz::fleetd
