// The registry's own database, DIR/registry.db: the aliases and their append-only change log,
// kept on storage's SQLite layer (storage/sqlite_db.h: WAL, busy timeout, synchronous=FULL here,
// migrations recorded in `schema_version`).
//
// Schema (version 1):
//   aliases(alias PRIMARY KEY, version, rollout_percent, base_version ("" when none), note,
//           updated_unix_s)
//   alias_log(seq AUTOINCREMENT, alias, version, rollout_percent, base_version,
//             previous_version ("" when none), previous_percent (NULL when none), note,
//             changed_unix_s); triggers refuse UPDATE and DELETE, so the history cannot be
//             rewritten through SQL either.
// Version 2 adds min_version TEXT ("" when none) to both: the channel's minimum version, carried
// over by every alias change and logged when it changes (the signed assignment names it,
// registry/assignment.h).
// Files written before the registry used storage's migrations (PRAGMA user_version = 1, no
// `schema_version` table) hold exactly this schema; migration 1 accepts them as they are.
//
// Errors: the StorageError family (storage/errors.h): NotFoundError for an alias that does not
// exist, SchemaTooNewError for a file from a newer registry, StorageError for the rest.
// Not thread-safe: the registry serialises calls.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace erz::storage::sqlite {
class Db;
}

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
  // Opens (creating) `file` and brings its schema to the latest version. Throws
  // SchemaTooNewError when the file comes from a newer registry (nothing is changed), and
  // StorageError naming the file when it cannot be opened or migrated.
  explicit AliasDb(const std::filesystem::path& file);
  ~AliasDb();
  AliasDb(const AliasDb&) = delete;
  AliasDb& operator=(const AliasDb&) = delete;

  // The alias, or nullopt when it does not exist.
  std::optional<AliasRow> Find(const std::string& alias);
  // The alias; throws NotFoundError("no alias ALIAS") when it does not exist.
  AliasRow Get(const std::string& alias);
  // All aliases, ordered by name.
  std::vector<AliasRow> List();

  struct SetResult {
    AliasRow row;          // the alias after the call
    bool changed = false;  // false when version and percent were what they were (nothing logged)
  };
  // Points `alias` at `version` for `rollout_percent` of the robots, in one transaction with
  // its log entry. The base is what every robot had before this rollout began: the previous
  // version once it reached 100 %, else the previous base (a replaced partial rollout never
  // became anybody's fallback). Setting the same version and percent again changes nothing.
  // The caller has checked the arguments (the version exists, the percent is in [0, 100]).
  SetResult Set(const std::string& alias, const std::string& version, double rollout_percent,
                const std::string& note, double now_unix_s);

  // Sets the alias's minimum version, logged like an alias change (the same version, percent
  // and base; previous_version and previous_percent are what they were), so the alias's latest
  // seq grows. Setting the same minimum again changes nothing. Throws NotFoundError("no alias
  // ALIAS") when the alias does not exist. The caller has checked the version (FirstSeq).
  SetResult SetMinVersion(const std::string& alias, const std::string& min_version,
                          const std::string& note, double now_unix_s);

  // The seq of the alias's latest log entry, 0 when it has none.
  std::int64_t LatestSeq(const std::string& alias);
  // The seq of the first log entry of `alias` that names `version`, nullopt when the alias
  // never held it: the order of versions on a channel.
  std::optional<std::int64_t> FirstSeq(const std::string& alias, const std::string& version);

  // The alias's changes, oldest first. Throws NotFoundError("no alias ALIAS") when the alias
  // neither exists nor has a history.
  std::vector<AliasLogEntry> Log(const std::string& alias);

 private:
  std::unique_ptr<storage::sqlite::Db> db_;
};

}  // namespace erz::registry
