// Signed, expiring assignments (registry/assignment.h): VerifyAssignment against each attack
// (tampered statement or signature, another key, a manifest signature passed off as an
// assignment, another robot or channel, expired, issued in the future, an older sequence
// replayed, a version below the channel's minimum), and the registry's side: what
// GET /v1/assignment signs (sequence from the alias log, TTL, manifest sha256) and the channel
// minimum (PUT /v1/aliases/<alias>/min-version and the alias changes it refuses), on both alias
// databases (SQLite and PostgreSQL).
#include "registry/assignment.h"

#include <gmock/gmock.h>

#include "common/clock.h"
#include "common/sha256.h"
#include "pg_test_server.h"
#include "registry/signing.h"
#include "test_registry.h"

namespace erz::registry::testing {
namespace {

using storage::testing::Backend;
using ::testing::HasSubstr;

// A statement as the registry would sign it, valid from now for ten minutes.
Assignment SampleAssignment(double now_unix_s) {
  Assignment a;
  a.robot = "rover-3";
  a.channel = "stable";
  a.version = "logonav-small-0123456789ab";
  a.model_name = "logonav";
  a.sha256 = std::string(64, 'a');
  a.size_bytes = 4096;
  a.manifest_sha256 = std::string(64, 'b');
  a.rollout_percent = 100;
  a.bucket = 42.5;
  a.sequence = 7;
  a.version_seq = 5;
  a.min_version = "logonav-small-00000000000a";
  a.min_version_seq = 3;
  a.issued_at_unix_s = now_unix_s;
  a.expires_at_unix_s = now_unix_s + 600;
  return a;
}

class VerifyAssignmentTest : public ::testing::Test {
 protected:
  static constexpr double kNow = 1.8e9;

  AssignmentExpectation Expect() const {
    AssignmentExpectation e;
    e.public_key_pem = keys_.public_pem;
    e.robot_id = "rover-3";
    e.channel = "stable";
    e.now_unix_s = kNow;
    e.max_clock_skew_s = 60;
    e.min_sequence = 7;
    return e;
  }
  SignedAssignment Sign(const Assignment& a) const { return SignAssignment(keys_.private_pem, a); }

  // The reason VerifyAssignment refuses with, or "accepted".
  std::string Outcome(const SignedAssignment& s, const AssignmentExpectation& e) const {
    try {
      VerifyAssignment(s, e);
      return "accepted";
    } catch (const AssignmentRefusedError& err) {
      EXPECT_THAT(err.what(), HasSubstr(AssignmentRefusalName(err.reason())));
      return AssignmentRefusalName(err.reason());
    }
  }

