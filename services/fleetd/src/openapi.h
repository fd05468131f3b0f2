// The API's OpenAPI 3.1 document, proto/fleetd-openapi.json, compiled into fleetd (so the
// binary serves the document it was built with, from anywhere it is installed).
#pragma once

#include <string_view>

namespace erz::fleetd {

std::string_view OpenApiDocument();

}  // namespace erz::fleetd
