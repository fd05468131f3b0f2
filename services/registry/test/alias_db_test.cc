// The registry's alias database (registry/alias_db.h): on both backends (SQLite, PostgreSQL) the
// base rule, the log and its append-only rule enforced by the database itself, the channel's
// minimum version and the seq order of versions, reopening, and a newer schema refused; on
// SQLite a file written before the registry used storage's migrations still opens with its
// data; typed errors answer over HTTP by type (NotFoundError 404, other StorageError 500
// "internal error").
#include "registry/alias_db.h"

#include <gmock/gmock.h>
#include <sqlite3.h>

#include <thread>

#include "pg_test_server.h"
#include "storage/errors.h"
#include "storage/pg_db.h"
#include "storage/store.h"
#include "test_registry.h"

namespace erz::registry::testing {
namespace {

using ::testing::HasSubstr;

// Runs `sql` on `file` with SQLite itself (no storage layer), failing the test on an error.
void RawExec(const fs::path& file, const std::string& sql) {
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(file.c_str(), &db), SQLITE_OK);
  char* err = nullptr;
  const int rc = sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err);
  const std::string msg = err ? err : "";
  sqlite3_free(err);
  sqlite3_close(db);
  ASSERT_EQ(rc, SQLITE_OK) << msg;
}

std::int64_t RawInt(const fs::path& file, const std::string& sql) {
  sqlite3* db = nullptr;
  EXPECT_EQ(sqlite3_open(file.c_str(), &db), SQLITE_OK);
  sqlite3_stmt* s = nullptr;
  EXPECT_EQ(sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr), SQLITE_OK) << sql;
  const std::int64_t v = sqlite3_step(s) == SQLITE_ROW ? sqlite3_column_int64(s, 0) : -1;
  sqlite3_finalize(s);
  sqlite3_close(db);
  return v;
}

// registry.db as the registry wrote it before it used storage's migrations (its own SQLite
// wrapper: PRAGMA user_version = 1, no schema_version table), with an alias `stable` moved
// from v-a at 100 % to v-b at 10 %, so it has a base and two log entries.
void WriteOldStyleDatabase(const fs::path& file) {
  fs::create_directories(file.parent_path());
  RawExec(file, R"sql(
PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL;
BEGIN IMMEDIATE;
CREATE TABLE IF NOT EXISTS aliases(
  alias TEXT PRIMARY KEY,
  version TEXT NOT NULL,
  rollout_percent REAL NOT NULL,
  base_version TEXT NOT NULL,
  note TEXT NOT NULL,
  updated_unix_s REAL NOT NULL);
CREATE TABLE IF NOT EXISTS alias_log(
  seq INTEGER PRIMARY KEY AUTOINCREMENT,
  alias TEXT NOT NULL,
  version TEXT NOT NULL,
  rollout_percent REAL NOT NULL,
  base_version TEXT NOT NULL,
  previous_version TEXT NOT NULL,
  previous_percent REAL,
  note TEXT NOT NULL,
  changed_unix_s REAL NOT NULL);
CREATE INDEX IF NOT EXISTS alias_log_by_alias ON alias_log(alias, seq);
CREATE TRIGGER IF NOT EXISTS alias_log_no_update BEFORE UPDATE ON alias_log
  BEGIN SELECT RAISE(ABORT, 'alias_log is append-only'); END;
CREATE TRIGGER IF NOT EXISTS alias_log_no_delete BEFORE DELETE ON alias_log
  BEGIN SELECT RAISE(ABORT, 'alias_log is append-only'); END;
PRAGMA user_version = 1; COMMIT;
INSERT INTO aliases VALUES('stable', 'v-b', 10, 'v-a', 'canary', 1700000100);
INSERT INTO alias_log(alias, version, rollout_percent, base_version, previous_version,
  previous_percent, note, changed_unix_s) VALUES('stable', 'v-a', 100, '', '', NULL, 'first',
  1700000000);
INSERT INTO alias_log(alias, version, rollout_percent, base_version, previous_version,
  previous_percent, note, changed_unix_s) VALUES('stable', 'v-b', 10, 'v-a', 'v-a', 100,
  'canary', 1700000100);
)sql");
}

