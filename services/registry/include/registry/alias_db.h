// The registry's own database: the aliases and their append-only change log, behind one
// interface with two implementations:
//   SQLite (the default): DIR/registry.db on storage's SQLite layer (storage/sqlite_db.h: WAL,
//     busy timeout, synchronous=FULL here, migrations recorded in `schema_version`).
//   PostgreSQL (`registry --store postgresql://...`): the same tables in that database's
//     current schema (search_path) on storage's libpq layer (storage/pg_db.h), migrations
//     recorded in `registry_schema_version`, so it may share a database and schema with the
//     fleet store (no name is used by both). Several registries may share it: a change of an
//     alias holds a lock on that alias for its transaction.
// Model files stay under the registry's --data on either (registry/registry.h).
//
// Schema (version 1, the same on both; PostgreSQL spells REAL as DOUBLE PRECISION and the
// AUTOINCREMENT seq as an identity column):
//   aliases(alias PRIMARY KEY, version, rollout_percent, base_version ("" when none), note,
//           updated_unix_s)
//   alias_log(seq AUTOINCREMENT, alias, version, rollout_percent, base_version,
//             previous_version ("" when none), previous_percent (NULL when none), note,
//             changed_unix_s); triggers refuse UPDATE and DELETE (PostgreSQL: and TRUNCATE), so
//             the history cannot be rewritten through SQL either.
// Version 2 (on both) adds min_version TEXT ("" when none) to both tables: the channel's
// minimum version, carried over by every alias change and logged when it changes (the signed
// assignment names it, registry/assignment.h).
// SQLite files written before the registry used storage's migrations (PRAGMA user_version = 1,
// no `schema_version` table) hold exactly version 1's schema; migration 1 accepts them as they
// are.
//
// Errors: the StorageError family (storage/errors.h): NotFoundError for an alias that does not
// exist, SchemaTooNewError for a database from a newer registry, StorageError for the rest.
// Not thread-safe: the registry serialises calls.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace erz::registry {

// An alias as it stands.
struct AliasRow {
  std::string alias;
  std::string version;
  double rollout_percent = 100;
  std::string base_version;  // what robots outside the rollout get; "" when none
  std::string note;
  double updated_unix_s = 0;
  std::string min_version;  // the channel's minimum version; "" when none
};

// One change of an alias, as logged.
struct AliasLogEntry {
  std::int64_t seq = 0;  // increasing over all aliases
  std::string version;
  double rollout_percent = 100;
  std::string base_version;      // "" when none
  std::string previous_version;  // "" for the alias's first entry
  double previous_percent = 0;   // meaningful only with a previous_version
  std::string note;
  double changed_unix_s = 0;
  std::string min_version;  // the minimum as of this entry; "" when none
};

class AliasDb {
 public:
  virtual ~AliasDb() = default;
  AliasDb(const AliasDb&) = delete;
  AliasDb& operator=(const AliasDb&) = delete;

  // The alias, or nullopt when it does not exist.
  virtual std::optional<AliasRow> Find(const std::string& alias) = 0;
  // The alias; throws NotFoundError("no alias ALIAS") when it does not exist.
  AliasRow Get(const std::string& alias);
  // All aliases, ordered by name.
  virtual std::vector<AliasRow> List() = 0;

  struct SetResult {
    AliasRow row;          // the alias after the call
    bool changed = false;  // false when version and percent were what they were (nothing logged)
  };
  // Points `alias` at `version` for `rollout_percent` of the robots, in one transaction with
  // its log entry. The base is what every robot had before this rollout began: the previous
  // version once it reached 100 %, else the previous base (a replaced partial rollout never
  // became anybody's fallback). Setting the same version and percent again changes nothing.
  // The caller has checked the arguments (the version exists, the percent is in [0, 100]).
  //
  // `precondition`, when given, runs inside the transaction after the alias is locked against
  // every other writer (other registries on the same database included) and before anything is
  // written, with the alias as it is then (nullopt: new); it may read this AliasDb (FirstSeq)
  // and throws to refuse the change, which then writes nothing. Checks that depend on the
  // alias's state belong there, so no other writer can come between a check and its write.
  using Precondition = std::function<void(const std::optional<AliasRow>& current)>;
  virtual SetResult Set(const std::string& alias, const std::string& version,
                        double rollout_percent, const std::string& note, double now_unix_s,
                        const Precondition& precondition = {}) = 0;

  // Sets the alias's minimum version, logged like an alias change (the same version, percent
  // and base; previous_version and previous_percent are what they were), so the alias's latest
  // seq grows. Setting the same minimum again changes nothing. Throws NotFoundError("no alias
  // ALIAS") when the alias does not exist. `precondition` as for Set (the alias exists).
  virtual SetResult SetMinVersion(const std::string& alias, const std::string& min_version,
                                  const std::string& note, double now_unix_s,
                                  const Precondition& precondition = {}) = 0;

  // The seq of the alias's latest log entry, 0 when it has none.
  virtual std::int64_t LatestSeq(const std::string& alias) = 0;
  // The seq of the first log entry of `alias` that names `version`, nullopt when the alias
  // never held it: the order of versions on a channel.
  virtual std::optional<std::int64_t> FirstSeq(const std::string& alias,
                                               const std::string& version) = 0;

  // The alias's changes, oldest first. Throws NotFoundError("no alias ALIAS") when the alias
  // neither exists nor has a history.
  virtual std::vector<AliasLogEntry> Log(const std::string& alias) = 0;

 protected:
  AliasDb() = default;
  // What Set makes of `current` (nullopt: a new alias): the row to store, and whether it
  // differs from `current` at all (when not, nothing is written). Both backends use this.
  // The minimum version is carried over from `current`.
  static SetResult Plan(const std::optional<AliasRow>& current, const std::string& alias,
                        const std::string& version, double rollout_percent, const std::string& note,
                        double now_unix_s);
  // What SetMinVersion makes of the alias `current`: the same, but for min_version, note and
  // updated_unix_s; unchanged when the minimum is what it was. Both backends use this.
  static SetResult PlanMinVersion(const AliasRow& current, const std::string& min_version,
                                  const std::string& note, double now_unix_s);
};

// Opens (creating) the SQLite database `file` and brings its schema to the latest version.
// Throws SchemaTooNewError when the file comes from a newer registry (nothing is changed), and
// StorageError naming the file when it cannot be opened or migrated.
std::unique_ptr<AliasDb> OpenSqliteAliasDb(const std::filesystem::path& file);
// Connects to the PostgreSQL database at `uri` (a libpq URI, storage::IsPostgresUri) and brings
// the registry's tables there to the latest version. Throws SchemaTooNewError when they come
// from a newer registry (nothing is changed), StorageError naming the URI (password masked)
// when it cannot connect or migrate.
std::unique_ptr<AliasDb> OpenPostgresAliasDb(const std::string& uri);
// The registry's choice: `store` empty, `file` (SQLite); a PostgreSQL URI, that database.
// Throws std::invalid_argument when `store` is neither.
std::unique_ptr<AliasDb> OpenAliasDb(const std::filesystem::path& file, const std::string& store);

}  // namespace erz::registry
