// RegistryClient (registry/client.h): assignments, uploads, aliases, and verified, resumable
// downloads into the local model store. Errors are common's typed HTTP errors (common/http.h):
// the http::Client throws TransportError / TimeoutError, an answer with another status is a
// StatusError (Fail), an answer that is not what the API promises a BadBodyError.
#include "registry/client.h"

#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string_view>

#include "common/files.h"
#include "common/http.h"
#include "common/sha256.h"
#include "nav/model_store.h"
#include "registry/assignment.h"
#include "registry/signing.h"

namespace erz::registry {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// Percent-encodes everything but RFC 3986's unreserved characters.
std::string QueryEscape(std::string_view s) {
  static constexpr char kHex[] = "0123456789ABCDEF";
  std::string out;
  for (const char c : s) {
    const auto u = static_cast<unsigned char>(c);
    if (std::isalnum(u) || c == '-' || c == '_' || c == '.' || c == '~') {
      out += c;
    } else {
      out += '%';
      out += kHex[u >> 4];
      out += kHex[u & 15];
    }
  }
  return out;
}

// The registry's {"detail": ...} when there is one, else the body's start.
std::string Detail(const http::ClientResponse& r) {
  try {
    const json j = json::parse(r.body);
    if (j.is_object() && j.contains("detail")) {
      return j["detail"].is_string() ? j["detail"].get<std::string>() : j["detail"].dump();
    }
  } catch (const std::exception&) {
  }
  return r.body.substr(0, 200);
}

// Throws the StatusError that ClientResponse::Expect would, with the registry's detail in the
// message ("WHAT: HTTP 409: version ... exists") rather than the raw body.
[[noreturn]] void Fail(const std::string& what, const http::ClientResponse& r) {
  throw http::StatusError(what + ": HTTP " + std::to_string(r.status) + ": " + Detail(r), r.status,
                          r.body);
}

bool Ok(const http::ClientResponse& r) { return r.status >= 200 && r.status < 300; }

std::string StringField(const json& j, const char* name, const std::string& what) {
  if (!j.is_object() || !j.contains(name) || !j[name].is_string()) {
    throw http::BadBodyError(what + ": answer lacks the string '" + name + "'");
  }
  return j[name].get<std::string>();
}

// "bytes FIRST-LAST/SIZE" -> {first, last, size}; nullopt when malformed.
struct ContentRange {
  std::uint64_t first = 0, last = 0, size = 0;
};
std::optional<ContentRange> ParseContentRange(std::string_view v) {
  constexpr std::string_view kUnit = "bytes ";
  if (!v.starts_with(kUnit)) return std::nullopt;
  v.remove_prefix(kUnit.size());
  ContentRange r;
  const auto number = [&](std::uint64_t& out, char stop) {
    const auto [end, err] = std::from_chars(v.data(), v.data() + v.size(), out);
    if (err != std::errc()) return false;
    v.remove_prefix(static_cast<std::size_t>(end - v.data()));
    if (stop == 0) return v.empty();
    if (v.empty() || v.front() != stop) return false;
    v.remove_prefix(1);
    return true;
  };
  if (!number(r.first, '-') || !number(r.last, '/') || !number(r.size, 0) || r.last < r.first) {
    return std::nullopt;
  }
  return r;
}

// The partial download file, written with pwrite at known offsets.
class PartFile {
 public:
  explicit PartFile(const fs::path& path) : path_(path) {
    fd_ = ::open(path.c_str(), O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
    if (fd_ < 0) Throw("open");
  }
  ~PartFile() {
    if (fd_ >= 0) ::close(fd_);
  }
  PartFile(const PartFile&) = delete;
  PartFile& operator=(const PartFile&) = delete;

  void Truncate(std::uint64_t size) {
    if (::ftruncate(fd_, static_cast<off_t>(size)) != 0) Throw("truncate");
  }
  void WriteAt(std::uint64_t offset, std::string_view bytes) {
    std::size_t done = 0;
    while (done < bytes.size()) {
      const ssize_t n = ::pwrite(fd_, bytes.data() + done, bytes.size() - done,
                                 static_cast<off_t>(offset + done));
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) Throw("write");
      done += static_cast<std::size_t>(n);
    }
  }
  // So that what a resumed download keeps is what was written before the interruption.
  void Sync() {
    if (::fdatasync(fd_) != 0) Throw("fdatasync");
  }
  void Close() {
    if (fd_ >= 0 && ::close(fd_) != 0) {
      fd_ = -1;
      Throw("close");
    }
    fd_ = -1;
  }