class AliasDbTest : public RegistryTest {
 protected:
  void SetUp() override {
    RegistryTest::SetUp();
    fs::create_directories(registry_dir());
  }
  fs::path db_file() const { return registry_dir() / "registry.db"; }
};

TEST_F(AliasDbTest, OpensADatabaseWrittenBeforeMigrationsWithItsData) {
  WriteOldStyleDatabase(db_file());
  {
    const std::unique_ptr<AliasDb> db = OpenSqliteAliasDb(db_file());
    const std::optional<AliasRow> row = db->Find("stable");
    ASSERT_TRUE(row);
    EXPECT_EQ(row->version, "v-b");
    EXPECT_EQ(row->rollout_percent, 10);
    EXPECT_EQ(row->base_version, "v-a");
    EXPECT_EQ(row->note, "canary");
    const std::vector<AliasLogEntry> log = db->Log("stable");
    ASSERT_EQ(log.size(), 2u);
    EXPECT_EQ(log[0].version, "v-a");
    EXPECT_EQ(log[0].previous_version, "");
    EXPECT_EQ(log[1].previous_version, "v-a");
    EXPECT_EQ(log[1].previous_percent, 100);
    // Still the same rules: raising the canary to 100 % keeps the base, and logs it.
    const AliasDb::SetResult set = db->Set("stable", "v-b", 100, "all", 1700000200);
    EXPECT_TRUE(set.changed);
    EXPECT_EQ(set.row.base_version, "v-a");
    EXPECT_EQ(db->Log("stable").size(), 3u);
  }
  // Adopted by the migration runner (and brought to version 2, the minimum version), and the
  // log is still append-only.
  EXPECT_EQ(RawInt(db_file(), "SELECT MAX(version) FROM schema_version"), 2);
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open(db_file().c_str(), &raw), SQLITE_OK);
  EXPECT_NE(sqlite3_exec(raw, "DELETE FROM alias_log", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(raw);
  EXPECT_EQ(RawInt(db_file(), "SELECT COUNT(*) FROM alias_log"), 3);
  // Opening it again changes nothing.
  EXPECT_EQ(OpenSqliteAliasDb(db_file())->Get("stable").rollout_percent, 100);
  EXPECT_EQ(RawInt(db_file(), "SELECT COUNT(*) FROM schema_version"), 2);
}

TEST_F(AliasDbTest, TheRegistryServesAnOldDatabase) {
  WriteOldStyleDatabase(db_file());
  StartRegistry();
  http::Client c(Url());
  const http::ClientResponse r = c.Get("/v1/aliases/stable");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(r.JsonBody()["version"], "v-b");
  EXPECT_EQ(r.JsonBody()["base_version"], "v-a");
  const json log = c.Get("/v1/aliases/stable/log").JsonBody();
  ASSERT_EQ(log["entries"].size(), 2u);
  EXPECT_EQ(log["entries"][0]["previous_version"], nullptr);
  EXPECT_EQ(log["entries"][0]["previous_percent"], nullptr);
  EXPECT_EQ(log["entries"][1]["previous_percent"], 100);
}

TEST_F(AliasDbTest, RefusesADatabaseFromANewerRegistry) {
  OpenSqliteAliasDb(db_file());
  RawExec(db_file(), "INSERT INTO schema_version(version, applied_unix_s) VALUES(3, 0)");
  EXPECT_THROW(OpenSqliteAliasDb(db_file()), storage::SchemaTooNewError);
  RegistryOptions o;
  o.data_dir = registry_dir();
  o.announce = false;
  try {
    Registry r(o);
    ADD_FAILURE() << "a newer schema was opened";
  } catch (const storage::SchemaTooNewError& e) {
    EXPECT_THAT(e.what(), HasSubstr("registry.db"));
  }
}

TEST_F(AliasDbTest, NotFoundAnswers404WithItsMessage) {
  StartRegistry();
  http::Client c(Url());
  for (const std::string target :
       {"/v1/aliases/nope", "/v1/aliases/nope/log", "/v1/assignment?robot=r1&channel=nope"}) {
    const http::ClientResponse r = c.Get(target);
    EXPECT_EQ(r.status, 404) << target;
    EXPECT_EQ(r.JsonBody().value("detail", ""), "no alias nope") << target;
  }
}

TEST_F(AliasDbTest, ADatabaseFailureAnswers500InternalError) {
  StartRegistry();
  const LocalModel m = MakeModel(4 << 10, 31);
  RegistryClient client = Client();
  client.Upload(m.dir);
  // Another connection holds the write lock past the registry's busy timeout (5 s).
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open(db_file().c_str(), &raw), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(raw, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr), SQLITE_OK);
  http::ClientOptions o;
  o.request_timeout = std::chrono::seconds(20);
  http::Client c(Url(), o);
  const http::ClientResponse r =
      c.Send("PUT", "/v1/aliases/stable", json{{"version", m.id}}.dump(), "application/json",
             {{"Authorization", "Bearer " + kToken}});
  sqlite3_exec(raw, "ROLLBACK", nullptr, nullptr, nullptr);
  sqlite3_close(raw);
  EXPECT_EQ(r.status, 500);
  EXPECT_EQ(r.JsonBody().value("detail", ""), "internal error");
  // Nothing was half-written: the change goes through once the lock is gone.
  EXPECT_EQ(c.Send("PUT", "/v1/aliases/stable", json{{"version", m.id}}.dump(), "application/json",
                   {{"Authorization", "Bearer " + kToken}})
                .status,
            200);
}

