// Unit tests of the checkpoint game runner (edge/game_runner.h): SDK answers in the shapes the
// SDK (and erz-sim's copy of it) sends, GPS fixes and times all given by the test; nothing
// sleeps and nothing is sent anywhere.
#include "edge/game_runner.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <vector>

#include "common/geodesy.h"

// Its own namespace: in a unity build this file shares a translation unit with the other tests.
namespace erz::edge::game_runner_test {
namespace {

using Json = nlohmann::json;

constexpr double kLat = 37.77, kLon = -122.41;
constexpr double kT0 = 1000;               // steady seconds
constexpr double kUnix0 = 1.75e9;          // wall seconds
constexpr double kDegPerM = 1 / 111111.0;  // latitude degrees per metre (close enough here)

// Checkpoints 40 m and 80 m north of (kLat, kLon), as the SDK lists them (8-decimal strings).
std::string ListBody(int latest_scanned = 0, int count = 2) {
  Json list = Json::array();
  for (int i = 1; i <= count; ++i) {
    char lat[32], lon[32];
    std::snprintf(lat, sizeof lat, "%.8f", kLat + 40.0 * i * kDegPerM);
    std::snprintf(lon, sizeof lon, "%.8f", kLon);
    list.push_back({{"id", 1000 + i}, {"sequence", i}, {"latitude", lat}, {"longitude", lon}});
  }
  return Json{{"checkpoints_list", list}, {"latest_scanned_checkpoint", latest_scanned}}.dump();
}
geo::LatLon North(double m) { return {kLat + m * kDegPerM, kLon, 0}; }

GameAnswer Ok(const Json& body = {{"message", "ok"}}) { return {200, body.dump()}; }
GameAnswer NotWithin(double distance_m) {
  return {400, Json{{"detail",
                     {{"error", "Bot is not within 15 meters from the checkpoint"},
                      {"proximate_distance_to_checkpoint", distance_m}}}}
                   .dump()};
}
GameAnswer Reached(int next_sequence, bool completed) {
  return Ok({{"message", "Checkpoint reached successfully"},
             {"next_checkpoint_sequence", next_sequence},
             {"mission_completed", completed}});
}

GameCommandValue Start(const std::string& id, double sent_unix_s = kUnix0) {
  return {id, GameOp::kStart, "player-1", sent_unix_s};
}
GameCommandValue End(const std::string& id, double sent_unix_s = kUnix0) {
  return {id, GameOp::kEnd, "", sent_unix_s};
}

class GameRunnerTest : public ::testing::Test {
 protected:
  // The next call, which must be `want`, answered with `answer`.
  void Expect(GameCall want, const GameAnswer& answer) {
    const std::optional<GameCall> call = runner_.NextCall(now_);
    ASSERT_TRUE(call.has_value()) << "expected " << Path(want) << ", got no call";
    ASSERT_EQ(*call, want) << "expected " << Path(want) << ", got " << Path(*call);
    calls_.push_back(*call);
    runner_.Answer(*call, answer, now_, unix_());
  }
  void ExpectNoCall() {
    const std::optional<GameCall> call = runner_.NextCall(now_);
    EXPECT_FALSE(call.has_value()) << "unexpected " << Path(*call);
    if (call) runner_.Answer(*call, Ok(), now_, unix_());
  }
  // START of `id`, the SDK mission started, its checkpoints read: the game plays.
  void StartPlaying(const std::string& id, const std::string& list = ListBody()) {
    ASSERT_EQ(runner_.Command(Start(id), now_, unix_()), GameRunner::Verdict::kStarted);
    Expect(GameCall::kStartMission, Ok({{"message", "Mission started successfully"}}));
    Expect(GameCall::kCheckpointsList, {200, list});
  }
  void Advance(double s) { now_ += s; }
  double unix_() const { return kUnix0 + (now_ - kT0); }
  std::vector<GameStatusView> Statuses() {
    std::vector<GameStatusView> s = runner_.TakeStatuses(now_);
    seen_.insert(seen_.end(), s.begin(), s.end());
    return s;
  }
  GameStatusView Latest() {
    Statuses();
    EXPECT_FALSE(seen_.empty());
    return seen_.empty() ? GameStatusView{} : seen_.back();
  }

