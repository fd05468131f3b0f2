// Deterministic seeding and the small random draws used across the simulator and tools.
//
// Everything random in the project is drawn from std::mt19937_64 streams seeded by MixSeed, so
// that (seed, entity, purpose) always gives the same stream and different purposes never share
// one.
#pragma once

#include <array>
#include <cstdint>
#include <random>

namespace erz::rnd {

// splitmix64: a fast, well-mixed 64-bit hash (also used for procedural noise).
inline uint64_t SplitMix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

// Seed of the independent stream for `entity` (a rover, a gamer, a ride) and `purpose` under
// `seed`.
inline uint64_t MixSeed(uint64_t seed, uint64_t entity, uint64_t purpose = 0) {
  return SplitMix64(SplitMix64(seed) ^ SplitMix64(entity + 0x1000) ^ SplitMix64(purpose));
}

inline double Uniform(std::mt19937_64& rng, double lo, double hi) {
  return std::uniform_real_distribution<double>(lo, hi)(rng);
}

// True with probability p.
inline bool Chance(std::mt19937_64& rng, double p) { return Uniform(rng, 0.0, 1.0) < p; }

// A zero-mean normal draw.
inline double Gauss(std::mt19937_64& rng, double sigma = 1.0) {
  return std::normal_distribution<double>(0.0, sigma)(rng);
}

// Two independent zero-mean normal draws {x, y}, y drawn first. Why a function: in
// `Vector2d(Gauss(rng), Gauss(rng))` the order of the draws is the compiler's (a call's
// arguments, like the operands of + or *, are unsequenced), and the same seed then gives GCC
// and Clang different rides. y first is the order GCC took, so rides stay what they were.
// Every expression with two draws in this project is written with one draw per statement or a
// braced list (evaluated left to right), never as the operands of a call or an operator.
inline std::array<double, 2> GaussPair(std::mt19937_64& rng, double sigma = 1.0) {
  const double y = Gauss(rng, sigma);
  const double x = Gauss(rng, sigma);
  return {x, y};
}

}  // namespace erz::rnd
