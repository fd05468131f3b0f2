// Logging setup of log.h.
#include "common/log.h"

#include <spdlog/sinks/stdout_color_sinks.h>

#include <algorithm>
#include <cctype>
#include <stdexcept>

#include "common/text.h"

namespace erz::log {

spdlog::level::level_enum ParseLevel(const std::string& name) {
  const std::string lower = AsciiLower(name);
  // spdlog::level::from_str maps unknown names to `off`, which would silence a service over a
  // typo, so the names are checked here.
  using L = spdlog::level::level_enum;
  if (lower == "trace") return L::trace;
  if (lower == "debug") return L::debug;
  if (lower == "info") return L::info;
  if (lower == "warn" || lower == "warning") return L::warn;
  if (lower == "error" || lower == "err") return L::err;
  if (lower == "critical") return L::critical;
  if (lower == "off") return L::off;
  throw std::invalid_argument("unknown log level '" + name +
                              "' (expected trace, debug, info, warn, error, critical or off)");
}

std::shared_ptr<spdlog::logger> SetupLogging(const std::string& service, const std::string& level) {
  const spdlog::level::level_enum parsed = ParseLevel(level);
  if (service.empty()) throw std::invalid_argument("SetupLogging: empty service name");
  auto logger = std::make_shared<spdlog::logger>(
      service, std::make_shared<spdlog::sinks::stderr_color_sink_mt>());
  logger->set_level(parsed);
  logger->set_pattern("%Y-%m-%d %H:%M:%S.%e [%n] [%^%l%$] %v");
  // Warnings and errors reach the terminal or journal at once even if the process dies next.
  logger->flush_on(spdlog::level::warn);
  spdlog::set_default_logger(logger);
  return logger;
}

}  // namespace erz::log
