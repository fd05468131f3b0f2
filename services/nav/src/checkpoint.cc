// Saving and loading trained networks with their manifests (checkpoint.h).
#include "nav/checkpoint.h"

#include <stdexcept>

#include "common/clock.h"
#include "nav/state_dict.h"
#include "common/sha256.h"

namespace erz::nav {
namespace {

namespace fs = std::filesystem;

// The manifest of model `id` of `kind`, with its weights checked, and its network config.
std::pair<ModelManifest, NetConfig> ReadChecked(const ModelStore& models, const std::string& id,
                                                const std::string& kind) {
  ModelManifest m = models.Read(id);  // out_of_range / invalid_argument
  if (m.kind != kind) {
    throw std::invalid_argument("model '" + id + "' is a " + m.kind + " model, not " + kind);
  }
  if (!models.Verify(m)) {
    throw std::invalid_argument("model '" + id + "': " + m.weights_file +
                                " is missing or fails its sha256 " + m.weights_sha256);
  }
  if (!m.architecture.contains("net")) {
    throw std::invalid_argument("model '" + id + "': manifest architecture has no 'net'");
  }
  NetConfig config;
  try {
    config = NetConfig::FromJson(m.architecture["net"]);
  } catch (const std::exception& e) {
    throw std::invalid_argument("model '" + id + "': architecture.net: " + e.what());
  }
  if (NetSizeName(config.size) != m.size) {
    throw std::invalid_argument("model '" + id + "': size '" + m.size +
                                "' disagrees with its architecture '" +
                                std::string(NetSizeName(config.size)) + "'");
  }
  return {std::move(m), config};
}

template <typename Net>
Net LoadNet(const ModelStore& models, const std::string& id, const std::string& kind,
            torch::Device device) {
  auto [manifest, config] = ReadChecked(models, id, kind);
  Net net(config);
  try {
    LoadStateDict(*net, models.ModelDir(id) / manifest.weights_file);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument("model '" + id + "': " + e.what());
  }
  net->to(device);
  net->eval();
  return net;
}

}  // namespace

ModelManifest WriteCheckpoint(const torch::nn::Module& module, ModelManifest manifest,
                              const fs::path& dir) {
  if (manifest.kind.empty() || manifest.size.empty()) {
    throw std::invalid_argument("WriteCheckpoint: manifest kind and size must be set");
  }
  fs::create_directories(dir);
  const fs::path weights = dir / manifest.weights_file;
  SaveStateDict(module, weights);
  manifest.weights_sha256 = Sha256HexOfFile(weights);
  if (manifest.id.empty()) {
    manifest.id = manifest.kind + "-" + manifest.size + "-" + manifest.weights_sha256.substr(0, 12);
  }
  if (manifest.created_unix_s == 0) manifest.created_unix_s = NowUnixS();
  // Round-trips through FromJson so that a manifest this code writes is one it can read.
  const nlohmann::json j = manifest.ToJson();
  ModelManifest::FromJson(j);
  WriteFileAtomic(dir / "manifest.json", j.dump(2));
  return manifest;
}

MbraNet LoadMbra(const ModelStore& models, const std::string& id, torch::Device device) {
  return LoadNet<MbraNet>(models, id, "mbra", device);
}

LogoNavNet LoadLogoNav(const ModelStore& models, const std::string& id, torch::Device device) {
  return LoadNet<LogoNavNet>(models, id, "logonav", device);
}

torch::Device ResolveDevice(const std::string& name) {
  if (name == "cpu") return torch::kCPU;
  if (name == "cuda" || name == "auto") {
    if (torch::cuda::is_available()) return torch::kCUDA;
    if (name == "auto") return torch::kCPU;
    throw std::invalid_argument("device 'cuda' asked for, but CUDA is not available");
  }
  throw std::invalid_argument("unknown device '" + name + "'; expected auto, cpu or cuda");
}

}  // namespace erz::nav
