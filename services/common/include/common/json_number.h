// Numbers read from JSON that other programs wrote: the SDK sends some numbers as strings (old
// versions: "timestamp", "latitude"), so a number or a numeric string counts.
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <string>

namespace erz {

// `v` as a number: a JSON number, or a string std::stod reads whole ("12.5"); nullopt otherwise
// (null, a bool, an object, "abc", "12abc").
inline std::optional<double> JsonNumber(const nlohmann::json& v) {
  if (v.is_number()) return v.get<double>();
  if (v.is_string()) {
    const std::string& s = v.get_ref<const std::string&>();
    try {
      std::size_t used = 0;
      const double d = std::stod(s, &used);
      if (used == s.size()) return d;
    } catch (const std::exception&) {
    }
  }
  return std::nullopt;
}

// The field `key` of the object `j` as a number (JsonNumber); `fallback` when `j` is not an
// object, or the field is missing or not a number.
inline double NumberOr(const nlohmann::json& j, const char* key, double fallback) {
  if (!j.is_object()) return fallback;
  const auto it = j.find(key);
  if (it == j.end()) return fallback;
  return JsonNumber(*it).value_or(fallback);
}

}  // namespace erz
