// AliasDb on PostgreSQL (registry/alias_db.h): the aliases and their log in a PostgreSQL
// database, on storage's libpq layer (storage/pg_db.h).
//
// Several registries may share the database: Set and SetMinVersion lock their alias (a
// transaction-scoped advisory lock, taken before reading it), so two changes of one alias take
// turns and each logs the state the other left; readers never wait. The log's seq is an
// identity column: it only grows, and one alias's entries get theirs in the order of their
// (locked) transactions, so LatestSeq and FirstSeq mean what they mean on SQLite.
#include <string_view>

#include "common/clock.h"
#include "registry/alias_db.h"
#include "storage/errors.h"
#include "storage/pg_db.h"

namespace erz::registry {
namespace {

using storage::pg::Conn;
using storage::pg::Params;
using storage::pg::Result;
using storage::pg::Transaction;

// Ordered schema steps (Conn::Migrate, recorded in registry_schema_version): never edit a
// released step, append a new one. Step 1 is SQLite's step 1 (alias_db.cc) in PostgreSQL's
// words; the append-only rule is a trigger function, as for the store's audit log.
constexpr std::string_view kPgAliasMigrations[] = {
    R"sql(
CREATE TABLE aliases(
  alias TEXT PRIMARY KEY,
  version TEXT NOT NULL,
  rollout_percent DOUBLE PRECISION NOT NULL,
  base_version TEXT NOT NULL,
  note TEXT NOT NULL,
  updated_unix_s DOUBLE PRECISION NOT NULL);
CREATE TABLE alias_log(
  seq BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
  alias TEXT NOT NULL,
  version TEXT NOT NULL,
  rollout_percent DOUBLE PRECISION NOT NULL,
  base_version TEXT NOT NULL,
  previous_version TEXT NOT NULL,
  previous_percent DOUBLE PRECISION,
  note TEXT NOT NULL,
  changed_unix_s DOUBLE PRECISION NOT NULL);
CREATE INDEX alias_log_by_alias ON alias_log(alias, seq);
CREATE FUNCTION alias_log_is_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN RAISE EXCEPTION 'alias_log is append-only'; END $$;
CREATE TRIGGER alias_log_no_change BEFORE UPDATE OR DELETE ON alias_log
  FOR EACH ROW EXECUTE FUNCTION alias_log_is_append_only();
CREATE TRIGGER alias_log_no_truncate BEFORE TRUNCATE ON alias_log
  FOR EACH STATEMENT EXECUTE FUNCTION alias_log_is_append_only();
)sql",
    // 2: the channel's minimum version (signed assignments), SQLite's step 2. Adding a column
    // fires no row trigger, so the append-only log takes it.
    R"sql(
ALTER TABLE aliases ADD COLUMN min_version TEXT NOT NULL DEFAULT '';
ALTER TABLE alias_log ADD COLUMN min_version TEXT NOT NULL DEFAULT '';
)sql",
};

constexpr std::string_view kVersionTable = "registry_schema_version";
// As long as SQLite's busy timeout (alias_db.cc): how long a change waits for another's lock.
constexpr std::string_view kSessionSql = "SET lock_timeout = 5000";
// The first key of the two-key advisory locks on aliases (the second is the alias's hash), so
// they cannot meet the store's one-key locks.
constexpr int kAliasLockSpace = 0x45525a41;  // "ERZA"

constexpr std::string_view kPgSelectAlias =
    "SELECT alias, version, rollout_percent, base_version, note, updated_unix_s, min_version "
    "FROM aliases";

AliasRow ReadPgRow(const Result& r, int i) {
  AliasRow a;
  a.alias = r.Text(i, 0);
  a.version = r.Text(i, 1);
  a.rollout_percent = r.Double(i, 2);
  a.base_version = r.Text(i, 3);
  a.note = r.Text(i, 4);
  a.updated_unix_s = r.Double(i, 5);
  a.min_version = r.Text(i, 6);
  return a;
}

class PgAliasDb final : public AliasDb {
 public:
  explicit PgAliasDb(const std::string& uri) : conn_(uri, std::string(kSessionSql)) {
    conn_.Migrate(kPgAliasMigrations, "registry database " + storage::pg::MaskPassword(uri),
                  erz::NowUnixS(), kVersionTable);
  }

  std::optional<AliasRow> Find(const std::string& alias) override {
    const Result r = conn_.Exec(std::string(kPgSelectAlias) + " WHERE alias = $1",
                                Params().Add(alias), "read alias " + alias);
    if (r.rows() == 0) return std::nullopt;
    return ReadPgRow(r, 0);
  }

  std::vector<AliasRow> List() override {
    const Result r = conn_.Exec(std::string(kPgSelectAlias) + " ORDER BY alias", "list aliases");
    std::vector<AliasRow> out;
    for (int i = 0; i < r.rows(); ++i) out.push_back(ReadPgRow(r, i));
    return out;
  }