// ---- Both backends ----

using storage::testing::Backend;

class AliasDbBackendTest : public AliasDbTest, public ::testing::WithParamInterface<Backend> {
 protected:
  void SetUp() override {
    AliasDbTest::SetUp();
    if (postgres()) uri_ = storage::testing::PgTestServer::Get().NewSchemaUri();
  }
  bool postgres() const { return GetParam() == Backend::kPostgres; }
  std::unique_ptr<AliasDb> Open() const {
    return postgres() ? OpenPostgresAliasDb(uri_) : OpenSqliteAliasDb(db_file());
  }
  // Runs `sql` behind the AliasDb's back: "" on success, else the database's message.
  std::string Raw(const std::string& sql) const {
    if (!postgres()) {
      sqlite3* db = nullptr;
      EXPECT_EQ(sqlite3_open(db_file().c_str(), &db), SQLITE_OK);
      char* err = nullptr;
      const int rc = sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err);
      std::string msg = rc == SQLITE_OK ? "" : (err ? err : "error");
      sqlite3_free(err);
      sqlite3_close(db);
      return msg;
    }
    try {
      storage::pg::Conn conn(uri_, "");
      conn.ExecScript(sql, "test");
      return "";
    } catch (const storage::StorageError& e) {
      return e.what();
    }
  }
  std::int64_t Count(const std::string& sql) const {
    if (!postgres()) return RawInt(db_file(), sql);
    storage::pg::Conn conn(uri_, "");
    return conn.Exec(sql, "test").Int64(0, 0);
  }
  std::string version_table() const {
    return postgres() ? "registry_schema_version" : "schema_version";
  }

  std::string uri_;
};

INSTANTIATE_TEST_SUITE_P(Backends, AliasDbBackendTest,
                         ::testing::Values(Backend::kSqlite, Backend::kPostgres),
                         storage::testing::BackendName);

