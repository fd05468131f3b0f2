#!/usr/bin/env bash
# The robot's binary carries no fleet-side code: fails when the edge-agent executable defines a
# symbol of the simulator, the pipeline, storage, the fleet CA (pki), nav's training half or
# SQLite.
# Usage: tests/edge_agent_symbols.sh path/to/edge-agent
set -euo pipefail
bin=${1:?usage: $0 path/to/edge-agent}
[ -x "$bin" ] || { echo "no executable at $bin" >&2; exit 1; }
defined=$(nm -C --defined-only "$bin")
[ -n "$defined" ] || { echo "nm found no symbols in $bin (stripped?)" >&2; exit 1; }
# The namespaces of the forbidden libraries, and SQLite's C API. The agent's own code and the
# libraries it may link (common, nav_core/nav_infer, registry client, edge, mission) are not here.
pattern='erz::(sim|pipeline|storage|pki)::|erz::nav::(Train|Relabel|MbraDataset|LogoNavDataset|LoadEpisodeData|SimulatorDepth)\b|\bsqlite3_'
if found=$(grep -E "$pattern" <<<"$defined" | head -20) && [ -n "$found" ]; then
  echo "$bin carries code it must not (first 20):" >&2
  echo "$found" >&2
  exit 1
fi
# The check must be able to fail: it recognizes the agent's own code.
grep -q 'erz::edge::' <<<"$defined" || { echo "no erz::edge:: symbols in $bin" >&2; exit 1; }
echo "edge-agent carries no simulator, pipeline, storage, training or SQLite code"
