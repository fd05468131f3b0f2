// Model sync on the robot: assignment polling, verified downloads, preparation (load + smoke
// test), activation between missions, bad versions and rollback (see edge/model_sync.h).
#include "edge/model_sync.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <thread>
#include <utility>

#include "common/files.h"
#include "common/sha256.h"
#include "nav/model_store.h"
#include "registry/assignment.h"
#include "registry/client.h"
#include "registry/signing.h"

namespace erz::edge {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;

// Thrown from FetchVersion's progress callback to abandon a download when the agent stops; the
// partial file stays for the next run to resume.
struct Stopping : std::runtime_error {
  Stopping() : std::runtime_error("model sync is stopping") {}
};

bool Contains(const std::vector<std::string>& v, const std::string& x) {
  return std::find(v.begin(), v.end(), x) != v.end();
}

}  // namespace

PolicyLoader DefaultPolicyLoader() {
#if defined(ERZ_HAVE_TORCH)
  return [](const fs::path& models_dir, const std::string& version) {
    return nav::LoadLogoNavPolicy(models_dir.string(), version, /*threads=*/1);
  };
#else
  return {};
#endif
}

std::string SmokeTest(nav::WaypointPolicy& policy) {
  nav::Frame96Pixels grey;
  grey.fill(128);
  nav::PolicyInput input;
  input.frames.fill(&grey);
  input.goal_x_m = 5;
  input.goal_y_m = 0;
  input.goal_heading_rad = 0;
  std::vector<nav::Waypoint2> out;
  try {
    out = policy.Predict(input);
  } catch (const std::exception& e) {
    return std::string("inference failed: ") + e.what();
  }
  if (out.size() != 8) {
    return "inference returned " + std::to_string(out.size()) + " waypoints, expected 8";
  }
  for (std::size_t i = 0; i < out.size(); ++i) {
    const nav::Waypoint2& w = out[i];
    if (!std::isfinite(w.x_m) || !std::isfinite(w.y_m) || !std::isfinite(w.heading_rad)) {
      return "waypoint " + std::to_string(i) + " is not finite";
    }
    const double r = std::hypot(w.x_m, w.y_m);
    if (r > kSmokeMaxRangeM) {
      return "waypoint " + std::to_string(i) + " is " + std::to_string(r) + " m away (more than " +
             std::to_string(kSmokeMaxRangeM) + " m in 2.7 s)";
    }
  }
  return "";
}

struct ModelSync::Impl {
  Impl(ModelSyncOptions o, PolicyLoader l)
      : options(std::move(o)), loader(std::move(l)), store(options.models_dir) {
    for (const registry::AssignmentRefusal r : registry::kAllAssignmentRefusals) {
      stats.assignment_refusals[registry::AssignmentRefusalName(r)] = 0;
    }
  }

  ModelSyncOptions options;
  PolicyLoader loader;
  nav::ModelStore store;

  struct Prepared {
    std::string version;
    std::shared_ptr<nav::WaypointPolicy> policy;
  };

  mutable std::mutex mu;  // guards everything down to `stats`
  std::string active, previous;
  std::shared_ptr<nav::WaypointPolicy> active_policy;
  std::vector<std::string> bad;
  std::optional<Prepared> prepared;
  std::string rollback_to;                     // a version for the sync thread to prepare
  std::map<std::string, std::string> refused;  // version -> why (this run only)
  std::string issue;
  ModelSyncStatus stats;  // counters only

  std::mutex run_mu;  // guards running, wake
  std::condition_variable run_cv;
  bool running = false, wake = false, started = false;
  std::thread thread;
  std::unique_ptr<registry::RegistryClient> client;  // sync thread (or SyncOnce caller) only

  fs::path ActiveJson() const { return options.models_dir / "active.json"; }
  fs::path AssignmentJson() const { return options.models_dir / "assignment.json"; }

