// Who drives which rover: one driver per rover, a queue, fleetd's dead-man and the session
// limit, all on a clock the test moves.
#include "teleop_book.h"

#include <gtest/gtest.h>

namespace erz::fleetd::teleop_book_test {
namespace {

TEST(TeleopBookTest, OneDriverPerRoverAndAQueueThatKeepsItsOrder) {
  TeleopBook book;
  const auto gus = book.Open("rover-0", "gus", "t-1", 0);
  ASSERT_TRUE(gus.session);
  EXPECT_EQ(book.Open("rover-0", "gus", "t-x", 1).session->id, "t-1") << "the driver again";
  const auto ida = book.Open("rover-0", "ida", "t-2", 1);
  EXPECT_FALSE(ida.session);
  EXPECT_EQ(ida.busy_driver, "gus");
  EXPECT_EQ(ida.queue_position, 1);
  const auto joe = book.Open("rover-0", "joe", "t-3", 2);
  EXPECT_EQ(joe.queue_position, 2);
  EXPECT_TRUE(book.Open("rover-1", "joe", "t-4", 2).session) << "another rover is free";
  ASSERT_TRUE(book.Close("t-1"));
  // Free, but ida is first: joe may not overtake.
  const auto joe_again = book.Open("rover-0", "joe", "t-5", 3);
  EXPECT_FALSE(joe_again.session);
  EXPECT_EQ(joe_again.busy_driver, "");
  EXPECT_EQ(joe_again.queue_position, 2);
  EXPECT_TRUE(book.Open("rover-0", "ida", "t-6", 4).session);
  EXPECT_EQ(book.OnRobot("rover-0")->driver, "ida");
  EXPECT_FALSE(book.Close("t-1")) << "already closed";
}

TEST(TeleopBookTest, AQueuedCallerWhoStopsAskingLosesTheirPlace) {
  TeleopBook book(TeleopOptions{.queue_ttl_s = 10});
  ASSERT_TRUE(book.Open("r", "gus", "t-1", 0).session);
  EXPECT_EQ(book.Open("r", "ida", "t-2", 0).queue_position, 1);
  book.Close("t-1");
  // ida went away; after the TTL joe may drive.
  EXPECT_TRUE(book.Open("r", "joe", "t-3", 11).session);
}

TEST(TeleopBookTest, CommandsAreTheDriversOnlyAndInRange) {
  TeleopBook book;
  book.Open("r", "gus", "t-1", 0);
  const auto a = book.Command("t-1", "gus", 0.5, -0.2, 0.1);
  ASSERT_TRUE(std::holds_alternative<TeleopDrive>(a));
  EXPECT_EQ(std::get<TeleopDrive>(a).seq, 1u);
  EXPECT_EQ(std::get<TeleopDrive>(a).robot, "r");
  EXPECT_EQ(std::get<TeleopDrive>(book.Command("t-1", "gus", 0.5, 0, 0.2)).seq, 2u);
  EXPECT_TRUE(std::holds_alternative<std::string>(book.Command("t-1", "ida", 0.5, 0, 0.2)));
  EXPECT_TRUE(std::holds_alternative<std::string>(book.Command("t-1", "gus", 1.5, 0, 0.2)));
  EXPECT_TRUE(std::holds_alternative<std::string>(book.Command("t-1", "gus", NAN, 0, 0.2)));
  EXPECT_TRUE(std::holds_alternative<std::string>(book.Command("t-9", "gus", 0, 0, 0.2)));
  const auto stop = book.Close("t-1");
  ASSERT_TRUE(stop);
  EXPECT_EQ(stop->seq, 3u) << "the stop comes after every command";
  EXPECT_EQ(stop->linear, 0);
  EXPECT_EQ(stop->angular, 0);
}

TEST(TeleopBookTest, TheDeadManStopsASilentSessionOnceAndTheLimitEndsIt) {
  TeleopBook book(TeleopOptions{.deadman_s = 0.5, .max_session_s = 60});
  book.Open("r", "gus", "t-1", 0);
  EXPECT_TRUE(book.Step(0.4).stops.empty()) << "no command yet: nothing to stop";
  book.Command("t-1", "gus", 0.4, 0, 1.0);
  EXPECT_TRUE(book.Step(1.49).stops.empty());
  const auto tick = book.Step(1.5);
  ASSERT_EQ(tick.stops.size(), 1u);
  EXPECT_EQ(tick.stops[0].linear, 0);
  EXPECT_EQ(tick.stops[0].seq, 2u);
  EXPECT_TRUE(book.Step(2.5).stops.empty()) << "one stop per silence";
  EXPECT_TRUE(book.Get("t-1")) << "the session stays open";
  book.Command("t-1", "gus", 0, 0, 3.0);  // a stop sent by the driver needs no dead-man
  EXPECT_TRUE(book.Step(4.0).stops.empty());
  const auto end = book.Step(60);
  ASSERT_EQ(end.expired.size(), 1u);
  EXPECT_EQ(end.expired[0].driver, "gus");
  EXPECT_EQ(end.stops.size(), 1u);
  EXPECT_FALSE(book.Get("t-1"));
}

}  // namespace
}  // namespace erz::fleetd::teleop_book_test
