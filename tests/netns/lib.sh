#!/bin/bash
# Helpers shared by the namespace tests (fleet_netns_test.sh, faults_test.sh), sourced by them:
# hosts as Linux network namespaces on one bridge, the real programs in them, PostgreSQL on a
# host of its own, cleanup that also runs from a watchdog after a SIGKILL, waits with deadlines,
# and the robots' own account (their spool's status) to judge the store by.
#
# The sourcing script sets, before calling what needs them:
#   LOG_PREFIX  the word its lines start with ("netns", "faults")
#   SRC BIN     the source tree and the programs' folder
#   RUN PREFIX  the run's folder and its namespaces' name prefix (netns_begin_run sets them)
#   ADDR HOSTS  an associative array host -> address on $SUBNET.0/24, and the host names
# shellcheck disable=SC2015,SC2013  # `A && B || fail ...` is meant: fail exits

PG_BIN=/usr/lib/postgresql/15/bin
SUBNET=10.77.0

# netns_cleanup_run RUN PREFIX: stops the run's PostgreSQL, kills every process in its
# namespaces, deletes them, unmounts what the run mounted below RUN and removes RUN (kept with
# ERZ_NETNS_KEEP=1).
netns_cleanup_run() {
  local run="$1" prefix="$2" ns pids mnt
  if [[ -f "$run/pg/data/postmaster.pid" ]]; then
    runuser -u postgres -- "$PG_BIN/pg_ctl" -D "$run/pg/data" -m immediate -w stop \
      >/dev/null 2>&1
  fi
  for ns in $(ip netns list 2>/dev/null | awk '{print $1}' | grep -F -- "$prefix-"); do
    pids=$(ip netns pids "$ns" 2>/dev/null)
    # shellcheck disable=SC2086  # one word per pid
    [[ -n "$pids" ]] && kill -9 $pids 2>/dev/null
  done
  for ns in $(ip netns list 2>/dev/null | awk '{print $1}' | grep -F -- "$prefix-"); do
    ip netns del "$ns" 2>/dev/null
  done
  # Deepest first; lazily, in case a killed process's file is still being closed.
  for mnt in $(awk -v r="$run/" 'index($2, r) == 1 {print $2}' /proc/mounts | sort -r); do
    umount -l "$mnt" 2>/dev/null
  done
  if [[ "${ERZ_NETNS_KEEP:-0}" == 1 ]]; then
    echo "${LOG_PREFIX:-netns}: kept $run"
  else
    rm -rf "$run"
  fi
}

fail() {
  echo "$LOG_PREFIX: FAILED: $*" >&2
  exit 1
}

# netns_require TOOLS... / PROGRAMS: root, the tools, PostgreSQL 15 and the programs in $BIN.
netns_require() {
  local tool prog
  [[ $(id -u) -eq 0 ]] || fail "this test needs root (ip netns, veth, a bridge); run it as root"
  for tool in ip runuser psql sha256sum python3 "$@"; do
    command -v "$tool" >/dev/null || fail "'$tool' is missing (scripts/setup installs it)"
  done
  for tool in initdb pg_ctl postgres; do
    [[ -x "$PG_BIN/$tool" ]] || fail "$PG_BIN/$tool is missing: install postgresql-15 (scripts/setup)"
  done
  for prog in erz-sim edge-agent ingest worker registry fleetctl dds-probe; do
    [[ -x "$BIN/$prog" ]] || fail "$BIN/$prog is not built"
  done
  id postgres >/dev/null 2>&1 || fail "the 'postgres' user is missing (installed with postgresql-15)"
}

