// Aliases: staged rollout (stable buckets, raising the percent only adds robots, the base
// version for the others), the append-only log, validation, persistence across a restart (on
// both alias databases: SQLite and PostgreSQL), and the DDS announcements.
#include <gmock/gmock.h>

#include <set>
#include <thread>

#include "common/dds.h"
#include "pg_test_server.h"
#include "test_registry.h"

namespace erz::registry::testing {
namespace {

using ::testing::HasSubstr;
using namespace std::chrono_literals;
using storage::testing::Backend;

std::vector<std::string> Robots(int n) {
  std::vector<std::string> ids;
  for (int i = 0; i < n; ++i) ids.push_back("rover-" + std::to_string(i));
  return ids;
}

class AliasTest : public RegistryTest, public ::testing::WithParamInterface<Backend> {
 protected:
  void SetUp() override {
    RegistryTest::SetUp();
    if (GetParam() == Backend::kPostgres) {
      store_ = storage::testing::PgTestServer::Get().NewSchemaUri();
    }
    StartRegistry();
    v1_ = MakeModel(20 << 10, 21);
    v2_ = MakeModel(20 << 10, 22);
    RegistryClient c = Client();
    c.Upload(v1_.dir);
    c.Upload(v2_.dir);
  }

  // The robots that get `version` from `alias`.
  std::set<std::string> On(RegistryClient& c, const std::string& alias,
                           const std::string& version) {
    std::set<std::string> out;
    for (const std::string& r : Robots(200)) {
      const std::optional<Assignment> a = c.GetAssignment(r, alias);
      if (a && a->version == version) out.insert(r);
    }
    return out;
  }

