// What the integration tests that drive a simulated rover share: the options of a child process
// on the test's DDS discovery Tag, and the rover's last received command as the simulator's
// truth API (/sim/truth, which no part of the fleet reads) shows it.
#pragma once

#include <chrono>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>

#include "common/child_process.h"
#include "common/http.h"

namespace erz::testing {

// A child on DDS discovery Tag `tag` (CYCLONEDDS_URI unset: each program takes --dds-config),
// stdout captured, stderr into `log_file` (shown when a test fails).
inline ChildOptions TaggedChild(const std::string& tag, const std::filesystem::path& log_file) {
  ChildOptions o;
  o.env = {{"ERZ_DDS_TAG", tag}};
  o.unset_env = {"CYCLONEDDS_URI"};
  o.capture_stdout = true;
  o.log_file = log_file;
  return o;
}

// A /sim/truth "last_command": moving when linear or angular is not 0; stopped when it is a
// command of 0/0 (no command at all is neither).
inline bool Moving(const nlohmann::json& c) {
  return c.is_object() && (c.at("linear").get<double>() != 0 || c.at("angular").get<double>() != 0);
}
inline bool Stopped(const nlohmann::json& c) { return c.is_object() && !Moving(c); }

// Rover 0's last received command once it satisfies `pred` and came after simulated time
// `after_t_s`, polled every 20 ms until `timeout`.
inline std::optional<nlohmann::json> WaitRoverCommand(
    http::Client& sim_api, const std::function<bool(const nlohmann::json&)>& pred,
    double after_t_s, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    const nlohmann::json c = sim_api.Get("/sim/truth?rover=0").JsonBody()["last_command"];
    if (c.is_object() && c["t_s"].get<double>() > after_t_s && pred(c)) return c;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // the poll period
  }
  return std::nullopt;
}

}  // namespace erz::testing
