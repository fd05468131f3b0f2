// Unit tests of ModelSync against an in-process registry (services/registry, on 127.0.0.1:0, no
// DDS) with a fake policy loader: a "model" is a weights file whose first bytes say how its fake
// policy behaves ("good" or "nan"), so no libtorch is needed. Downloads, signature refusal,
// activation only through ApplyPending, smoke-test failure, bad versions never activated again,
// rollback after a failure in use, active.json restored after a restart, signed assignments (each
// attack refused, the accepted sequence persisted); the sync thread's
// poll interval on a ManualClock (no sleeps: waits are for conditions, with a deadline).
#include "edge/model_sync.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <mutex>
#include <random>
#include <sstream>
#include <string>

#include "common/clock.h"
#include "common/http.h"
#include "common/sha256.h"
#include "nav/model_store.h"
#include "registry/assignment.h"
#include "registry/client.h"
#include "registry/registry.h"
#include "registry/signing.h"
#include "wait_until.h"

namespace erz::edge::model_sync_test {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;
using test_support::WaitUntil;
using namespace std::chrono_literals;

const std::string kToken = "model-sync-test-token";

std::string ReadAll(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

void WriteAll(const fs::path& p, const std::string& bytes) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out << bytes;
}

// A policy whose output the model's weights choose: "good..." drives straight, "nan..." returns
// NaN waypoints (what a diverged network does).
class FakePolicy : public nav::WaypointPolicy {
 public:
  FakePolicy(std::string version, bool nan) : version_(std::move(version)), nan_(nan) {}
  std::string name() const override { return "logonav"; }
  std::string version() const override { return version_; }
  bool needs_frames() const override { return true; }
  std::vector<nav::Waypoint2> Predict(const nav::PolicyInput& input) override {
    for (const auto* f : input.frames) {
      if (f == nullptr) throw std::runtime_error("missing frame");
    }
    std::vector<nav::Waypoint2> out;
    for (int i = 1; i <= 8; ++i) {
      const double x = nan_ ? std::numeric_limits<double>::quiet_NaN() : 0.15 * i;
      out.push_back({x, 0.0, 0.0});
    }
    return out;
  }

