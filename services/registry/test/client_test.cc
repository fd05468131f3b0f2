// RegistryClient::FetchVersion: verified downloads into a model store, resumed after an
// interruption, refused when the weights, the manifest or its signature do not check out; and
// the client's typed errors (a registry that says no vs one that is away).
#include "registry/client.h"

#include <gmock/gmock.h>

#include "pki/pki.h"
#include "registry/signing.h"
#include "test_registry.h"

namespace erz::registry::testing {
namespace {

using ::testing::HasSubstr;

class FetchTest : public RegistryTest {
 protected:
  void SetUp() override {
    RegistryTest::SetUp();
    StartRegistry();
    model_ = MakeModel(300 << 10, 11);
    Client().Upload(model_.dir);
    robot_ = dir_ / "robot";
  }

  fs::path part() const {
    return robot_ / "models" / ".partial" / (model_.manifest.weights_sha256 + ".part");
  }

  LocalModel model_;
  fs::path robot_;  // the robot's data directory
};

TEST_F(FetchTest, PublishesAVerifiedCopy) {
  RegistryClient client = Client();
  std::vector<std::pair<std::uint64_t, std::uint64_t>> calls;
  const fs::path dir = client.FetchVersion(
      model_.id, robot_, registry_->public_key_pem(),
      [&](std::uint64_t done, std::uint64_t total) { calls.emplace_back(done, total); });
  EXPECT_EQ(dir, robot_ / "models" / model_.id);
  EXPECT_EQ(ReadAll(dir / "weights.pt"), model_.weights);
  const json info = client.Get("/v1/models/" + model_.id);
  EXPECT_EQ(ReadAll(dir / "manifest.json"), info["manifest_json"].get<std::string>());
  EXPECT_EQ(ReadAll(dir / "signature"), info["signature"].get<std::string>());
  ASSERT_FALSE(calls.empty());
  EXPECT_EQ(calls.back().first, model_.weights.size());
  EXPECT_EQ(calls.back().second, model_.weights.size());
  EXPECT_FALSE(fs::exists(part()));
  // The robot's model store reads it like any other model.
  const nav::ModelStore store(robot_);
  EXPECT_TRUE(store.Verify(store.Read(model_.id)));
  // There and verified already: no download.
  calls.clear();
  client.FetchVersion(model_.id, robot_, registry_->public_key_pem(),
                      [&](std::uint64_t d, std::uint64_t t) { calls.emplace_back(d, t); });
  EXPECT_TRUE(calls.empty());
}

TEST_F(FetchTest, ResumesAnInterruptedDownload) {
  const std::uint64_t chunk = 64 << 10;
  RegistryClient client = Client(kToken, chunk);
  int calls = 0;
  EXPECT_THROW(client.FetchVersion(model_.id, robot_, registry_->public_key_pem(),
                                   [&](std::uint64_t, std::uint64_t) {
                                     if (++calls == 2) throw std::runtime_error("link lost");
                                   }),
               std::runtime_error);
  ASSERT_TRUE(fs::exists(part()));
  EXPECT_EQ(fs::file_size(part()), 2 * chunk);
  EXPECT_FALSE(fs::exists(robot_ / "models" / model_.id));

  std::vector<std::uint64_t> done;
  client.FetchVersion(model_.id, robot_, registry_->public_key_pem(),
                      [&](std::uint64_t d, std::uint64_t) { done.push_back(d); });
  ASSERT_FALSE(done.empty());
  EXPECT_EQ(done.front(), 3 * chunk);  // went on from the third chunk
  EXPECT_EQ(done.back(), model_.weights.size());
  EXPECT_EQ(ReadAll(robot_ / "models" / model_.id / "weights.pt"), model_.weights);
}

TEST_F(FetchTest, ResumesFromAPartialFileAndRecoversFromACorruptOne) {
  const std::uint64_t chunk = 100 << 10;
  fs::create_directories(part().parent_path());
  WriteAll(part(), model_.weights.substr(0, 12345));
  RegistryClient client = Client(kToken, chunk);
  std::vector<std::uint64_t> done;
  const auto record = [&](std::uint64_t d, std::uint64_t) { done.push_back(d); };
  client.FetchVersion(model_.id, robot_, registry_->public_key_pem(), record);
  EXPECT_EQ(done.front(), 12345 + chunk);
  EXPECT_EQ(ReadAll(robot_ / "models" / model_.id / "weights.pt"), model_.weights);

  // A partial file with wrong bytes: the result does not verify, so it starts over once.
  fs::remove_all(robot_ / "models" / model_.id);
  WriteAll(part(), std::string(5000, 'z'));
  done.clear();
  client.FetchVersion(model_.id, robot_, registry_->public_key_pem(), record);
  EXPECT_EQ(ReadAll(robot_ / "models" / model_.id / "weights.pt"), model_.weights);
  EXPECT_EQ(done.back(), model_.weights.size());
}

TEST_F(FetchTest, RefusesTamperedWeightsAndPublishesNothing) {
  fs::path stored = registry_dir() / "models" / model_.id / "weights.pt";
  std::string bytes = ReadAll(stored);
  bytes[1000] ^= 0x01;
  WriteAll(stored, bytes);
  RegistryClient client = Client(kToken, 64 << 10);
  try {
    client.FetchVersion(model_.id, robot_, registry_->public_key_pem());
    ADD_FAILURE() << "tampered weights were accepted";
  } catch (const VerificationError& e) {
    EXPECT_THAT(e.what(), HasSubstr("sha256"));
  }
  EXPECT_FALSE(fs::exists(robot_ / "models" / model_.id));
  EXPECT_FALSE(fs::exists(part()));
}

TEST_F(FetchTest, RefusesABadSignature) {
  // The wrong key.
  RegistryClient client = Client();
  EXPECT_THROW(client.FetchVersion(model_.id, robot_, GenerateEd25519KeyPair().public_pem),
               VerificationError);
  // A manifest changed on the server after signing (seen after a restart: versions are cached).
  const fs::path manifest = registry_dir() / "models" / model_.id / "manifest.json";
  json j = json::parse(ReadAll(manifest));
  j["metrics"]["validation_loss"] = 0.001;
  WriteAll(manifest, j.dump());
  StartRegistry();
  RegistryClient again = Client();
  try {
    again.FetchVersion(model_.id, robot_, registry_->public_key_pem());
    ADD_FAILURE() << "a manifest with a bad signature was accepted";
  } catch (const VerificationError& e) {
    EXPECT_THAT(e.what(), HasSubstr("signature"));
  }
  EXPECT_FALSE(fs::exists(robot_ / "models" / model_.id));
}

// A server that answers the version without a signature.
TEST_F(FetchTest, RefusesAnUnsignedManifest) {
  const json info = Client().Get("/v1/models/" + model_.id);
  http::EventLoop loop(1);
  http::Server fake(loop, {});
  fake.Route("GET", "/v1/models/" + model_.id, [&](const http::Request&) {
    json unsigned_info = info;
    unsigned_info.erase("signature");
    return http::Response::MakeJson(unsigned_info);
  });
  fake.Start();
  ClientOptions o;
  o.base_url = "http://127.0.0.1:" + std::to_string(fake.port());
  RegistryClient client(o);
  try {
    client.FetchVersion(model_.id, robot_, registry_->public_key_pem());
    ADD_FAILURE() << "an unsigned manifest was accepted";
  } catch (const VerificationError& e) {
    EXPECT_THAT(e.what(), HasSubstr("not signed"));
  }
  EXPECT_FALSE(fs::exists(robot_ / "models" / model_.id));
}

TEST_F(FetchTest, RefusesAVersionLargerThanMaxDownloadBytes) {
  ClientOptions o;
  o.base_url = Url();
  o.max_download_bytes = model_.weights.size() - 1;
  RegistryClient client(o);
  int calls = 0;
  try {
    client.FetchVersion(model_.id, robot_, registry_->public_key_pem(),
                        [&](std::uint64_t, std::uint64_t) { ++calls; });
    ADD_FAILURE() << "a version over max_download_bytes was fetched";
  } catch (const std::runtime_error& e) {
    EXPECT_THAT(e.what(), HasSubstr("max_download_bytes"));
    EXPECT_THAT(e.what(), HasSubstr(std::to_string(model_.weights.size())));
  }
  EXPECT_EQ(calls, 0);
  EXPECT_FALSE(fs::exists(part()));
  o.max_download_bytes = model_.weights.size();  // exactly at the limit: fine
  RegistryClient fits(o);
  EXPECT_EQ(
      ReadAll(fits.FetchVersion(model_.id, robot_, registry_->public_key_pem()) / "weights.pt"),
      model_.weights);
  o.max_download_bytes = 0;
  EXPECT_THROW(RegistryClient{o}, std::invalid_argument);
}

// A fake registry: the real version info (signed manifest), with `size_bytes` as given, and the
// weights answered by `weights`.
class FakeWeightsTest : public FetchTest {
 protected:
  RegistryClient StartFake(std::uint64_t size_bytes, http::Handler weights,
                           std::uint64_t chunk = 64 << 10) {
    json info = Client().Get("/v1/models/" + model_.id);
    info["size_bytes"] = size_bytes;
    loop_ = std::make_unique<http::EventLoop>(1);
    fake_ = std::make_unique<http::Server>(*loop_, http::ServerOptions{});
    fake_->Route("GET", "/v1/models/" + model_.id,
                 [info](const http::Request&) { return http::Response::MakeJson(info); });
    fake_->Route("GET", "/v1/models/" + model_.id + "/weights", std::move(weights));
    fake_->Start();
    ClientOptions o;
    o.base_url = "http://127.0.0.1:" + std::to_string(fake_->port());
    o.download_chunk_bytes = chunk;
    o.timeout_s = 10;
    return RegistryClient(o);
  }
  void TearDown() override {
    if (fake_) fake_->Stop();
    fake_.reset();
    loop_.reset();
    FetchTest::TearDown();
  }
  std::unique_ptr<http::EventLoop> loop_;
  std::unique_ptr<http::Server> fake_;
};

TEST_F(FakeWeightsTest, AcceptsTheWholeFileFromAServerThatIgnoresRange) {
  RegistryClient client = StartFake(model_.weights.size(), [&](const http::Request&) {
    return http::Response::Bytes(model_.weights, "application/octet-stream");
  });
  const fs::path dir = client.FetchVersion(model_.id, robot_, registry_->public_key_pem());
  EXPECT_EQ(ReadAll(dir / "weights.pt"), model_.weights);
}

TEST_F(FakeWeightsTest, RefusesA206ThatGrowsPastTheListedSize) {
  // The listing says 1000 bytes; the server claims its file is 1000 bytes yet sends 2000.
  RegistryClient client = StartFake(1000, [&](const http::Request&) {
    http::Response r =
        http::Response::Bytes(std::string(2000, 'x'), "application/octet-stream", 206);
    r.headers["Content-Range"] = "bytes 0-1999/1000";
    return r;
  });
  try {
    client.FetchVersion(model_.id, robot_, registry_->public_key_pem());
    ADD_FAILURE() << "a range past the announced size was accepted";
  } catch (const VerificationError& e) {
    EXPECT_THAT(e.what(), HasSubstr("0-1999/1000"));
  }
  EXPECT_TRUE(!fs::exists(part()) || fs::file_size(part()) == 0);
  EXPECT_FALSE(fs::exists(robot_ / "models" / model_.id));
}

TEST_F(FakeWeightsTest, RefusesA200LargerThanTheListedSize) {
  RegistryClient client = StartFake(1000, [&](const http::Request&) {
    return http::Response::Bytes(std::string(5000, 'x'), "application/octet-stream");
  });
  EXPECT_THROW(client.FetchVersion(model_.id, robot_, registry_->public_key_pem()),
               VerificationError);
  EXPECT_TRUE(!fs::exists(part()) || fs::file_size(part()) == 0);
}

TEST_F(FakeWeightsTest, NamesTheCauseWhenALargeFileIsSentWithoutRange) {
  // Over the client's 32 MiB in-memory limit, as a server ignoring Range would send it.
  const std::uint64_t total = std::uint64_t{40} << 20;
  const std::string body((std::size_t{33} << 20), 'x');
  RegistryClient client = StartFake(total, [&](const http::Request&) {
    return http::Response::Bytes(body, "application/octet-stream");
  });
  try {
    client.FetchVersion(model_.id, robot_, registry_->public_key_pem());
    ADD_FAILURE() << "an oversized answer was accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_THAT(e.what(), HasSubstr("ignores Range"));
    EXPECT_THAT(e.what(), HasSubstr(std::to_string(total)));
  }
  EXPECT_FALSE(fs::exists(robot_ / "models" / model_.id));
}

TEST_F(FetchTest, ReplacesALocalCopyThatDoesNotVerify) {
  RegistryClient client = Client();
  const fs::path dir = client.FetchVersion(model_.id, robot_, registry_->public_key_pem());
  WriteAll(dir / "weights.pt", "broken");
  client.FetchVersion(model_.id, robot_, registry_->public_key_pem());
  EXPECT_EQ(ReadAll(dir / "weights.pt"), model_.weights);
}

TEST_F(FetchTest, BadArgumentsAndMissingVersions) {
  RegistryClient client = Client();
  EXPECT_THROW(client.FetchVersion("../etc", robot_, registry_->public_key_pem()),
               std::invalid_argument);
  try {
    client.FetchVersion("logonav-small-ffffffffffff", robot_, registry_->public_key_pem());
    ADD_FAILURE();
  } catch (const std::runtime_error& e) {
    EXPECT_THAT(e.what(), HasSubstr("404"));
  }
  ClientOptions o;
  o.base_url = Url();
  o.download_chunk_bytes = 0;
  EXPECT_THROW(RegistryClient{o}, std::invalid_argument);
}

TEST_F(FetchTest, ARegistryThatSaysNoThrowsStatusError) {
  RegistryClient client = Client();
  try {
    client.FetchVersion("logonav-small-ffffffffffff", robot_, registry_->public_key_pem());
    ADD_FAILURE() << "a missing version was fetched";
  } catch (const http::StatusError& e) {
    EXPECT_EQ(e.status(), 404);
    EXPECT_THAT(e.what(), HasSubstr("no version logonav-small-ffffffffffff"));
  }
  try {
    client.Get("/v1/aliases/nope");
    ADD_FAILURE() << "a missing alias was read";
  } catch (const http::StatusError& e) {
    EXPECT_EQ(e.status(), 404);
    EXPECT_THAT(e.what(), HasSubstr("no alias nope"));
    EXPECT_THAT(e.body(), HasSubstr("\"detail\""));
  }
  // A channel without a version is an answer, not an error.
  EXPECT_FALSE(client.GetAssignment("rover-1", "nope"));
  try {
    Client("wrong-token").SetAlias("stable", model_.id, 100);
    ADD_FAILURE() << "a wrong token was accepted";
  } catch (const http::StatusError& e) {
    EXPECT_EQ(e.status(), 401);
  }
}

TEST_F(RegistryTest, ARegistryThatIsAwayThrowsTransportError) {
  StartRegistry();
  const std::string url = Url();
  registry_.reset();  // nothing listens on its port any more
  ClientOptions o;
  o.base_url = url;
  o.timeout_s = 5;
  RegistryClient client(o);
  EXPECT_THROW(client.GetAssignment("rover-1", "stable"), http::TransportError);
  EXPECT_THROW(client.FetchVersion("logonav-small-ffffffffffff", dir_ / "robot", "unused"),
               http::TransportError);
  try {
    client.Get("/v1/aliases");
    ADD_FAILURE() << "a dead port answered";
  } catch (const http::StatusError&) {
    ADD_FAILURE() << "a dead port is not a status";
  } catch (const http::TimeoutError&) {
    ADD_FAILURE() << "a refused connection is not a timeout";
  } catch (const http::TransportError& e) {
    EXPECT_THAT(e.what(), HasSubstr(url.substr(std::string_view("http://").size())));
  }
}

// The registry over HTTPS with certificates of the fleet CA (pki/pki.h): a client with that CA
// uploads and fetches (the announced weights URL is https:// too); another fleet's CA, no CA
// and plain HTTP are refused with messages that say why.
class TlsRegistryTest : public RegistryTest {
 protected:
  void SetUp() override {
    RegistryTest::SetUp();
    pki::InitCa(dir_ / "fleet");
    const pki::CertificateInfo cert = pki::Issue(
        dir_ / "fleet", {.name = "registry", .role = pki::Role::kService, .names = {"127.0.0.1"}});
    tls_ = http::ServerOptions::Tls{cert.cert_file, cert.key_file};
    ca_file_ = pki::CaCertFile(dir_ / "fleet");
    StartRegistry();
  }
};

TEST_F(TlsRegistryTest, TheFleetCaTalksAndOthersAreRefused) {
  const LocalModel model = MakeModel(64 << 10, 21);
  RegistryClient client = Client();
  EXPECT_EQ(client.Upload(model.dir), model.id);
  EXPECT_THAT(client.Get("/v1/models/" + model.id)["url"].get<std::string>(),
              ::testing::StartsWith("https://127.0.0.1:"));
  const fs::path dir = client.FetchVersion(model.id, dir_ / "robot", registry_->public_key_pem());
  EXPECT_EQ(ReadAll(dir / "weights.pt"), model.weights);

  pki::InitCa(dir_ / "other");
  ca_file_ = pki::CaCertFile(dir_ / "other");
  try {
    Client().Get("/v1/models");
    ADD_FAILURE() << "a registry that another CA vouches for was trusted";
  } catch (const http::TlsError& e) {
    EXPECT_THAT(e.what(), HasSubstr("certificate verify failed"));
  }

  ca_file_.clear();
  try {
    Client();
    ADD_FAILURE() << "https:// without a CA was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("needs ca_file"));
  }

  ClientOptions plain;
  plain.base_url = "http://127.0.0.1:" + std::to_string(registry_->port());
  try {
    RegistryClient(plain).Get("/v1/models");
    ADD_FAILURE() << "plain HTTP to the HTTPS registry was answered";
  } catch (const http::TransportError& e) {
    EXPECT_THAT(e.what(), HasSubstr("use https://"));
  }
}

}  // namespace
}  // namespace erz::registry::testing
