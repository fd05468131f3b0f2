// Internal to erz_mission: what the controller and the runner share.
#pragma once

#include "mission/mission.h"

namespace erz::mission::internal {

// Throws std::invalid_argument naming the bad field.
void CheckControllerOptions(const ControllerOptions& options);

// Clips v to [0, max_linear] and w to [-max_angular, max_angular], scales both by one factor so
// that neither exceeds max_command, then applies the deadband fix (mission/mission.h).
DriveCommand ShapeCommand(double v, double w, const ControllerOptions& options);

}  // namespace erz::mission::internal
