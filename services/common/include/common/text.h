// Small text helpers shared by the services.
#pragma once

#include <string>

namespace erz {

// `s` with its ASCII letters lowered (HTTP field names, level names, CSV headers); other bytes
// are left as they are (locale-independent).
inline std::string AsciiLower(std::string s) {
  for (char& c : s) {
    if (c >= 'A' && c <= 'Z') c = static_cast<char>(c - 'A' + 'a');
  }
  return s;
}

}  // namespace erz
