// Tests for the TLS part of common/http.h: HTTPS and WSS between the real server and clients
// over 127.0.0.1, with self-signed certificates this file makes with OpenSSL.
#include <arpa/inet.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <openssl/evp.h>
#include <openssl/pem.h>
#include <openssl/x509.h>
#include <openssl/x509v3.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <fstream>
#include <memory>
#include <mutex>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "common/http.h"
#include "net_test_support.h"

namespace erz::http::tls_test {

namespace fs = std::filesystem;
using ::testing::HasSubstr;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

constexpr auto kWait = 10s;  // bound of every wait for something that must happen

using test_support::RawSocket;
using test_support::TempDir;

struct CertFiles {
  fs::path cert_file;
  fs::path key_file;
};

void Require(bool ok, const std::string& what) {
  if (!ok) throw std::runtime_error("making a test certificate: " + what + " failed");
}

// Writes a fresh P-256 key and a self-signed certificate valid for a day that names
// `subject_alt_name` (OpenSSL's syntax, e.g. "IP:127.0.0.1,DNS:localhost"), as the PEM files
// `name`.crt and `name`.key in `dir`.
CertFiles MakeSelfSigned(const fs::path& dir, const std::string& name,
                         const std::string& subject_alt_name) {
  std::unique_ptr<EVP_PKEY, decltype(&EVP_PKEY_free)> key(
      EVP_PKEY_Q_keygen(nullptr, nullptr, "EC", "P-256"), &EVP_PKEY_free);
  Require(key != nullptr, "EC key generation");
  std::unique_ptr<X509, decltype(&X509_free)> cert(X509_new(), &X509_free);
  Require(cert != nullptr, "X509_new");
  Require(X509_set_version(cert.get(), 2) == 1, "X509_set_version");
  Require(ASN1_INTEGER_set(X509_get_serialNumber(cert.get()),
                           static_cast<long>(std::random_device{}() & 0x7fffffff)) == 1,
          "serial number");
  Require(X509_gmtime_adj(X509_getm_notBefore(cert.get()), -60) != nullptr, "notBefore");
  Require(X509_gmtime_adj(X509_getm_notAfter(cert.get()), 24 * 3600) != nullptr, "notAfter");
  Require(X509_set_pubkey(cert.get(), key.get()) == 1, "X509_set_pubkey");
  X509_NAME* subject = X509_get_subject_name(cert.get());
  Require(X509_NAME_add_entry_by_txt(subject, "CN", MBSTRING_ASC,
                                     reinterpret_cast<const unsigned char*>(name.c_str()), -1, -1,
                                     0) == 1,
          "subject CN");
  Require(X509_set_issuer_name(cert.get(), subject) == 1, "issuer");
  X509V3_CTX ctx;
  X509V3_set_ctx_nodb(&ctx);
  X509V3_set_ctx(&ctx, cert.get(), cert.get(), nullptr, nullptr, 0);
  const std::pair<int, std::string> extensions[] = {
      {NID_subject_alt_name, subject_alt_name},
      {NID_basic_constraints, "critical,CA:TRUE"},
  };
  for (const auto& [nid, value] : extensions) {
    X509_EXTENSION* ext = X509V3_EXT_conf_nid(nullptr, &ctx, nid, value.c_str());
    Require(ext != nullptr, "extension " + value);
    const int added = X509_add_ext(cert.get(), ext, -1);
    X509_EXTENSION_free(ext);
    Require(added == 1, "X509_add_ext " + value);
  }
  Require(X509_sign(cert.get(), key.get(), EVP_sha256()) > 0, "X509_sign");

  CertFiles files{dir / (name + ".crt"), dir / (name + ".key")};
  std::unique_ptr<BIO, decltype(&BIO_free)> cert_out(BIO_new_file(files.cert_file.c_str(), "w"),
                                                     &BIO_free);
  Require(cert_out != nullptr && PEM_write_bio_X509(cert_out.get(), cert.get()) == 1,
          "writing " + files.cert_file.string());
  std::unique_ptr<BIO, decltype(&BIO_free)> key_out(BIO_new_file(files.key_file.c_str(), "w"),
                                                    &BIO_free);
  Require(key_out != nullptr && PEM_write_bio_PrivateKey(key_out.get(), key.get(), nullptr, nullptr,
                                                         0, nullptr, nullptr) == 1,
          "writing " + files.key_file.string());
  return files;
}

std::string Pattern(std::size_t n) { return test_support::Pattern(n, 11); }

void WriteFile(const fs::path& p, const std::string& data) {
  std::ofstream out(p, std::ios::binary);
  out << data;
}

std::string ReadAll(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// Polls `pred` until it holds; false when kWait passed first.
template <typename Pred>
bool WaitUntil(Pred&& pred) {
  const auto deadline = Clock::now() + kWait;
  while (!pred()) {
    if (Clock::now() >= deadline) return false;
    std::this_thread::sleep_for(5ms);
  }
  return true;
}

// Counts what handlers report, for the test thread to wait on.
class Counter {
 public:
  void Add() {
    std::lock_guard lock(mu_);
    ++n_;
    cv_.notify_all();
  }
  bool WaitFor(int n) {
    std::unique_lock lock(mu_);
    return cv_.wait_for(lock, kWait, [&] { return n_ >= n; });
  }
  int value() {
    std::lock_guard lock(mu_);
    return n_;
  }

 private:
  std::mutex mu_;
  std::condition_variable cv_;
  int n_ = 0;
};

class TlsTest : public ::testing::Test {
 protected:
  TlsTest()
      : good_(MakeSelfSigned(dir_.path(), "good", "IP:127.0.0.1,DNS:localhost")),
        other_(MakeSelfSigned(dir_.path(), "other", "IP:127.0.0.1,DNS:localhost")) {}

  ServerOptions TlsOptions() const {
    ServerOptions o;
    o.tls = ServerOptions::Tls{good_.cert_file, good_.key_file};
    return o;
  }
  ClientOptions Trusting() const {
    ClientOptions o;
    o.ca_file = good_.cert_file;
    return o;
  }
  WebSocketClientOptions WssTrusting() const {
    WebSocketClientOptions o;
    o.tls = true;
    o.ca_file = good_.cert_file;
    return o;
  }
  static std::string Url(const Server& s, const std::string& host = "127.0.0.1") {
    return "https://" + host + ":" + std::to_string(s.port());
  }

  TempDir dir_{"erz_tls_"};
  CertFiles good_;   // the server's certificate, for 127.0.0.1 and localhost
  CertFiles other_;  // for the same names, but not the one the server has
  EventLoop loop_{2};
};

TEST_F(TlsTest, HttpsRoundTripsOnOneKeptConnection) {
  ServerOptions options = TlsOptions();
  options.before = [](const Request& r) -> std::optional<Response> {
    if (r.path == "/secret" && r.Header("authorization") != "Bearer ok") {
      return Response::Error(401, "no");
    }
    return std::nullopt;
  };
  Server server(loop_, options);
  server.Route("GET", "/hello", [](const Request& r) {
    return Response::MakeJson({{"x", r.query.count("x") != 0 ? r.query.at("x") : ""}});
  });
  server.Route("GET", "/secret", [](const Request&) { return Response::MakeJson({{"ok", 1}}); });
  server.Route("POST", "/echo", [](const Request& r) { return Response::MakeJson(r.JsonBody()); });
  server.Start();

  Client client(Url(server), Trusting());
  EXPECT_EQ(client.Get("/hello?x=1").Expect("GET /hello").JsonBody()["x"], "1");
  const Json body = {{"a", 1}, {"long", std::string(100'000, 'y')}};  // several TLS records
  EXPECT_EQ(client.Post("/echo", body).Expect("POST /echo").JsonBody(), body);
  EXPECT_EQ(client.Get("/secret").status, 401);
  EXPECT_EQ(client.Get("/secret", {{"Authorization", "Bearer ok"}}).status, 200);
  EXPECT_EQ(client.Get("/nowhere").status, 404);
  EXPECT_EQ(server.connections_accepted(), 1u);

  // By DNS name: the certificate's DNS:localhost (and SNI) instead of its IP address.
  Client by_name(Url(server, "localhost"), Trusting());
  EXPECT_EQ(by_name.Get("/hello").status, 200);
}

TEST_F(TlsTest, FileResponsesOverTlsEqualTheFile) {
  const std::string data = Pattern((1 << 20) + 12'345);  // many 64 KiB pieces and a short one
  const fs::path file = dir_.path() / "blob.bin";
  WriteFile(file, data);
  Server server(loop_, TlsOptions());
  const Handler serve = [&](const Request& r) { return ServeFile(r, file, "\"v1\""); };
  server.Route("GET", "/file", serve);
  server.Route("HEAD", "/file", serve);
  server.Route("GET", "/part", [&](const Request&) {
    return Response::File(file, 70'000, 200'000, "application/octet-stream");
  });
  server.Start();

  Client client(Url(server), Trusting());
  const ClientResponse full = client.Get("/file");
  EXPECT_EQ(full.status, 200);
  EXPECT_TRUE(full.body == data) << "got " << full.body.size() << " bytes";
  const ClientResponse range = client.Get("/file", {{"Range", "bytes=1000-300999"}});
  EXPECT_EQ(range.status, 206);
  EXPECT_EQ(range.headers.at("content-range"), "bytes 1000-300999/" + std::to_string(data.size()));
  EXPECT_TRUE(range.body == data.substr(1000, 300'000)) << "got " << range.body.size() << " bytes";
  const ClientResponse head = client.Send("HEAD", "/file", "", "");
  EXPECT_EQ(head.status, 200);
  EXPECT_EQ(head.headers.at("content-length"), std::to_string(data.size()));
  EXPECT_TRUE(head.body.empty());
  const ClientResponse part = client.Get("/part");
  EXPECT_EQ(part.status, 200);
  EXPECT_TRUE(part.body == data.substr(70'000, 200'000)) << "got " << part.body.size() << " bytes";
  EXPECT_EQ(server.connections_accepted(), 1u);  // every answer left the connection usable
}

TEST_F(TlsTest, LargeUploadStreamsToAFileAndOversizeIs413) {
  const std::string data = Pattern(8 << 20);
  const fs::path file = dir_.path() / "upload.bin";
  WriteFile(file, data);
  Server server(loop_, TlsOptions());  // 1 MiB default limit
  fs::path kept;
  bool body_in_memory = true;
  server.Route(
      "PUT", "/up",
      [&](const Request& r) {
        body_in_memory = !r.body.empty();
        kept = dir_.path() / "kept.bin";
        fs::rename(r.body_file, kept);
        return Response::MakeJson({{"ok", true}});
      },
      RouteOptions{.max_body_bytes = 16 << 20, .body_dir = dir_.path() / "bodies"});
  server.Route("PUT", "/small", [](const Request&) { return Response::MakeJson({}); });
  server.Route("GET", "/ping", [](const Request&) { return Response::MakeJson({}); });
  server.Start();

  Client client(Url(server), Trusting());
  EXPECT_EQ(client.SendFile("PUT", "/up", file, "application/octet-stream").status, 200);
  EXPECT_FALSE(body_in_memory);
  EXPECT_TRUE(ReadAll(kept) == data);
  // Over the route's limit: 413 from the Content-Length, the connection closed with
  // close_notify and drained, and the client goes on on a fresh connection.
  EXPECT_EQ(client.Send("PUT", "/small", std::string(2 << 20, 'x'), "t").status, 413);
  EXPECT_EQ(client.Get("/ping").status, 200);
  EXPECT_EQ(server.connections_accepted(), 2u);
}

TEST_F(TlsTest, OnHeaderRefusesBeforeTheBodyOverTls) {
  const fs::path file = dir_.path() / "upload.bin";
  WriteFile(file, Pattern(8 << 20));
  Server server(loop_, TlsOptions());
  std::atomic<bool> handler_ran{false};
  server.Route(
      "PUT", "/up",
      [&](const Request&) {
        handler_ran = true;
        return Response::MakeJson({});
      },
      RouteOptions{.max_body_bytes = 16 << 20,
                   .body_dir = dir_.path() / "bodies",
                   .on_header = [](const Request&) -> std::optional<Response> {
                     return Response::Error(401, "no");
                   }});
  server.Start();
  Client client(Url(server), Trusting());
  // The server answers after the header and closes while the client still sends 8 MiB: the
  // answer must survive that.
  EXPECT_EQ(client.SendFile("PUT", "/up", file, "application/octet-stream").status, 401);
  EXPECT_FALSE(handler_ran);
}

TEST_F(TlsTest, PlainHttpToTheTlsPortIsNotServed) {
  Server server(loop_, TlsOptions());
  std::atomic<int> served{0};
  server.Route("GET", "/hello", [&](const Request&) {
    ++served;
    return Response::MakeJson({{"ok", 1}});
  });
  server.Start();

  Client plain("http://127.0.0.1:" + std::to_string(server.port()));
  try {
    const ClientResponse r = plain.Get("/hello");
    ADD_FAILURE() << "a plain request was answered " << r.status;
  } catch (const TransportError& e) {
    EXPECT_THAT(e.what(), HasSubstr("if it serves HTTPS only, use https://"));
  }
  // Below the client: nothing that comes back is an HTTP answer, and the server hangs up.
  RawSocket raw(server.port());
  ASSERT_TRUE(raw.connected());
  ASSERT_TRUE(raw.Send("GET /hello HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"));
  const std::string got = raw.ReadToEnd(kWait);
  EXPECT_FALSE(got.starts_with("HTTP/")) << got;
  EXPECT_EQ(served.load(), 0);
  // The TLS side still works.
  EXPECT_EQ(Client(Url(server), Trusting()).Get("/hello").status, 200);
  EXPECT_EQ(served.load(), 1);
}

TEST_F(TlsTest, ClientThatDoesNotTrustTheCertificateIsRefused) {
  Server server(loop_, TlsOptions());
  std::atomic<int> served{0};
  server.Route("GET", "/hello", [&](const Request&) {
    ++served;
    return Response::MakeJson({});
  });
  server.Start();

  Client untrusting(Url(server));  // the system's trust store, which has never seen good_
  try {
    untrusting.Get("/hello");
    ADD_FAILURE() << "an untrusted certificate was accepted";
  } catch (const TlsError& e) {
    EXPECT_THAT(e.what(), HasSubstr("TLS handshake failed"));
    EXPECT_THAT(e.what(), HasSubstr("certificate verify failed"));
    EXPECT_THAT(e.what(), HasSubstr("self-signed certificate"));
    EXPECT_THAT(e.what(), HasSubstr("127.0.0.1:" + std::to_string(server.port())));
  }
  ClientOptions trusts_another;
  trusts_another.ca_file = other_.cert_file;
  Client wrong_trust(Url(server), trusts_another);
  EXPECT_THROW(wrong_trust.Get("/hello"), TlsError);
  EXPECT_EQ(served.load(), 0);
}

TEST_F(TlsTest, CertificateForAnotherNameIsRefused) {
  const CertFiles elsewhere = MakeSelfSigned(dir_.path(), "elsewhere", "DNS:elsewhere.invalid");
  ServerOptions options;
  options.tls = ServerOptions::Tls{elsewhere.cert_file, elsewhere.key_file};
  Server server(loop_, options);
  server.Route("GET", "/hello", [](const Request&) { return Response::MakeJson({}); });
  server.Start();
  ClientOptions trusting;  // the certificate is trusted: only its names are wrong
  trusting.ca_file = elsewhere.cert_file;

  Client by_ip(Url(server), trusting);
  try {
    by_ip.Get("/hello");
    ADD_FAILURE() << "a certificate without IP:127.0.0.1 was accepted for it";
  } catch (const TlsError& e) {
    EXPECT_THAT(e.what(), HasSubstr("IP address mismatch"));
  }
  Client by_name(Url(server, "localhost"), trusting);
  try {
    by_name.Get("/hello");
    ADD_FAILURE() << "a certificate without DNS:localhost was accepted for it";
  } catch (const TlsError& e) {
    EXPECT_THAT(e.what(), HasSubstr("hostname mismatch"));
  }
}

TEST_F(TlsTest, TlsClientsToAPlainServerFailWithTlsErrors) {
  Server server(loop_, {});
  server.Route("GET", "/hello", [](const Request&) { return Response::MakeJson({}); });
  server.WebSocketRoute("/ws", [](const Request&) -> std::variant<Response, WebSocketHandlers> {
    return WebSocketHandlers{};
  });
  server.Start();
  Client client(Url(server), Trusting());
  EXPECT_THROW(client.Get("/hello"), TlsError);
  WebSocketClient ws(WssTrusting());
  EXPECT_THROW(ws.Connect("127.0.0.1", server.port(), "/ws"), TlsError);
}

TEST_F(TlsTest, WssEchoesAndClosesThroughAWebSocketRoute) {
  Server server(loop_, TlsOptions());
  Counter opened, closed;
  std::mutex mu;
  std::shared_ptr<WebSocketConnection> last;  // guarded by mu
  server.WebSocketRoute(
      "/ws",
      [&](const Request& r) -> std::variant<Response, WebSocketHandlers> {
        if (r.query.count("token") == 0 || r.query.at("token") != "t") {
          return Response::Error(401, "no token");
        }
        WebSocketHandlers h;
        h.on_open = [&](const std::shared_ptr<WebSocketConnection>& c) {
          {
            std::lock_guard lock(mu);
            last = c;
          }
          opened.Add();
        };
        h.on_message = [](const std::shared_ptr<WebSocketConnection>& c, std::string_view message,
                          bool binary) {
          binary ? c->SendBinary(std::string(message)) : c->SendText(std::string(message));
        };
        h.on_close = [&](const std::shared_ptr<WebSocketConnection>&) { closed.Add(); };
        return h;
      },
      WebSocketOptions{.max_message_bytes = 1 << 20});
  server.Start();

  WebSocketClient client(WssTrusting());
  client.Connect("127.0.0.1", server.port(), "/ws?token=t");
  client.SendText("hello");
  auto m = client.Read(kWait);
  ASSERT_TRUE(m.has_value());
  EXPECT_EQ(m->data, "hello");
  EXPECT_FALSE(m->binary);
  const std::string big = Pattern(200'000);  // several TLS records each way
  client.SendBinary(big);
  m = client.Read(kWait);
  ASSERT_TRUE(m.has_value());
  EXPECT_TRUE(m->binary);
  EXPECT_TRUE(m->data == big);
  client.Close();
  EXPECT_TRUE(closed.WaitFor(1));

  // The server closes: its code arrives through TLS.
  WebSocketClient second(WssTrusting());
  second.Connect("localhost", server.port(), "/ws?token=t");
  ASSERT_TRUE(opened.WaitFor(2));
  {
    std::lock_guard lock(mu);
    last->Close(4000, "bye");
  }
  try {
    while (second.Read(kWait)) {
    }
    ADD_FAILURE() << "no close within " << kWait.count() << " s";
  } catch (const WebSocketClosed& e) {
    EXPECT_EQ(e.code(), 4000);
    EXPECT_EQ(e.reason(), "bye");
  }
  EXPECT_TRUE(closed.WaitFor(2));

  // A refusal is still a plain HTTP answer, inside TLS.
  WebSocketClient refused(WssTrusting());
  try {
    refused.Connect("127.0.0.1", server.port(), "/ws");
    ADD_FAILURE() << "the upgrade without a token was accepted";
  } catch (const StatusError& e) {
    EXPECT_EQ(e.status(), 401);
  }
  WebSocketClientOptions untrusting_options;
  untrusting_options.tls = true;
  WebSocketClient untrusting(untrusting_options);
  EXPECT_THROW(untrusting.Connect("127.0.0.1", server.port(), "/ws?token=t"), TlsError);
  WebSocketClient plain;  // ws:// to the wss:// server
  try {
    plain.Connect("127.0.0.1", server.port(), "/ws?token=t");
    ADD_FAILURE() << "a plain WebSocket upgrade was accepted";
  } catch (const StatusError& e) {
    ADD_FAILURE() << "a plain WebSocket upgrade was answered " << e.status();
  } catch (const TransportError&) {
  }
  EXPECT_EQ(opened.value(), 2);
}

TEST_F(TlsTest, HandshakeIsBoundedByTheReadTimeout) {
  ServerOptions options = TlsOptions();
  options.read_timeout = 300ms;
  Server server(loop_, options);
  server.Start();
  RawSocket silent(server.port());  // connects and never sends a ClientHello
  ASSERT_TRUE(silent.connected());
  const auto start = Clock::now();
  EXPECT_EQ(silent.WaitForClose(kWait), 0);
  EXPECT_LT(Clock::now() - start, 5s);
}

TEST_F(TlsTest, StopWithOpenTlsConnectionsReturnsPromptly) {
  ServerOptions options = TlsOptions();
  options.read_timeout = 30s;
  Server server(loop_, options);
  Counter opened;
  server.Route("GET", "/hello", [](const Request&) { return Response::MakeJson({}); });
  server.WebSocketRoute("/ws", [&](const Request&) -> std::variant<Response, WebSocketHandlers> {
    WebSocketHandlers h;
    h.on_open = [&](const std::shared_ptr<WebSocketConnection>&) { opened.Add(); };
    return h;
  });
  server.Start();

  Client idle(Url(server), Trusting());  // a kept-alive connection, idle
  ASSERT_EQ(idle.Get("/hello").status, 200);
  RawSocket handshaking(server.port());  // stuck in the handshake
  ASSERT_TRUE(handshaking.connected());
  WebSocketClient ws(WssTrusting());
  ws.Connect("127.0.0.1", server.port(), "/ws");
  ASSERT_TRUE(opened.WaitFor(1));
  ASSERT_TRUE(WaitUntil([&] { return server.connections_accepted() == 3; }));

  const auto start = Clock::now();
  server.Stop();
  EXPECT_LT(Clock::now() - start, 2s);
  EXPECT_EQ(handshaking.WaitForClose(kWait), 0);  // closed by Stop, not by the read timeout
  try {
    while (ws.Read(kWait)) {
    }
    ADD_FAILURE() << "the WebSocket connection outlived Stop()";
  } catch (const WebSocketClosed& e) {
    EXPECT_EQ(e.code(), 1006);
  }
  EXPECT_THROW(idle.Get("/hello"), TransportError);
}

TEST_F(TlsTest, BadCertificateOrKeyFilesAreClearErrors) {
  const fs::path garbage = dir_.path() / "garbage.pem";
  WriteFile(garbage, "not PEM at all\n");
  const fs::path missing = dir_.path() / "missing.pem";
  auto expect_refused = [&](const fs::path& cert, const fs::path& key,
                            const std::vector<std::string>& parts) {
    ServerOptions options;
    options.tls = ServerOptions::Tls{cert, key};
    try {
      Server server(loop_, options);
      ADD_FAILURE() << "accepted cert " << cert << " key " << key;
    } catch (const std::invalid_argument& e) {
      for (const std::string& part : parts) EXPECT_THAT(e.what(), HasSubstr(part));
    }
  };
  expect_refused(missing, good_.key_file, {"cannot read certificate file", missing.string()});
  expect_refused(good_.cert_file, missing, {"cannot read private key file", missing.string()});
  expect_refused(garbage, good_.key_file, {"certificate file", garbage.string()});
  expect_refused(good_.cert_file, garbage, {"private key file", garbage.string()});
  expect_refused(good_.key_file, good_.cert_file, {"certificate file", good_.key_file.string()});
  expect_refused(good_.cert_file, other_.key_file,
                 {"does not match", other_.key_file.string(), good_.cert_file.string()});

  ClientOptions no_ca;
  no_ca.ca_file = missing;
  try {
    Client client("https://127.0.0.1:1", no_ca);
    ADD_FAILURE() << "a missing CA file was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr(missing.string()));
  }
  ClientOptions bad_ca;
  bad_ca.ca_file = garbage;
  EXPECT_THROW(Client("https://127.0.0.1:1", bad_ca), std::invalid_argument);
  WebSocketClientOptions ws_no_ca;
  ws_no_ca.tls = true;
  ws_no_ca.ca_file = missing;
  EXPECT_THROW(WebSocketClient{ws_no_ca}, std::invalid_argument);
  // The CA file is for https:// only.
  EXPECT_NO_THROW(Client("http://127.0.0.1:1", no_ca));
}

}  // namespace erz::http::tls_test