# netns_begin_run SCRIPT: the run's folder and prefix, the exit trap and the watchdog. SCRIPT
# is the sourcing script's path; the watchdog runs `SCRIPT --cleanup RUN PREFIX` once this
# shell is gone (a SIGKILL, ctest's timeout, runs no trap).
netns_begin_run() {
  PREFIX="erz-$$-$RANDOM"
  RUN=$(mktemp -d /tmp/erz-netns.XXXXXX) || fail "mktemp"
  chmod 755 "$RUN"  # PostgreSQL runs as postgres below it
  WATCHDOG_PID=""
  trap netns_on_exit EXIT
  trap 'exit 130' INT
  trap 'exit 143' TERM
  # shellcheck disable=SC2016  # $1..$4 are the watchdog's own arguments
  setsid bash -c 'while kill -0 "$1" 2>/dev/null; do sleep 1; done; exec "$2" --cleanup "$3" "$4"' \
    watchdog $$ "$(realpath "$1")" "$RUN" "$PREFIX" </dev/null >/dev/null 2>&1 &
  WATCHDOG_PID=$!
  mkdir -p "$RUN/logs" "$RUN/blobs"
  # shellcheck disable=SC2034  # the sourcing script's
  T_START=$(now)
}

netns_on_exit() {
  local rc=$? log
  trap - EXIT INT TERM
  if [[ $rc -ne 0 ]]; then
    for log in "$RUN"/logs/*.log "$RUN"/pg/server.log; do
      [[ -f "$log" ]] || continue
      # Without Cyclone's line per datagram it could not send while a link was down.
      echo "--- last lines of $log (Cyclone's failed sends left out)" >&2
      grep -v 'ddsi_udp_conn_write' "$log" | tail -n 25 >&2
    done
  fi
  [[ -n "$WATCHDOG_PID" ]] && kill "$WATCHDOG_PID" 2>/dev/null
  netns_cleanup_run "$RUN" "$PREFIX"
  exit "$rc"
}

now() { date +%s.%N; }
elapsed() { python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$1" "$2"; }
# sleep_until_after T SECONDS: sleeps until SECONDS have passed since T (a duration the test
# sets, not a condition to wait for).
sleep_until_after() {
  sleep "$(python3 -c "import sys; print(max(0.0, float(sys.argv[2]) - (float(sys.argv[3]) - float(sys.argv[1]))))" \
    "$1" "$2" "$(now)")"
}

# wait_for SECONDS WHAT COMMAND...: runs COMMAND every 0.2 s until it succeeds; fails naming
# WHAT when SECONDS pass first.
wait_for() {
  local timeout_s="$1" what="$2"
  shift 2
  local deadline=$(($(date +%s%N) + timeout_s * 1000000000))
  until "$@"; do
    (($(date +%s%N) < deadline)) || fail "$what (not within $timeout_s s)"
    sleep 0.2
  done
}

# --- the network ---

ns() { echo "$PREFIX-$1"; }

# netns_make_network: the switch namespace with a bridge, and a namespace per host in HOSTS
# with eth0 on it at ADDR[host]. Both ends of each veth are made inside namespaces: nothing of
# this run ever appears in the root one. The switch's end of HOST's cable is p-HOST.
netns_make_network() {
  local h
  SW="$PREFIX-switch"
  ip netns add "$SW" || fail "ip netns add $SW"
  ip -n "$SW" link add br0 type bridge || fail "cannot create a bridge in $SW"
  ip -n "$SW" link set br0 up
  for h in "${HOSTS[@]}"; do
    ip netns add "$(ns "$h")" || fail "ip netns add $(ns "$h")"
    ip -n "$SW" link add "p-$h" type veth peer name eth0 netns "$(ns "$h")" ||
      fail "cannot create the veth pair of $h"
    ip -n "$SW" link set "p-$h" master br0 up
    ip -n "$(ns "$h")" addr add "${ADDR[$h]}/24" dev eth0
    ip -n "$(ns "$h")" link set eth0 up
    ip -n "$(ns "$h")" link set lo up
  done
  TAG="$LOG_PREFIX-$$-$RANDOM"
}

# in_host HOST PROG ARGS...: runs a program on a host, without the caller's CYCLONEDDS_URI and
# with this run's DDS discovery tag (it_env.h's rule: every run its own Tag).
in_host() {
  local h="$1"
  shift
  ip netns exec "$(ns "$h")" env -u CYCLONEDDS_URI ERZ_DDS_TAG="$TAG" "$@"
}

# start HOST NAME PROG ARGS...: a program in the background on HOST, its output in logs/NAME.log.
start() {
  local h="$1" name="$2"
  shift 2
  in_host "$h" "$@" >>"$RUN/logs/$name.log" 2>&1 &
}
log_has() { grep -q -- "$2" "$RUN/logs/$1.log" 2>/dev/null; }

# netns_dds_config HOSTS...: $RUN/dds.xml, deploy/dds/lan.xml made unicast only with the
# given DDS hosts as <Peers>; sets DDS.
netns_dds_config() {
  local h peers=""
  DDS="$RUN/dds.xml"
  for h in "$@"; do peers+="<Peer Address=\"${ADDR[$h]}\"/>"; done
  sed -e 's|<AllowMulticast>spdp</AllowMulticast>|<AllowMulticast>false</AllowMulticast>|' \
      -e "s|<Discovery>|<Discovery><Peers>$peers</Peers>|" "$SRC/deploy/dds/lan.xml" >"$DDS"
  grep -q '<AllowMulticast>false' "$DDS" && grep -q '<Peers>' "$DDS" ||
    fail "deploy/dds/lan.xml no longer has <AllowMulticast>spdp and <Discovery> to edit"
}

# netns_start_postgres: PostgreSQL on host db (TCP on its address, the test subnet trusted);
# sets STORE (the services' URL). sql QUERY reads it over the Unix socket, no network.
netns_start_postgres() {
  install -d -o postgres -g postgres -m 700 "$RUN/pg"
  runuser -u postgres -- "$PG_BIN/initdb" -D "$RUN/pg/data" -U erz -A trust -E UTF8 --locale=C \
    --no-sync >"$RUN/logs/initdb.log" 2>&1 || fail "initdb: $(cat "$RUN/logs/initdb.log")"
  cat >>"$RUN/pg/data/postgresql.conf" <<PGCONF
listen_addresses = '${ADDR[db]}'
unix_socket_directories = '$RUN/pg'
port = 5432
fsync = off
synchronous_commit = off
full_page_writes = off
max_connections = 100
PGCONF
  echo "host all erz $SUBNET.0/24 trust" >>"$RUN/pg/data/pg_hba.conf"
  ip netns exec "$(ns db)" runuser -u postgres -- "$PG_BIN/pg_ctl" -D "$RUN/pg/data" \
    -l "$RUN/pg/server.log" -w -t 30 start >"$RUN/logs/pg_ctl.log" 2>&1 ||
    fail "PostgreSQL did not start: $(cat "$RUN/logs/pg_ctl.log" "$RUN/pg/server.log")"
  STORE="postgresql://erz@${ADDR[db]}:5432/postgres"
}
sql() { psql -X -q -t -A -v ON_ERROR_STOP=1 "host=$RUN/pg port=5432 user=erz dbname=postgres" -c "$1"; }

# --- models, robots, episodes, jobs ---

# netns_make_model DIR: a LogoNav version as training would leave it (nav/model_store.h) under
# DIR; sets MODEL. Robots without libtorch download and verify it but cannot run it, so in
# libtorch builds it is a real (random-init) network, which they also load and smoke-test.
netns_make_model() {
  local dir="$1" sha
  if in_host db "$BIN/fleetctl" --data "$dir" models init logonav --json --seed 1 \
      >"$RUN/model.json" 2>"$RUN/logs/models-init.log"; then
    MODEL=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["model"])' "$RUN/model.json")
  else
    grep -qi torch "$RUN/logs/models-init.log" ||
      fail "fleetctl models init failed: $(cat "$RUN/logs/models-init.log")"
    head -c 65536 /dev/urandom >"$RUN/weights.pt"
    sha=$(sha256sum "$RUN/weights.pt" | cut -d' ' -f1)
    MODEL="logonav-small-${sha:0:12}"
    mkdir -p "$dir/models/$MODEL"
    mv "$RUN/weights.pt" "$dir/models/$MODEL/weights.pt"
    cat >"$dir/models/$MODEL/manifest.json" <<MANIFEST
{"format": 1, "id": "$MODEL", "kind": "logonav", "size": "small", "architecture": {},
 "normalization": {}, "training": {}, "lineage": {"note": "$LOG_PREFIX test"}, "metrics": {},
 "weights_file": "weights.pt", "weights_sha256": "$sha", "created_unix_s": $(date +%s)}
MANIFEST
  fi
  [[ -n "$MODEL" ]] || fail "no model to push"
}
fleetctl_op() { in_host db "$BIN/fleetctl" "$@" 2>>"$RUN/logs/fleetctl.log"; }

# robot_has_model ROBOT MODELS_DIR: models/<version>/ is published by rename once downloaded
# and verified (RegistryClient::FetchVersion), with the registry's signature beside the manifest.
robot_has_model() {
  local d="$RUN/$1/models/models/$MODEL"
  [[ -f "$d/signature" && -f "$d/manifest.json" ]] &&
    [[ "$(sha256sum <"$d/weights.pt" | cut -d' ' -f1)" == \
       "$(sha256sum <"$2/models/$MODEL/weights.pt" | cut -d' ' -f1)" ]]
}

# drive ROBOT SESSION COMMANDS: a teleop session of COMMANDS commands at 10 Hz, published on
# the robot's host (as a nearby gamer would); the episode ends 1 s after the last one.
drive() {
  in_host "$1" "$BIN/dds-probe" pub --topic teleop_command --robot-id "$1" --session-id "$2" \
    --count "$3" --interval-ms 100 --config "$DDS" --timeout-s 20 \
    >>"$RUN/logs/$1-drive.log" 2>&1
}
# robot_status ROBOT FIELD: the robot's own account of what it recorded and still has to
# deliver (its spool; -1 when unreadable). The spool folder is $RUN/ROBOT/spool.
robot_status() {
  "$BIN/edge-agent" --spool "$RUN/$1/spool" status --json 2>/dev/null |
    python3 -c 'import json,sys; print(json.load(sys.stdin).get(sys.argv[1], -1))' "$2"
}
stored_complete() {  # stored_complete ROBOT N: N complete episodes of ROBOT in the database
  [[ "$(sql "SELECT COUNT(*) FROM episodes WHERE robot_id = '$1' AND status = 'complete'")" \
     == "$2" ]]
}
delivered() {  # delivered ROBOT N: N episodes recorded, all stored, nothing pending
  [[ "$(robot_status "$1" episodes_recorded)" == "$2" && "$(robot_status "$1" chunks_pending)" == 0 ]] &&
    stored_complete "$1" "$2"
}
# Every job done, and per stored episode one job per stage (none missing: each episode's
# filter schedules its smooth, which schedules its labels).
pipeline_done() {
  local n_episodes
  n_episodes=$(sql "SELECT COUNT(*) FROM episodes WHERE status = 'complete'")
  [[ "$(sql "SELECT COUNT(*) FROM jobs WHERE state <> 'done'")" == 0 ]] &&
    [[ "$(sql "SELECT COUNT(*) FROM jobs WHERE kind IN ('filter', 'smooth', 'labels')")" \
       == $((3 * n_episodes)) ]]
}
enqueue_sleep() {  # enqueue_sleep SECONDS: prints the new job's id
  fleetctl_op --store "$STORE" --blobs "$RUN/blobs" jobs enqueue sleep \
    --payload "{\"seconds\": $1}" --json |
    python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])'
}