  SetResult Set(const std::string& alias, const std::string& version, double rollout_percent,
                const std::string& note, double now_unix_s,
                const Precondition& precondition) override {
    const std::string what = "set alias " + alias;
    Transaction tx(conn_, what);
    LockAlias(alias, what);
    const std::optional<AliasRow> current = Find(alias);
    if (precondition) precondition(current);
    SetResult result = Plan(current, alias, version, rollout_percent, note, now_unix_s);
    if (!result.changed) {
      tx.Commit();  // the same state again: nothing to log or announce
      return result;
    }
    WriteChange(result.row, current, what);
    tx.Commit();
    return result;
  }

  SetResult SetMinVersion(const std::string& alias, const std::string& min_version,
                          const std::string& note, double now_unix_s,
                          const Precondition& precondition) override {
    const std::string what = "set the minimum version of alias " + alias;
    Transaction tx(conn_, what);
    LockAlias(alias, what);
    const AliasRow current = Get(alias);
    if (precondition) precondition(current);
    const SetResult result = PlanMinVersion(current, min_version, note, now_unix_s);
    if (result.changed) WriteChange(result.row, current, what);
    tx.Commit();
    return result;
  }

  std::int64_t LatestSeq(const std::string& alias) override {
    const Result r = conn_.Exec("SELECT MAX(seq) FROM alias_log WHERE alias = $1",
                                Params().Add(alias), "read the latest seq of alias " + alias);
    return r.IsNull(0, 0) ? 0 : r.Int64(0, 0);
  }

  std::optional<std::int64_t> FirstSeq(const std::string& alias,
                                       const std::string& version) override {
    const Result r = conn_.Exec("SELECT MIN(seq) FROM alias_log WHERE alias = $1 AND version = $2",
                                Params().Add(alias).Add(version),
                                "read when alias " + alias + " first held " + version);
    if (r.IsNull(0, 0)) return std::nullopt;
    return r.Int64(0, 0);
  }

  std::vector<AliasLogEntry> Log(const std::string& alias) override {
    const std::string what = "read the log of alias " + alias;
    const Result r = conn_.Exec(
        "SELECT seq, version, rollout_percent, base_version, previous_version, previous_percent, "
        "note, changed_unix_s, min_version FROM alias_log WHERE alias = $1 ORDER BY seq",
        Params().Add(alias), what);
    std::vector<AliasLogEntry> out;
    for (int i = 0; i < r.rows(); ++i) {
      AliasLogEntry e;
      e.seq = r.Int64(i, 0);
      e.version = r.Text(i, 1);
      e.rollout_percent = r.Double(i, 2);
      e.base_version = r.Text(i, 3);
      e.previous_version = r.Text(i, 4);
      e.previous_percent = r.IsNull(i, 5) ? 0 : r.Double(i, 5);
      e.note = r.Text(i, 6);
      e.changed_unix_s = r.Double(i, 7);
      e.min_version = r.Text(i, 8);
      out.push_back(std::move(e));
    }
    if (out.empty() && !Find(alias)) throw storage::NotFoundError("no alias " + alias);
    return out;
  }

 private:
  // Takes the alias's lock until the open transaction ends.
  void LockAlias(const std::string& alias, const std::string& what) {
    conn_.Exec("SELECT pg_advisory_xact_lock($1, hashtext($2))",
               Params().Add(kAliasLockSpace).Add(alias), what);
  }

  // Writes `row` and its log entry (`current` is the row before; nullopt for a new alias), in
  // the caller's transaction.
  void WriteChange(const AliasRow& row, const std::optional<AliasRow>& current,
                   const std::string& what) {
    conn_.Exec(
        "INSERT INTO aliases(alias, version, rollout_percent, base_version, note, "
        "updated_unix_s, min_version) VALUES ($1, $2, $3, $4, $5, $6, $7) "
        "ON CONFLICT(alias) DO UPDATE SET version = excluded.version, "
        "rollout_percent = excluded.rollout_percent, base_version = excluded.base_version, "
        "note = excluded.note, updated_unix_s = excluded.updated_unix_s, "
        "min_version = excluded.min_version",
        Params()
            .Add(row.alias)
            .Add(row.version)
            .Add(row.rollout_percent)
            .Add(row.base_version)
            .Add(row.note)
            .Add(row.updated_unix_s)
            .Add(row.min_version),
        what);
    Params log;
    log.Add(row.alias).Add(row.version).Add(row.rollout_percent).Add(row.base_version);
    log.Add(current ? current->version : std::string());
    if (current) {
      log.Add(current->rollout_percent);
    } else {
      log.AddNull();
    }
    log.Add(row.note).Add(row.updated_unix_s).Add(row.min_version);
    conn_.Exec(
        "INSERT INTO alias_log(alias, version, rollout_percent, base_version, previous_version, "
        "previous_percent, note, changed_unix_s, min_version) "
        "VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)",
        log, what);
  }

  Conn conn_;
};

}  // namespace

std::unique_ptr<AliasDb> OpenPostgresAliasDb(const std::string& uri) {
  return std::make_unique<PgAliasDb>(uri);
}

}  // namespace erz::registry
