// Fuzzes the model manifest reader (nav/model_store.h's ModelManifest::FromJson), which the
// registry applies to every uploaded and stored manifest.json and robots to every downloaded
// one. Invariants: a refused manifest throws std::invalid_argument (or the JSON parser's
// exception for bytes that are not JSON), never anything else; an accepted one survives
// ToJson -> dump -> parse -> FromJson -> ToJson unchanged, with a valid id.
#include <stdexcept>
#include <string>

#include "fuzz_check.h"
#include "nav/model_store.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using erz::nav::ModelManifest;
  using nlohmann::json;
  const json j = json::parse(erz::fuzz::AsText(data, size), nullptr, false);
  if (j.is_discarded()) return 0;
  try {
    const ModelManifest m = ModelManifest::FromJson(j);
    FUZZ_CHECK(erz::nav::IsValidModelId(m.id));
    const json once = m.ToJson();
    const json twice = ModelManifest::FromJson(json::parse(once.dump())).ToJson();
    FUZZ_CHECK(once == twice);
  } catch (const std::invalid_argument&) {
  }
  return 0;
}
