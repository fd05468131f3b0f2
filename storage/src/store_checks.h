// Argument checks and JSON helpers shared by the Store implementations (sqlite_store.cc,
// pg_store.cc), so both refuse the same bad input with the same messages.
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <initializer_list>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <string_view>

#include "common/sha256.h"
#include "storage/errors.h"
#include "storage/records.h"

namespace erz::storage::internal {

// ---- Validation at the boundary: std::invalid_argument naming the field. ----

inline std::string Where(std::string_view op, std::string_view field, std::ptrdiff_t row = -1) {
  std::string s(op);
  if (row >= 0) s += ": row " + std::to_string(row);
  return s + ": " + std::string(field);
}

inline void RequireNonEmpty(std::string_view op, std::string_view field, const std::string& v) {
  if (v.empty()) throw std::invalid_argument(Where(op, field) + " must not be empty");
}

inline void RequireFinite(std::string_view op, std::string_view field, double v,
                          std::ptrdiff_t row = -1) {
  if (!std::isfinite(v)) {
    throw std::invalid_argument(Where(op, field, row) + " must be finite, got " +
                                std::to_string(v));
  }
}

// WaitForJobs's timeout: finite and >= 0 (0 only looks for what has arrived).
inline void RequireWaitTimeout(double timeout_s) {
  if (!std::isfinite(timeout_s) || timeout_s < 0) {
    throw std::invalid_argument("WaitForJobs: timeout_s must be finite and >= 0, got " +
                                std::to_string(timeout_s));
  }
}

// A timeout in seconds as a steady-clock duration (at most a year, so the cast stays defined).
inline std::chrono::steady_clock::duration WaitDuration(double timeout_s) {
  return std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(std::min(timeout_s, 86400.0 * 365)));
}

inline void RequireNonNegative(std::string_view op, std::string_view field, std::int64_t v,
                               std::ptrdiff_t row = -1) {
  if (v < 0) {
    throw std::invalid_argument(Where(op, field, row) + " must be >= 0, got " + std::to_string(v));
  }
}

inline void RequireOneOf(std::string_view op, std::string_view field, const std::string& v,
                         std::initializer_list<std::string_view> allowed, std::ptrdiff_t row = -1) {
  for (auto a : allowed) {
    if (v == a) return;
  }
  std::string list;
  for (auto a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
  throw std::invalid_argument(Where(op, field, row) + " is '" + v + "'; expected one of " + list);
}

inline const std::initializer_list<std::string_view> kSources = {"teleop", "frodobots", "sim"};
inline const std::initializer_list<std::string_view> kRoles = {"admin", "operator", "gamer",
                                                               "viewer"};
inline const std::initializer_list<std::string_view> kTokenKinds = {"api", "session"};

inline void RequireTokenHash(std::string_view op, const std::string& hash) {
  if (!IsSha256Hex(hash)) {
    throw std::invalid_argument(Where(op, "hash") + " must be 64 lower-case hex digits");
  }
}
inline const std::initializer_list<std::string_view> kStatuses = {"receiving", "complete",
                                                                  "failed"};
inline const std::initializer_list<std::string_view> kWorkStates = {
    "queued", "underway", "completed", "failed", "canceled"};

inline const std::initializer_list<std::string_view> kMissionStates = {
    "dispatched", "queued", "underway", "completed", "failed", "canceled"};

inline const std::initializer_list<std::string_view> kGameStates = {"starting", "playing", "won",
                                                                    "ended", "failed"};

// A mission state's place in its life: only later places replace earlier ones.
inline int MissionStateRank(std::string_view state) {
  if (state == "dispatched") return 0;
  if (state == "queued") return 1;
  if (state == "underway") return 2;
  return 3;  // completed, failed, canceled: final
}

inline const std::initializer_list<std::string_view> kJobStates = {"queued", "running", "done",
                                                                   "failed", "dead"};

// The longest a failed job waits before its next attempt, whatever its backoff_s.
inline constexpr double kMaxBackoffS = 600;

inline nlohmann::json ParseMeta(const std::string& text, std::string_view op) {
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw StorageError(std::string(op) + ": stored meta is not JSON: " + e.what());
  }
}

// Serializes a caller's JSON; a value that cannot be written (invalid UTF-8 in a string) is a
// bad argument, not a storage failure.
inline std::string DumpJson(std::string_view op, std::string_view field, const nlohmann::json& j) {
  try {
    return j.dump();
  } catch (const nlohmann::json::exception& e) {
    throw std::invalid_argument(Where(op, field) + " cannot be serialized: " + e.what());
  }
}

inline void RequireObject(std::string_view op, std::string_view field, const nlohmann::json& j) {
  if (!j.is_object()) {
    throw std::invalid_argument(Where(op, field) + " must be a JSON object, got " +
                                std::string(j.type_name()));
  }
}

inline std::string FormatSeconds(double s) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3f s", s);
  return buf;
}

inline nlohmann::json ParseJson(const std::string& text, std::string_view where,
                                std::string_view field) {
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw StorageError(std::string(where) + ": stored " + std::string(field) +
                       " is not JSON: " + e.what());
  }
}

inline void RequirePositive(std::string_view op, std::string_view field, double v) {
  if (!(std::isfinite(v) && v > 0)) {
    throw std::invalid_argument(Where(op, field) + " must be finite and > 0, got " +
                                std::to_string(v));
  }
}

inline void RequireVersion(std::string_view op, int version) {
  if (version < 1) {
    throw std::invalid_argument(Where(op, "version") + " must be >= 1, got " +
                                std::to_string(version));
  }
}

inline std::string LeaseWhat(std::string_view op, const JobLease& lease) {
  return std::string(op) + "(job " + std::to_string(lease.job_id) + ", token " +
         std::to_string(lease.token) + ")";
}

// ---- Job counts: a (state, count) row of `GROUP BY state` added to its field. ----

inline void AddJobCount(JobCounts& c, std::string_view state, std::int64_t n) {
  if (state == "queued") c.queued += n;
  if (state == "running") c.running += n;
  if (state == "done") c.done += n;  // live and archived rows both
  if (state == "failed") c.failed += n;
  if (state == "dead") c.dead += n;
}

}  // namespace erz::storage::internal
