// Strict reading of fleetd's JSON bodies: every check throws http::BadRequest naming the field
// and what was expected (answered as 400 {"detail": ...}), so a handler reads only values that
// have the right type, range and size. Unknown keys are refused too: a misspelt optional field
// must not be silently ignored.
#pragma once

#include <initializer_list>
#include <optional>
#include <string>
#include <string_view>

#include "common/http.h"

namespace erz::fleetd::body {

using http::Json;

// The body as a JSON object with keys only from `allowed`.
Json Object(const http::Request& req, std::initializer_list<std::string_view> allowed);
// `j` (named `what` in errors) as an object with keys only from `allowed`.
const Json& Object(const Json& j, std::string_view what,
                   std::initializer_list<std::string_view> allowed);

// A required string of 1..max_chars characters.
std::string String(const Json& o, std::string_view key, std::size_t max_chars);
// A robot, mission or session id: 1..64 of [A-Za-z0-9._:-].
std::string Id(const Json& o, std::string_view key);
bool IsId(std::string_view s);
// A finite number in [lo, hi]; OptNumber: nullopt when absent (null is refused).
double Number(const Json& o, std::string_view key, double lo, double hi);
std::optional<double> OptNumber(const Json& o, std::string_view key, double lo, double hi);
bool OptBool(const Json& o, std::string_view key, bool fallback);
// An array of min..max elements.
const Json& Array(const Json& o, std::string_view key, std::size_t min, std::size_t max);

}  // namespace erz::fleetd::body