 private:
  [[noreturn]] void Throw(const char* op) const {
    throw std::runtime_error("registry client: " + std::string(op) + " " + path_.string() + ": " +
                             std::strerror(errno));
  }
  fs::path path_;
  int fd_ = -1;
};

// Feeds the first `n` bytes of `path` to `hash` (what a resumed download has already).
void UpdateFromFile(Sha256& hash, const fs::path& path, std::uint64_t n) {
  std::ifstream in(path, std::ios::binary);
  std::string buf(1 << 20, '\0');
  while (n > 0 && in) {
    in.read(buf.data(), static_cast<std::streamsize>(std::min<std::uint64_t>(n, buf.size())));
    const auto got = static_cast<std::uint64_t>(in.gcount());
    if (got == 0) break;
    hash.Update(std::string_view(buf.data(), got));
    n -= got;
  }
  if (n != 0) throw std::runtime_error("cannot read back " + path.string());
}

}  // namespace

std::string ReadRegistryToken(const std::string& token_file) {
  std::string token;
  if (!token_file.empty()) {
    try {
      token = ReadFile(token_file);
    } catch (const std::runtime_error& e) {
      // ReadFile's message is "cannot read FILE: REASON".
      throw std::runtime_error(
          "cannot read the token file " +
          std::string(e.what()).substr(std::string_view("cannot read ").size()));
    }
  } else if (const char* env = std::getenv("ERZ_REGISTRY_TOKEN")) {
    token = env;
  }
  while (!token.empty() && std::isspace(static_cast<unsigned char>(token.back()))) token.pop_back();
  return token;
}

double RolloutBucket(const std::string& alias, const std::string& robot_id) {
  const std::array<std::uint8_t, 32> digest = Sha256Bytes(alias + "/" + robot_id);
  std::uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v = (v << 8) | digest[i];
  return static_cast<double>(v % 10000) / 100.0;
}

struct RegistryClient::Impl {
  ClientOptions options;
  http::Client http;

  explicit Impl(ClientOptions o)
      : options(std::move(o)), http(options.base_url, HttpOptions(options, 0)) {}

  static http::ClientOptions HttpOptions(const ClientOptions& o, std::uint64_t upload_bytes) {
    if (!(o.timeout_s > 0) || !std::isfinite(o.timeout_s)) {
      throw std::invalid_argument("RegistryClient: timeout_s must be > 0");
    }
    if (o.download_chunk_bytes == 0 || o.download_chunk_bytes > (std::uint64_t{1} << 30)) {
      throw std::invalid_argument("RegistryClient: download_chunk_bytes must be in [1, 1 GiB]");
    }
    if (o.max_download_bytes == 0) {
      throw std::invalid_argument("RegistryClient: max_download_bytes must be >= 1");
    }
    if (o.base_url.rfind("https://", 0) == 0 && o.ca_file.empty()) {
      throw std::invalid_argument("RegistryClient: " + o.base_url +
                                  " needs ca_file (--tls-ca, the fleet CA's certificate): the "
                                  "system's trust store is not used");
    }
    http::ClientOptions h;
    h.ca_file = o.ca_file;
    const double timeout_s = o.timeout_s + static_cast<double>(upload_bytes) / 1e6;
    h.request_timeout = std::chrono::milliseconds(static_cast<std::int64_t>(timeout_s * 1000));
    h.connect_timeout = std::min(h.request_timeout, std::chrono::milliseconds(5000));
    h.max_body_bytes = MaxBodyBytes(o);
    return h;
  }

  // The most one answer may hold in memory: a chunk, or a whole file sent without Range.
  static std::size_t MaxBodyBytes(const ClientOptions& o) {
    return std::max<std::size_t>(std::size_t{32} << 20, o.download_chunk_bytes + (1u << 20));
  }