  GameRunner runner_;
  double now_ = kT0;
  std::vector<GameCall> calls_;
  std::vector<GameStatusView> seen_;
};

TEST_F(GameRunnerTest, StartReadsTheCheckpointsAndPlays) {
  EXPECT_TRUE(runner_.idle());
  EXPECT_EQ(runner_.Command(Start("g1"), now_, unix_()), GameRunner::Verdict::kStarted);
  EXPECT_TRUE(runner_.running());
  EXPECT_EQ(runner_.game_id(), "g1");
  std::vector<GameStatusView> s = Statuses();
  ASSERT_EQ(s.size(), 1u);
  EXPECT_EQ(s[0].state, GameState::kStarting);
  EXPECT_EQ(s[0].game_id, "g1");
  EXPECT_EQ(s[0].player, "player-1");
  EXPECT_EQ(s[0].started_unix_s, kUnix0);
  EXPECT_TRUE(s[0].checkpoints.empty());

  Expect(GameCall::kStartMission, Ok({{"message", "Mission started successfully"}}));
  s = Statuses();
  ASSERT_EQ(s.size(), 1u);
  EXPECT_EQ(s[0].state, GameState::kStarting);
  EXPECT_EQ(s[0].message, "reading the checkpoints");
  // The SDK's list is read next (once), whatever the start answered.
  EXPECT_EQ(runner_.NextCall(now_), GameCall::kCheckpointsList);
}

TEST_F(GameRunnerTest, CheckpointsKnownMeansPlaying) {
  StartPlaying("g1", ListBody(/*latest_scanned=*/0, /*count=*/3));
  const GameStatusView s = Latest();
  EXPECT_EQ(s.state, GameState::kPlaying);
  ASSERT_EQ(s.checkpoints.size(), 3u);
  for (uint32_t i = 0; i < 3; ++i) {
    EXPECT_EQ(s.checkpoints[i].seq, i + 1);
    EXPECT_NEAR(s.checkpoints[i].lat_deg, kLat + 40.0 * (i + 1) * kDegPerM, 1e-8);
    EXPECT_DOUBLE_EQ(s.checkpoints[i].lon_deg, kLon);
    EXPECT_FALSE(s.checkpoints[i].reached);
  }
  EXPECT_EQ(s.reached, 0u);
  EXPECT_EQ(s.message, "next: checkpoint 1 of 3");
  // STARTING, STARTING (reading the checkpoints), PLAYING: each change once.
  ASSERT_EQ(seen_.size(), 3u);
  EXPECT_EQ(seen_[1].message, "reading the checkpoints");
  EXPECT_EQ(calls_, (std::vector<GameCall>{GameCall::kStartMission, GameCall::kCheckpointsList}));
}

TEST_F(GameRunnerTest, ReadsTheNestedListOfAStartAnswerAndWhatTheSdkScannedAlready) {
  // The shape POST /start-mission answers with, nested once more; sequence 1 was scanned before
  // (an SDK mission that was already running).
  const Json nested = {{"message", "Mission started successfully"},
                       {"checkpoints_list", Json::parse(ListBody(1, 2))}};
  StartPlaying("g1", nested.dump());
  const GameStatusView s = Latest();
  EXPECT_EQ(s.state, GameState::kPlaying);
  ASSERT_EQ(s.checkpoints.size(), 2u);
  EXPECT_TRUE(s.checkpoints[0].reached);
  EXPECT_EQ(s.checkpoints[0].reached_unix_s, 0);
  EXPECT_EQ(s.reached, 1u);
  EXPECT_EQ(s.message, "next: checkpoint 2 of 2");
}

TEST_F(GameRunnerTest, ClaimsOnlyWithinReachAtMostOncePerSecondWithAFreshFix) {
  StartPlaying("g1");
  ExpectNoCall();               // no fix yet
  runner_.Fix(North(0), now_);  // 40 m from checkpoint 1
  ExpectNoCall();
  runner_.Fix(North(24.5), now_);  // 15.5 m
  ExpectNoCall();
  runner_.Fix(North(26), now_);  // 14 m: within reach
  Expect(GameCall::kCheckpointReached, NotWithin(16.2));
  // Again at most once per second, whatever the GPS says.
  for (double dt : {0.1, 0.5, 0.9}) {
    now_ = kT0 + dt;
    runner_.Fix(North(30), now_);
    ExpectNoCall();
  }
  now_ = kT0 + 1.0;
  Expect(GameCall::kCheckpointReached, NotWithin(15.3));
  // A fix older than gps_stale_s claims nothing.
  now_ += 1.0 + runner_.options().gps_stale_s;
  ExpectNoCall();
  runner_.Fix(North(38), now_);
  Expect(GameCall::kCheckpointReached, Reached(2, false));
  const GameStatusView s = Latest();
  EXPECT_EQ(s.state, GameState::kPlaying);
  EXPECT_EQ(s.reached, 1u);
  EXPECT_TRUE(s.checkpoints[0].reached);
  EXPECT_DOUBLE_EQ(s.checkpoints[0].reached_unix_s, unix_());
  EXPECT_FALSE(s.checkpoints[1].reached);
  EXPECT_EQ(s.message, "next: checkpoint 2 of 2");
  // The next checkpoint is 42 m away now: no claim until the rover is near it.
  now_ += 1.0;
  ExpectNoCall();
}

// The player's claim (GAME_CLAIM) goes out at once, however far the robot's own GPS puts it (or
// without a fix): the SDK's 15 m rule decides; only the playing game's claim counts.
TEST_F(GameRunnerTest, ThePlayersClaimGoesOutWhateverTheGpsSays) {
  EXPECT_EQ(runner_.Command({"g1", GameOp::kClaim, "player-1", kUnix0}, now_, unix_()),
            GameRunner::Verdict::kNotRunning);
  StartPlaying("g1");
  EXPECT_EQ(runner_.Command({"g2", GameOp::kClaim, "player-1", kUnix0}, now_, unix_()),
            GameRunner::Verdict::kNotRunning);
  ExpectNoCall();  // no fix: the agent claims nothing by itself
  EXPECT_EQ(runner_.Command({"g1", GameOp::kClaim, "player-1", kUnix0}, now_, unix_()),
            GameRunner::Verdict::kClaimed);
  Expect(GameCall::kCheckpointReached, NotWithin(40.2));
  EXPECT_EQ(Latest().message,
            "checkpoint 1 of 2 not reached yet: Bot is not within 15 meters from the checkpoint "
            "(40.2 m from it)");
  ExpectNoCall();  // one claim per request
  // Still at most one claim per claim_interval_s.
  runner_.Fix(North(0), now_);  // 40 m away
  EXPECT_EQ(runner_.Command({"g1", GameOp::kClaim, "player-1", kUnix0 + 0.5}, now_, unix_()),
            GameRunner::Verdict::kClaimed);
  ExpectNoCall();
  now_ += 1.0;
  Expect(GameCall::kCheckpointReached, Reached(2, false));
  EXPECT_EQ(Latest().reached, 1u);
}

TEST_F(GameRunnerTest, RefusalsAreToleratedHoweverMany) {
  StartPlaying("g1");
  for (int i = 0; i < 3 * runner_.options().max_claim_errors; ++i) {
    now_ += 1.0;
    runner_.Fix(North(30), now_);
    Expect(GameCall::kCheckpointReached, NotWithin(15.5));
  }
  const GameStatusView s = Latest();
  EXPECT_EQ(s.state, GameState::kPlaying);
  EXPECT_EQ(s.message,
            "checkpoint 1 of 2 not reached yet: Bot is not within 15 meters from the checkpoint "
            "(15.5 m from it)");
  EXPECT_TRUE(runner_.running());
}

TEST_F(GameRunnerTest, OtherClaimErrorsAreRetriedThenFailTheGame) {
  StartPlaying("g1");
  const int max = runner_.options().max_claim_errors;
  for (int i = 1; i < max; ++i) {
    now_ += 1.0;
    runner_.Fix(North(30), now_);
    Expect(GameCall::kCheckpointReached, {0, "connection refused"});
    EXPECT_EQ(Latest().state, GameState::kPlaying);
  }
  EXPECT_NE(Latest().message.find("no answer: connection refused (trying again)"),
            std::string::npos)
      << Latest().message;
  now_ += 1.0;
  runner_.Fix(North(30), now_);
  Expect(GameCall::kCheckpointReached, {500, R"({"detail":"game server down"})"});
  const GameStatusView s = Latest();
  EXPECT_EQ(s.state, GameState::kFailed);
  EXPECT_NE(s.message.find("failed " + std::to_string(max) + " times in a row"), std::string::npos);
  EXPECT_NE(s.message.find("answered 500: game server down"), std::string::npos) << s.message;
  Expect(GameCall::kEndMission, Ok());
  EXPECT_TRUE(runner_.idle());
}

TEST_F(GameRunnerTest, AllReachedWinsAndEndsTheSdkMission) {
  StartPlaying("g1");
  runner_.Fix(North(39), now_);
  Expect(GameCall::kCheckpointReached, Reached(2, false));
  now_ += 1.0;
  runner_.Fix(North(81), now_);
  Expect(GameCall::kCheckpointReached, Reached(3, true));
  const GameStatusView s = Latest();
  EXPECT_EQ(s.state, GameState::kWon);
  EXPECT_EQ(s.reached, 2u);
  EXPECT_EQ(s.message, "all 2 checkpoints reached");
  EXPECT_FALSE(runner_.running());
  EXPECT_FALSE(runner_.idle()) << "the SDK mission is still to be ended";
  Expect(GameCall::kEndMission, Ok({{"message", "Mission ended successfully"}}));
  EXPECT_TRUE(runner_.idle());
  now_ += 5;
  ExpectNoCall();
  EXPECT_TRUE(Statuses().empty()) << "nothing more once the game is over";
}

TEST_F(GameRunnerTest, TheSdkSayingCompletedWinsAtOnce) {
  StartPlaying("g1", ListBody(0, 3));
  runner_.Fix(North(40), now_);
  Expect(GameCall::kCheckpointReached, Reached(4, true));
  const GameStatusView s = Latest();
  EXPECT_EQ(s.state, GameState::kWon);
  EXPECT_EQ(s.reached, 3u);
}

TEST_F(GameRunnerTest, GameEndEndsTheGameAndTheSdkMission) {
  StartPlaying("g1");
  EXPECT_EQ(runner_.Command(End("other"), now_, unix_()), GameRunner::Verdict::kNotRunning);
  EXPECT_TRUE(runner_.running());
  EXPECT_EQ(runner_.Command(End("g1"), now_, unix_()), GameRunner::Verdict::kEnded);
  const GameStatusView s = Latest();
  EXPECT_EQ(s.state, GameState::kEnded);
  EXPECT_EQ(s.message, "ended by the control plane");
  EXPECT_EQ(s.checkpoints.size(), 2u) << "the final status keeps the checkpoints";
  // A refused end is tried again, one claim interval apart, end_attempts times in all.
  Expect(GameCall::kEndMission, {0, "timed out"});
  ExpectNoCall();
  now_ += 1.0;
  Expect(GameCall::kEndMission, {500, "{}"});
  now_ += 1.0;
  Expect(GameCall::kEndMission, {500, "{}"});
  now_ += 1.0;
  ExpectNoCall();
  EXPECT_TRUE(runner_.idle());
  EXPECT_EQ(runner_.Command(End("g1"), now_, unix_()), GameRunner::Verdict::kNotRunning);
}

TEST_F(GameRunnerTest, AnEndBeforeTheStartWentOutOwesTheSdkNothing) {
  EXPECT_EQ(runner_.Command(Start("g1"), now_, unix_()), GameRunner::Verdict::kStarted);
  EXPECT_EQ(runner_.Command(End("g1"), now_, unix_()), GameRunner::Verdict::kEnded);
  ExpectNoCall();
  EXPECT_TRUE(runner_.idle());
  EXPECT_EQ(Latest().state, GameState::kEnded);
}

TEST_F(GameRunnerTest, ASecondStartForAnotherGameReplacesTheFirst) {
  StartPlaying("g1");
  Statuses();
  seen_.clear();
  EXPECT_EQ(runner_.Command(Start("g1"), now_, unix_()), GameRunner::Verdict::kDuplicate);
  EXPECT_TRUE(Statuses().empty());
  EXPECT_EQ(runner_.Command(Start("g2"), now_, unix_()), GameRunner::Verdict::kReplaced);
  std::vector<GameStatusView> s = Statuses();
  ASSERT_EQ(s.size(), 2u);
  EXPECT_EQ(s[0].game_id, "g1");
  EXPECT_EQ(s[0].state, GameState::kEnded);
  EXPECT_EQ(s[0].message, "replaced by game 'g2'");
  EXPECT_EQ(s[1].game_id, "g2");
  EXPECT_EQ(s[1].state, GameState::kStarting);
  EXPECT_EQ(runner_.game_id(), "g2");
  // The first game's SDK mission is ended before the second one starts.
  Expect(GameCall::kEndMission, Ok());
  Expect(GameCall::kStartMission, Ok());
  Expect(GameCall::kCheckpointsList, {200, ListBody()});
  EXPECT_EQ(Latest().game_id, "g2");
  EXPECT_EQ(Latest().state, GameState::kPlaying);
}

TEST_F(GameRunnerTest, AnSdkErrorOnStartFailsTheGameWithItsMessage) {
  EXPECT_EQ(runner_.Command(Start("g1"), now_, unix_()), GameRunner::Verdict::kStarted);
  Expect(GameCall::kStartMission,
         {500, R"({"detail":"no path long enough for a mission near the rover"})"});
  const GameStatusView s = Latest();
  EXPECT_EQ(s.state, GameState::kFailed);
  EXPECT_EQ(s.message,
            "POST /start-mission answered 500: no path long enough for a mission near the rover");
  EXPECT_FALSE(runner_.running());
  ExpectNoCall();  // the SDK started nothing: nothing to end
  EXPECT_TRUE(runner_.idle());
}

TEST_F(GameRunnerTest, AStartWithoutAnswerFailsAndEndsWhatTheSdkMayHaveStarted) {
  EXPECT_EQ(runner_.Command(Start("g1"), now_, unix_()), GameRunner::Verdict::kStarted);
  Expect(GameCall::kStartMission, {0, "GET 127.0.0.1:8000: timed out"});
  EXPECT_EQ(Latest().state, GameState::kFailed);
  EXPECT_EQ(Latest().message, "POST /start-mission no answer: GET 127.0.0.1:8000: timed out");
  Expect(GameCall::kEndMission, Ok());
}

TEST_F(GameRunnerTest, AnUnusableCheckpointListFailsTheGame) {
  struct Case {
    GameAnswer answer;
    std::string message;
  };
  Json too_many = Json::parse(ListBody(0, 1));
  for (int i = 2; i <= 65; ++i) {
    too_many["checkpoints_list"].push_back(
        {{"sequence", i}, {"latitude", "37.7"}, {"longitude", "-122.4"}});
  }
  const std::vector<Case> cases = {
      {{400, R"({"detail":"Call /start-mission endpoint to start a mission"})"},
       "GET /checkpoints-list answered 400: Call /start-mission endpoint to start a mission"},
      {{200, R"({"checkpoints_list":[],"latest_scanned_checkpoint":0})"},
       "GET /checkpoints-list: the SDK listed no checkpoints"},
      {{200, "not json"}, "GET /checkpoints-list: the answer has no checkpoints_list"},
      {{200, R"({"checkpoints_list":[{"sequence":1,"latitude":"1000","longitude":"1000"}]})"},
       "GET /checkpoints-list: checkpoint 1: latitude/longitude are not valid WGS84 degrees"},
      {{200, too_many.dump()},
       "GET /checkpoints-list: the SDK listed 65 checkpoints, more than the 64 a game carries"},
  };
  int n = 0;
  for (const Case& c : cases) {
    SCOPED_TRACE(c.message);
    const std::string id = "g" + std::to_string(++n);
    ASSERT_EQ(runner_.Command(Start(id), now_, unix_()), GameRunner::Verdict::kStarted);
    Expect(GameCall::kStartMission, Ok());
    Expect(GameCall::kCheckpointsList, c.answer);
    EXPECT_EQ(Latest().state, GameState::kFailed);
    EXPECT_EQ(Latest().message, c.message);
    Expect(GameCall::kEndMission, Ok());
  }
}

TEST_F(GameRunnerTest, OldCommandsAreIgnored) {
  const double old = unix_() - runner_.options().max_command_age_s - 1;
  EXPECT_EQ(runner_.Command(Start("g1", old), now_, unix_()), GameRunner::Verdict::kTooOld);
  EXPECT_FALSE(runner_.running());
  EXPECT_TRUE(Statuses().empty());
  StartPlaying("g2");
  EXPECT_EQ(runner_.Command(End("g2", old), now_, unix_()), GameRunner::Verdict::kTooOld);
  EXPECT_TRUE(runner_.running());
  EXPECT_THROW(runner_.Command(Start(""), now_, unix_()), std::invalid_argument);
}

TEST_F(GameRunnerTest, StatusIsRepeatedEveryTwoSecondsWhileTheGameRuns) {
  StartPlaying("g1");
  Statuses();
  const double interval = runner_.options().status_interval_s;
  EXPECT_EQ(interval, 2.0);
  int published = 0;
  for (int i = 1; i <= 100; ++i) {  // 10 s in 0.1 s steps, the rover far from any checkpoint
    now_ = kT0 + 0.1 * i;
    runner_.Fix(North(0), now_);
    ExpectNoCall();
    const std::vector<GameStatusView> s = Statuses();
    for (const GameStatusView& v : s) EXPECT_EQ(v.state, GameState::kPlaying);
    published += static_cast<int>(s.size());
  }
  EXPECT_GE(published, 5);
  EXPECT_LE(published, 6);
  // A change goes out at once, and the periodic repetition counts from it.
  runner_.Fix(North(30), now_);
  Expect(GameCall::kCheckpointReached, NotWithin(15.1));
  EXPECT_EQ(Statuses().size(), 1u);
  now_ += interval - 0.1;
  EXPECT_TRUE(Statuses().empty());
  // Over: no more repetitions.
  ASSERT_EQ(runner_.Command(End("g1"), now_, unix_()), GameRunner::Verdict::kEnded);
  EXPECT_EQ(Statuses().size(), 1u);
  now_ += 10;
  EXPECT_TRUE(Statuses().empty());
}

TEST_F(GameRunnerTest, TeleopIsNotAffected) {
  // The runner only ever asks for the SDK's four game endpoints: it never drives, so the
  // teleop relay's POST /control stays the gamer's alone.
  StartPlaying("g1");
  for (int i = 0; i < 40; ++i) {
    now_ += 0.5;
    runner_.Fix(North(std::min(81.0, 2.5 * i)), now_);
    if (const std::optional<GameCall> call = runner_.NextCall(now_)) {
      calls_.push_back(*call);
      runner_.Answer(*call, *call == GameCall::kCheckpointReached ? NotWithin(20) : Ok(), now_,
                     unix_());
    }
  }
  ASSERT_EQ(runner_.Command(End("g1"), now_, unix_()), GameRunner::Verdict::kEnded);
  Expect(GameCall::kEndMission, Ok());
  const std::set<std::string> game_paths = {"/start-mission", "/checkpoints-list",
                                            "/checkpoint-reached", "/end-mission"};
  for (GameCall c : calls_) {
    EXPECT_TRUE(game_paths.count(Path(c))) << Path(c);
    EXPECT_STREQ(Method(c), c == GameCall::kCheckpointsList ? "GET" : "POST");
  }
  EXPECT_GT(std::count(calls_.begin(), calls_.end(), GameCall::kCheckpointReached), 5);
}

TEST_F(GameRunnerTest, AStopEndsTheGameAndAnInterruptedOneIsReportedEnded) {
  StartPlaying("g1");
  runner_.End("the agent stopped", now_, unix_());
  EXPECT_EQ(Latest().state, GameState::kEnded);
  EXPECT_EQ(Latest().message, "the agent stopped");
  Expect(GameCall::kEndMission, Ok());

  GameRunner fresh;
  fresh.Interrupted("g0", now_, unix_());
  const std::vector<GameStatusView> s = fresh.TakeStatuses(now_);
  ASSERT_EQ(s.size(), 1u);
  EXPECT_EQ(s[0].game_id, "g0");
  EXPECT_EQ(s[0].state, GameState::kEnded);
  EXPECT_EQ(s[0].message, "the agent restarted during the game");
  const std::optional<GameCall> call = fresh.NextCall(now_);
  ASSERT_TRUE(call.has_value());
  EXPECT_EQ(*call, GameCall::kEndMission);
}

TEST_F(GameRunnerTest, OneCallAtATime) {
  ASSERT_EQ(runner_.Command(Start("g1"), now_, unix_()), GameRunner::Verdict::kStarted);
  const std::optional<GameCall> call = runner_.NextCall(now_);
  ASSERT_EQ(call, GameCall::kStartMission);
  EXPECT_THROW(runner_.NextCall(now_), std::logic_error);
  EXPECT_THROW(runner_.Command(End("g1"), now_, unix_()), std::logic_error);
  EXPECT_THROW(runner_.Answer(GameCall::kEndMission, Ok(), now_, unix_()), std::logic_error);
  runner_.Answer(*call, Ok(), now_, unix_());
  EXPECT_EQ(runner_.NextCall(now_), GameCall::kCheckpointsList);
}

TEST(GameRunnerOptionsCheck, RejectsBadOptions) {
  GameRunnerOptions o;
  o.claim_interval_s = 0;
  EXPECT_THROW(GameRunner{o}, std::invalid_argument);
  o = {};
  o.claim_radius_m = NAN;
  EXPECT_THROW(GameRunner{o}, std::invalid_argument);
  o = {};
  o.end_attempts = 0;
  EXPECT_THROW(GameRunner{o}, std::invalid_argument);
  EXPECT_EQ(ToString(GameState::kWon), "won");
}

}  // namespace
}  // namespace erz::edge::game_runner_test
