// registry_bench: end-to-end download speed of a registry version through RegistryClient, the
// way a robot fetches it (Range chunks to a partial file with fdatasync, sha256, signature,
// publish by rename). scripts/bench-registry runs it beside curl against the registry and nginx.
//
//   registry_bench --url http://127.0.0.1:P --version ID --public-key FILE [--chunk-mb 8]
//                  [--repetitions 3] [--out DIR]
#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "registry/client.h"

int main(int argc, char** argv) {
  CLI::App app{"registry_bench: RegistryClient::FetchVersion throughput"};
  std::string url, version, key_file, out = "/tmp/erz_registry_bench";
  int chunk_mb = 8, repetitions = 3;
  app.add_option("--url", url, "registry base URL")->required();
  app.add_option("--version", version, "version to fetch")->required();
  app.add_option("--public-key", key_file, "the registry's public key (PEM)")->required();
  app.add_option("--chunk-mb", chunk_mb, "Range chunk size")->check(CLI::Range(1, 1024));
  app.add_option("--repetitions", repetitions, "fetches")->check(CLI::Range(1, 100));
  app.add_option("--out", out, "scratch data directory (removed between fetches)");
  CLI11_PARSE(app, argc, argv);
  try {
    std::ifstream in(key_file);
    std::ostringstream key;
    key << in.rdbuf();
    erz::registry::ClientOptions o;
    o.base_url = url;
    o.download_chunk_bytes = static_cast<std::uint64_t>(chunk_mb) << 20;
    for (int i = 0; i < repetitions; ++i) {
      std::filesystem::remove_all(out);
      erz::registry::RegistryClient client(o);
      std::uint64_t bytes = 0;
      const auto start = std::chrono::steady_clock::now();
      client.FetchVersion(version, out, key.str(),
                          [&](std::uint64_t done, std::uint64_t) { bytes = done; });
      const double s =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      std::printf("%.1f\n", static_cast<double>(bytes) / 1e6 / s);
    }
    std::filesystem::remove_all(out);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "registry_bench: %s\n", e.what());
    return 1;
  }
  return 0;
}
