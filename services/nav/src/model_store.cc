// The model store (model_store.h): erz_nav_core, built with or without libtorch.
#include "nav/model_store.h"

#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <random>
#include <stdexcept>

#include "common/clock.h"
#include "common/files.h"
#include "common/sha256.h"

namespace erz::nav {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

void CheckId(const std::string& id, const char* what) {
  if (!IsValidModelId(id)) {
    throw std::invalid_argument(std::string(what) + ": malformed model id '" + id +
                                "' (expected 1-128 of [a-z0-9-])");
  }
}

// A 16-hex-digit random suffix for temp names (unique enough across processes and threads).
std::string RandomSuffix() {
  thread_local std::mt19937_64 rng{std::random_device{}() ^
                                   (static_cast<std::uint64_t>(::getpid()) << 32)};
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(rng()));
  return buf;
}

// Field access for FromJson: every error names the field.
const json& Field(const json& j, const char* name) {
  const auto it = j.find(name);
  if (it == j.end())
    throw std::invalid_argument(std::string("manifest: missing field '") + name + "'");
  return *it;
}
std::string StringField(const json& j, const char* name) {
  const json& v = Field(j, name);
  if (!v.is_string()) {
    throw std::invalid_argument(std::string("manifest: field '") + name + "' must be a string");
  }
  return v.get<std::string>();
}
json ObjectField(const json& j, const char* name) {
  const json& v = Field(j, name);
  if (!v.is_object()) {
    throw std::invalid_argument(std::string("manifest: field '") + name + "' must be an object");
  }
  return v;
}

}  // namespace

bool IsValidModelId(std::string_view id) {
  if (id.empty() || id.size() > 128) return false;
  return std::all_of(id.begin(), id.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '-';
  });
}

// ---- ModelManifest ----

json ModelManifest::ToJson() const {
  return {{"format", kFormat},
          {"id", id},
          {"kind", kind},
          {"size", size},
          {"architecture", architecture.is_null() ? json::object() : architecture},
          {"normalization", normalization.is_null() ? json::object() : normalization},
          {"training", training.is_null() ? json::object() : training},
          {"lineage", lineage.is_null() ? json::object() : lineage},
          {"metrics", metrics.is_null() ? json::object() : metrics},
          {"weights_file", weights_file},
          {"weights_sha256", weights_sha256},
          {"created_unix_s", created_unix_s}};
}

ModelManifest ModelManifest::FromJson(const json& j) {
  if (!j.is_object()) throw std::invalid_argument("manifest: not a JSON object");
  const json& format = Field(j, "format");
  if (!format.is_number_integer() || format.get<int>() != kFormat) {
    throw std::invalid_argument("manifest: field 'format' must be " + std::to_string(kFormat));
  }
  ModelManifest m;
  m.id = StringField(j, "id");
  if (!IsValidModelId(m.id)) {
    throw std::invalid_argument("manifest: field 'id' is malformed: '" + m.id + "'");
  }
  m.kind = StringField(j, "kind");
  if (m.kind != "mbra" && m.kind != "logonav") {
    throw std::invalid_argument("manifest: field 'kind' must be mbra or logonav, not '" + m.kind +
                                "'");
  }
  m.size = StringField(j, "size");
  if (m.size != "small" && m.size != "paper") {
    throw std::invalid_argument("manifest: field 'size' must be small or paper, not '" + m.size +
                                "'");
  }
  m.architecture = ObjectField(j, "architecture");
  m.normalization = ObjectField(j, "normalization");
  m.training = ObjectField(j, "training");
  m.lineage = ObjectField(j, "lineage");
  m.metrics = ObjectField(j, "metrics");
  m.weights_file = StringField(j, "weights_file");
  // A plain file name inside the model directory, nothing that walks out of it.
  if (m.weights_file.empty() || m.weights_file.find('/') != std::string::npos ||
      m.weights_file == "." || m.weights_file == "..") {
    throw std::invalid_argument("manifest: field 'weights_file' must be a plain file name");
  }
  m.weights_sha256 = StringField(j, "weights_sha256");
  if (!IsSha256Hex(m.weights_sha256)) {
    throw std::invalid_argument("manifest: field 'weights_sha256' is not 64 lowercase hex digits");
  }
  const json& created = Field(j, "created_unix_s");
  if (!created.is_number() || !std::isfinite(created.get<double>())) {
    throw std::invalid_argument("manifest: field 'created_unix_s' must be a finite number");
  }
  m.created_unix_s = created.get<double>();
  return m;
}

// ---- ModelStore ----

ModelStore::ModelStore(fs::path data_dir) : root_(std::move(data_dir) / "models") {}

fs::path ModelStore::ModelDir(const std::string& id) const {
  CheckId(id, "ModelStore::ModelDir");
  return root_ / id;
}

