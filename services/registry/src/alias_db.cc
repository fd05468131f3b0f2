// AliasDb (registry/alias_db.h): the aliases and their log on storage's SQLite layer, and what
// both backends share (the base rule, the choice of backend). PostgreSQL: pg_alias_db.cc.
#include "registry/alias_db.h"

#include <stdexcept>
#include <string_view>

#include "storage/errors.h"
#include "storage/sqlite_db.h"
#include "storage/store.h"

namespace erz::registry {
namespace {

using storage::sqlite::Db;
using storage::sqlite::Stmt;
using storage::sqlite::WriteScope;

// Ordered schema steps (Db::Migrate): never edit a released step, append a new one, and its
// PostgreSQL twin to pg_alias_db.cc's list (both backends keep the same version numbers).
// Step 1 is the schema the registry created before it used these migrations (marked then with
// PRAGMA user_version = 1 only), hence IF NOT EXISTS throughout: on such a file it changes
// nothing and only records version 1.
constexpr std::string_view kMigrations[] = {
    R"sql(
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
)sql",
    // 2: the channel's minimum version (signed assignments, issue 17 item 3).
    R"sql(
ALTER TABLE aliases ADD COLUMN min_version TEXT NOT NULL DEFAULT '';
ALTER TABLE alias_log ADD COLUMN min_version TEXT NOT NULL DEFAULT '';
)sql",
};

constexpr int kBusyTimeoutMs = 5000;

const std::string kSelectAlias =
    "SELECT alias, version, rollout_percent, base_version, note, updated_unix_s, min_version "
    "FROM aliases";

AliasRow ReadRow(const Stmt& s) {
  AliasRow a;
  a.alias = s.Text(0);
  a.version = s.Text(1);
  a.rollout_percent = s.Double(2);
  a.base_version = s.Text(3);
  a.note = s.Text(4);
  a.updated_unix_s = s.Double(5);
  a.min_version = s.Text(6);
  return a;
}

// Writes `row` and its log entry (`current` is the row before; nullopt for a new alias). Caller
// holds a WriteScope.
void WriteChange(Db& db, const AliasRow& row, const std::optional<AliasRow>& current,
                 const std::string& what) {
  {
    auto up = db.Prepare(
        "INSERT OR REPLACE INTO aliases(alias, version, rollout_percent, base_version, note, "
        "updated_unix_s, min_version) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
        what);
    up->Bind(1, row.alias);
    up->Bind(2, row.version);
    up->Bind(3, row.rollout_percent);
    up->Bind(4, row.base_version);
    up->Bind(5, row.note);
    up->Bind(6, row.updated_unix_s);
    up->Bind(7, row.min_version);
    up->Run(what);
  }
  auto log = db.Prepare(
      "INSERT INTO alias_log(alias, version, rollout_percent, base_version, previous_version, "
      "previous_percent, note, changed_unix_s, min_version) "
      "VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
      what);
  log->Bind(1, row.alias);
  log->Bind(2, row.version);
  log->Bind(3, row.rollout_percent);
  log->Bind(4, row.base_version);
  log->Bind(5, current ? current->version : std::string());
  if (current) {
    log->Bind(6, current->rollout_percent);
  } else {
    log->BindNull(6);
  }
  log->Bind(7, row.note);
  log->Bind(8, row.updated_unix_s);
  log->Bind(9, row.min_version);
  log->Run(what);
}

class SqliteAliasDb final : public AliasDb {
 public:
  explicit SqliteAliasDb(const std::filesystem::path& file);
  std::optional<AliasRow> Find(const std::string& alias) override;
  std::vector<AliasRow> List() override;
  SetResult Set(const std::string& alias, const std::string& version, double rollout_percent,
                const std::string& note, double now_unix_s,
                const Precondition& precondition) override;
  SetResult SetMinVersion(const std::string& alias, const std::string& min_version,
                          const std::string& note, double now_unix_s,
                          const Precondition& precondition) override;
  std::int64_t LatestSeq(const std::string& alias) override;
  std::optional<std::int64_t> FirstSeq(const std::string& alias,
                                       const std::string& version) override;
  std::vector<AliasLogEntry> Log(const std::string& alias) override;

 private:
  std::unique_ptr<Db> db_;
};

SqliteAliasDb::SqliteAliasDb(const std::filesystem::path& file)
    : db_(std::make_unique<Db>(file, kBusyTimeoutMs)) {
  const std::string what = "registry database " + file.string();
  // An alias change an operator saw acknowledged survives a power loss (storage's default,
  // NORMAL, survives only a crash of the process).
  db_->Exec("PRAGMA synchronous=FULL", what);
  db_->Migrate(kMigrations, what);
}

std::optional<AliasRow> SqliteAliasDb::Find(const std::string& alias) {
  auto s = db_->Prepare(kSelectAlias + " WHERE alias = ?1", "read alias " + alias);
  s->Bind(1, alias);
  if (!s->Step("read alias " + alias)) return std::nullopt;
  return ReadRow(*s);
}

std::vector<AliasRow> SqliteAliasDb::List() {
  auto s = db_->Prepare(kSelectAlias + " ORDER BY alias", "list aliases");
  std::vector<AliasRow> out;
  while (s->Step("list aliases")) out.push_back(ReadRow(*s));
  return out;
}

