// The libpq layer (pg_db.h): connection, parameters, results, transactions and migrations.
#include "storage/pg_db.h"

#include <libpq-fe.h>
#include <poll.h>

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <string>
#include <utility>

#include "storage/errors.h"

namespace erz::storage::pg {
namespace {

// Any 64-bit number: this build's migrations hold it while they run, whatever database.
constexpr std::int64_t kMigrationLockKey = 0x45525a5f53544f52;  // "ERZ_STOR"

void IgnoreNotice(void*, const char*) {}

}  // namespace

std::string MaskPassword(std::string_view uri) {
  std::string s(uri);
  // postgresql://user:secret@host/...
  if (auto scheme = s.find("://"); scheme != std::string::npos) {
    const auto start = scheme + 3;
    const auto at = s.find('@', start);
    const auto slash = s.find('/', start);
    if (at != std::string::npos && (slash == std::string::npos || at < slash)) {
      const auto colon = s.find(':', start);
      if (colon != std::string::npos && colon < at) s.replace(colon + 1, at - colon - 1, "***");
    }
  }
  // ...?password=secret&...
  for (std::size_t p = s.find("password="); p != std::string::npos;
       p = s.find("password=", p + 1)) {
    const auto begin = p + 9;
    const auto end = s.find('&', begin);
    s.replace(begin, (end == std::string::npos ? s.size() : end) - begin, "***");
  }
  return s;
}

// ---- Params ----

Params& Params::Add(std::string_view v) {
  // Text goes as a C string: a NUL would silently cut it short (and PostgreSQL's text cannot
  // hold one), so it is refused before anything is sent.
  if (v.find('\0') != std::string_view::npos) {
    throw std::invalid_argument("a text value contains a NUL byte, which PostgreSQL cannot store");
  }
  values_.emplace_back(std::string(v));
  lengths_.push_back(static_cast<int>(v.size()));
  formats_.push_back(0);
  return *this;
}

Params& Params::Add(double v) {
  if (std::isnan(v)) return AddNull();
  char buf[32];
  auto r = std::to_chars(buf, buf + sizeof buf, v);  // shortest text that reads back exactly
  return Add(std::string_view(buf, static_cast<std::size_t>(r.ptr - buf)));
}

Params& Params::Add(std::int64_t v) { return Add(std::string_view(std::to_string(v))); }

Params& Params::Add(bool v) { return Add(std::string_view(v ? "true" : "false")); }

Params& Params::AddBytes(std::span<const std::uint8_t> bytes) {
  values_.emplace_back(std::string(reinterpret_cast<const char*>(bytes.data()), bytes.size()));
  lengths_.push_back(static_cast<int>(bytes.size()));
  formats_.push_back(1);
  return *this;
}

Params& Params::AddNull() {
  values_.emplace_back(std::nullopt);
  lengths_.push_back(0);
  formats_.push_back(0);
  return *this;
}

const char* const* Params::values() const {
  pointers_.clear();
  for (const auto& v : values_) pointers_.push_back(v ? v->data() : nullptr);
  return pointers_.data();
}

// ---- Result ----

Result::~Result() {
  if (r_) PQclear(r_);
}

int Result::rows() const { return PQntuples(r_); }

std::int64_t Result::affected() const {
  const char* n = PQcmdTuples(r_);
  return (n && *n) ? std::strtoll(n, nullptr, 10) : 0;
}

std::string Result::command() const { return PQcmdStatus(r_); }

bool Result::IsNull(int row, int col) const { return PQgetisnull(r_, row, col) != 0; }

std::string Result::Text(int row, int col) const {
  if (IsNull(row, col)) return {};
  return std::string(PQgetvalue(r_, row, col), static_cast<std::size_t>(PQgetlength(r_, row, col)));
}

double Result::Double(int row, int col) const {
  if (IsNull(row, col)) return std::nan("");
  return std::strtod(PQgetvalue(r_, row, col), nullptr);
}

std::int64_t Result::Int64(int row, int col) const {
  if (IsNull(row, col)) return 0;
  return std::strtoll(PQgetvalue(r_, row, col), nullptr, 10);
}

std::vector<std::uint8_t> Result::Bytes(int row, int col) const {
  if (IsNull(row, col)) return {};
  std::size_t n = 0;
  unsigned char* p =
      PQunescapeBytea(reinterpret_cast<const unsigned char*>(PQgetvalue(r_, row, col)), &n);
  if (!p) throw StorageError("bytea column: out of memory decoding");
  std::vector<std::uint8_t> out(p, p + n);
  PQfreemem(p);
  return out;
}

// ---- Conn ----

Conn::Conn(const std::string& uri, std::string session_sql)
    : uri_(MaskPassword(uri)), session_sql_(std::move(session_sql)) {
  char* err = nullptr;
  PQconninfoOption* parsed = PQconninfoParse(uri.c_str(), &err);
  if (!parsed) {
    std::string msg = "open " + uri_ + ": not a PostgreSQL connection URI: " +
                      (err ? std::string(err) : std::string("out of memory"));
    if (err) PQfreemem(err);
    while (!msg.empty() && msg.back() == '\n') msg.pop_back();
    throw StorageError(msg);
  }
  PQconninfoFree(parsed);
  conn_ = PQconnectdb(uri.c_str());
  if (!conn_ || PQstatus(conn_) != CONNECTION_OK) {
    std::string msg = "open " + uri_ + ": cannot connect: " +
                      (conn_ ? std::string(PQerrorMessage(conn_)) : std::string("out of memory"));
    while (!msg.empty() && (msg.back() == '\n' || msg.back() == ' ')) msg.pop_back();
    if (conn_) PQfinish(conn_);
    conn_ = nullptr;
    throw StorageError(msg);
  }
  PQsetNoticeProcessor(conn_, IgnoreNotice, nullptr);
  try {
    // Text in the schema is UTF-8 (like SQLite's); READ COMMITTED is the default and what the
    // queue's SKIP LOCKED claims are written for.
    ExecScript("SET client_encoding = 'UTF8'; " + session_sql_, "open " + uri_);
  } catch (...) {
    PQfinish(conn_);
    conn_ = nullptr;
    throw;
  }
}

Conn::~Conn() {
  if (conn_) PQfinish(conn_);
}

void Conn::Throw(pg_result* r, std::string_view op) {
  std::string msg(op);
  std::string state;
  if (r) {
    const char* primary = PQresultErrorField(r, PG_DIAG_MESSAGE_PRIMARY);
    const char* detail = PQresultErrorField(r, PG_DIAG_MESSAGE_DETAIL);
    const char* sqlstate = PQresultErrorField(r, PG_DIAG_SQLSTATE);
    if (sqlstate) state = sqlstate;
    msg += ": " + std::string(primary ? primary : PQresultErrorMessage(r));
    if (detail) msg += " (" + std::string(detail) + ")";
    if (!state.empty()) msg += " [SQLSTATE " + state + "]";
    PQclear(r);
  } else {
    msg += ": " + std::string(PQerrorMessage(conn_));
  }
  while (!msg.empty() && msg.back() == '\n') msg.pop_back();
  if (PQstatus(conn_) != CONNECTION_OK) {
    throw StorageError(msg + " (connection to " + uri_ + " lost)");
  }
  if (state == "23505") throw AlreadyExistsError(msg);
  if (state == "23503") throw NotFoundError(msg);
  throw StorageError(msg);
}

void Conn::EnsureConnected(std::string_view op) {
  if (PQstatus(conn_) == CONNECTION_OK) return;
  if (depth > 0) {
    throw StorageError(std::string(op) + ": connection to " + uri_ +
                       " lost inside a transaction (rolled back by the server)");
  }
  PQreset(conn_);
  if (PQstatus(conn_) != CONNECTION_OK) {
    std::string msg =
        std::string(op) + ": cannot reconnect to " + uri_ + ": " + PQerrorMessage(conn_);
    while (!msg.empty() && (msg.back() == '\n' || msg.back() == ' ')) msg.pop_back();
    throw StorageError(msg);
  }
  ExecScript("SET client_encoding = 'UTF8'; " + session_sql_, op);
}

Result Conn::Exec(std::string_view sql, const Params& params, std::string_view op) {
  EnsureConnected(op);
  const std::string text(sql);
  pg_result* r = PQexecParams(conn_, text.c_str(), params.size(), nullptr, params.values(),
                              params.lengths(), params.formats(), 0);
  const auto status = r ? PQresultStatus(r) : PGRES_FATAL_ERROR;
  if (status != PGRES_COMMAND_OK && status != PGRES_TUPLES_OK) Throw(r, op);
  return Result(r);
}

void Conn::ExecScript(std::string_view sql, std::string_view op) {
  if (PQstatus(conn_) != CONNECTION_OK) EnsureConnected(op);
  const std::string text(sql);
  pg_result* r = PQexec(conn_, text.c_str());
  const auto status = r ? PQresultStatus(r) : PGRES_FATAL_ERROR;
  if (status != PGRES_COMMAND_OK && status != PGRES_TUPLES_OK) Throw(r, op);
  PQclear(r);
}

int Conn::Migrate(std::span<const std::string_view> steps, std::string_view what, double now_unix_s,
                  std::string_view version_table) {
  const std::string table(version_table);
  if (table.empty() || !std::all_of(table.begin(), table.end(), [](char c) {
        return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_';
      })) {
    throw std::invalid_argument("Migrate: version table '" + table +
                                "' is not a plain identifier ([a-z0-9_]+)");
  }
  const int latest = static_cast<int>(steps.size());
  auto read_version = [&]() -> int {
    auto exists = Exec("SELECT to_regclass($1) IS NOT NULL", Params().Add(table), what);
    if (exists.Text(0, 0) != "t") return 0;
    auto v = Exec("SELECT COALESCE(MAX(version), 0) FROM " + table, what);
    return static_cast<int>(v.Int64(0, 0));
  };
  auto refuse_newer = [&](int v) {
    if (v > latest) {
      throw SchemaTooNewError(std::string(what) + ": database schema version " + std::to_string(v) +
                              " is newer than this build knows (" + std::to_string(latest) +
                              "); use a newer binary");
    }
  };
  int version = read_version();
  refuse_newer(version);
  while (version < latest) {
    Transaction tx(*this, what);
    Exec("SELECT pg_advisory_xact_lock($1)", Params().Add(kMigrationLockKey), what);
    ExecScript("CREATE TABLE IF NOT EXISTS " + table +
                   "(version INTEGER PRIMARY KEY, applied_unix_s DOUBLE PRECISION NOT NULL)",
               what);
    version = read_version();  // another process may have migrated meanwhile
    refuse_newer(version);
    if (version < latest) {
      const std::string op = std::string(what) + " migration " + std::to_string(version + 1);
      ExecScript(steps[static_cast<std::size_t>(version)], op);
      Exec("INSERT INTO " + table + "(version, applied_unix_s) VALUES($1, $2)",
           Params().Add(version + 1).Add(now_unix_s), op);
      ++version;
    }
    tx.Commit();
  }
  return version;
}

// ---- Listener ----

Listener::Listener(const std::string& uri, std::string_view channel)
    : conn_(uri, "LISTEN " + std::string(channel)) {
  if (channel.empty() || !std::all_of(channel.begin(), channel.end(), [](char c) {
        return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_';
      })) {
    throw std::invalid_argument("Listener: channel '" + std::string(channel) +
                                "' is not a plain identifier ([a-z0-9_]+)");
  }
}

Listener::Woken Listener::Wait(std::chrono::steady_clock::time_point deadline, int wake_fd,
                               const std::function<bool(std::string_view payload)>& accept) {
  pg_conn* c = conn_.handle();
  auto lost = [c](std::string_view why) {
    std::string msg = "LISTEN: " + std::string(why) + ": " + PQerrorMessage(c);
    while (!msg.empty() && (msg.back() == '\n' || msg.back() == ' ')) msg.pop_back();
    return StorageError(msg);
  };
  while (true) {
    if (PQconsumeInput(c) == 0) throw lost("connection lost");
    bool accepted = false;
    while (PGnotify* n = PQnotifies(c)) {
      if (accept(n->extra ? std::string_view(n->extra) : std::string_view())) accepted = true;
      PQfreemem(n);
    }
    if (accepted) return Woken::kNotified;
    const auto now = std::chrono::steady_clock::now();
    if (now >= deadline) return Woken::kTimedOut;
    const auto ms = std::chrono::ceil<std::chrono::milliseconds>(deadline - now).count();
    const int timeout_ms = static_cast<int>(std::min<std::int64_t>(ms, 1 << 30));
    pollfd fds[2] = {{PQsocket(c), POLLIN, 0}, {wake_fd, POLLIN, 0}};
    if (fds[0].fd < 0) throw lost("no socket");
    const int n = ::poll(fds, wake_fd >= 0 ? 2 : 1, timeout_ms);
    if (n < 0 && errno != EINTR)
      throw StorageError(std::string("LISTEN: poll: ") + std::strerror(errno));
    if (n > 0 && wake_fd >= 0 && (fds[1].revents & POLLIN)) return Woken::kWakeFd;
    // The socket is readable (or broken, which PQconsumeInput reports), or the time is up.
  }
}

// ---- Transaction ----

Transaction::Transaction(Conn& conn, std::string_view op)
    : conn_(conn), op_(op), level_(conn.depth + 1) {
  if (level_ == 1) {
    conn_.ExecScript("BEGIN", op_ + " (begin)");
  } else {
    conn_.ExecScript("SAVEPOINT sp" + std::to_string(level_), op_ + " (savepoint)");
  }
  conn_.depth = level_;
}

void Transaction::Commit() {
  if (level_ == 1) {
    // A statement that failed inside the transaction (its error caught by the caller) aborted
    // it: the server then answers COMMIT by rolling back.
    if (conn_.Exec("COMMIT", op_ + " (commit)").command() == "ROLLBACK") {
      throw StorageError(op_ +
                         " (commit): the transaction was aborted by an earlier error and "
                         "has been rolled back");
    }
  } else {
    conn_.ExecScript("RELEASE SAVEPOINT sp" + std::to_string(level_), op_ + " (release)");
  }
  done_ = true;
  conn_.depth = level_ - 1;
}

Transaction::~Transaction() {
  conn_.depth = level_ - 1;
  if (done_) return;
  // Errors cannot be reported while unwinding; a lost connection has rolled back by itself.
  const std::string sql = level_ == 1 ? std::string("ROLLBACK")
                                      : "ROLLBACK TO SAVEPOINT sp" + std::to_string(level_) +
                                            "; RELEASE SAVEPOINT sp" + std::to_string(level_);
  if (pg_result* r = PQexec(conn_.handle(), sql.c_str())) PQclear(r);
}

}  // namespace erz::storage::pg
