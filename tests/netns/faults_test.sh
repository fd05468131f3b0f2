#!/bin/bash
# shellcheck disable=SC2015  # `A && B || fail ...` is meant: fail exits
# Injected faults with nothing lost (issue 17 item 5): the live path on hosts of their own
# (network namespaces on one bridge, tests/netns/lib.sh), PostgreSQL as the store:
#
#   db        10.77.0.10   PostgreSQL
#   ingest    10.77.0.11   ingest (--blobs on a 24 MiB tmpfs)
#   worker1   10.77.0.21   worker (the same --blobs)
#   registry  10.77.0.30   registry
#   robot1    10.77.0.41   erz-sim + edge-agent: the network faults
#   robot2    10.77.0.42   erz-sim + edge-agent, its spool on an 8 MiB tmpfs: the disk faults
#   robot3    10.77.0.43   erz-sim + edge-agent under faketime, 5 minutes behind: clock skew
#
# while it
#   1. fills the disk under ingest's blobs and under robot2's spool (a filler file takes every
#      byte left) while the robots drive: ingest and robot2's agent must log "No space left on
#      device", keep running and, once the filler is gone, deliver everything;
#   2. impairs robot1's link: `tc netem delay 200ms 100ms reorder 25% loss 10% duplicate 5%`
#      on both ends of its cable while it drives (where the kernel has sch_netem; where it has
#      not, a tbf rate limit of 1 Mbit/s, which delays and drops but neither reorders nor
#      duplicates, and the summary says so), then partitions it for 120 s (every packet on
#      both ends of its cable dropped silently, the link staying up) while it records;
#   3. kills ingest, the worker and the registry with SIGKILL in turn every 12 s during the
#      partition, 3 times each at least, while robots 2 and 3 record and sleep jobs run, and
#      restarts each (as a supervisor would); a model is pushed to the registry between kills;
#   4. runs robot3 (agent and simulator) with its clock 5 minutes behind (faketime);
# and then checks every sample every robot recorded (its spool's own count) against the store:
# none lost, none stored twice; every job done, once per the worker's logs; one stage output
# per episode and stage; the model on robots 1 and 2 (robot3 refuses it: see below). It prints a table: fault, times injected,
# samples recorded, stored, lost, duplicated.
#
# Usage: faults_test.sh SOURCE_DIR BIN_DIR   (as root; ctest runs it, label netns)
# ERZ_NETNS_KEEP=1 keeps the run's folder (logs); ERZ_FAULTS_NEED_NETEM=1 fails where the
# kernel has no sch_netem instead of using tbf.
set -uo pipefail

LOG_PREFIX=faults
# shellcheck source=tests/netns/lib.sh source-path=SCRIPTDIR
source "$(dirname "$(realpath "$0")")/lib.sh"

if [[ "${1:-}" == --cleanup ]]; then  # the watchdog's entry point
  netns_cleanup_run "$2" "$3"
  exit 0
