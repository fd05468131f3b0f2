// Where the integration tests find the programs and the repository, and the DDS discovery tags
// that keep parallel runs apart. Needs the compile definitions ERZ_BIN_DIR and ERZ_SOURCE_DIR
// (tests/CMakeLists.txt).
#pragma once

#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <random>
#include <string>

#include "common/clock.h"

namespace erz::testing {

// build/bin, where the programs under test are.
inline const std::string kBin = ERZ_BIN_DIR;
// The DDS configuration for loopback-only runs (deploy/dds/loopback.xml).
inline const std::filesystem::path kLoopback =
    std::filesystem::path(ERZ_SOURCE_DIR) / "deploy" / "dds" / "loopback.xml";

// A discovery tag no other test (in this or another process) uses: parallel ctest runs of the
// same test must not hear each other.
inline std::string UniqueTag(const std::string& prefix = "it") {
  static std::atomic<int> counter{0};
  return prefix + "-" + std::to_string(::getpid()) + "-" + std::to_string(counter++) + "-" +
         std::to_string(std::random_device{}() % 100000);
}

// Wall-clock Unix seconds (a command's sent time, as the fleet stamps it).
inline double UnixNow() { return NowUnixS(); }

}  // namespace erz::testing
