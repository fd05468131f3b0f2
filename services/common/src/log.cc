// Logging setup of log.h.
#include "common/log.h"

#include <spdlog/sinks/stdout_color_sinks.h>
#include <time.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>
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

Format ParseFormat(const std::string& name) {
  const std::string lower = AsciiLower(name);
  if (lower == "text") return Format::kText;
  if (lower == "json") return Format::kJson;
  throw std::invalid_argument("unknown log format '" + name + "' (expected text or json)");
}

namespace {

// `s` as a JSON string; nlohmann escapes quotes, backslashes and control characters and, with
// `replace`, turns invalid UTF-8 into U+FFFD instead of throwing.
void AppendJsonString(std::string_view s, spdlog::memory_buf_t& dest) {
  const std::string quoted =
      nlohmann::json(std::string(s)).dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  dest.append(quoted.data(), quoted.data() + quoted.size());
}

void Append(std::string_view s, spdlog::memory_buf_t& dest) {
  dest.append(s.data(), s.data() + s.size());
}

}  // namespace

void JsonFormatter::format(const spdlog::details::log_msg& msg, spdlog::memory_buf_t& dest) {
  using namespace std::chrono;
  const auto since_epoch = msg.time.time_since_epoch();
  const auto secs = duration_cast<seconds>(since_epoch);
  const auto ms = duration_cast<milliseconds>(since_epoch - secs).count();
  const std::time_t t = static_cast<std::time_t>(secs.count());
  std::tm tm{};
  gmtime_r(&t, &tm);
  char time_buf[80];
  std::snprintf(time_buf, sizeof time_buf, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, static_cast<int>(ms));
  Append("{\"time\":\"", dest);
  Append(time_buf, dest);
  Append("\",\"level\":", dest);
  const auto level = spdlog::level::to_string_view(msg.level);
  AppendJsonString(std::string_view(level.data(), level.size()), dest);
  Append(",\"logger\":", dest);
  AppendJsonString(std::string_view(msg.logger_name.data(), msg.logger_name.size()), dest);
  Append(",\"message\":", dest);
  AppendJsonString(std::string_view(msg.payload.data(), msg.payload.size()), dest);
  Append("}\n", dest);
}

std::unique_ptr<spdlog::formatter> JsonFormatter::clone() const {
  return std::make_unique<JsonFormatter>();
}

std::shared_ptr<spdlog::logger> SetupLogging(const std::string& service, const std::string& level,
                                             const std::string& format) {
  const spdlog::level::level_enum parsed = ParseLevel(level);
  const Format parsed_format = ParseFormat(format);
  if (service.empty()) throw std::invalid_argument("SetupLogging: empty service name");
  auto logger = std::make_shared<spdlog::logger>(
      service, std::make_shared<spdlog::sinks::stderr_color_sink_mt>());
  logger->set_level(parsed);
  if (parsed_format == Format::kJson) {
    logger->set_formatter(std::make_unique<JsonFormatter>());
  } else {
    logger->set_pattern("%Y-%m-%d %H:%M:%S.%e [%n] [%^%l%$] %v");
  }
  // Warnings and errors reach the terminal or journal at once even if the process dies next.
  logger->flush_on(spdlog::level::warn);
  spdlog::set_default_logger(logger);
  return logger;
}

RepeatLimiter::RepeatLimiter(int burst, Clock::duration window) : burst_(burst), window_(window) {
  if (burst < 1) throw std::invalid_argument("RepeatLimiter: burst must be at least 1");
  if (window <= Clock::duration::zero()) {
    throw std::invalid_argument("RepeatLimiter: window must be positive");
  }
}

RepeatLimiter::Decision RepeatLimiter::Admit(const std::string& key, Clock::time_point now) {
  std::lock_guard lock(mu_);
  Site& site = sites_[key];
  if (site.written == 0 || now - site.window_start >= window_) {
    site.window_start = now;
    site.written = 0;
  }
  if (site.written >= burst_) {
    ++site.suppressed;
    return {};
  }
  ++site.written;
  const Decision d{.write = true, .suppressed_before = site.suppressed};
  site.suppressed = 0;
  return d;
}

}  // namespace erz::log