fi
if [[ $# -ne 2 ]]; then
  echo "usage: $0 SOURCE_DIR BIN_DIR" >&2
  exit 2
fi
SRC=$(realpath "$1")
BIN=$(realpath "$2")
netns_require tc faketime mount umount dd
netns_begin_run "$0"

declare -A ADDR=([db]=$SUBNET.10 [ingest]=$SUBNET.11 [worker1]=$SUBNET.21
                 [registry]=$SUBNET.30 [robot1]=$SUBNET.41 [robot2]=$SUBNET.42
                 [robot3]=$SUBNET.43)
HOSTS=(db ingest worker1 registry robot1 robot2 robot3)
ROBOTS=(robot1 robot2 robot3)
SKEW=-5m
# The wall clock only: a monotonic clock has no epoch to be wrong about.
SKEWED=(env FAKETIME_DONT_FAKE_MONOTONIC=1 faketime -f "$SKEW")
netns_make_network
netns_dds_config ingest registry "${ROBOTS[@]}"
netns_start_postgres

# The size-limited disks, mounted before anything runs on them.
mkdir -p "$RUN/robot2/spool"
mount -t tmpfs -o size=24m,mode=755 erz-faults-blobs "$RUN/blobs" || fail "cannot mount a tmpfs"
mount -t tmpfs -o size=8m,mode=755 erz-faults-spool "$RUN/robot2/spool" ||
  fail "cannot mount a tmpfs"

# --- services, each restartable: start_NAME, then ready_NAME N (the Nth start is up) ---

declare -A STARTS=([ingest]=0 [worker1]=0 [registry]=0)
log_count() { grep -c -- "$2" "$RUN/logs/$1.log" 2>/dev/null; }
at_least() { (($("${@:2}") >= $1)); }
start_ingest() {
  start ingest ingest "$BIN/ingest" --store "$STORE" --blobs "$RUN/blobs" --dds-config "$DDS"
}
TOKEN="$RUN/registry.token"
echo "faults-registry-token-$RANDOM$RANDOM" >"$TOKEN"
REGISTRY="http://${ADDR[registry]}:8600"
start_registry() {
  start registry registry "$BIN/registry" --data "$RUN/registry" --store "$STORE" \
    --address "${ADDR[registry]}" --port 8600 --token-file "$TOKEN" --dds-config "$DDS"
}
start_worker1() {
  mkdir -p "$RUN/worker1"
  start worker1 worker1 "$BIN/worker" --data "$RUN/worker1" --store "$STORE" \
    --blobs "$RUN/blobs" --name worker1 --lease-s 2 --poll-s 0.2 --concurrency 1
}
declare -A READY=([ingest]="storing chunks in" [registry]="registry ready on port"
                  [worker1]="thread(s), kinds")
# restart HOST: starts HOST's service (again) and waits until this start says it is up.
restart() {
  local h="$1"
  STARTS[$h]=$((STARTS[$h] + 1))
  "start_$h"
  wait_for 30 "$h (start ${STARTS[$h]}) did not come up" \
    at_least "${STARTS[$h]}" log_count "$h" "${READY[$h]}"
}
restart ingest
restart registry
restart worker1

for i in 1 2 3; do
  r=robot$i
  mkdir -p "$RUN/$r"
  skew=()
  [[ $r == robot3 ]] && skew=("${SKEWED[@]}")
  start "$r" "$r-sim" "${skew[@]}" "$BIN/erz-sim" --rovers 1 --http-port-base 0 \
    --seed "$((20 + i))" --front-size 160x120 --rear-size 160x120 --log-level warn
done
for r in "${ROBOTS[@]}"; do
  wait_for 40 "$r's simulator did not start" log_has "$r-sim" "erz-sim ready"
  port=$(sed -n 's|^rover-0 http://127.0.0.1:\([0-9]*\).*|\1|p' "$RUN/logs/$r-sim.log" | head -1)
  [[ -n "$port" ]] || fail "$r's simulator printed no rover port"
  skew=()
  [[ $r == robot3 ]] && skew=("${SKEWED[@]}")
  start "$r" "$r-agent" "${skew[@]}" "$BIN/edge-agent" --robot-id "$r" \
    --sdk-url "http://127.0.0.1:$port" --spool "$RUN/$r/spool" --dds-config "$DDS" \
    --session-end-s 1 --ack-timeout-s 3 --frame-size 160x120 --registry "$REGISTRY" \
    --registry-key "$RUN/registry/keys/registry-ed25519.pub.pem" --sync-interval-s 5 \
    --log-level info
done
for r in "${ROBOTS[@]}"; do
  wait_for 30 "$r's edge agent did not start" log_has "$r-agent" "edge-agent ready"
done
echo "faults: 7 hosts up in $(elapsed "$T_START" "$(now)") s"

# Each robot's episodes, counted as the test records them.
declare -A EPISODES=([robot1]=0 [robot2]=0 [robot3]=0)
# drive_bg ROBOT SESSION [COMMANDS]: a teleop session (20 commands, 2 s) in the background;
# DRIVES holds the pids.
DRIVES=()
drive_bg() {
  drive "$1" "$2" "${3:-20}" &
  DRIVES+=($!)
  EPISODES[$1]=$((EPISODES[$1] + 1))
}
drives_wait() {
  local p
  for p in "${DRIVES[@]}"; do wait "$p" || fail "a teleop session could not be published (see logs)"; done
  DRIVES=()
}
all_delivered() {
  local r
  for r in "${ROBOTS[@]}"; do delivered "$r" "${EPISODES[$r]}" || return 1; done
}
running() { [[ -n "$(ip netns pids "$(ns "$1")")" ]]; }

# The skewed clock is real: robot3's agent reports its time 5 minutes behind.
skewed_s=$(in_host robot3 "${SKEWED[@]}" date +%s)
(($(date +%s) - skewed_s >= 290)) || fail "faketime $SKEW does not set robot3's clock back"

# --- 0. a first episode per robot, all faults off ---

for r in "${ROBOTS[@]}"; do drive_bg "$r" s0; done
drives_wait
wait_for 40 "the first episodes were not stored" all_delivered
echo "faults: first episodes stored (robot3 ${SKEW} off)"

# --- 1. disks full (ingest's blobs, robot2's spool); robot1's link impaired ---

fill() {  # fill MOUNT: a filler file takes every page left
  dd if=/dev/zero of="$1/filler" bs=64k >/dev/null 2>&1
  dd if=/dev/zero of="$1/filler" bs=4k oflag=append conv=notrunc >/dev/null 2>&1
  [[ "$(df --output=avail -B1 "$1" | tail -1 | tr -d ' ')" -lt 4096 ]] ||
    fail "$1 is not full after the filler"
}
robot1_qdisc() {  # robot1_qdisc ARGS...: `tc qdisc replace ... root ARGS` on both ends
  ip netns exec "$(ns robot1)" tc qdisc replace dev eth0 root "$@" &&
    ip netns exec "$SW" tc qdisc replace dev p-robot1 root "$@"
}
if robot1_qdisc netem delay 200ms 100ms reorder 25% loss 10% duplicate 5% 2>/dev/null; then
  IMPAIRMENT="netem delay 200ms 100ms reorder 25% loss 10% duplicate 5%"
elif [[ "${ERZ_FAULTS_NEED_NETEM:-0}" == 1 ]]; then
  fail "this kernel has no sch_netem (tc qdisc add ... netem failed)"
else
  robot1_qdisc tbf rate 1mbit burst 8kb latency 400ms ||
    fail "tc cannot add a qdisc on robot1's cable"
  IMPAIRMENT="tbf rate 1mbit latency 400ms (no sch_netem in this kernel: no reorder/duplicate)"
fi
echo "faults: robot1's link: $IMPAIRMENT"

# Ingest's disk is full before robots 1 and 3 record; robot2's fills while it records, so that
# its appends (and, most often, the sealing of its episode) fail.
fill "$RUN/blobs"
echo "faults: ingest's blobs are full"
for r in robot1 robot3; do drive_bg "$r" s1; done
drive_bg robot2 s1 40
recording() { [[ "$(robot_status "$1" open_episode)" != "" ]]; }
wait_for 10 "robot2 did not begin recording" recording robot2
sleep 1  # a second of it recorded
fill "$RUN/robot2/spool"
echo "faults: robot2's spool is full"
drives_wait
no_space_logged() { grep -qi "no space left on device" "$RUN/logs/$1.log"; }
wait_for 20 "ingest logged no 'No space left on device'" no_space_logged ingest
wait_for 20 "robot2's agent logged no 'No space left on device'" no_space_logged robot2-agent
for h in ingest robot2; do running "$h" || fail "$h died with its disk full"; done
for r in robot1 robot3; do
  stored_complete "$r" 1 || fail "$r's episode was stored although ingest's disk is full"
done
# Its episode's end may still fit in the last page of its part (a tmpfs file's slack), so it
# may be sealed already or wait for room; either way nothing of it may be lost.
if recording robot2; then
  echo "faults: robot2's episode waits for room to be sealed"
else
  echo "faults: robot2's episode was sealed in its part's last page"
fi
rm -f "$RUN/blobs/filler" "$RUN/robot2/spool/filler"
T_SPACE=$(now)
echo "faults: space is back"
wait_for 90 "the episodes recorded while the disks were full were not delivered" all_delivered
SPACE_S=$(elapsed "$T_SPACE" "$(now)")
echo "faults: all delivered ${SPACE_S} s after space came back"
wait_for 40 "the pipeline did not finish after the disks were full" pipeline_done

# --- 2 and 3. robot1 partitioned for 120 s; SIGKILLs every 12 s meanwhile ---

PARTITION_S=120
robot1_qdisc tbf rate 8bit burst 1600 limit 1 || fail "cannot partition robot1"
T_PART=$(now)
echo "faults: robot1 is partitioned (every packet dropped) for $PARTITION_S s"
drive_bg robot1 p1
declare -A KILLS=([ingest]=0 [worker1]=0 [registry]=0)
TARGETS=(ingest worker1 registry)
MODELS="$RUN/operator"
netns_make_model "$MODELS"
# Nine rounds, 12 s apart: each kills the next of ingest, worker1, registry 2 s into two
# sessions (and, for the worker, two 3 s sleep jobs).
for round in 1 2 3 4 5 6 7 8 9; do
  sleep_until_after "$T_PART" $(((round - 1) * 12))
  h=${TARGETS[$(((round - 1) % 3))]}
  drive_bg robot2 "k$round"
  drive_bg robot3 "k$round"
  [[ $h == worker1 ]] && { enqueue_sleep 3 >/dev/null && enqueue_sleep 3 >/dev/null ||
                           fail "fleetctl jobs enqueue sleep failed"; }
  sleep 2  # mid-session, mid-job
  pids=$(ip netns pids "$(ns "$h")")
  [[ -n "$pids" ]] || fail "$h runs no process"
  # shellcheck disable=SC2086  # one word per pid
  kill -9 $pids
  KILLS[$h]=$((KILLS[$h] + 1))
  restart "$h"
  if [[ $h == registry && -z "${PUSHED:-}" ]]; then
    fleetctl_op --data "$MODELS" registry push "$MODEL" --registry "$REGISTRY" \
      --token-file "$TOKEN" >/dev/null && PUSHED=1 &&
      fleetctl_op registry alias set stable "$MODEL" --percent 100 --registry "$REGISTRY" \
        --token-file "$TOKEN" >/dev/null || fail "pushing $MODEL to the registry failed"
  fi
  drives_wait
done
echo "faults: killed (SIGKILL) ingest ${KILLS[ingest]}, worker1 ${KILLS[worker1]}," \
  "registry ${KILLS[registry]} times"
# Honest about the partition: robot1's episode is on the robot only.
(($(robot_status robot1 chunks_pending) > 0)) && stored_complete robot1 2 ||
  fail "robot1's episode arrived although it was partitioned"
sleep_until_after "$T_PART" "$PARTITION_S"
robot1_qdisc pfifo || fail "cannot end robot1's partition"
T_HEAL=$(now)
echo "faults: robot1's partition ended after $(elapsed "$T_PART" "$T_HEAL") s"
wait_for 90 "not everything was delivered after the partition and the kills" all_delivered
HEAL_S=$(elapsed "$T_HEAL" "$(now)")
wait_for 60 "the pipeline did not finish after the kills" pipeline_done
# The model: robots 1 and 2 have it. robot3 refuses every assignment as issued in its future
# (beyond the 60 s clock skew the signed assignment allows: issue 17 item 3), so it keeps none:
# what a robot 5 minutes behind does today, checked so that a change to it is seen.
robots_1_2_have_model() { robot_has_model robot1 "$MODELS" && robot_has_model robot2 "$MODELS"; }
wait_for 30 "model $MODEL did not reach robots 1 and 2" robots_1_2_have_model
log_has robot3-agent "assignment refused (not_yet_valid)" && [[ ! -e "$RUN/robot3/models/models/$MODEL" ]] ||
  fail "robot3, 5 minutes behind, did not refuse the assignment as not yet valid"

# --- 4. every sample recorded is stored once; every job done once ---

errors=0
check() {  # check WHAT GOT EXPECTED
  if [[ "$2" != "$3" ]]; then
    echo "faults: FAILED: $1: got '$2', expected '$3'" >&2
    errors=$((errors + 1))
  fi
}
# samples_of ROBOT: sample rows stored (control + GPS), rows beyond each episode's own count
# (n_samples, which ingest takes from the episode's chunks, not from the rows: a chunk's rows
# inserted twice show here, per episode, so no loss elsewhere can hide them), frames stored.
# (Not DISTINCT rows: a robot may record two identical telemetry samples itself.)
samples_of() {
  sql "WITH per_episode AS (
         SELECT e.n_samples,
                (SELECT COUNT(*) FROM control_samples c WHERE c.episode = e.pk)
              + (SELECT COUNT(*) FROM gps_samples g WHERE g.episode = e.pk) AS rows_stored
         FROM episodes e WHERE e.robot_id = '$1')
       SELECT COALESCE(SUM(rows_stored), 0), COALESCE(SUM(GREATEST(rows_stored - n_samples, 0)), 0),
              (SELECT COUNT(*) FROM frames f JOIN episodes e ON f.episode = e.pk
               WHERE e.robot_id = '$1')
       FROM per_episode" | tr '|' ' '
}
declare -A REC STORED DUP
for r in "${ROBOTS[@]}"; do
  REC[$r]=$(robot_status "$r" samples_recorded)
  read -r stored dup frames <<<"$(samples_of "$r")"
  STORED[$r]=$stored
  DUP[$r]=$dup
  (($(robot_status "$r" frames_recorded) > 10 * EPISODES[$r])) ||
    check "$r recorded frames" "$(robot_status "$r" frames_recorded)" "more than $((10 * EPISODES[$r]))"
  ((REC[$r] > 20 * EPISODES[$r])) || check "$r recorded samples" "${REC[$r]}" "more than $((20 * EPISODES[$r]))"
  check "$r: episodes stored" "$(sql "SELECT COUNT(*) FROM episodes WHERE robot_id = '$r'")" \
    "${EPISODES[$r]}"
  check "$r: episodes not complete" \
    "$(sql "SELECT COUNT(*) FROM episodes WHERE robot_id = '$r' AND status <> 'complete'")" 0
  check "$r: samples stored vs recorded" "$stored" "${REC[$r]}"
  check "$r: samples stored twice" "$dup" 0
  check "$r: n_samples vs recorded" \
    "$(sql "SELECT SUM(n_samples) FROM episodes WHERE robot_id = '$r'")" "${REC[$r]}"
  check "$r: frames stored vs recorded" "$frames" "$(robot_status "$r" frames_recorded)"
done
check "episodes without a chunk 0..last" \
  "$(sql "SELECT COUNT(*) FROM episodes e WHERE (SELECT COUNT(*) FROM chunks c
          WHERE c.episode = e.pk) <> (SELECT MAX(seq) + 1 FROM chunks c WHERE c.episode = e.pk)")" 0
# robot3's samples carry its own (skewed) clock: stored as recorded, 5 minutes behind.
# (Any GPS samples, and those of the last 240 s: robot3 has some, none recent; robot2 recent ones.)
recent() {
  sql "SELECT COUNT(*) > 0, COUNT(*) FILTER (WHERE g.t_unix_s > EXTRACT(EPOCH FROM now()) - 240) > 0
       FROM gps_samples g JOIN episodes e ON g.episode = e.pk WHERE e.robot_id = '$1'"
}
check "robot3's GPS samples: any, any of the last 4 minutes" "$(recent robot3)" "t|f"
check "robot2's GPS samples: any, any of the last 4 minutes" "$(recent robot2)" "t|t"
n_episodes=$(sql "SELECT COUNT(*) FROM episodes")
check "jobs not done" "$(sql "SELECT COUNT(*) FROM jobs WHERE state <> 'done'")" 0
check "stage jobs" "$(sql "SELECT COUNT(*) FROM jobs WHERE kind IN ('filter','smooth','labels')")" \
  $((3 * n_episodes))
check "stage jobs twice for one episode" \
  "$(sql "SELECT COUNT(*) FROM (SELECT 1 FROM jobs WHERE kind IN ('filter','smooth','labels')
          GROUP BY kind, payload HAVING COUNT(*) > 1) d")" 0
check "stage outputs (one per episode and stage)" \
  "$(sql "SELECT COUNT(*) || ' ' || COUNT(DISTINCT (episode, stage)) FROM stage_outputs")" \
  "$((3 * n_episodes)) $((3 * n_episodes))"
done_lines=$(grep -oE 'job [0-9]+ \([a-z]+\) done in' "$RUN/logs/worker1.log" |
             awk '{print $2}' | sort)
check "jobs done per the worker's logs" "$(echo "$done_lines" | sort -u | wc -l)" \
  "$(sql "SELECT COUNT(*) FROM jobs")"
check "jobs done twice per the worker's logs" "$(echo "$done_lines" | uniq -d | wc -l)" 0
retried=$(sql "SELECT COUNT(*) FROM jobs WHERE attempts > 1")
for h in ingest worker1 registry; do
  ((KILLS[$h] >= 3)) || check "$h killed at least 3 times" "${KILLS[$h]}" ">= 3"
done

# --- the figures ---

row() {  # row FAULT INJECTED ROBOTS...: samples of ROBOTS
  local fault="$1" n="$2" r rec=0 st=0 dup=0
  shift 2
  for r in "$@"; do
    rec=$((rec + REC[$r])) st=$((st + STORED[$r])) dup=$((dup + DUP[$r]))
  done
  printf 'faults: %-50s %8s %9s %7s %5s %11s\n' "$fault" "$n" "$rec" "$st" \
    "$((rec - (st - dup)))" "$dup"
}
printf 'faults: %-50s %8s %9s %7s %5s %11s\n' fault injected recorded stored lost duplicated
row "disk full: ingest's blobs (all robots)" 1 "${ROBOTS[@]}"
row "disk full: robot2's spool" 1 robot2
row "link impaired (robot1): ${IMPAIRMENT%% (*}" 1 robot1
row "partition ${PARTITION_S} s (robot1)" 1 robot1
row "SIGKILL ingest (all robots)" "${KILLS[ingest]}" "${ROBOTS[@]}"
row "SIGKILL worker1 (all robots)" "${KILLS[worker1]}" "${ROBOTS[@]}"
row "SIGKILL registry (all robots)" "${KILLS[registry]}" "${ROBOTS[@]}"
row "clock skew ${SKEW} (robot3)" 1 robot3
row "total" $((4 + KILLS[ingest] + KILLS[worker1] + KILLS[registry] + 1)) "${ROBOTS[@]}"
echo "faults: $n_episodes episodes, $((3 * n_episodes)) stage jobs done once, $retried job(s)" \
  "retried after a kill; delivery ${SPACE_S} s after space came back, ${HEAL_S} s after the" \
  "partition ended; total $(elapsed "$T_START" "$(now)") s"
((errors == 0)) || fail "$errors check(s) failed"
echo "faults: PASSED"
