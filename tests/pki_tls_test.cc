// The fleet's PKI end to end with the real programs: `fleetctl pki init | issue | list` make a
// CA and certificates, the registry serves HTTPS with its certificate (--tls-cert/--tls-key),
// and `fleetctl registry versions` talks to it with the fleet's CA (--tls-ca) while another
// fleet's CA and no CA fail with messages that say why. The refusals of `pki` and plain HTTP to
// a TLS port are pki_tests' and registry_tests' (each fleetctl run here costs a process start).
// Then DDS Security with the same CA (deploy/dds/secure.xml, dds-probe as robot, service and a
// stranger without a certificate).
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <ctime>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <string_view>

#include "child_process.h"
#include "it_env.h"

namespace erz::it::pki_tls_test {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;
using erz::testing::kBin;
using erz::testing::ReadFileText;
using erz::testing::RunShell;
using erz::testing::ShellQuote;
using erz::testing::ShellResult;

class PkiTlsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("pki_tls_it_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
    err_ = dir_ / "stderr.log";
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  // fleetctl with `args` (shell words, quoted by the caller); stderr goes to err_ (truncated).
  ShellResult Fleetctl(const std::string& args) {
    fs::remove(err_);
    return RunShell(ShellQuote(kBin + "/fleetctl") + " " + args, err_);
  }
  std::string Err() const { return ReadFileText(err_); }

  static unsigned ModeOf(const fs::path& p) {
    struct stat st {};
    return ::stat(p.c_str(), &st) == 0 ? (st.st_mode & 0777) : 0;
  }

  fs::path dir_;
  fs::path err_;
};

TEST_F(PkiTlsTest, FleetctlMakesTheCertificatesTheRegistryServesAndTheClientsCheck) {
  const fs::path fleet = dir_ / "fleet", other = dir_ / "other";
  const std::string data = "--data " + ShellQuote(fleet);

  ShellResult r = Fleetctl(data + " pki init --days 30");
  ASSERT_EQ(r.rc, 0) << Err();
  EXPECT_NE(r.out.find("ca.pem"), std::string::npos) << r.out;
  EXPECT_EQ(ModeOf(fleet / "pki" / "ca.key"), 0600u);

  r = Fleetctl(data + " pki issue registry --role service --dns 127.0.0.1 --days 7");
  ASSERT_EQ(r.rc, 0) << Err();
  ASSERT_EQ(Fleetctl(data + " pki issue rover-3 --role robot --days 7").rc, 0) << Err();
  EXPECT_EQ(ModeOf(fleet / "pki" / "registry.key"), 0600u);
  EXPECT_EQ(ModeOf(fleet / "pki" / "rover-3.key"), 0600u);

  r = Fleetctl(data + " pki list --json");
  ASSERT_EQ(r.rc, 0) << Err();
  const nlohmann::json listed = nlohmann::json::parse(r.out);
  ASSERT_EQ(listed.size(), 3u) << r.out;
  EXPECT_EQ(listed[0]["role"], "ca");
  EXPECT_EQ(listed[1]["name"], "registry");
  EXPECT_EQ(listed[1]["role"], "service");
  EXPECT_EQ(listed[1]["names"], nlohmann::json::array({"127.0.0.1"}));
  EXPECT_EQ(listed[2]["role"], "robot");
  for (const auto& c : listed) EXPECT_EQ(c["status"], "ok") << c.dump();
  ASSERT_EQ(Fleetctl("--data " + ShellQuote(other) + " pki init").rc, 0) << Err();

  ChildOptions options;
  options.capture_stdout = true;
  ChildProcess registry(
      {kBin + "/registry", "--data", (dir_ / "registry").string(), "--port", "0", "--no-announce",
       "--log-level", "warn", "--tls-cert", (fleet / "pki" / "registry.pem").string(), "--tls-key",
       (fleet / "pki" / "registry.key").string()},
      options);
  // "registry ready on port N (https)"
  std::string port, out;
  ASSERT_TRUE(registry.WaitForLine(
      [&](std::string_view line) {
        const std::string_view head = "registry ready on port ", tail = " (https)";
        if (!line.starts_with(head) || !line.ends_with(tail)) return false;
        port = line.substr(head.size(), line.size() - head.size() - tail.size());
        return true;
      },
      30s, &out))
      << out;
  const std::string https = " --registry https://127.0.0.1:" + port;

  r = Fleetctl("registry versions --json" + https + " --tls-ca " +
               ShellQuote(fleet / "pki" / "ca.pem"));
  EXPECT_EQ(r.rc, 0) << Err();
  EXPECT_EQ(r.out, "[]\n");

  EXPECT_EQ(
      Fleetctl("registry versions" + https + " --tls-ca " + ShellQuote(other / "pki" / "ca.pem"))
          .rc,
      1);
  EXPECT_NE(Err().find("certificate verify failed"), std::string::npos) << Err();

  EXPECT_EQ(Fleetctl("registry versions" + https).rc, 1);
  EXPECT_NE(Err().find("needs --tls-ca"), std::string::npos) << Err();
}

// DDS Security with deploy/dds/secure.xml and `fleetctl pki dds`: a robot and a service with the
// fleet's certificates exchange robot_state; a participant without a certificate, joining while
// the robot's last sample is still offered to late joiners, gets nothing; the robot may not
// write a topic its permissions leave out; and a robot whose certificate expired cannot join.
TEST_F(PkiTlsTest, DdsSecurityAdmitsOnlyTheFleetsCertificatesTheirTopicsAndOwnPartitions) {
  const fs::path fleet = dir_ / "fleet";
  const std::string data = "--data " + ShellQuote(fleet);
  ASSERT_EQ(Fleetctl(data + " pki init").rc, 0) << Err();
  ASSERT_EQ(Fleetctl(data + " pki issue rover-1 --role robot").rc, 0) << Err();
  ASSERT_EQ(Fleetctl(data + " pki issue fleetd --role service --dns 127.0.0.1").rc, 0) << Err();
  ASSERT_EQ(Fleetctl(data + " pki dds rover-1 fleetd").rc, 0) << Err();

  const std::string tag = "<CycloneDDS><Domain><Discovery><Tag>" + erz::testing::UniqueTag("pki") +
                          "</Tag></Discovery></Domain></CycloneDDS>";
  const std::string loopback = "file://" + erz::testing::kLoopback.string();
  const std::string secure =
      "file://" + (fs::path(ERZ_SOURCE_DIR) / "deploy" / "dds" / "secure.xml").string();
  const auto options = [&](const std::string& identity) {
    ChildOptions o;
    o.capture_stdout = true;
    o.capture_stderr = true;
    o.unset_env = {"ERZ_DDS_TAG"};
    if (identity.empty()) {
      o.env = {{"CYCLONEDDS_URI", loopback + "," + tag}};
    } else {
      o.env = {{"CYCLONEDDS_URI", loopback + "," + secure + "," + tag},
               {"ERZ_PKI_DIR", (fleet / "pki").string()},
               {"ERZ_DDS_IDENTITY", identity}};
    }
    return o;
  };
  const std::string probe = kBin + "/dds-probe";

  ChildProcess service({probe, "sub", "--topic", "robot_state", "--count", "1", "--robot-id",
                        "rover-1", "--timeout-s", "20"},
                       options("fleetd"));
  ChildProcess robot({probe, "pub", "--topic", "robot_state", "--count", "1", "--robot-id",
                      "rover-1", "--wait-readers", "1", "--linger-s", "10"},
                     options("rover-1"));
  EXPECT_EQ(service.WaitExit(30s), 0) << service.Output();
  EXPECT_NE(service.Output().find(R"("robot_id":"rover-1")"), std::string::npos)
      << service.Output();

  // robot_state is transient local: any participant that matched would get the sample at once.
  ChildProcess stranger({probe, "sub", "--topic", "robot_state", "--count", "1", "--robot-id",
                         "rover-1", "--timeout-s", "2"},
                        options(""));
  EXPECT_EQ(stranger.WaitExit(10s), 3) << stranger.Output();  // 3: nothing within the timeout
  EXPECT_EQ(stranger.Output().find("rover-1"), std::string::npos) << stranger.Output();
  EXPECT_TRUE(robot.running());
  robot.Terminate(5s);

  // Per robot: rover-1 may write only in its own partition and read only its own commands.
  // Run side by side: a command from the service that rover-1 reads, a state that rover-1 writes
  // about rover-2 in its own partition (DDS lets it; the service's fleet-wide reader drops it),
  // and the writers and readers DDS Security refuses to make at all.
  ChildProcess own_commands({probe, "sub", "--topic", "teleop_command", "--count", "1",
                             "--robot-id", "rover-1", "--partition-robot", "rover-1",
                             "--timeout-s", "20"},
                            options("rover-1"));
  ChildProcess commander({probe, "pub", "--topic", "teleop_command", "--count", "20", "--robot-id",
                          "rover-1", "--interval-ms", "200", "--wait-readers", "1"},
                         options("fleetd"));
  ChildProcess victim_listener({probe, "sub", "--topic", "robot_state", "--count", "1",
                                "--robot-id", "rover-2", "--timeout-s", "10"},
                               options("fleetd"));
  ChildProcess impostor({probe, "pub", "--topic", "robot_state", "--count", "1", "--robot-id",
                         "rover-2", "--partition-robot", "rover-1", "--wait-readers", "1",
                         "--linger-s", "10"},
                        options("rover-1"));
  const auto refused = [&](std::vector<std::string> args) {
    ChildProcess p(std::move(args), options("rover-1"));
    EXPECT_EQ(p.WaitExit(10s), 2) << p.Output();
    EXPECT_NE(p.Output().find("Not Allowed By Security"), std::string::npos) << p.Output();
  };
  refused({probe, "pub", "--topic", "mission_command", "--count", "1", "--robot-id", "rover-1",
           "--wait-readers", "0"});  // a command topic: robots do not write them
  refused({probe, "pub", "--topic", "robot_state", "--count", "1", "--robot-id", "rover-2",
           "--wait-readers", "0"});  // in rover-2's partition
  refused({probe, "sub", "--topic", "teleop_command", "--count", "1", "--robot-id", "rover-2",
           "--partition-robot", "rover-2", "--timeout-s", "1"});  // rover-2's commands
  refused({probe, "sub", "--topic", "teleop_command", "--count", "1", "--robot-id", "rover-2",
           "--timeout-s", "1"});  // every robot's commands
  EXPECT_EQ(own_commands.WaitExit(30s), 0) << own_commands.Output();
  EXPECT_NE(own_commands.Output().find(R"("robot_id":"rover-1")"), std::string::npos);
  EXPECT_EQ(victim_listener.WaitExit(30s), 3) << victim_listener.Output();
  EXPECT_EQ(victim_listener.Output().find(R"("robot_id":"rover-2")"), std::string::npos)
      << victim_listener.Output();
  EXPECT_NE(victim_listener.Output().find("(1 refused as not their writer's robot's)"),
            std::string::npos)
      << victim_listener.Output();
  EXPECT_EQ(impostor.WaitExit(30s), 0) << impostor.Output();  // DDS itself let it write
  commander.Terminate(5s);

  // A certificate (and its permissions) that expired yesterday: the participant is refused,
  // and the service hears nothing from it.
  const std::int64_t three_days_ago = static_cast<std::int64_t>(std::time(nullptr)) - 3 * 86400;
  ASSERT_EQ(Fleetctl(data + " pki issue rover-2 --role robot --days 2 --not-before " +
                     std::to_string(three_days_ago))
                .rc,
            0)
      << Err();
  ASSERT_EQ(Fleetctl(data + " pki dds rover-2").rc, 0) << Err();
  ChildProcess listener({probe, "sub", "--topic", "robot_state", "--count", "1", "--robot-id",
                         "rover-2", "--timeout-s", "4"},
                        options("fleetd"));
  ChildProcess expired({probe, "pub", "--topic", "robot_state", "--count", "1", "--robot-id",
                        "rover-2", "--wait-readers", "1", "--linger-s", "3"},
                       options("rover-2"));
  EXPECT_NE(expired.WaitExit(30s), 0) << expired.Output();
  EXPECT_NE(expired.Output().find("certificate has expired"), std::string::npos)
      << expired.Output();
  EXPECT_EQ(listener.WaitExit(30s), 3) << listener.Output();  // nothing within the timeout
  EXPECT_EQ(listener.Output().find(R"("robot_id":"rover-2")"), std::string::npos)
      << listener.Output();
}

}  // namespace
}  // namespace erz::it::pki_tls_test
