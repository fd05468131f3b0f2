// Unit tests of MissionSupervisor, the agent's mission state machine without I/O: a fake Host
// records what the agent would do (drive, publish, count, persist) and simulates a rover that
// moves with the commands it is sent; `now_s` is driven by hand (no sleeps, no threads).
#include "edge/mission_supervisor.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <memory>
#include <numbers>
#include <string>
#include <vector>

#include "common/clock.h"

// Its own namespace: in a unity build this file shares a translation unit with the other tests.
namespace erz::edge::mission_supervisor_test {
namespace {

using mission::MissionPhase;
using Source = MissionSupervisor::DriveSource;
using Counter = MissionSupervisor::Counter;

constexpr double kLat = 37.77, kLon = -122.41;
constexpr double kMPerDegLat = 111111.0;
// Ticks of 1/8 s: exact in binary, so "every 0.5 s" is exactly every 4 ticks.
constexpr double kTickS = 0.125;

// A policy that fails in use: its outputs are not finite.
class NanPolicy : public nav::WaypointPolicy {
 public:
  explicit NanPolicy(std::string version) : version_(std::move(version)) {}
  std::string name() const override { return "logonav"; }
  std::string version() const override { return version_; }
  bool needs_frames() const override { return true; }
  std::vector<nav::Waypoint2> Predict(const nav::PolicyInput&) override {
    return std::vector<nav::Waypoint2>(8, {std::numeric_limits<double>::quiet_NaN(), 0, 0});
  }

 private:
  std::string version_;
};

// The agent's side: every call recorded in order, and a rover on a flat plane (x east, y north,
// metres from (kLat, kLon)) that drives 2 m/s and turns 1 rad/s per unit of command.
class FakeHost : public MissionSupervisor::Host {
 public:
  struct Event {
    enum Kind { kDrive, kPublish, kCount, kChanged, kModelFailure } kind;
    mission::DriveCommand drive{};
    Source source = Source::kMission;
    MissionStatusView status;
    Counter counter = Counter::kStarted;
    MissionView view;
    std::string text;
  };

  void Drive(const mission::DriveCommand& c, Source source) override {
    events.push_back({Event::kDrive, c, source});
    last_drive = c;
  }
  void Publish(const MissionStatusView& s) override {
    Event e{Event::kPublish};
    e.status = s;
    events.push_back(e);
  }
  void Count(Counter c) override {
    Event e{Event::kCount};
    e.counter = c;
    events.push_back(e);
  }
  void MissionChanged(const MissionView& v) override {
    if (v == view) return;  // what the agent does too: act on changes
    view = v;
    Event e{Event::kChanged};
    e.view = v;
    events.push_back(e);
  }
  void ReadSensors(double now_s, mission::NavSensors* n, mission::FrameHistory* frames) override {
    // The rover moved with the last command since the previous reading.
    const double dt = last_read_s < 0 ? 0 : now_s - last_read_s;
    last_read_s = now_s;
    heading_rad += last_drive.angular * dt;
    x_m += 2.0 * last_drive.linear * dt * std::cos(heading_rad);
    y_m += 2.0 * last_drive.linear * dt * std::sin(heading_rad);
    if (gps_ok) {
      n->gps =
          geo::LatLon{kLat + y_m / kMPerDegLat,
                      kLon + x_m / (kMPerDegLat * std::cos(kLat * std::numbers::pi / 180)), 0.0};
      n->gps_t_s = now_s;
    }
    n->heading_rad = heading_rad;
    n->sdk_error = sdk_error;
    if (camera_ok) history.Add(now_s, frame);
    *frames = history;
  }
  bool ApplyPendingModel() override {
    ++apply_calls;
    if (!pending) return false;
    active = std::move(pending);
    return true;
  }
  std::shared_ptr<nav::WaypointPolicy> ActivePolicy() override { return active; }
  std::string ActiveModelVersion() override { return active ? active->version() : ""; }
  void ReportModelFailure(const std::string& version, const std::string& reason) override {
    Event e{Event::kModelFailure};
    e.text = version + ": " + reason;
    events.push_back(e);
  }

