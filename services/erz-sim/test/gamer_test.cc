// Tests for the scripted gamers: they play missions through the SDK API (direct and HTTP links),
// the SDK confirms their checkpoints, and skills show in the commands they send.
#include "sim/gamer.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>
#include <set>
#include <thread>

#include "sim/fleet.h"
#include "sim/sdk.h"
#include "sim/world.h"

namespace erz::sim {
namespace {

const World& TestWorld() {
  static const World world = World::Generate(7);
  return world;
}

FleetOptions BatchFleet(int rovers, uint64_t seed) {
  FleetOptions o;
  o.rovers = rovers;
  o.seed = seed;
  o.epoch_unix_s = 1.7e9;
  o.front.width_px = 64;
  o.front.height_px = 36;
  o.rear = o.front;
  return o;
}

int LatestScanned(SdkService& sdk) {
  http::Request r;
  r.method = "GET";
  r.target = r.path = "/checkpoints-list";
  const http::Response answer = sdk.Handle(r);
  if (answer.status != 200) return -1;  // no mission (e.g. completed with the last checkpoint)
  return nlohmann::json::parse(answer.body).at("latest_scanned_checkpoint").get<int>();
}

// A well-behaved player, so the test measures the mission logic rather than luck.
GamerSkill SteadySkill() {
  GamerSkill s;
  s.reaction_s = 0.3;
  s.pause_per_s = 0;
  s.inattentive_per_s = 0;
  s.device = InputDevice::kAnalog;
  return s;
}

TEST(GamerTest, ReachesCheckpointsConfirmedByTheSdk) {
  Fleet fleet(TestWorld(), BatchFleet(1, 3));
  SdkService sdk(fleet, 0, SdkOptions{});
  Gamer gamer(fleet, 0, std::make_unique<DirectRoverLink>(sdk), SteadySkill(), 42);
  int confirmed = 0;
  while (fleet.now_s() < 400.0 && gamer.stats().checkpoints_reached < 2) {
    gamer.Tick(fleet.now_s());
    if (gamer.stats().checkpoints_reached > confirmed) {
      confirmed = gamer.stats().checkpoints_reached;
      const int latest = LatestScanned(sdk);
      // Either the mission goes on with this checkpoint counted, or it just completed.
      EXPECT_TRUE(latest >= 1 || gamer.stats().missions_completed > 0) << "latest " << latest;
    }
    fleet.Step(0.1);
  }
  EXPECT_GE(gamer.stats().checkpoints_reached, 2) << gamer.stats().ToJson().dump();
  EXPECT_EQ(gamer.stats().sdk_errors, 0) << gamer.stats().ToJson().dump();
  EXPECT_GE(gamer.stats().missions_started, 1);
  EXPECT_GT(gamer.stats().MeanAbsLinear(), 0.2);
}

// Runs one gamer with `skill` for `seconds` and returns every command it sent.
std::vector<SentCommand> Drive(const GamerSkill& skill, double seconds, uint64_t seed) {
  Fleet fleet(TestWorld(), BatchFleet(1, seed));
  SdkService sdk(fleet, 0, SdkOptions{});
  Gamer gamer(fleet, 0, std::make_unique<DirectRoverLink>(sdk), skill, seed);
  std::vector<SentCommand> sent;
  while (fleet.now_s() < seconds) {
    if (auto c = gamer.Tick(fleet.now_s())) sent.push_back(*c);
    fleet.Step(0.1);
  }
  return sent;
}

TEST(GamerTest, KeyboardPlayerSendsOnlyKeyValues) {
  GamerSkill keys = SteadySkill();
  keys.device = InputDevice::kKeyboard;
  keys.key_speed = 0.75;
  keys.key_turn = 1.0;
  const auto sent = Drive(keys, 90.0, 5);
  ASSERT_GT(sent.size(), 800u);
  std::set<double> linear, angular;
  for (const auto& c : sent) {
    linear.insert(c.linear);
    angular.insert(c.angular);
  }
  for (double v : linear) EXPECT_TRUE(v == 0 || std::abs(v) == 0.75) << v;
  for (double v : angular) EXPECT_TRUE(v == 0 || std::abs(v) == 1.0) << v;
  EXPECT_GT(linear.count(0.75), 0u);  // it did drive

  GamerSkill analog = SteadySkill();
  const auto smooth = Drive(analog, 90.0, 5);
  std::set<double> analog_values;
  for (const auto& c : smooth) analog_values.insert(c.angular);
  EXPECT_GT(analog_values.size(), 100u);
}

TEST(GamerTest, ZigZagAndPausesShowInCommandStatistics) {
  GamerSkill calm = SteadySkill();
  calm.zigzag_amp = 0;
  GamerSkill zigzag = calm;
  zigzag.zigzag_amp = 0.4;
  zigzag.zigzag_period_s = 2.0;
  // Zig-zag shows as steering that keeps swinging: a larger mean |change| of the angular command
  // from one command to the next (the closed loop partly cancels it, so sign changes alone are
  // a weak signal). Averaged over a few rides, as one ride's path can be curvy.
  auto swing = [](const std::vector<SentCommand>& s) {
    double sum = 0;
    for (std::size_t i = 1; i < s.size(); ++i) sum += std::abs(s[i].angular - s[i - 1].angular);
    return sum / static_cast<double>(std::max<std::size_t>(1, s.size() - 1));
  };
  double calm_swing = 0, zigzag_swing = 0;
  for (uint64_t seed : {9, 10, 11}) {
    calm_swing += swing(Drive(calm, 90.0, seed)) / 3;
    zigzag_swing += swing(Drive(zigzag, 90.0, seed)) / 3;
  }
  std::printf("mean |d angular| per command: calm %.4f, zig-zag %.4f\n", calm_swing, zigzag_swing);
  EXPECT_GT(zigzag_swing, 1.5 * calm_swing);
  const auto a = Drive(calm, 90.0, 9);

  GamerSkill pauser = calm;
  pauser.pause_per_s = 1.0 / 15;
  pauser.pause_mean_s = 6;
  pauser.idle_jitter = 0.03;
  const auto p = Drive(pauser, 90.0, 9);
  auto tiny = [](const std::vector<SentCommand>& s) {
    int n = 0;
    for (const auto& c : s) n += std::abs(c.linear) < 0.05 && std::abs(c.angular) < 0.05;
    return static_cast<double>(n) / s.size();
  };
  EXPECT_GT(tiny(p), tiny(a) + 0.1);
  // Idling sends tiny non-zero values, below the 0.05 that public pipelines cut.
  int idle_nonzero = 0;
  for (const auto& c : p) {
    if (c.linear != 0 && std::abs(c.linear) < 0.05) ++idle_nonzero;
  }
  EXPECT_GT(idle_nonzero, 10);
}

TEST(GamerTest, SkillsAreDrawnDeterministicallyInRange) {
  std::set<int> devices;
  int zigzaggers = 0, overshooters = 0;
  for (int g = 0; g < 60; ++g) {
    const GamerSkill s = GamerSkill::Draw(1, g);
    EXPECT_EQ(s.ToJson(), GamerSkill::Draw(1, g).ToJson());
    EXPECT_GE(s.reaction_s, 0.2);
    EXPECT_LE(s.reaction_s, 0.8);
    EXPECT_GE(s.perception_offset_m, 0.5);
    EXPECT_LE(s.perception_offset_m, 1.0);
    EXPECT_LT(s.idle_jitter, 0.05);
    devices.insert(static_cast<int>(s.device));
    zigzaggers += s.zigzag_amp > 0;
    overshooters += s.steer_gain > 1.5;
  }
  EXPECT_EQ(devices.size(), 3u);
  EXPECT_GT(zigzaggers, 10);
  EXPECT_GT(overshooters, 10);
  EXPECT_NE(GamerSkill::Draw(1, 0).ToJson(), GamerSkill::Draw(2, 0).ToJson());
}

TEST(GamerTest, PoolDrivesOverHttpInServingMode) {
  Fleet fleet(TestWorld(), BatchFleet(2, 4));
  const std::string key(40, 'k');
  SdkService sdk0(fleet, 0, SdkOptions{key}), sdk1(fleet, 1, SdkOptions{key});
  http::EventLoop loop(1);
  http::Server server0(loop, {}), server1(loop, {});
  sdk0.RegisterRoutes(server0);
  sdk1.RegisterRoutes(server1);
  server0.Start();
  server1.Start();
  GamerPoolOptions options;
  options.http_ports = {server0.port(), server1.port()};
  options.api_key = key;
  GamerPool pool(fleet, {nullptr, nullptr}, 2, 8, options);
  fleet.StartRealtime();
  pool.Start();
  std::this_thread::sleep_for(std::chrono::milliseconds(1500));
  pool.Stop();
  fleet.StopRealtime();
  for (int g = 0; g < 2; ++g) {
    const GamerStats s = pool.Stats(g);
    EXPECT_GE(s.commands_sent, 8) << s.ToJson().dump();
    EXPECT_EQ(s.sdk_errors, 0) << s.ToJson().dump();
    EXPECT_GT(fleet.WithRover(g, [](Rover& r) { return r.last_command_s(); }), -1.0);
  }
  EXPECT_EQ(pool.ToJson()["gamers"].size(), 2u);
}

TEST(GamerTest, PoolCommandsAtTenHertzOfSimulatedTimeWhenFasterThanRealTime) {
  FleetOptions fo = BatchFleet(1, 6);
  fo.realtime_factor = 8.0;
  Fleet fleet(TestWorld(), fo);
  SdkService sdk(fleet, 0, SdkOptions{});
  GamerPool pool(fleet, {&sdk}, 1, 3);
  fleet.StartRealtime();
  const double t0_s = fleet.now_s();
  pool.Start();
  // Commands must come often enough in simulated time that the 3 s dead-man never stops the
  // rover while the gamer drives: watch its last command age against the simulated clock.
  double worst_gap_s = 0;
  const auto until = std::chrono::steady_clock::now() + std::chrono::milliseconds(1500);
  while (std::chrono::steady_clock::now() < until) {
    const double last_s = fleet.WithRover(0, [](Rover& r) { return r.last_command_s(); });
    if (last_s >= 0) worst_gap_s = std::max(worst_gap_s, fleet.now_s() - last_s);
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  pool.Stop();
  const double simulated_s = fleet.now_s() - t0_s;
  fleet.StopRealtime();
  ASSERT_GT(simulated_s, 4.0) << "the realtime clock hardly ran";
  const GamerStats s = pool.Stats(0);
  const double per_simulated_s = s.commands_sent / simulated_s;
  EXPECT_NEAR(per_simulated_s, 10.0, 1.5) << s.ToJson().dump() << " over " << simulated_s << " s";
  EXPECT_LT(worst_gap_s, 1.0);
  EXPECT_EQ(s.sdk_errors, 0) << s.ToJson().dump();
}

TEST(GamerTest, PoolRejectsMissingLinks) {
  Fleet fleet(TestWorld(), BatchFleet(1, 4));
  EXPECT_THROW(GamerPool(fleet, {}, 1, 1), std::invalid_argument);
  EXPECT_THROW(GamerPool(fleet, {nullptr, nullptr}, 2, 1), std::invalid_argument);
}

}  // namespace
}  // namespace erz::sim