  std::map<std::string, std::string> Auth() const {
    return {{"Authorization", "Bearer " + options.token}};
  }

  std::string Where(const std::string& target) const { return options.base_url + target; }

  json GetJson(const std::string& target) {
    const http::ClientResponse r = http.Get(target);
    if (!Ok(r)) Fail("registry GET " + Where(target), r);
    try {
      return json::parse(r.body);
    } catch (const std::exception& e) {
      throw http::BadBodyError("registry GET " + Where(target) +
                               ": answer is not JSON: " + e.what());
    }
  }

  struct Downloaded {
    bool resumed = false;  // a partial file was continued
    std::string sha256;    // of the whole file
  };

  // Fetches [offset, total) of the version's weights into `part`, where offset is what the
  // partial file holds already.
  Downloaded Download(const std::string& version, const std::string& sha256, std::uint64_t total,
                      const fs::path& part,
                      const std::function<void(std::uint64_t, std::uint64_t)>& progress) {
    std::error_code ec;
    std::uint64_t offset = fs::exists(part, ec) ? fs::file_size(part, ec) : 0;
    if (ec || offset > total) offset = 0;
    Downloaded result;
    result.resumed = offset > 0;
    Sha256 hash;
    UpdateFromFile(hash, part, offset);
    PartFile file(part);
    file.Truncate(offset);
    const std::string target = "/v1/models/" + version + "/weights";
    const std::string what = "registry GET " + Where(target);
    const std::string etag = "\"" + sha256 + "\"";
    bool restarted = false;
    while (offset < total) {
      const std::uint64_t last = std::min(total, offset + options.download_chunk_bytes) - 1;
      http::ClientResponse r;
      try {
        r = http.Get(target,
                     {{"Range", "bytes=" + std::to_string(offset) + "-" + std::to_string(last)},
                      {"If-Range", etag}});
      } catch (const http::TransportError& e) {
        // A chunk always fits the body limit, so an answer over it is the whole file sent
        // without Range (a server or proxy that ignores Range, or a changed artifact): the
        // registry is there, but its answer cannot be taken, so no transport error.
        if (total > MaxBodyBytes(options) &&
            std::string_view(e.what()).find("response body exceeds") != std::string_view::npos) {
          throw http::BadBodyError(
              what + ": the answer to a Range request exceeds the client's in-memory limit of " +
              std::to_string(MaxBodyBytes(options)) +
              " bytes: the server (or a proxy) ignores Range and sends the whole " +
              std::to_string(total) + "-byte file, which can only be downloaded in ranges (" +
              e.what() + ")");
        }
        throw;
      }
      if (r.status == 206) {
        const auto range = ParseContentRange(
            r.headers.count("content-range") ? r.headers.at("content-range") : std::string());
        if (!range || range->first != offset || range->last - range->first + 1 != r.body.size() ||
            r.body.empty()) {
          throw http::BadBodyError(what + ": 206 with a Content-Range that does not match");
        }
        // Checked before writing, so the partial file never grows past the announced size.
        if (range->size != total || range->last >= total) {
          throw VerificationError("weights of " + version + ": the registry serves bytes " +
                                  std::to_string(range->first) + "-" + std::to_string(range->last) +
                                  "/" + std::to_string(range->size) + ", its listing says " +
                                  std::to_string(total) + " bytes");
        }
        file.WriteAt(offset, r.body);
        hash.Update(r.body);
        offset += r.body.size();
      } else if (r.status == 200) {
        // The Range was ignored (If-Range did not match: the artifact changed): all of it.
        if (r.body.size() != total) {
          throw VerificationError("weights of " + version + ": the registry serves " +
                                  std::to_string(r.body.size()) + " bytes, its listing says " +
                                  std::to_string(total));
        }
        file.Truncate(0);
        file.WriteAt(0, r.body);
        hash.Reset();
        hash.Update(r.body);
        offset = total;
      } else if (r.status == 416 && !restarted) {
        restarted = true;  // our partial file is longer than what is served: start over
        offset = 0;
        file.Truncate(0);
        hash.Reset();
        continue;
      } else {
        Fail(what, r);
      }
      file.Sync();
      if (progress) progress(offset, total);
    }
    file.Close();
    result.sha256 = hash.FinalHex();
    return result;
  }
};