TEST_P(AliasDbBackendTest, SetFollowsTheBaseRuleAndLogsEveryChange) {
  const std::unique_ptr<AliasDb> db = Open();
  EXPECT_TRUE(db->Set("stable", "v-a", 100, "first", 1000).changed);
  EXPECT_EQ(db->Get("stable").base_version, "");
  EXPECT_EQ(db->Set("stable", "v-b", 10, "canary", 1001).row.base_version, "v-a");
  // A replaced partial rollout never became anybody's fallback.
  EXPECT_EQ(db->Set("stable", "v-c", 20, "other canary", 1002).row.base_version, "v-a");
  EXPECT_EQ(db->Set("stable", "v-c", 100, "all", 1003).row.base_version, "v-a");
  const AliasDb::SetResult same = db->Set("stable", "v-c", 100, "again", 1004);
  EXPECT_FALSE(same.changed);
  EXPECT_EQ(same.row.note, "all");
  EXPECT_EQ(db->Set("stable", "v-d", 5, "next", 1005).row.base_version, "v-c");
  db->Set("beta", "v-a", 50, "", 1006);

  const std::vector<AliasLogEntry> log = db->Log("stable");
  ASSERT_EQ(log.size(), 5u);
  EXPECT_EQ(log[0].previous_version, "");
  EXPECT_EQ(log[1].previous_version, "v-a");
  EXPECT_EQ(log[1].previous_percent, 100);
  EXPECT_EQ(log[2].version, "v-c");
  EXPECT_EQ(log[2].previous_version, "v-b");
  EXPECT_EQ(log[2].previous_percent, 10);
  EXPECT_EQ(log[3].rollout_percent, 100);
  EXPECT_EQ(log[4].base_version, "v-c");
  EXPECT_EQ(log[4].note, "next");
  EXPECT_EQ(log[4].changed_unix_s, 1005);
  for (std::size_t i = 1; i < log.size(); ++i) EXPECT_LT(log[i - 1].seq, log[i].seq);
  const std::vector<AliasRow> all = db->List();
  ASSERT_EQ(all.size(), 2u);
  EXPECT_EQ(all[0].alias, "beta");
  EXPECT_EQ(all[1].alias, "stable");
  EXPECT_EQ(all[1].version, "v-d");
  EXPECT_EQ(all[1].updated_unix_s, 1005);

  EXPECT_FALSE(db->Find("nope"));
  EXPECT_THROW(db->Get("nope"), storage::NotFoundError);
  EXPECT_THROW(db->Log("nope"), storage::NotFoundError);
}

TEST_P(AliasDbBackendTest, TheDatabaseRefusesToRewriteTheLog) {
  {
    const std::unique_ptr<AliasDb> db = Open();
    db->Set("stable", "v-a", 100, "first", 1000);
    db->Set("stable", "v-b", 10, "canary", 1001);
  }
  EXPECT_THAT(Raw("UPDATE alias_log SET version = 'evil'"), HasSubstr("append-only"));
  EXPECT_THAT(Raw("DELETE FROM alias_log"), HasSubstr("append-only"));
  if (postgres()) {
    EXPECT_THAT(Raw("TRUNCATE alias_log"), HasSubstr("append-only"));
  }
  EXPECT_EQ(Count("SELECT COUNT(*) FROM alias_log"), 2);
  const std::vector<AliasLogEntry> log = Open()->Log("stable");
  ASSERT_EQ(log.size(), 2u);
  EXPECT_EQ(log[0].version, "v-a");
}

TEST_P(AliasDbBackendTest, ReopensWithItsDataAndRefusesANewerSchema) {
  Open()->Set("stable", "v-a", 40, "staged", 1000);
  EXPECT_EQ(Open()->Get("stable").rollout_percent, 40);
  // Each step recorded once (reopening ran none again), up to version 2 (the minimum version).
  EXPECT_EQ(Count("SELECT COUNT(*) FROM " + version_table()), 2);
  EXPECT_EQ(Count("SELECT MAX(version) FROM " + version_table()), 2);
  EXPECT_EQ(Raw("INSERT INTO " + version_table() + "(version, applied_unix_s) VALUES(3, 0)"), "");
  try {
    Open();
    ADD_FAILURE() << "a newer schema was opened";
  } catch (const storage::SchemaTooNewError& e) {
    EXPECT_THAT(e.what(), HasSubstr("registry database"));
  }
}

