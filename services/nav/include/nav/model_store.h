// Trained models on disk (torch-free: fleetctl and the worker list and read them without
// libtorch). A model is a directory DIR/models/<id>/ holding
//   weights.pt      the state dict in PyTorch's format (nav/state_dict.h)
//   manifest.json   what it is and where it came from (ModelManifest::ToJson)
//   curves.json     loss per logged step (train and validation), curves.png the same drawn
// The id is "<kind>-<size>-<first 12 hex of the weights' sha256>", so a model is immutable and
// content-addressed; a directory is published by rename from DIR/models/.tmp-*, so a reader
// never sees half a model. Work in progress (resumable) lives in DIR/models/.work/<run key>/.
#pragma once

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "common/files.h"  // WriteFileAtomic, which writes every file of a model

namespace erz::nav {

struct ModelManifest {
  static constexpr int kFormat = 1;
  std::string id;
  std::string kind;             // "mbra" | "logonav"
  std::string size;             // "small" | "paper"
  nlohmann::json architecture;  // NetConfig::ToJson plus input/output shapes
  // Input/label normalization: image mean/std, goal_unit_m, label_unit_m, dt_s, steps, ...
  nlohmann::json normalization;
  nlohmann::json training;  // TrainRequest::ToJson, steps, epochs, seconds, device, resumed
  // Data lineage: {"episodes": {"train": [...], "validation": [...]}, "labels": source,
  //  "label_versions": {"labels": v, "mbra_model": id?}, "depth": source name}
  nlohmann::json lineage;
  // train_loss, validation_loss (final; null without validation episodes),
  // validation_loss_initial (step 0), samples_per_s; MBRA: loss_terms (unweighted, validation).
  nlohmann::json metrics;
  std::string weights_file = "weights.pt";
  std::string weights_sha256;  // of weights_file
  double created_unix_s = 0;

  nlohmann::json ToJson() const;
  // Throws std::invalid_argument naming the missing or mistyped field.
  static ModelManifest FromJson(const nlohmann::json& j);
};

// True for a well-formed model id or run key: non-empty, at most 128 of [a-z0-9-].
bool IsValidModelId(std::string_view id);

class ModelStore {
 public:
  explicit ModelStore(std::filesystem::path data_dir);  // models under data_dir/models
  std::filesystem::path root() const { return root_; }
  std::filesystem::path ModelDir(const std::string& id) const;
  // Every published model's manifest, newest first. Unreadable directories are skipped.
  std::vector<ModelManifest> List() const;
  // Throws storage::NotFoundError-like std::out_of_range naming the id when absent,
  // std::invalid_argument when the id is malformed (not [a-z0-9-]+) or the manifest is bad.
  ModelManifest Read(const std::string& id) const;
  // Checks weights_sha256 against the file; false when they differ or the file is missing.
  bool Verify(const ModelManifest& manifest) const;
  // The newest model of `kind` (optionally of `size`), nullopt when none.
  std::optional<ModelManifest> Newest(const std::string& kind, const std::string& size = "") const;
  // Publishes a staged directory (weights + manifest written there, manifest.id set) as
  // models/<id>; when models/<id> exists already (same content), the staged copy is removed.
  // Throws std::invalid_argument for a malformed id, a staged dir outside models/ or one whose
  // manifest is unreadable, names another id or lacks its weights file; std::runtime_error when
  // the rename fails.
  std::filesystem::path Publish(const std::filesystem::path& staged_dir, const std::string& id);
  std::filesystem::path StagingDir() const;  // a fresh models/.tmp-<random>/ (created)
  // models/.work/<run_key>/ (created). Throws std::invalid_argument for a malformed key.
  std::filesystem::path WorkDir(const std::string& run_key) const;

 private:
  std::filesystem::path root_;
};

}  // namespace erz::nav
