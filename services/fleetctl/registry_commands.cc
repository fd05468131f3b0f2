// fleetctl's registry commands: pushing trained models to the model registry and moving its
// aliases (staged rollout).
//
//   fleetctl --data DIR registry push MODEL_ID --registry URL [--token-file F]
//   fleetctl registry alias set ALIAS VERSION [--percent P] [--note T] --registry URL
//            [--token-file F]
//   fleetctl registry alias min-version ALIAS VERSION [--note T] --registry URL [--token-file F]
//   fleetctl registry alias list --registry URL [--json]
//   fleetctl registry alias log ALIAS --registry URL [--json]
//   fleetctl registry versions --registry URL [--json]
//
// min-version sets the channel's minimum version ("" clears it): robots refuse an assignment of
// a version that held the alias before it (registry/assignment.h).
// Every command takes --tls-ca CA_PEM (the fleet's DIR/pki/ca.pem), which an https:// --registry
// needs: the registry's certificate must chain to it and name the host.
// The token (push, alias set, alias min-version) comes from --token-file or ERZ_REGISTRY_TOKEN.
// push uploads DIR/models/MODEL_ID (weights streamed from disk; skipped when the registry has
// them).
#include <cctype>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <memory>
#include <sstream>

#include "commands.h"
#include "common/config.h"
#include "nav/model_store.h"
#include "registry/client.h"

namespace erz::fleetctl {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

struct RegistryArgs {
  std::string url, token_file, tls_ca;
  bool json = false;
  std::string model, alias, version, note;
  double percent = 100;
};

registry::RegistryClient Connect(const RegistryArgs& a, bool needs_token) {
  registry::ClientOptions o;
  config::RequireTlsCaForHttps("--registry", a.url, a.tls_ca);
  o.base_url = a.url;
  o.ca_file = a.tls_ca;
  if (needs_token) {
    o.token = registry::ReadRegistryToken(a.token_file);
    if (o.token.empty()) {
      throw std::invalid_argument("no registry token: pass --token-file or set ERZ_REGISTRY_TOKEN");
    }
  }
  return registry::RegistryClient(o);
}

std::string OrDash(const json& v) { return v.is_string() ? v.get<std::string>() : "-"; }

int Push(const fs::path& data, const RegistryArgs& a) {
  const nav::ModelStore models(data);
  const fs::path dir = models.ModelDir(a.model);  // throws for a malformed id
  models.Read(a.model);                           // throws naming it when absent or bad
  registry::RegistryClient client = Connect(a, true);
  const std::string version = client.Upload(dir);
  const json info = client.Get("/v1/models/" + version);
  if (a.json) {
    std::cout << json{{"version", version},
                      {"sha256", info["sha256"]},
                      {"size_bytes", info["size_bytes"]},
                      {"url", info["url"]}}
                     .dump()
              << std::endl;
  } else {
    std::printf("pushed %s (%llu bytes, sha256 %s)\n", version.c_str(),
                static_cast<unsigned long long>(info["size_bytes"].get<std::uint64_t>()),
                info["sha256"].get<std::string>().c_str());
  }
  return 0;
}

int AliasSet(const RegistryArgs& a) {
  registry::RegistryClient client = Connect(a, true);
  const json r = client.SetAlias(a.alias, a.version, a.percent, a.note);
  if (a.json) {
    std::cout << r.dump() << std::endl;
  } else {
    std::printf("%s -> %s at %g%% (others: %s)%s\n", a.alias.c_str(), a.version.c_str(),
                r["rollout_percent"].get<double>(), OrDash(r["base_version"]).c_str(),
                r.value("changed", true) ? "" : " (unchanged)");
  }
  return 0;
}

int AliasMinVersion(const RegistryArgs& a) {
  registry::RegistryClient client = Connect(a, true);
  const json r = client.SetMinVersion(a.alias, a.version, a.note);
  if (a.json) {
    std::cout << r.dump() << std::endl;
  } else {
    std::printf("%s minimum version: %s%s\n", a.alias.c_str(), OrDash(r["min_version"]).c_str(),
                r.value("changed", true) ? "" : " (unchanged)");
  }
  return 0;
}

int AliasList(const RegistryArgs& a) {
  const json r = Connect(a, false).Get("/v1/aliases");
  if (a.json) {
    std::cout << r["aliases"].dump() << std::endl;
    return 0;
  }
  std::printf("%-20s %-32s %8s %-32s %24s\n", "ALIAS", "VERSION", "PERCENT", "BASE", "UPDATED");
  for (const json& x : r["aliases"]) {
    std::printf("%-20s %-32s %8g %-32s %24s\n", x["alias"].get<std::string>().c_str(),
                x["version"].get<std::string>().c_str(), x["rollout_percent"].get<double>(),
                OrDash(x["base_version"]).c_str(),
                IsoTime(x["updated_unix_s"].get<double>()).c_str());
  }
  return 0;
}

int AliasLog(const RegistryArgs& a) {
  if (a.alias.find('/') != std::string::npos) {
    throw std::invalid_argument("malformed alias '" + a.alias + "'");
  }
  const json r = Connect(a, false).Get("/v1/aliases/" + a.alias + "/log");
  if (a.json) {
    std::cout << r["entries"].dump() << std::endl;
    return 0;
  }
  std::printf("%5s %24s %-32s %8s %-32s %s\n", "SEQ", "CHANGED", "VERSION", "PERCENT", "BASE",
              "NOTE");
  for (const json& e : r["entries"]) {
    std::printf("%5lld %24s %-32s %8g %-32s %s\n", e["seq"].get<long long>(),
                IsoTime(e["changed_unix_s"].get<double>()).c_str(),
                e["version"].get<std::string>().c_str(), e["rollout_percent"].get<double>(),
                OrDash(e["base_version"]).c_str(), e["note"].get<std::string>().c_str());
  }
  return 0;
}

int Versions(const RegistryArgs& a) {
  const json r = Connect(a, false).Get("/v1/models");
  if (a.json) {
    std::cout << r["versions"].dump() << std::endl;
    return 0;
  }
  std::printf("%-32s %-8s %-6s %12s %24s\n", "VERSION", "KIND", "SIZE", "BYTES", "CREATED");
  for (const json& v : r["versions"]) {
    std::printf("%-32s %-8s %-6s %12llu %24s\n", v["version"].get<std::string>().c_str(),
                v["kind"].get<std::string>().c_str(), v["size"].get<std::string>().c_str(),
                static_cast<unsigned long long>(v["size_bytes"].get<std::uint64_t>()),
                IsoTime(v["created_unix_s"].get<double>()).c_str());
  }
  return 0;
}

// --registry (required) and, where changes are made, --token-file, on each leaf command, so
// they can follow the command's own arguments.
void AddConnection(CLI::App* cmd, RegistryArgs& a, bool token, bool json_flag) {
  cmd->add_option("--registry", a.url, "registry base URL, e.g. http://127.0.0.1:8600")->required();
  config::AddTlsCaOption(*cmd, a.tls_ca);
  if (token) {
    cmd->add_option("--token-file", a.token_file,
                    "file holding the registry token (default: ERZ_REGISTRY_TOKEN)");
  }
  if (json_flag) cmd->add_flag("--json", a.json, "print JSON");
}

}  // namespace

