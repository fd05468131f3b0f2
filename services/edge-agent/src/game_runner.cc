// The checkpoint game's state machine (see edge/game_runner.h).
#include "edge/game_runner.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <utility>

#include "common/json_number.h"

namespace erz::edge {
namespace {

using GameJson = nlohmann::json;

// The SDK's reason in an error body: FastAPI's {"detail": "text"} or the game server's
// {"detail": {"error": "text", "proximate_distance_to_checkpoint": d}}; else the start of the body.
std::string SdkDetail(const std::string& body) {
  const GameJson j = GameJson::parse(body, nullptr, false);
  if (j.is_object() && j.contains("detail")) {
    const GameJson& d = j["detail"];
    if (d.is_string()) return d.get<std::string>();
    if (d.is_object() && d.contains("error") && d["error"].is_string()) {
      std::string text = d["error"].get<std::string>();
      if (d.contains("proximate_distance_to_checkpoint")) {
        const std::optional<double> m = JsonNumber(d["proximate_distance_to_checkpoint"]);
        char buf[48];
        if (m && std::isfinite(*m)) {
          std::snprintf(buf, sizeof buf, " (%.1f m from it)", *m);
          text += buf;
        }
      }
      return text;
    }
    return d.dump().substr(0, 200);
  }
  return body.substr(0, 200);
}

std::string DescribeAnswer(const GameAnswer& a) {
  if (a.status == 0) return "no answer: " + a.body;
  return "answered " + std::to_string(a.status) + ": " + SdkDetail(a.body);
}

// The checkpoints of a GET /checkpoints-list answer: {"checkpoints_list": [{id, sequence,
// latitude, longitude}...], "latest_scanned_checkpoint": n}, or that object nested once more
// under "checkpoints_list" (the shape POST /start-mission answers with). Coordinates may be
// numbers or numeric strings. nullopt with `*error` set when the list is unusable.
std::optional<std::vector<GameCheckpointView>> ParseCheckpointList(const std::string& body,
                                                                   std::string* error) {
  GameJson j = GameJson::parse(body, nullptr, false);
  if (j.is_object() && j.contains("checkpoints_list") && j["checkpoints_list"].is_object()) {
    GameJson inner = j["checkpoints_list"];
    j = std::move(inner);
  }
  if (!j.is_object() || !j.contains("checkpoints_list") || !j["checkpoints_list"].is_array()) {
    *error = "the answer has no checkpoints_list";
    return std::nullopt;
  }
  const double latest = NumberOr(j, "latest_scanned_checkpoint", 0);
  const GameJson& items = j["checkpoints_list"];
  if (items.empty()) {
    *error = "the SDK listed no checkpoints";
    return std::nullopt;
  }
  if (items.size() > kMaxGameCheckpoints) {
    *error = "the SDK listed " + std::to_string(items.size()) + " checkpoints, more than the " +
             std::to_string(kMaxGameCheckpoints) + " a game carries";
    return std::nullopt;
  }
  std::vector<GameCheckpointView> out;
  for (const GameJson& item : items) {
    const std::string which = "checkpoint " + std::to_string(out.size() + 1);
    if (!item.is_object()) {
      *error = which + " is not an object";
      return std::nullopt;
    }
    GameCheckpointView c;
    const double seq = NumberOr(item, "sequence", static_cast<double>(out.size() + 1));
    if (!(seq >= 1 && seq <= 1e6) || seq != std::floor(seq)) {
      *error = which + ": sequence is not a positive integer";
      return std::nullopt;
    }
    c.seq = static_cast<uint32_t>(seq);
    c.lat_deg = NumberOr(item, "latitude", NAN);
    c.lon_deg = NumberOr(item, "longitude", NAN);
    if (!geo::IsValidLatLon(c.lat_deg, c.lon_deg)) {
      *error = which + ": latitude/longitude are not valid WGS84 degrees";
      return std::nullopt;
    }
    c.reached = c.seq <= latest;
    out.push_back(c);
  }
  std::sort(out.begin(), out.end(), [](const auto& a, const auto& b) { return a.seq < b.seq; });
  for (std::size_t i = 1; i < out.size(); ++i) {
    if (out[i].seq == out[i - 1].seq) {
      *error = "sequence " + std::to_string(out[i].seq) + " is listed twice";
      return std::nullopt;
    }
  }
  return out;
}

uint32_t CountReached(const std::vector<GameCheckpointView>& cps) {
  return static_cast<uint32_t>(
      std::count_if(cps.begin(), cps.end(), [](const auto& c) { return c.reached; }));
}

}  // namespace

const char* Method(GameCall call) { return call == GameCall::kCheckpointsList ? "GET" : "POST"; }

const char* Path(GameCall call) {
  switch (call) {
    case GameCall::kStartMission:
      return "/start-mission";
    case GameCall::kCheckpointsList:
      return "/checkpoints-list";
    case GameCall::kCheckpointReached:
      return "/checkpoint-reached";
    case GameCall::kEndMission:
      return "/end-mission";
  }
  return "/";
}

std::string ToString(GameState state) {
  switch (state) {
    case GameState::kStarting:
      return "starting";
    case GameState::kPlaying:
      return "playing";
    case GameState::kWon:
      return "won";
    case GameState::kEnded:
      return "ended";
    case GameState::kFailed:
      return "failed";
  }
  return "unknown";
}

GameRunner::GameRunner(GameRunnerOptions options) : options_(options) {
  auto positive = [](double v, const char* name) {
    if (!(v > 0) || !std::isfinite(v)) {
      throw std::invalid_argument(std::string("GameRunner: ") + name + " must be positive, got " +
                                  std::to_string(v));
    }
  };
  positive(options_.claim_radius_m, "claim_radius_m");
  positive(options_.claim_interval_s, "claim_interval_s");
  positive(options_.gps_stale_s, "gps_stale_s");
  positive(options_.status_interval_s, "status_interval_s");
  positive(options_.max_command_age_s, "max_command_age_s");
  positive(options_.max_claim_errors, "max_claim_errors");
  positive(options_.end_attempts, "end_attempts");
}

void GameRunner::RequireNoCall(const char* what) const {
  if (in_flight_) {
    throw std::logic_error(std::string("GameRunner::") + what + " while " + Path(*in_flight_) +
                           " is outstanding: pass its answer to Answer first");
  }
}

GameRunner::Verdict GameRunner::Command(const GameCommandValue& command, double now_s,
                                        double now_unix_s) {
  RequireNoCall("Command");
  if (command.game_id.empty()) throw std::invalid_argument("GameRunner: a command without game id");
  if (now_unix_s - command.sent_unix_s > options_.max_command_age_s) return Verdict::kTooOld;
  if (command.op == GameOp::kClaim) {
    if (!game_ || game_->status.game_id != command.game_id ||
        game_->status.state != GameState::kPlaying) {
      return Verdict::kNotRunning;
    }
    claim_asked_ = true;
    return Verdict::kClaimed;
  }
  if (command.op == GameOp::kEnd) {
    if (!game_ || game_->status.game_id != command.game_id) return Verdict::kNotRunning;
    Finish(GameState::kEnded, "ended by the control plane", now_s);
    return Verdict::kEnded;
  }
  if (game_ && game_->status.game_id == command.game_id) return Verdict::kDuplicate;
  Verdict verdict = Verdict::kStarted;
  if (game_) {
    Finish(GameState::kEnded, "replaced by game '" + command.game_id + "'", now_s);
    verdict = Verdict::kReplaced;
  }
  Game g;
  g.status.game_id = command.game_id;
  g.status.player = command.player;
  g.status.state = GameState::kStarting;
  g.status.started_unix_s = now_unix_s;
  g.status.message = "starting the SDK mission";
  game_ = std::move(g);
  list_needed_ = false;
  next_claim_s_ = -1e18;
  claim_asked_ = false;
  Changed(now_s);
  return verdict;
}

void GameRunner::Fix(const std::optional<geo::LatLon>& fix, double now_s) {
  fix_ = fix;
  fix_s_ = now_s;
}

std::optional<GameCall> GameRunner::NextCall(double now_s) {
  RequireNoCall("NextCall");
  if (end_attempts_left_ > 0) {
    // The ended game's SDK mission goes first: a new game starts only after it.
    if (now_s < next_end_s_) return std::nullopt;
    in_flight_ = GameCall::kEndMission;
    return in_flight_;
  }
  if (!game_) return std::nullopt;
  if (game_->status.state == GameState::kStarting) {
    if (list_needed_) {
      in_flight_ = GameCall::kCheckpointsList;
    } else if (!game_->sdk_started) {
      game_->sdk_started = true;
      in_flight_ = GameCall::kStartMission;
    }
    return in_flight_;
  }
  const GameCheckpointView* next = NextCheckpoint();
  if (next == nullptr || now_s < next_claim_s_) return std::nullopt;
  // The player's claim goes out as it is; the agent's own needs a fresh fix within reach.
  if (!claim_asked_) {
    if (!fix_ || now_s - fix_s_ > options_.gps_stale_s) return std::nullopt;
    if (geo::GeodesicDistanceM(*fix_, {next->lat_deg, next->lon_deg, 0.0}) >
        options_.claim_radius_m) {
      return std::nullopt;
    }
  }
  claim_asked_ = false;
  next_claim_s_ = now_s + options_.claim_interval_s;
  in_flight_ = GameCall::kCheckpointReached;
  return in_flight_;
}

void GameRunner::Answer(GameCall call, const GameAnswer& answer, double now_s, double now_unix_s) {
  if (!in_flight_ || *in_flight_ != call) {
    throw std::logic_error(std::string("GameRunner::Answer for ") + Path(call) +
                           ", which is not the outstanding call");
  }
  in_flight_.reset();
  switch (call) {
    case GameCall::kStartMission:
      return OnStartAnswer(answer, now_s);
    case GameCall::kCheckpointsList:
      return OnListAnswer(answer, now_s, now_unix_s);
    case GameCall::kCheckpointReached:
      return OnClaimAnswer(answer, now_s, now_unix_s);
    case GameCall::kEndMission:
      return OnEndAnswer(answer, now_s);
  }
}

void GameRunner::OnStartAnswer(const GameAnswer& answer, double now_s) {
  if (answer.status == 200) {
    list_needed_ = true;
    game_->status.message = "reading the checkpoints";
    Changed(now_s);
    return;
  }
  // An error answer started nothing; without an answer the SDK may have started it.
  if (answer.status != 0) game_->sdk_started = false;
  Finish(GameState::kFailed, "POST /start-mission " + DescribeAnswer(answer), now_s);
}

void GameRunner::OnListAnswer(const GameAnswer& answer, double now_s, double now_unix_s) {
  (void)now_unix_s;  // checkpoints the SDK had already scanned keep reached_unix_s 0
  list_needed_ = false;
  if (answer.status != 200) {
    Finish(GameState::kFailed, "GET /checkpoints-list " + DescribeAnswer(answer), now_s);
    return;
  }
  std::string error;
  std::optional<std::vector<GameCheckpointView>> list = ParseCheckpointList(answer.body, &error);
  if (!list) {
    Finish(GameState::kFailed, "GET /checkpoints-list: " + error, now_s);
    return;
  }
  GameStatusView& s = game_->status;
  s.checkpoints = std::move(*list);
  s.reached = CountReached(s.checkpoints);
  if (s.reached == s.checkpoints.size()) {
    Finish(GameState::kWon, "all " + std::to_string(s.reached) + " checkpoints reached", now_s);
    return;
  }
  s.state = GameState::kPlaying;
  s.message = NextMessage();
  Changed(now_s);
}

void GameRunner::OnClaimAnswer(const GameAnswer& answer, double now_s, double now_unix_s) {
  GameStatusView& s = game_->status;
  auto next = std::find_if(s.checkpoints.begin(), s.checkpoints.end(),
                           [](const auto& c) { return !c.reached; });
  if (next == s.checkpoints.end()) return;  // cannot happen: a claim needs an unreached one
  const std::string which = "checkpoint " + std::to_string(next - s.checkpoints.begin() + 1) +
                            " of " + std::to_string(s.checkpoints.size());
  if (answer.status == 200) {
    game_->claim_errors = 0;
    next->reached = true;
    next->reached_unix_s = now_unix_s;
    // The SDK is the authority on progress: what it says is next, and whether it is over.
    const GameJson j = GameJson::parse(answer.body, nullptr, false);
    const double sdk_next = NumberOr(j, "next_checkpoint_sequence", 0);
    const bool completed = j.is_object() && j.contains("mission_completed") &&
                           j["mission_completed"].is_boolean() &&
                           j["mission_completed"].get<bool>();
    for (GameCheckpointView& c : s.checkpoints) {
      if (!c.reached && (completed || c.seq < sdk_next)) {
        c.reached = true;
        c.reached_unix_s = now_unix_s;
      }
    }
    s.reached = CountReached(s.checkpoints);
    if (s.reached == s.checkpoints.size()) {
      Finish(GameState::kWon, "all " + std::to_string(s.reached) + " checkpoints reached", now_s);
      return;
    }
    s.message = NextMessage();
    Changed(now_s);
    return;
  }
  const std::string detail = SdkDetail(answer.body);
  if (answer.status == 400 && detail.find("not within") != std::string::npos) {
    game_->claim_errors = 0;
    s.message = which + " not reached yet: " + detail;
    Changed(now_s);
    return;
  }
  if (++game_->claim_errors >= options_.max_claim_errors) {
    Finish(GameState::kFailed,
           "POST /checkpoint-reached failed " + std::to_string(game_->claim_errors) +
               " times in a row; last " + DescribeAnswer(answer),
           now_s);
    return;
  }
  s.message = which + ": POST /checkpoint-reached " + DescribeAnswer(answer) + " (trying again)";
  Changed(now_s);
}

void GameRunner::OnEndAnswer(const GameAnswer& answer, double now_s) {
  if (answer.status == 200) {
    end_attempts_left_ = 0;
    return;
  }
  --end_attempts_left_;
  next_end_s_ = now_s + options_.claim_interval_s;
}

void GameRunner::Finish(GameState state, const std::string& message, double now_s) {
  game_->status.state = state;
  game_->status.message = message;
  if (game_->sdk_started) {
    end_attempts_left_ = options_.end_attempts;
    next_end_s_ = -1e18;
  }
  Changed(now_s);
  game_.reset();
  list_needed_ = false;
}

void GameRunner::Changed(double now_s) {
  const GameStatusView& s = game_->status;
  if (last_queued_ && *last_queued_ == s) return;
  pending_.push_back(s);
  last_queued_ = s;
  last_status_s_ = now_s;
}

std::vector<GameStatusView> GameRunner::TakeStatuses(double now_s) {
  if (game_ && pending_.empty() && now_s - last_status_s_ >= options_.status_interval_s) {
    pending_.push_back(game_->status);
    last_status_s_ = now_s;
  }
  return std::exchange(pending_, {});
}

void GameRunner::End(const std::string& reason, double now_s, double now_unix_s) {
  (void)now_unix_s;
  RequireNoCall("End");
  if (game_) Finish(GameState::kEnded, reason, now_s);
}

void GameRunner::Interrupted(const std::string& game_id, double now_s, double now_unix_s) {
  (void)now_unix_s;
  RequireNoCall("Interrupted");
  if (game_ || game_id.empty()) return;
  GameStatusView s;
  s.game_id = game_id;
  s.state = GameState::kEnded;
  s.message = "the agent restarted during the game";
  pending_.push_back(s);
  last_queued_ = s;
  last_status_s_ = now_s;
  end_attempts_left_ = options_.end_attempts;
  next_end_s_ = -1e18;
}

bool GameRunner::running() const { return game_.has_value(); }

std::string GameRunner::game_id() const { return game_ ? game_->status.game_id : std::string(); }

bool GameRunner::idle() const { return !game_ && end_attempts_left_ == 0 && !in_flight_; }

const GameCheckpointView* GameRunner::NextCheckpoint() const {
  for (const GameCheckpointView& c : game_->status.checkpoints) {
    if (!c.reached) return &c;
  }
  return nullptr;
}

std::string GameRunner::NextMessage() const {
  const auto& cps = game_->status.checkpoints;
  const auto next = std::find_if(cps.begin(), cps.end(), [](const auto& c) { return !c.reached; });
  return "next: checkpoint " + std::to_string(next - cps.begin() + 1) + " of " +
         std::to_string(cps.size());
}

}  // namespace erz::edge