 private:
  std::string version_;
  bool nan_;
};

class ModelSyncTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("model-sync-test-" + std::to_string(::getpid()) + "-" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
    registry::RegistryOptions o;
    o.data_dir = dir_ / "registry";
    o.token = kToken;
    o.announce = false;
    registry_ = std::make_unique<registry::Registry>(o);
    registry_->Start();
    loader_ = [this](const fs::path& models_dir, const std::string& version) {
      ++loads_;
      const std::string weights = ReadAll(models_dir / "models" / version / "weights.pt");
      if (weights.rfind("broken", 0) == 0) throw std::invalid_argument("weights do not load");
      return std::make_unique<FakePolicy>(version, weights.rfind("nan", 0) == 0);
    };
  }
  void TearDown() override {
    registry_.reset();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  std::string Url() const { return "http://127.0.0.1:" + std::to_string(registry_->port()); }
  registry::RegistryClient Client() {
    registry::ClientOptions o;
    o.base_url = Url();
    o.token = kToken;
    o.timeout_s = 10;
    return registry::RegistryClient(o);
  }

  // Uploads a model whose weights start with `behaviour` and returns its version.
  std::string Upload(const std::string& behaviour, unsigned seed) {
    std::string weights = behaviour + ":";
    std::mt19937 rng(seed);
    for (int i = 0; i < 4096; ++i) weights.push_back(static_cast<char>('a' + rng() % 26));
    nav::ModelManifest m;
    m.kind = "logonav";
    m.size = "small";
    m.architecture = {{"net", {{"size", "small"}}}};
    m.normalization = Json::object();
    m.training = {{"note", "fake weights for model sync tests"}};
    m.lineage = Json::object();
    m.metrics = Json::object();
    m.weights_sha256 = Sha256Hex(weights);
    m.id = "logonav-small-" + m.weights_sha256.substr(0, 12);
    m.created_unix_s = 1.7e9 + seed;
    const fs::path src = dir_ / "src" / "models" / m.id;
    fs::create_directories(src);
    WriteAll(src / "weights.pt", weights);
    WriteAll(src / "manifest.json", m.ToJson().dump());
    return Client().Upload(src);
  }
  void Assign(const std::string& version) { Client().SetAlias("stable", version, 100); }

  ModelSyncOptions Options(std::string key = "") {
    ModelSyncOptions o;
    o.robot_id = "rover-3";
    o.registry_url = Url();
    o.public_key_pem = key.empty() ? registry_->public_key_pem() : key;
    o.models_dir = dir_ / "robot";
    o.sync_interval_s = 60;
    o.registry_timeout_s = 10;
    return o;
  }
  Json ActiveJson() const { return Json::parse(ReadAll(dir_ / "robot" / "active.json")); }
  bool HasFiles(const std::string& v) const { return fs::exists(dir_ / "robot" / "models" / v); }

  fs::path dir_;
  std::unique_ptr<registry::Registry> registry_;
  std::atomic<int> loads_{0};
  PolicyLoader loader_;
};

TEST_F(ModelSyncTest, DownloadsAVerifiedVersionAndActivatesItOnlyWhenAsked) {
  const std::string a = Upload("good", 1);
  Assign(a);
  ModelSync sync(Options(), loader_);
  sync.Restore();
  EXPECT_EQ(sync.active_version(), "");
  EXPECT_EQ(sync.policy(), nullptr);

  sync.SyncOnce();
  ModelSyncStatus st = sync.status();
  EXPECT_EQ(st.polls, 1);
  EXPECT_EQ(st.downloads, 1);
  EXPECT_EQ(st.pending, a) << st.issue;
  EXPECT_EQ(st.active, "") << "downloaded and prepared, not active until ApplyPending";
  EXPECT_TRUE(sync.has_pending());
  EXPECT_TRUE(HasFiles(a));
  const nav::ModelStore store(dir_ / "robot");
  EXPECT_TRUE(store.Verify(store.Read(a)));

  ASSERT_TRUE(sync.ApplyPending());
  EXPECT_FALSE(sync.ApplyPending()) << "nothing left to apply";
  EXPECT_EQ(sync.active_version(), a);
  ASSERT_NE(sync.policy(), nullptr);
  EXPECT_EQ(sync.policy()->version(), a);
  EXPECT_EQ(ActiveJson(), (Json{{"active", a}, {"previous", ""}, {"bad", Json::array()}}));

  // The same assignment again: nothing new to fetch.
  sync.SyncOnce();
  st = sync.status();
  EXPECT_EQ(st.polls, 2);
  EXPECT_EQ(st.downloads, 1);
  EXPECT_FALSE(sync.has_pending());

  // A new version takes over (when applied); the replaced one is kept as previous.
  const std::string b = Upload("good", 2);
  Assign(b);
  sync.SyncOnce();
  EXPECT_EQ(sync.status().pending, b);
  EXPECT_EQ(sync.active_version(), a);
  ASSERT_TRUE(sync.ApplyPending());
  EXPECT_EQ(ActiveJson(), (Json{{"active", b}, {"previous", a}, {"bad", Json::array()}}));
  EXPECT_TRUE(HasFiles(a));
  EXPECT_TRUE(HasFiles(b));

  // A third: the oldest is removed from disk, only active and previous stay.
  const std::string c = Upload("good", 3);
  Assign(c);
  sync.SyncOnce();
  ASSERT_TRUE(sync.ApplyPending());
  EXPECT_EQ(ActiveJson(), (Json{{"active", c}, {"previous", b}, {"bad", Json::array()}}));
  EXPECT_FALSE(HasFiles(a));
  EXPECT_TRUE(HasFiles(b));
}

TEST_F(ModelSyncTest, RefusesAVersionWhoseSignatureDoesNotVerify) {
  const std::string a = Upload("good", 1);
  Assign(a);
  // The registry's copy of the manifest signature is damaged (the assignment, signed afresh on
  // each request, still verifies): the download is refused.
  registry_.reset();
  const fs::path keys = dir_ / "registry" / "keys";
  WriteAll(dir_ / "registry" / "models" / a / "signature",
           registry::SignEd25519(registry::LoadOrCreateKeyPair(keys).private_pem, "other bytes"));
  registry::RegistryOptions ro;
  ro.data_dir = dir_ / "registry";
  ro.announce = false;
  registry_ = std::make_unique<registry::Registry>(ro);
  registry_->Start();
  ModelSync sync(Options(), loader_);
  sync.Restore();
  sync.SyncOnce();
  ModelSyncStatus st = sync.status();
  EXPECT_EQ(st.refused, 1);
  EXPECT_EQ(st.pending, "");
  EXPECT_EQ(st.active, "");
  EXPECT_NE(st.issue.find("refused model " + a), std::string::npos) << st.issue;
  EXPECT_FALSE(HasFiles(a)) << "nothing of a refused version is published";
  EXPECT_EQ(loads_, 0);
  EXPECT_FALSE(sync.ApplyPending());
  // Not retried in this run.
  sync.SyncOnce();
  EXPECT_EQ(sync.status().refused, 1);
}

TEST_F(ModelSyncTest, TrustingAnotherKeyRefusesTheAssignmentItself) {
  const std::string a = Upload("good", 1);
  Assign(a);
  ModelSync sync(Options(registry::GenerateEd25519KeyPair().public_pem), loader_);
  sync.Restore();
  sync.SyncOnce();
  const ModelSyncStatus st = sync.status();
  EXPECT_EQ(st.assignment_refusals.at("bad_signature"), 1);
  EXPECT_EQ(st.refused, 0) << "refused before any download";
  EXPECT_EQ(st.active, "");
  EXPECT_FALSE(HasFiles(a));
  EXPECT_FALSE(fs::exists(dir_ / "robot" / "assignment.json")) << "nothing accepted";
}

TEST_F(ModelSyncTest, SmokeFailureMarksTheVersionBadAndItIsNeverActivated) {
  const std::string a = Upload("good", 1);
  Assign(a);
  ModelSync sync(Options(), loader_);
  sync.Restore();
  sync.SyncOnce();
  ASSERT_TRUE(sync.ApplyPending());

  const std::string n = Upload("nan", 2);
  Assign(n);
  sync.SyncOnce();
  ModelSyncStatus st = sync.status();
  EXPECT_EQ(st.pending, "");
  EXPECT_EQ(st.active, a) << "the running model stays";
  EXPECT_EQ(st.bad, std::vector<std::string>{n});
  EXPECT_NE(st.issue.find("smoke test failed"), std::string::npos) << st.issue;
  EXPECT_FALSE(sync.ApplyPending());
  EXPECT_FALSE(HasFiles(n)) << "a bad version's files are removed";
  EXPECT_EQ(ActiveJson()["bad"], Json::array({n}));

  // Still assigned: never fetched or loaded again.
  const int loads = loads_;
  const int64_t downloads = sync.status().downloads;
  sync.SyncOnce();
  EXPECT_EQ(loads_, loads);
  EXPECT_EQ(sync.status().downloads, downloads);
  EXPECT_FALSE(sync.has_pending());

  // A version that fails to load is bad too.
  const std::string broken = Upload("broken", 3);
  Assign(broken);
  sync.SyncOnce();
  EXPECT_EQ(sync.status().bad, (std::vector<std::string>{n, broken}));
  EXPECT_EQ(sync.active_version(), a);
}

TEST_F(ModelSyncTest, FailureInUseRollsBackToThePreviousVersionOrToNone) {
  const std::string a = Upload("good", 1);
  const std::string b = Upload("good", 2);
  Assign(a);
  ModelSync sync(Options(), loader_);
  sync.Restore();
  sync.SyncOnce();
  ASSERT_TRUE(sync.ApplyPending());
  Assign(b);
  sync.SyncOnce();
  ASSERT_TRUE(sync.ApplyPending());
  ASSERT_EQ(sync.active_version(), b);

  sync.ReportFailure(b, "model failed: non-finite waypoint");
  EXPECT_EQ(sync.active_version(), "") << "the GPS fallback at once";
  EXPECT_EQ(sync.policy(), nullptr);
  EXPECT_EQ(ActiveJson(), (Json{{"active", ""}, {"previous", a}, {"bad", Json::array({b})}}));
  sync.SyncOnce();  // prepares the rollback; b is still assigned but bad
  EXPECT_EQ(sync.status().pending, a);
  ASSERT_TRUE(sync.ApplyPending());
  EXPECT_EQ(sync.active_version(), a);
  EXPECT_EQ(ActiveJson(), (Json{{"active", a}, {"previous", ""}, {"bad", Json::array({b})}}));
  EXPECT_EQ(sync.status().rollbacks, 1);
  sync.SyncOnce();
  EXPECT_FALSE(sync.has_pending()) << "the bad version is not taken again";

  // Without a previous version, a failure leaves no model.
  sync.ReportFailure(a, "model failed: again");
  sync.SyncOnce();
  EXPECT_FALSE(sync.ApplyPending());
  EXPECT_EQ(sync.active_version(), "");
  EXPECT_EQ(ActiveJson()["bad"], Json::array({b, a}));
}

TEST_F(ModelSyncTest, RestartRestoresActiveJsonAndFallsBackWhenItDoesNotVerify) {
  const std::string a = Upload("good", 1);
  const std::string b = Upload("good", 2);
  const std::string n = Upload("nan", 3);
  {
    ModelSync sync(Options(), loader_);
    sync.Restore();
    for (const std::string& v : {a, b, n}) {
      Assign(v);
      sync.SyncOnce();
      sync.ApplyPending();
    }
    ASSERT_EQ(ActiveJson(), (Json{{"active", b}, {"previous", a}, {"bad", Json::array({n})}}));
  }
  {
    // The next start (no registry reachable: only what is on disk) comes back with b.
    ModelSyncOptions o = Options();
    o.registry_url.clear();
    ModelSync sync(o, loader_);
    sync.Start();
    EXPECT_EQ(sync.active_version(), b);
    ASSERT_NE(sync.policy(), nullptr);
    EXPECT_EQ(sync.status().previous, a);
    EXPECT_EQ(sync.status().bad, std::vector<std::string>{n});
    sync.Stop();
  }
  // b's weights are damaged on disk: the restore falls back to a.
  WriteAll(dir_ / "robot" / "models" / b / "weights.pt", "good: but not the signed bytes");
  {
    ModelSync sync(Options(), loader_);
    sync.Restore();
    EXPECT_EQ(sync.active_version(), a);
    EXPECT_NE(sync.status().issue.find("does not verify"), std::string::npos)
        << sync.status().issue;
    EXPECT_EQ(ActiveJson()["active"], a);
  }
  // A forged manifest (signature no longer matches) is refused too.
  const fs::path manifest = dir_ / "robot" / "models" / a / "manifest.json";
  Json m = Json::parse(ReadAll(manifest));
  m["training"] = {{"note", "edited on the robot"}};
  WriteAll(manifest, m.dump());
  {
    ModelSync sync(Options(), loader_);
    sync.Restore();
    EXPECT_EQ(sync.active_version(), "");
    EXPECT_NE(sync.status().issue.find("signature"), std::string::npos) << sync.status().issue;
  }
}

// With a public key configured, a version without its signature file does not verify.
TEST_F(ModelSyncTest, AMissingSignatureFileFailsVerification) {
  const std::string a = Upload("good", 1);
  Assign(a);
  {
    ModelSync sync(Options(), loader_);
    sync.Restore();
    sync.SyncOnce();
    ASSERT_TRUE(sync.ApplyPending());
  }
  const fs::path signature = dir_ / "robot" / "models" / a / "signature";
  ASSERT_TRUE(fs::exists(signature));
  {
    ModelSync sync(Options(), loader_);
    sync.Restore();
    EXPECT_EQ(sync.active_version(), a) << "verifies with its signature";
  }
  fs::remove(signature);
  ModelSync sync(Options(), loader_);
  sync.Restore();
  EXPECT_EQ(sync.active_version(), "");
  EXPECT_NE(sync.status().issue.find("no signature"), std::string::npos) << sync.status().issue;
}

// A prepared version that never ran leaves no files behind when another replaces it or the
// assignment goes back to the active one.
TEST_F(ModelSyncTest, ASupersededPreparedVersionIsRemoved) {
  const std::string a = Upload("good", 1);
  const std::string b = Upload("good", 2);
  const std::string c = Upload("good", 3);
  ModelSync sync(Options(), loader_);
  sync.Restore();
  Assign(a);
  sync.SyncOnce();
  ASSERT_EQ(sync.status().pending, a);
  Assign(b);
  sync.SyncOnce();
  EXPECT_EQ(sync.status().pending, b);
  EXPECT_FALSE(HasFiles(a)) << "superseded before it ran";
  EXPECT_TRUE(HasFiles(b));
  ASSERT_TRUE(sync.ApplyPending());
  Assign(c);
  sync.SyncOnce();
  ASSERT_EQ(sync.status().pending, c);
  Assign(b);  // back to what runs
  sync.SyncOnce();
  EXPECT_FALSE(sync.has_pending());
  EXPECT_FALSE(HasFiles(c));
  EXPECT_TRUE(HasFiles(b)) << "the active version stays";
  EXPECT_EQ(sync.active_version(), b);
}

TEST_F(ModelSyncTest, WithoutAPolicyLoaderVersionsAreFetchedButNothingIsActivated) {
  const std::string a = Upload("good", 1);
  Assign(a);
  ModelSync sync(Options(), PolicyLoader{});
  sync.Restore();
  sync.SyncOnce();
  EXPECT_TRUE(HasFiles(a));
  EXPECT_FALSE(sync.ApplyPending());
  EXPECT_EQ(sync.active_version(), "");
  EXPECT_NE(sync.status().issue.find("no libtorch"), std::string::npos) << sync.status().issue;
  EXPECT_TRUE(sync.status().bad.empty()) << "not the model's fault";
}

TEST_F(ModelSyncTest, ThreadPollsAndWakesEarly) {
  const std::string a = Upload("good", 1);
  const auto clock = std::make_shared<ManualClock>();
  ModelSyncOptions o = Options();
  o.sync_interval_s = 60;  // on the manual clock: only Wake() or the test's clock polls again
  o.clock = clock;
  ModelSync sync(o, loader_);
  sync.Start();
  EXPECT_TRUE(WaitUntil([&] { return sync.status().polls >= 1; }, 2000ms));
  EXPECT_EQ(sync.status().polls, 1) << "the first poll happens at start";
  EXPECT_FALSE(sync.has_pending()) << "nothing assigned yet";
  Assign(a);
  sync.Wake();
  EXPECT_TRUE(WaitUntil([&] { return sync.has_pending(); }, 3000ms));
  EXPECT_EQ(sync.status().polls, 2);
  // The interval counts from the last poll, on the clock.
  clock->Advance(59.5);
  EXPECT_FALSE(WaitUntil([&] { return sync.status().polls > 2; }, 200ms))
      << "polled before the interval passed";
  clock->Advance(0.5);
  EXPECT_TRUE(WaitUntil([&] { return sync.status().polls == 3; }, 2000ms))
      << "no poll once the interval passed";
  sync.Stop();
}

// A man in the middle between the robot and the registry: it answers GET /v1/assignment with
// whatever body the test sets (recorded from the real registry, or altered), and passes every
// other GET (versions, weights with their Range headers) through to the registry at `upstream`.
class AssignmentMitm {
 public:
  explicit AssignmentMitm(std::string upstream)
      : upstream_(std::move(upstream)), loop_(1), server_(loop_, http::ServerOptions{}) {
    server_.Route("GET", "/v1/assignment", [this](const http::Request&) {
      std::lock_guard<std::mutex> lock(mu_);
      return http::Response::Bytes(body_, "application/json");
    });
    server_.RoutePrefix("GET", "/", [this](const http::Request& req) {
      std::map<std::string, std::string> headers;
      for (const char* h : {"range", "if-range", "if-none-match"}) {
        if (!req.Header(h).empty()) headers[h] = req.Header(h);
      }
      http::ClientResponse r = http::Client(upstream_).Get(req.target, headers);
      http::Response out =
          http::Response::Bytes(std::move(r.body), r.headers["content-type"], r.status);
      for (const char* h : {"etag", "content-range", "accept-ranges"}) {
        if (r.headers.count(h) != 0) out.headers[h] = r.headers[h];
      }
      return out;
    });
    server_.Start();
  }
  ~AssignmentMitm() {
    server_.Stop();
    loop_.Stop();
  }
  std::string url() const { return "http://127.0.0.1:" + std::to_string(server_.port()); }
  void Serve(std::string body) {
    std::lock_guard<std::mutex> lock(mu_);
    body_ = std::move(body);
  }

