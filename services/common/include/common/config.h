// Service configuration from a config file plus command-line flags, on CLI11.
//
// Every service declares its options on a CLI::App, adds the common ones here and parses argv:
//
//   CLI::App app{"erz-sim: Earth Rover Zero simulator"};
//   erz::config::CommonOptions common;
//   int port = 8000;
//   app.add_option("--port", port, "HTTP port");
//   erz::config::AddCommonOptions(app, common);
//   if (!erz::config::ParseCommandLine(app, argc, argv)) return 0;  // --help was printed
//   erz::log::SetupLogging("erz-sim", common.log_level, common.log_format);
//
// A config file sets options by their long name without dashes (`port = 8001`, `log-level =
// "debug"`); options of a subcommand go in a [subcommand] section. A flag given on the command
// line always wins over the file.
#pragma once

#include <CLI/CLI.hpp>
#include <iostream>
#include <stdexcept>
#include <string>

namespace erz::config {

// Any problem with the command line or the config file. The message names the bad option, the
// bad value or the file, e.g. "--port: Value abc could not be converted" or
// "config file 'sim.toml': unknown option 'prot'".
class ConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct CommonOptions {
  std::string config_file;         // path given with --config; "" when none
  std::string log_level = "info";  // a name erz::log::ParseLevel accepts
  std::string log_format = "text";  // a name erz::log::ParseFormat accepts
};

// Adds to `app`:
//   --config FILE      read option values from FILE: INI when FILE ends in ".ini" (comments
//                      start with ';'), otherwise TOML (comments start with '#')
//   --log-level LEVEL  trace, debug, info, warn, error, critical or off (default: info)
//   --log-format F     text or json (one JSON object per line; default: text)
// and makes keys in the config file that match no option an error (typos otherwise go
// unnoticed). `options` must outlive the parse. Call once per app, before ParseCommandLine.
void AddCommonOptions(CLI::App& app, CommonOptions& options);

// Parses argv (argv[0] is the program name) into the options declared on `app`, reading the
// config file named by --config, if any, for options the command line did not set.
// Returns true when the service should run, false when --help was asked for (the help text has
// been written to `out`). Throws ConfigError on any error.
bool ParseCommandLine(CLI::App& app, int argc, const char* const* argv,
                      std::ostream& out = std::cout);

// The TLS flags every HTTP server and client takes (certificates from `fleetctl pki`):
//   --tls-cert F, --tls-key F  the server's PEM certificate chain and its unencrypted key: the
//                              port then speaks HTTPS only. Both or neither; each must exist.
// `what` names the port in the help text ("HTTP", "metrics"). The strings must outlive the parse.
void AddTlsServerOptions(CLI::App& app, std::string& cert_file, std::string& key_file,
                         const std::string& what);
//   --tls-ca F                 the PEM CA certificate (DIR/pki/ca.pem) that HTTPS servers this
//                              process calls must chain to; their host name is checked too.
void AddTlsCaOption(CLI::App& app, std::string& ca_file);
// The system's trust store is never used for the fleet's own services: throws ConfigError
// "<url_flag> https://...: needs --tls-ca ..." when `url` is https:// and `ca_file` is empty.
void RequireTlsCaForHttps(const std::string& url_flag, const std::string& url,
                          const std::string& ca_file);

}  // namespace erz::config