  // assignment.json as read at Restore() and updated by Poll() (sync thread only, after
  // Restore): the highest accepted sequence per channel, with the version it named.
  Json accepted = Json::object();

  // The highest sequence accepted on our channel (0: none yet).
  std::int64_t AcceptedSequence() const {
    const Json& c = accepted.value("channels", Json::object());
    if (!c.contains(options.channel)) return 0;
    return c[options.channel].value("sequence", std::int64_t{0});
  }

  void ReadAccepted() {
    if (!fs::exists(AssignmentJson())) return;
    try {
      Json j = Json::parse(ReadFile(AssignmentJson()));
      if (!j.is_object() || !j.value("channels", Json::object()).is_object()) {
        throw std::runtime_error("not {\"channels\": {...}}");
      }
      for (const auto& [channel, entry] : j["channels"].items()) {
        if (!entry.is_object() || !entry.contains("sequence") ||
            !entry["sequence"].is_number_integer()) {
          throw std::runtime_error("channel '" + channel + "' has no integer sequence");
        }
      }
      accepted = std::move(j);
    } catch (const std::exception& e) {
      // Written atomically, so only a damaged disk or a hand edit gets here. Starting from 0
      // reopens replays only until the next genuine assignment is accepted; refusing every
      // assignment would strand the robot on its model for good.
      const std::string why = "assignment.json is unreadable (" + std::string(e.what()) +
                              "); the replay protection starts again from sequence 0";
      SetIssue(why);
      spdlog::error("model sync: {}", why);
    }
    std::lock_guard<std::mutex> lock(mu);
    stats.assignment_sequence = AcceptedSequence();
  }

  // Records `a` as the highest accepted assignment on its channel; false (and the issue set)
  // when the file cannot be written, and then the assignment is not acted on.
  bool PersistAccepted(const registry::Assignment& a) {
    if (a.sequence <= AcceptedSequence()) return true;
    Json next = accepted;
    if (!next.contains("channels")) next["channels"] = Json::object();
    next["channels"][a.channel] = {{"sequence", a.sequence}, {"version", a.version}};
    try {
      WriteFileAtomic(AssignmentJson(), next.dump(2) + "\n");
    } catch (const std::exception& e) {
      SetIssue(std::string("cannot write assignment.json, not acting on the assignment: ") +
               e.what());
      spdlog::error("model sync: cannot write assignment.json: {}", e.what());
      return false;
    }
    accepted = std::move(next);
    std::lock_guard<std::mutex> lock(mu);
    stats.assignment_sequence = a.sequence;
    return true;
  }

  // The assignment when VerifyAssignment accepts it (and its sequence is persisted); nullopt,
  // counted and logged, when it is refused.
  std::optional<registry::Assignment> Accept(const registry::Assignment& received) {
    registry::AssignmentExpectation expect;
    expect.public_key_pem = options.public_key_pem;
    expect.robot_id = options.robot_id;
    expect.channel = options.channel;
    expect.now_unix_s = options.clock->UnixS();
    expect.max_clock_skew_s = options.max_clock_skew_s;
    expect.min_sequence = AcceptedSequence();
    registry::Assignment a;
    try {
      a = registry::VerifyAssignment({received.statement, received.signature}, expect);
    } catch (const registry::AssignmentRefusedError& e) {
      std::lock_guard<std::mutex> lock(mu);
      ++stats.assignment_refusals[registry::AssignmentRefusalName(e.reason())];
      issue = std::string(e.what()) + "; keeping " + (active.empty() ? "no model" : active);
      spdlog::error("model sync: registry {}: {}", options.registry_url, issue);
      return std::nullopt;
    }
    if (!PersistAccepted(a)) return std::nullopt;
    std::lock_guard<std::mutex> lock(mu);
    if (issue.starts_with("assignment refused")) issue.clear();  // a genuine one came since
    return a;
  }

