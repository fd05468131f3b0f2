// Model sync on the robot: which LogoNav version the edge agent drives with, where it comes from
// (the registry, services/registry), and when a new one may take over.
//
// On disk (DIR = ModelSyncOptions::models_dir):
//   DIR/models/<version>/{weights.pt, manifest.json, signature}   nav/model_store.h layout, as
//                           RegistryClient::FetchVersion publishes it (resumable, signed, sha256)
//   DIR/active.json         {"active": V|"", "previous": V|"", "bad": [V, ...]}, written with
//                           WriteFileAtomic (common/files.h), so a crash leaves the old file
//                           or the new one
//   DIR/assignment.json     {"channels": {CHANNEL: {"sequence": N, "version": V}}}: the highest
//                           assignment sequence accepted per channel (WriteFileAtomic), so a
//                           restart does not reopen the door to an old, replayed assignment
//
// Life of a version:
//   1. The sync thread asks the registry for this robot's assignment on `channel` every
//      sync_interval_s (on options.clock), and at once after Wake() (the agent calls it on a
//      ModelRelease sample for "*" or this robot). The assignment is a signed, expiring
//      statement (registry/assignment.h); it is acted on only when VerifyAssignment accepts it:
//      the registry's signature, this robot and channel, not expired (clock skew tolerance
//      max_clock_skew_s), a sequence not below the highest accepted on this channel (persisted
//      in assignment.json before anything is done), and a version not below the channel's
//      minimum. A refused assignment is logged, counted (status().assignment_refusals, by
//      reason) and reported as the issue; the robot keeps what it runs. An assigned version
//      that is not active, not bad and not already prepared is downloaded with FetchVersion,
//      and its manifest must hash to the assignment's manifest_sha256; a download the client
//      refuses (signature, sha256) is not retried until the agent restarts and nothing of it
//      is kept.
//   2. Prepared: loaded with the PolicyLoader and smoke-tested (SmokeTest) in the sync thread.
//      A load error or a failed smoke test marks the version bad: it is never activated again
//      (also after a restart: "bad" in active.json), and its files are removed.
//   3. Activated by ApplyPending(), which the agent calls only while no mission is underway: a
//      pointer swap (the running mission keeps the policy it started with), then active.json
//      names it as active and the one it replaced as previous. Only active and previous stay on
//      disk.
//   4. ReportFailure(version) (a mission failed with MissionRunner::model_failed()) marks the
//      version bad and rolls back: at once to no model (the GPS fallback), then, once the sync
//      thread has loaded and smoke-tested the previous version, to that one (ApplyPending again).
//   On Start(), what active.json names is restored (manifest, sha256 of the weights and, with a
//   public key, the signature; then load and smoke test) before Start() returns; if it does not
//   verify, the previous version is tried, then none.
// Without a PolicyLoader (builds without libtorch) versions are still downloaded and verified,
// but nothing is activated; issue() says why, and missions drive with the GPS fallback.
//
// Thread safety: every public method may be called from any thread. The policy a caller gets
// from policy() must be used by one thread at a time (torch's rule); ModelSync itself touches a
// policy only before it is handed out (smoke test).
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "common/clock.h"
#include "nav/policy.h"

