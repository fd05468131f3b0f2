// Tests for the scripted gamers: they play missions through the SDK API (direct and HTTP links),
// the SDK confirms their checkpoints, and skills show in the commands they send; and, with
// DdsTeleopLink, their commands go out as DDS TeleopCommands (on an isolated loopback domain)
// while the rest of the SDK API still answers; and the driving logic alone, through a scripted
// RoverLink.
#include "sim/gamer.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <set>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "sim/fleet.h"
#include "sim/sdk.h"
#include "sim/world.h"

namespace erz::sim::gamer_test {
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
  // The gamers' statistics below were pinned on the clean rover; the erz noise has its own tests
  // (rover_noise_test.cc), and a gamer steers by the true pose either way.
  o.noise = NoiseProfile::kClean;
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

// An isolated loopback DDS domain for one test (its own discovery Tag), with the teleop topic's
// writer and a reader.
class TeleopDomain {
 public:
  TeleopDomain() {
    std::random_device rd;
    const std::string tag =
        "gamer-unit-" + std::to_string(::getpid()) + "-" + std::to_string(rd() % 1000000);
    dir_ = std::filesystem::temp_directory_path() / tag;
    std::filesystem::create_directories(dir_);
    const auto file = dir_ / "loopback.xml";
    std::ofstream(file) << R"(<CycloneDDS><Domain Id="any"><General>
<Interfaces><NetworkInterface name="lo"/></Interfaces><AllowMulticast>false</AllowMulticast>
</General><Discovery><ParticipantIndex>auto</ParticipantIndex>
<MaxAutoParticipantIndex>100</MaxAutoParticipantIndex>
<Peers><Peer Address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>)";
    participant_ = std::make_unique<dds::Participant>(
        dds::ParticipantOptions{.domain_id = 0, .config = dds::CycloneUri(file, tag)});
    writer_ = std::make_shared<DdsTeleopLink::TeleopWriter>(*participant_);
    reader_ = std::make_unique<dds::Reader<erz_fleet_TeleopCommand>>(*participant_);
  }
  ~TeleopDomain() {
    reader_.reset();
    writer_.reset();
    participant_.reset();
    std::error_code ec;
    std::filesystem::remove_all(dir_, ec);
  }
  std::shared_ptr<DdsTeleopLink::TeleopWriter> writer() { return writer_; }
  // Takes what arrived (the topic keeps the last sample per robot), waiting up to 2 s for one.
  std::vector<dds::Sample<erz_fleet_TeleopCommand>> Take() {
    reader_->WaitForData(std::chrono::seconds(2));
    return reader_->Take();
  }

 private:
  std::filesystem::path dir_;
  std::unique_ptr<dds::Participant> participant_;
  std::shared_ptr<DdsTeleopLink::TeleopWriter> writer_;
  std::unique_ptr<dds::Reader<erz_fleet_TeleopCommand>> reader_;
};

double UnixNow() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

