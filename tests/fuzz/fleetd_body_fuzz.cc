// Fuzzes fleetd's strict reading of outside JSON (services/fleetd/src/body.h): request bodies
// (http::Request::JsonBody then body::Object) and WebSocket messages, with the schemas fleetd's
// handlers apply: {"type": "teleop", "session", "linear", "angular", "sent_unix_s"?},
// {"type": "subscribe"/"unsubscribe", "topics": [...]}, {"type": "ping", "id"?, "t"?} (answered
// with its id and t echoed, so the pong is built and dumped here as fleetd does), and POST
// /missions' {"robot", "waypoints": [{"lat", "lon", "heading_deg"?, "radius_m"?}...],
// "deadline_s"?}. Invariants: every refusal is http::BadRequest (a 400), never another exception;
// what the checks accept is in range.
#include <cmath>
#include <string>

#include "body.h"
#include "common/http.h"
#include "fuzz_check.h"

namespace {

using namespace erz::fleetd;
using erz::http::BadRequest;
using erz::http::Json;

void Teleop(const Json& m) {
  body::Object(m, "teleop", {"type", "session", "linear", "angular", "sent_unix_s"});
  const std::string session = body::Id(m, "session");
  FUZZ_CHECK(body::IsId(session));
  const double linear = body::Number(m, "linear", -1, 1);
  const double angular = body::Number(m, "angular", -1, 1);
  FUZZ_CHECK(std::fabs(linear) <= 1 && std::fabs(angular) <= 1);
  const auto sent = body::OptNumber(m, "sent_unix_s", 0, 1e10);
  FUZZ_CHECK(!sent || (*sent >= 0 && *sent <= 1e10));
}

void Subscribe(const Json& m, const std::string& type) {
  body::Object(m, type, {"type", "topics"});
  for (const Json& t : body::Array(m, "topics", 1, 64)) {
    if (!t.is_string()) throw BadRequest("'topics' must be strings");
    const std::string& s = t.get_ref<const std::string&>();
    (void)(s.rfind("camera:", 0) == 0 && body::IsId(s.substr(7)));
  }
}

void Ping(const Json& m) {
  body::Object(m, "ping", {"type", "id", "t"});
  const std::string pong = Json{{"type", "pong"},
                                {"id", m.value("id", Json(nullptr))},
                                {"t", m.value("t", Json(nullptr))},
                                {"server_unix_s", 1.75e9}}
                               .dump();
  FUZZ_CHECK(Json::parse(pong).at("type") == "pong");
}

void SocketMessage(std::string_view message) {
  Json m;
  try {
    m = Json::parse(message);
  } catch (const Json::exception&) {
    return;  // fleetd answers "a message must be a JSON object"
  }
  try {
    if (!m.is_object() || !m.contains("type") || !m["type"].is_string()) return;
    const std::string type = m["type"];
    if (type == "teleop") {
      Teleop(m);
    } else if (type == "subscribe" || type == "unsubscribe") {
      Subscribe(m, type);
    } else if (type == "ping") {
      Ping(m);
    }
  } catch (const BadRequest&) {
  }
}

void MissionBody(std::string_view text) {
  erz::http::Request req;
  req.method = "POST";
  req.path = req.target = "/missions";
  req.body = std::string(text);
  try {
    const Json b = body::Object(req, {"robot", "waypoints", "deadline_s"});
    FUZZ_CHECK(b.is_object());
    body::Id(b, "robot");
    const Json& wps = body::Array(b, "waypoints", 1, 200);
    FUZZ_CHECK(!wps.empty() && wps.size() <= 200);
    body::OptNumber(b, "deadline_s", 1, 86400);
    for (std::size_t i = 0; i < wps.size(); ++i) {
      const Json& w = body::Object(wps[i], "waypoints[" + std::to_string(i) + "]",
                                   {"lat", "lon", "heading_deg", "radius_m"});
      const double lat = body::Number(w, "lat", -90, 90);
      const double lon = body::Number(w, "lon", -180, 180);
      FUZZ_CHECK(std::fabs(lat) <= 90 && std::fabs(lon) <= 180);
      body::OptNumber(w, "heading_deg", 0, 360);
      body::OptNumber(w, "radius_m", 0.5, 100);
      body::OptBool(w, "radius_m", false);
    }
    body::String(b, "robot", 64);
  } catch (const BadRequest&) {
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view input = erz::fuzz::AsText(data, size);
  SocketMessage(input);
  MissionBody(input);
  return 0;
}