  // The statuses published, in order.
  std::vector<MissionStatusView> Statuses() const {
    std::vector<MissionStatusView> out;
    for (const Event& e : events) {
      if (e.kind == Event::kPublish) out.push_back(e.status);
    }
    return out;
  }
  std::vector<mission::DriveCommand> Drives(Source source = Source::kMission) const {
    std::vector<mission::DriveCommand> out;
    for (const Event& e : events) {
      if (e.kind == Event::kDrive && e.source == source) out.push_back(e.drive);
    }
    return out;
  }
  int Counted(Counter c) const {
    int n = 0;
    for (const Event& e : events) n += e.kind == Event::kCount && e.counter == c;
    return n;
  }
  void Clear() { events.clear(); }

  std::vector<Event> events;
  MissionView view;
  mission::DriveCommand last_drive;
  double x_m = 0, y_m = 0, heading_rad = std::numbers::pi / 2;  // facing north
  double last_read_s = -1;
  bool gps_ok = true, camera_ok = true;
  std::string sdk_error;
  mission::FrameHistory history;
  nav::Frame96Pixels frame{};
  std::shared_ptr<nav::WaypointPolicy> active, pending;
  int apply_calls = 0;
};

bool Stop(const mission::DriveCommand& c) { return c.stop(); }

class MissionSupervisorTest : public ::testing::Test {
 protected:
  MissionSupervisorTest() : sup_(Options(), &host_) {}

  static MissionSupervisorOptions Options() {
    MissionSupervisorOptions o;
    o.status_hz = 2;
    o.max_age_s = 300;
    return o;
  }
  // A START for a waypoint `north_m` north of the rover's start, sent now.
  MissionStart StartOf(const std::string& id, double north_m = 20) {
    MissionStart s;
    s.mission_id = id;
    s.sent_unix_s = clock_.UnixS();
    mission::MissionWaypoint w;
    w.lat_deg = kLat + north_m / kMPerDegLat;
    w.lon_deg = kLon;
    s.waypoints = {w};
    return s;
  }
  void Start(const MissionStart& s, const MissionSituation& situation = {}) {
    sup_.Start(s, clock_.SteadyS(), clock_.UnixS(), situation);
  }
  // One control period later.
  void Tick(const MissionSituation& situation = {}) {
    clock_.Advance(kTickS);
    sup_.Step(clock_.SteadyS(), situation);
  }

