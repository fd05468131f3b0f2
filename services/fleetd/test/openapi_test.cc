// The API described once: proto/fleetd-openapi.json names exactly the routes fleetd serves, and
// marks each with the role the route table requires.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <random>
#include <set>

#include "fleetd/fleetd.h"
#include "openapi.h"

namespace erz::fleetd::openapi_test {
namespace {

using Json = nlohmann::json;
namespace fs = std::filesystem;

// DDS on loopback only, with a discovery tag of this test's own.
std::string LoopbackDds() {
  return "<CycloneDDS><Domain Id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/>"
         "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
         "<ParticipantIndex>auto</ParticipantIndex><Peers><Peer Address=\"127.0.0.1\"/></Peers>"
         "<Tag>openapi-" +
         std::to_string(::getpid()) + "-" + std::to_string(std::random_device{}() % 100000) +
         "</Tag></Discovery></Domain></CycloneDDS>";
}

TEST(OpenApiTest, TheDocumentNamesEveryRouteAndNothingElse) {
  const Json doc = Json::parse(OpenApiDocument());
  EXPECT_EQ(doc["openapi"], "3.1.0");
  std::set<std::pair<std::string, std::string>> documented;
  for (const auto& [path, item] : doc["paths"].items()) {
    for (const auto& [method, op] : item.items()) {
      std::string m = method;
      for (char& c : m) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
      documented.insert({m, path});
      EXPECT_TRUE(op.contains("summary")) << m << " " << path;
      EXPECT_TRUE(op.contains("responses")) << m << " " << path;
    }
  }
  const fs::path dir = fs::temp_directory_path() /
                       ("fleetd_openapi_" + std::to_string(::getpid()));
  std::set<std::pair<std::string, std::string>> served;
  {
    Fleetd fleetd(FleetdOptions{.data_dir = dir, .dds_config = LoopbackDds()});
    for (const auto& r : fleetd.Routes()) served.insert(r);
  }
  fs::remove_all(dir);
  for (const auto& r : served) {
    EXPECT_TRUE(documented.count(r)) << r.first << " " << r.second << " is served but not in "
                                     << "proto/fleetd-openapi.json";
  }
  for (const auto& r : documented) {
    EXPECT_TRUE(served.count(r)) << r.first << " " << r.second
                                 << " is in proto/fleetd-openapi.json but fleetd has no such route";
  }
  EXPECT_GE(served.size(), 20u);
}

TEST(OpenApiTest, EveryRouteBesidesLoginAndTheDocumentNeedsAToken) {
  const Json doc = Json::parse(OpenApiDocument());
  ASSERT_TRUE(doc["components"]["securitySchemes"].contains("bearer"));
  for (const auto& [path, item] : doc["paths"].items()) {
    for (const auto& [method, op] : item.items()) {
      const bool is_public = op.value("x-erz-role", "") == "public";
      EXPECT_EQ(is_public, path == "/api/v1/login" || path == "/api/v1/openapi.json") << path;
      if (!is_public) {
        EXPECT_TRUE(op["responses"].contains("401")) << method << " " << path;
      }
    }
  }
}

}  // namespace
}  // namespace erz::fleetd::openapi_test
