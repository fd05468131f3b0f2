// The SQLite layer under storage's stores (SqliteStore, EvalTruthStore) and under services that
// keep a database file of their own (the registry's DIR/registry.db): one connection with the
// same settings everywhere (WAL, foreign keys, busy timeout, synchronous=NORMAL), cached
// prepared statements reset by RAII, nesting write transactions, and the ordered migration
// runner with its `schema_version` table.
//
// Errors: everything here throws the StorageError family (storage/errors.h), with messages
// "<op>: <sqlite message>": a primary key or unique constraint is AlreadyExistsError, a foreign
// key NotFoundError, a database newer than the migrations SchemaTooNewError, anything else
// StorageError.
//
// Not thread-safe: one Db (and its statements) is used by one thread at a time; owners lock.
// <sqlite3.h> is not included: code that calls SQLite itself (Stmt::raw, Db::handle) includes it.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <unordered_map>

#include "common/clock.h"

struct sqlite3;
struct sqlite3_stmt;

namespace erz::storage::sqlite {

// Throws the StorageError subclass that fits SQLite's result `rc` (a constraint on a primary
// key or unique index: AlreadyExistsError; a foreign key: NotFoundError; otherwise
// StorageError), with the message "<op>: <sqlite message>".
[[noreturn]] void ThrowSqlite(sqlite3* db, int rc, std::string_view op);

// A prepared statement, reset and unbound by ~Use so a cached statement can be reused.
class Stmt {
 public:
  Stmt(sqlite3* db, sqlite3_stmt* stmt) : db_(db), stmt_(stmt) {}
  ~Stmt();
  Stmt(const Stmt&) = delete;
  Stmt& operator=(const Stmt&) = delete;

  // Binds 1-based parameter `i`. A NaN double binds NULL (read back as NaN by Double()).
  void Bind(int i, double v);
  void Bind(int i, std::int64_t v);
  void Bind(int i, int v) { Bind(i, static_cast<std::int64_t>(v)); }
  void Bind(int i, std::string_view v);
  void Bind(int i, const char* v) { Bind(i, std::string_view(v)); }
  void Bind(int i, const std::string& v) { Bind(i, std::string_view(v)); }
  void BindNull(int i);

  // Steps once: true when a row is available, false when done. Throws on error (op names it).
  bool Step(std::string_view op);
  // Steps a statement that returns no rows.
  void Run(std::string_view op) {
    while (Step(op)) {
    }
  }

  double Double(int col) const;  // NULL -> NaN
  std::int64_t Int64(int col) const;
  std::string Text(int col) const;
  bool IsNull(int col) const;

  void Reset();
  sqlite3_stmt* raw() { return stmt_; }

 private:
  sqlite3* db_;
  sqlite3_stmt* stmt_;
};

// One connection to one database file, with a cache of prepared statements.
class Db {
 public:
  // Opens (creating) `path` and sets WAL, foreign_keys=ON, busy_timeout, synchronous=NORMAL.
  // Throws StorageError naming the path when it cannot be opened or put into WAL mode.
  Db(const std::filesystem::path& path, int busy_timeout_ms);
  ~Db();
  Db(const Db&) = delete;
  Db& operator=(const Db&) = delete;

  sqlite3* handle() { return db_; }

  // Runs one or more statements that return nothing.
  void Exec(std::string_view sql, std::string_view op);

  // A cached statement for `sql`; the returned guard resets it when it goes out of scope.
  class Use {
   public:
    explicit Use(Stmt& s) : s_(s) {}
    ~Use() { s_.Reset(); }
    Use(const Use&) = delete;
    Use& operator=(const Use&) = delete;
    Stmt* operator->() { return &s_; }
    Stmt& operator*() { return s_; }

   private:
    Stmt& s_;
  };
  Use Prepare(const std::string& sql, std::string_view op);

  // Brings the schema to version steps.size(): step i (0-based) moves version i to i + 1.
  // Each step is one transaction that also records its version in `schema_version`; a
  // database without that table is at version 0, so step 1 of a file that existed before it
  // had migrations must accept (CREATE ... IF NOT EXISTS) what is there already.
  // Throws SchemaTooNewError when the database's version is above steps.size(), before
  // changing anything. `what` names the database in messages. Returns the resulting version.
  int Migrate(std::span<const std::string_view> steps, std::string_view what);

  // Nesting transaction depth (0: none open). Used by WriteScope.
  int depth = 0;

 private:
  sqlite3* db_ = nullptr;
  std::unordered_map<std::string, std::unique_ptr<Stmt>> cache_;
};

// A write transaction scope: the outermost one is BEGIN IMMEDIATE ... COMMIT, nested ones are
// savepoints. Rolls back on destruction unless Commit() was called.
class WriteScope {
 public:
  WriteScope(Db& db, std::string_view op);
  ~WriteScope();
  WriteScope(const WriteScope&) = delete;
  WriteScope& operator=(const WriteScope&) = delete;
  void Commit();

 private:
  Db& db_;
  std::string op_;
  int level_;  // depth of this scope (1 = outermost)
  bool done_ = false;
};

// Current wall-clock time in Unix seconds.
using erz::NowUnixS;

}  // namespace erz::storage::sqlite
