// Logging setup: every service logs through spdlog's default logger, named after the service.
#pragma once

#include <spdlog/spdlog.h>

#include <memory>
#include <string>

namespace erz::log {

// The level names a service accepts (--log-level, `log-level` in a config file), case-insensitive:
// trace, debug, info, warn (or warning), error (or err), critical, off.
// Throws std::invalid_argument naming `name` and the accepted names when it is none of them.
spdlog::level::level_enum ParseLevel(const std::string& name);

// Makes a logger named `service` that writes to stderr as
// "2026-01-01 12:00:00.123 [service] [info] message", installs it as spdlog's default logger
// (replacing any earlier one; safe to call again) and returns it. Throws std::invalid_argument,
// before changing anything, when `level` is not a name ParseLevel accepts.
std::shared_ptr<spdlog::logger> SetupLogging(const std::string& service, const std::string& level);

}  // namespace erz::log
