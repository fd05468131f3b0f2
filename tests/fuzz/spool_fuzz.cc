// Fuzzes the edge agent's spool recovery (edge/spool.h): what a rover finds on its disk after a
// crash or power loss. The input is cut at the first "|S|": the first piece is written as the
// open chunk open/ep-1.0.part, the rest (when present) as state.json, in a scratch spool folder
// emptied before each input; then a Spool is opened on it. Invariants: a refusal is
// std::runtime_error naming the problem (a corrupt state file), never another exception; every
// chunk recovery seals parses as a whole chunk (edge::ParseChunk) and ends its episode.
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>

#include "edge/chunk.h"
#include "edge/spool.h"
#include "fuzz_check.h"

namespace {

namespace fs = std::filesystem;

const fs::path& Scratch() {
  static const fs::path dir = [] {
    std::string tmpl =
        (fs::is_directory("/dev/shm") ? "/dev/shm" : fs::temp_directory_path().string());
    tmpl += "/erz-spool-fuzz-XXXXXX";
    if (mkdtemp(tmpl.data()) == nullptr) std::abort();
    std::atexit([] {
      std::error_code ec;
      fs::remove_all(Scratch(), ec);
    });
    return fs::path(tmpl);
  }();
  return dir;
}

void Write(const fs::path& path, std::string_view bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  FUZZ_CHECK(out.good());
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace erz::edge;
  const fs::path dir = Scratch() / "spool";
  fs::remove_all(dir);
  fs::create_directories(dir / "open");
  const std::string_view input = erz::fuzz::AsText(data, size);
  const std::size_t cut = input.find("|S|");
  Write(dir / "open" / "ep-1.0.part", input.substr(0, cut));
  if (cut != std::string_view::npos) Write(dir / "state.json", input.substr(cut + 3));
  try {
    Spool spool(dir, SpoolOptions{.sync = false});
    FUZZ_CHECK(spool.open_episode().empty());
    const std::vector<SealedChunk> pending = spool.Pending();
    FUZZ_CHECK(pending.size() == 1 && pending[0].last && pending[0].episode_id == "ep-1");
    const std::vector<Record> records = ParseChunk(spool.ReadChunk(pending[0]));
    FUZZ_CHECK(records.back().type == RecordType::kEpisodeEnd);
    (void)spool.Status().ToJson();
  } catch (const std::runtime_error&) {
  }
  return 0;
}
