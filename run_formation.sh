#!/usr/bin/env bash
# Run the distributed formation: the simulator and the four agents, each its own process.
#
#   ./run_formation.sh [--config FILE] [--summary FILE] [--trajectory FILE|--no-trajectory]
#                      [--plot FILE] [--lockstep|--realtime] [--timeout S] [--domain-id N]
#                      [--network] [--namespace NS] [--log-dir DIR] [--centralized]
#                      [--pose-bridge] [--bag DIR] [--video FILE] [--enclaves ROOT]
#
# Default: the paper's example (config/paper_example.yaml) in lockstep mode.  --namespace NS
# puts the whole formation under /NS (simulator /NS/simulator, agents /NS/agent_<i>/agent, the
# clock remapped to /NS/clock), so several formations can share one domain.  Every node gets a
# private ROS_DOMAIN_ID (claimed with a lock, so concurrent runs never share one) and
# localhost-only discovery, unless --domain-id / --network say otherwise.  Progress (step, max
# distance error, z) is printed while it runs; on convergence, timeout or Ctrl-C every node is
# stopped (SIGINT, then SIGTERM, then SIGKILL) and the summary is printed and written as JSON,
# with the trajectory (CSV, or NPZ by extension) next to it: SUMMARY_trajectory.csv by default.
# --pose-bridge: the simulator publishes robot poses and pose_bridge turns them into the
# agents' measurements (the path real motion capture takes).  --bag DIR: record every topic
# of the formation as a rosbag2 (MCAP) in the new folder DIR.  --video FILE (world: mujoco):
# render a top-down video of the run (FILE.mp4, or a folder of PNG frames).  --enclaves ROOT
# (SROS2, with ROS_SECURITY_ENABLE=true and ROS_SECURITY_KEYSTORE): each node gets the enclave
# ROOT/<node> (ROOT/simulator, ROOT/agent_<i>, ROOT/pose_bridge, ROOT/recorder); with security
# asked for, a probe runs first and ends the script in one line if this RMW cannot do it.
# Exit status: 0 converged, 1 not converged, 2 bad configuration or arguments (or nodes started
# with different scenarios).
# Signals, first of all.  bash 5.2 loses a trapped SIGINT that arrives while it waits for a
# command substitution (measured: 1 in 3 such signals; SIGTERM: none in 100), and this script
# is full of them.  So this shell only starts the script again as its child, in a process group
# of its own, and waits for it: SIGINT and SIGTERM are handed on to the child as SIGTERM, and
# the child gets SIGTERM too if this shell is killed (setpriv's parent-death signal).  A child
# that a signal ends before it could act on it (still starting, or mid-parse: bash then fails
# on the trap itself) leaves its group's set-up steps, which are ended here.
nothing_started="run_formation.sh: interrupted before the run began: nothing started"
if [ -z "${K4_RUN_FORMATION_CHILD:-}" ]; then
  k4_signalled=""
  trap 'k4_signalled=1
        if [ -n "$!" ]; then kill -TERM "$!" 2>/dev/null; else echo "$nothing_started" >&2; exit 1; fi' \
    INT TERM
  pdeath=()
  command -v setpriv > /dev/null 2>&1 && pdeath=(setpriv --pdeathsig TERM --)
  K4_RUN_FORMATION_CHILD=1 "${pdeath[@]}" setsid bash "$0" "$@" &
  while kill -0 "$!" 2>/dev/null; do wait "$!" || true; done
  k4_rc=0; wait "$!" || k4_rc=$?
  if [ -n "$k4_signalled" ]; then
    kill -TERM -- "-$!" 2>/dev/null   # what is left in its group (set-up steps)
    if [ "$k4_rc" != 0 ] && [ "$k4_rc" != 1 ]; then
      echo "$nothing_started" >&2
      k4_rc=1
    fi
  fi
  exit "$k4_rc"
fi
trap 'echo "$nothing_started" >&2; exit 1' INT TERM
# That trap first, before any command substitution (here the signal comes as SIGTERM from the
# parent above; SIGINT is ignored in a background child, and a script run by hand with
# K4_RUN_FORMATION_CHILD set still has this trap).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
cd "$here"

