#!/usr/bin/env bash
# The systemd units in deploy/systemd/ are valid and stay hardened: `systemd-analyze verify` on
# each, and `systemd-analyze security --offline=yes` under an exposure ceiling per unit (the
# regression bars: what the units score now, rounded up a little). Works without a booted systemd
# (containers, CI): verify runs with --man=no --generators=no on copies of the units whose
# /opt/erz/bin/ is replaced by the build's bin dir, because verify fails a unit whose ExecStart
# does not exist (which also proves each unit names a program the build makes).
# Usage: tests/deploy/systemd_units_test.sh SOURCE_DIR BIN_DIR
set -euo pipefail
src=${1:?usage: $0 SOURCE_DIR BIN_DIR}
bin=${2:?usage: $0 SOURCE_DIR BIN_DIR}
analyze=$(command -v systemd-analyze) || { echo "systemd-analyze not found (scripts/setup installs systemd)" >&2; exit 1; }
units_dir=$src/deploy/systemd
# unit -> highest accepted "Overall exposure level" (0.0 safest .. 10.0; "OK" is below 3.0).
declare -A ceiling=(
  [erz-edge-agent.service]=1.2
  [erz-ingest.service]=1.2
  [erz-worker@.service]=1.2
  [erz-registry.service]=1.2
  [erz-fleetd.service]=1.2
)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
failed=0
# Every unit in the folder has a ceiling, and every ceiling a unit.
for path in "$units_dir"/*.service; do
  unit=$(basename "$path")
  [ -n "${ceiling[$unit]:-}" ] || { echo "FAIL $unit: no exposure ceiling in $0" >&2; failed=1; }
done
for unit in "${!ceiling[@]}"; do
  [ -f "$units_dir/$unit" ] || { echo "FAIL $unit: missing from $units_dir" >&2; failed=1; continue; }
  sed "s#/opt/erz/bin/#$bin/#g" "$units_dir/$unit" > "$work/$unit"
  if ! out=$("$analyze" verify --man=no --generators=no "$work/$unit" 2>&1) || [ -n "$out" ]; then
    # verify also reports ignored (misspelled, unknown) settings without failing: any output fails.
    echo "FAIL $unit: systemd-analyze verify:" >&2; echo "$out" >&2; failed=1
  fi
  score=$("$analyze" security --offline=yes "$work/$unit" 2>&1 |
          sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p')
  if [ -z "$score" ]; then
    echo "FAIL $unit: no exposure level in systemd-analyze security's output" >&2; failed=1
  elif awk -v s="$score" -v c="${ceiling[$unit]}" 'BEGIN { exit !(s > c) }'; then
    echo "FAIL $unit: exposure $score is above its ceiling ${ceiling[$unit]}" >&2; failed=1
  else
    echo "ok   $unit: verified, exposure $score (ceiling ${ceiling[$unit]})"
  fi
done
# The checks must be able to fail: a broken unit (a misspelled setting and a program that does
# not exist) fails verify, and an unhardened one scores above every ceiling.
printf '[Service]\nTyppe=notify\nExecStart=%s/no-such-program\n' "$work" > "$work/erz-broken.service"
if out=$("$analyze" verify --man=no --generators=no "$work/erz-broken.service" 2>&1) && [ -z "$out" ]; then
  echo "FAIL: verify accepted a broken unit" >&2; failed=1
fi
printf '[Service]\nExecStart=%s/ingest\n' "$bin" > "$work/erz-bare.service"
bare=$("$analyze" security --offline=yes "$work/erz-bare.service" 2>&1 |
       sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p')
if [ -z "$bare" ] || awk -v s="$bare" 'BEGIN { exit !(s <= 1.2) }'; then
  echo "FAIL: an unhardened unit scored '$bare'" >&2; failed=1
fi
[ "$failed" -eq 0 ] || exit 1
echo "all ${#ceiling[@]} units verified and under their exposure ceilings (a bare unit: $bare)"
