// fleetctl's PKI commands: the fleet's CA and the certificates of its robots and services
// (pki/pki.h says what they hold and where they lie).
//
//   fleetctl --data DIR pki init [--days 3650] [--name "ERZ fleet CA"]
//   fleetctl --data DIR pki issue NAME --role robot|service [--dns HOST_OR_IP]... [--days 365]
//                                [--not-before UNIX_S]
//   fleetctl --data DIR pki list [--json]
//   fleetctl --data DIR pki dds NAME...     DDS Security: governance and NAME's permissions
//
// init writes DIR/pki/ca.pem (what clients take as --tls-ca) and DIR/pki/ca.key (mode 0600);
// issue writes DIR/pki/NAME.pem and NAME.key (mode 0600): a service's pair is what it takes as
// --tls-cert and --tls-key. Neither replaces what exists. list shows every certificate with its
// role, names, expiry and whether the CA vouches for it. dds writes DIR/pki/dds/governance.p7s
// and NAME.permissions.p7s for each NAME (pki/dds_security.h), what deploy/dds/secure.xml loads.
#include <cstdio>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "commands.h"
#include "pki/dds_security.h"
#include "pki/pki.h"

namespace erz::fleetctl {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

struct PkiArgs {
  std::string ca_name = pki::CaOptions{}.common_name;
  int ca_days = pki::CaOptions{}.days;
  std::string name, role;
  std::vector<std::string> names;
  int days = pki::IssueOptions{}.days;
  std::int64_t not_before = 0;
  bool json = false;
  std::vector<std::string> dds_names;
};

std::string PkiRoleText(const pki::CertificateInfo& info) {
  if (info.is_ca) return "ca";
  return info.role ? std::string(pki::RoleName(*info.role)) : "-";
}

std::string PkiJoined(const std::vector<std::string>& v) {
  std::string out;
  for (const auto& s : v) out += (out.empty() ? "" : ",") + s;
  return out.empty() ? "-" : out;
}

json PkiInfoJson(const pki::CertificateInfo& info) {
  return {{"name", info.common_name},
          {"role", PkiRoleText(info)},
          {"names", info.names},
          {"serial", info.serial_hex},
          {"not_before", IsoTime(static_cast<double>(info.not_before_unix_s))},
          {"not_after", IsoTime(static_cast<double>(info.not_after_unix_s))},
          {"cert_file", info.cert_file.string()},
          {"key_file", info.key_file.string()}};
}

int PkiInit(const fs::path& data, const PkiArgs& a) {
  const pki::CertificateInfo ca = pki::InitCa(data, {.common_name = a.ca_name, .days = a.ca_days});
  std::cout << "fleet CA '" << ca.common_name << "' valid until "
            << IsoTime(static_cast<double>(ca.not_after_unix_s)) << ": " << ca.cert_file.string()
            << " (give it to clients as --tls-ca), key " << ca.key_file.string() << "\n";
  return 0;
}

int PkiIssue(const fs::path& data, const PkiArgs& a) {
  const pki::CertificateInfo c = pki::Issue(
      data, {.name = a.name,
             .role = pki::ParseRole(a.role),
             .names = a.names,
             .days = a.days,
             .not_before_unix_s = a.not_before});
  if (a.json) {
    std::cout << PkiInfoJson(c).dump() << std::endl;
    return 0;
  }
  std::cout << "issued '" << c.common_name << "' (" << PkiRoleText(c) << ", names "
            << PkiJoined(c.names) << ") valid until "
            << IsoTime(static_cast<double>(c.not_after_unix_s)) << ": " << c.cert_file.string()
            << ", key " << c.key_file.string() << "\n";
  return 0;
}

int PkiList(const fs::path& data, const PkiArgs& a) {
  const std::vector<pki::ListedCertificate> all = pki::List(data);
  if (a.json) {
    json out = json::array();
    for (const auto& l : all) {
      json j = PkiInfoJson(l.info);
      j["status"] = l.status;
      out.push_back(std::move(j));
    }
    std::cout << out.dump() << std::endl;
    return 0;
  }
  std::printf("%-24s %-8s %-24s %-30s %s\n", "NAME", "ROLE", "NOT AFTER", "NAMES", "STATUS");
  for (const auto& l : all) {
    std::printf("%-24s %-8s %-24s %-30s %s\n", l.info.common_name.c_str(),
                PkiRoleText(l.info).c_str(),
                IsoTime(static_cast<double>(l.info.not_after_unix_s)).c_str(),
                PkiJoined(l.info.names).c_str(), l.status.c_str());
  }
  return 0;
}

int PkiDds(const fs::path& data, const PkiArgs& a) {
  std::cout << "governance: " << pki::WriteDdsGovernance(data).string() << "\n";
  for (const std::string& name : a.dds_names) {
    std::cout << "permissions of '" << name
              << "': " << pki::WriteDdsPermissions(data, name).string() << "\n";
  }
  return 0;
}

}  // namespace

Runner AddPkiCommands(CLI::App& app) {
  auto a = std::make_shared<PkiArgs>();
  CLI::App* pki_cmd =
      app.add_subcommand("pki", "the fleet's CA and the certificates of robots and services");
  pki_cmd->require_subcommand(1);

  CLI::App* init = pki_cmd->add_subcommand("init", "make the fleet CA (DATA/pki/ca.pem, ca.key)");
  init->add_option("--name", a->ca_name, "the CA's common name")->capture_default_str();
  init->add_option("--days", a->ca_days, "validity in days")
      ->check(CLI::Range(1, 36500))
      ->capture_default_str();

  CLI::App* issue = pki_cmd->add_subcommand(
      "issue", "issue a certificate signed by the fleet CA (DATA/pki/NAME.pem, NAME.key)");
  issue->add_option("NAME", a->name, "robot id or service name, e.g. rover-3, registry")
      ->required();
  issue->add_option("--role", a->role, "robot or service (named in the certificate's OU)")
      ->required()
      ->check(CLI::IsMember({"robot", "service"}));
  issue->add_option("--dns", a->names,
                    "a host name or IP address the certificate serves under (repeatable; a "
                    "service needs one)");
  issue->add_option("--days", a->days, "validity in days")
      ->check(CLI::Range(1, 36500))
      ->capture_default_str();
  issue->add_option("--not-before", a->not_before,
                    "valid from this time, Unix seconds (default: now): later for a replacement "
                    "issued ahead, earlier to backdate");
  issue->add_flag("--json", a->json, "print JSON");

  CLI::App* list = pki_cmd->add_subcommand("list", "list the certificates and check them");
  list->add_flag("--json", a->json, "print JSON");

  CLI::App* dds = pki_cmd->add_subcommand(
      "dds", "DDS Security: sign the governance and the permissions of certificates NAME...");
  dds->add_option("NAME", a->dds_names, "certificate names (robots and services)")->required();

  return [=](const DataLocation& data) -> std::optional<int> {
    if (*init) return PkiInit(data.DataDir("pki init", "pki/"), *a);
    if (*issue) return PkiIssue(data.DataDir("pki issue", "pki/"), *a);
    if (*list) return PkiList(data.DataDir("pki list", "pki/"), *a);
    if (*dds) return PkiDds(data.DataDir("pki dds", "pki/"), *a);
    return std::nullopt;
  };
}

}  // namespace erz::fleetctl