  // Caller holds mu.
  void WriteState() {
    const Json j = {{"active", active}, {"previous", previous}, {"bad", bad}};
    try {
      WriteFileAtomic(ActiveJson(), j.dump(2) + "\n");
    } catch (const std::exception& e) {
      issue = std::string("cannot write active.json: ") + e.what();
      spdlog::error("model sync: {}", issue);
    }
  }

  void SetIssue(const std::string& text) {
    std::lock_guard<std::mutex> lock(mu);
    issue = text;
  }

  // Removes a version's files (never the active or previous one). Caller holds mu.
  void RemoveFiles(const std::string& version) {
    if (version.empty() || version == active || version == previous) return;
    if (prepared && prepared->version == version) return;
    if (!nav::IsValidModelId(version)) return;
    std::error_code ec;
    fs::remove_all(store.ModelDir(version), ec);
  }

  // Forgets the prepared version and removes its files (unless active or previous). Caller holds
  // mu.
  void DropPrepared() {
    if (!prepared) return;
    const std::string version = prepared->version;
    prepared.reset();
    RemoveFiles(version);
  }

  // Caller holds mu.
  void MarkBad(const std::string& version, const std::string& reason) {
    if (!Contains(bad, version)) bad.push_back(version);
    if (prepared && prepared->version == version) prepared.reset();
    if (rollback_to == version) rollback_to.clear();
    issue = "model " + version + " marked bad: " + reason;
    spdlog::error("model sync: {}", issue);
    RemoveFiles(version);
  }

  // "" when the files of `version` verify: manifest, weights sha256 and, with a public key, the
  // signature over the manifest's bytes (a missing signature file then fails).
  std::string VerifyOnDisk(const std::string& version) const {
    try {
      const nav::ModelManifest m = store.Read(version);
      if (!store.Verify(m)) return "its weights do not match the manifest's sha256";
      const fs::path dir = store.ModelDir(version);
      if (!options.public_key_pem.empty()) {
        if (!fs::exists(dir / "signature")) return "its manifest has no signature file";
        const std::string manifest = ReadFile(dir / "manifest.json");
        std::string signature = ReadFile(dir / "signature");
        while (!signature.empty() && std::isspace(static_cast<unsigned char>(signature.back()))) {
          signature.pop_back();
        }
        if (!registry::VerifyEd25519(options.public_key_pem, manifest, signature)) {
          return "its manifest's signature does not verify";
        }
      }
      return "";
    } catch (const std::exception& e) {
      return e.what();
    }
  }

  struct Loaded {
    std::shared_ptr<nav::WaypointPolicy> policy;  // null: failed, see error
    std::string error;
    bool model_fault = false;  // the version itself is at fault (load or smoke test failed)
  };

  // Load and smoke test; touches no shared state.
  Loaded Load(const std::string& version) const {
    Loaded r;
    if (!loader) {
      r.error = "this build has no libtorch, so LogoNav version " + version +
                " cannot run; missions drive with the GPS fallback";
      return r;
    }
    std::unique_ptr<nav::WaypointPolicy> policy;
    try {
      policy = loader(options.models_dir, version);
      if (!policy) throw std::runtime_error("the loader returned no policy");
    } catch (const std::exception& e) {
      r.error = std::string("loading failed: ") + e.what();
      r.model_fault = true;
      return r;
    }
    const double t0_s = options.clock->SteadyS();
    const std::string smoke = SmokeTest(*policy);
    const double ms = (options.clock->SteadyS() - t0_s) * 1000;
    if (!smoke.empty()) {
      r.error = "smoke test failed: " + smoke;
      r.model_fault = true;
      return r;
    }
    spdlog::info("model sync: {} loaded, smoke test passed ({:.0f} ms)", version, ms);
    r.policy = std::move(policy);
    return r;
  }