namespace erz::edge {

struct ModelSyncOptions {
  std::string robot_id;        // required: the registry's rollout bucket is per robot
  std::string registry_url;    // "" : no registry; only what active.json names is used
  std::string public_key_pem;  // the registry's Ed25519 public key (PEM text); required with
                               // registry_url
  // The PEM CA certificate an https:// registry_url's certificate must chain to (required
  // then; RegistryClient refuses https:// without it).
  std::filesystem::path registry_ca_file;
  std::string channel = "stable";
  std::filesystem::path models_dir;  // required (DIR above)
  double sync_interval_s = 30;       // between assignment polls (on `clock`)
  double registry_timeout_s = 30;    // per registry HTTP request
  // Tolerated difference between this robot's wall clock and the registry's when checking an
  // assignment's issued_at and expires_at (>= 0; registry/assignment.h says why a minute).
  double max_clock_skew_s = 60;
  // The time the poll interval is measured on (the thread checks it at least every 50 ms of
  // real time); tests pass an erz::ManualClock. Must not be null.
  std::shared_ptr<const Clock> clock = MakeRealClock();
};

// Loads `version` from the model store under `models_dir` (models_dir/models/<version>) as a
// policy. Throws when the model cannot be loaded; that marks the version bad.
using PolicyLoader = std::function<std::unique_ptr<nav::WaypointPolicy>(
    const std::filesystem::path& models_dir, const std::string& version)>;

// nav::LoadLogoNavPolicy (one intra-op thread) in builds with libtorch (ERZ_HAVE_TORCH in this
// library); an empty function otherwise.
PolicyLoader DefaultPolicyLoader();

// Runs the policy once on six uniform grey frames with the goal 5 m straight ahead. Passes ("")
// when it returns 8 waypoints with finite coordinates and headings, each within
// kSmokeMaxRangeM of the robot; otherwise returns what was wrong (an exception from Predict
// included).
inline constexpr double kSmokeMaxRangeM = 10.0;
std::string SmokeTest(nav::WaypointPolicy& policy);

struct ModelSyncStatus {
  std::string active;    // "" : none (GPS fallback)
  std::string previous;  // kept on disk for a rollback
  std::string pending;   // prepared (loaded, smoke-tested), waiting for ApplyPending
  std::vector<std::string> bad;
  std::string issue;        // "" when healthy; else the latest problem, for RobotState.issues
  int64_t polls = 0;        // assignment requests answered
  int64_t downloads = 0;    // FetchVersion calls that returned
  int64_t refused = 0;      // downloads refused (signature, sha256)
  int64_t activations = 0;  // ApplyPending swaps (rollbacks included)
  int64_t rollbacks = 0;    // ReportFailure calls and restore fallbacks that demoted a version
  // Assignments refused, by registry::AssignmentRefusalName ("replay", "expired", ...); every
  // reason is present, 0 until it happens.
  std::map<std::string, int64_t> assignment_refusals;
  int64_t assignment_sequence = 0;  // the highest sequence accepted on the channel
};

class ModelSync {
 public:
  // Checks the options (std::invalid_argument naming the field) and creates models_dir. Does
  // not touch the network. `loader` may be empty (see above).
  ModelSync(ModelSyncOptions options, PolicyLoader loader);
  ~ModelSync();  // Stop()
  ModelSync(const ModelSync&) = delete;
  ModelSync& operator=(const ModelSync&) = delete;

  // Restores active.json (synchronously), then starts the sync thread (polls only with a
  // registry_url; it also prepares rollbacks). Call once.
  void Start();
  // Stops the thread (waits for a download in progress to end its current request). Idempotent.
  void Stop();
  // Makes the sync thread poll now instead of at its next interval.
  void Wake();

  // One poll and, when a new version is assigned, its download and preparation: what the sync
  // thread does each interval. Errors end up in issue(), never thrown. For tests; the thread
  // must not run at the same time (call it without Start(), after Restore()).
  void SyncOnce();
  // Start()'s first half, alone (tests).
  void Restore();

  // Activates the prepared version, if any: true when the active version changed. The caller
  // guarantees no mission is underway.
  bool ApplyPending();
  bool has_pending() const;

  // The active policy (null: none, drive with the GPS fallback) and its version ("" for none).
  std::shared_ptr<nav::WaypointPolicy> policy() const;
  std::string active_version() const;

  // `version` failed in use: marks it bad (persisted) and, when it is the active one, rolls back
  // (see above). A version that is not known is still marked bad.
  void ReportFailure(const std::string& version, const std::string& reason);

  ModelSyncStatus status() const;
  const ModelSyncOptions& options() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace erz::edge
