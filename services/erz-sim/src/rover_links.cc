// The gamers' transport to a rover's SDK API (see sim/gamer.h): over HTTP, in process, and with
// POST /control going out as DDS TeleopCommands. The gamer's driving logic (gamer.cc) talks only
// to the RoverLink interface, so it runs the same over any of them.
#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <stdexcept>
#include <utility>

#include "common/text.h"
#include "sim/gamer.h"
#include "sim/sdk.h"

namespace erz::sim {

HttpRoverLink::HttpRoverLink(uint16_t port, std::string api_key, const std::string& host) {
  http::ClientOptions options;
  if (!api_key.empty()) options.default_headers["Authorization"] = "Bearer " + api_key;
  client_ = std::make_unique<http::Client>("http://" + host + ":" + std::to_string(port),
                                           std::move(options));
}

HttpRoverLink::~HttpRoverLink() = default;

http::ClientResponse HttpRoverLink::Call(const std::string& method, const std::string& target,
                                         const nlohmann::json& body) {
  if (method == "GET") return client_->Get(target);
  return client_->Post(target, body.is_null() ? nlohmann::json::object() : body);
}

DirectRoverLink::DirectRoverLink(SdkService& sdk, std::string api_key)
    : sdk_(sdk), api_key_(std::move(api_key)) {}

http::ClientResponse DirectRoverLink::Call(const std::string& method, const std::string& target,
                                           const nlohmann::json& body) {
  http::Request request;
  request.method = method;
  request.target = target;
  const auto q = target.find('?');
  request.path = target.substr(0, q);
  if (q != std::string::npos) {
    // Our own targets carry no escaped characters, so a plain split is enough.
    std::string rest = target.substr(q + 1);
    std::size_t start = 0;
    while (start <= rest.size()) {
      const auto amp = rest.find('&', start);
      const std::string kv = rest.substr(start, amp == std::string::npos ? amp : amp - start);
      if (!kv.empty()) {
        const auto eq = kv.find('=');
        request.query[kv.substr(0, eq)] = eq == std::string::npos ? "" : kv.substr(eq + 1);
      }
      if (amp == std::string::npos) break;
      start = amp + 1;
    }
  }
  if (method != "GET") {
    request.body = (body.is_null() ? nlohmann::json::object() : body).dump();
    request.headers["content-type"] = "application/json";
  }
  if (!api_key_.empty()) request.headers["authorization"] = "Bearer " + api_key_;

  http::Response response;
  try {
    response = sdk_.Handle(request);
  } catch (const http::BadRequest& e) {
    response = http::Response::Error(400, e.what());
  } catch (const std::exception& e) {
    // The HTTP server would answer 500 here; the direct link must behave the same.
    response = http::Response::Error(500, e.what());
  }
  http::ClientResponse out;
  out.status = response.status;
  out.body = std::move(response.body);
  for (const auto& [k, v] : response.headers) {
    out.headers[AsciiLower(k)] = v;
  }
  out.headers["content-type"] = response.content_type;
  return out;
}

namespace {

double UnixNowS() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

http::ClientResponse JsonAnswer(int status, const nlohmann::json& body) {
  http::ClientResponse out;
  out.status = status;
  out.body = body.dump();
  out.headers["content-type"] = "application/json";
  return out;
}

}  // namespace

DdsTeleopLink::DdsTeleopLink(std::shared_ptr<TeleopWriter> writer, std::string robot_id,
                             std::string session_prefix, std::unique_ptr<RoverLink> sdk)
    : writer_(std::move(writer)),
      robot_id_(std::move(robot_id)),
      session_prefix_(std::move(session_prefix)),
      sdk_(std::move(sdk)) {
  if (!writer_) throw std::invalid_argument("DdsTeleopLink: the teleop writer must not be null");
  if (robot_id_.empty()) throw std::invalid_argument("DdsTeleopLink: robot_id must not be empty");
  if (session_prefix_.empty()) {
    throw std::invalid_argument("DdsTeleopLink: session_prefix must not be empty");
  }
  if (!sdk_) throw std::invalid_argument("DdsTeleopLink: the SDK link must not be null");
  writer_->AddRobot(robot_id_);  // this robot's DDS writer from now on, matching its agent early
}

http::ClientResponse DdsTeleopLink::Call(const std::string& method, const std::string& target,
                                         const nlohmann::json& body) {
  const std::string path = target.substr(0, target.find('?'));
  if (method != "POST" || path != "/control") {
    http::ClientResponse answer = sdk_->Call(method, target, body);
    if (method == "POST" && path == "/start-mission" && answer.status == 200) {
      if (mission_in_session_ && session_used_) {
        ++session_number_;  // a further mission: the agent records it as a new episode
        session_used_ = false;
      }
      mission_in_session_ = true;
    }
    return answer;
  }

  const nlohmann::json none;
  const nlohmann::json& command =
      body.is_object() && body.contains("command") ? body.at("command") : none;
  const nlohmann::json& linear =
      command.is_object() && command.contains("linear") ? command.at("linear") : none;
  const nlohmann::json& angular =
      command.is_object() && command.contains("angular") ? command.at("angular") : none;
  if (!linear.is_number() || !angular.is_number() || !std::isfinite(linear.get<double>()) ||
      !std::isfinite(angular.get<double>())) {
    return JsonAnswer(400,
                      {{"detail", "command.linear and command.angular must be finite numbers"}});
  }
  const nlohmann::json& lamp = command.contains("lamp") ? command.at("lamp") : none;
  if (!session_used_) {
    session_id_ = session_prefix_ + "-" + std::to_string(session_number_);
    seq_ = 0;
    session_used_ = true;
  }
  dds::Owned<erz_fleet_TeleopCommand> c;
  dds::Assign(c->robot_id, robot_id_);
  dds::Assign(c->session_id, session_id_);
  c->seq = ++seq_;
  c->linear = std::clamp(linear.get<double>(), -1.0, 1.0);
  c->angular = std::clamp(angular.get<double>(), -1.0, 1.0);
  c->lamp = lamp.is_boolean() ? lamp.get<bool>() : (lamp.is_number() && lamp.get<double>() != 0);
  c->sent_unix_s = UnixNowS();
  try {
    writer_->Write(*c);
  } catch (const std::exception& e) {
    throw std::runtime_error("teleop command for " + robot_id_ + " not written: " + e.what());
  }
  ++commands_written_;
  return JsonAnswer(200, {{"message", "Command sent successfully"}});
}

}  // namespace erz::sim
