// Unit tests of TeleopRelay: ordering, sessions, repeat, dead-man and session end.
#include "edge/teleop_relay.h"

#include <gtest/gtest.h>

namespace erz::edge {
namespace {

using Verdict = TeleopRelay::Verdict;
using Kind = TeleopRelay::Step::Kind;

TeleopValue Cmd(const std::string& session, uint32_t seq, double linear) {
  TeleopValue v;
  v.session_id = session;
  v.seq = seq;
  v.linear = linear;
  v.angular = -linear / 2;
  return v;
}

TEST(TeleopRelay, IdleUntilTheFirstCommand) {
  TeleopRelay r;
  EXPECT_EQ(r.Tick(0).kind, Kind::kNone);
  EXPECT_FALSE(r.active());
  EXPECT_EQ(r.Offer(Cmd("a", 1, 0.5), 1.0), Verdict::kNewSession);
  EXPECT_TRUE(r.active());
  const auto step = r.Tick(1.0);
  EXPECT_EQ(step.kind, Kind::kDrive);
  EXPECT_DOUBLE_EQ(step.command.linear, 0.5);
}

TEST(TeleopRelay, IgnoresStaleAndReorderedSeq) {
  TeleopRelay r;
  ASSERT_EQ(r.Offer(Cmd("a", 5, 0.5), 0), Verdict::kNewSession);
  EXPECT_EQ(r.Offer(Cmd("a", 5, -1), 0.01), Verdict::kOutOfOrder);
  EXPECT_EQ(r.Offer(Cmd("a", 3, -1), 0.02), Verdict::kOutOfOrder);
  EXPECT_DOUBLE_EQ(r.Tick(0.05).command.linear, 0.5);
  EXPECT_EQ(r.Offer(Cmd("a", 6, 0.25), 0.06), Verdict::kAccepted);
  EXPECT_DOUBLE_EQ(r.Tick(0.07).command.linear, 0.25);
}

TEST(TeleopRelay, RepeatsTheLatestThenStopsOnSilence) {
  TeleopRelay r({.deadman_s = 0.5, .session_end_s = 5.0});
  r.Offer(Cmd("a", 1, 0.8), 10.0);
  for (double t = 10.0; t < 10.49; t += 0.1) {
    const auto s = r.Tick(t);
    EXPECT_EQ(s.kind, Kind::kDrive) << t;
    EXPECT_DOUBLE_EQ(s.command.linear, 0.8);
    EXPECT_FALSE(s.deadman_tripped);
  }
  const auto stop = r.Tick(10.5);
  EXPECT_EQ(stop.kind, Kind::kStop);
  EXPECT_DOUBLE_EQ(stop.command.linear, 0);
  EXPECT_DOUBLE_EQ(stop.command.angular, 0);
  EXPECT_TRUE(stop.deadman_tripped);
  EXPECT_EQ(stop.command.session_id, "a");
  const auto again = r.Tick(10.6);
  EXPECT_EQ(again.kind, Kind::kStop);
  EXPECT_FALSE(again.deadman_tripped);  // reported once
  EXPECT_FALSE(again.session_ended);
  EXPECT_TRUE(r.active());
  // A command after the trip drives again, and a later silence trips again.
  EXPECT_EQ(r.Offer(Cmd("a", 2, 0.3), 11.0), Verdict::kAccepted);
  EXPECT_EQ(r.Tick(11.0).kind, Kind::kDrive);
  EXPECT_TRUE(r.Tick(11.6).deadman_tripped);
}

TEST(TeleopRelay, SessionEndsAfterSilenceAndMayComeBack) {
  TeleopRelay r({.deadman_s = 0.5, .session_end_s = 2.0});
  r.Offer(Cmd("a", 7, 0.5), 0);
  EXPECT_FALSE(r.Tick(1.9).session_ended);
  const auto end = r.Tick(2.0);
  EXPECT_TRUE(end.session_ended);
  EXPECT_EQ(end.kind, Kind::kStop);
  EXPECT_FALSE(r.active());
  EXPECT_EQ(r.Tick(2.1).kind, Kind::kNone);                       // nothing sent between sessions
  EXPECT_EQ(r.Offer(Cmd("a", 7, 0.5), 3), Verdict::kOutOfOrder);  // a late duplicate
  EXPECT_EQ(r.Offer(Cmd("a", 8, 0.5), 3), Verdict::kNewSession);
}

TEST(TeleopRelay, NewSessionReplacesAndClosesTheOld) {
  TeleopRelay r;
  r.Offer(Cmd("a", 1, 0.5), 0);
  EXPECT_EQ(r.Offer(Cmd("b", 1, -0.5), 0.1), Verdict::kNewSession);
  EXPECT_EQ(r.session_id(), "b");
  EXPECT_EQ(r.Offer(Cmd("a", 2, 0.5), 0.2), Verdict::kClosedSession);
  EXPECT_DOUBLE_EQ(r.Tick(0.2).command.linear, -0.5);
}

TEST(TeleopRelay, EndSessionForShutdown) {
  TeleopRelay r;
  EXPECT_FALSE(r.EndSession());
  r.Offer(Cmd("a", 1, 0.5), 0);
  EXPECT_TRUE(r.EndSession());
  EXPECT_FALSE(r.active());
  EXPECT_EQ(r.Tick(0.1).kind, Kind::kNone);
}

}  // namespace
}  // namespace erz::edge