  Ed25519KeyPair keys_ = GenerateEd25519KeyPair();
};

TEST_F(VerifyAssignmentTest, AcceptsAGenuineAssignmentAndReturnsItsFields) {
  const Assignment sent = SampleAssignment(kNow);
  const SignedAssignment s = Sign(sent);
  const Assignment got = VerifyAssignment(s, Expect());
  EXPECT_EQ(got.version, sent.version);
  EXPECT_EQ(got.manifest_sha256, sent.manifest_sha256);
  EXPECT_EQ(got.sequence, 7);
  EXPECT_EQ(got.min_version, sent.min_version);
  EXPECT_EQ(got.expires_at_unix_s, sent.expires_at_unix_s);
  EXPECT_EQ(got.statement, s.statement);
  EXPECT_EQ(got.signature, s.signature);
  // The statement is what AssignmentStatement writes, and parses back to the same fields.
  EXPECT_EQ(s.statement, AssignmentStatement(sent));
  EXPECT_EQ(AssignmentStatement(ParseAssignmentStatement(s.statement)), s.statement);
}

TEST_F(VerifyAssignmentTest, RefusesATamperedStatementOrSignatureAndOtherKeys) {
  const SignedAssignment good = Sign(SampleAssignment(kNow));
  SignedAssignment tampered = good;
  const std::size_t at = tampered.statement.find("0123456789ab");
  ASSERT_NE(at, std::string::npos);
  tampered.statement.replace(at, 12, "ba9876543210");  // another version, same signature
  EXPECT_EQ(Outcome(tampered, Expect()), "bad_signature");

  SignedAssignment bad_sig = good;
  bad_sig.signature[5] = bad_sig.signature[5] == 'A' ? 'B' : 'A';
  EXPECT_EQ(Outcome(bad_sig, Expect()), "bad_signature");
  EXPECT_EQ(Outcome({good.statement, "not base64!"}, Expect()), "bad_signature");

  // Signed by someone else's key.
  const SignedAssignment foreign =
      SignAssignment(GenerateEd25519KeyPair().private_pem, SampleAssignment(kNow));
  EXPECT_EQ(Outcome(foreign, Expect()), "bad_signature");

  // The registry's key over the bare bytes, as a manifest is signed: not an assignment
  // signature (the context prefix differs), so a manifest signature cannot stand in for one.
  const SignedAssignment as_manifest{good.statement,
                                     SignEd25519(keys_.private_pem, good.statement)};
  EXPECT_EQ(Outcome(as_manifest, Expect()), "bad_signature");
}

TEST_F(VerifyAssignmentTest, RefusesASignedStatementThatIsNotAnAssignment) {
  const std::string statement = R"({"robot":"rover-3","channel":"stable"})";
  const SignedAssignment s{
      statement,
      SignEd25519(keys_.private_pem, std::string(kAssignmentSigningContext) + statement)};
  EXPECT_EQ(Outcome(s, Expect()), "malformed");
}

TEST_F(VerifyAssignmentTest, RefusesAnotherRobotsOrChannelsAssignment) {
  Assignment a = SampleAssignment(kNow);
  a.robot = "rover-9";
  EXPECT_EQ(Outcome(Sign(a), Expect()), "wrong_robot");
  a = SampleAssignment(kNow);
  a.channel = "canary";
  EXPECT_EQ(Outcome(Sign(a), Expect()), "wrong_channel");
}

TEST_F(VerifyAssignmentTest, RefusesAnExpiredOrFutureAssignmentBeyondTheSkewTolerance) {
  const SignedAssignment s = Sign(SampleAssignment(kNow));  // valid [kNow, kNow + 600)
  AssignmentExpectation e = Expect();
  e.now_unix_s = kNow + 600 + 59;  // expired, but within the 60 s of tolerated skew
  EXPECT_EQ(Outcome(s, e), "accepted");
  e.now_unix_s = kNow + 600 + 60;
  EXPECT_EQ(Outcome(s, e), "expired");
  e.max_clock_skew_s = 0;
  e.now_unix_s = kNow + 600;
  EXPECT_EQ(Outcome(s, e), "expired");
  e = Expect();
  e.now_unix_s = kNow - 59;  // the robot's clock a little behind the registry's
  EXPECT_EQ(Outcome(s, e), "accepted");
  e.now_unix_s = kNow - 61;
  EXPECT_EQ(Outcome(s, e), "not_yet_valid");
}

TEST_F(VerifyAssignmentTest, RefusesAnOlderSequenceAndAcceptsTheSameOneAgain) {
  const SignedAssignment s = Sign(SampleAssignment(kNow));  // sequence 7
  AssignmentExpectation e = Expect();
  e.min_sequence = 7;
  EXPECT_EQ(Outcome(s, e), "accepted") << "the same decision fetched again";
  e.min_sequence = 8;
  EXPECT_EQ(Outcome(s, e), "replay");
}

TEST_F(VerifyAssignmentTest, RefusesAVersionBelowTheChannelsMinimum) {
  Assignment a = SampleAssignment(kNow);
  a.version_seq = 2;  // first on the channel before the minimum (seq 3)
  EXPECT_EQ(Outcome(Sign(a), Expect()), "below_minimum");
  a.version_seq = 3;  // the minimum itself
  EXPECT_EQ(Outcome(Sign(a), Expect()), "accepted");
}

TEST_F(VerifyAssignmentTest, RefusesAnUnusableExpectation) {
  const SignedAssignment s = Sign(SampleAssignment(kNow));
  AssignmentExpectation e = Expect();
  e.robot_id = "";
  EXPECT_THROW(VerifyAssignment(s, e), std::invalid_argument);
  e = Expect();
  e.public_key_pem = "not a key";
  EXPECT_THROW(VerifyAssignment(s, e), std::invalid_argument);
}

// ---- the registry's side ----

class RegistryAssignmentTest : public RegistryTest, public ::testing::WithParamInterface<Backend> {
 protected:
  void SetUp() override {
    RegistryTest::SetUp();
    if (GetParam() == Backend::kPostgres) {
      store_ = storage::testing::PgTestServer::Get().NewSchemaUri();
    }
    StartRegistry();
    RegistryClient c = Client();
    for (unsigned seed : {31u, 32u, 33u}) {
      const LocalModel m = MakeModel(8 << 10, seed);
      c.Upload(m.dir);
      versions_.push_back(m.id);
    }
  }