TEST(GamerTest, DdsTeleopLinkPublishesControlAndPassesTheRestToTheSdk) {
  TeleopDomain domain;
  Fleet fleet(TestWorld(), BatchFleet(1, 3));
  SdkService sdk(fleet, 0, SdkOptions{});
  auto link = std::make_unique<DdsTeleopLink>(domain.writer(), "rover-0", "rover-0-42-7",
                                              std::make_unique<DirectRoverLink>(sdk));
  DdsTeleopLink* teleop = link.get();
  ASSERT_TRUE(domain.writer()->WaitForReaders(1, std::chrono::seconds(5)));
  Gamer gamer(fleet, 0, std::move(link), SteadySkill(), 42);

  uint32_t last_seq = 0;
  std::set<std::string> sessions;
  int received = 0;
  while (fleet.now_s() < 30.0) {
    const double before_s = UnixNow();
    const std::optional<SentCommand> sent = gamer.Tick(fleet.now_s());
    ASSERT_TRUE(sent.has_value()) << gamer.stats().ToJson().dump();
    const auto samples = domain.Take();
    ASSERT_EQ(samples.size(), 1u) << "at t = " << fleet.now_s();
    const erz_fleet_TeleopCommand& c = *samples[0];
    EXPECT_EQ(dds::View(c.robot_id), "rover-0");
    const std::string session(dds::View(c.session_id));
    EXPECT_EQ(session.rfind("rover-0-42-7-", 0), 0u) << session;
    if (sessions.insert(session).second) last_seq = 0;  // a new session starts its own seq
    EXPECT_EQ(c.seq, last_seq + 1) << session;
    last_seq = c.seq;
    EXPECT_DOUBLE_EQ(c.linear, sent->linear);
    EXPECT_DOUBLE_EQ(c.angular, sent->angular);
    EXPECT_FALSE(c.lamp);
    EXPECT_GE(c.sent_unix_s, before_s);
    EXPECT_LE(c.sent_unix_s, UnixNow());
    EXPECT_EQ(teleop->session_id(), session);
    ++received;
    fleet.Step(0.1);
  }
  EXPECT_EQ(received, teleop->commands_written());
  // The mission calls went to the SDK (a mission started, /data answered) ...
  EXPECT_GE(gamer.stats().missions_started, 1) << gamer.stats().ToJson().dump();
  EXPECT_EQ(gamer.stats().sdk_errors, 0) << gamer.stats().ToJson().dump();
  // ... but no command did: only an edge agent could have applied them.
  EXPECT_LT(fleet.WithRover(0, [](Rover& r) { return r.last_command_s(); }), 0.0);
}

TEST(GamerTest, DdsTeleopLinkOpensASessionPerMission) {
  TeleopDomain domain;
  Fleet fleet(TestWorld(), BatchFleet(1, 3));
  SdkService sdk(fleet, 0, SdkOptions{});
  DdsTeleopLink link(domain.writer(), "rover-3", "rover-3-1-9",
                     std::make_unique<DirectRoverLink>(sdk));
  ASSERT_TRUE(domain.writer()->WaitForReaders(1, std::chrono::seconds(5)));
  const nlohmann::json drive = {{"command", {{"linear", 0.5}, {"angular", -0.25}, {"lamp", 1}}}};
  auto send = [&](const nlohmann::json& body) {
    const http::ClientResponse r = link.Call("POST", "/control", body);
    EXPECT_EQ(r.status, 200) << r.body;
    const auto samples = domain.Take();
    EXPECT_EQ(samples.size(), 1u);
    return samples.empty() ? std::pair<std::string, uint32_t>{"", 0}
                           : std::pair<std::string, uint32_t>{
                                 std::string(dds::View(samples[0]->session_id)), samples[0]->seq};
  };
  EXPECT_EQ(link.session_id(), "");
  EXPECT_EQ(send(drive), (std::pair<std::string, uint32_t>{"rover-3-1-9-0", 1}));
  // The first mission keeps the idle commands before it.
  EXPECT_EQ(link.Call("POST", "/start-mission").status, 200);
  EXPECT_EQ(send(drive), (std::pair<std::string, uint32_t>{"rover-3-1-9-0", 2}));
  // The next mission is a new session, whose seq starts again.
  link.Call("POST", "/end-mission");
  EXPECT_EQ(link.Call("POST", "/start-mission").status, 200);
  EXPECT_EQ(send(drive), (std::pair<std::string, uint32_t>{"rover-3-1-9-1", 1}));
  EXPECT_EQ(send({{"command", {{"linear", 0}, {"angular", 0}, {"lamp", false}}}}),
            (std::pair<std::string, uint32_t>{"rover-3-1-9-1", 2}));
  // Other calls are the SDK's own answers.
  const http::ClientResponse data = link.Call("GET", "/data");
  EXPECT_EQ(data.status, 200);
  EXPECT_TRUE(data.JsonBody().contains("latitude")) << data.body;
  // A malformed command is refused like the SDK does, and nothing is published.
  const http::ClientResponse bad = link.Call("POST", "/control", {{"command", {{"linear", "x"}}}});
  EXPECT_EQ(bad.status, 400);
  EXPECT_TRUE(bad.JsonBody().contains("detail"));
  EXPECT_EQ(link.seq(), 2u);
  EXPECT_EQ(link.commands_written(), 4);
  EXPECT_THROW(DdsTeleopLink(nullptr, "rover-0", "p", std::make_unique<DirectRoverLink>(sdk)),
               std::invalid_argument);
  EXPECT_THROW(DdsTeleopLink(domain.writer(), "", "p", std::make_unique<DirectRoverLink>(sdk)),
               std::invalid_argument);
  EXPECT_THROW(DdsTeleopLink(domain.writer(), "rover-0", "p", nullptr), std::invalid_argument);
}

