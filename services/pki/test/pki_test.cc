// Tests for pki/pki.h: what InitCa, Issue and List write and refuse, read back with OpenSSL,
// and the certificates in use by the HTTPS server and client of common/http.h over 127.0.0.1:
// the right CA talks, another fleet's CA and plain HTTP fail with messages that say why.
#include "pki/pki.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <openssl/err.h>
#include <openssl/pem.h>
#include <openssl/pkcs7.h>
#include <openssl/x509.h>
#include <openssl/x509v3.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <ctime>
#include <filesystem>
#include <memory>
#include <random>
#include <string>

#include "common/files.h"
#include "common/http.h"
#include "common/metrics.h"
#include "pki/dds_security.h"

namespace erz::pki {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

class TempDir {
 public:
  TempDir()
      : path_(fs::temp_directory_path() / ("pki_test_" + std::to_string(::getpid()) + "_" +
                                           std::to_string(std::random_device{}()))) {
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  const fs::path& path() const { return path_; }

 private:
  fs::path path_;
};

mode_t ModeOf(const fs::path& p) {
  struct stat st {};
  EXPECT_EQ(::stat(p.c_str(), &st), 0) << p;
  return st.st_mode & 0777;
}

std::unique_ptr<X509, decltype(&X509_free)> Load(const fs::path& p) {
  const std::string pem = ReadFile(p);
  std::unique_ptr<BIO, decltype(&BIO_free)> in(BIO_new_mem_buf(pem.data(), int(pem.size())),
                                               &BIO_free);
  return {PEM_read_bio_X509(in.get(), nullptr, nullptr, nullptr), &X509_free};
}

template <typename E, typename F>
std::string MessageOf(F&& f) {
  try {
    f();
  } catch (const E& e) {
    return e.what();
  }
  ADD_FAILURE() << "no exception of the expected type";
  return "";
}

class PkiTest : public ::testing::Test {
 protected:
  TempDir dir_;
  const fs::path data_ = dir_.path() / "data";
};

TEST_F(PkiTest, InitMakesACaWhoseKeyOnlyItsOwnerReads) {
  const CertificateInfo ca = InitCa(data_, {.common_name = "test fleet CA", .days = 30});
  EXPECT_EQ(ca.cert_file, data_ / "pki" / "ca.pem");
  EXPECT_EQ(ca.key_file, data_ / "pki" / "ca.key");
  EXPECT_EQ(ModeOf(data_ / "pki"), 0700u);
  EXPECT_EQ(ModeOf(ca.key_file), 0600u);
  EXPECT_EQ(ModeOf(ca.cert_file), 0644u);

  const CertificateInfo read = ReadCertificate(ca.cert_file);
  EXPECT_TRUE(read.is_ca);
  EXPECT_EQ(read.common_name, "test fleet CA");
  EXPECT_FALSE(read.role.has_value());
  const std::int64_t now = std::time(nullptr);
  EXPECT_LE(read.not_before_unix_s, now);
  EXPECT_NEAR(double(read.not_after_unix_s), double(now + 30 * 86400), 120);
  // A P-256 key, and the CA's pathlen:0 (it signs leaves only).
  auto cert = Load(ca.cert_file);
  ASSERT_TRUE(cert);
  EXPECT_EQ(EVP_PKEY_get_bits(X509_get0_pubkey(cert.get())), 256);
  EXPECT_EQ(X509_get_pathlen(cert.get()), 0);

  // A second init keeps the first CA, byte for byte.
  const std::string before = ReadFile(ca.cert_file);
  EXPECT_THAT(MessageOf<AlreadyExistsError>([&] { InitCa(data_); }),
              HasSubstr("a CA exists already"));
  EXPECT_EQ(ReadFile(ca.cert_file), before);
}

TEST_F(PkiTest, IssuedCertificatesNameTheirRoleAndChainToTheCa) {
  InitCa(data_);
  const CertificateInfo robot = Issue(data_, {.name = "rover-3", .role = Role::kRobot, .days = 7});
  const CertificateInfo service = Issue(
      data_, {.name = "registry", .role = Role::kService, .names = {"127.0.0.1", "reg.fleet"}});
  EXPECT_EQ(robot.cert_file, data_ / "pki" / "rover-3.pem");
  EXPECT_EQ(ModeOf(data_ / "pki" / "rover-3.key"), 0600u);
  EXPECT_EQ(ModeOf(data_ / "pki" / "registry.key"), 0600u);
  EXPECT_EQ(robot.role, Role::kRobot);
  EXPECT_EQ(service.role, Role::kService);
  EXPECT_EQ(service.names, (std::vector<std::string>{"127.0.0.1", "reg.fleet"}));
  EXPECT_NEAR(double(robot.not_after_unix_s), double(std::time(nullptr) + 7 * 86400), 120);
  EXPECT_NE(robot.serial_hex, service.serial_hex);

  // Read back with OpenSSL: the OU is the role; only a certificate with names may serve.
  auto r = Load(robot.cert_file);
  auto s = Load(service.cert_file);
  ASSERT_TRUE(r && s);
  EXPECT_EQ(RoleOf(r.get()), Role::kRobot);
  EXPECT_EQ(RoleOf(s.get()), Role::kService);
  EXPECT_FALSE(X509_get_extended_key_usage(r.get()) & XKU_SSL_SERVER);
  EXPECT_TRUE(X509_get_extended_key_usage(r.get()) & XKU_SSL_CLIENT);
  EXPECT_TRUE(X509_get_extended_key_usage(s.get()) & XKU_SSL_SERVER);
  EXPECT_EQ(X509_check_ca(r.get()), 0);
  EXPECT_EQ(X509_check_ip_asc(s.get(), "127.0.0.1", 0), 1);

  const std::vector<ListedCertificate> listed = List(data_);
  ASSERT_EQ(listed.size(), 3u);
  EXPECT_TRUE(listed[0].info.is_ca);
  EXPECT_EQ(listed[1].info.common_name, "registry");
  EXPECT_EQ(listed[2].info.common_name, "rover-3");
  for (const auto& l : listed) EXPECT_EQ(l.status, "ok") << l.info.common_name;
}

TEST_F(PkiTest, BadRequestsAreRefusedNamingTheProblem) {
  EXPECT_THAT(MessageOf<NoCaError>([&] { Issue(data_, {.name = "rover-1"}); }),
              HasSubstr("pki init"));
  EXPECT_THAT(MessageOf<NoCaError>([&] { List(data_); }), HasSubstr("ca.pem"));
  EXPECT_THAT(MessageOf<PkiError>([&] { InitCa(data_, {.days = 0}); }), HasSubstr("0 days"));
  InitCa(data_, {.days = 10});
  for (const std::string bad : {"Rover 3", "../x", "", "-x", "ca"}) {
    EXPECT_THAT(MessageOf<PkiError>([&] { Issue(data_, {.name = bad}); }),
                HasSubstr("certificate name"))
        << bad;
  }
  EXPECT_THAT(MessageOf<PkiError>([] { ParseRole("admin"); }), HasSubstr("unknown role 'admin'"));
  EXPECT_THAT(MessageOf<PkiError>([&] { Issue(data_, {.name = "s", .role = Role::kService}); }),
              HasSubstr("--dns"));
  EXPECT_THAT(MessageOf<PkiError>([&] {
                Issue(data_, {.name = "s", .role = Role::kService, .names = {"*.fleet"}});
              }),
              HasSubstr("'*.fleet' is neither"));
  // 9 days left, or 10 within the second of the CA's making.
  EXPECT_THAT(MessageOf<PkiError>([&] { Issue(data_, {.name = "r", .days = 11}); }),
              ::testing::ContainsRegex("beyond the CA's own \\(.*ca.pem has (9|10) days left: "
                                       "give --days (9|10) or fewer\\)"));
  EXPECT_THAT(MessageOf<PkiError>([&] {
                const std::int64_t far = static_cast<std::int64_t>(std::time(nullptr)) +
                                         std::int64_t{40000} * 86400;
                Issue(data_, {.name = "r", .not_before_unix_s = far});
              }),
              HasSubstr("more than 36500 days from now"));
  // Nothing of the refused requests is left behind, and an existing name is never replaced.
  EXPECT_EQ(List(data_).size(), 1u);
  Issue(data_, {.name = "rover-1", .days = 5});
  const std::string before = ReadFile(data_ / "pki" / "rover-1.pem");
  EXPECT_THAT(MessageOf<AlreadyExistsError>([&] { Issue(data_, {.name = "rover-1", .days = 5}); }),
              HasSubstr("rover-1"));
  EXPECT_EQ(ReadFile(data_ / "pki" / "rover-1.pem"), before);
}

TEST_F(PkiTest, ListReportsACertificateOfAnotherFleet) {
  const fs::path other = dir_.path() / "other";
  InitCa(data_);
  InitCa(other);
  Issue(other, {.name = "intruder"});
  fs::copy_file(other / "pki" / "intruder.pem", data_ / "pki" / "intruder.pem");
  const std::vector<ListedCertificate> listed = List(data_);
  ASSERT_EQ(listed.size(), 2u);
  EXPECT_EQ(listed[1].info.common_name, "intruder");
  EXPECT_EQ(listed[1].status, "unable to get local issuer certificate");
}

// The certificates in use: an HTTPS server with a service certificate, and clients that trust
// this fleet's CA, another fleet's, or speak plain HTTP.
TEST_F(PkiTest, HttpsWithTheFleetCaTalksAndEverythingElseFailsClearly) {
  const fs::path other = dir_.path() / "other";
  InitCa(data_);
  InitCa(other);
  const CertificateInfo cert =
      Issue(data_, {.name = "svc", .role = Role::kService, .names = {"127.0.0.1"}});
  http::EventLoop loop(1);
  http::ServerOptions options;
  options.tls = http::ServerOptions::Tls{cert.cert_file, cert.key_file};
  http::Server server(loop, options);
  server.Route("GET", "/hello", [](const http::Request&) {
    return http::Response::MakeJson({{"ok", true}});
  });
  server.Start();
  const std::string port = std::to_string(server.port());

  http::Client right("https://127.0.0.1:" + port, {.ca_file = CaCertFile(data_)});
  EXPECT_EQ(right.Get("/hello").status, 200);

  http::Client wrong("https://127.0.0.1:" + port, {.ca_file = CaCertFile(other)});
  EXPECT_THAT(MessageOf<http::TlsError>([&] { wrong.Get("/hello"); }),
              HasSubstr("certificate verify failed"));

  http::Client plain("http://127.0.0.1:" + port);
  EXPECT_THAT(MessageOf<http::TransportError>([&] { plain.Get("/hello"); }),
              HasSubstr("use https://"));

  // A certificate for another address is refused by the host name check.
  http::Client by_name("https://localhost:" + port, {.ca_file = CaCertFile(data_)});
  EXPECT_THAT(MessageOf<http::TlsError>([&] { by_name.Get("/hello"); }),
              HasSubstr("certificate verify failed"));
  server.Stop();
}

// A robot's certificate without names cannot serve: clients refuse its purpose.
TEST_F(PkiTest, ARobotCertificateWithoutNamesCannotServe) {
  InitCa(data_);
  const CertificateInfo cert = Issue(data_, {.name = "rover-9", .role = Role::kRobot});
  http::EventLoop loop(1);
  http::ServerOptions options;
  options.tls = http::ServerOptions::Tls{cert.cert_file, cert.key_file};
  http::Server server(loop, options);
  server.Route("GET", "/hello", [](const http::Request&) { return http::Response::MakeJson({}); });
  server.Start();
  http::Client client("https://127.0.0.1:" + std::to_string(server.port()),
                      {.ca_file = CaCertFile(data_)});
  EXPECT_THAT(MessageOf<http::TlsError>([&] { client.Get("/hello"); }),
              HasSubstr("certificate verify failed"));
  server.Stop();
}

// The ops port (--metrics-port) of ingest, worker and edge-agent with --tls-cert / --tls-key as
// their mains declare them (metrics::AddOpsOptions): HTTPS with the fleet CA's certificate.
TEST_F(PkiTest, TheOpsPortServesHttpsWithTheTlsFlags) {
  InitCa(data_);
  const CertificateInfo cert =
      Issue(data_, {.name = "worker", .role = Role::kService, .names = {"127.0.0.1"}});
  const std::string cert_file = cert.cert_file.string(), key_file = cert.key_file.string();

  CLI::App half;
  metrics::OpsServerOptions unused;
  metrics::AddOpsOptions(half, unused);
  const char* half_argv[] = {"svc", "--metrics-port", "0", "--tls-cert", cert_file.c_str()};
  EXPECT_THROW(half.parse(5, half_argv), CLI::RequiresError);  // --tls-cert needs --tls-key

  CLI::App app;
  metrics::OpsServerOptions ops;
  metrics::AddOpsOptions(app, ops);
  const char* argv[] = {"svc",       "--metrics-port", "0", "--tls-cert", cert_file.c_str(),
                        "--tls-key", key_file.c_str()};
  app.parse(7, argv);
  metrics::Metrics m;
  metrics::OpsServer server(ops, m, nullptr);
  server.Start();
  const std::string port = std::to_string(server.port());
  http::Client client("https://127.0.0.1:" + port, {.ca_file = CaCertFile(data_)});
  EXPECT_EQ(client.Get("/healthz").status, 200);
  http::Client plain("http://127.0.0.1:" + port);
  EXPECT_THROW(plain.Get("/healthz"), http::TransportError);
  server.Stop();
}

// The DDS Security documents verify as S/MIME signed by this fleet's CA (as Cyclone checks
// them), not by another's; a robot's permissions name its subject and only its topics.
TEST_F(PkiTest, DdsDocumentsAreSignedByTheCaAndGrantARobotItsTopics) {
  InitCa(data_);
  InitCa(dir_.path() / "other");
  Issue(data_, {.name = "rover-1", .role = Role::kRobot});
  const fs::path governance = WriteDdsGovernance(data_);
  const fs::path permissions = WriteDdsPermissions(data_, "rover-1");
  EXPECT_EQ(permissions, data_ / "pki" / "dds" / "rover-1.permissions.p7s");

  const auto verify = [](const fs::path& p7s, const fs::path& ca_file) -> std::string {
    const std::string smime = ReadFile(p7s);
    std::unique_ptr<BIO, decltype(&BIO_free)> in(BIO_new_mem_buf(smime.data(), int(smime.size())),
                                                 &BIO_free);
    BIO* content = nullptr;
    std::unique_ptr<PKCS7, decltype(&PKCS7_free)> p7(SMIME_read_PKCS7(in.get(), &content),
                                                     &PKCS7_free);
    std::unique_ptr<BIO, decltype(&BIO_free)> content_owner(content, &BIO_free);
    if (!p7) return "unreadable";
    std::unique_ptr<X509_STORE, decltype(&X509_STORE_free)> store(X509_STORE_new(),
                                                                  &X509_STORE_free);
    auto ca = Load(ca_file);
    X509_STORE_add_cert(store.get(), ca.get());
    std::unique_ptr<BIO, decltype(&BIO_free)> out(BIO_new(BIO_s_mem()), &BIO_free);
    if (PKCS7_verify(p7.get(), nullptr, store.get(), content, out.get(), PKCS7_TEXT) != 1) {
      ERR_clear_error();
      return "refused";
    }
    char* data = nullptr;
    const long n = BIO_get_mem_data(out.get(), &data);
    return std::string(data, static_cast<std::size_t>(n));
  };
  std::string granted = verify(permissions, CaCertFile(data_));
  std::erase(granted, '\r');  // S/MIME's text form ends lines with CRLF
  EXPECT_EQ(granted, ReadFile(data_ / "pki" / "dds" / "rover-1.permissions.xml"));
  EXPECT_THAT(granted, HasSubstr("<subject_name>CN=rover-1,OU=robot,O=ERZ fleet</subject_name>"));
  const std::size_t from = granted.find("<publish>"), to = granted.find("</publish>");
  ASSERT_LT(from, to);
  const std::string publishes = granted.substr(from, to - from);
  EXPECT_THAT(publishes, HasSubstr("<topic>erz/fleet/robot_state</topic>"));
  EXPECT_THAT(publishes, HasSubstr("<topic>erz/fleet/episode_chunk</topic>"));
  for (const char* command : {"mission_command", "teleop_command", "*"}) {
    EXPECT_THAT(publishes, ::testing::Not(HasSubstr(std::string("/") + command + "<")));
    EXPECT_THAT(publishes, ::testing::Not(HasSubstr(std::string(">") + command + "<")));
  }
  // Only in its own partition: no other robot's, no pattern, not the default one.
  EXPECT_THAT(publishes, HasSubstr("<partitions><partition>robot/rover-1</partition></partitions>"));
  EXPECT_EQ(std::count(granted.begin(), granted.end(), '*'), 0) << granted;
  const std::size_t sub = granted.find("<subscribe>");
  ASSERT_NE(sub, std::string::npos);
  const std::string subscribes = granted.substr(sub, granted.find("</subscribe>", sub) - sub);
  EXPECT_THAT(subscribes, HasSubstr("<topic>erz/fleet/teleop_command</topic>"));
  EXPECT_THAT(subscribes, HasSubstr("<partition>robot/rover-1</partition>"));
  EXPECT_THAT(subscribes, ::testing::Not(HasSubstr("model_release")));
  EXPECT_THAT(granted, HasSubstr("<subscribe><topics><topic>erz/fleet/model_release</topic>"
                                 "</topics></subscribe>"));
  EXPECT_THAT(verify(governance, CaCertFile(data_)),
              HasSubstr("<allow_unauthenticated_participants>false<"));
  EXPECT_EQ(verify(governance, CaCertFile(dir_.path() / "other")), "refused");
  EXPECT_THROW(WriteDdsPermissions(data_, "nobody"), PkiError);
}

}  // namespace
}  // namespace erz::pki