Runner AddRegistryCommands(CLI::App& app) {
  auto a = std::make_shared<RegistryArgs>();
  CLI::App* reg = app.add_subcommand("registry", "the model registry (versions, aliases)");
  reg->require_subcommand(1);

  CLI::App* push = reg->add_subcommand("push", "upload a trained model (DATA/models/ID)");
  push->add_option("MODEL_ID", a->model, "model id")->required();
  AddConnection(push, *a, true, true);

  CLI::App* alias = reg->add_subcommand("alias", "aliases and their staged rollout");
  alias->require_subcommand(1);
  CLI::App* set = alias->add_subcommand("set", "point an alias at a version");
  set->add_option("ALIAS", a->alias, "alias name ([a-z0-9-], at most 64)")->required();
  set->add_option("VERSION", a->version, "version id")->required();
  set->add_option("--percent", a->percent,
                  "share of the robots that get it (the rest keep the "
                  "version the alias fully held before)")
      ->check(CLI::Range(0.0, 100.0))
      ->capture_default_str();
  set->add_option("--note", a->note, "why (kept in the alias log)");
  AddConnection(set, *a, true, true);
  CLI::App* min = alias->add_subcommand(
      "min-version", "the lowest version robots on the alias may run (\"\" clears it)");
  min->add_option("ALIAS", a->alias, "alias name")->required();
  min->add_option("VERSION", a->version, "version id that held the alias, or \"\"")->required();
  min->add_option("--note", a->note, "why (kept in the alias log)");
  AddConnection(min, *a, true, true);
  CLI::App* list = alias->add_subcommand("list", "list aliases");
  AddConnection(list, *a, false, true);
  CLI::App* log = alias->add_subcommand("log", "an alias's change log, oldest first");
  log->add_option("ALIAS", a->alias, "alias name")->required();
  AddConnection(log, *a, false, true);

  CLI::App* versions = reg->add_subcommand("versions", "list the registry's versions");
  AddConnection(versions, *a, false, true);

  return [=](const DataLocation& data) -> std::optional<int> {
    if (*push) return Push(data.DataDir("registry push", "models/"), *a);
    if (*set) return AliasSet(*a);
    if (*min) return AliasMinVersion(*a);
    if (*list) return AliasList(*a);
    if (*log) return AliasLog(*a);
    if (*versions) return Versions(*a);
    return std::nullopt;
  };
}

}  // namespace erz::fleetctl
