// Fuzzes the edge agent's reading of the Earth Rovers SDK's JSON answers (edge/game_runner.h:
// POST /start-mission, GET /checkpoints-list, POST /checkpoint-reached, POST /end-mission, and
// their error bodies). The input is cut at each "|A|" into answers; the first byte of each picks
// its HTTP status ('2' 200, '4' 400, '5' 500, '0' no answer, else 200) and the rest is its body.
// A game is started, then every answer goes to the call the runner asks for next, one second
// apart, with the robot's fix at 37.77 N 122.41 W (the seeds place checkpoints there).
// Invariants: nothing but the documented std::invalid_argument / logic_error of misuse (which the
// harness never commits) escapes; published statuses stay within kMaxGameCheckpoints and count
// their reached checkpoints right.
#include <string>

#include "edge/game_runner.h"
#include "fuzz_check.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace erz::edge;
  std::string_view input = erz::fuzz::AsText(data, size);
  GameRunner runner;
  double now_s = 1000, now_unix_s = 1.75e9;
  runner.Command({"game-1", GameOp::kStart, "player-1", now_unix_s}, now_s, now_unix_s);
  while (true) {
    const std::size_t cut = input.find("|A|");
    const std::string_view piece = input.substr(0, cut);
    now_s += 1;
    now_unix_s += 1;
    runner.Fix(erz::geo::LatLon{37.77, -122.41, 0}, now_s);
    if (const std::optional<GameCall> call = runner.NextCall(now_s)) {
      GameAnswer answer;
      const char code = piece.empty() ? '2' : piece[0];
      answer.status = code == '4' ? 400 : code == '5' ? 500 : code == '0' ? 0 : 200;
      answer.body = std::string(piece.empty() ? piece : piece.substr(1));
      runner.Answer(*call, answer, now_s, now_unix_s);
    } else if (runner.running()) {
      runner.Command({"game-1", GameOp::kClaim, "player-1", now_unix_s}, now_s, now_unix_s);
    }
    for (const GameStatusView& s : runner.TakeStatuses(now_s)) {
      FUZZ_CHECK(s.checkpoints.size() <= kMaxGameCheckpoints);
      uint32_t reached = 0;
      for (const GameCheckpointView& c : s.checkpoints) reached += c.reached ? 1 : 0;
      FUZZ_CHECK(reached == s.reached);
    }
    if (cut == std::string_view::npos) break;
    input.remove_prefix(cut + 3);
  }
  return 0;
}
