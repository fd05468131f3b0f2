// The Earth Rovers SDK API of one simulated rover. Answer shapes follow the SDK's FastAPI server
// (frodobots-org/earth-rovers-sdk main.py): {"detail": ...} errors, the mission endpoints'
// messages, and the /data, /v2/* and /status bodies of shared/reference/earth-rovers-sdk.md.
#include "sim/sdk.h"

#include <cmath>
#include <cstdio>
#include <mutex>
#include <random>
#include <vector>

#include "common/base64.h"
#include "common/geodesy.h"
#include "sim/fleet.h"

namespace erz::sim {

namespace {

using http::Json;
using http::Request;
using http::Response;

constexpr const char* kNoMission = "Call /start-mission endpoint to start a mission";

bool ConstantTimeEqual(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (std::size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

std::string JsonTypeName(const Json& j) {
  return j.is_null() ? "null" : std::string(j.type_name());
}

// A required number field of the control command; booleans and strings are refused so that a
// client bug never turns into motion.
double CommandNumber(const Json& command, const char* field) {
  auto it = command.find(field);
  if (it == command.end()) {
    throw http::BadRequest(std::string("command.") + field + " is missing");
  }
  if (!it->is_number()) {
    throw http::BadRequest(std::string("command.") + field + " must be a number, got " +
                           JsonTypeName(*it));
  }
  const double v = it->get<double>();
  if (!std::isfinite(v)) throw http::BadRequest(std::string("command.") + field + " is not finite");
  return v;
}

std::string FormatDeg(double deg) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.8f", deg);
  return buf;
}

Json Records(const auto& records) {
  Json arr = Json::array();
  for (const auto& r : records) {
    Json row = Json::array();
    for (double v : r) row.push_back(v);
    arr.push_back(std::move(row));
  }
  return arr;
}

struct Checkpoint {
  int id = 0;
  int sequence = 0;
  geo::LatLon position;
};

}  // namespace

struct SdkService::Impl {
  Fleet& fleet;
  int index;
  SdkOptions options;

  std::mutex mutex;  // guards everything below
  long dispatched = 0, delivered = 0, failed = 0;
  double last_delivered_unix_s = -1;
  bool mission_active = false;
  std::vector<Checkpoint> checkpoints;
  int latest_scanned = 0;
  int missions_started = 0;
  long captures = 0;
  struct CaptureHealth {
    long failures = 0;
    std::string last_error;  // empty: none yet
  } front_health, rear_health;
  // RoverFaults::camera_stall: the frames of the moment the stall began, repeated.
  std::optional<JpegFrame> stalled_front, stalled_rear;

  Impl(Fleet& f, int i, SdkOptions o) : fleet(f), index(i), options(std::move(o)) {}

