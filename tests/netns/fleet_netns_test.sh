#!/bin/bash
# shellcheck disable=SC2015  # `A && B || fail ...` is meant: fail exits
# The fleet on many hosts, for real, on one machine (issue 16 item 4): eight Linux network
# namespaces on one bridge, each a host of its own with an address of its own, and the real
# programs in them:
#
#   db        10.77.0.10   PostgreSQL (TCP on this address only; pg_hba: the test subnet)
#   ingest    10.77.0.11   ingest
#   worker1   10.77.0.21   worker          worker2   10.77.0.22   worker
#   registry  10.77.0.30   registry (HTTP on this address)
#   robot1-3  10.77.0.41-43  erz-sim (one rover, on the host's loopback) + edge-agent
#
# The bridge lives in a ninth namespace (the switch), so the machine's own network gets no
# address, route or interface from this test. DDS runs with deploy/dds/lan.xml, made unicast
# only (multicast off, the DDS hosts as <Peers>); HTTP (registry, PostgreSQL's TCP) goes over
# the hosts' addresses. Every service gets --store postgresql://...@10.77.0.10 and one shared
# --blobs folder (the "one path mounted by every host" of storage/README.md). The test itself
# reads the database over PostgreSQL's Unix socket (a file, not the network) to judge.
#
# It checks that
#   1. a model pushed to the registry (fleetctl registry push, alias stable at 100 %) reaches
#      every robot: downloaded, signed and verified in its model store;
#   2. every episode recorded on the robots (teleop sessions from dds-probe) is stored once,
#      complete, with every sample the robot recorded and none twice;
#   3. every pipeline job (filter, smooth, labels per episode, plus sleep jobs) is done, exactly
#      once across the two worker hosts (one "done" in the workers' logs per job);
#   4. with worker1's processes killed with SIGKILL while they hold a job, and robot3's link
#      down for 60 s (ip link set eth0 down, after it recorded an episode), nothing is lost or
#      duplicated once they are back: the killed job is done by its second attempt, robot3's
#      episode is stored after the link comes back.
# It prints the time for the model to reach all robots and the time to recover (all episodes
# stored) after the link came back.
#
# Usage: fleet_netns_test.sh SOURCE_DIR BIN_DIR   (as root; ctest runs it, label netns)
# Namespaces are named erz-<pid>-<random>-<host>, so parallel or leftover runs never collide;
# they, their processes, the PostgreSQL server and the run's folder are removed on every exit
# (a trap; a watchdog in its own session does it when this script is killed with SIGKILL).
# ERZ_NETNS_KEEP=1 keeps the run's folder (logs) for a look after a failure.
set -uo pipefail

# --- cleanup (also the watchdog's entry point: fleet_netns_test.sh --cleanup RUN PREFIX) ---

PG_BIN=/usr/lib/postgresql/15/bin

cleanup_run() {
  local run="$1" prefix="$2" ns pids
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
  if [[ "${ERZ_NETNS_KEEP:-0}" == 1 ]]; then
    echo "netns: kept $run"
  else
    rm -rf "$run"
  fi
}

if [[ "${1:-}" == --cleanup ]]; then
  cleanup_run "$2" "$3"
  exit 0
fi

