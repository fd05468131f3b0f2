// The ports of an erz-sim started with --http-port-base 0: every rover and the simulator-only
// API bind a port the OS picks (so no test guesses a free port and binds it later), and erz-sim
// prints them at start, before "erz-sim ready":
//   rover-<i> http://127.0.0.1:<port>[ ...]
//   sim http://127.0.0.1:<port>
#pragma once

#include <map>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace erz::testing {

struct SimPorts {
  std::vector<int> rovers;  // by rover index
  int sim = 0;              // the simulator-only API
  std::string RoverUrl(int i) const { return "http://127.0.0.1:" + std::to_string(rovers.at(i)); }
  std::string SimUrl() const { return "http://127.0.0.1:" + std::to_string(sim); }
};

// Parses erz-sim's start-up output. Throws std::runtime_error (quoting the output) when a rover
// 0..n-1 or the sim line is missing.
inline SimPorts ParseSimPorts(const std::string& output) {
  const std::string prefix = "http://127.0.0.1:";
  std::map<int, int> rovers;
  SimPorts p;
  std::istringstream in(output);
  for (std::string line; std::getline(in, line);) {
    const auto at = line.find(' ' + prefix);
    if (at == std::string::npos) continue;
    const std::string name = line.substr(0, at);
    const int port = std::stoi(line.substr(at + 1 + prefix.size()));
    if (name == "sim") {
      p.sim = port;
    } else if (name.rfind("rover-", 0) == 0 && name.find(' ') == std::string::npos) {
      rovers[std::stoi(name.substr(6))] = port;
    }
  }
  for (const auto& [i, port] : rovers) {
    if (i != static_cast<int>(p.rovers.size())) break;
    p.rovers.push_back(port);
  }
  if (p.rovers.empty() || p.rovers.size() != rovers.size() || p.sim == 0) {
    throw std::runtime_error("erz-sim printed no complete set of ports:\n" + output);
  }
  return p;
}

}  // namespace erz::testing