  Response CaptureFailed(bool rear, const std::exception& e);
  JpegFrame Capture(bool rear);
  Response Control(const Request& req);
  Response Data();
  Response Frame(bool rear);
  Response Screenshot();
  Response Status();
  Response StartMission();
  Response CheckpointsList();
  Response CheckpointReached();
  Response EndMission();
  Json CheckpointsJson() const;  // caller holds mutex
};

SdkService::SdkService(Fleet& fleet, int rover_index, SdkOptions options)
    : impl_(std::make_shared<Impl>(fleet, rover_index, std::move(options))) {
  if (rover_index < 0 || rover_index >= fleet.size()) {
    throw std::out_of_range("SdkService: rover index " + std::to_string(rover_index) +
                            " is not in the fleet of " + std::to_string(fleet.size()));
  }
}

int SdkService::rover_index() const { return impl_->index; }

std::optional<Response> SdkService::Authorize(const Request& request) const {
  const std::string& key = impl_->options.api_key;
  if (key.empty()) return std::nullopt;
  const std::string auth = request.Header("authorization");
  const std::string prefix = "Bearer ";
  if (auth.size() > prefix.size() && auth.compare(0, prefix.size(), prefix) == 0 &&
      ConstantTimeEqual(auth.substr(prefix.size()), key)) {
    return std::nullopt;
  }
  return Response::Error(401, "Invalid or missing API key: send 'Authorization: Bearer <key>'");
}

Response SdkService::Handle(const Request& request) {
  if (auto denied = Authorize(request)) return *denied;
  Impl& s = *impl_;
  const std::string& m = request.method;
  const std::string& p = request.path;
  try {
    auto method_is = [&](std::initializer_list<const char*> allowed) {
      for (const char* a : allowed) {
        if (m == a) return true;
      }
      return false;
    };
    auto not_allowed = [] { return Response::Error(405, "Method Not Allowed"); };
    // An injected SDK failure (RoverFaults::sdk_error): reads fail, /control still goes through.
    if (m == "GET" && s.fleet.WithRover(s.index, [](Rover& r) { return r.faults().sdk_error; })) {
      return Response::Error(500, "injected fault: the SDK is failing (sdk_error)");
    }
    if (p == "/control") return method_is({"POST"}) ? s.Control(request) : not_allowed();
    if (p == "/data") return method_is({"GET"}) ? s.Data() : not_allowed();
    if (p == "/v2/front") return method_is({"GET"}) ? s.Frame(false) : not_allowed();
    if (p == "/v2/rear") return method_is({"GET"}) ? s.Frame(true) : not_allowed();
    if (p == "/v2/screenshot") return method_is({"GET"}) ? s.Screenshot() : not_allowed();
    if (p == "/status") return method_is({"GET"}) ? s.Status() : not_allowed();
    if (p == "/start-mission") return method_is({"POST"}) ? s.StartMission() : not_allowed();
    if (p == "/checkpoints-list") {
      return method_is({"GET", "POST"}) ? s.CheckpointsList() : not_allowed();
    }
    if (p == "/checkpoint-reached") {
      return method_is({"POST"}) ? s.CheckpointReached() : not_allowed();
    }
    if (p == "/end-mission") return method_is({"POST"}) ? s.EndMission() : not_allowed();
    return Response::Error(404, "Not Found");
  } catch (const http::BadRequest& e) {
    return Response::Error(400, e.what());
  } catch (const std::exception& e) {
    return Response::Error(500, e.what());
  }
}

void SdkService::RegisterRoutes(http::Server& server) {
  auto impl = impl_;
  const std::vector<std::pair<std::string, std::string>> routes = {
      {"POST", "/control"},          {"GET", "/data"},
      {"GET", "/v2/front"},          {"GET", "/v2/rear"},
      {"GET", "/v2/screenshot"},     {"GET", "/status"},
      {"POST", "/start-mission"},    {"GET", "/checkpoints-list"},
      {"POST", "/checkpoints-list"}, {"POST", "/checkpoint-reached"},
      {"POST", "/end-mission"}};
  for (const auto& [method, path] : routes) {
    // Copying the service keeps the shared state alive for as long as the server holds it.
    server.Route(method, path, [self = *this](const Request& r) mutable { return self.Handle(r); });
  }
}

Response SdkService::Impl::Control(const Request& req) {
  Json body;
  try {
    body = Json::parse(req.body);
  } catch (const Json::exception&) {  // parse_error, or out_of_range for a number like 1e400
    throw http::BadRequest(
        "body is not JSON; expected {\"command\": {\"linear\": L, \"angular\": A}}");
  }
  if (!body.is_object()) {
    throw http::BadRequest("body must be a JSON object with a \"command\", got " +
                           JsonTypeName(body));
  }
  auto it = body.find("command");
  if (it == body.end() || it->is_null()) throw http::BadRequest("Command not provided");
  const Json& command = *it;
  if (!command.is_object()) {
    throw http::BadRequest("command must be an object {\"linear\", \"angular\", \"lamp\"}, got " +
                           JsonTypeName(command));
  }
  const double linear = std::clamp(CommandNumber(command, "linear"), -1.0, 1.0);
  const double angular = std::clamp(CommandNumber(command, "angular"), -1.0, 1.0);
  std::optional<int> lamp;
  if (auto l = command.find("lamp"); l != command.end() && !l->is_null()) {
    if (l->is_number()) {
      lamp = l->get<double>() != 0.0 ? 1 : 0;
    } else if (l->is_boolean()) {
      lamp = l->get<bool>() ? 1 : 0;
    } else {
      throw http::BadRequest("command.lamp must be 0 or 1, got " + JsonTypeName(*l));
    }
  }
  fleet.WithRover(index, [&](Rover& r) {
    r.SetCommand(linear, angular, lamp.value_or(r.telemetry().lamp), r.now_s());
  });
  {
    std::lock_guard lock(mutex);
    ++dispatched;
    ++delivered;
    last_delivered_unix_s = fleet.UnixTime();
  }
  return Response::MakeJson({{"message", "Command sent successfully"}});
}

Response SdkService::Impl::Data() {
  const Telemetry t = fleet.WithRover(index, [](Rover& r) { return r.telemetry(); });
  Json j = {
      {"battery", t.battery_pct},
      {"signal_level", t.signal_level},
      {"orientation", t.orientation_deg},
      {"lamp", t.lamp},
      {"speed", t.speed},
      {"gps_signal", t.gps_signal},
      {"latitude", t.latitude},
      {"longitude", t.longitude},
      {"vibration", t.vibration},
      {"timestamp", t.timestamp_s},
      {"accels", Records(t.accels)},
      {"gyros", Records(t.gyros)},
      {"mags", Records(t.mags)},
      {"rpms", Records(t.rpms)},
  };
  return Response::MakeJson(j);
}

// The SDK answers 503 when the browser cannot capture a frame; a failed render or encode here
// is the same condition, and a client is meant to retry it rather than treat it as a bug.
Response SdkService::Impl::CaptureFailed(bool rear, const std::exception& e) {
  const std::string message =
      std::string(rear ? "rear" : "front") + " frame capture failed: " + e.what();
  {
    std::lock_guard lock(mutex);
    CaptureHealth& h = rear ? rear_health : front_health;
    ++h.failures;
    h.last_error = message;
  }
  return Response::Error(503, message);
}

// A camera frame, or while RoverFaults::camera_stall is set, the one of the moment it began.
JpegFrame SdkService::Impl::Capture(bool rear) {
  const bool stall = fleet.WithRover(index, [](Rover& r) { return r.faults().camera_stall; });
  {
    std::lock_guard lock(mutex);
    std::optional<JpegFrame>& stalled = rear ? stalled_rear : stalled_front;
    if (!stall) {
      stalled.reset();
    } else if (stalled) {
      return *stalled;
    }
  }
  JpegFrame f = rear ? fleet.Rear(index) : fleet.Front(index);
  if (stall) {
    std::lock_guard lock(mutex);
    std::optional<JpegFrame>& stalled = rear ? stalled_rear : stalled_front;
    if (!stalled) stalled = f;
    return *stalled;
  }
  return f;
}

Response SdkService::Impl::Frame(bool rear) {
  JpegFrame f;
  try {
    f = Capture(rear);
  } catch (const std::exception& e) {
    return CaptureFailed(rear, e);
  }
  {
    std::lock_guard lock(mutex);
    ++captures;
  }
  return Response::MakeJson({{rear ? "rear_frame" : "front_frame", Base64Encode(f.jpeg)},
                             {"timestamp", f.timestamp_unix_s}});
}

Response SdkService::Impl::Screenshot() {
  JpegFrame front, rear;
  try {
    front = Capture(false);
  } catch (const std::exception& e) {
    return CaptureFailed(false, e);
  }
  try {
    rear = Capture(true);
  } catch (const std::exception& e) {
    return CaptureFailed(true, e);
  }
  {
    std::lock_guard lock(mutex);
    captures += 2;
  }
  return Response::MakeJson(
      {{"front_frame", Base64Encode(front.jpeg)},
       {"front_timestamp", front.timestamp_unix_s},
       {"rear_frame", Base64Encode(rear.jpeg)},
       {"rear_timestamp", rear.timestamp_unix_s},
       {"timestamp", std::max(front.timestamp_unix_s, rear.timestamp_unix_s)}});
}

Response SdkService::Impl::Status() {
  const double telemetry_s =
      fleet.WithRover(index, [](Rover& r) { return r.telemetry().timestamp_s; });
  const double now_unix = fleet.UnixTime();
  // Read before taking the SDK mutex, which /control needs too: the fleet's camera state is the
  // fleet's business and must never make a command wait.
  auto video = [&](bool rear) {
    // Capture is conceptually continuous (see Fleet::FrameAge_s), so the loop always runs.
    return Json{{"loop_running", true}, {"latest_frame_age_s", fleet.FrameAge_s(index, rear)}};
  };
  Json v = {{"front", video(false)}, {"rear", video(true)}};
  std::lock_guard lock(mutex);
  for (const auto& [name, h] :
       {std::pair{"front", &front_health}, std::pair{"rear", &rear_health}}) {
    v[name]["failures_total"] = h->failures;
    v[name]["last_error"] = h->last_error.empty() ? Json(nullptr) : Json(h->last_error);
  }
  Json rtm = {{"dispatched", dispatched},
              {"delivered", delivered},
              {"failed", failed},
              {"last_error", nullptr},
              {"last_delivered_at",
               last_delivered_unix_s >= 0 ? Json(last_delivered_unix_s) : Json(nullptr)}};
  v["front"]["captures_total"] = captures;
  v["rear"]["captures_total"] = captures;
  return Response::MakeJson({{"browser_ready", true},
                             {"browser_error", nullptr},
                             {"mission_started", mission_active},
                             {"rtm", rtm},
                             {"video", v},
                             {"ingest_connected", true},
                             {"telemetry_age_s", std::max(0.0, now_unix - telemetry_s)}});
}

Json SdkService::Impl::CheckpointsJson() const {
  Json list = Json::array();
  for (const auto& c : checkpoints) {
    list.push_back({{"id", c.id},
                    {"sequence", c.sequence},
                    {"latitude", FormatDeg(c.position.lat_deg)},
                    {"longitude", FormatDeg(c.position.lon_deg)}});
  }
  return {{"checkpoints_list", list}, {"latest_scanned_checkpoint", latest_scanned}};
}

Response SdkService::Impl::StartMission() {
  std::lock_guard lock(mutex);
  if (!mission_active) {
    // The game server lays checkpoints along the paths ahead of where the rover really is.
    const TruthSample truth = fleet.Truth(index);
    const World& world = fleet.world();
    std::mt19937_64 rng(fleet.options().seed * 1000003ULL + static_cast<uint64_t>(index) * 7919ULL +
                        static_cast<uint64_t>(missions_started));
    std::vector<Checkpoint> best;
    for (int attempt = 0; attempt < 12 && best.size() < 4; ++attempt) {
      const int count = std::uniform_int_distribution<int>(4, 6)(rng);
      std::vector<double> at_m;
      double total = 0;
      for (int k = 0; k < count; ++k) {
        total += std::uniform_real_distribution<double>(25.0, 60.0)(rng);
        at_m.push_back(total);
      }
      const auto walk = world.PathWalk(truth.pose.translation(), total + 1.0, rng);
      std::vector<Checkpoint> cps;
      double s = 0;
      std::size_t next = 0;
      for (std::size_t k = 1; k < walk.size() && next < at_m.size(); ++k) {
        const double seg = (walk[k] - walk[k - 1]).norm();
        while (next < at_m.size() && s + seg >= at_m[next]) {
          const double f = seg > 0 ? (at_m[next] - s) / seg : 0.0;
          const Eigen::Vector2d p = walk[k - 1] + f * (walk[k] - walk[k - 1]);
          Checkpoint c;
          c.sequence = static_cast<int>(next) + 1;
          c.id = 1000 * (index + 1) + 10 * missions_started + c.sequence;
          const geo::LatLon ll = world.frame().ToLatLon({p.x(), p.y(), 0.0});
          // The game server keeps exactly what it publishes: the 8-decimal strings.
          c.position = {std::stod(FormatDeg(ll.lat_deg)), std::stod(FormatDeg(ll.lon_deg)), 0.0};
          cps.push_back(c);
          ++next;
        }
        s += seg;
      }
      if (cps.size() > best.size()) best = std::move(cps);
    }
    if (best.empty()) {
      return Response::Error(500, "no path long enough for a mission near the rover");
    }
    checkpoints = std::move(best);
    latest_scanned = 0;
    mission_active = true;
    ++missions_started;
  }
  return Response::MakeJson(
      {{"message", "Mission started successfully"}, {"checkpoints_list", CheckpointsJson()}});
}

Response SdkService::Impl::CheckpointsList() {
  std::lock_guard lock(mutex);
  if (!mission_active) return Response::Error(400, kNoMission);
  return Response::MakeJson(CheckpointsJson());
}

Response SdkService::Impl::CheckpointReached() {
  const auto reported = fleet.WithRover(index, [](Rover& r) { return r.ReportedPosition(); });
  std::lock_guard lock(mutex);
  if (!mission_active) return Response::Error(400, kNoMission);
  const Checkpoint& next = checkpoints.at(static_cast<std::size_t>(latest_scanned));
  const double radius = options.checkpoint_radius_m;
  char error[96];
  std::snprintf(error, sizeof error, "Bot is not within %g meters from the checkpoint", radius);
  if (!reported) {
    // Without a fix the SDK forwards the 1000/1000 sentinel; the game server cannot place it.
    return Response::MakeJson(
        {{"detail", {{"error", error}, {"proximate_distance_to_checkpoint", "Unknown"}}}}, 400);
  }
  const double d = geo::GeodesicDistanceM(*reported, next.position);
  if (d > radius) {
    return Response::MakeJson(
        {{"detail", {{"error", error}, {"proximate_distance_to_checkpoint", d}}}}, 400);
  }
  latest_scanned = next.sequence;
  const bool completed = latest_scanned >= static_cast<int>(checkpoints.size());
  if (completed) {
    // The game server ends the ride with the last checkpoint.
    mission_active = false;
  }
  return Response::MakeJson({{"message", "Checkpoint reached successfully"},
                             {"next_checkpoint_sequence", next.sequence + 1},
                             {"mission_completed", completed}});
}

Response SdkService::Impl::EndMission() {
  // The SDK confirms a stop before it ends the ride.
  fleet.WithRover(index, [](Rover& r) { r.SetCommand(0, 0, r.telemetry().lamp, r.now_s()); });
  std::lock_guard lock(mutex);
  mission_active = false;
  checkpoints.clear();
  latest_scanned = 0;
  return Response::MakeJson({{"message", "Mission ended successfully"}});
}

}  // namespace erz::sim
