// The model store without torch: manifests, publishing, listing, verification, ids; and the
// torch-free request JSON (nav/train_request.h).
#include "nav/model_store.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <fstream>
#include <random>

#include "common/sha256.h"
#include "nav/train_request.h"

namespace erz::nav {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

class ModelStoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("erz_model_store_test_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  static ModelManifest Manifest(const std::string& kind, const std::string& weights,
                                double created) {
    ModelManifest m;
    m.kind = kind;
    m.size = "small";
    m.architecture = {{"net", {{"d_model", 128}}}};
    m.normalization = {{"goal_unit_m", 0.25}};
    m.training = {{"steps", 10}};
    m.lineage = {{"episodes", {{"train", {"a"}}, {"validation", json::array()}}}};
    m.metrics = {{"validation_loss", 1.5}};
    m.weights_sha256 = Sha256Hex(weights);
    m.id = kind + "-small-" + m.weights_sha256.substr(0, 12);
    m.created_unix_s = created;
    return m;
  }

  // Stages a model (weights bytes + manifest) and publishes it.
  fs::path StageAndPublish(ModelStore& models, const ModelManifest& m, const std::string& weights) {
    const fs::path staged = models.StagingDir();
    std::ofstream(staged / "weights.pt", std::ios::binary) << weights;
    WriteFileAtomic(staged / "manifest.json", m.ToJson().dump());
    return models.Publish(staged, m.id);
  }

  fs::path dir_;
};

TEST_F(ModelStoreTest, ManifestRoundTrips) {
  const ModelManifest m = Manifest("mbra", "w", 1700000000.5);
  const ModelManifest back = ModelManifest::FromJson(json::parse(m.ToJson().dump()));
  EXPECT_EQ(back.ToJson(), m.ToJson());
  EXPECT_EQ(back.id, m.id);
  EXPECT_EQ(back.metrics["validation_loss"], 1.5);
  EXPECT_EQ(back.created_unix_s, 1700000000.5);
}

TEST_F(ModelStoreTest, BadManifestFieldsAreNamed) {
  const json good = Manifest("mbra", "w", 1).ToJson();
  const auto expect_names = [&](json j, const std::string& field) {
    try {
      ModelManifest::FromJson(j);
      ADD_FAILURE() << "accepted a bad '" << field << "'";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("'" + field + "'"), std::string::npos) << e.what();
    }
  };
  for (const char* field : {"id", "kind", "size", "architecture", "lineage", "metrics",
                            "weights_sha256", "weights_file", "created_unix_s", "format"}) {
    json missing = good;
    missing.erase(field);
    expect_names(missing, field);
  }
  json j = good;
  j["kind"] = "gnm";
  expect_names(j, "kind");
  j = good;
  j["size"] = 3;
  expect_names(j, "size");
  j = good;
  j["weights_sha256"] = "abc";
  expect_names(j, "weights_sha256");
  j = good;
  j["weights_file"] = "../../etc/passwd";
  expect_names(j, "weights_file");
  j = good;
  j["training"] = "fast";
  expect_names(j, "training");
  j = good;
  j["id"] = "Bad_Id";
  expect_names(j, "id");
  j = good;
  j["format"] = 2;
  expect_names(j, "format");
  EXPECT_THROW(ModelManifest::FromJson(json::array()), std::invalid_argument);
}

TEST_F(ModelStoreTest, PublishListNewestReadVerify) {
  ModelStore models(dir_);
  EXPECT_TRUE(models.List().empty());  // no models dir yet
  EXPECT_FALSE(models.Newest("mbra"));
  const ModelManifest old_mbra = Manifest("mbra", "weights-1", 100);
  const ModelManifest new_mbra = Manifest("mbra", "weights-2", 200);
  const ModelManifest logonav = Manifest("logonav", "weights-3", 300);
  const fs::path p = StageAndPublish(models, old_mbra, "weights-1");
  EXPECT_EQ(p, models.ModelDir(old_mbra.id));
  StageAndPublish(models, new_mbra, "weights-2");
  StageAndPublish(models, logonav, "weights-3");
  // Publishing the same id again keeps the first copy and removes the staged one.
  StageAndPublish(models, old_mbra, "weights-1");

  const std::vector<ModelManifest> all = models.List();
  ASSERT_EQ(all.size(), 3u);
  EXPECT_EQ(all[0].id, logonav.id);  // newest first
  EXPECT_EQ(all[1].id, new_mbra.id);
  EXPECT_EQ(all[2].id, old_mbra.id);
  EXPECT_EQ(models.Newest("mbra")->id, new_mbra.id);
  EXPECT_EQ(models.Newest("logonav", "small")->id, logonav.id);
  EXPECT_FALSE(models.Newest("logonav", "paper"));

  // Nothing staged is left behind; work dirs and staging dirs are not models.
  models.WorkDir("run-abc");
  models.StagingDir();
  EXPECT_EQ(models.List().size(), 3u);
  int tmp_dirs = 0;
  for (const auto& e : fs::directory_iterator(models.root())) {
    if (e.path().filename().string().starts_with(".tmp-")) ++tmp_dirs;
  }
  EXPECT_EQ(tmp_dirs, 1);  // only the one made just now

  const ModelManifest read = models.Read(new_mbra.id);
  EXPECT_EQ(read.ToJson(), new_mbra.ToJson());
  EXPECT_TRUE(models.Verify(read));
  // Tampered weights: Verify says no.
  std::ofstream(models.ModelDir(new_mbra.id) / "weights.pt", std::ios::binary) << "weights-X";
  EXPECT_FALSE(models.Verify(read));
  fs::remove(models.ModelDir(new_mbra.id) / "weights.pt");
  EXPECT_FALSE(models.Verify(read));
  EXPECT_THROW(models.Read("mbra-small-000000000000"), std::out_of_range);
}

