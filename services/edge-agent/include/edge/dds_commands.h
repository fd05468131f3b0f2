// The commands the agent takes from DDS, checked and converted before anything acts on them (no
// I/O): a TeleopCommand sample into the relay's TeleopValue, a MissionCommand's waypoints into
// the mission's. Every field of a sample is outside input (any robot or service on the domain
// may write one), so NaN, infinities, out-of-range values and oversized strings are expected.
#pragma once

#include <cstddef>
#include <optional>
#include <string>
#include <vector>

#include "edge/teleop_relay.h"
#include "fleet.h"
#include "mission/mission.h"

namespace erz::edge {

// The longest teleop session id the agent takes (it goes into the episode's metadata).
inline constexpr std::size_t kMaxSessionIdChars = 128;

// The relay's view of a teleop sample: linear and angular clamped to [-1, 1], a NaN or infinite
// one read as 0 (stop). nullopt, with *why set when `why` is given, for a sample that is never a
// command: an empty session id, or one longer than kMaxSessionIdChars.
std::optional<TeleopValue> TeleopFromSample(const erz_fleet_TeleopCommand& sample,
                                            std::string* why = nullptr);

// A mission command's waypoints. Throws std::invalid_argument naming the waypoint (1-based) for
// a heading that is not finite or a radius that is negative or not finite; latitude and
// longitude are checked where the mission starts (the MissionRunner refuses an invalid one).
std::vector<mission::MissionWaypoint> WaypointsFromDds(const dds_sequence_erz_fleet_Waypoint& seq);

}  // namespace erz::edge
