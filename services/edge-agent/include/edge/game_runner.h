// The checkpoint game of one robot, without its I/O. A game is the SDK's checkpoint mission (POST
// /start-mission, GET /checkpoints-list, POST /checkpoint-reached, POST /end-mission): the
// control plane starts and ends it with GameCommands, a gamer drives the rover by teleop (the
// runner never drives), and the runner claims each checkpoint, in sequence order, when the
// robot's own GPS says it is within reach. The SDK decides (about 15 m from its own fix); a
// refused claim ("not within") is no error, it is tried again later.
//
// The agent feeds it commands, GPS fixes and the SDK's answers, each with the time, and asks it
// which SDK call to make next and which GameStatus to publish. No DDS, no HTTP, no threads, no
// clock of its own: `now_s` is the agent's steady clock in seconds, `now_unix_s` its wall clock
// (GameStatus times). Single-threaded: one owner (the agent's telemetry thread).
//
// Life of a game:
//   GAME_START   (Command) a new game is kStarting; a game that was running is ended first
//                (kEnded, "replaced by game 'B'", its POST /end-mission before the new start).
//                A START of the running game is a duplicate, ignored.
//   kStarting    NextCall: POST /start-mission, then GET /checkpoints-list (the SDK's list is the
//                authority: the start's own answer is not read). An error answer or none
//                -> kFailed with the SDK's message; a list without checkpoints, with a bad one
//                or with more than kMaxGameCheckpoints -> kFailed. Checkpoints whose sequence is
//                not above the SDK's latest_scanned_checkpoint are reached already.
//   kPlaying     NextCall: POST /checkpoint-reached for the next unreached checkpoint when the
//                latest fix (not older than gps_stale_s) is within claim_radius_m of it, at most
//                once per claim_interval_s. 200: it is reached (and every one before the SDK's
//                next_checkpoint_sequence); all reached, or the SDK says mission_completed ->
//                kWon. 400 "not within": a refusal, the message says so. Any other answer is an
//                error, retried at the same rate; max_claim_errors in a row -> kFailed.
//   GAME_CLAIM   (Command) of the playing game: the player says the next checkpoint is reached;
//                the next NextCall claims it whatever the robot's GPS says (still at most once
//                per claim_interval_s), and the SDK's answer decides as above. Of another game,
//                or before the checkpoints are known: ignored.
//   GAME_END     (Command) of the running game -> kEnded. Of another game: ignored.
//   End()        the agent stops: kEnded with the reason.
//   kWon, kEnded, kFailed are final. Once POST /start-mission has gone out (and was not answered
//   with an error), the end of the game owes a POST /end-mission; NextCall makes it before
//   anything else, up to end_attempts times (1 claim_interval_s apart) until it answers 200.
//   A GAME_END before the start went out owes nothing.
// Statuses (TakeStatuses): one on every change of state, checkpoints, reached count or message,
// and the current one again every status_interval_s while a game is starting or playing.
//
// Calls: NextCall returns at most one call at a time; the caller makes it and passes the answer
// to Answer before it calls anything else of the runner (the agent calls the SDK synchronously).
// Calling another method while a call is outstanding, or Answer for another call, throws
// std::logic_error.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "common/geodesy.h"

