// Wall-clock time as the store and the wire use it: Unix seconds, a double.
#pragma once

#include <chrono>

namespace erz {

inline double NowUnixS() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

}  // namespace erz
