// The teleop relay's decision logic (see edge/teleop_relay.h).
#include "edge/teleop_relay.h"

#include <algorithm>

namespace erz::edge {
namespace {
constexpr std::size_t kMaxRememberedSessions = 64;
}  // namespace

TeleopRelay::Verdict TeleopRelay::Offer(const TeleopValue& command, double now_s) {
  if (std::find(closed_.begin(), closed_.end(), command.session_id) != closed_.end()) {
    return Verdict::kClosedSession;
  }
  if (active_ && command.session_id == latest_.session_id) {
    if (command.seq <= latest_.seq) return Verdict::kOutOfOrder;
    latest_ = command;
    last_rx_s_ = now_s;
    stopped_ = false;
    return Verdict::kAccepted;
  }
  auto ended = ended_last_seq_.find(command.session_id);
  if (ended != ended_last_seq_.end()) {
    if (command.seq <= ended->second) return Verdict::kOutOfOrder;
    ended_last_seq_.erase(ended);
  }
  if (active_) {
    closed_.push_back(latest_.session_id);
    if (closed_.size() > kMaxRememberedSessions) closed_.pop_front();
  }
  active_ = true;
  stopped_ = false;
  latest_ = command;
  last_rx_s_ = now_s;
  return Verdict::kNewSession;
}

TeleopRelay::Step TeleopRelay::Tick(double now_s) {
  Step step;
  if (!active_) return step;
  const double silence_s = now_s - last_rx_s_;
  step.command = latest_;
  if (silence_s < options_.deadman_s) {
    step.kind = Step::Kind::kDrive;
    return step;
  }
  step.kind = Step::Kind::kStop;
  step.command.linear = 0;
  step.command.angular = 0;
  step.deadman_tripped = !stopped_;
  stopped_ = true;
  if (silence_s >= options_.session_end_s) {
    step.session_ended = true;
    EndSession();
  }
  return step;
}

bool TeleopRelay::EndSession() {
  if (!active_) return false;
  active_ = false;
  if (ended_last_seq_.size() >= kMaxRememberedSessions)
    ended_last_seq_.erase(ended_last_seq_.begin());
  ended_last_seq_[latest_.session_id] = latest_.seq;
  return true;
}

}  // namespace erz::edge
