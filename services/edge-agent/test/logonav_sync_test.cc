// Model sync with real LogoNav networks (libtorch builds only): a randomly initialized small
// LogoNav (nav::WriteCheckpoint) passes the smoke test through the default policy loader
// (nav::LoadLogoNavPolicy); a NaN-poisoned one fails it and is rolled back, both when it comes
// from the registry and when active.json names it at a restart.
#include <gtest/gtest.h>
#include <torch/torch.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <limits>
#include <random>

#include "edge/model_sync.h"
#include "nav/checkpoint.h"
#include "nav/model_store.h"
#include "nav/networks.h"
#include "registry/client.h"
#include "registry/registry.h"

namespace erz::edge {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;

const std::string kToken = "logonav-sync-test-token";

// A small LogoNav, random init from `seed` (NaN weights when `nan`), published in `data`'s
// model store; returns its id.
std::string WriteLogoNav(const fs::path& data, std::uint64_t seed, bool nan) {
  torch::manual_seed(seed);
  const nav::NetConfig config = nav::NetConfig::For(nav::NetSize::kSmall);
  nav::LogoNavNet net(config);
  if (nan) {
    torch::NoGradGuard no_grad;
    for (auto& p : net->parameters()) p.fill_(std::numeric_limits<float>::quiet_NaN());
  }
  nav::ModelManifest m;
  m.kind = "logonav";
  m.size = "small";
  m.architecture = {{"net", config.ToJson()}};
  m.training = {{"method", nan ? "random init, NaN" : "random init"}, {"seed", seed}};
  nav::ModelStore store(data);
  const fs::path staged = store.StagingDir();
  m = nav::WriteCheckpoint(*net, m, staged);
  store.Publish(staged, m.id);
  return m.id;
}

class LogoNavSyncTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("logonav-sync-test-" + std::to_string(::getpid()) + "-" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  fs::path dir_;
};

TEST_F(LogoNavSyncTest, RandomInitPassesTheSmokeTestAndNanIsRolledBackAtRestore) {
  const fs::path robot = dir_ / "robot";
  const std::string good = WriteLogoNav(robot, 1, false);
  const std::string poisoned = WriteLogoNav(robot, 2, true);

  // The real policy on grey frames: 8 finite waypoints within range.
  const auto policy = DefaultPolicyLoader()(robot, good);
  ASSERT_NE(policy, nullptr);
  EXPECT_EQ(policy->version(), good);
  EXPECT_EQ(SmokeTest(*policy), "");
  const auto nan_policy = DefaultPolicyLoader()(robot, poisoned);
  EXPECT_NE(SmokeTest(*nan_policy).find("non-finite"), std::string::npos) << SmokeTest(*nan_policy);

  // active.json names the poisoned one, with the good one as previous.
  std::ofstream(robot / "active.json")
      << Json{{"active", poisoned}, {"previous", good}, {"bad", Json::array()}}.dump();
  ModelSyncOptions o;
  o.robot_id = "rover-1";
  o.models_dir = robot;
  ModelSync sync(o, DefaultPolicyLoader());
  sync.Restore();
  EXPECT_EQ(sync.active_version(), good);
  ASSERT_NE(sync.policy(), nullptr);
  const ModelSyncStatus st = sync.status();
  EXPECT_EQ(st.bad, std::vector<std::string>{poisoned});
  EXPECT_NE(st.issue.find("smoke test failed"), std::string::npos) << st.issue;
  const Json saved = Json::parse(std::ifstream(robot / "active.json"));
  EXPECT_EQ(saved["active"], good);
  EXPECT_EQ(saved["bad"], Json::array({poisoned}));
}

TEST_F(LogoNavSyncTest, APoisonedReleaseFromTheRegistryNeverReplacesTheRunningModel) {
  registry::RegistryOptions ro;
  ro.data_dir = dir_ / "registry";
  ro.token = kToken;
  ro.announce = false;
  registry::Registry reg(ro);
  reg.Start();
  registry::ClientOptions co;
  co.base_url = "http://127.0.0.1:" + std::to_string(reg.port());
  co.token = kToken;
  registry::RegistryClient client(co);
  const fs::path src = dir_ / "src";
  const std::string good = WriteLogoNav(src, 3, false);
  const std::string poisoned = WriteLogoNav(src, 4, true);
  ASSERT_EQ(client.Upload(src / "models" / good), good);
  ASSERT_EQ(client.Upload(src / "models" / poisoned), poisoned);

  ModelSyncOptions o;
  o.robot_id = "rover-1";
  o.registry_url = co.base_url;
  o.public_key_pem = reg.public_key_pem();
  o.models_dir = dir_ / "robot";
  ModelSync sync(o, DefaultPolicyLoader());
  sync.Restore();
  client.SetAlias("stable", good, 100);
  sync.SyncOnce();
  ASSERT_TRUE(sync.ApplyPending()) << sync.status().issue;
  EXPECT_EQ(sync.active_version(), good);

  client.SetAlias("stable", poisoned, 100);
  sync.SyncOnce();
  EXPECT_FALSE(sync.ApplyPending());
  EXPECT_EQ(sync.active_version(), good);
  EXPECT_EQ(sync.status().bad, std::vector<std::string>{poisoned});
  EXPECT_FALSE(fs::exists(o.models_dir / "models" / poisoned));
}

}  // namespace
}  // namespace erz::edge