# Signals.  SIGINT or SIGTERM at any moment ends the run within seconds with exit status 1:
# during set-up and the config check the step under way is stopped and the script exits; once
# the nodes run, the simulator is stopped first (it writes its summary), then every node.
# Long steps run in the background and are waited for, because bash runs a trap only after
# a foreground child has finished.  The nodes are stopped with SIGTERM (background children
# of a script start with SIGINT ignored), and they exit by themselves if this script dies
# (K4_EXIT_WITH_PARENT: a parent-death signal, see k4_formation_agent.runtime).
interrupted=0
nodes_started=0
bg_pid=""
kill_tree() {  # kill_tree PID SIG: PID and all its descendants (children first found via /proc)
  local pid="$1" sig="$2" child
  for child in $(grep -l "^PPid:[[:space:]]*$pid\$" /proc/[0-9]*/status 2>/dev/null \
                 | cut -d/ -f3); do
    kill_tree "$child" "$sig"
  done
  kill "-$sig" "$pid" 2>/dev/null || true
}
on_signal() {
  interrupted=1
  if [ "$nodes_started" = 0 ]; then
    [ -n "$bg_pid" ] && kill_tree "$bg_pid" TERM
    echo "$nothing_started" >&2
    exit 1
  fi
}
trap on_signal INT TERM
run_step() {  # run a set-up step in the background and wait for it (signals stay prompt)
  local rc=0
  "$@" &
  bg_pid=$!
  wait "$bg_pid" || rc=$?
  bg_pid=""
  return "$rc"
}

usage() { awk 'NR > 1 && !/^#/ { exit } NR > 1 { sub(/^# ?/, ""); print }' "$0"; }
die2() { echo "run_formation.sh: error: $*" >&2; exit 2; }

