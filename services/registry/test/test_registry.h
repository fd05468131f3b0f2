// Shared test fixture: a registry on 127.0.0.1:0 in a temp dir (no DDS unless asked; its aliases
// in DIR/registry.db unless store_ names a PostgreSQL schema), and model directories with small
// fake weights and a valid manifest.
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <random>
#include <sstream>
#include <string>

#include "common/http.h"
#include "nav/model_store.h"
#include "registry/client.h"
#include "registry/registry.h"
#include "storage/blob_store.h"

namespace erz::registry::testing {

namespace fs = std::filesystem;
using nlohmann::json;

inline const std::string kToken = "test-token-0123";

inline std::string ReadAll(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

inline void WriteAll(const fs::path& p, const std::string& bytes) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out << bytes;
}

struct LocalModel {
  std::string id;
  fs::path dir;
  std::string weights;
  nav::ModelManifest manifest;
};

class RegistryTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("erz_registry_test_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
  }
  void TearDown() override {
    registry_.reset();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  fs::path registry_dir() const { return dir_ / "registry"; }

  void StartRegistry(bool announce = false, const std::string& dds_config = "") {
    registry_.reset();
    RegistryOptions o;
    o.data_dir = registry_dir();
    o.store = store_;
    o.token = kToken;
    o.announce = announce;
    o.dds_config = dds_config;
    o.tls = tls_;
    registry_ = std::make_unique<Registry>(o);
    registry_->Start();
  }

  std::string Url() const {
    return (tls_ ? "https://127.0.0.1:" : "http://127.0.0.1:") + std::to_string(registry_->port());
  }

  RegistryClient Client(const std::string& token = kToken, std::uint64_t chunk = 8u << 20) {
    ClientOptions o;
    o.base_url = Url();
    o.token = token;
    o.download_chunk_bytes = chunk;
    o.timeout_s = 10;
    o.ca_file = ca_file_;
    return RegistryClient(o);
  }

  // A model directory under dir_/src (as training writes it) with `n` bytes of seeded weights.
  LocalModel MakeModel(std::size_t n, unsigned seed, const std::string& kind = "logonav",
                       double validation_loss = 1.5) {
    LocalModel m;
    m.weights.resize(n);
    std::mt19937 rng(seed);
    for (char& c : m.weights) c = static_cast<char>(rng());
    nav::ModelManifest& f = m.manifest;
    f.kind = kind;
    f.size = "small";
    f.architecture = {{"net", {{"d_model", 128}}}};
    f.normalization = {{"goal_unit_m", 0.25}};
    f.training = {{"steps", 10}};
    f.lineage = {{"episodes", {{"train", {"a"}}, {"validation", json::array()}}}};
    f.metrics = {{"validation_loss", validation_loss}};
    f.weights_sha256 = storage::Sha256Hex(m.weights);
    f.id = kind + "-small-" + f.weights_sha256.substr(0, 12);
    f.created_unix_s = 1700000000 + seed;
    m.id = f.id;
    m.dir = dir_ / "src" / "models" / m.id;
    fs::create_directories(m.dir);
    WriteAll(m.dir / "weights.pt", m.weights);
    WriteAll(m.dir / "manifest.json", f.ToJson().dump());
    return m;
  }

  fs::path dir_;
  std::string store_;  // RegistryOptions::store for StartRegistry: "" (SQLite) or a URI
  std::unique_ptr<Registry> registry_;
  // Set before StartRegistry: it serves HTTPS with these files, and Client() trusts ca_file_.
  std::optional<http::ServerOptions::Tls> tls_;
  fs::path ca_file_;
};

}  // namespace erz::registry::testing
