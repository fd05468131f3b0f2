// common/systemd_notify.h against a NOTIFY_SOCKET the test binds, as systemd does for a
// Type=notify unit (an AF_UNIX datagram socket), and without one.
#include "common/systemd_notify.h"

#include <gtest/gtest.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <optional>
#include <string>

namespace erz::systemd {
namespace {

// A bound datagram socket in a fresh temp dir, named by NOTIFY_SOCKET while it lives.
class NotifySocket {
 public:
  NotifySocket() {
    char dir_template[] = "/tmp/erz-notify-XXXXXX";
    const char* made = mkdtemp(dir_template);
    if (made == nullptr) throw std::runtime_error(std::string("mkdtemp: ") + strerror(errno));
    dir_ = made;
    path_ = dir_ / "notify";
    fd_ = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (fd_ < 0) throw std::runtime_error(std::string("socket: ") + strerror(errno));
    sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    std::strncpy(addr.sun_path, path_.c_str(), sizeof(addr.sun_path) - 1);
    if (bind(fd_, reinterpret_cast<const sockaddr*>(&addr), sizeof(addr)) != 0) {
      throw std::runtime_error(std::string("bind: ") + strerror(errno));
    }
    setenv("NOTIFY_SOCKET", path_.c_str(), 1);
  }
  ~NotifySocket() {
    unsetenv("NOTIFY_SOCKET");
    close(fd_);
    std::error_code ec;
    std::filesystem::remove_all(dir_, ec);
  }

  // The next datagram, or nullopt when none is waiting (sd_notify's send is synchronous: a
  // message it reported sent is already queued here).
  std::optional<std::string> Take() const {
    char buf[4096];
    const ssize_t n = recv(fd_, buf, sizeof(buf), MSG_DONTWAIT);
    if (n < 0) return std::nullopt;
    return std::string(buf, static_cast<std::size_t>(n));
  }

 private:
  std::filesystem::path dir_, path_;
  int fd_ = -1;
};

// WATCHDOG_USEC for this process while it lives.
class WatchdogEnv {
 public:
  explicit WatchdogEnv(const char* usec) {
    setenv("WATCHDOG_USEC", usec, 1);
    setenv("WATCHDOG_PID", std::to_string(getpid()).c_str(), 1);
  }
  ~WatchdogEnv() {
    unsetenv("WATCHDOG_USEC");
    unsetenv("WATCHDOG_PID");
  }
};

TEST(SystemdNotify, ReadyAndStoppingReachTheSocket) {
  const NotifySocket socket;
  EXPECT_TRUE(NotifyReady());
  EXPECT_EQ(socket.Take(), "READY=1");
  EXPECT_TRUE(NotifyReady("serving on port 8600"));
  EXPECT_EQ(socket.Take(), "READY=1\nSTATUS=serving on port 8600");
  EXPECT_TRUE(NotifyStopping());
  EXPECT_EQ(socket.Take(), "STOPPING=1");
  EXPECT_EQ(socket.Take(), std::nullopt);
}

TEST(SystemdNotify, WatchdogPingsAtMostEveryQuarterOfItsTimeout) {
  const NotifySocket socket;
  const WatchdogEnv env("60000000");  // 60 s: the second ping below is well within 15 s
  Watchdog watchdog;
  ASSERT_TRUE(watchdog.enabled());
  EXPECT_EQ(watchdog.timeout(), std::chrono::seconds(60));
  EXPECT_TRUE(watchdog.Ping());
  EXPECT_EQ(socket.Take(), "WATCHDOG=1");
  EXPECT_FALSE(watchdog.Ping());  // a fast loop's next pass sends nothing
  EXPECT_EQ(socket.Take(), std::nullopt);
}

TEST(SystemdNotify, WatchdogOfAnotherProcessIsOff) {
  const NotifySocket socket;
  const WatchdogEnv env("60000000");
  setenv("WATCHDOG_PID", "1", 1);  // systemd asked pid 1, not us (e.g. a forked child)
  Watchdog watchdog;
  EXPECT_FALSE(watchdog.enabled());
  EXPECT_FALSE(watchdog.Ping());
  EXPECT_EQ(socket.Take(), std::nullopt);
}

TEST(SystemdNotify, WithoutNotifySocketNothingIsSent) {
  std::optional<std::string> stray;
  {
    // The socket exists, but NOTIFY_SOCKET does not name it: nothing may arrive.
    const NotifySocket socket;
    unsetenv("NOTIFY_SOCKET");
    const WatchdogEnv env("60000000");
    Watchdog watchdog;
    EXPECT_FALSE(NotifyReady());
    EXPECT_FALSE(NotifyStopping());
    EXPECT_TRUE(watchdog.enabled());  // asked for pings, but there is nowhere to send them
    EXPECT_FALSE(watchdog.Ping());
    stray = socket.Take();
  }
  EXPECT_EQ(stray, std::nullopt);
}

TEST(SystemdNotify, WithoutWatchdogUsecTheWatchdogIsOff) {
  const NotifySocket socket;
  unsetenv("WATCHDOG_USEC");
  Watchdog watchdog;
  EXPECT_FALSE(watchdog.enabled());
  EXPECT_FALSE(watchdog.Ping());
  EXPECT_EQ(socket.Take(), std::nullopt);
}

}  // namespace
}  // namespace erz::systemd