 private:
  std::string upstream_;
  http::EventLoop loop_;
  http::Server server_;
  std::mutex mu_;
  std::string body_;
};

// The normal path and each attack through ModelSync: a replayed older assignment (after a
// restart: the accepted sequence is persisted), a tampered one, another robot's, an expired one
// and one below the channel's minimum are refused, logged, counted by reason, and the robot
// keeps its model; a genuine one is accepted again afterwards.
TEST_F(ModelSyncTest, RefusesReplayedTamperedForeignExpiredAndBelowMinimumAssignments) {
  const std::string a = Upload("good", 1);
  const std::string b = Upload("good", 2);
  http::Client raw(Url());
  const std::string target = "/v1/assignment?robot=rover-3&channel=stable";
  Assign(a);
  const std::string old_a = raw.Get(target).Expect("assignment").body;  // genuine, still valid
  Assign(b);
  {
    ModelSync sync(Options(), loader_);
    sync.Restore();
    sync.SyncOnce();
    ASSERT_TRUE(sync.ApplyPending()) << sync.status().issue;
    ASSERT_EQ(sync.active_version(), b);
  }
  const Json persisted = Json::parse(ReadAll(dir_ / "robot" / "assignment.json"));
  const std::int64_t seq_b = persisted["channels"]["stable"]["sequence"].get<std::int64_t>();
  EXPECT_EQ(persisted["channels"]["stable"]["version"], b);

  // The robot restarts behind the man in the middle, on a clock the test moves.
  AssignmentMitm mitm(Url());
  const auto clock = std::make_shared<ManualClock>();
  ModelSyncOptions o = Options();
  o.registry_url = mitm.url();
  o.clock = clock;
  ModelSync sync(o, loader_);
  sync.Restore();
  ASSERT_EQ(sync.active_version(), b);
  EXPECT_EQ(sync.status().assignment_sequence, seq_b) << "read back from assignment.json";
  const auto refused = [&](const std::string& reason) {
    const ModelSyncStatus st = sync.status();
    EXPECT_EQ(st.active, b) << reason << ": the robot keeps its model";
    EXPECT_EQ(st.pending, "") << reason;
    EXPECT_NE(st.issue.find("assignment refused (" + reason + ")"), std::string::npos) << st.issue;
    return st.assignment_refusals.at(reason);
  };

  // Replay: a's genuine, unexpired assignment, older than what the robot accepted.
  mitm.Serve(old_a);
  sync.SyncOnce();
  EXPECT_EQ(refused("replay"), 1);
  EXPECT_FALSE(HasFiles(a)) << "nothing of the replayed version is fetched";

  // Tampered: the current statement rewritten to name a.
  Json fresh = Json::parse(raw.Get(target).Expect("assignment").body);
  Json tampered = fresh;
  std::string statement = tampered["statement"].get<std::string>();
  for (std::size_t at; (at = statement.find(b)) != std::string::npos;) {
    statement.replace(at, b.size(), a);
  }
  tampered["statement"] = statement;
  mitm.Serve(tampered.dump());
  sync.SyncOnce();
  EXPECT_EQ(refused("bad_signature"), 1);

  // Another robot's genuine assignment.
  mitm.Serve(raw.Get("/v1/assignment?robot=rover-9&channel=stable").Expect("assignment").body);
  sync.SyncOnce();
  EXPECT_EQ(refused("wrong_robot"), 1);

  // Expired: the genuine current assignment, kept past its TTL and the skew tolerance.
  mitm.Serve(fresh.dump());
  clock->SetUnixS(fresh["expires_at_unix_s"].get<double>() + o.max_clock_skew_s + 1);
  sync.SyncOnce();
  EXPECT_EQ(refused("expired"), 1);
  clock->SetUnixS(NowUnixS());

  // Below the minimum: a statement with the registry's own key (as a registry bug or a stolen
  // statement of a lowered minimum would carry it) naming a version older than the minimum.
  registry::Assignment low =
      registry::ParseAssignmentStatement(fresh["statement"].get<std::string>());
  low.version = a;
  low.sequence = seq_b + 10;
  low.version_seq = 1;
  low.min_version = b;
  low.min_version_seq = 2;
  const registry::SignedAssignment signed_low = registry::SignAssignment(
      registry::LoadOrCreateKeyPair(dir_ / "registry" / "keys").private_pem, low);
  mitm.Serve(Json{{"statement", signed_low.statement}, {"signature", signed_low.signature}}.dump());
  sync.SyncOnce();
  EXPECT_EQ(refused("below_minimum"), 1);
  EXPECT_EQ(sync.status().assignment_sequence, seq_b) << "refused ones are not recorded";
  EXPECT_FALSE(HasFiles(a));

  // The genuine current assignment passes again and clears the issue.
  mitm.Serve(raw.Get(target).Expect("assignment").body);
  sync.SyncOnce();
  const ModelSyncStatus st = sync.status();
  EXPECT_EQ(st.active, b);
  EXPECT_EQ(st.issue, "");
  EXPECT_EQ(st.assignment_sequence, seq_b);
  std::int64_t total = 0;
  for (const auto& [reason, n] : st.assignment_refusals) total += n;
  EXPECT_EQ(total, 5);
}

// A genuinely signed assignment binds the manifest: a version whose manifest is not the one it
// names is refused after the download and removed (the robot keeps its model).
TEST_F(ModelSyncTest, RefusesAVersionWhoseManifestIsNotTheAssignedOne) {
  const std::string a = Upload("good", 1);
  const std::string c = Upload("good", 3);
  Assign(a);
  AssignmentMitm mitm(Url());
  ModelSyncOptions o = Options();
  o.registry_url = mitm.url();
  ModelSync sync(o, loader_);
  sync.Restore();
  const std::string genuine =
      http::Client(Url()).Get("/v1/assignment?robot=rover-3&channel=stable").Expect("a").body;
  mitm.Serve(genuine);
  sync.SyncOnce();
  ASSERT_TRUE(sync.ApplyPending()) << sync.status().issue << " (through the proxy)";
  registry::Assignment other =
      registry::ParseAssignmentStatement(Json::parse(genuine)["statement"].get<std::string>());
  other.version = c;  // c's weights and size, but a's manifest hash
  const registry::SignedAssignment s = registry::SignAssignment(
      registry::LoadOrCreateKeyPair(dir_ / "registry" / "keys").private_pem, other);
  mitm.Serve(Json{{"statement", s.statement}, {"signature", s.signature}}.dump());
  sync.SyncOnce();
  const ModelSyncStatus st = sync.status();
  EXPECT_EQ(st.refused, 1);
  EXPECT_NE(st.issue.find("not the one the signed assignment names"), std::string::npos)
      << st.issue;
  EXPECT_EQ(st.active, a);
  EXPECT_EQ(st.pending, "");
  EXPECT_FALSE(HasFiles(c));
}

TEST(ModelSyncOptionsCheck, RejectsBadOptions) {
  ModelSyncOptions o;
  EXPECT_THROW(ModelSync(o, {}), std::invalid_argument);  // no robot id
  o.robot_id = "r";
  EXPECT_THROW(ModelSync(o, {}), std::invalid_argument);  // no models dir
  o.models_dir = fs::temp_directory_path() / "model-sync-options-check";
  o.registry_url = "http://127.0.0.1:1";
  EXPECT_THROW(ModelSync(o, {}), std::invalid_argument);  // registry without a key
  o.public_key_pem = "x";
  o.sync_interval_s = 0;
  EXPECT_THROW(ModelSync(o, {}), std::invalid_argument);
  std::error_code ec;
  fs::remove_all(o.models_dir, ec);
}

TEST(SmokeTest, ChecksCountFinitenessAndRange) {
  FakePolicy good("v", false), nan("v", true);
  EXPECT_EQ(SmokeTest(good), "");
  EXPECT_NE(SmokeTest(nan).find("not finite"), std::string::npos);
  class Far : public FakePolicy {
   public:
    Far() : FakePolicy("v", false) {}
    std::vector<nav::Waypoint2> Predict(const nav::PolicyInput&) override {
      return std::vector<nav::Waypoint2>(8, nav::Waypoint2{50, 0, 0});
    }
  } far;
  EXPECT_NE(SmokeTest(far).find("m away"), std::string::npos);
  class Short : public FakePolicy {
   public:
    Short() : FakePolicy("v", false) {}
    std::vector<nav::Waypoint2> Predict(const nav::PolicyInput&) override {
      return std::vector<nav::Waypoint2>(3);
    }
  } three;
  EXPECT_NE(SmokeTest(three).find("expected 8"), std::string::npos);
}

}  // namespace
}  // namespace erz::edge::model_sync_test