namespace erz::edge {

enum class GameOp { kStart, kEnd, kClaim };
// As erz_fleet_GameState, in the same order.
enum class GameState { kStarting, kPlaying, kWon, kEnded, kFailed };

// A GameCommand as the fleet sent it (the fields the runner reads).
struct GameCommandValue {
  std::string game_id;  // must not be empty
  GameOp op = GameOp::kStart;
  std::string player;
  double sent_unix_s = 0;
};

struct GameCheckpointView {
  uint32_t seq = 0;  // the SDK's "sequence", 1-based
  double lat_deg = 0;
  double lon_deg = 0;
  bool reached = false;
  double reached_unix_s = 0;  // 0: reached before the game started (the SDK said so)
  bool operator==(const GameCheckpointView&) const = default;
};

// A GameStatus as the agent publishes it (it adds robot id and time).
struct GameStatusView {
  std::string game_id;
  std::string player;
  GameState state = GameState::kStarting;
  std::vector<GameCheckpointView> checkpoints;  // in sequence order
  uint32_t reached = 0;                         // checkpoints with reached set
  double started_unix_s = 0;
  std::string message;
  bool operator==(const GameStatusView&) const = default;
};

// The SDK calls a game makes. Every one is sent with an empty JSON object as its body (POST) or
// none (GET).
enum class GameCall { kStartMission, kCheckpointsList, kCheckpointReached, kEndMission };
const char* Method(GameCall call);  // "POST" or "GET"
const char* Path(GameCall call);    // "/start-mission", ...

// What the SDK answered.
struct GameAnswer {
  int status = 0;    // the HTTP status; 0: no answer (connection failed, timed out)
  std::string body;  // the answer's body; for status 0, why there was none
};

struct GameRunnerOptions {
  double claim_radius_m = 15;      // claim when the robot's fix is this close (the SDK's radius)
  double claim_interval_s = 1;     // at most one claim (and end retry) per this
  double gps_stale_s = 3;          // an older fix claims nothing
  double status_interval_s = 2;    // GameStatus at least this often while starting or playing
  double max_command_age_s = 300;  // a command sent longer ago is ignored (an old replay)
  int max_claim_errors = 10;       // claim errors (not refusals) in a row that fail the game
  int end_attempts = 3;            // tries of POST /end-mission
};

// At most this many checkpoints per game: what GameStatus carries (dds::kMaxGameCheckpoints).
inline constexpr std::size_t kMaxGameCheckpoints = 64;

class GameRunner {
 public:
  enum class Verdict {
    kStarted,     // a START began a game
    kReplaced,    // a START began a game and ended the one that ran
    kEnded,       // an END ended the running game
    kDuplicate,   // a START of the running game: ignored
    kNotRunning,  // an END or a CLAIM of a game that does not run (or play): ignored
    kClaimed,     // a CLAIM of the playing game: the next call claims the next checkpoint
    kTooOld,      // sent more than max_command_age_s ago: ignored
  };

  // Throws std::invalid_argument naming an option that is not positive.
  explicit GameRunner(GameRunnerOptions options = {});

  // A command for this robot, as described above. Throws std::invalid_argument for an empty
  // game_id.
  Verdict Command(const GameCommandValue& command, double now_s, double now_unix_s);
  // The robot's latest fix (nullopt: none), as of `now_s`.
  void Fix(const std::optional<geo::LatLon>& fix, double now_s);
  // The SDK call to make now, if any.
  std::optional<GameCall> NextCall(double now_s);
  // The answer to the call NextCall returned.
  void Answer(GameCall call, const GameAnswer& answer, double now_s, double now_unix_s);
  // The statuses to publish now, oldest first (see above).
  std::vector<GameStatusView> TakeStatuses(double now_s);
  // Ends the running game, if any, with `reason` (kEnded): the agent stops.
  void End(const std::string& reason, double now_s, double now_unix_s);
  // A game that was running when the agent last stopped (it kept no state of it): reported
  // kEnded ("the agent restarted during the game") with a POST /end-mission owed. Does nothing
  // while a game runs.
  void Interrupted(const std::string& game_id, double now_s, double now_unix_s);

  bool running() const;         // a game is starting or playing
  std::string game_id() const;  // that game, "" when none
  bool idle() const;            // nothing runs and no SDK call is owed
  const GameRunnerOptions& options() const { return options_; }

 private:
  struct Game {
    GameStatusView status;
    bool sdk_started = false;  // POST /start-mission went out (and no error answer came back)
    int claim_errors = 0;      // in a row
  };
  void Finish(GameState state, const std::string& message, double now_s);
  void Changed(double now_s);
  void RequireNoCall(const char* what) const;
  void OnStartAnswer(const GameAnswer& answer, double now_s);
  void OnListAnswer(const GameAnswer& answer, double now_s, double now_unix_s);
  void OnClaimAnswer(const GameAnswer& answer, double now_s, double now_unix_s);
  void OnEndAnswer(const GameAnswer& answer, double now_s);
  const GameCheckpointView* NextCheckpoint() const;
  std::string NextMessage() const;

  GameRunnerOptions options_;
  std::optional<Game> game_;  // starting or playing
  bool list_needed_ = false;  // the start went out: read the checkpoints next
  int end_attempts_left_ = 0;
  double next_end_s_ = -1e18;
  double next_claim_s_ = -1e18;
  bool claim_asked_ = false;  // the player asked to claim the next checkpoint
  std::optional<geo::LatLon> fix_;
  double fix_s_ = -1e18;
  std::optional<GameCall> in_flight_;
  std::vector<GameStatusView> pending_;        // to publish
  std::optional<GameStatusView> last_queued_;  // the latest status queued (change detection)
  double last_status_s_ = -1e18;
};

std::string ToString(GameState state);  // "starting", "playing", "won", "ended", "failed"

}  // namespace erz::edge
