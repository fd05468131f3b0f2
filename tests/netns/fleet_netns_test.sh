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

LOG_PREFIX=netns
# shellcheck source=tests/netns/lib.sh source-path=SCRIPTDIR
source "$(dirname "$(realpath "$0")")/lib.sh"

# The watchdog's entry point: fleet_netns_test.sh --cleanup RUN PREFIX.
if [[ "${1:-}" == --cleanup ]]; then
  netns_cleanup_run "$2" "$3"
  exit 0
fi

if [[ $# -ne 2 ]]; then
  echo "usage: $0 SOURCE_DIR BIN_DIR" >&2
  exit 2
fi
SRC=$(realpath "$1")
BIN=$(realpath "$2")
netns_require sha256sum
netns_begin_run "$0"

# --- the network ---

declare -A ADDR=([db]=$SUBNET.10 [ingest]=$SUBNET.11 [worker1]=$SUBNET.21 [worker2]=$SUBNET.22
                 [registry]=$SUBNET.30 [robot1]=$SUBNET.41 [robot2]=$SUBNET.42
                 [robot3]=$SUBNET.43)
HOSTS=(db ingest worker1 worker2 registry robot1 robot2 robot3)
ROBOTS=(robot1 robot2 robot3)
netns_make_network

# --- DDS: deploy/dds/lan.xml, unicast only, the DDS hosts as peers ---

netns_dds_config ingest registry "${ROBOTS[@]}"

# --- db host: PostgreSQL on 10.77.0.10 ---

netns_start_postgres

# --- services ---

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

MODELS="$RUN/operator"
netns_make_model "$MODELS"
fleetctl_op --data "$MODELS" registry push "$MODEL" --registry "$REGISTRY" --token-file "$TOKEN" \
  >/dev/null || fail "fleetctl registry push $MODEL failed: $(tail -5 "$RUN/logs/fleetctl.log")"
T_RELEASE=$(now)
fleetctl_op registry alias set stable "$MODEL" --percent 100 --registry "$REGISTRY" \
  --token-file "$TOKEN" >/dev/null || fail "fleetctl registry alias set failed"
all_robots_have_model() {
  local r
  for r in "${ROBOTS[@]}"; do robot_has_model "$r" "$MODELS" || return 1; done
}
wait_for 30 "model $MODEL did not reach every robot" all_robots_have_model
MODEL_S=$(elapsed "$T_RELEASE" "$(now)")
echo "netns: model $MODEL reached all 3 robots ${MODEL_S} s after the alias stable named it"

# --- 2. episodes recorded on the robots are stored once ---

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
S1=$(enqueue_sleep 4) && S2=$(enqueue_sleep 4) || fail "fleetctl jobs enqueue sleep failed"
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
sleep_until_after "$T_DOWN" 60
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
for r in "${ROBOTS[@]}"; do robot_has_model "$r" "$MODELS" || check "$r has model $MODEL" no yes; done
((errors == 0)) || fail "$errors check(s) failed"

echo "netns: jobs done by host:$by_host; killed job $KILLED_JOB done on its 2nd attempt"
echo "netns: model to all robots ${MODEL_S} s; recovery after the link came back ${RECOVER_S} s;" \
  "total $(elapsed "$T_START" "$(now)") s"
echo "netns: PASSED"