  void Restore() {
    ReadAccepted();
    std::string file_active, file_previous;
    std::vector<std::string> file_bad;
    if (fs::exists(ActiveJson())) {
      try {
        const Json j = Json::parse(ReadFile(ActiveJson()));
        file_active = j.value("active", std::string());
        file_previous = j.value("previous", std::string());
        for (const auto& b : j.value("bad", Json::array()))
          file_bad.push_back(b.get<std::string>());
      } catch (const std::exception& e) {
        const std::string why =
            std::string("active.json is unreadable (") + e.what() + "); starting without a model";
        SetIssue(why);
        spdlog::error("model sync: {}", why);
        return;
      }
    }
    {
      std::lock_guard<std::mutex> lock(mu);
      bad = file_bad;
    }
    bool changed = false;
    for (const std::string& candidate : {file_active, file_previous}) {
      if (candidate.empty() || Contains(file_bad, candidate)) continue;
      const std::string why = VerifyOnDisk(candidate);
      if (!why.empty()) {
        const std::string text =
            "model " + candidate + " named by active.json does not verify: " + why;
        SetIssue(text);
        spdlog::error("model sync: {}", text);
        continue;
      }
      Loaded l = Load(candidate);
      std::lock_guard<std::mutex> lock(mu);
      if (l.policy) {
        active = candidate;
        active_policy = std::move(l.policy);
        previous = candidate == file_active ? file_previous : "";
        changed = changed || candidate != file_active;
        if (candidate == file_active) issue.clear();  // else say why the active one was not
        spdlog::info("model sync: restored {} (previous: {})", active,
                     previous.empty() ? "none" : previous);
        break;
      }
      if (!l.model_fault) {  // no libtorch: keep active.json as it is
        issue = l.error;
        spdlog::warn("model sync: {}", issue);
        return;
      }
      MarkBad(candidate, l.error);
      ++stats.rollbacks;
      changed = true;
    }
    std::lock_guard<std::mutex> lock(mu);
    if (changed) WriteState();
  }

  void PrepareRollback() {
    std::string target;
    {
      std::lock_guard<std::mutex> lock(mu);
      target = std::exchange(rollback_to, std::string());
    }
    if (target.empty()) return;
    const std::string why = VerifyOnDisk(target);
    if (!why.empty()) {
      SetIssue("cannot roll back to " + target + ": " + why);
      return;
    }
    Loaded l = Load(target);
    std::lock_guard<std::mutex> lock(mu);
    if (l.policy) {
      if (active.empty() && !prepared) prepared = Prepared{target, std::move(l.policy)};
    } else if (l.model_fault) {
      MarkBad(target, l.error);
    } else {
      issue = l.error;
    }
  }