RegistryClient::RegistryClient(ClientOptions options)
    : impl_(std::make_unique<Impl>(std::move(options))) {}
RegistryClient::~RegistryClient() = default;
RegistryClient::RegistryClient(RegistryClient&&) noexcept = default;
RegistryClient& RegistryClient::operator=(RegistryClient&&) noexcept = default;

std::optional<Assignment> RegistryClient::GetAssignment(const std::string& robot_id,
                                                        const std::string& channel) {
  const std::string target =
      "/v1/assignment?robot=" + QueryEscape(robot_id) + "&channel=" + QueryEscape(channel);
  const http::ClientResponse r = impl_->http.Get(target);
  if (r.status == 404) return std::nullopt;
  if (!Ok(r)) Fail("registry GET " + impl_->Where(target), r);
  try {
    const json j = json::parse(r.body);
    const std::string statement = j.at("statement").get<std::string>();
    Assignment a = ParseAssignmentStatement(statement);
    a.signature = j.at("signature").get<std::string>();
    return a;
  } catch (const std::exception& e) {
    throw http::BadBodyError("registry GET " + impl_->Where(target) +
                             ": bad assignment: " + e.what());
  }
}

fs::path RegistryClient::FetchVersion(
    const std::string& version, const fs::path& data_dir, const std::string& public_key_pem,
    const std::function<void(std::uint64_t, std::uint64_t)>& progress) {
  if (!nav::IsValidModelId(version)) {
    throw std::invalid_argument("FetchVersion: malformed version '" + version + "'");
  }
  const json info = impl_->GetJson("/v1/models/" + version);
  const std::string what = "version " + version + " from " + impl_->options.base_url;
  const std::string manifest_bytes = StringField(info, "manifest_json", what);
  const std::string signature = info.contains("signature") && info["signature"].is_string()
                                    ? info["signature"].get<std::string>()
                                    : "";
  if (signature.empty()) throw VerificationError(what + ": the manifest is not signed");
  if (!VerifyEd25519(public_key_pem, manifest_bytes, signature)) {
    throw VerificationError(what + ": the manifest's signature does not verify");
  }
  // From here on only signed bytes are trusted; the listing's size is a hint for the download.
  nav::ModelManifest manifest;
  try {
    manifest = nav::ModelManifest::FromJson(json::parse(manifest_bytes));
  } catch (const std::exception& e) {
    throw VerificationError(what + ": signed manifest is invalid: " + e.what());
  }
  if (manifest.id != version) {
    throw VerificationError(what + ": the signed manifest names '" + manifest.id + "'");
  }
  if (!info.contains("size_bytes") || !info["size_bytes"].is_number_unsigned()) {
    throw http::BadBodyError(what + ": answer lacks size_bytes");
  }
  const std::uint64_t total = info["size_bytes"].get<std::uint64_t>();
  // The size is unsigned: bound it before it decides how much is written to disk.
  if (total > impl_->options.max_download_bytes) {
    throw std::runtime_error(what + ": its weights are " + std::to_string(total) +
                             " bytes, more than max_download_bytes (" +
                             std::to_string(impl_->options.max_download_bytes) + ")");
  }

  nav::ModelStore store(data_dir);
  const fs::path dest = store.ModelDir(version);
  std::error_code ec;
  if (fs::exists(dest, ec)) {
    bool good = false;
    try {
      good = ReadFile(dest / "manifest.json") == manifest_bytes && store.Verify(manifest);
    } catch (const std::exception&) {
    }
    if (good) {
      std::string have;
      try {
        have = ReadFile(dest / "signature");
      } catch (const std::exception&) {
      }
      if (have != signature) WriteFileAtomic(dest / "signature", signature);
      return dest;
    }
    spdlog::warn("registry client: local copy {} does not verify; replacing it", dest.string());
    fs::remove_all(dest, ec);
    if (ec) throw std::runtime_error("cannot remove " + dest.string() + ": " + ec.message());
  }

  const fs::path partial_dir = store.root() / ".partial";
  fs::create_directories(partial_dir);
  const fs::path part = partial_dir / (manifest.weights_sha256 + ".part");
  for (int attempt = 0;; ++attempt) {
    const Impl::Downloaded got =
        impl_->Download(version, manifest.weights_sha256, total, part, progress);
    if (got.sha256 == manifest.weights_sha256) break;
    fs::remove(part, ec);
    if (!got.resumed || attempt > 0) {
      throw VerificationError(what + ": the weights' sha256 is " + got.sha256 +
                              ", the signed manifest says " + manifest.weights_sha256);
    }
    spdlog::warn("registry client: resumed download of {} did not verify; starting over", version);
  }

  const fs::path staged = store.StagingDir();
  try {
    fs::rename(part, staged / manifest.weights_file);
    WriteFileAtomic(staged / "manifest.json", manifest_bytes);
    WriteFileAtomic(staged / "signature", signature);
    return store.Publish(staged, version);
  } catch (...) {
    fs::remove_all(staged, ec);
    throw;
  }
}

