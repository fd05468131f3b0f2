// GamerPool (see sim/gamer.h): wires each gamer to its rover over a direct, HTTP or DDS link and
// ticks them all from one thread on the simulated clock.
#include <algorithm>
#include <chrono>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>

#include "sim/fleet.h"
#include "sim/gamer.h"

namespace erz::sim {
namespace {

double UnixNowS() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

}  // namespace

GamerPool::GamerPool(Fleet& fleet, std::vector<SdkService*> sdks, int count, uint64_t seed,
                     GamerPoolOptions options)
    : fleet_(fleet), options_(std::move(options)) {
  if (count < 0 || count > fleet.size()) {
    throw std::invalid_argument("GamerPool: " + std::to_string(count) +
                                " gamers but the fleet has " + std::to_string(fleet.size()) +
                                " rovers");
  }
  if (options_.tick_hz <= 0) throw std::invalid_argument("GamerPool: tick_hz must be > 0");
  const bool http = !options_.http_ports.empty();
  if (http && static_cast<int>(options_.http_ports.size()) < count) {
    throw std::invalid_argument("GamerPool: " + std::to_string(count) + " gamers but only " +
                                std::to_string(options_.http_ports.size()) + " http_ports");
  }
  if (options_.teleop_writer && !http) {
    throw std::invalid_argument(
        "GamerPool: teleop over DDS needs http_ports (the rest of the SDK API goes over HTTP)");
  }
  const long long run_stamp = static_cast<long long>(UnixNowS());
  gamers_.reserve(static_cast<std::size_t>(count));
  for (int g = 0; g < count; ++g) {
    std::unique_ptr<RoverLink> link;
    if (http) {
      link = std::make_unique<HttpRoverLink>(options_.http_ports[g], options_.api_key);
      if (options_.teleop_writer) {
        const std::string robot = "rover-" + std::to_string(g);
        link = std::make_unique<DdsTeleopLink>(
            options_.teleop_writer, robot,
            robot + "-" + std::to_string(seed) + "-" + std::to_string(run_stamp), std::move(link));
      }
    } else {
      if (g >= static_cast<int>(sdks.size()) || sdks[g] == nullptr) {
        throw std::invalid_argument("GamerPool: gamer " + std::to_string(g) +
                                    " needs an SdkService for its direct link");
      }
      link = std::make_unique<DirectRoverLink>(*sdks[g], options_.api_key);
    }
    gamers_.emplace_back(fleet, g, std::move(link), GamerSkill::Draw(seed, g), seed);
  }
}

GamerPool::~GamerPool() { Stop(); }

void GamerPool::Start() {
  if (running_.exchange(true)) return;
  thread_ = std::thread([this] { Run(); });
}

void GamerPool::Stop() {
  running_ = false;
  if (thread_.joinable()) thread_.join();
}

void GamerPool::Run() {
  // Paced on the simulated clock: at realtime factor F a round is due every period_s / F wall
  // seconds, so the gamers command at tick_hz of simulated time (a wall-clock pace would give
  // tick_hz / F, and at large F the SDK's dead-man stop would fire between commands).
  const double period_s = 1.0 / options_.tick_hz;
  const double factor = fleet_.options().realtime_factor;
  double next_s = fleet_.now_s();
  while (running_) {
    const double now_s = fleet_.now_s();
    if (now_s >= next_s) {
      Tick(now_s);
      next_s += period_s;
      // Fell behind (slow HTTP, many gamers): go on from the current time, no burst.
      if (next_s <= now_s) next_s = now_s + period_s;
      continue;
    }
    // Sleep until the clock should reach next_s, in short slices so that Stop() returns
    // promptly; a clock that stands still (not started, or stopped) is polled.
    const double wait_s = std::clamp((next_s - now_s) / factor, 0.0005, 0.02);
    std::this_thread::sleep_for(std::chrono::duration<double>(wait_s));
  }
}

void GamerPool::Tick(double now_s) {
  std::lock_guard lock(mutex_);
  for (Gamer& g : gamers_) g.Tick(now_s);
}

GamerStats GamerPool::Stats(int g) const {
  std::lock_guard lock(mutex_);
  return gamers_.at(static_cast<std::size_t>(g)).stats();
}

GamerSkill GamerPool::Skill(int g) const {
  std::lock_guard lock(mutex_);
  return gamers_.at(static_cast<std::size_t>(g)).skill();
}

nlohmann::json GamerPool::ToJson() const {
  std::lock_guard lock(mutex_);
  nlohmann::json list = nlohmann::json::array();
  for (const Gamer& g : gamers_) {
    list.push_back({{"rover", g.rover_index()},
                    {"state", GamerStateName(g.state())},
                    {"skill", g.skill().ToJson()},
                    {"stats", g.stats().ToJson()}});
  }
  return {{"gamers", list}};
}

}  // namespace erz::sim