// The channel minimum (migration 2): logged like a change (the alias's latest seq grows), carried
// over by later changes, unchanged when set again; FirstSeq orders versions on the channel.
TEST_P(AliasDbBackendTest, MinimumVersionIsLoggedAndCarriedOver) {
  const std::unique_ptr<AliasDb> db = Open();
  EXPECT_THROW(db->SetMinVersion("nope", "v-a", "", 1), storage::NotFoundError);
  EXPECT_EQ(db->LatestSeq("stable"), 0);
  db->Set("stable", "v-a", 100, "", 1);
  db->Set("other", "v-x", 100, "", 2);
  db->Set("stable", "v-b", 100, "", 3);
  const std::int64_t a = *db->FirstSeq("stable", "v-a");
  const std::int64_t b = *db->FirstSeq("stable", "v-b");
  EXPECT_LT(a, b);
  EXPECT_FALSE(db->FirstSeq("stable", "v-x")) << "held another alias only";
  EXPECT_EQ(db->LatestSeq("stable"), b);

  const AliasDb::SetResult set = db->SetMinVersion("stable", "v-b", "floor", 4);
  EXPECT_TRUE(set.changed);
  EXPECT_EQ(set.row.min_version, "v-b");
  EXPECT_EQ(set.row.version, "v-b");
  EXPECT_GT(db->LatestSeq("stable"), b);
  EXPECT_EQ(db->FirstSeq("stable", "v-b"), b) << "the version keeps its place";
  EXPECT_FALSE(db->SetMinVersion("stable", "v-b", "again", 5).changed);
  const std::vector<AliasLogEntry> log = db->Log("stable");
  ASSERT_EQ(log.size(), 3u);
  EXPECT_EQ(log.back().min_version, "v-b");
  EXPECT_EQ(log.back().previous_version, "v-b");
  EXPECT_EQ(log.front().min_version, "");

  db->Set("stable", "v-c", 10, "canary", 6);
  EXPECT_EQ(db->Get("stable").min_version, "v-b") << "carried over by an alias change";
  EXPECT_EQ(db->Log("stable").back().min_version, "v-b");
  EXPECT_EQ(db->Get("other").min_version, "");
}

// A precondition sees the alias as the locked transaction does, may read the database, and a
// refusal writes nothing: the registry's minimum-version checks run there, so no other
// registry on the same database can come between a check and its write.
TEST_P(AliasDbBackendTest, APreconditionSeesTheLockedAliasAndARefusalWritesNothing) {
  const std::unique_ptr<AliasDb> db = Open();
  std::optional<AliasRow> seen = AliasRow{};
  db->Set("stable", "v-a", 100, "", 1, [&](const std::optional<AliasRow>& current) {
    seen = current;
  });
  EXPECT_FALSE(seen) << "a new alias";
  db->Set("stable", "v-a", 100, "again", 2, [&](const std::optional<AliasRow>& current) {
    seen = current;
    EXPECT_TRUE(db->FirstSeq("stable", "v-a")) << "the database is readable from inside";
  });
  ASSERT_TRUE(seen);
  EXPECT_EQ(seen->version, "v-a");
  const std::size_t entries = db->Log("stable").size();

  const auto refuse = [](const std::optional<AliasRow>&) { throw std::runtime_error("refused"); };
  EXPECT_THROW(db->Set("stable", "v-b", 100, "", 3, refuse), std::runtime_error);
  EXPECT_THROW(db->SetMinVersion("stable", "v-a", "", 4, refuse), std::runtime_error);
  const AliasRow after = db->Get("stable");
  EXPECT_EQ(after.version, "v-a");
  EXPECT_EQ(after.min_version, "");
  EXPECT_EQ(db->Log("stable").size(), entries);
  // The alias is not left locked: the next change goes through.
  EXPECT_TRUE(db->Set("stable", "v-b", 100, "", 5).changed);
}

// Two registries changing one alias at once (two connections) take turns: every log entry's
// previous state is the entry before it, none is lost.
TEST_P(AliasDbBackendTest, ConcurrentChangesOfOneAliasTakeTurns) {
  const std::unique_ptr<AliasDb> first = Open();
  first->Set("stable", "v-0", 100, "", 1000);
  constexpr int kChanges = 20;
  std::vector<std::thread> threads;
  for (int t = 0; t < 2; ++t) {
    threads.emplace_back([&, t] {
      const std::unique_ptr<AliasDb> db = Open();
      for (int i = 0; i < kChanges; ++i) {
        db->Set("stable", "v-" + std::to_string(t) + "-" + std::to_string(i), 100, "", 1001 + i);
      }
    });
  }
  for (std::thread& t : threads) t.join();
  const std::vector<AliasLogEntry> log = first->Log("stable");
  ASSERT_EQ(log.size(), 1u + 2 * kChanges);
  for (std::size_t i = 1; i < log.size(); ++i) {
    EXPECT_EQ(log[i].previous_version, log[i - 1].version) << "entry " << i;
    EXPECT_EQ(log[i].base_version, log[i - 1].version) << "entry " << i;
  }
  EXPECT_EQ(first->Get("stable").version, log.back().version);
}