config="config/paper_example.yaml"
summary=""
trajectory=""
record=1
plot=""
mode=""
timeout_s="120"
domain=""
network=0
log_dir=""
centralized=0
namespace=""
pose_bridge=0
bag=""
video=""
enclaves=""
while [ $# -gt 0 ]; do
  case "$1" in
    --config) [ $# -ge 2 ] || die2 "--config needs a file"; config="$2"; shift 2 ;;
    --summary) [ $# -ge 2 ] || die2 "--summary needs a file"; summary="$2"; shift 2 ;;
    --trajectory) [ $# -ge 2 ] || die2 "--trajectory needs a file"; trajectory="$2"; shift 2 ;;
    --no-trajectory) record=0; shift ;;
    --plot) [ $# -ge 2 ] || die2 "--plot needs a file"; plot="$2"; shift 2 ;;
    --lockstep) mode="true"; shift ;;
    --realtime) mode="false"; shift ;;
    --timeout) [ $# -ge 2 ] || die2 "--timeout needs seconds"; timeout_s="$2"; shift 2 ;;
    --domain-id) [ $# -ge 2 ] || die2 "--domain-id needs a number"; domain="$2"; shift 2 ;;
    --network) network=1; shift ;;
    --log-dir) [ $# -ge 2 ] || die2 "--log-dir needs a folder"; log_dir="$2"; shift 2 ;;
    --namespace) [ $# -ge 2 ] || die2 "--namespace needs a name"; namespace="$2"; shift 2 ;;
    --centralized) centralized=1; shift ;;
    --pose-bridge) pose_bridge=1; shift ;;
    --bag) [ $# -ge 2 ] || die2 "--bag needs a folder"; bag="$2"; shift 2 ;;
    --video) [ $# -ge 2 ] || die2 "--video needs a file or folder"; video="$2"; shift 2 ;;
    --enclaves) [ $# -ge 2 ] || die2 "--enclaves needs an enclave path"; enclaves="$2"; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) die2 "unknown argument '$1' (see --help)" ;;
  esac
done
[[ "$timeout_s" =~ ^[0-9]+([.][0-9]+)?$ ]] && [ "$timeout_s" != "0" ] \
  || die2 "--timeout: expected seconds > 0, got '$timeout_s'"
if [ -n "$domain" ]; then
  [[ "$domain" =~ ^[0-9]+$ ]] && [ "$domain" -le 232 ] || die2 "--domain-id: expected 0..232, got '$domain'"
fi
if [ -n "$namespace" ]; then
  namespace="${namespace#/}"; namespace="${namespace%/}"
  [[ "$namespace" =~ ^[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$ ]] \
    || die2 "--namespace: expected a ROS name like 'lab/f1' (letters, digits, _), got '$namespace'"
fi
if [ -n "$enclaves" ]; then
  enclaves="/${enclaves#/}"; enclaves="${enclaves%/}"
  [[ "$enclaves" =~ ^(/[A-Za-z0-9_]+)+$ ]] \
    || die2 "--enclaves: expected an enclave path like '/k4', got '$enclaves'"
fi
enclave_of() { [ -n "$enclaves" ] && printf '%s\n' --enclave "$enclaves/$1"; }
[ -f "$config" ] || die2 "--config: no such file '$config'"
config="$(cd "$(dirname "$config")" && pwd)/$(basename "$config")"
abspath() { case "$1" in /*) echo "$1" ;; *) echo "$here/$1" ;; esac; }
[ -n "$summary" ] && summary="$(abspath "$summary")"
[ -n "$trajectory" ] && trajectory="$(abspath "$trajectory")"
[ -n "$plot" ] && plot="$(abspath "$plot")"
[ -n "$video" ] && video="$(abspath "$video")"
if [ -n "$bag" ]; then
  bag="$(abspath "$bag")"
  [ -e "$bag" ] && die2 "--bag: '$bag' exists (rosbag2 writes a new folder)"
  [ -d "$(dirname "$bag")" ] || die2 "--bag: no folder '$(dirname "$bag")'"
fi

# shellcheck source=scripts/k4env.sh
. scripts/k4env.sh
# Create the environment and build in a child (interruptible), then activate it here (quick);
# inside the test session (k4_ready) it is made and active already.
if ! k4_ready; then
  run_step bash -c '. scripts/k4env.sh && k4_setup' || exit $?
  k4_activate
fi

# Refuse a bad configuration before starting anything (one line, exit 2).
k4_log "checking $config"
run_step "$(k4_exe k4_formation_agent check_config)" --quiet "$config" || exit $?

if [ "$centralized" = 1 ]; then
  args=(--config "$config")
  [ -n "$summary" ] && args+=(--summary "$summary")
  [ -n "$video" ] && args+=(--video "$video")
  exec "$(k4_exe k4_formation_sim centralized)" "${args[@]}"
fi

if [ -n "$domain" ]; then export ROS_DOMAIN_ID="$domain"; else k4_claim_domain; fi
if [ "$network" = 1 ]; then export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET; else
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; fi
[ -n "$log_dir" ] || log_dir="$(mktemp -d "${TMPDIR:-/tmp}/k4_formation_run.XXXXXX")"
mkdir -p "$log_dir"
[ -n "$summary" ] || summary="$log_dir/summary.json"
rm -f "$summary"
if [ "$record" = 1 ] && [ -z "$trajectory" ]; then trajectory="${summary%.json}_trajectory.csv"; fi
[ "$record" = 0 ] && trajectory=""

export RCUTILS_LOGGING_BUFFERED_STREAM="${RCUTILS_LOGGING_BUFFERED_STREAM:-0}"  # live logs
export K4_EXIT_WITH_PARENT=$$  # every node exits if this script is killed (even by SIGKILL)
common=(--params-file "$config")
[ -n "$mode" ] && common+=(-p "lockstep:=$mode")
ns_root=""
if [ -n "$namespace" ]; then
  ns_root="/$namespace"
  common+=(-r "/clock:=$ns_root/clock")    # each formation keeps its own simulated clock
fi
k4_log "domain ${ROS_DOMAIN_ID}, discovery ${ROS_AUTOMATIC_DISCOVERY_RANGE}, namespace ${ns_root:-/}, logs in $log_dir"
if [ "${ROS_SECURITY_ENABLE:-}" = true ]; then
  # SROS2 asked for: can this RMW do it, with this keystore?  One line and exit 2 if not.
  mapfile -t probe_args < <(enclave_of simulator)
  run_step python3 -m k4_formation_agent.security --prog run_formation.sh "${probe_args[@]}" \
    || exit 2
fi

pids=()
agent_pids=()
stop_all() {
  # SIGTERM lets every node finish (the simulator writes its summary, an agent sends its zero
  # command); SIGKILL for a process that has not exited 3 s later.
  local sig pid alive
  for sig in TERM KILL; do
    alive=()
    for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive+=("$pid"); done
    [ ${#alive[@]} -eq 0 ] && return 0
    kill "-$sig" "${alive[@]}" 2>/dev/null || true
    [ "$sig" = KILL ] && { k4_shm_clean "$ROS_DOMAIN_ID"; return 0; }
    for _ in $(seq 1 30); do
      alive=()
      for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive+=("$pid"); done
      [ ${#alive[@]} -eq 0 ] && return 0
      sleep 0.1
    done
  done
}
trap 'stop_all' EXIT
nodes_started=1

agent_exe="$(k4_exe k4_formation_agent agent)"
sim_exe="$(k4_exe k4_formation_sim simulator)"
ns_args=()
[ -n "$ns_root" ] && ns_args=(-r "__ns:=$ns_root")
helper_pids=()   # the bridge and the recorder: a dead one ends the run
helper_names=()
if [ -n "$bag" ]; then
  # first, so it hears the first message of every topic
  rec_args=(--ros-args "${common[@]}" "${ns_args[@]}" -p "bag:=$bag")
  mapfile -t -O "${#rec_args[@]}" rec_args < <(enclave_of recorder)
  [ "$pose_bridge" = 1 ] && rec_args+=(-p "publish_poses:=true")
  "$(k4_exe k4_formation_sim recorder)" "${rec_args[@]}" > "$log_dir/recorder.log" 2>&1 &
  recorder_pid=$!
  pids+=($!); helper_pids+=($!); helper_names+=(recorder)
fi
if [ "$pose_bridge" = 1 ]; then
  mapfile -t bridge_enclave < <(enclave_of pose_bridge)
  "$(k4_exe k4_formation_agent pose_bridge)" --ros-args "${common[@]}" "${ns_args[@]}" \
    "${bridge_enclave[@]}" > "$log_dir/pose_bridge.log" 2>&1 &
  pids+=($!); helper_pids+=($!); helper_names+=(pose_bridge)
fi
for i in 1 2 3 4; do
  mapfile -t agent_enclave < <(enclave_of "agent_$i")
  "$agent_exe" --ros-args -r "__ns:=$ns_root/agent_$i" -p "agent_id:=$i" "${common[@]}" \
    "${agent_enclave[@]}" > "$log_dir/agent_$i.log" 2>&1 &
  pids+=($!); agent_pids+=($!)
done
sim_args=(--ros-args "${common[@]}" -p "summary_file:=$summary" -p "wall_timeout:=$timeout_s")
[ -n "$ns_root" ] && sim_args+=(-r "__ns:=$ns_root")
[ "$pose_bridge" = 1 ] && sim_args+=(-p "publish_poses:=true")
[ -n "$bag" ] && sim_args+=(-p "wait_for_recorder:=true")
[ -n "$trajectory" ] && sim_args+=(-p "trajectory_file:=$trajectory")
[ -n "$video" ] && sim_args+=(-p "video_file:=$video")
mapfile -t -O "${#sim_args[@]}" sim_args < <(enclave_of simulator)
# The simulator's log (progress lines, final summary) is shown and kept.
"$sim_exe" "${sim_args[@]}" > >(tee "$log_dir/simulator.log" >&2) 2>&1 &
sim_pid=$!
pids+=("$sim_pid")

# Supervise: the simulator decides when the run ends; a dead agent ends it too.
deadline=$(( $(date +%s) + ${timeout_s%.*} + 30 ))
status=""
while kill -0 "$sim_pid" 2>/dev/null; do
  if [ "$interrupted" = 1 ]; then
    k4_log "interrupted: stopping every node"; kill -TERM "$sim_pid" 2>/dev/null || true
    interrupted=2
  fi
  for idx in 0 1 2 3; do
    pid="${agent_pids[$idx]}"
    if [ -n "$pid" ] && ! kill -0 "$pid" 2>/dev/null; then
      rc=0; wait "$pid" || rc=$?
      k4_log "agent $((idx + 1)) exited with status $rc (log: $log_dir/agent_$((idx + 1)).log):"
      tail -n 3 "$log_dir/agent_$((idx + 1)).log" >&2 || true
      agent_pids[$idx]=""
      kill -TERM "$sim_pid" 2>/dev/null || true
      [ "$rc" = 2 ] && status=2
    fi
  done
  for idx in "${!helper_pids[@]}"; do
    pid="${helper_pids[$idx]}"; name="${helper_names[$idx]}"
    # the recorder ends by itself once the summary is out; only an early exit is a failure
    if [ -n "$pid" ] && ! kill -0 "$pid" 2>/dev/null; then
      rc=0; wait "$pid" || rc=$?
      helper_pids[$idx]=""
      if [ "$rc" != 0 ]; then
        k4_log "$name exited with status $rc (log: $log_dir/$name.log):"
        tail -n 3 "$log_dir/$name.log" >&2 || true
        kill -TERM "$sim_pid" 2>/dev/null || true
        [ "$rc" = 2 ] && status=2
      fi
    fi
  done
  if [ "$(date +%s)" -gt "$deadline" ]; then
    k4_log "simulator did not stop by itself: stopping every node"; break
  fi
  sleep 0.2
done
sim_rc=0
if kill -0 "$sim_pid" 2>/dev/null; then stop_all; fi
wait "$sim_pid" 2>/dev/null || sim_rc=$?
if [ -n "$bag" ]; then
  # the recorder closes the bag once the summary is in it: give it a bounded moment
  for _ in $(seq 1 100); do kill -0 "$recorder_pid" 2>/dev/null || break; sleep 0.1; done
fi
stop_all
if [ -n "$bag" ] && [ -n "${helper_pids[0]}" ]; then   # the recorder, if not reaped above
  rec_rc=0; wait "$recorder_pid" 2>/dev/null || rec_rc=$?
  [ "$rec_rc" != 0 ] && k4_log "warning: the recorder ended with status $rec_rc, the bag" \
    "may lack the run's summary or last messages (log: $log_dir/recorder.log)"
fi
k4_shm_clean "$ROS_DOMAIN_ID"   # segments of nodes that had to be killed (this domain only)
trap - EXIT
sleep 0.1  # let tee flush the simulator's last lines
if [ -f "$summary" ]; then
  k4_log "summary written to $summary"
  [ -n "$trajectory" ] && [ -f "$trajectory" ] && k4_log "trajectory written to $trajectory"
  [ -n "$bag" ] && [ -f "$bag/metadata.yaml" ] && k4_log "rosbag2 (MCAP) written to $bag"
  if [ -n "$plot" ] && [ -n "$trajectory" ]; then
    "$(k4_exe k4_formation_sim plot_run)" --trajectory "$trajectory" --config "$config" \
      --out "$plot" || k4_log "warning: plotting failed"
  fi
else
  if [ "$interrupted" != 0 ]; then
    k4_log "interrupted before the run began: no summary"
  else
    k4_log "error: the simulator wrote no summary (log: $log_dir/simulator.log)"
  fi
  [ "$sim_rc" = 0 ] && sim_rc=1
fi
[ -n "$status" ] && exit "$status"
[ "$interrupted" != 0 ] && exit 1      # a signal ended the run (the summary says where)
case "$sim_rc" in 0|1|2) exit "$sim_rc" ;; *) exit 1 ;; esac
