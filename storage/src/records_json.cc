// Records as JSON (storage/records_json.h).
#include "storage/records_json.h"

#include <cmath>
#include <cstdio>
#include <ctime>

namespace erz::storage {
namespace {

nlohmann::json TimeOrNull(double unix_s) {
  return std::isfinite(unix_s) && unix_s > 0 ? nlohmann::json(IsoTime(unix_s))
                                             : nlohmann::json(nullptr);
}

nlohmann::json EpisodeOf(const Job& j) {
  const auto it = j.payload.find("episode");
  return it != j.payload.end() && it->is_string() ? *it : nlohmann::json(nullptr);
}

}  // namespace

std::string IsoTime(double unix_s) {
  if (!std::isfinite(unix_s)) return "";
  const std::time_t t = static_cast<std::time_t>(std::floor(unix_s));
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[40];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%S", &tm);
  char ms[8];
  std::snprintf(ms, sizeof ms, ".%03dZ",
                static_cast<int>(std::floor((unix_s - std::floor(unix_s)) * 1000)));
  return std::string(buf) + ms;
}

std::string DistanceSource(const Episode& e) {
  const auto it = e.meta.find("distance_source");
  return e.meta.is_object() && it != e.meta.end() && it->is_string() ? it->get<std::string>()
                                                                     : "unknown";
}

nlohmann::json EpisodeJson(const Episode& e, bool with_meta) {
  nlohmann::json j = {
      {"id", e.id},
      {"robot_id", e.robot_id},
      {"source", e.source},
      {"status", e.status},
      {"started_at", IsoTime(e.started_unix_s)},
      {"started_unix_s", e.started_unix_s},
      {"ended_at", std::isfinite(e.ended_unix_s) ? nlohmann::json(IsoTime(e.ended_unix_s))
                                                 : nlohmann::json(nullptr)},
      {"duration_s", e.duration_s},
      {"n_samples", e.n_samples},
      {"n_frames", e.n_frames},
      {"distance_m", e.distance_m},
      {"distance_source", DistanceSource(e)}};
  if (with_meta) j["meta"] = e.meta;
  return j;
}

nlohmann::json JobJson(const Job& j, bool full) {
  nlohmann::json out = {{"id", j.id},
                        {"kind", j.kind},
                        {"state", j.state},
                        {"attempts", j.attempts},
                        {"max_attempts", j.max_attempts},
                        {"priority", j.priority},
                        {"episode", EpisodeOf(j)},
                        {"created", TimeOrNull(j.created_unix_s)},
                        {"updated", TimeOrNull(j.updated_unix_s)},
                        {"updated_unix_s", j.updated_unix_s},
                        {"worker", j.worker},
                        {"error", j.error}};
  if (!full) return out;
  out["payload"] = j.payload;
  out["dedupe_key"] = j.dedupe_key;
  out["backoff_s"] = j.backoff_s;
  out["created_unix_s"] = j.created_unix_s;
  out["run_after"] = TimeOrNull(j.run_after_unix_s);
  out["lease_token"] = j.lease_token;
  out["lease_until"] = TimeOrNull(j.lease_until_unix_s);
  out["heartbeat"] = TimeOrNull(j.heartbeat_unix_s);
  out["result"] = j.result;
  return out;
}

}  // namespace erz::storage