// A change of the minimum and a change of the version at once take turns too: neither writes
// back the other's old value (a lost minimum would let a robot be sent below it).
TEST_P(AliasDbBackendTest, ConcurrentMinimumAndVersionChangesLoseNeither) {
  const std::unique_ptr<AliasDb> first = Open();
  first->Set("stable", "v-0", 100, "", 1000);
  constexpr int kChanges = 20;
  std::thread versions([&] {
    const std::unique_ptr<AliasDb> db = Open();
    for (int i = 0; i < kChanges; ++i) db->Set("stable", "v-" + std::to_string(i + 1), 100, "", 1);
  });
  std::thread minimums([&] {
    const std::unique_ptr<AliasDb> db = Open();
    for (int i = 0; i < kChanges; ++i) db->SetMinVersion("stable", "m-" + std::to_string(i), "", 1);
  });
  versions.join();
  minimums.join();
  const std::vector<AliasLogEntry> log = first->Log("stable");
  ASSERT_EQ(log.size(), 1u + 2 * kChanges);
  for (std::size_t i = 1; i < log.size(); ++i) {
    EXPECT_EQ(log[i].previous_version, log[i - 1].version) << "entry " << i;
    // Each entry changes one thing: the minimum or the version, the other carried over.
    EXPECT_TRUE(log[i].min_version == log[i - 1].min_version ||
                log[i].version == log[i - 1].version)
        << "entry " << i << " changed both";
  }
  const AliasRow now = first->Get("stable");
  EXPECT_EQ(now.version, "v-" + std::to_string(kChanges));
  EXPECT_EQ(now.min_version, "m-" + std::to_string(kChanges - 1));
}

// A migration appended to one backend's list and not the other's would give one version two
// meanings: both must end at the same version.
TEST_F(AliasDbTest, BothBackendsMigrateToTheSameVersion) {
  OpenSqliteAliasDb(db_file());
  const std::string uri = storage::testing::PgTestServer::Get().NewSchemaUri();
  OpenPostgresAliasDb(uri);
  storage::pg::Conn conn(uri, "");
  EXPECT_EQ(conn.Exec("SELECT MAX(version) FROM registry_schema_version", "test").Int64(0, 0),
            RawInt(db_file(), "SELECT MAX(version) FROM schema_version"));
}

// On PostgreSQL the registry's tables may live beside the fleet store's, in one schema.
TEST_F(AliasDbTest, SharesAPostgresSchemaWithTheFleetStore) {
  const std::string uri = storage::testing::PgTestServer::Get().NewSchemaUri();
  auto store = storage::OpenStore({.store = uri, .blobs = registry_dir() / "blobs"});
  const std::unique_ptr<AliasDb> db = OpenPostgresAliasDb(uri);
  db->Set("stable", "v-a", 100, "", 1000);
  store->UpsertRobot({.id = "erz-1"});
  // Opened the other way round, both still find what they wrote.
  auto again = storage::OpenStore({.store = uri, .blobs = registry_dir() / "blobs"});
  EXPECT_EQ(again->ListRobots().size(), 1u);
  EXPECT_EQ(OpenPostgresAliasDb(uri)->Get("stable").version, "v-a");
}

TEST_F(AliasDbTest, TheRegistryRefusesAStoreThatIsNotAPostgresUri) {
  RegistryOptions o;
  o.data_dir = registry_dir();
  o.store = "/var/lib/erz";
  o.announce = false;
  try {
    Registry r(o);
    ADD_FAILURE() << "a directory was taken for a PostgreSQL URI";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("is not a PostgreSQL URI"));
  }
}

}  // namespace
}  // namespace erz::registry::testing