  Assignment Verified(const std::string& robot, const std::string& channel = "stable") {
    const std::optional<Assignment> a = Client().GetAssignment(robot, channel);
    if (!a) throw std::runtime_error("no assignment for " + robot);
    AssignmentExpectation e;
    e.public_key_pem = registry_->public_key_pem();
    e.robot_id = robot;
    e.channel = channel;
    e.now_unix_s = NowUnixS();
    return VerifyAssignment({a->statement, a->signature}, e);
  }

  std::int64_t LatestSeq(const std::string& alias) {
    return Client().Get("/v1/aliases/" + alias + "/log")["entries"].back()["seq"].get<int64_t>();
  }

  int PutMin(const std::string& alias, const std::string& version, std::string* detail = nullptr) {
    try {
      Client().SetMinVersion(alias, version, "test");
      return 200;
    } catch (const http::StatusError& e) {
      if (detail) *detail = e.what();
      return e.status();
    }
  }

  std::vector<std::string> versions_;
};

// The sequence and the minimum come from the alias database: both backends.
INSTANTIATE_TEST_SUITE_P(Backends, RegistryAssignmentTest,
                         ::testing::Values(Backend::kSqlite, Backend::kPostgres),
                         storage::testing::BackendName);

// The TTL does not depend on where the aliases are kept: one backend is enough.
class RegistryAssignmentTtlTest : public RegistryAssignmentTest {};
INSTANTIATE_TEST_SUITE_P(Sqlite, RegistryAssignmentTtlTest, ::testing::Values(Backend::kSqlite),
                         storage::testing::BackendName);

TEST_P(RegistryAssignmentTest, SignsTheAssignmentWithSequenceExpiryAndManifestHash) {
  RegistryClient c = Client();
  c.SetAlias("stable", versions_[0], 100);
  const double before = NowUnixS();
  const Assignment a = Verified("rover-3");
  EXPECT_EQ(a.robot, "rover-3");
  EXPECT_EQ(a.channel, "stable");
  EXPECT_EQ(a.version, versions_[0]);
  EXPECT_EQ(a.sequence, LatestSeq("stable"));
  EXPECT_EQ(a.version_seq, a.sequence);
  EXPECT_EQ(a.min_version, "");
  EXPECT_EQ(a.min_version_seq, 0);
  EXPECT_GE(a.issued_at_unix_s, before - 1);
  EXPECT_DOUBLE_EQ(a.expires_at_unix_s - a.issued_at_unix_s, 600);  // the default TTL
  const json info = c.Get("/v1/models/" + versions_[0]);
  EXPECT_EQ(a.manifest_sha256, Sha256Hex(info["manifest_json"].get<std::string>()));
  EXPECT_EQ(a.sha256, info["sha256"]);

  // Any alias change (another alias included: the log's seq is global) gives a larger sequence.
  c.SetAlias("canary", versions_[1], 100);
  c.SetAlias("stable", versions_[1], 100);
  const Assignment b = Verified("rover-3");
  EXPECT_EQ(b.version, versions_[1]);
  EXPECT_GT(b.sequence, a.sequence + 1);
  EXPECT_GT(b.version_seq, a.version_seq);
  // Back to the first version: a new decision (larger sequence), but the version keeps its
  // place in the channel's order.
  c.SetAlias("stable", versions_[0], 100);
  const Assignment back = Verified("rover-3");
  EXPECT_GT(back.sequence, b.sequence);
  EXPECT_EQ(back.version_seq, a.version_seq);
}

TEST_P(RegistryAssignmentTtlTest, TheTtlIsARegistryOption) {
  registry_.reset();
  RegistryOptions o;
  o.data_dir = registry_dir();
  o.token = kToken;
  o.announce = false;
  o.assignment_ttl_s = 90;
  registry_ = std::make_unique<Registry>(o);
  registry_->Start();
  Client().SetAlias("stable", versions_[0], 100);
  const Assignment a = Verified("rover-3");
  EXPECT_DOUBLE_EQ(a.expires_at_unix_s - a.issued_at_unix_s, 90);
  registry_.reset();
  o.assignment_ttl_s = 0;
  EXPECT_THROW(
      {
        Registry r(o);
        r.Start();
      },
      std::invalid_argument);
}

TEST_P(RegistryAssignmentTest, MinimumVersionRefusesOlderVersionsAndIsSigned) {
  RegistryClient c = Client();
  c.SetAlias("stable", versions_[0], 100);
  c.SetAlias("stable", versions_[1], 100);
  const std::int64_t seq_before = LatestSeq("stable");

  std::string detail;
  EXPECT_EQ(PutMin("stable", versions_[2], &detail), 400) << "never on the channel";
  EXPECT_THAT(detail, HasSubstr("never was on stable"));
  EXPECT_EQ(PutMin("nope", versions_[1]), 404);
  EXPECT_EQ(PutMin("stable", versions_[1]), 200);
  const json alias = c.Get("/v1/aliases/stable");
  EXPECT_EQ(alias["min_version"], versions_[1]);
  EXPECT_EQ(alias["version"], versions_[1]) << "the version is unchanged";
  const json log = c.Get("/v1/aliases/stable/log")["entries"];
  EXPECT_EQ(log.back()["min_version"], versions_[1]);
  EXPECT_GT(log.back()["seq"].get<std::int64_t>(), seq_before) << "logged, sequence raised";

  const Assignment a = Verified("rover-3");
  EXPECT_EQ(a.min_version, versions_[1]);
  EXPECT_EQ(a.min_version_seq, a.version_seq);
  EXPECT_GT(a.sequence, seq_before);

  // Moving the alias back below the minimum is refused, and changes nothing.
  try {
    c.SetAlias("stable", versions_[0], 100);
    ADD_FAILURE() << "an alias change below the minimum was accepted";
  } catch (const http::StatusError& e) {
    EXPECT_EQ(e.status(), 400);
    EXPECT_THAT(e.what(), HasSubstr("below the minimum version"));
  }
  EXPECT_EQ(c.Get("/v1/aliases/stable")["version"], versions_[1]);
  // The same minimum again changes nothing; a new version is above any minimum.
  EXPECT_FALSE(c.SetMinVersion("stable", versions_[1])["changed"].get<bool>());
  c.SetAlias("stable", versions_[2], 10);  // canary; the others keep versions_[1] (the base)
  EXPECT_EQ(c.Get("/v1/aliases/stable")["min_version"], versions_[1]) << "carried over";
  EXPECT_EQ(PutMin("stable", versions_[2], &detail), 400) << "above the base";
  EXPECT_THAT(detail, HasSubstr("outside its rollout"));
  c.SetAlias("stable", versions_[2], 100);
  EXPECT_EQ(PutMin("stable", versions_[2]), 200);
  // Cleared with "": the old version may come back.
  EXPECT_EQ(PutMin("stable", ""), 200);
  EXPECT_EQ(c.Get("/v1/aliases/stable")["min_version"], nullptr);
  c.SetAlias("stable", versions_[0], 100);
  EXPECT_EQ(Verified("rover-3").version, versions_[0]);
  // Without the token: 401.
  EXPECT_THROW(Client("wrong").SetMinVersion("stable", versions_[0]), http::StatusError);
}

}  // namespace
}  // namespace erz::registry::testing
