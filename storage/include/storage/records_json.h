// The Store's records as JSON, the one shape fleetctl's --json output and fleetd's API share.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "storage/records.h"

namespace erz::storage {

// "2024-01-15T09:30:00.000Z" (UTC, milliseconds); "" for a non-finite time.
std::string IsoTime(double unix_s);

// What an episode's distance_m was measured from: "smoothed" (the smooth stage's track), "gps"
// (the raw fixes' running medians, geo::GpsPathLengthM) or "unknown" (stored before episodes
// said).
std::string DistanceSource(const Episode& e);

// {"id", "robot_id", "source", "status", "started_at", "started_unix_s", "ended_at",
//  "duration_s", "n_samples", "n_frames", "distance_m", "distance_source"} (+ "meta").
nlohmann::json EpisodeJson(const Episode& e, bool with_meta);

// A job's summary {"id", "kind", "state", "attempts", "max_attempts", "priority", "episode",
// "created", "updated", "updated_unix_s", "worker", "error"}; with `full` also its payload,
// dedupe key, backoff, lease and result.
nlohmann::json JobJson(const Job& j, bool full);

}  // namespace erz::storage