std::string RegistryClient::Upload(const fs::path& model_dir) {
  const std::string manifest_bytes = ReadFile(model_dir / "manifest.json");
  nav::ModelManifest m;
  try {
    m = nav::ModelManifest::FromJson(json::parse(manifest_bytes));
  } catch (const std::exception& e) {
    throw std::invalid_argument("Upload: " + (model_dir / "manifest.json").string() + ": " +
                                e.what());
  }
  const fs::path weights = model_dir / m.weights_file;
  std::error_code ec;
  const std::uint64_t size = fs::file_size(weights, ec);
  if (ec) throw std::invalid_argument("Upload: cannot read " + weights.string());
  if (Sha256HexOfFile(weights) != m.weights_sha256) {
    throw std::invalid_argument("Upload: " + weights.string() +
                                " does not match the manifest's weights_sha256");
  }
  // Weights the registry serves already (a push run again) are not sent again.
  const http::ClientResponse have = impl_->http.Get("/v1/models/" + m.id);
  bool need_weights = true;
  if (have.status == 200) {
    try {
      need_weights = json::parse(have.body).value("sha256", "") != m.weights_sha256;
    } catch (const std::exception&) {
    }
  }
  if (need_weights) {
    http::Client upload(impl_->options.base_url, Impl::HttpOptions(impl_->options, size));
    const std::string target = "/v1/uploads/" + m.weights_sha256;
    const http::ClientResponse r =
        upload.SendFile("PUT", target, weights, "application/octet-stream", impl_->Auth());
    if (!Ok(r)) Fail("registry PUT " + impl_->Where(target), r);
  }
  const http::ClientResponse r =
      impl_->http.Send("POST", "/v1/models", manifest_bytes, "application/json", impl_->Auth());
  if (!Ok(r)) Fail("registry POST " + impl_->Where("/v1/models"), r);
  return StringField(r.JsonBody(), "version", "registry POST /v1/models");
}

json RegistryClient::SetAlias(const std::string& alias, const std::string& version,
                              double rollout_percent, const std::string& note) {
  const std::string target = "/v1/aliases/" + QueryEscape(alias);
  json body = {{"version", version}, {"rollout_percent", rollout_percent}};
  if (!note.empty()) body["note"] = note;
  const http::ClientResponse r =
      impl_->http.Send("PUT", target, body.dump(), "application/json", impl_->Auth());
  if (!Ok(r)) Fail("registry PUT " + impl_->Where(target), r);
  return r.JsonBody();
}

json RegistryClient::SetMinVersion(const std::string& alias, const std::string& version,
                                   const std::string& note) {
  const std::string target = "/v1/aliases/" + QueryEscape(alias) + "/min-version";
  json body = {{"version", version}};
  if (!note.empty()) body["note"] = note;
  const http::ClientResponse r =
      impl_->http.Send("PUT", target, body.dump(), "application/json", impl_->Auth());
  if (!Ok(r)) Fail("registry PUT " + impl_->Where(target), r);
  return r.JsonBody();
}

json RegistryClient::Get(const std::string& target) { return impl_->GetJson(target); }

}  // namespace erz::registry
