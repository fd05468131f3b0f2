// The Earth Rovers SDK API of one simulated rover, independent of transport: the HTTP server
// routes requests here, and in-process users (batch generation, tests) call Handle directly, so
// both see exactly the same answers. Endpoints and bodies follow
// shared/reference/earth-rovers-sdk.md.
#pragma once

#include <memory>
#include <optional>
#include <string>

#include "common/http.h"

namespace erz::sim {

class Fleet;

struct SdkOptions {
  std::string api_key;  // when set, every call needs "Authorization: Bearer <api_key>"
  double checkpoint_radius_m = 15.0;
};

class SdkService {
 public:
  SdkService(Fleet& fleet, int rover_index, SdkOptions options);
  // Answers one request: POST /control, GET /data, GET /v2/front, /v2/rear, /v2/screenshot,
  // GET /status, POST /start-mission, GET /checkpoints-list, POST /checkpoint-reached,
  // POST /end-mission; 404 for anything else; 401 without the key when one is set; 503
  // {"detail": ...} when /v2/front, /v2/rear or /v2/screenshot cannot capture (render or
  // encode) a frame, which /status then counts in video.<camera>.failures_total. Faults
  // injected into the rover (RoverFaults, POST /sim/fault) change the answers: sdk_error makes
  // every GET answer 500 (POST /control still works); camera_stall repeats the frame of the
  // moment the stall began, timestamp included.
  http::Response Handle(const http::Request& request);
  // Registers every endpoint on `server` (which then calls Handle).
  void RegisterRoutes(http::Server& server);
  // The API-key check alone: nullopt when the request may proceed, else the 401 answer. Use it
  // as ServerOptions::before so that unknown paths, too, answer 401 without the key.
  std::optional<http::Response> Authorize(const http::Request& request) const;
  int rover_index() const;

 private:
  struct Impl;
  std::shared_ptr<Impl> impl_;
};

}  // namespace erz::sim