  LocalModel v1_, v2_;
};

INSTANTIATE_TEST_SUITE_P(Backends, AliasTest,
                         ::testing::Values(Backend::kSqlite, Backend::kPostgres),
                         storage::testing::BackendName);

// The announcements do not depend on where the aliases are kept: one backend is enough.
class AliasAnnounceTest : public AliasTest {};
INSTANTIATE_TEST_SUITE_P(Sqlite, AliasAnnounceTest, ::testing::Values(Backend::kSqlite),
                         storage::testing::BackendName);

TEST(RolloutBucketTest, IsStableAndSpread) {
  EXPECT_EQ(RolloutBucket("stable", "rover-1"), RolloutBucket("stable", "rover-1"));
  int below_half = 0;
  for (const std::string& r : Robots(200)) {
    const double b = RolloutBucket("stable", r);
    EXPECT_GE(b, 0);
    EXPECT_LT(b, 100);
    below_half += b < 50;
  }
  EXPECT_GT(below_half, 60);  // roughly half; a broken hash puts all on one side
  EXPECT_LT(below_half, 140);
  EXPECT_NE(RolloutBucket("stable", "rover-1"), RolloutBucket("canary", "rover-1"));
}

TEST_P(AliasTest, StagedRolloutOnlyAddsRobotsAndKeepsTheBaseForTheRest) {
  RegistryClient c = Client();
  c.SetAlias("stable", v1_.id, 100, "first");
  EXPECT_EQ(On(c, "stable", v1_.id).size(), 200u);

  const json set = c.SetAlias("stable", v2_.id, 10, "canary 10%");
  EXPECT_EQ(set["base_version"], v1_.id);
  const std::set<std::string> at10 = On(c, "stable", v2_.id);
  const std::set<std::string> base = On(c, "stable", v1_.id);
  EXPECT_EQ(at10.size() + base.size(), 200u);  // everybody has one of the two
  EXPECT_GT(at10.size(), 0u);
  EXPECT_LT(at10.size(), 60u);
  for (const std::string& r : at10) {
    const Assignment a = *c.GetAssignment(r, "stable");
    EXPECT_LT(a.bucket, 10);
    EXPECT_TRUE(a.canary);
    EXPECT_EQ(a.bucket, RolloutBucket("stable", r));
    EXPECT_EQ(a.sha256, v2_.manifest.weights_sha256);
    EXPECT_EQ(a.model_name, "logonav");
    EXPECT_EQ(a.size_bytes, v2_.weights.size());
  }
  for (const std::string& r : base) {
    const Assignment a = *c.GetAssignment(r, "stable");
    EXPECT_GE(a.bucket, 10);
    EXPECT_FALSE(a.canary);
  }

  c.SetAlias("stable", v2_.id, 50);
  const std::set<std::string> at50 = On(c, "stable", v2_.id);
  EXPECT_GT(at50.size(), at10.size());
  EXPECT_LT(at50.size(), 200u);
  for (const std::string& r : at10) EXPECT_TRUE(at50.count(r)) << r << " left the rollout";
  EXPECT_EQ(On(c, "stable", v2_.id), at50);  // stable between calls

  c.SetAlias("stable", v2_.id, 100);
  EXPECT_EQ(On(c, "stable", v2_.id).size(), 200u);
  EXPECT_FALSE(c.GetAssignment("rover-1", "stable")->canary);
}

TEST_P(AliasTest, ANewAliasInPartialRolloutHasNoBase) {
  RegistryClient c = Client();
  c.SetAlias("canary", v1_.id, 30);
  int with = 0, without = 0;
  for (const std::string& r : Robots(100)) {
    const std::optional<Assignment> a = c.GetAssignment(r, "canary");
    (a ? with : without)++;
    if (a) {
      EXPECT_EQ(a->version, v1_.id);
    }
  }
  EXPECT_GT(with, 0);
  EXPECT_GT(without, 0);
  EXPECT_FALSE(c.GetAssignment("rover-1", "no-such-alias"));
}

TEST_P(AliasTest, TheLogIsAppendOnlyAndOldestFirst) {
  RegistryClient c = Client();
  c.SetAlias("stable", v1_.id, 100, "one");
  c.SetAlias("stable", v2_.id, 25, "two");
  const json same = c.SetAlias("stable", v2_.id, 25, "two again");
  EXPECT_EQ(same["changed"], false);  // nothing new: not logged
  c.SetAlias("stable", v1_.id, 100, "rollback");
  const json log = c.Get("/v1/aliases/stable/log");
  ASSERT_EQ(log["entries"].size(), 3u);
  const json& e = log["entries"];
  EXPECT_EQ(e[0]["version"], v1_.id);
  EXPECT_TRUE(e[0]["previous_version"].is_null());
  EXPECT_EQ(e[1]["version"], v2_.id);
  EXPECT_EQ(e[1]["rollout_percent"], 25);
  EXPECT_EQ(e[1]["previous_version"], v1_.id);
  EXPECT_EQ(e[1]["note"], "two");
  EXPECT_EQ(e[2]["version"], v1_.id);
  EXPECT_EQ(e[2]["note"], "rollback");
  EXPECT_LT(e[0]["seq"].get<int>(), e[1]["seq"].get<int>());
  EXPECT_LE(e[0]["changed_unix_s"].get<double>(), e[2]["changed_unix_s"].get<double>());
  const json list = c.Get("/v1/aliases");
  ASSERT_EQ(list["aliases"].size(), 1u);
  EXPECT_EQ(list["aliases"][0]["version"], v1_.id);
  EXPECT_EQ(c.Get("/v1/aliases/stable")["rollout_percent"], 100);
}

TEST_P(AliasTest, ChangesAreValidated) {
  http::Client h(Url());
  const auto put = [&](const std::string& alias, const json& body,
                       const std::string& token = kToken) {
    return h.Send("PUT", "/v1/aliases/" + alias, body.dump(), "application/json",
                  {{"Authorization", "Bearer " + token}});
  };
  EXPECT_EQ(put("stable", {{"version", v1_.id}}).status, 200);  // percent defaults to 100
  EXPECT_EQ(put("stable", {{"version", v1_.id}}, "bad").status, 401);
  EXPECT_EQ(put("stable", {{"version", v1_.id}, {"rollout_percent", 101}}).status, 400);
  EXPECT_EQ(put("stable", {{"version", v1_.id}, {"rollout_percent", -0.5}}).status, 400);
  EXPECT_EQ(put("stable", {{"version", v1_.id}, {"rollout_percent", "50"}}).status, 400);
  EXPECT_EQ(put("Stable", {{"version", v1_.id}}).status, 400);
  EXPECT_EQ(put(std::string(65, 'a'), {{"version", v1_.id}}).status, 400);
  EXPECT_EQ(put(std::string(64, 'a'), {{"version", v1_.id}}).status, 200);
  const http::ClientResponse unknown = put("stable", {{"version", "logonav-small-aaaaaaaaaaaa"}});
  EXPECT_EQ(unknown.status, 400);
  EXPECT_THAT(unknown.body, HasSubstr("unknown version"));
  EXPECT_EQ(put("stable", {{"version", v1_.id}, {"extra", 1}}).status, 400);
  EXPECT_EQ(put("stable", json::array()).status, 400);
  EXPECT_EQ(h.Get("/v1/assignment?robot=r1").status, 400);
  EXPECT_EQ(h.Get("/v1/assignment?robot=&channel=stable").status, 400);
  EXPECT_EQ(h.Get("/v1/aliases/nope").status, 404);
  EXPECT_EQ(h.Get("/v1/aliases/nope/log").status, 404);
  // Only the two accepted changes of "stable" were logged.
  EXPECT_EQ(Client().Get("/v1/aliases/stable/log")["entries"].size(), 1u);
}

TEST_P(AliasTest, SurvivesARestart) {
  RegistryClient c = Client();
  c.SetAlias("stable", v1_.id, 100);
  c.SetAlias("stable", v2_.id, 40, "staged");
  c.SetAlias("canary", v2_.id, 100);
  const json aliases = c.Get("/v1/aliases");
  const json log = c.Get("/v1/aliases/stable/log");
  const json versions = c.Get("/v1/models");
  const std::string key = registry_->public_key_pem();
  const std::optional<Assignment> before = c.GetAssignment("rover-7", "stable");

  StartRegistry();  // a new Registry on the same directory
  RegistryClient again = Client();
  EXPECT_EQ(again.Get("/v1/aliases"), aliases);
  EXPECT_EQ(again.Get("/v1/aliases/stable/log"), log);
  EXPECT_EQ(again.Get("/v1/models"), versions);
  EXPECT_EQ(registry_->public_key_pem(), key);
  EXPECT_EQ(again.GetAssignment("rover-7", "stable")->version, before->version);
  again.SetAlias("stable", v2_.id, 100);
  EXPECT_EQ(again.Get("/v1/aliases/stable/log")["entries"].size(), 3u);
}

TEST_P(AliasAnnounceTest, AnnouncesReleasesOverDds) {
  registry_.reset();
  std::random_device rd;
  const std::string tag =
      "registry-unit-" + std::to_string(::getpid()) + "-" + std::to_string(rd() % 1000000);
  // The test's participant makes the domain (loopback, our tag); the registry joins it.
  dds::Participant participant(
      {.domain_id = 0,
       .config = dds::CycloneUri(fs::path(ERZ_SOURCE_DIR) / "deploy/dds/loopback.xml", tag)});
  StartRegistry(/*announce=*/true);
  dds::Reader<erz_fleet_ModelRelease> reader(participant);
  RegistryClient c = Client();
  c.SetAlias("stable", v1_.id, 100);
  c.SetAlias("stable", v2_.id, 20);

  std::vector<dds::Sample<erz_fleet_ModelRelease>> got;
  const auto until = std::chrono::steady_clock::now() + 5s;
  while (got.size() < 2 && std::chrono::steady_clock::now() < until) {
    if (!reader.WaitForData(100ms)) continue;
    for (auto& s : reader.Take()) got.push_back(std::move(s));
  }
  ASSERT_EQ(got.size(), 2u);
  const erz_fleet_ModelRelease& last = *got[1];
  EXPECT_EQ(dds::View(last.robot_id), "*");
  EXPECT_EQ(dds::View(last.model_name), "logonav");
  EXPECT_EQ(dds::View(last.channel), "stable");
  EXPECT_EQ(dds::View(last.version), v2_.id);
  EXPECT_EQ(dds::View(last.sha256), v2_.manifest.weights_sha256);
  EXPECT_EQ(last.size_bytes, v2_.weights.size());
  EXPECT_EQ(last.rollout_percent, 20);
  EXPECT_EQ(dds::View(last.url), Url() + "/v1/models/" + v2_.id + "/weights");
  const json info = c.Get("/v1/models/" + v2_.id);
  EXPECT_EQ(dds::View(last.signature), info["signature"].get<std::string>());

  // A late joiner gets the current release from the writer's history.
  dds::Reader<erz_fleet_ModelRelease> late(participant);
  ASSERT_TRUE(late.WaitForData(5s));
  const auto replay = late.Take();
  ASSERT_FALSE(replay.empty());
  EXPECT_EQ(dds::View(replay.back()->version), v2_.id);

  // A restarted registry announces every alias at start.
  registry_.reset();
  dds::Reader<erz_fleet_ModelRelease> fresh(participant);
  StartRegistry(/*announce=*/true);
  ASSERT_TRUE(fresh.WaitForData(5s));
  const auto again = fresh.Take();
  ASSERT_FALSE(again.empty());
  EXPECT_EQ(dds::View(again.back()->version), v2_.id);
  EXPECT_EQ(again.back()->rollout_percent, 20);
  registry_.reset();  // before the participant that holds the domain
}

}  // namespace
}  // namespace erz::registry::testing