AliasDb::SetResult SqliteAliasDb::Set(const std::string& alias, const std::string& version,
                                      double rollout_percent, const std::string& note,
                                      double now_unix_s, const Precondition& precondition) {
  const std::string what = "set alias " + alias;
  WriteScope tx(*db_, what);
  const std::optional<AliasRow> current = Find(alias);
  if (precondition) precondition(current);
  SetResult result = Plan(current, alias, version, rollout_percent, note, now_unix_s);
  if (!result.changed) {
    tx.Commit();  // the same state again: nothing to log or announce
    return result;
  }
  WriteChange(*db_, result.row, current, what);
  tx.Commit();
  return result;
}

AliasDb::SetResult SqliteAliasDb::SetMinVersion(const std::string& alias,
                                                const std::string& min_version,
                                                const std::string& note, double now_unix_s,
                                                const Precondition& precondition) {
  const std::string what = "set the minimum version of alias " + alias;
  WriteScope tx(*db_, what);
  const AliasRow current = Get(alias);
  if (precondition) precondition(current);
  const SetResult result = PlanMinVersion(current, min_version, note, now_unix_s);
  if (result.changed) WriteChange(*db_, result.row, current, what);
  tx.Commit();
  return result;
}

std::int64_t SqliteAliasDb::LatestSeq(const std::string& alias) {
  const std::string what = "read the latest seq of alias " + alias;
  auto s = db_->Prepare("SELECT MAX(seq) FROM alias_log WHERE alias = ?1", what);
  s->Bind(1, alias);
  if (!s->Step(what) || s->IsNull(0)) return 0;
  return s->Int64(0);
}

std::optional<std::int64_t> SqliteAliasDb::FirstSeq(const std::string& alias,
                                                    const std::string& version) {
  const std::string what = "read when alias " + alias + " first held " + version;
  auto s = db_->Prepare("SELECT MIN(seq) FROM alias_log WHERE alias = ?1 AND version = ?2", what);
  s->Bind(1, alias);
  s->Bind(2, version);
  if (!s->Step(what) || s->IsNull(0)) return std::nullopt;
  return s->Int64(0);
}

std::vector<AliasLogEntry> SqliteAliasDb::Log(const std::string& alias) {
  const std::string what = "read the log of alias " + alias;
  std::vector<AliasLogEntry> out;
  {
    auto s = db_->Prepare(
        "SELECT seq, version, rollout_percent, base_version, previous_version, previous_percent, "
        "note, changed_unix_s, min_version FROM alias_log WHERE alias = ?1 ORDER BY seq",
        what);
    s->Bind(1, alias);
    while (s->Step(what)) {
      AliasLogEntry e;
      e.seq = s->Int64(0);
      e.version = s->Text(1);
      e.rollout_percent = s->Double(2);
      e.base_version = s->Text(3);
      e.previous_version = s->Text(4);
      e.previous_percent = s->IsNull(5) ? 0 : s->Double(5);
      e.note = s->Text(6);
      e.changed_unix_s = s->Double(7);
      e.min_version = s->Text(8);
      out.push_back(std::move(e));
    }
  }
  if (out.empty() && !Find(alias)) throw storage::NotFoundError("no alias " + alias);
  return out;
}

}  // namespace

AliasRow AliasDb::Get(const std::string& alias) {
  std::optional<AliasRow> row = Find(alias);
  if (!row) throw storage::NotFoundError("no alias " + alias);
  return *std::move(row);
}

AliasDb::SetResult AliasDb::Plan(const std::optional<AliasRow>& current, const std::string& alias,
                                 const std::string& version, double rollout_percent,
                                 const std::string& note, double now_unix_s) {
  SetResult result;
  if (current && current->version == version && current->rollout_percent == rollout_percent) {
    result.row = *current;
    return result;
  }
  AliasRow& row = result.row;
  row.alias = alias;
  row.version = version;
  row.rollout_percent = rollout_percent;
  row.note = note;
  row.updated_unix_s = now_unix_s;
  row.min_version = current ? current->min_version : std::string();
  if (!current) {
    row.base_version = "";
  } else if (current->version == version) {
    row.base_version = current->base_version;
  } else if (current->rollout_percent >= 100) {
    row.base_version = current->version;
  } else {
    row.base_version = current->base_version;
  }
  result.changed = true;
  return result;
}

AliasDb::SetResult AliasDb::PlanMinVersion(const AliasRow& current, const std::string& min_version,
                                           const std::string& note, double now_unix_s) {
  SetResult result;
  result.row = current;
  if (current.min_version == min_version) return result;
  result.row.min_version = min_version;
  result.row.note = note;
  result.row.updated_unix_s = now_unix_s;
  result.changed = true;
  return result;
}

std::unique_ptr<AliasDb> OpenSqliteAliasDb(const std::filesystem::path& file) {
  return std::make_unique<SqliteAliasDb>(file);
}

std::unique_ptr<AliasDb> OpenAliasDb(const std::filesystem::path& file, const std::string& store) {
  if (store.empty()) return OpenSqliteAliasDb(file);
  if (storage::IsPostgresUri(store)) return OpenPostgresAliasDb(store);
  throw std::invalid_argument("registry: --store '" + store +
                              "' is not a PostgreSQL URI (postgresql://...); without --store "
                              "the aliases are in DIR/registry.db");
}

}  // namespace erz::registry
