// What the fuzz harnesses (tests/fuzz/*_fuzz.cc) share: the entry point libFuzzer calls, and
// FUZZ_CHECK for the invariants they check beside "no crash, no UB, no leak".
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string_view>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size);

namespace erz::fuzz {

// The input as text (parsers of text take a std::string or std::string_view).
inline std::string_view AsText(const uint8_t* data, size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

// A broken invariant is a finding: it aborts, which libFuzzer saves as a crash input and the
// replay test reports as a failure.
[[noreturn]] inline void InvariantFailed(const char* what, const char* file, int line) {
  std::fprintf(stderr, "%s:%d: fuzz invariant failed: %s\n", file, line, what);
  std::abort();
}

}  // namespace erz::fuzz

#define FUZZ_CHECK(cond) \
  ((cond) ? static_cast<void>(0) : ::erz::fuzz::InvariantFailed(#cond, __FILE__, __LINE__))