  ManualClock clock_{100.0};
  FakeHost host_;
  MissionSupervisor sup_;
};

TEST_F(MissionSupervisorTest, StartRunsUnderwayAndCompletes) {
  Start(StartOf("m1", 20));
  ASSERT_TRUE(sup_.active());
  EXPECT_EQ(sup_.mission_id(), "m1");
  EXPECT_EQ(host_.view.mission_id, "m1");
  EXPECT_EQ(host_.Counted(Counter::kStarted), 1);
  ASSERT_EQ(host_.Statuses().size(), 1u);
  EXPECT_EQ(host_.Statuses()[0].phase, MissionPhase::kQueued);
  EXPECT_EQ(host_.Statuses()[0].policy, "gps-fallback");

  Tick();
  EXPECT_EQ(host_.Statuses().back().phase, MissionPhase::kUnderway);
  EXPECT_TRUE(host_.view.underway);
  int ticks = 0;
  while (sup_.active() && ticks < 400) {
    Tick();
    ++ticks;
  }
  ASSERT_FALSE(sup_.active()) << "not completed after " << ticks << " ticks";
  EXPECT_GT(ticks, 20) << "20 m need some driving at 0.6 m/s";
  // Passed within subgoal_switch_m (5 m) of it.
  EXPECT_GT(host_.y_m, 14.9) << "the rover drove north toward the waypoint";
  const MissionStatusView final = host_.Statuses().back();
  EXPECT_EQ(final.phase, MissionPhase::kCompleted);
  EXPECT_EQ(final.mission_id, "m1");
  EXPECT_DOUBLE_EQ(final.progress, 1.0);
  EXPECT_EQ(host_.Counted(Counter::kCompleted), 1);
  EXPECT_EQ(host_.view, MissionView{}) << "the agent forgets the mission (ledger, RobotState)";
  // It drove (not only 0/0) and ended with 0/0 ticks.
  const auto drives = host_.Drives();
  ASSERT_FALSE(drives.empty());
  EXPECT_GT(drives.front().linear, 0);
  EXPECT_TRUE(Stop(drives.back()));
  // Counted before the final status.
  ASSERT_GE(host_.events.size(), 3u);
  const auto& e = host_.events;
  EXPECT_EQ(e[e.size() - 3].kind, FakeHost::Event::kCount);
  EXPECT_EQ(e[e.size() - 2].kind, FakeHost::Event::kPublish);
  EXPECT_EQ(e[e.size() - 1].kind, FakeHost::Event::kChanged);
}

TEST_F(MissionSupervisorTest, RefusesATooOldStart) {
  MissionStart s = StartOf("m-old");
  s.sent_unix_s = clock_.UnixS() - 301;
  Start(s);
  EXPECT_FALSE(sup_.active());
  ASSERT_EQ(host_.Statuses().size(), 1u);
  const MissionStatusView st = host_.Statuses()[0];
  EXPECT_EQ(st.mission_id, "m-old");
  EXPECT_EQ(st.phase, MissionPhase::kFailed);
  EXPECT_NE(st.message.find("sent 301 s ago"), std::string::npos) << st.message;
  EXPECT_NE(st.message.find("300 s a START may wait"), std::string::npos) << st.message;
  EXPECT_EQ(host_.Counted(Counter::kFailed), 1);
  EXPECT_EQ(host_.Counted(Counter::kStarted), 0);
  EXPECT_TRUE(host_.Drives().empty());
  // Just within the limit it starts.
  s = StartOf("m-new");
  s.sent_unix_s = clock_.UnixS() - 299;
  Start(s);
  EXPECT_TRUE(sup_.active());
}

TEST_F(MissionSupervisorTest, DuplicateStartIsIgnoredAndAnotherIsRefused) {
  Start(StartOf("m1"));
  Tick();
  host_.Clear();
  Start(StartOf("m1"));  // the same mission again
  EXPECT_TRUE(host_.events.empty()) << "a duplicate START does nothing";
  Start(StartOf("m2"));
  ASSERT_EQ(host_.Statuses().size(), 1u);
  EXPECT_EQ(host_.Statuses()[0].mission_id, "m2");
  EXPECT_EQ(host_.Statuses()[0].phase, MissionPhase::kFailed);
  EXPECT_NE(host_.Statuses()[0].message.find("mission 'm1' is running; abort it first"),
            std::string::npos)
      << host_.Statuses()[0].message;
  EXPECT_EQ(sup_.mission_id(), "m1");
  EXPECT_EQ(host_.Counted(Counter::kFailed), 1);
}

TEST_F(MissionSupervisorTest, RefusesWhileEStopLatchedAndInvalidWaypoints) {
  Start(StartOf("m1"), MissionSituation{.estop = true});
  EXPECT_FALSE(sup_.active());
  EXPECT_NE(host_.Statuses().back().message.find("e-stop is latched"), std::string::npos);
  MissionStart bad = StartOf("m2");
  bad.invalid = "waypoint 1: radius_m must be >= 0";
  Start(bad);
  EXPECT_FALSE(sup_.active());
  EXPECT_EQ(host_.Statuses().back().message,
            "refused: invalid mission: waypoint 1: radius_m must be >= 0");
  MissionStart none = StartOf("m3");
  none.waypoints.clear();  // the runner refuses a mission without waypoints
  Start(none);
  EXPECT_FALSE(sup_.active());
  EXPECT_NE(host_.Statuses().back().message.find("refused: invalid mission"), std::string::npos);
  EXPECT_EQ(host_.Counted(Counter::kFailed), 3);
}

TEST_F(MissionSupervisorTest, PauseSendsStopAtOnceAndEveryPeriodUntilResume) {
  Start(StartOf("m1"));
  for (int i = 0; i < 5; ++i) Tick();
  ASSERT_FALSE(Stop(host_.last_drive)) << "driving before the pause";
  host_.Clear();
  ASSERT_TRUE(sup_.Pause("m1", clock_.SteadyS(), {}));
  ASSERT_EQ(host_.Drives().size(), 1u) << "0/0 at once";
  EXPECT_TRUE(Stop(host_.Drives()[0]));
  ASSERT_EQ(host_.Statuses().size(), 1u);
  EXPECT_EQ(host_.Statuses()[0].message, "paused by the operator");
  EXPECT_EQ(host_.Statuses()[0].phase, MissionPhase::kUnderway);
  EXPECT_TRUE(sup_.paused());
  const double y_paused = host_.y_m;
  for (int i = 0; i < 16; ++i) Tick();
  const auto held = host_.Drives();
  ASSERT_EQ(held.size(), 17u) << "one 0/0 per period while paused";
  for (const auto& c : held) EXPECT_TRUE(Stop(c));
  EXPECT_NEAR(host_.y_m, y_paused, 1e-9);
  // A second PAUSE changes nothing but the status.
  EXPECT_TRUE(sup_.Pause("m1", clock_.SteadyS(), {}));
  // RESUME: it drives again.
  ASSERT_TRUE(sup_.Resume("m1", clock_.SteadyS(), {}));
  EXPECT_FALSE(sup_.paused());
  EXPECT_NE(host_.Statuses().back().message, "paused by the operator");
  host_.Clear();
  Tick();
  ASSERT_EQ(host_.Drives().size(), 1u);
  EXPECT_FALSE(Stop(host_.Drives()[0])) << "did not drive after RESUME";
  // Commands for another mission are ignored.
  EXPECT_FALSE(sup_.Pause("other", clock_.SteadyS(), {}));
  EXPECT_FALSE(sup_.Resume("other", clock_.SteadyS(), {}));
}

TEST_F(MissionSupervisorTest, AbortAndCancelStopAndReportCanceled) {
  Start(StartOf("m1"));
  for (int i = 0; i < 3; ++i) Tick();
  EXPECT_FALSE(sup_.Abort("other", clock_.SteadyS(), {}));
  EXPECT_TRUE(sup_.active());
  host_.Clear();
  ASSERT_TRUE(sup_.Abort("m1", clock_.SteadyS(), {}));
  EXPECT_FALSE(sup_.active());
  ASSERT_FALSE(host_.events.empty());
  EXPECT_EQ(host_.events.front().kind, FakeHost::Event::kDrive) << "0/0 first";
  EXPECT_TRUE(Stop(host_.events.front().drive));
  EXPECT_EQ(host_.Statuses().back().phase, MissionPhase::kCanceled);
  EXPECT_EQ(host_.Statuses().back().message, "aborted by the operator");
  EXPECT_EQ(host_.Counted(Counter::kCanceled), 1);
  EXPECT_EQ(host_.view, MissionView{});
  // After it, steps between missions drive nothing and try to activate a model.
  host_.Clear();
  const int applies = host_.apply_calls;
  Tick();
  EXPECT_TRUE(host_.events.empty());
  EXPECT_EQ(host_.apply_calls, applies + 1);

  Start(StartOf("m2"));
  Tick();
  sup_.Cancel("e-stop", clock_.SteadyS(), {});
  EXPECT_EQ(host_.Statuses().back().message, "e-stop");
  EXPECT_EQ(host_.Statuses().back().phase, MissionPhase::kCanceled);
  EXPECT_TRUE(Stop(host_.last_drive));
  sup_.Cancel("again", clock_.SteadyS(), {});  // none running: nothing
  EXPECT_EQ(host_.Counted(Counter::kCanceled), 1) << "m2 (m1's count was cleared)";
}

TEST_F(MissionSupervisorTest, EStopStepSendsStopOnly) {
  Start(StartOf("m1"));
  Tick();
  host_.Clear();
  for (int i = 0; i < 4; ++i) Tick(MissionSituation{.estop = true});
  ASSERT_EQ(host_.events.size(), 4u);
  for (const auto& e : host_.events) {
    EXPECT_EQ(e.kind, FakeHost::Event::kDrive);
    EXPECT_EQ(e.source, Source::kEStop);
    EXPECT_TRUE(Stop(e.drive));
  }
}

TEST_F(MissionSupervisorTest, AStartDuringTeleopWaitsForTheSessionToEnd) {
  const MissionSituation teleop{.teleop_session = "s1"};
  Start(StartOf("m1"), teleop);
  ASSERT_TRUE(sup_.waiting_for_teleop());
  EXPECT_EQ(host_.Counted(Counter::kStarted), 0) << "not started while queued";
  ASSERT_EQ(host_.Statuses().size(), 1u);
  EXPECT_EQ(host_.Statuses()[0].phase, MissionPhase::kQueued);
  EXPECT_EQ(host_.Statuses()[0].message, "queued: waiting for teleop session 's1' to end");
  // While the session lasts: no command (the rover is the driver's), the status at 2 Hz.
  host_.Clear();
  for (int i = 0; i < 16; ++i) Tick(teleop);  // 2 s
  EXPECT_TRUE(host_.Drives().empty());
  EXPECT_EQ(host_.Statuses().size(), 4u);
  // A PAUSE of the queued mission sends no 0/0 either.
  EXPECT_TRUE(sup_.Pause("m1", clock_.SteadyS(), teleop));
  EXPECT_TRUE(host_.Drives().empty());
  EXPECT_TRUE(sup_.Resume("m1", clock_.SteadyS(), teleop));
  // Another session beginning keeps it queued (it only takes over an underway mission).
  sup_.TeleopSessionBegan(clock_.SteadyS(), MissionSituation{.teleop_session = "s2"});
  EXPECT_TRUE(sup_.waiting_for_teleop());
  // The session ends: the mission starts and drives.
  Tick();
  EXPECT_FALSE(sup_.waiting_for_teleop());
  EXPECT_EQ(host_.Counted(Counter::kStarted), 1);
  EXPECT_EQ(host_.Statuses().back().phase, MissionPhase::kUnderway);
  ASSERT_FALSE(host_.Drives().empty());
  EXPECT_FALSE(Stop(host_.Drives().back()));
}

TEST_F(MissionSupervisorTest, AbortOfAQueuedMissionLeavesTheDriverAlone) {
  const MissionSituation teleop{.teleop_session = "s1"};
  Start(StartOf("m1"), teleop);
  Tick(teleop);
  host_.Clear();
  ASSERT_TRUE(sup_.Abort("m1", clock_.SteadyS(), teleop));
  EXPECT_TRUE(host_.Drives().empty()) << "0/0 interrupted the driver";
  EXPECT_EQ(host_.Statuses().back().phase, MissionPhase::kCanceled);
  EXPECT_EQ(host_.Statuses().back().message, "aborted by the operator");
  EXPECT_EQ(host_.Counted(Counter::kStarted), 0);
  EXPECT_EQ(host_.Counted(Counter::kCanceled), 1);
}

TEST_F(MissionSupervisorTest, ATeleopSessionTakesOverAnUnderwayMission) {
  Start(StartOf("m1"));
  Tick();
  host_.Clear();
  sup_.TeleopSessionBegan(clock_.SteadyS(), MissionSituation{.teleop_session = "s1"});
  EXPECT_FALSE(sup_.active());
  EXPECT_EQ(host_.Statuses().back().message, "teleop session 's1' took over");
  EXPECT_EQ(host_.Statuses().back().phase, MissionPhase::kCanceled);
  EXPECT_TRUE(Stop(host_.last_drive));
}

TEST_F(MissionSupervisorTest, StatusIsPublishedOnChangesAndAtTheStatusRate) {
  Start(StartOf("m1", 200));
  Tick();  // underway
  // Driving, the message says the distance left to 0.1 m ("driving to waypoint 1/1 (199.9 m)"):
  // every tick that changes it publishes (7.5 cm a tick: most do), more often than 2 Hz.
  host_.Clear();
  for (int i = 0; i < 4; ++i) Tick();  // 0.5 s
  EXPECT_GE(host_.Statuses().size(), 3u);
  // Paused nothing changes: 2 Hz.
  ASSERT_TRUE(sup_.Pause("m1", clock_.SteadyS(), {}));
  host_.Clear();
  for (int i = 0; i < 40; ++i) Tick();  // 5 s
  EXPECT_EQ(host_.Statuses().size(), 10u) << "2 Hz";
  ASSERT_TRUE(sup_.Resume("m1", clock_.SteadyS(), {}));
  // A hold is a change: published at once; while it lasts (same message) at 2 Hz; its end at
  // once.
  host_.Clear();
  host_.sdk_error = "GET /data: fake failure";
  Tick();
  ASSERT_EQ(host_.Statuses().size(), 1u);
  EXPECT_NE(host_.Statuses()[0].message.find("SDK error"), std::string::npos)
      << host_.Statuses()[0].message;
  EXPECT_EQ(host_.Statuses()[0].holds, 1u);
  EXPECT_EQ(host_.view.hold, host_.Statuses()[0].message) << "RobotState shows the hold";
  EXPECT_TRUE(Stop(host_.last_drive));
  for (int i = 0; i < 8; ++i) Tick();  // 1 s more
  EXPECT_EQ(host_.Statuses().size(), 3u);
  host_.sdk_error.clear();
  Tick();
  EXPECT_EQ(host_.Statuses().size(), 4u);
  EXPECT_EQ(host_.view.hold, "");
  EXPECT_FALSE(Stop(host_.last_drive));
}

// A START's deadline reaches that mission's runner (and only that one's); every status carries
// the deadline, the time run and the speed cap, so an operator knows what to expect.
TEST(MissionSupervisorDeadline, AStartsDeadlineReachesTheRunnerAndStatusesSayIt) {
  FakeHost host;
  MissionSupervisorOptions options;
  options.mission.nominal_speed_mps = 0.5;
  MissionSupervisor sup(options, &host);
  ManualClock clock(100.0);
  const auto start_of = [&](const std::string& id, double deadline_s) {
    MissionStart s;
    s.mission_id = id;
    s.sent_unix_s = clock.UnixS();
    mission::MissionWaypoint w;
    w.lat_deg = kLat + 200 / kMPerDegLat;  // 200 m north: far more than 3 s of driving
    w.lon_deg = kLon;
    s.waypoints = {w};
    s.deadline_s = deadline_s;
    return s;
  };
  const auto tick = [&] {
    clock.Advance(kTickS);
    sup.Step(clock.SteadyS(), {});
  };

  sup.Start(start_of("m1", 3), clock.SteadyS(), clock.UnixS(), {});
  ASSERT_EQ(host.Statuses().size(), 1u);
  EXPECT_LE(host.Statuses()[0].deadline_s, 0) << "queued: no deadline yet";
  EXPECT_EQ(host.Statuses()[0].elapsed_s, 0);
  EXPECT_DOUBLE_EQ(host.Statuses()[0].speed_cap_mps, 0.5);
  tick();
  EXPECT_EQ(host.Statuses().back().phase, MissionPhase::kUnderway);
  EXPECT_DOUBLE_EQ(host.Statuses().back().deadline_s, 3);
  for (int i = 0; i < 8; ++i) tick();  // 1 s
  EXPECT_NEAR(host.Statuses().back().elapsed_s, 1, 1e-9);
  EXPECT_DOUBLE_EQ(host.Statuses().back().speed_cap_mps, 0.5);
  int ticks = 0;
  while (sup.active() && ticks < 100) {
    tick();
    ++ticks;
  }
  ASSERT_FALSE(sup.active());
  const MissionStatusView final = host.Statuses().back();
  EXPECT_EQ(final.phase, MissionPhase::kFailed);
  EXPECT_EQ(final.message, "deadline passed: 3.0 s (the mission's own)");
  EXPECT_NEAR(final.elapsed_s, 3, kTickS + 1e-9);
  EXPECT_DOUBLE_EQ(final.deadline_s, 3);
  EXPECT_TRUE(Stop(host.last_drive)) << "the rover is stopped";

  // The next mission without one gets the options' rule: 3 x the route left at 0.5 m/s.
  sup.Start(start_of("m2", 0), clock.SteadyS(), clock.UnixS(), {});
  tick();
  EXPECT_NEAR(host.Statuses().back().deadline_s, 3 * (200 - host.y_m) / 0.5, 2);
  sup.Cancel("test over", clock.SteadyS(), {});

  // A negative deadline is refused, naming it.
  host.Clear();
  sup.Start(start_of("m3", -5), clock.SteadyS(), clock.UnixS(), {});
  ASSERT_EQ(host.Statuses().size(), 1u);
  EXPECT_EQ(host.Statuses()[0].phase, MissionPhase::kFailed);
  EXPECT_NE(host.Statuses()[0].message.find("deadline_s"), std::string::npos)
      << host.Statuses()[0].message;
  EXPECT_FALSE(sup.active());
}

TEST_F(MissionSupervisorTest, TheGpsFallbackDoesNotDriveBlind) {
  host_.camera_ok = false;
  Start(StartOf("m1"));
  Tick();
  Tick();
  EXPECT_TRUE(Stop(host_.last_drive));
  EXPECT_NE(host_.Statuses().back().message.find("front camera: no frame yet"), std::string::npos)
      << host_.Statuses().back().message;
  host_.camera_ok = true;
  Tick();
  EXPECT_FALSE(Stop(host_.last_drive));
  // The newest frame ages past camera_stale_s (1 s): held again.
  host_.camera_ok = false;
  for (int i = 0; i < 8; ++i) Tick();
  EXPECT_FALSE(Stop(host_.last_drive)) << "1 s old is not stale yet";
  Tick();
  EXPECT_TRUE(Stop(host_.last_drive));
  EXPECT_NE(host_.Statuses().back().message.find("front camera: newest frame 1125 ms old"),
            std::string::npos)
      << host_.Statuses().back().message;
}

TEST_F(MissionSupervisorTest, ModelsActivateBetweenMissionsAndAFailureIsReportedFirst) {
  host_.pending = std::make_shared<NanPolicy>("v-nan");
  Start(StartOf("m1"));  // the prepared model takes over before the mission starts
  EXPECT_EQ(host_.Counted(Counter::kModelActivation), 1);
  EXPECT_EQ(host_.Statuses().back().policy, "logonav v-nan");
  int ticks = 0;
  while (sup_.active() && ticks < 100) {
    Tick();
    ++ticks;
  }
  ASSERT_FALSE(sup_.active());
  const MissionStatusView final = host_.Statuses().back();
  EXPECT_EQ(final.phase, MissionPhase::kFailed);
  EXPECT_NE(final.message.find("model failed"), std::string::npos) << final.message;
  // Failure counted and reported before the status that says so.
  const auto& e = host_.events;
  ASSERT_GE(e.size(), 4u);
  EXPECT_EQ(e[e.size() - 4].kind, FakeHost::Event::kCount);
  EXPECT_EQ(e[e.size() - 4].counter, Counter::kFailed);
  EXPECT_EQ(e[e.size() - 3].kind, FakeHost::Event::kModelFailure);
  EXPECT_EQ(e[e.size() - 3].text.rfind("v-nan: ", 0), 0u) << e[e.size() - 3].text;
  EXPECT_EQ(e[e.size() - 2].kind, FakeHost::Event::kPublish);
  // Not while a mission runs, but between missions a prepared model is activated.
  host_.active.reset();  // the rollback: the GPS fallback drives m2
  Start(StartOf("m2"));
  EXPECT_EQ(host_.Statuses().back().policy, "gps-fallback");
  host_.pending = std::make_shared<NanPolicy>("v-next");
  const int applies = host_.apply_calls;
  Tick();
  EXPECT_EQ(host_.apply_calls, applies) << "no swap during a mission";
  ASSERT_TRUE(sup_.active());
  ASSERT_TRUE(sup_.Abort("m2", clock_.SteadyS(), {}));
  Tick();
  EXPECT_EQ(host_.Counted(Counter::kModelActivation), 2);
  EXPECT_EQ(host_.ActiveModelVersion(), "v-next");
}

TEST_F(MissionSupervisorTest, AnInterruptedMissionIsReportedFailed) {
  sup_.ReportInterrupted("m-old", clock_.SteadyS());
  ASSERT_EQ(host_.Statuses().size(), 1u);
  EXPECT_EQ(host_.Statuses()[0].mission_id, "m-old");
  EXPECT_EQ(host_.Statuses()[0].phase, MissionPhase::kFailed);
  EXPECT_EQ(host_.Statuses()[0].message, "the agent restarted during the mission");
  EXPECT_EQ(host_.Counted(Counter::kFailed), 1);
  EXPECT_FALSE(sup_.active());
}

TEST(MissionSupervisorOptionsCheck, RejectsBadOptions) {
  FakeHost host;
  MissionSupervisorOptions o;
  o.status_hz = 0;
  EXPECT_THROW(MissionSupervisor(o, &host), std::invalid_argument);
  o = {};
  o.max_age_s = -1;
  EXPECT_THROW(MissionSupervisor(o, &host), std::invalid_argument);
  EXPECT_THROW(MissionSupervisor({}, nullptr), std::invalid_argument);
}

TEST(ManualClockTest, MovesOnlyWhenTold) {
  ManualClock clock(5.0);
  const double unix0 = clock.UnixS();
  EXPECT_DOUBLE_EQ(clock.SteadyS(), 5.0);
  clock.Advance(1.5);
  EXPECT_DOUBLE_EQ(clock.SteadyS(), 6.5);
  EXPECT_DOUBLE_EQ(clock.UnixS(), unix0 + 1.5);
  clock.SetSteadyS(10.0);
  EXPECT_DOUBLE_EQ(clock.SteadyS(), 10.0);
  EXPECT_DOUBLE_EQ(clock.UnixS(), unix0 + 5.0);
  EXPECT_THROW(clock.Advance(-1), std::invalid_argument);
  EXPECT_THROW(clock.SetSteadyS(9.0), std::invalid_argument);
  clock.SetUnixS(42.0);  // a wall clock may jump
  EXPECT_DOUBLE_EQ(clock.UnixS(), 42.0);
  EXPECT_DOUBLE_EQ(clock.SteadyS(), 10.0);
}

}  // namespace
}  // namespace erz::edge::mission_supervisor_test