if [[ $# -ne 2 ]]; then
  echo "usage: $0 SOURCE_DIR BIN_DIR" >&2
  exit 2
fi
SRC=$(realpath "$1")
BIN=$(realpath "$2")

fail() {
  echo "netns: FAILED: $*" >&2
  exit 1
}

[[ $(id -u) -eq 0 ]] || fail "this test needs root (ip netns, veth, a bridge); run it as root"
for tool in ip runuser psql sha256sum python3; do
  command -v "$tool" >/dev/null || fail "'$tool' is missing (iproute2, util-linux, postgresql-client)"
done
for tool in initdb pg_ctl postgres; do
  [[ -x "$PG_BIN/$tool" ]] || fail "$PG_BIN/$tool is missing: install postgresql-15 (scripts/setup)"
done
for prog in erz-sim edge-agent ingest worker registry fleetctl dds-probe; do
  [[ -x "$BIN/$prog" ]] || fail "$BIN/$prog is not built"
done
id postgres >/dev/null 2>&1 || fail "the 'postgres' user is missing (installed with postgresql-15)"

PREFIX="erz-$$-$RANDOM"
RUN=$(mktemp -d /tmp/erz-netns.XXXXXX) || fail "mktemp"
chmod 755 "$RUN"  # PostgreSQL runs as postgres below it
WATCHDOG_PID=""

on_exit() {
  local rc=$?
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
  cleanup_run "$RUN" "$PREFIX"
  exit "$rc"
}
trap on_exit EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
# A SIGKILL (ctest's timeout) runs no trap: the watchdog, in a session of its own, cleans up
# once this script is gone.
# shellcheck disable=SC2016  # $1..$4 are the watchdog's own arguments
setsid bash -c 'while kill -0 "$1" 2>/dev/null; do sleep 1; done; exec "$2" --cleanup "$3" "$4"' \
  watchdog $$ "$(realpath "$0")" "$RUN" "$PREFIX" </dev/null >/dev/null 2>&1 &
WATCHDOG_PID=$!

mkdir -p "$RUN/logs" "$RUN/blobs"
T_START=$(date +%s.%N)
now() { date +%s.%N; }
elapsed() { python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$1" "$2"; }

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

SUBNET=10.77.0
declare -A ADDR=([db]=$SUBNET.10 [ingest]=$SUBNET.11 [worker1]=$SUBNET.21 [worker2]=$SUBNET.22
                 [registry]=$SUBNET.30 [robot1]=$SUBNET.41 [robot2]=$SUBNET.42
                 [robot3]=$SUBNET.43)
HOSTS=(db ingest worker1 worker2 registry robot1 robot2 robot3)
ROBOTS=(robot1 robot2 robot3)
SW="$PREFIX-switch"
ns() { echo "$PREFIX-$1"; }

ip netns add "$SW" || fail "ip netns add $SW"
ip -n "$SW" link add br0 type bridge || fail "cannot create a bridge in $SW"
ip -n "$SW" link set br0 up
for h in "${HOSTS[@]}"; do
  ip netns add "$(ns "$h")" || fail "ip netns add $(ns "$h")"
  # Both ends are made inside the namespaces: nothing of this run ever appears in the root one.
  ip -n "$SW" link add "p-$h" type veth peer name eth0 netns "$(ns "$h")" ||
    fail "cannot create the veth pair of $h"
  ip -n "$SW" link set "p-$h" master br0 up
  ip -n "$(ns "$h")" addr add "${ADDR[$h]}/24" dev eth0
  ip -n "$(ns "$h")" link set eth0 up
  ip -n "$(ns "$h")" link set lo up
done

# in HOST PROG ARGS...: runs a program on a host, without the caller's CYCLONEDDS_URI and with
# this run's DDS discovery tag (it_env.h's rule: every run its own Tag).
TAG="netns-$$-$RANDOM"
in_host() {
  local h="$1"
  shift
  ip netns exec "$(ns "$h")" env -u CYCLONEDDS_URI ERZ_DDS_TAG="$TAG" "$@"
}

# --- DDS: deploy/dds/lan.xml, unicast only, the DDS hosts as peers ---

DDS="$RUN/dds.xml"
PEERS=""
for h in ingest registry "${ROBOTS[@]}"; do PEERS+="<Peer Address=\"${ADDR[$h]}\"/>"; done
sed -e 's|<AllowMulticast>spdp</AllowMulticast>|<AllowMulticast>false</AllowMulticast>|' \
    -e "s|<Discovery>|<Discovery><Peers>$PEERS</Peers>|" "$SRC/deploy/dds/lan.xml" >"$DDS"
grep -q '<AllowMulticast>false' "$DDS" && grep -q '<Peers>' "$DDS" ||
  fail "deploy/dds/lan.xml no longer has <AllowMulticast>spdp and <Discovery> to edit"

# --- db host: PostgreSQL on 10.77.0.10 ---

install -d -o postgres -g postgres -m 700 "$RUN/pg"
runuser -u postgres -- "$PG_BIN/initdb" -D "$RUN/pg/data" -U erz -A trust -E UTF8 --locale=C \
  --no-sync >"$RUN/logs/initdb.log" 2>&1 || fail "initdb: $(cat "$RUN/logs/initdb.log")"
cat >>"$RUN/pg/data/postgresql.conf" <<EOF
listen_addresses = '${ADDR[db]}'
unix_socket_directories = '$RUN/pg'
port = 5432
fsync = off
synchronous_commit = off
full_page_writes = off
max_connections = 100
EOF
echo "host all erz $SUBNET.0/24 trust" >>"$RUN/pg/data/pg_hba.conf"
ip netns exec "$(ns db)" runuser -u postgres -- "$PG_BIN/pg_ctl" -D "$RUN/pg/data" \
  -l "$RUN/pg/server.log" -w -t 30 start >"$RUN/logs/pg_ctl.log" 2>&1 ||
  fail "PostgreSQL did not start: $(cat "$RUN/logs/pg_ctl.log" "$RUN/pg/server.log")"
STORE="postgresql://erz@${ADDR[db]}:5432/postgres"
# The test's own view of the database: the Unix socket, no network.
sql() { psql -X -q -t -A -v ON_ERROR_STOP=1 "host=$RUN/pg port=5432 user=erz dbname=postgres" -c "$1"; }

# --- services ---

# start HOST NAME PROG ARGS...: a program in the background on HOST, its output in logs/NAME.log.
start() {
  local h="$1" name="$2"
  shift 2
  in_host "$h" "$@" >>"$RUN/logs/$name.log" 2>&1 &
}
log_has() { grep -q -- "$2" "$RUN/logs/$1.log" 2>/dev/null; }

start ingest ingest "$BIN/ingest" --store "$STORE" --blobs "$RUN/blobs" --dds-config "$DDS"
wait_for 30 "ingest did not start" log_has ingest "storing chunks in"

TOKEN="$RUN/registry.token"
echo "netns-registry-token-$RANDOM$RANDOM" >"$TOKEN"
REGISTRY="http://${ADDR[registry]}:8600"
# Its aliases and their log in the fleet's PostgreSQL (model files under its own --data).
start registry registry "$BIN/registry" --data "$RUN/registry" --store "$STORE" \
  --address "${ADDR[registry]}" --port 8600 --token-file "$TOKEN" --dds-config "$DDS"
wait_for 30 "the registry did not start" log_has registry "registry ready on port"

start_worker() {  # start_worker N LOGNAME
  mkdir -p "$RUN/worker$1"
  start "worker$1" "$2" "$BIN/worker" --data "$RUN/worker$1" --store "$STORE" \
    --blobs "$RUN/blobs" --name "worker$1" --lease-s 2 --poll-s 0.2 --concurrency 1
}
start_worker 1 worker1
start_worker 2 worker2

for i in 1 2 3; do
  r=robot$i
  mkdir -p "$RUN/$r"
  start "$r" "$r-sim" "$BIN/erz-sim" --rovers 1 --http-port-base 0 --seed "$((10 + i))" \
    --front-size 160x120 --rear-size 160x120 --log-level warn
done
for r in "${ROBOTS[@]}"; do
  wait_for 40 "$r's simulator did not start" log_has "$r-sim" "erz-sim ready"
  port=$(sed -n 's|^rover-0 http://127.0.0.1:\([0-9]*\).*|\1|p' "$RUN/logs/$r-sim.log" | head -1)
  [[ -n "$port" ]] || fail "$r's simulator printed no rover port"
  start "$r" "$r-agent" "$BIN/edge-agent" --robot-id "$r" --sdk-url "http://127.0.0.1:$port" \
    --spool "$RUN/$r/spool" --dds-config "$DDS" --session-end-s 1 --ack-timeout-s 3 \
    --frame-size 160x120 --registry "$REGISTRY" \
    --registry-key "$RUN/registry/keys/registry-ed25519.pub.pem" --sync-interval-s 5 \
    --log-level info
done
for r in "${ROBOTS[@]}"; do
  wait_for 30 "$r's edge agent did not start" log_has "$r-agent" "edge-agent ready"
done
for w in worker1 worker2; do
  wait_for 30 "$w did not start" log_has "$w" "thread(s), kinds"
done
echo "netns: 8 hosts up in $(elapsed "$T_START" "$(now)") s"

# --- 1. a model pushed to the registry reaches every robot ---

# A LogoNav version as training would leave it (nav/model_store.h); robots without libtorch
# download and verify it but cannot run it, so in libtorch builds it is a real (random-init)
# network, which they also load and smoke-test.
MODELS="$RUN/operator"
if in_host db "$BIN/fleetctl" --data "$MODELS" models init logonav --json --seed 1 \
    >"$RUN/model.json" 2>"$RUN/logs/models-init.log"; then
  MODEL=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["model"])' "$RUN/model.json")
else
  grep -qi torch "$RUN/logs/models-init.log" ||
    fail "fleetctl models init failed: $(cat "$RUN/logs/models-init.log")"
  head -c 65536 /dev/urandom >"$RUN/weights.pt"
  sha=$(sha256sum "$RUN/weights.pt" | cut -d' ' -f1)
  MODEL="logonav-small-${sha:0:12}"
  mkdir -p "$MODELS/models/$MODEL"
  mv "$RUN/weights.pt" "$MODELS/models/$MODEL/weights.pt"
  cat >"$MODELS/models/$MODEL/manifest.json" <<EOF
{"format": 1, "id": "$MODEL", "kind": "logonav", "size": "small", "architecture": {},
 "normalization": {}, "training": {}, "lineage": {"note": "netns test"}, "metrics": {},
 "weights_file": "weights.pt", "weights_sha256": "$sha", "created_unix_s": $(date +%s)}
EOF
fi
[[ -n "$MODEL" ]] || fail "no model to push"
fleetctl_op() { in_host db "$BIN/fleetctl" "$@" 2>>"$RUN/logs/fleetctl.log"; }
fleetctl_op --data "$MODELS" registry push "$MODEL" --registry "$REGISTRY" --token-file "$TOKEN" \
  >/dev/null || fail "fleetctl registry push $MODEL failed: $(tail -5 "$RUN/logs/fleetctl.log")"
T_RELEASE=$(now)
fleetctl_op registry alias set stable "$MODEL" --percent 100 --registry "$REGISTRY" \
  --token-file "$TOKEN" >/dev/null || fail "fleetctl registry alias set failed"
# On the robot: models/<version>/ is published by rename once downloaded and verified
# (RegistryClient::FetchVersion), with the registry's signature beside the manifest.
robot_has_model() {
  local d="$RUN/$1/models/models/$MODEL"
  [[ -f "$d/signature" && -f "$d/manifest.json" ]] &&
    [[ "$(sha256sum <"$d/weights.pt" | cut -d' ' -f1)" == \
       "$(sha256sum <"$MODELS/models/$MODEL/weights.pt" | cut -d' ' -f1)" ]]
}
all_robots_have_model() {
  local r
  for r in "${ROBOTS[@]}"; do robot_has_model "$r" || return 1; done
}
wait_for 30 "model $MODEL did not reach every robot" all_robots_have_model
MODEL_S=$(elapsed "$T_RELEASE" "$(now)")
echo "netns: model $MODEL reached all 3 robots ${MODEL_S} s after the alias stable named it"

# --- 2. episodes recorded on the robots are stored once ---

# drive ROBOT SESSION COMMANDS: a teleop session of COMMANDS commands at 10 Hz, published on
# the robot's host (as a nearby gamer would); the episode ends 1 s after the last one.
drive() {
  in_host "$1" "$BIN/dds-probe" pub --topic teleop_command --robot-id "$1" --session-id "$2" \
    --count "$3" --interval-ms 100 --config "$DDS" --timeout-s 20 \
    >>"$RUN/logs/$1-drive.log" 2>&1
}
# The robot's own account of what it recorded and still has to deliver (its spool).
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

pids=()
for r in "${ROBOTS[@]}"; do
  drive "$r" s1 30 &
  pids+=($!)
done
for p in "${pids[@]}"; do wait "$p" || fail "a teleop session could not be published (see logs)"; done
for r in "${ROBOTS[@]}"; do
  wait_for 30 "$r's first episode was not stored" delivered "$r" 1
done
wait_for 30 "the pipeline of the first episodes did not finish" pipeline_done
echo "netns: 3 episodes stored, their 9 pipeline jobs done"

# --- 3. faults: worker1 killed with SIGKILL mid-job, robot3's link down for 60 s ---

# robot3 records its second episode, and its link goes down right after the last command, so
# the episode is sealed and sent while nobody can hear it.
drive robot3 s2 20 || fail "robot3's second session could not be published"
ip -n "$(ns robot3)" link set eth0 down || fail "cannot take robot3's link down"
T_DOWN=$(now)
echo "netns: robot3's link is down"
# The other robots go on recording meanwhile.
drive robot1 s2 20 & d1=$!
drive robot2 s2 20 & d2=$!

# Two 4 s jobs, so that each worker holds one; worker1's host is killed while it does.
enqueue_sleep() {
  fleetctl_op --store "$STORE" --blobs "$RUN/blobs" jobs enqueue sleep \
    --payload '{"seconds": 4}' --json |
    python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])'
}
S1=$(enqueue_sleep) && S2=$(enqueue_sleep) || fail "fleetctl jobs enqueue sleep failed"
worker1_holds_one() {
  KILLED_JOB=$(sql "SELECT id FROM jobs WHERE kind = 'sleep' AND state = 'running'
                    AND worker LIKE 'worker1%' ORDER BY id LIMIT 1")
  [[ -n "$KILLED_JOB" ]]
}
wait_for 15 "worker1 never held a sleep job" worker1_holds_one
w1_pids=$(ip netns pids "$(ns worker1)")
[[ -n "$w1_pids" ]] || fail "worker1's host runs no process"
# shellcheck disable=SC2086  # one word per pid
kill -9 $w1_pids
echo "netns: worker1's processes killed (SIGKILL) holding job $KILLED_JOB"
[[ "$(sql "SELECT state || ' ' || attempts FROM jobs WHERE id = $KILLED_JOB")" == "running 1" ]] ||
  fail "job $KILLED_JOB is not 'running 1' right after the kill"
# The host comes back: a new worker process on it.
start_worker 1 worker1-restarted

wait "$d1" && wait "$d2" || fail "a teleop session could not be published (see logs)"
for r in robot1 robot2; do
  wait_for 30 "$r's second episode was not stored during robot3's outage" delivered "$r" 2
done
wait_for 30 "the jobs did not finish during robot3's outage" pipeline_done
# Honest about the outage: robot3's episode exists on the robot only.
[[ "$(robot_status robot3 episodes_recorded)" == 2 ]] ||
  fail "robot3 did not record its second episode"
(($(robot_status robot3 chunks_pending) > 0)) && stored_complete robot3 1 ||
  fail "robot3's second episode arrived although its link was down"

# The 60 s outage: a duration the test sets, not a condition to wait for.
sleep "$(python3 -c "import sys; print(max(0.0, 60 - (float(sys.argv[2]) - float(sys.argv[1]))))" \
  "$T_DOWN" "$(now)")"
ip -n "$(ns robot3)" link set eth0 up || fail "cannot bring robot3's link up"
T_UP=$(now)
echo "netns: robot3's link is up again after $(elapsed "$T_DOWN" "$T_UP") s"
wait_for 90 "robot3's second episode was not stored after its link came back" delivered robot3 2
RECOVER_S=$(elapsed "$T_UP" "$(now)")
echo "netns: all episodes stored ${RECOVER_S} s after robot3's link came back"
wait_for 30 "robot3's new episode's pipeline did not finish" pipeline_done

# --- 4. nothing lost, nothing duplicated ---

errors=0
check() {  # check WHAT GOT EXPECTED
  if [[ "$2" != "$3" ]]; then
    echo "netns: FAILED: $1: got '$2', expected '$3'" >&2
    errors=$((errors + 1))
  fi
}
for r in "${ROBOTS[@]}"; do
  # Not vacuous: each robot recorded something to lose.
  (($(robot_status "$r" samples_recorded) > 40 && $(robot_status "$r" frames_recorded) > 20)) ||
    check "$r recorded samples and frames" "$(robot_status "$r" samples_recorded)" "more than 40"
  check "$r: episodes stored" "$(sql "SELECT COUNT(*) FROM episodes WHERE robot_id = '$r'")" 2
  check "$r: episodes not complete" \
    "$(sql "SELECT COUNT(*) FROM episodes WHERE robot_id = '$r' AND status <> 'complete'")" 0
  # Every sample and frame the robot recorded, stored once (sample rows against the spool's
  # count; n_samples/n_frames as ingest counted them).
  check "$r: samples stored (control + GPS rows) vs recorded" \
    "$(sql "SELECT (SELECT COUNT(*) FROM control_samples c JOIN episodes e ON c.episode = e.pk
                    WHERE e.robot_id = '$r')
                 + (SELECT COUNT(*) FROM gps_samples g JOIN episodes e ON g.episode = e.pk
                    WHERE e.robot_id = '$r')")" "$(robot_status "$r" samples_recorded)"
  check "$r: n_samples vs recorded" \
    "$(sql "SELECT SUM(n_samples) FROM episodes WHERE robot_id = '$r'")" \
    "$(robot_status "$r" samples_recorded)"
  check "$r: frames stored vs recorded" \
    "$(sql "SELECT COUNT(*) FROM frames f JOIN episodes e ON f.episode = e.pk
            WHERE e.robot_id = '$r'")" "$(robot_status "$r" frames_recorded)"
done
check "control samples stored twice" \
  "$(sql "SELECT COUNT(*) FROM (SELECT 1 FROM control_samples GROUP BY episode, t_unix_s,
          sent_unix_s, applied_unix_s, linear, angular HAVING COUNT(*) > 1) d")" 0
check "GPS samples stored twice" \
  "$(sql "SELECT COUNT(*) FROM (SELECT 1 FROM gps_samples GROUP BY episode, t_unix_s
          HAVING COUNT(*) > 1) d")" 0
check "episodes without a chunk 0..last" \
  "$(sql "SELECT COUNT(*) FROM episodes e WHERE (SELECT COUNT(*) FROM chunks c
          WHERE c.episode = e.pk) <> (SELECT MAX(seq) + 1 FROM chunks c WHERE c.episode = e.pk)")" 0
# Jobs: one per episode and stage, all done, each stage's output stored once.
check "jobs not done" "$(sql "SELECT COUNT(*) FROM jobs WHERE state <> 'done'")" 0
check "stage jobs" "$(sql "SELECT COUNT(*) FROM jobs WHERE kind IN ('filter','smooth','labels')")" 18
check "stage jobs twice for one episode" \
  "$(sql "SELECT COUNT(*) FROM (SELECT 1 FROM jobs WHERE kind IN ('filter','smooth','labels')
          GROUP BY kind, payload HAVING COUNT(*) > 1) d")" 0
check "stage outputs" "$(sql "SELECT COUNT(DISTINCT (episode, stage)) FROM stage_outputs")" 18
check "sleep jobs" "$(sql "SELECT COUNT(*) FROM jobs WHERE kind = 'sleep'")" 2
check "sleep jobs $S1 and $S2" "$(sql "SELECT string_agg(state, ' ' ORDER BY id) FROM jobs
                                       WHERE id IN ($S1, $S2)")" "done done"
check "killed job $KILLED_JOB: attempts" "$(sql "SELECT attempts FROM jobs WHERE id = $KILLED_JOB")" 2
# Exactly once across the two worker hosts: each job reported done by exactly one worker.
done_lines=$(cat "$RUN"/logs/worker*.log | grep -oE 'job [0-9]+ \([a-z]+\) done in' |
             awk '{print $2}' | sort)
check "jobs done per the workers' logs" "$(echo "$done_lines" | sort -u | wc -l)" \
  "$(sql "SELECT COUNT(*) FROM jobs")"
check "jobs done twice per the workers' logs" "$(echo "$done_lines" | uniq -d | wc -l)" 0
by_host=""
for w in worker1 worker2; do
  n=$(cat "$RUN"/logs/$w*.log | grep -cE 'job [0-9]+ \([a-z]+\) done in')
  by_host+=" $w $n"
done
# The model: still every robot's after the outage.
for r in "${ROBOTS[@]}"; do robot_has_model "$r" || check "$r has model $MODEL" no yes; done
((errors == 0)) || fail "$errors check(s) failed"

echo "netns: jobs done by host:$by_host; killed job $KILLED_JOB done on its 2nd attempt"
echo "netns: model to all robots ${MODEL_S} s; recovery after the link came back ${RECOVER_S} s;" \
  "total $(elapsed "$T_START" "$(now)") s"
echo "netns: PASSED"
