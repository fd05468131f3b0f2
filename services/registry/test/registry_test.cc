// The registry's HTTP API: uploads (auth, sha256, immutability), listing, signed manifests and
// the weights download (ranges, conditional requests, HEAD).
#include "registry/registry.h"

#include <gmock/gmock.h>

#include "registry/signing.h"
#include "test_registry.h"

namespace erz::registry::testing {
namespace {

using ::testing::HasSubstr;

http::ClientResponse Put(http::Client& c, const std::string& target, const std::string& body,
                         const std::string& token = kToken) {
  return c.Send("PUT", target, body, "application/octet-stream",
                {{"Authorization", "Bearer " + token}});
}

http::ClientResponse PostManifest(http::Client& c, const json& manifest,
                                  const std::string& token = kToken) {
  return c.Send("POST", "/v1/models", manifest.dump(), "application/json",
                {{"Authorization", "Bearer " + token}});
}

std::string Detail(const http::ClientResponse& r) { return r.JsonBody().value("detail", ""); }

TEST_F(RegistryTest, UploadNeedsTheTokenAndAMatchingSha256) {
  StartRegistry();
  const LocalModel m = MakeModel(200 << 10, 1);
  http::Client c(Url());
  const std::string target = "/v1/uploads/" + m.manifest.weights_sha256;
  EXPECT_EQ(Put(c, target, m.weights, "wrong-token").status, 401);
  EXPECT_EQ(c.Send("PUT", target, m.weights, "application/octet-stream").status, 401);
  http::ClientResponse r = Put(c, "/v1/uploads/" + storage::Sha256Hex("other"), m.weights);
  EXPECT_EQ(r.status, 400);
  EXPECT_THAT(Detail(r), HasSubstr("sha256 mismatch"));
  r = Put(c, "/v1/uploads/ABC", m.weights);
  EXPECT_EQ(r.status, 400);
  EXPECT_THAT(Detail(r), HasSubstr("not a sha256"));
  // Nothing of the refused bodies stays behind.
  EXPECT_TRUE(fs::is_empty(registry_dir() / "uploads"));
  // The manifest before its weights: refused, naming the missing upload.
  r = PostManifest(c, m.manifest.ToJson());
  EXPECT_EQ(r.status, 400);
  EXPECT_THAT(Detail(r), HasSubstr("were not uploaded"));

  EXPECT_EQ(Put(c, target, m.weights).status, 201);
  EXPECT_EQ(PostManifest(c, m.manifest.ToJson(), "nope").status, 401);
  r = PostManifest(c, m.manifest.ToJson());
  EXPECT_EQ(r.status, 201);
  EXPECT_EQ(r.JsonBody()["version"], m.id);
  EXPECT_EQ(r.JsonBody()["created"], true);
}

TEST_F(RegistryTest, VersionsAreImmutableAndUploadIsIdempotent) {
  StartRegistry();
  const LocalModel m = MakeModel(300 << 10, 2);
  RegistryClient client = Client();
  EXPECT_EQ(client.Upload(m.dir), m.id);
  EXPECT_EQ(client.Upload(m.dir), m.id);  // the same content again: fine
  // The same id with another manifest: 409, from the client as an error naming it.
  nav::ModelManifest other = m.manifest;
  other.metrics["validation_loss"] = 0.25;
  WriteAll(m.dir / "manifest.json", other.ToJson().dump());
  try {
    client.Upload(m.dir);
    ADD_FAILURE() << "a changed manifest was accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_THAT(e.what(), HasSubstr("409"));
    EXPECT_THAT(e.what(), HasSubstr("immutable"));
  }
  // A bad token is the registry's 401.
  WriteAll(m.dir / "manifest.json", m.manifest.ToJson().dump());
  const LocalModel fresh = MakeModel(100 << 10, 3);
  RegistryClient intruder = Client("bad");
  EXPECT_THROW(
      {
        try {
          intruder.Upload(fresh.dir);
        } catch (const std::runtime_error& e) {
          EXPECT_THAT(e.what(), HasSubstr("401"));
          throw;
        }
      },
      std::runtime_error);
  // Weights that do not match their own manifest are refused before anything is sent.
  WriteAll(fresh.dir / "weights.pt", fresh.weights + "x");
  EXPECT_THROW(client.Upload(fresh.dir), std::invalid_argument);
}

TEST_F(RegistryTest, ManifestsAreValidated) {
  StartRegistry();
  const LocalModel m = MakeModel(64 << 10, 4);
  http::Client c(Url());
  ASSERT_EQ(Put(c, "/v1/uploads/" + m.manifest.weights_sha256, m.weights).status, 201);
  json missing = m.manifest.ToJson();
  missing.erase("lineage");
  http::ClientResponse r = PostManifest(c, missing);
  EXPECT_EQ(r.status, 400);
  EXPECT_THAT(Detail(r), HasSubstr("'lineage'"));
  json wrong_id = m.manifest.ToJson();
  wrong_id["id"] = "logonav-small-000000000000";
  r = PostManifest(c, wrong_id);
  EXPECT_EQ(r.status, 400);
  EXPECT_THAT(Detail(r), HasSubstr("should be"));
  r = c.Send("POST", "/v1/models", "{not json", "application/json",
             {{"Authorization", "Bearer " + kToken}});
  EXPECT_EQ(r.status, 400);
  json bad_file = m.manifest.ToJson();
  bad_file["weights_file"] = "signature";
  EXPECT_EQ(PostManifest(c, bad_file).status, 400);
}

TEST_F(RegistryTest, ListsVersionsAndServesSignedManifests) {
  StartRegistry();
  const LocalModel a = MakeModel(100 << 10, 5);
  const LocalModel b = MakeModel(50 << 10, 6, "mbra");
  RegistryClient client = Client();
  client.Upload(a.dir);
  client.Upload(b.dir);
  const json list = client.Get("/v1/models");
  ASSERT_EQ(list["versions"].size(), 2u);
  bool seen_a = false;
  for (const json& v : list["versions"]) {
    if (v["version"] == a.id) {
      seen_a = true;
      EXPECT_EQ(v["kind"], "logonav");
      EXPECT_EQ(v["sha256"], a.manifest.weights_sha256);
      EXPECT_EQ(v["size_bytes"], a.weights.size());
    }
  }
  EXPECT_TRUE(seen_a);

  const json info = client.Get("/v1/models/" + a.id);
  EXPECT_EQ(info["sha256"], a.manifest.weights_sha256);
  EXPECT_EQ(info["url"], Url() + "/v1/models/" + a.id + "/weights");
  const std::string manifest_bytes = info["manifest_json"];
  EXPECT_EQ(json::parse(manifest_bytes), a.manifest.ToJson());
  http::Client c(Url());
  const http::ClientResponse key = c.Get("/v1/public-key");
  ASSERT_EQ(key.status, 200);
  EXPECT_EQ(key.body, registry_->public_key_pem());
  EXPECT_TRUE(VerifyEd25519(key.body, manifest_bytes, info["signature"].get<std::string>()));
  // On disk beside the manifest, as the store layout says.
  EXPECT_EQ(ReadAll(registry_dir() / "models" / a.id / "signature"), info["signature"]);

  EXPECT_EQ(c.Get("/v1/models/logonav-small-ffffffffffff").status, 404);
  EXPECT_EQ(c.Get("/v1/models/Not_An_Id").status, 400);
  EXPECT_EQ(c.Get("/v1/models/logonav-small-ffffffffffff/weights").status, 404);
  EXPECT_EQ(c.Get("/").JsonBody()["status"], "ok");
}

TEST_F(RegistryTest, WeightsDownloadWithRangesAndConditions) {
  StartRegistry();
  const LocalModel m = MakeModel(400 << 10, 7);
  Client().Upload(m.dir);
  http::Client c(Url());
  const std::string target = "/v1/models/" + m.id + "/weights";
  const std::string etag = "\"" + m.manifest.weights_sha256 + "\"";
  const std::string size = std::to_string(m.weights.size());

  http::ClientResponse r = c.Get(target);
  ASSERT_EQ(r.status, 200);
  EXPECT_EQ(r.body, m.weights);
  EXPECT_EQ(r.headers["etag"], etag);
  EXPECT_EQ(r.headers["accept-ranges"], "bytes");
  EXPECT_EQ(r.headers["content-type"], "application/octet-stream");

  r = c.Get(target, {{"Range", "bytes=1000-4999"}});
  ASSERT_EQ(r.status, 206);
  EXPECT_EQ(r.body, m.weights.substr(1000, 4000));
  EXPECT_EQ(r.headers["content-range"], "bytes 1000-4999/" + size);

  r = c.Get(target, {{"Range", "bytes=-777"}});
  ASSERT_EQ(r.status, 206);
  EXPECT_EQ(r.body, m.weights.substr(m.weights.size() - 777));

  r = c.Get(target, {{"Range", "bytes=" + std::to_string(m.weights.size() - 10) + "-"}});
  ASSERT_EQ(r.status, 206);
  EXPECT_EQ(r.body, m.weights.substr(m.weights.size() - 10));

  r = c.Get(target, {{"Range", "bytes=" + size + "-"}});
  EXPECT_EQ(r.status, 416);
  EXPECT_EQ(r.headers["content-range"], "bytes */" + size);

  r = c.Get(target, {{"If-None-Match", etag}});
  EXPECT_EQ(r.status, 304);
  EXPECT_TRUE(r.body.empty());
  EXPECT_EQ(c.Get(target, {{"If-None-Match", "\"other\""}}).status, 200);

  r = c.Get(target, {{"Range", "bytes=0-99"}, {"If-Range", "\"stale\""}});
  EXPECT_EQ(r.status, 200);  // the artifact changed: everything
  EXPECT_EQ(r.body.size(), m.weights.size());
  r = c.Get(target, {{"Range", "bytes=0-99"}, {"If-Range", etag}});
  EXPECT_EQ(r.status, 206);
  EXPECT_EQ(r.body, m.weights.substr(0, 100));

  r = c.Send("HEAD", target, "", "");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.headers["content-length"], size);
  EXPECT_TRUE(r.body.empty());
  r = c.Send("HEAD", target, "", "", {{"Range", "bytes=10-19"}});
  EXPECT_EQ(r.status, 206);
  EXPECT_EQ(r.headers["content-length"], "10");
}

// Training writes models into the registry's DIR/models itself, pretty-printed (dump(2)); the
// same model pushed again is the same version, not a conflict.
TEST_F(RegistryTest, PushingAModelTrainingWroteIntoTheStoreIsIdempotent) {
  const LocalModel m = MakeModel(100 << 10, 21);
  const fs::path stored = registry_dir() / "models" / m.id;
  fs::create_directories(stored);
  WriteAll(stored / "weights.pt", m.weights);
  const std::string pretty = m.manifest.ToJson().dump(2);
  ASSERT_NE(pretty, m.manifest.ToJson().dump());
  WriteAll(stored / "manifest.json", pretty);
  StartRegistry();
  http::Client c(Url());
  ASSERT_EQ(Put(c, "/v1/uploads/" + m.manifest.weights_sha256, m.weights).status, 201);
  http::ClientResponse r = PostManifest(c, m.manifest.ToJson());
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(r.JsonBody()["created"], false);
  EXPECT_EQ(Client().Upload(m.dir), m.id);
  // The stored bytes (what is signed and served) stay as training wrote them.
  EXPECT_EQ(ReadAll(stored / "manifest.json"), pretty);
  // Another manifest under that id is still a conflict.
  nav::ModelManifest other = m.manifest;
  other.metrics["validation_loss"] = 0.5;
  r = PostManifest(c, other.ToJson());
  EXPECT_EQ(r.status, 409);
  EXPECT_THAT(Detail(r), HasSubstr("immutable"));
}

TEST_F(RegistryTest, AConfiguredPublicUrlIsUsedWithoutItsTrailingSlash) {
  RegistryOptions o;
  o.data_dir = registry_dir();
  o.token = kToken;
  o.announce = false;
  o.public_url = "http://models.example:9000//";
  registry_ = std::make_unique<Registry>(o);
  registry_->Start();
  const LocalModel m = MakeModel(10 << 10, 22);
  RegistryClient client = Client();
  client.Upload(m.dir);
  EXPECT_EQ(client.Get("/v1/models/" + m.id)["url"],
            "http://models.example:9000/v1/models/" + m.id + "/weights");
}

}  // namespace
}  // namespace erz::registry::testing