TEST_F(ModelStoreTest, BrokenModelsAreSkippedByListAndRefusedByRead) {
  ModelStore models(dir_);
  const ModelManifest good = Manifest("mbra", "w1", 1);
  StageAndPublish(models, good, "w1");
  // A directory with a bad manifest, and one whose manifest names another id.
  fs::create_directories(models.root() / "broken");
  std::ofstream(models.root() / "broken" / "manifest.json") << "{not json";
  fs::create_directories(models.root() / "other");
  std::ofstream(models.root() / "other" / "manifest.json") << good.ToJson().dump();
  EXPECT_EQ(models.List().size(), 1u);
  EXPECT_THROW(models.Read("broken"), std::invalid_argument);
  EXPECT_THROW(models.Read("other"), std::invalid_argument);
}

TEST_F(ModelStoreTest, MalformedIdsAreRefused) {
  ModelStore models(dir_);
  const std::vector<std::string> bad = {
      "", "..", "../x", "a/b", "Mbra", "mbra_1", ".work", "x y", std::string(129, 'a')};
  for (const std::string& id : bad) {
    EXPECT_FALSE(IsValidModelId(id)) << id;
    EXPECT_THROW(models.Read(id), std::invalid_argument) << id;
    EXPECT_THROW(models.ModelDir(id), std::invalid_argument) << id;
    EXPECT_THROW(models.WorkDir(id), std::invalid_argument) << id;
  }
  EXPECT_TRUE(IsValidModelId("mbra-small-0123456789ab"));
  EXPECT_EQ(MbraStage("mbra-small-0123456789ab"), "mbra/mbra-small-0123456789ab");
  EXPECT_THROW(MbraStage("../x"), std::invalid_argument);
}

TEST_F(ModelStoreTest, PublishRefusesBadStagedDirectories) {
  ModelStore models(dir_);
  const ModelManifest m = Manifest("mbra", "w", 1);
  // Not a staging dir of this store.
  const fs::path elsewhere = dir_ / "elsewhere";
  fs::create_directories(elsewhere);
  EXPECT_THROW(models.Publish(elsewhere, m.id), std::invalid_argument);
  // No weights file.
  fs::path staged = models.StagingDir();
  WriteFileAtomic(staged / "manifest.json", m.ToJson().dump());
  EXPECT_THROW(models.Publish(staged, m.id), std::invalid_argument);
  // A manifest naming another id.
  std::ofstream(staged / "weights.pt") << "w";
  EXPECT_THROW(models.Publish(staged, "mbra-small-ffffffffffff"), std::invalid_argument);
  EXPECT_THROW(models.Publish(staged, "Bad"), std::invalid_argument);
  EXPECT_TRUE(models.List().empty());
  EXPECT_EQ(models.Publish(staged, m.id), models.ModelDir(m.id));
  EXPECT_FALSE(fs::exists(staged));
}

TEST_F(ModelStoreTest, WriteFileAtomicReplacesWhole) {
  const fs::path p = dir_ / "state.json";
  WriteFileAtomic(p, "first");
  WriteFileAtomic(p, "second");
  std::ifstream in(p);
  std::string s;
  in >> s;
  EXPECT_EQ(s, "second");
  EXPECT_EQ(std::distance(fs::directory_iterator(dir_), fs::directory_iterator()), 1);
  EXPECT_THROW(WriteFileAtomic(dir_ / "no" / "such" / "dir", "x"), std::runtime_error);
}

TEST(TrainRequestTest, JsonRoundTripAndBadFields) {
  TrainRequest r;
  r.kind = "logonav";
  r.labels = "ekf";
  r.episodes = {"a", "b"};
  r.max_steps = 20;
  r.batch_size = 8;
  r.seed = 7;
  r.depth = "sim";
  const TrainRequest back = TrainRequest::FromJson(r.ToJson());
  EXPECT_EQ(back.ToJson(), r.ToJson());
  // Missing fields keep their defaults.
  EXPECT_EQ(TrainRequest::FromJson(json::object()).ToJson(), TrainRequest{}.ToJson());
  const auto expect_names = [](const json& j, const std::string& field) {
    try {
      TrainRequest::FromJson(j);
      ADD_FAILURE() << "accepted " << j.dump();
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  expect_names({{"kind", "gnm"}}, "kind");
  expect_names({{"size", "huge"}}, "size");
  expect_names({{"kind", "logonav"}, {"labels", "gps"}}, "labels");
  expect_names({{"max_steps", -1}}, "max_steps");
  expect_names({{"max_steps", "10"}}, "max_steps");
  expect_names({{"validation_fraction", 1.0}}, "validation_fraction");
  expect_names({{"checkpoint_every", 0}}, "checkpoint_every");
  expect_names({{"device", "tpu"}}, "device");
  expect_names({{"episodes", {1, 2}}}, "episodes");
  expect_names({{"mbra_model", "../x"}}, "mbra_model");
  expect_names({{"seed", -3}}, "seed");
  expect_names({{"seed", 1.5}}, "seed");
  EXPECT_EQ(TrainRequest::FromJson({{"seed", int{5}}}).seed, 5u);  // a signed JSON integer
  expect_names({{"depth", "lidar"}}, "depth");
  expect_names({{"batchsize", 8}}, "batchsize");  // a typo is not silently a default
}

}  // namespace
}  // namespace erz::nav
