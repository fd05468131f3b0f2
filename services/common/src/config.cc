// Config file + flags parsing of config.h.
#include "common/config.h"

#include <memory>
#include <string_view>

#include "common/log.h"

namespace erz::config {

namespace {

// The --config value as written on the command line, found before CLI11 parses so that the
// right file format can be chosen up front.
std::string FindConfigArgument(int argc, const char* const* argv) {
  constexpr std::string_view kFlag = "--config";
  std::string file;
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    if (arg == "--") break;
    if (arg == kFlag && i + 1 < argc) {
      file = argv[i + 1];
    } else if (arg.size() > kFlag.size() && arg.substr(0, kFlag.size() + 1) == "--config=") {
      file = std::string(arg.substr(kFlag.size() + 1));
    }
  }
  return file;
}

bool EndsWith(std::string_view s, std::string_view suffix) {
  return s.size() >= suffix.size() && s.substr(s.size() - suffix.size()) == suffix;
}

}  // namespace

void AddCommonOptions(CLI::App& app, CommonOptions& options) {
  CLI::Option* config =
      app.set_config("--config", "", "Read option values from FILE (TOML, or INI if *.ini)");
  config->type_name("FILE");
  config->each([&options](const std::string& file) { options.config_file = file; });

  const CLI::Validator level_check(
      [](std::string& value) -> std::string {
        try {
          log::ParseLevel(value);
          return {};
        } catch (const std::invalid_argument& e) {
          return e.what();
        }
      },
      "LEVEL", "log level");
  app.add_option("--log-level", options.log_level,
                 "trace, debug, info, warn, error, critical or off")
      ->check(level_check)
      ->capture_default_str();
  const CLI::Validator format_check(
      [](std::string& value) -> std::string {
        try {
          log::ParseFormat(value);
          return {};
        } catch (const std::invalid_argument& e) {
          return e.what();
        }
      },
      "FORMAT", "log format");
  app.add_option("--log-format", options.log_format,
                 "text, or json: one JSON object per line (time, level, logger, message)")
      ->check(format_check)
      ->capture_default_str();

  app.allow_config_extras(CLI::config_extras_mode::error);
}

bool ParseCommandLine(CLI::App& app, int argc, const char* const* argv, std::ostream& out) {
  const std::string file = FindConfigArgument(argc, argv);
  if (EndsWith(file, ".ini")) {
    app.config_formatter(std::make_shared<CLI::ConfigINI>());
  } else {
    app.config_formatter(std::make_shared<CLI::ConfigTOML>());
  }
  try {
    app.parse(argc, argv);
    return true;
  } catch (const CLI::CallForHelp&) {
    out << app.help();
    return false;
  } catch (const CLI::CallForAllHelp&) {
    out << app.help("", CLI::AppFormatMode::All);
    return false;
  } catch (const CLI::ConfigError& e) {
    // CLI11 words an unknown key as "INI was not able to parse KEY", even for TOML.
    std::string message = e.what();
    constexpr std::string_view kUnknown = "INI was not able to parse ";
    if (message.rfind(kUnknown, 0) == 0) {
      message = "unknown option '" + message.substr(kUnknown.size()) + "'";
    }
    throw ConfigError("config file '" + file + "': " + message);
  } catch (const CLI::FileError& e) {
    throw ConfigError(std::string("config file: ") + e.what());
  } catch (const CLI::ParseError& e) {
    std::string message = e.what();
    if (!file.empty()) message += " (command line or config file '" + file + "')";
    throw ConfigError(message);
  }
}

void AddTlsServerOptions(CLI::App& app, std::string& cert_file, std::string& key_file,
                         const std::string& what) {
  auto* cert = app.add_option("--tls-cert", cert_file,
                              "PEM certificate chain: the " + what +
                                  " port speaks HTTPS only (with --tls-key)")
                   ->check(CLI::ExistingFile);
  auto* key = app.add_option("--tls-key", key_file, "PEM private key of --tls-cert (unencrypted)")
                  ->check(CLI::ExistingFile);
  cert->needs(key);
  key->needs(cert);
}

void AddTlsCaOption(CLI::App& app, std::string& ca_file) {
  app.add_option("--tls-ca", ca_file,
                 "PEM CA certificate (the fleet's DIR/pki/ca.pem) that https:// servers must "
                 "chain to; the system's trust store is not used")
      ->check(CLI::ExistingFile);
}

void RequireTlsCaForHttps(const std::string& url_flag, const std::string& url,
                          const std::string& ca_file) {
  if (url.rfind("https://", 0) == 0 && ca_file.empty()) {
    throw ConfigError(url_flag + " " + url +
                      ": needs --tls-ca FILE, the fleet CA's certificate (DIR/pki/ca.pem) to "
                      "verify the server against; the system's trust store is not used");
  }
}

}  // namespace erz::config
