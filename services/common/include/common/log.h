// Logging setup: every service logs through spdlog's default logger, named after the service.
#pragma once

#include <spdlog/formatter.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <string>

namespace erz::log {

// The level names a service accepts (--log-level, `log-level` in a config file), case-insensitive:
// trace, debug, info, warn (or warning), error (or err), critical, off.
// Throws std::invalid_argument naming `name` and the accepted names when it is none of them.
spdlog::level::level_enum ParseLevel(const std::string& name);

// How log lines look (--log-format):
//   kText  "2026-01-01 12:00:00.123 [service] [info] message" (local time)
//   kJson  one JSON object per line, for log collectors:
//          {"time":"2026-01-01T12:00:00.123Z","level":"info","logger":"service","message":"..."}
//          (time in RFC 3339, UTC; every string escaped as JSON, invalid UTF-8 replaced by
//          U+FFFD, so a message with quotes, newlines or control characters stays one line).
enum class Format { kText, kJson };

// "text" or "json" (case-insensitive). Throws std::invalid_argument naming `name` otherwise.
Format ParseFormat(const std::string& name);

// The formatter of Format::kJson, for any spdlog sink.
class JsonFormatter : public spdlog::formatter {
 public:
  void format(const spdlog::details::log_msg& msg, spdlog::memory_buf_t& dest) override;
  std::unique_ptr<spdlog::formatter> clone() const override;
};

// Makes a logger named `service` that writes to stderr in `format`, installs it as spdlog's
// default logger (replacing any earlier one; safe to call again) and returns it. Throws
// std::invalid_argument, before changing anything, when `level` is not a name ParseLevel
// accepts or `format` not one ParseFormat accepts.
std::shared_ptr<spdlog::logger> SetupLogging(const std::string& service, const std::string& level,
                                             const std::string& format = "text");

// Keeps a message that repeats from flooding the log: of the messages with the same key (a
// source location, say), at most `burst` per `window` are written; the rest are counted, and the
// first one written after them says how many were left out. Cyclone DDS, for one, logs every
// failed UDP send, about 50 lines a second per robot while a link is down. Thread-safe.
class RepeatLimiter {
 public:
  using Clock = std::chrono::steady_clock;
  RepeatLimiter(int burst, Clock::duration window);

  struct Decision {
    bool write = false;
    std::int64_t suppressed_before = 0;  // left out since the last one written (when write)
  };
  Decision Admit(const std::string& key, Clock::time_point now);

 private:
  struct Site {
    Clock::time_point window_start{};
    int written = 0;
    std::int64_t suppressed = 0;
  };
  const int burst_;
  const Clock::duration window_;
  std::mutex mu_;
  std::map<std::string, Site> sites_;
};

}  // namespace erz::log
