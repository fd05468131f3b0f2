// Loading and saving trained networks with their manifests (torch side of model_store.h).
#pragma once

#include <torch/torch.h>

#include <filesystem>
#include <string>

#include "nav/model_store.h"
#include "nav/networks.h"

namespace erz::nav {

// Writes weights.pt (SaveStateDict) and manifest.json (with weights_sha256 filled in) into
// `dir` (created when missing). An empty manifest.id becomes "<kind>-<size>-<sha12>" and a zero
// created_unix_s now. Returns the manifest as written. Throws std::invalid_argument when kind
// or size is empty or the manifest would not read back (ModelManifest::FromJson).
ModelManifest WriteCheckpoint(const torch::nn::Module& module, ModelManifest manifest,
                              const std::filesystem::path& dir);

// Builds the network the manifest describes (architecture.net = NetConfig::ToJson) and loads
// its weights (strict), after checking the sha256; returns it on `device` in eval mode. Throws
// std::out_of_range for an unknown id, std::invalid_argument naming what is wrong (kind, size,
// sha256, entries).
MbraNet LoadMbra(const ModelStore& models, const std::string& id, torch::Device device);
LogoNavNet LoadLogoNav(const ModelStore& models, const std::string& id, torch::Device device);

// torch::kCUDA when `name` is "cuda" or "auto" with CUDA available, else CPU; "cuda" without
// CUDA throws std::invalid_argument.
torch::Device ResolveDevice(const std::string& name);

}  // namespace erz::nav