TEST(GamerTest, PoolWithTeleopWriterNeedsHttpPorts) {
  TeleopDomain domain;
  Fleet fleet(TestWorld(), BatchFleet(1, 4));
  SdkService sdk(fleet, 0, SdkOptions{});
  GamerPoolOptions options;
  options.teleop_writer = domain.writer();
  EXPECT_THROW(GamerPool(fleet, {&sdk}, 1, 1, options), std::invalid_argument);
}

// The driving logic alone, through a scripted RoverLink: no SDK, no transport.
class ScriptedLink final : public RoverLink {
 public:
  explicit ScriptedLink(bool fail) : fail_(fail) {}
  http::ClientResponse Call(const std::string& method, const std::string& target,
                            const nlohmann::json& body) override {
    calls.push_back(method + " " + target);
    if (method == "POST" && target == "/control") last_control = body;
    if (fail_) throw std::runtime_error("link down");
    http::ClientResponse answer;
    answer.status = 200;
    answer.body = "{}";  // no checkpoints: the gamer counts that as an SDK error and drives on
    answer.headers["content-type"] = "application/json";
    return answer;
  }
  std::vector<std::string> calls;
  nlohmann::json last_control;

 private:
  bool fail_;
};

TEST(GamerTest, DrivesThroughAnyRoverLink) {
  Fleet fleet(TestWorld(), BatchFleet(1, 3));
  auto owned = std::make_unique<ScriptedLink>(false);
  ScriptedLink* link = owned.get();
  Gamer gamer(fleet, 0, std::move(owned), SteadySkill(), 42);
  std::optional<SentCommand> sent;
  for (int i = 0; i < 50 && fleet.now_s() < 5.0; ++i) {
    sent = gamer.Tick(fleet.now_s());
    fleet.Step(0.1);
  }
  ASSERT_TRUE(sent.has_value());
  EXPECT_NE(std::find(link->calls.begin(), link->calls.end(), "POST /start-mission"),
            link->calls.end());
  EXPECT_NE(std::find(link->calls.begin(), link->calls.end(), "GET /checkpoints-list"),
            link->calls.end());
  EXPECT_EQ(link->calls.back(), "POST /control");
  EXPECT_EQ(link->last_control["command"]["linear"].get<double>(), sent->linear);
  EXPECT_GT(gamer.stats().sdk_errors, 0);  // the empty checkpoint lists
  EXPECT_EQ(gamer.stats().missions_started, 0);

  // A transport that fails: nothing goes out, the failures are counted, nothing is thrown.
  Gamer cut_off(fleet, 0, std::make_unique<ScriptedLink>(true), SteadySkill(), 42);
  EXPECT_FALSE(cut_off.Tick(fleet.now_s()).has_value());
  EXPECT_GT(cut_off.stats().sdk_errors, 0);
  EXPECT_EQ(cut_off.stats().commands_sent, 0);
}

}  // namespace
}  // namespace erz::sim::gamer_test
