// The model store (model_store.h) and the torch-free parts of learning.h (TrainRequest's JSON,
// MbraStage): this file is erz_nav_core, built with or without libtorch, so the worker and
// fleetctl can parse requests and list models everywhere.
#include "nav/model_store.h"

#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <fstream>
#include <random>
#include <sstream>
#include <stdexcept>

#include "common/clock.h"
#include "nav/learning.h"
#include "storage/blob_store.h"
#include "storage/errors.h"

namespace erz::nav {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

std::string ErrnoText() { return std::strerror(errno); }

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

std::string ReadFile(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot open " + path.string());
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

void FsyncDir(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return;  // best effort: the rename itself is what makes it atomic
  ::fsync(fd);
  ::close(fd);
}

}  // namespace

bool IsValidModelId(std::string_view id) {
  if (id.empty() || id.size() > 128) return false;
  return std::all_of(id.begin(), id.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '-';
  });
}

void WriteFileAtomic(const fs::path& path, std::string_view bytes) {
  const fs::path tmp =
      path.parent_path() / ("." + path.filename().string() + ".tmp-" + RandomSuffix());
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd < 0)
    throw std::runtime_error("WriteFileAtomic: create " + tmp.string() + ": " + ErrnoText());
  const char* p = bytes.data();
  std::size_t left = bytes.size();
  std::string error;
  while (left > 0 && error.empty()) {
    const ssize_t n = ::write(fd, p, left);
    if (n < 0) {
      if (errno == EINTR) continue;
      error = "write: " + ErrnoText();
    } else {
      p += n;
      left -= static_cast<std::size_t>(n);
    }
  }
  if (error.empty() && ::fsync(fd) != 0) error = "fsync: " + ErrnoText();
  if (::close(fd) != 0 && error.empty()) error = "close: " + ErrnoText();
  if (error.empty() && ::rename(tmp.c_str(), path.c_str()) != 0) error = "rename: " + ErrnoText();
  if (!error.empty()) {
    std::error_code ec;
    fs::remove(tmp, ec);
    throw std::runtime_error("WriteFileAtomic(" + path.string() + "): " + error);
  }
  FsyncDir(path.parent_path());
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
  if (!storage::IsSha256Hex(m.weights_sha256)) {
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
    return storage::Sha256HexOfFile(path) == manifest.weights_sha256;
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
  FsyncDir(root_);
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

// ---- learning.h: the torch-free parts ----

std::string MbraStage(const std::string& model_id) {
  CheckId(model_id, "MbraStage");
  return "mbra/" + model_id;
}

json TrainRequest::ToJson() const {
  return {{"kind", kind},
          {"size", size},
          {"labels", labels},
          {"mbra_model", mbra_model},
          {"episodes", episodes},
          {"max_minutes", max_minutes},
          {"max_steps", max_steps},
          {"batch_size", batch_size},
          {"lr", lr},
          {"seed", seed},
          {"validation_fraction", validation_fraction},
          {"checkpoint_every", checkpoint_every},
          {"device", device},
          {"depth", depth},
          {"threads", threads},
          {"max_linear_mps", max_linear_mps},
          {"max_angular_rps", max_angular_rps},
          {"ema", ema},
          {"turn_oversample", turn_oversample},
          {"mirror", mirror},
          {"relabel_context", relabel_context}};
}

TrainRequest TrainRequest::FromJson(const json& j) {
  if (!j.is_object()) throw std::invalid_argument("train request: not a JSON object");
  TrainRequest r;
  const auto bad = [](const std::string& key, const char* want) {
    return std::invalid_argument("train request: field '" + key + "' must be " + want);
  };
  for (const auto& [key, v] : j.items()) {
    if (key == "kind" || key == "size" || key == "labels" || key == "mbra_model" ||
        key == "device" || key == "depth") {
      if (!v.is_string()) throw bad(key, "a string");
      std::string& dst = key == "kind"     ? r.kind
                         : key == "size"   ? r.size
                         : key == "labels" ? r.labels
                         : key == "device" ? r.device
                         : key == "depth"  ? r.depth
                                           : r.mbra_model;
      dst = v.get<std::string>();
    } else if (key == "episodes") {
      if (!v.is_array()) throw bad(key, "an array of episode ids");
      r.episodes.clear();
      for (const json& e : v) {
        if (!e.is_string() || e.get<std::string>().empty()) {
          throw bad(key, "an array of non-empty episode ids");
        }
        r.episodes.push_back(e.get<std::string>());
      }
    } else if (key == "max_minutes" || key == "lr" || key == "validation_fraction" ||
               key == "max_linear_mps" || key == "max_angular_rps" || key == "ema" ||
               key == "turn_oversample" || key == "mirror" || key == "relabel_context") {
      if (!v.is_number()) throw bad(key, "a number");
      (key == "max_minutes"       ? r.max_minutes
       : key == "lr"              ? r.lr
       : key == "max_linear_mps"  ? r.max_linear_mps
       : key == "max_angular_rps" ? r.max_angular_rps
       : key == "ema"             ? r.ema
       : key == "turn_oversample" ? r.turn_oversample
       : key == "mirror"          ? r.mirror
       : key == "relabel_context" ? r.relabel_context
                                  : r.validation_fraction) = v.get<double>();
    } else if (key == "max_steps") {
      if (!v.is_number_integer()) throw bad(key, "an integer");
      r.max_steps = v.get<std::int64_t>();
    } else if (key == "seed") {
      // A signed JSON integer (from an int) counts too, when it is not negative.
      if (!v.is_number_integer() || (!v.is_number_unsigned() && v.get<std::int64_t>() < 0)) {
        throw bad(key, "a non-negative integer");
      }
      r.seed = v.get<std::uint64_t>();
    } else if (key == "batch_size" || key == "checkpoint_every" || key == "threads") {
      if (!v.is_number_integer()) throw bad(key, "an integer");
      const std::int64_t x = v.get<std::int64_t>();
      if (x < -1000000000 || x > 1000000000) throw bad(key, "a reasonable integer");
      (key == "batch_size" ? r.batch_size
       : key == "threads"  ? r.threads
                           : r.checkpoint_every) = static_cast<int>(x);
    } else {
      throw std::invalid_argument("train request: unknown field '" + key + "'");
    }
  }
  r.Validate();
  return r;
}

void TrainRequest::Validate() const {
  const auto bad = [](const std::string& field, const std::string& why) {
    return std::invalid_argument("train request: " + field + " " + why);
  };
  if (kind != "mbra" && kind != "logonav")
    throw bad("kind", "must be mbra or logonav: '" + kind + "'");
  if (size != "small" && size != "paper")
    throw bad("size", "must be small or paper: '" + size + "'");
  if (kind == "logonav" && labels != "raw" && labels != "ekf" && labels != "ekf_paper" &&
      labels != "mbra") {
    throw bad("labels", "must be raw, ekf, ekf_paper or mbra: '" + labels + "'");
  }
  if (!mbra_model.empty() && !IsValidModelId(mbra_model)) {
    throw bad("mbra_model", "is not a model id: '" + mbra_model + "'");
  }
  for (const std::string& e : episodes) {
    if (e.empty()) throw bad("episodes", "must not contain an empty id");
  }
  if (!std::isfinite(max_minutes) || max_minutes < 0) throw bad("max_minutes", "must be >= 0");
  if (max_steps < 0) throw bad("max_steps", "must be >= 0");
  if (batch_size < 0 || batch_size > 4096) throw bad("batch_size", "must be in [0, 4096]");
  if (!std::isfinite(lr) || lr < 0) throw bad("lr", "must be >= 0");
  if (!std::isfinite(validation_fraction) || validation_fraction < 0 || validation_fraction >= 1) {
    throw bad("validation_fraction", "must be in [0, 1)");
  }
  if (checkpoint_every < 1) throw bad("checkpoint_every", "must be >= 1");
  if (device != "auto" && device != "cpu" && device != "cuda") {
    throw bad("device", "must be auto, cpu or cuda: '" + device + "'");
  }
  if (threads < 0 || threads > 256) throw bad("threads", "must be in [0, 256]");
  if (!std::isfinite(max_linear_mps) || max_linear_mps < 0 || max_linear_mps > 5) {
    throw bad("max_linear_mps", "must be in [0, 5] (0: the embodiment's)");
  }
  if (!std::isfinite(max_angular_rps) || max_angular_rps < 0 || max_angular_rps > 10) {
    throw bad("max_angular_rps", "must be in [0, 10] (0: the embodiment's)");
  }
  if (!(ema >= 0 && ema < 1)) throw bad("ema", "must be in [0, 1) (0: off)");
  for (const auto& [name, p] : {std::pair<const char*, double>{"turn_oversample", turn_oversample},
                                {"mirror", mirror},
                                {"relabel_context", relabel_context}}) {
    if (!(p >= 0 && p <= 1)) throw bad(name, "must be a probability in [0, 1]");
  }
  if (size == "paper" && kind == "mbra" && (max_linear_mps > 0 || max_angular_rps > 0) &&
      (max_linear_mps != 0.5 || max_angular_rps != 1.0)) {
    throw bad("max_linear_mps", "is the release's 0.5 / 1.0 for paper (its weights mean that range)");
  }
  if (depth != "none" && depth != "sim") throw bad("depth", "must be none or sim: '" + depth + "'");
}

}  // namespace erz::nav