  void Poll() {
    if (options.registry_url.empty()) return;
    std::optional<registry::Assignment> a;
    try {
      if (!client) {
        registry::ClientOptions co;
        co.base_url = options.registry_url;
        co.ca_file = options.registry_ca_file;
        co.timeout_s = options.registry_timeout_s;
        client = std::make_unique<registry::RegistryClient>(co);
      }
      a = client->GetAssignment(options.robot_id, options.channel);
      std::lock_guard<std::mutex> lock(mu);
      ++stats.polls;
    } catch (const std::exception& e) {
      SetIssue("registry " + options.registry_url + ": " + e.what());
      spdlog::warn("model sync: {}", e.what());
      return;
    }
    if (!a) return;
    a = Accept(*a);
    if (!a || a->version.empty()) return;
    const std::string v = a->version;
    {
      std::lock_guard<std::mutex> lock(mu);
      if (v == active) {
        DropPrepared();  // the assignment went back to what runs
        return;
      }
      if (Contains(bad, v) || refused.count(v) != 0) return;
      if (prepared && prepared->version == v) return;
    }
    spdlog::info("model sync: {} is assigned on channel '{}'; fetching", v, options.channel);
    try {
      client->FetchVersion(v, options.models_dir, options.public_key_pem,
                           [this](std::uint64_t, std::uint64_t) {
                             std::lock_guard<std::mutex> lock(run_mu);
                             if (started && !running) throw Stopping();
                           });
    } catch (const registry::VerificationError& e) {
      std::lock_guard<std::mutex> lock(mu);
      refused[v] = e.what();
      ++stats.refused;
      issue = "refused model " + v + ": " + e.what();
      spdlog::error("model sync: {}", issue);
      return;
    } catch (const Stopping&) {
      return;
    } catch (const std::exception& e) {
      SetIssue("downloading model " + v + ": " + e.what());
      spdlog::warn("model sync: downloading model {}: {}", v, e.what());
      return;  // resumed at the next poll
    }
    {
      std::lock_guard<std::mutex> lock(mu);
      ++stats.downloads;
    }
    std::string why = VerifyOnDisk(v);
    if (why.empty()) {
      try {
        const std::string manifest = ReadFile(store.ModelDir(v) / "manifest.json");
        if (Sha256Hex(manifest) != a->manifest_sha256) {
          why = "its manifest is not the one the signed assignment names (sha256 " +
                Sha256Hex(manifest) + ", assigned " + a->manifest_sha256 + ")";
        }
      } catch (const std::exception& e) {
        why = e.what();
      }
    }
    if (!why.empty()) {
      std::lock_guard<std::mutex> lock(mu);
      refused[v] = why;
      ++stats.refused;
      issue = "refused model " + v + ": " + why;
      spdlog::error("model sync: {}", issue);
      RemoveFiles(v);
      return;
    }
    Loaded l = Load(v);
    std::lock_guard<std::mutex> lock(mu);
    if (l.policy) {
      DropPrepared();  // superseded by v
      prepared = Prepared{v, std::move(l.policy)};
      issue.clear();
      spdlog::info("model sync: {} is ready; it takes over between missions", v);
    } else if (l.model_fault) {
      MarkBad(v, l.error);
      WriteState();
    } else {
      issue = l.error;
      spdlog::warn("model sync: {}", issue);
    }
  }

  void SyncOnce() {
    PrepareRollback();
    Poll();
  }

  // Polls every sync_interval_s on options.clock (from the start of one poll to the next; at
  // once when a poll took longer): the wait is cut into slices of at most kLoopSliceS of real
  // time, so that a clock moved by hand (tests) is seen within one.
  static constexpr double kLoopSliceS = 0.05;
  void Loop() {
    while (true) {
      const double next_poll_s = options.clock->SteadyS() + options.sync_interval_s;
      SyncOnce();
      std::unique_lock<std::mutex> lock(run_mu);
      while (true) {
        const double left_s = next_poll_s - options.clock->SteadyS();
        if (left_s <= 0) break;
        const auto slice = std::chrono::duration<double>(std::min(left_s, kLoopSliceS));
        if (run_cv.wait_for(lock, slice, [&] {
              if (!running || wake) return true;
              std::lock_guard<std::mutex> state_lock(mu);
              return !rollback_to.empty();
            })) {
          break;
        }
      }
      wake = false;
      if (!running) return;
    }
  }
};

ModelSync::ModelSync(ModelSyncOptions options, PolicyLoader loader) {
  if (options.robot_id.empty()) throw std::invalid_argument("model sync: robot_id is required");
  if (options.models_dir.empty()) {
    throw std::invalid_argument("model sync: --models directory is required");
  }
  if (!options.registry_url.empty() && options.public_key_pem.empty()) {
    throw std::invalid_argument(
        "model sync: --registry needs --registry-key (the registry's public key PEM file)");
  }
  if (options.channel.empty()) throw std::invalid_argument("model sync: --channel is empty");
  if (!(options.sync_interval_s > 0) || !std::isfinite(options.sync_interval_s)) {
    throw std::invalid_argument("model sync: --sync-interval-s must be positive");
  }
  if (!options.clock) throw std::invalid_argument("model sync: the clock is null");
  if (!(options.max_clock_skew_s >= 0) || !std::isfinite(options.max_clock_skew_s)) {
    throw std::invalid_argument("model sync: the clock skew tolerance must be >= 0");
  }
  if (!(options.registry_timeout_s > 0)) {
    throw std::invalid_argument("model sync: the registry timeout must be positive");
  }
  std::error_code ec;
  fs::create_directories(options.models_dir, ec);
  if (ec) {
    throw std::invalid_argument("model sync: cannot create --models " +
                                options.models_dir.string() + ": " + ec.message());
  }
  impl_ = std::make_unique<Impl>(std::move(options), std::move(loader));
}

