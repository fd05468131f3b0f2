// The fleet's PKI end to end with the real programs: `fleetctl pki init | issue | list` make a
// CA and certificates, the registry serves HTTPS with its certificate (--tls-cert/--tls-key),
// and `fleetctl registry versions` talks to it with the fleet's CA (--tls-ca) while another
// fleet's CA and no CA fail with messages that say why. The refusals of `pki` and plain HTTP to
// a TLS port are pki_tests' and registry_tests' (each fleetctl run here costs a process start).
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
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

}  // namespace
}  // namespace erz::it::pki_tls_test