std::vector<ModelManifest> ModelStore::List() const {
  std::vector<ModelManifest> out;
  std::error_code ec;
  for (fs::directory_iterator it(root_, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (!IsValidModelId(name) || !it->is_directory()) continue;  // .tmp-*, .work, strays
    try {
      out.push_back(Read(name));
    } catch (const std::exception& e) {
      spdlog::debug("ModelStore::List: skipping {}: {}", it->path().string(), e.what());
    }
  }
  std::sort(out.begin(), out.end(), [](const ModelManifest& a, const ModelManifest& b) {
    if (a.created_unix_s != b.created_unix_s) return a.created_unix_s > b.created_unix_s;
    return a.id < b.id;
  });
  return out;
}

ModelManifest ModelStore::Read(const std::string& id) const {
  CheckId(id, "ModelStore::Read");
  const fs::path path = root_ / id / "manifest.json";
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) {
    throw std::out_of_range("model '" + id + "' not found in " + root_.string());
  }
  json j;
  try {
    j = json::parse(ReadFile(path));
  } catch (const std::exception& e) {
    throw std::invalid_argument("model '" + id + "': manifest.json: " + e.what());
  }
  ModelManifest m;
  try {
    m = ModelManifest::FromJson(j);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument("model '" + id + "': " + e.what());
  }
  if (m.id != id) {
    throw std::invalid_argument("model '" + id + "': manifest names another id '" + m.id + "'");
  }
  return m;
}

bool ModelStore::Verify(const ModelManifest& manifest) const {
  if (!IsValidModelId(manifest.id)) return false;
  const fs::path path = root_ / manifest.id / manifest.weights_file;
  try {
    return Sha256HexOfFile(path) == manifest.weights_sha256;
  } catch (const std::exception&) {
    return false;
  }
}

std::optional<ModelManifest> ModelStore::Newest(const std::string& kind,
                                                const std::string& size) const {
  for (ModelManifest& m : List()) {
    if (m.kind == kind && (size.empty() || m.size == size)) return std::move(m);
  }
  return std::nullopt;
}

fs::path ModelStore::Publish(const fs::path& staged_dir, const std::string& id) {
  CheckId(id, "ModelStore::Publish");
  std::error_code ec;
  const fs::path staged = fs::weakly_canonical(staged_dir, ec);
  const fs::path root = fs::weakly_canonical(root_, ec);
  if (staged.parent_path() != root || !staged.filename().string().starts_with(".tmp-")) {
    throw std::invalid_argument("ModelStore::Publish: " + staged_dir.string() +
                                " is not a staging directory of " + root_.string());
  }
  ModelManifest m;
  try {
    m = ModelManifest::FromJson(json::parse(ReadFile(staged / "manifest.json")));
  } catch (const std::exception& e) {
    throw std::invalid_argument("ModelStore::Publish(" + id + "): staged manifest: " + e.what());
  }
  if (m.id != id) {
    throw std::invalid_argument("ModelStore::Publish(" + id + "): staged manifest names '" + m.id +
                                "'");
  }
  if (!fs::is_regular_file(staged / m.weights_file, ec)) {
    throw std::invalid_argument("ModelStore::Publish(" + id + "): no " + m.weights_file + " in " +
                                staged.string());
  }
  const fs::path dest = root_ / id;
  // rename(2) of a directory onto an existing non-empty one fails (ENOTEMPTY/EEXIST): the first
  // publisher wins, and the id is content-addressed, so the loser's copy is the same model.
  if (::rename(staged.c_str(), dest.c_str()) != 0) {
    const int err = errno;
    if (err == ENOTEMPTY || err == EEXIST) {
      fs::remove_all(staged, ec);
      return dest;
    }
    throw std::runtime_error("ModelStore::Publish(" + id + "): rename " + staged.string() + " -> " +
                             dest.string() + ": " + std::strerror(err));
  }
  try {
    FsyncDirectory(root_);
  } catch (const std::runtime_error&) {
    // Best effort: the rename is what makes the publication atomic.
  }
  return dest;
}

fs::path ModelStore::StagingDir() const {
  fs::create_directories(root_);
  for (int attempt = 0;; ++attempt) {
    const fs::path dir = root_ / (".tmp-" + RandomSuffix());
    if (fs::create_directory(dir)) return dir;
    if (attempt > 100) throw std::runtime_error("ModelStore::StagingDir: cannot create one");
  }
}

fs::path ModelStore::WorkDir(const std::string& run_key) const {
  if (!IsValidModelId(run_key)) {
    throw std::invalid_argument("ModelStore::WorkDir: malformed run key '" + run_key + "'");
  }
  const fs::path dir = root_ / ".work" / run_key;
  fs::create_directories(dir);
  return dir;
}

}  // namespace erz::nav