ModelSync::~ModelSync() { Stop(); }

void ModelSync::Restore() { impl_->Restore(); }

void ModelSync::Start() {
  {
    std::lock_guard<std::mutex> lock(impl_->run_mu);
    if (impl_->started) throw std::logic_error("ModelSync::Start called twice");
  }
  impl_->Restore();
  std::lock_guard<std::mutex> lock(impl_->run_mu);
  impl_->started = true;
  impl_->running = true;
  impl_->thread = std::thread([p = impl_.get()] { p->Loop(); });
}

void ModelSync::Stop() {
  {
    std::lock_guard<std::mutex> lock(impl_->run_mu);
    impl_->running = false;
  }
  impl_->run_cv.notify_all();
  if (impl_->thread.joinable()) impl_->thread.join();
}

void ModelSync::Wake() {
  {
    std::lock_guard<std::mutex> lock(impl_->run_mu);
    impl_->wake = true;
  }
  impl_->run_cv.notify_all();
}

void ModelSync::SyncOnce() { impl_->SyncOnce(); }

bool ModelSync::ApplyPending() {
  Impl& s = *impl_;
  std::lock_guard<std::mutex> lock(s.mu);
  if (!s.prepared) return false;
  Impl::Prepared p = std::move(*s.prepared);
  s.prepared.reset();
  const std::string old_active = s.active;
  const std::string old_previous = s.previous;
  s.active = p.version;
  s.active_policy = std::move(p.policy);
  if (!old_active.empty() && old_active != s.active && !Contains(s.bad, old_active)) {
    s.previous = old_active;
  } else if (s.previous == s.active) {
    s.previous.clear();  // a rollback to the previous version
  }
  if (old_previous != s.previous) s.RemoveFiles(old_previous);
  ++s.stats.activations;
  s.WriteState();
  spdlog::info("model sync: {} is active (previous: {})", s.active,
               s.previous.empty() ? "none" : s.previous);
  return true;
}

bool ModelSync::has_pending() const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  return impl_->prepared.has_value();
}

std::shared_ptr<nav::WaypointPolicy> ModelSync::policy() const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  return impl_->active_policy;
}

std::string ModelSync::active_version() const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  return impl_->active;
}

void ModelSync::ReportFailure(const std::string& version, const std::string& reason) {
  Impl& s = *impl_;
  {
    std::lock_guard<std::mutex> lock(s.mu);
    if (version.empty()) return;
    const bool was_active = version == s.active;
    if (was_active) {
      s.active.clear();
      s.active_policy.reset();
      ++s.stats.rollbacks;
      if (!s.previous.empty() && !Contains(s.bad, s.previous)) s.rollback_to = s.previous;
    }
    s.MarkBad(version, reason);
    s.WriteState();
    if (was_active) {
      spdlog::warn("model sync: rolling back to {}",
                   s.rollback_to.empty() ? "the GPS fallback" : s.rollback_to);
    }
  }
  Wake();  // the sync thread prepares the rollback
}

ModelSyncStatus ModelSync::status() const {
  const Impl& s = *impl_;
  std::lock_guard<std::mutex> lock(s.mu);
  ModelSyncStatus out = s.stats;
  out.active = s.active;
  out.previous = s.previous;
  out.pending = s.prepared ? s.prepared->version : "";
  out.bad = s.bad;
  out.issue = s.issue;
  return out;
}

const ModelSyncOptions& ModelSync::options() const { return impl_->options; }

}  // namespace erz::edge
