#!/usr/bin/env bash
# deploy/lab.sh: a lab of Raspberry Pi robots on one Wi-Fi, on this machine: network
# namespaces as hosts on one bridge. Run it as root.
#
#   deploy/lab.sh [--hosts N] [--scenario NAME] [--loss PCT,PCT,...] [--rate RATE]
#                 [--aarch64 ID,...|none] [--time-scale X] [--timeout S] [--json]
#                 [--keep-logs DIR] [--bin-dir DIR] [--pi-agent PATH] [--pi-sysroot DIR]
#                 [--zenohd PATH] [--robots N] [--fleet-rounds R] [--secure]
#
# The hosts (N in all, default 4, at least 2), each a network namespace whose only link,
# named wlan0 as on a Pi, is a veth on one bridge (the Wi-Fi; the bridge lives in a namespace
# of its own, so nothing is added to this machine's network), addresses 192.168.1.0/24:
#   - the laptop, 192.168.1.10: zenohd (deploy/zenoh/router.json5) in the router scenarios,
#     `capmesh world` holding the robots' bodies, and the injector (`capmesh inject --site`);
#   - N-1 Pis, 192.168.1.21, .22, ...: the paper's twelve robots (deploy/robots/*.toml), each
#     started by the command line of deploy/systemd/capmesh-agent.service's ExecStart with the
#     unit's RUST_LOG, the installed paths replaced by the repository's files and the robot's
#     zenoh file as it is shipped: deploy/zenoh/wifi-client.json5 (router scenarios: its
#     router, 192.168.1.10, is the laptop) or wifi-peer.json5 (peer scenarios: its seeds,
#     192.168.1.21 and .22, are the first robot of the first two Pis). A Pi that runs several
#     robots gives each one more its own port (--listen tcp/0.0.0.0:7448#iface=wlan0, ...).
#     The robots of --aarch64 (default O1,S1) run the aarch64 binary (deploy/build-pi.sh)
#     under qemu-aarch64-static on the last Pi; the others share the other Pis, in turn.
# Each Pi's link is shaped: packet loss with `iptables -m statistic` (both directions of
# wlan0; each level of --loss in turn, default 0,2,5 percent) and rate with `tc tbf` (--rate,
# default 20mbit, egress). At each loss level the paper's injections
# (orchestrator/scenarios/paper.toml) run one after the other to their end; a fresh world is
# started for each level, so every level starts from the same bodies.
#
# Scenarios (--scenario, default router):
#   router          robots are clients of zenohd on the laptop.
#   seeds           robots are peers with the shipped seeds; multicast is dropped on every
#                   host (as by an access point that blocks it): gossip over the seeds builds
#                   the mesh.
#   multicast       robots are peers whose seeds are all down (--connect to an address no one
#                   has): multicast scouting over the bridge builds the mesh.
#   boot-last       as seeds, but the last Pi (the aarch64 robots) boots after the others
#                   are on the mesh.
#   link-down       router; Job 2 to S2 (its partner S1 is on the last Pi) at real time
#                   (--time-scale 1); 0.5 s after the offer (CAPMESH_LAB_DOWN_AT_S) the last
#                   Pi's link goes down for 20 s. S2 must replace S1 (a second favor round,
#                   another partner) and the job must end: done (S1 cut off holding a box:
#                   the world drops it when S1's token goes, and the new team picks it up),
#                   or failed because the box stayed with S1 (the summary's checks say
#                   which). S1, back on the mesh, must be idle: it takes Job 2
#                   itself and does it.
#   router-restart  router; the paper's jobs, then zenohd is stopped and started again, then
#                   the paper's jobs again: the clients reconnect by themselves.
#   fleet           at scale (issue 10 item 6): every host runs zenohd (router.json5, linked
#                   to the routers of the hosts before it) and `capmesh fleet` with its share
#                   of a floor of --robots N (default 1000) robots; then the paper's
#                   injections, Phase 1 only (no world), --fleet-rounds times (default 3).
#                   Prints per host the fleet's sessions-open time and RSS and zenohd's RSS
#                   and CPU seconds (from its start to the end of the last round),
#                   and Phase 1 p50/p99 over the offers. No link shaping.
#                   CAPMESH_LAB_SETTLE_S=S waits S seconds before the first offer.
#
# --secure (router, link-down, router-restart): a fleet with certificates, as
# docs/security.md says to deploy one. `capmesh certs` makes a fleet directory for the
# paper's robots, the router (`zenohd`), the world and the operator; every session links over
# QUIC with mutual TLS and the fleet's access control, which zenohd enforces: zenohd runs the
# router's zenoh.json5, each robot the ExecStart command line with its own zenoh.json5 and
# `--mode client` (a client of the laptop's zenohd), the world and the injector theirs.
#
# Output: a summary per loss level on stderr; with --json, one JSON object on stdout:
# scenario, hosts, pi_hosts, robots, aarch64_robots, aarch64, jobs_total, jobs_done,
# jobs_infeasible, jobs_expected_done, aarch64_helped, levels (per loss level: loss_pct,
# jobs, done, p50_ms, p99_ms of Phase 1 as the agents measured it, nearest rank), checks,
# elapsed_s, ok.
#
# Exit codes: 0 every job the fleet can do was done (Job 1 to B1 is infeasible, as in the
# paper), one of them with an aarch64 helper (when there are aarch64 robots), and the
# scenario's own checks passed (fleet: some offer got its Phase 1 outcome); 1 something
# failed (the message says what; the processes'
# logs are printed, or kept with --keep-logs); 2 bad arguments or a missing tool or binary.
# Bounded: it gives up after --timeout seconds (default 900). However it stops, it stops
# every process it started and deletes every namespace it made (trap on EXIT).
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
hosts=4
scenario=router
loss_levels=0,2,5
rate=20mbit
aarch64=O1,S1
time_scale=""
timeout_s=900
json=0
keep_logs=""
bin_dir="${CARGO_TARGET_DIR:-$repo/target}/debug"
pi_agent="$repo/target/aarch64-unknown-linux-gnu/release/capmesh-agent"
pi_sysroot="${CAPMESH_CACHE:-$HOME/.cache/capmesh}/pi-root/usr/aarch64-linux-gnu"
zenohd=""
fleet_robots=1000
fleet_rounds=3
secure=0

usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; }
bad() { echo "lab: $*" >&2; exit 2; }
need_value() { [ "$2" -ge 2 ] || bad "$1 needs a value (see --help)"; }

while [ $# -gt 0 ]; do
  case "$1" in
    --hosts) need_value "$1" $#; hosts=$2; shift 2 ;;
    --scenario) need_value "$1" $#; scenario=$2; shift 2 ;;
    --loss) need_value "$1" $#; loss_levels=$2; shift 2 ;;
    --rate) need_value "$1" $#; rate=$2; shift 2 ;;
    --aarch64) need_value "$1" $#; aarch64=$2; shift 2 ;;
    --time-scale) need_value "$1" $#; time_scale=$2; shift 2 ;;
    --timeout) need_value "$1" $#; timeout_s=$2; shift 2 ;;
    --json) json=1; shift ;;
    --keep-logs) need_value "$1" $#; keep_logs=$2; shift 2 ;;
    --bin-dir) need_value "$1" $#; bin_dir=$2; shift 2 ;;
    --pi-agent) need_value "$1" $#; pi_agent=$2; shift 2 ;;
    --pi-sysroot) need_value "$1" $#; pi_sysroot=$2; shift 2 ;;
    --zenohd) need_value "$1" $#; zenohd=$2; shift 2 ;;
    --robots) need_value "$1" $#; fleet_robots=$2; shift 2 ;;
    --fleet-rounds) need_value "$1" $#; fleet_rounds=$2; shift 2 ;;
    --secure) secure=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) bad "unknown argument '$1' (see --help)" ;;
  esac
done

case "$hosts" in ''|*[!0-9]*) bad "--hosts: expected a whole number, got '$hosts'" ;; esac
[ "$hosts" -ge 2 ] && [ "$hosts" -le 60 ] || bad "--hosts: expected 2 to 60, got $hosts"
case "$scenario" in
  router|seeds|multicast|boot-last|link-down|router-restart|fleet) ;;
  *) bad "--scenario: expected router, seeds, multicast, boot-last, link-down, router-restart or fleet, got '$scenario'" ;;
esac
for level in ${loss_levels//,/ }; do
  case "$level" in ''|*[!0-9]*) bad "--loss: expected whole percentages like 0,2,5, got '$loss_levels'" ;; esac
  [ "$level" -le 50 ] || bad "--loss: $level% is more than 50%"
done
case "$fleet_robots$fleet_rounds" in ''|*[!0-9]*) bad "--robots, --fleet-rounds: expected whole numbers" ;; esac
case "$timeout_s" in ''|*[!0-9]*) bad "--timeout: expected seconds, got '$timeout_s'" ;; esac
[[ "$rate" =~ ^[0-9]+(bit|kbit|mbit|gbit)$ ]] || bad "--rate: expected a tc rate like 20mbit, got '$rate'"
if [ -z "$time_scale" ]; then
  if [ "$scenario" = link-down ]; then time_scale=1; else time_scale=0; fi
fi
[[ "$time_scale" =~ ^[0-9]+(\.[0-9]+)?$ ]] || bad "--time-scale: expected a number >= 0, got '$time_scale'"
case "$scenario" in
  link-down) loss_levels=0 ;;              # one run, at no loss: the link itself goes down
  router-restart) loss_levels=0 ;;         # before and after the restart, at no loss
esac

[ "$(id -u)" = 0 ] || bad "needs root (network namespaces, veth, iptables, tc): run it with sudo"
for tool in ip iptables tc python3 timeout; do
  command -v "$tool" >/dev/null 2>&1 || bad "$tool is not installed (Debian: apt-get install iproute2 iptables python3 coreutils)"
done

# --- What runs ------------------------------------------------------------------------------
capmesh="$bin_dir/capmesh"
agent="$bin_dir/capmesh-agent"
[ -x "$capmesh" ] || bad "$capmesh is missing: cargo build -p capmesh-orchestrator -p capmesh-agent (or --bin-dir DIR)"
[ -x "$agent" ] || bad "$agent is missing: cargo build -p capmesh-agent (or --bin-dir DIR)"
router_scenario=0
case "$scenario" in router|link-down|router-restart|fleet) router_scenario=1 ;; esac
[ "$scenario" = fleet ] && aarch64=none
if [ "$secure" = 1 ]; then
  case "$scenario" in router|link-down|router-restart) ;;
    *) bad "--secure: only with the router scenarios (router, link-down, router-restart)" ;; esac
fi
if [ "$router_scenario" = 1 ]; then
  if [ -z "$zenohd" ]; then
    zenohd=$(command -v zenohd || true)
    [ -n "$zenohd" ] || zenohd="${CAPMESH_CACHE:-$HOME/.cache/capmesh}/bin/zenohd"
  fi
  [ -x "$zenohd" ] || bad "zenohd is missing ($zenohd): --zenohd \"$(deploy/zenohd.sh)\" (zenohd 1.10.2 with capmesh's patch)"
fi
[ "$aarch64" = none ] && aarch64=""
if [ -n "$aarch64" ]; then
  [ -f "$pi_agent" ] || bad "$pi_agent is missing: deploy/build-pi.sh builds it (or --pi-agent PATH, or --aarch64 none)"
  [ -f "$pi_sysroot/lib/ld-linux-aarch64.so.1" ] || bad "$pi_sysroot has no aarch64 libc (deploy/build-pi.sh makes it; or --pi-sysroot DIR)"
  command -v qemu-aarch64-static >/dev/null 2>&1 || bad "qemu-aarch64-static is not installed (Debian: apt-get install qemu-user-static)"
fi
unit="$repo/deploy/systemd/capmesh-agent.service"
exec_start=$(sed -n 's/^ExecStart=//p' "$unit")
unit_env=$(sed -n 's/^Environment=//p' "$unit")
[ -n "$exec_start" ] || bad "$unit: no ExecStart line"
read -r -a unit_words <<<"$exec_start"
[ "${unit_words[0]}" = /usr/bin/capmesh-agent ] || bad "$unit: ExecStart does not start /usr/bin/capmesh-agent"
# The unit's variables as systemd expands them from its Environment= line (the robot's
# agent.env and /etc/default/capmesh-agent are not read: the lab's fleet is the default's):
# `${NAME}` is one word, `$NAME` its value split at blanks (none when empty).
declare -A unit_var=()
for pair in $unit_env; do unit_var[${pair%%=*}]=${pair#*=}; done
exec_words=()
for word in "${unit_words[@]}"; do
  case "$word" in
    '${'*'}') name=${word#??}; exec_words+=("${unit_var[${name%?}]:-}") ;;
    '$'*) for w in ${unit_var[${word#?}]:-}; do exec_words+=("$w"); done ;;
    *) exec_words+=("$word") ;;
  esac
done

robots=()
for f in "$repo"/deploy/robots/*.toml; do robots+=("$(basename "$f" .toml)"); done
for id in ${aarch64//,/ }; do
  [ -f "$repo/deploy/robots/$id.toml" ] || bad "--aarch64: no robot $id in deploy/robots"
done
is_aarch64() { case ",$aarch64," in *",$1,"*) return 0 ;; *) return 1 ;; esac; }

# Hosts: 0 the laptop; 1..N-1 the Pis. The aarch64 robots on the last Pi (alone there when
# there are at least two Pis), the others in turn on the rest.
pis=$((hosts - 1))
ip_of() { if [ "$1" = 0 ]; then echo 192.168.1.10; else echo "192.168.1.$((20 + $1))"; fi; }
declare -A host_of port_of
x86_hosts=$pis
if [ -n "$aarch64" ] && [ "$pis" -ge 2 ]; then x86_hosts=$((pis - 1)); fi
turn=0
for id in "${robots[@]}"; do
  if is_aarch64 "$id"; then
    host_of[$id]=$pis
  else
    host_of[$id]=$((turn % x86_hosts + 1))
    turn=$((turn + 1))
  fi
done
declare -A used
for id in "${robots[@]}"; do
  h=${host_of[$id]}
  n=${used[$h]:-0}
  port_of[$id]=$((7447 + n))
  used[$h]=$((n + 1))
done
all_ids=$(IFS=,; echo "${robots[*]}")

# --- Clean-up, whatever happens ---------------------------------------------------------------
tag="cml$$"
air="$tag-air"
namespaces=()
pids=()
declare -A pid_of
work=$(mktemp -d "${TMPDIR:-/tmp}/capmesh-lab.XXXXXX")
logs="$work/logs"
mkdir -p "$logs"
watchdog=""
started_s=$(date +%s)

stop_pid() {
  local pid=$1
  kill -TERM "$pid" 2>/dev/null || return 0
  for _ in $(seq 1 150); do kill -0 "$pid" 2>/dev/null || return 0; sleep 0.1; done
  kill -KILL "$pid" 2>/dev/null || true
}

cleanup() {
  local code=$?
  trap - EXIT INT TERM
  [ -n "$watchdog" ] && kill "$watchdog" 2>/dev/null || true
  # Stop every process, all at once, then wait for each (SIGTERM: they leave the mesh).
  for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
  for pid in "${pids[@]}"; do stop_pid "$pid"; done
  for ns in "${namespaces[@]}"; do
    # Anything left in the namespace (there should be nothing), then the namespace.
    for pid in $(ip netns pids "$ns" 2>/dev/null); do kill -KILL "$pid" 2>/dev/null || true; done
    ip netns del "$ns" 2>/dev/null || true
  done
  if [ "$code" != 0 ] && [ -d "$logs" ] && [ -z "$keep_logs" ]; then
    for f in "$logs"/*.log; do
      [ -s "$f" ] || continue
      echo "---- $(basename "$f") (last 30 lines)" >&2
      tail -n 30 "$f" >&2
    done
  fi
  if [ -n "$keep_logs" ] && [ -d "$logs" ]; then
    mkdir -p "$keep_logs" && cp -r "$logs"/. "$keep_logs"/ && echo "lab: logs in $keep_logs" >&2
  fi
  rm -rf "$work"
  exit "$code"
}
trap cleanup EXIT
trap 'echo "lab: interrupted" >&2; exit 1' INT TERM

say() { echo "lab: $*" >&2; }
fail() { say "FAILED: $*"; exit 1; }

# The whole run is bounded.
# (Its sleep holds no output open, and goes with it: a pipe from this script ends with it.)
(
  trap 'kill "$nap" 2>/dev/null; exit 0' TERM
  sleep "$timeout_s" >/dev/null 2>&1 </dev/null &
  nap=$!
  wait "$nap"
  say "timed out after $timeout_s s"
  kill -TERM $$
) &
watchdog=$!

# --- The network ------------------------------------------------------------------------------
# One line of the results file, as JSON: LEVEL JOB TO METHOD EXIT_CODE RECORD_FILE (the
# record is {} when the injector wrote none).
result_line() {
  python3 - "$@" <<'EOF'
import json, sys
level, job, to, method, code, out = sys.argv[1:7]
try:
    record = json.load(open(out))
except ValueError:
    record = {}
print(json.dumps({"level": level, "job": job, "to": to, "method": method,
                  "code": int(code), "record": record}))
EOF
}
ns_of() { echo "$tag-h$1"; }
in_ns() { local h=$1; shift; ip netns exec "$(ns_of "$h")" "$@"; }

ip netns add "$air"; namespaces+=("$air")
ip -n "$air" link set lo up
ip -n "$air" link add br0 type bridge
# No IGMP snooping: the bridge floods multicast as a simple access point does.
ip -n "$air" link set br0 type bridge mcast_snooping 0
ip -n "$air" link set br0 up
for h in $(seq 0 "$pis"); do
  ns=$(ns_of "$h")
  ip netns add "$ns"; namespaces+=("$ns")
  ip -n "$ns" link set lo up
  ip link add "v$h" netns "$air" type veth peer name wlan0 netns "$ns"
  ip -n "$air" link set "v$h" master br0 up
  ip -n "$ns" addr add "$(ip_of "$h")/24" dev wlan0
  ip -n "$ns" link set wlan0 up
  ip -n "$ns" route add 224.0.0.0/4 dev wlan0
  if [ "$h" != 0 ]; then
    # The Pi's Wi-Fi: its loss (chain LABLOSS, set per level) and its rate.
    in_ns "$h" iptables -N LABLOSS
    in_ns "$h" iptables -A INPUT -i wlan0 -j LABLOSS
    in_ns "$h" iptables -A OUTPUT -o wlan0 -j LABLOSS
    [ "$scenario" = fleet ] || in_ns "$h" tc qdisc add dev wlan0 root tbf rate "$rate" burst 32kbit latency 400ms
  fi
  case "$scenario" in
    seeds|boot-last)
      # An access point that drops multicast.
      in_ns "$h" iptables -A INPUT -d 224.0.0.0/4 -j DROP
      in_ns "$h" iptables -A OUTPUT -d 224.0.0.0/4 -j DROP ;;
  esac
done
set_loss() {
  local pct=$1 p
  p=$(python3 -c "print($pct / 100)")
  for h in $(seq 1 "$pis"); do
    in_ns "$h" iptables -F LABLOSS
    if [ "$pct" != 0 ]; then
      in_ns "$h" iptables -A LABLOSS -m statistic --mode random --probability "$p" -j DROP
    fi
  done
}
# Seconds since the start, for the log.
now() { echo $(( $(date +%s) - started_s )); }

# --- Processes --------------------------------------------------------------------------------
# start NAME HOST ENV... -- COMMAND...: runs it in the host's namespace, output to its log.
start() {
  local name=$1 h=$2; shift 2
  local envs=()
  while [ "$1" != -- ]; do envs+=("$1"); shift; done
  shift
  ip netns exec "$(ns_of "$h")" env "${envs[@]}" "$@" >>"$logs/$name.log" 2>&1 &
  pids+=($!)
  pid_of[$name]=$!
}
stop() {
  local name=$1
  [ -n "${pid_of[$name]:-}" ] || return 0
  stop_pid "${pid_of[$name]}"
  unset "pid_of[$name]"
}

# The laptop's own sessions (world, injector, alive): clients of zenohd on loopback, or peers
# with the shipped peer file, linked to the world's port.
fleet_dir="$work/fleet"
if [ "$secure" = 1 ]; then
  # The fleet's certificates and rules: every robot, the router, the world, the operator (the
  # injector) and the viewer (`capmesh alive`, which only watches).
  certs_args=(certs --dir "$fleet_dir" --fleet capmesh --router zenohd
    --listen quic/0.0.0.0:7447 --connect quic/192.168.1.10:7447)
  for id in "${robots[@]}"; do certs_args+=(--robot "$id"); done
  "$capmesh" "${certs_args[@]}" >"$logs/certs.log" 2>&1 || fail "capmesh certs failed (see its log)"
  laptop_mesh=(--zenoh-config "$fleet_dir/operator/zenoh.json5" --mode client --connect quic/127.0.0.1:7447)
  viewer_mesh=(--zenoh-config "$fleet_dir/viewer/zenoh.json5" --mode client --connect quic/127.0.0.1:7447)
  world_mesh=(--zenoh-config "$fleet_dir/world/zenoh.json5" --mode client --connect quic/127.0.0.1:7447)
elif [ "$router_scenario" = 1 ]; then
  laptop_mesh=(--mode client --connect tcp/127.0.0.1:7447)
  world_mesh=(--mode client --connect tcp/127.0.0.1:7447)
else
  dead=tcp/192.168.1.250:7447   # no host has this address: a seed that is down
  world_connect=(--connect tcp/192.168.1.21:7447 --connect tcp/192.168.1.22:7447)
  [ "$scenario" = multicast ] && world_connect=(--connect "$dead")
  world_mesh=(--zenoh-config "$repo/deploy/zenoh/wifi-peer.json5" "${world_connect[@]}")
  laptop_mesh=(--zenoh-config "$repo/deploy/zenoh/wifi-peer.json5"
    --listen "tcp/0.0.0.0:7448#iface=wlan0" --connect tcp/192.168.1.10:7447)
fi

router_listens() {
  if [ "$secure" = 1 ]; then
    in_ns 0 ss -Hlun 'sport = :7447' 2>/dev/null | grep -q .
  else
    in_ns 0 bash -c 'exec 3<>/dev/tcp/127.0.0.1/7447' 2>/dev/null
  fi
}
start_router() {
  if [ "$secure" = 1 ]; then
    # The router's own file (router mode, the fleet's rules, QUIC on 7447); it connects to
    # no one (the file's connect list is the robots' way to it).
    start zenohd 0 RUST_LOG=warn -- "$zenohd" --config "$fleet_dir/zenohd/zenoh.json5" \
      --cfg 'connect/endpoints:[]'
  else
    start zenohd 0 RUST_LOG=warn -- "$zenohd" --config "$repo/deploy/zenoh/router.json5"
  fi
  # The laptop's own clients (world, injector) give up at once without their router.
  for _ in $(seq 1 150); do
    router_listens && return 0
    kill -0 "${pid_of[zenohd]}" 2>/dev/null || fail "zenohd exited (see its log)"
    sleep 0.2
  done
  fail "zenohd does not listen on port 7447 after 30 s"
}
world_runs=0
start_world() {
  world_runs=$((world_runs + 1))
  start world 0 RUST_LOG=warn -- "$capmesh" world --scenario "$repo/orchestrator/scenarios/paper.toml" \
    --robots "$all_ids" --time-scale "$time_scale" "${world_mesh[@]}"
}
start_robot() {
  local id=$1 h=${host_of[$1]} cmd=() word zenoh_file
  if [ "$router_scenario" = 1 ]; then
    zenoh_file="$repo/deploy/zenoh/wifi-client.json5"
  else
    zenoh_file="$repo/deploy/zenoh/wifi-peer.json5"
  fi
  if is_aarch64 "$id"; then
    cmd=(qemu-aarch64-static -L "$pi_sysroot" "$pi_agent")
  else
    cmd=("$agent")
  fi
  [ "$secure" = 1 ] && zenoh_file="$fleet_dir/$id/zenoh.json5"
  for word in "${exec_words[@]:1}"; do
    case "$word" in
      /etc/capmesh/robot.toml) cmd+=("$repo/deploy/robots/$id.toml") ;;
      /etc/capmesh/zenoh.json5) cmd+=("$zenoh_file") ;;
      *) cmd+=("$word") ;;
    esac
  done
  [ "$secure" = 1 ] && cmd+=(--mode client)
  if [ "$router_scenario" = 0 ] && [ "${port_of[$id]}" != 7447 ]; then
    cmd+=(--listen "tcp/0.0.0.0:${port_of[$id]}#iface=wlan0")
  fi
  [ "$scenario" = multicast ] && cmd+=(--connect "$dead")
  start "$id" "$h" $unit_env -- "${cmd[@]}"
}
# capmesh_laptop OUT ARGS...: `capmesh ARGS` on the laptop, stdout to OUT. In the
# background and waited for, so that a signal (the watchdog) is handled at once; whatever it
# leaves running, the clean-up kills with its namespace.
capmesh_laptop() {
  local out=$1; shift
  in_ns 0 env RUST_LOG=warn "$capmesh" "$@" >"$out" 2>>"$logs/laptop.log" &
  wait $!
}
wait_alive() {
  # wait_alive ID,... SECONDS
  local mesh=("${laptop_mesh[@]}")
  [ "$secure" = 1 ] && mesh=("${viewer_mesh[@]}")
  if ! capmesh_laptop "$work/alive.json" alive --robots "$1" --timeout-ms "$(($2 * 1000))" --json "${mesh[@]}"; then
    fail "robots not on the mesh after $2 s: $(python3 -c 'import json,sys; print(", ".join(json.load(open(sys.argv[1]))["missing"]))' "$work/alive.json" 2>/dev/null || echo "?")"
  fi
}
check_running() {
  local name
  for name in "${!pid_of[@]}"; do
    kill -0 "${pid_of[$name]}" 2>/dev/null || fail "$name exited early (see its log)"
  done
}

# --- Injections -------------------------------------------------------------------------------
injections=$(python3 - "$repo/orchestrator/scenarios/paper.toml" <<'EOF'
import sys, tomllib
with open(sys.argv[1], "rb") as f:
    s = tomllib.load(f)
for i in s["injections"]:
    print(i["job"], i["agent"], i.get("method", "passive"))
EOF
)
results="$work/results.jsonl"
: >"$results"
# inject LEVEL JOB AGENT METHOD: one job to its end; its final record, tagged, in $results.
inject() {
  local level=$1 job=$2 to=$3 method=$4 code=0
  local out="$work/inject-$BASHPID.json"
  capmesh_laptop "$out" inject --scenario "$repo/orchestrator/scenarios/paper.toml" --job "$job" \
    --to "$to" --method "$method" --site --json --timeout-ms 60000 --done-timeout-ms 240000 \
    "${laptop_mesh[@]}" || code=$?
  result_line "$level" "$job" "$to" "$method" "$code" "$out" >>"$results"
  local status
  # The status, and for a job that did not end done or infeasible, why.
  status=$(tail -n 1 "$results" | python3 -c 'import json,sys
r = json.load(sys.stdin); rec = r["record"]
status = rec.get("status", "no answer (exit %d)" % r["code"])
why = rec.get("reason") if status not in ("done", "infeasible") else None
print(status + (" (%s)" % why if why else ""))')
  say "[$(now) s] level $level: $job to $to ($method): $status"
}
run_paper_jobs() {
  local level=$1 job to method
  while read -r job to method; do
    inject "$level" "$job" "$to" "$method"
  done <<<"$injections"
}

# --- The fleet scenario: one router and one `capmesh fleet` per host, routers linked --------
if [ "$scenario" = fleet ]; then
  say "scenario fleet: $hosts hosts, each zenohd (linked to the others) and capmesh fleet with $((fleet_robots / hosts)) of $fleet_robots robots"
  for h in $(seq 0 "$pis"); do
    links=()
    for o in $(seq 0 $((h - 1))); do links+=(-e "tcp/$(ip_of "$o"):7447"); done
    # router.json5 admits 1000 sessions; a host's share of a large floor needs more. Its
    # admin space, read-only, is where `capmesh fleet` counts its robots' declarations
    # (`declarations_per_robot`, orchestrator/src/declarations.rs).
    start "zenohd-h$h" "$h" RUST_LOG=warn -- "$zenohd" --config "$repo/deploy/zenoh/router.json5" \
      --cfg "transport/unicast/max_sessions:$((fleet_robots / hosts + 100))" \
      --cfg "adminspace/enabled:true" --adminspace-permissions r "${links[@]}"
  done
  for h in $(seq 0 "$pis"); do
    for _ in $(seq 1 150); do
      in_ns "$h" bash -c 'exec 3<>/dev/tcp/127.0.0.1/7447' 2>/dev/null && break
      sleep 0.2
    done
  done
  for h in $(seq 0 "$pis"); do
    ip netns exec "$(ns_of "$h")" env RUST_LOG=warn "$capmesh" fleet --robots "$fleet_robots" \
      --scenario "$repo/orchestrator/scenarios/paper.toml" \
      --hosts "$hosts" --host "$h" --connect tcp/127.0.0.1:7447 --json \
      >"$work/fleet-h$h.json" 2>>"$logs/fleet-h$h.log" &
    pids+=($!)
    pid_of[fleet-h$h]=$!
  done
  fleet_started=$(date +%s)
  for h in $(seq 0 "$pis"); do
    until [ -s "$work/fleet-h$h.json" ]; do
      kill -0 "${pid_of[fleet-h$h]}" 2>/dev/null || fail "capmesh fleet on host $h exited (see its log)"
      sleep 1
    done
  done
  say "[$(now) s] every fleet on the mesh ($(( $(date +%s) - fleet_started )) s after they started)"
  laptop_mesh=(--mode client --connect tcp/127.0.0.1:7447)
  # CAPMESH_LAB_SETTLE_S: seconds to let the router mesh settle before the first offer.
  settle_s=${CAPMESH_LAB_SETTLE_S:-0}
  case "$settle_s" in ''|*[!0-9]*) fail "CAPMESH_LAB_SETTLE_S: expected whole seconds, got '$settle_s'" ;; esac
  if [ "$settle_s" -gt 0 ]; then
    say "[$(now) s] letting the routers settle for $settle_s s"
    sleep "$settle_s"
  fi
  # Phase 1 only (no world): the paper's injections, to the scenario's own robots (spread
  # over the hosts by their index), --fleet-rounds times.
  for round in $(seq 1 "$fleet_rounds"); do
    while read -r job to method; do
      out="$work/inject.json"
      code=0
      capmesh_laptop "$out" inject --scenario "$repo/orchestrator/scenarios/paper.toml" --job "$job" \
        --to "$to" --method "$method" --json --timeout-ms 60000 "${laptop_mesh[@]}" || code=$?
      result_line "$round" "$job" "$to" "$method" "$code" "$out" >>"$results"
    done <<<"$injections"
    # A committed job fails at its first action (no world): let the teams dissolve.
    sleep 3
  done
  rss_of() { ps -o rss= -p "$1" 2>/dev/null | awk '{printf "%d", $1 / 1024}'; }
  # CPU seconds (user + system) a process has used so far: /proc/PID/stat fields 14 and 15,
  # in clock ticks.
  cpu_s_of() {
    awk -v hz="$(getconf CLK_TCK)" '{printf "%.1f", ($14 + $15) / hz}' "/proc/$1/stat" 2>/dev/null || echo null
  }
  hosts_json="["
  for h in $(seq 0 "$pis"); do
    [ "$h" = 0 ] || hosts_json+=","
    hosts_json+="{\"host\":$h,\"fleet\":$(cat "$work/fleet-h$h.json"),\"zenohd_rss_mb\":$(rss_of "${pid_of[zenohd-h$h]}"),\"zenohd_cpu_s\":$(cpu_s_of "${pid_of[zenohd-h$h]}"),\"fleet_rss_mb_end\":$(rss_of "${pid_of[fleet-h$h]}")}"
  done
  hosts_json+="]"
  summary=$(python3 - "$results" "$hosts" "$fleet_robots" "$hosts_json" "$(now)" <<'EOF'
import json, math, sys
path, hosts, robots, per_host, elapsed = sys.argv[1:6]
rows = [json.loads(l) for l in open(path)]
def rank(v, q):
    v = sorted(v)
    return round(v[max(0, math.ceil(q * len(v)) - 1)], 1) if v else None
ph = [float(r["record"]["phase1_ms"]) for r in rows
      if r["record"].get("status") in ("committed", "infeasible")]
statuses = {}
for r in rows:
    s = r["record"].get("status", "no answer")
    statuses[s] = statuses.get(s, 0) + 1
print(json.dumps({"scenario": "fleet", "hosts": int(hosts), "robots": int(robots),
                  "per_host": json.loads(per_host), "offers": len(rows), "statuses": statuses,
                  "phase1_samples": len(ph), "p50_ms": rank(ph, 0.5), "p99_ms": rank(ph, 0.99),
                  "elapsed_s": int(elapsed), "ok": len(ph) > 0}))
EOF
)
  say "$summary"
  [ "$json" = 1 ] && echo "$summary"
  ok=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["ok"])' "$summary")
  [ "$ok" = True ] || fail "no offer of the fleet scenario got a Phase 1 outcome"
  exit 0
fi

# --- Run ----------------------------------------------------------------------------------------
say "scenario $scenario: $hosts hosts (laptop + $pis Pis), ${#robots[@]} robots, aarch64: ${aarch64:-none}; rate $rate; loss ${loss_levels}%"
for id in "${robots[@]}"; do
  say "  ${id} on pi${host_of[$id]} ($(ip_of "${host_of[$id]}"))$(is_aarch64 "$id" && echo ', aarch64 under qemu')"
done
[ "$router_scenario" = 1 ] && start_router
start_world
later=()
for id in "${robots[@]}"; do
  if [ "$scenario" = boot-last ] && [ "${host_of[$id]}" = "$pis" ]; then later+=("$id"); continue; fi
  start_robot "$id"
done
checks=()
if [ "$scenario" = boot-last ]; then
  first=$(for id in "${robots[@]}"; do [ "${host_of[$id]}" = "$pis" ] || echo "$id"; done | paste -sd,)
  wait_alive "$first" 120
  say "[$(now) s] on the mesh: $first; now pi$pis boots (${later[*]})"
  for id in "${later[@]}"; do start_robot "$id"; done
  checks+=("pi$pis booted last")
fi
wait_alive "$all_ids" 180
check_running
say "[$(now) s] all ${#robots[@]} robots on the mesh"
# Gossip and scouting keep linking peers for a moment after every token is visible.
[ "$router_scenario" = 0 ] && sleep 3

case "$scenario" in
  link-down)
    set_loss 0
    last_air="v$pis"
    # Just after Phase 1: S1 is on its way, most of the time. (Cut off once it holds a box,
    # the box stays in its gripper and the new team cannot finish: see deploy/README.md.)
    down_at=${CAPMESH_LAB_DOWN_AT_S:-0.5}
    inject 0 job2 S2 passive &
    injector=$!
    sleep "$down_at"
    say "[$(now) s] pi$pis's link goes down for 20 s"
    ip -n "$air" link set "$last_air" down
    sleep 20
    ip -n "$air" link set "$last_air" up
    say "[$(now) s] pi$pis's link is back"
    wait "$injector" || true
    outcome=$(python3 - "$results" <<'EOF'
import json, sys
r = [json.loads(l) for l in open(sys.argv[1])][-1]["record"]
print("lab: job2 to S2: status %s, %s round(s), helpers %s, reason %s"
      % (r.get("status"), r.get("rounds"), r.get("helpers"), r.get("reason")), file=sys.stderr)
replaced = r.get("rounds", 0) > 1 and (r.get("helpers") or []) not in ([], ["S1"])
if not replaced:
    print("no replacement")
elif r.get("status") == "done":
    print("done")
elif "job layer is not the goal" in (r.get("reason") or ""):
    # S1 was cut off holding a box: the new team cannot move it (deploy/README.md).
    print("failed: a box stayed with S1")
else:
    print("ended %s: %s" % (r.get("status"), r.get("reason")))
EOF
)
    case "$outcome" in
      done|"failed: a box stayed with S1") ;;
      *) fail "job2 to S2: S1 was not replaced, or the job did not end ($outcome)" ;;
    esac
    checks+=("S1 lost and replaced; job2 to S2 $outcome")
    wait_alive S1 120
    say "[$(now) s] S1 is back on the mesh"
    # Idle again: it takes a job itself (a robot that is not idle refuses one). It may still
    # be ending what it did while cut off (a step waits for its body up to 120 s): retry.
    for _ in $(seq 1 15); do
      inject rejoin job2 S1 passive
      status=$(tail -n 1 "$results" | python3 -c 'import json,sys; print(json.load(sys.stdin)["record"].get("status",""))')
      [ "$status" = done ] && break
      sleep 10
    done
    [ "$status" = done ] || fail "S1 did not take a job after its link came back"
    checks+=("S1 rejoined idle: job2 to S1 done")
    ;;
  router-restart)
    run_paper_jobs 0
    say "[$(now) s] zenohd restarts"
    stop zenohd
    sleep 2
    start_router
    wait_alive "$all_ids" 120
    say "[$(now) s] all robots back on the mesh"
    run_paper_jobs after-restart
    checks+=("every robot reconnected to the restarted zenohd")
    ;;
  *)
    first_level=1
    for level in ${loss_levels//,/ }; do
      if [ "$first_level" = 0 ]; then
        # A fresh world per level: the same bodies, batteries and places for every level.
        stop world
        start_world
        sleep 1
      fi
      first_level=0
      set_loss "$level"
      say "[$(now) s] loss $level%"
      run_paper_jobs "$level"
    done
    ;;
esac
check_running

# --- Summary ------------------------------------------------------------------------------------
summary=$(LAB_SECURE=$secure python3 - "$results" "$scenario" "$hosts" "${#robots[@]}" "$aarch64" "$(now)" "$(IFS='|'; echo "${checks[*]:-}")" <<'EOF'
import json, math, os, sys
path, scenario, hosts, robots, aarch64, elapsed, checks = sys.argv[1:8]
rows = [json.loads(l) for l in open(path)]
# link-down: only the last try of S1's own job counts (the ones before found it still busy).
rejoin = [r for r in rows if r["level"] == "rejoin"]
rows = [r for r in rows if r["level"] != "rejoin"] + rejoin[-1:]
arm = [a for a in aarch64.split(",") if a]
def rank(values, q):
    if not values:
        return None
    v = sorted(values)
    return round(v[max(0, math.ceil(q * len(v)) - 1)], 1)
levels, order = {}, []
expected_done = 0
helped = []
for r in rows:
    rec = r["record"]
    lvl = r["level"]
    if lvl not in levels:
        levels[lvl] = {"jobs": 0, "done": 0, "phase1": []}
        order.append(lvl)
    L = levels[lvl]
    L["jobs"] += 1
    if rec.get("status") == "done":
        L["done"] += 1
    if "phase1_ms" in rec:
        L["phase1"].append(float(rec["phase1_ms"]))
    boxed = scenario == "link-down" and "job layer is not the goal" in (rec.get("reason") or "")
    if (r["job"], r["to"]) != ("job1", "B1") and not boxed:
        expected_done += 1
    helpers = rec.get("helpers") or []
    if rec.get("status") == "done" and any(h in arm for h in helpers):
        helped.append("%s to %s, helped by %s, level %s" % (r["job"], r["to"], ",".join(helpers), lvl))
out_levels = []
for lvl in order:
    L = levels[lvl]
    entry = {"jobs": L["jobs"], "done": L["done"],
             "p50_ms": rank(L["phase1"], 0.5), "p99_ms": rank(L["phase1"], 0.99)}
    if lvl.isdigit():
        entry = {"loss_pct": int(lvl), **entry}
    else:
        entry = {"phase": lvl, **entry}
    out_levels.append(entry)
done = sum(L["done"] for L in levels.values())
infeasible = sum(1 for r in rows if r["record"].get("status") == "infeasible")
# Every job the fleet can do done; one with an aarch64 helper where the paper's jobs ran.
paper_jobs = scenario != "link-down"
ok = done >= expected_done and (not arm or not paper_jobs or bool(helped))
summary = {
    "scenario": scenario, "secure": os.environ.get("LAB_SECURE") == "1",
    "hosts": int(hosts), "pi_hosts": int(hosts) - 1,
    "robots": int(robots), "aarch64_robots": len(arm), "aarch64": arm,
    "jobs_total": len(rows), "jobs_done": done, "jobs_infeasible": infeasible,
    "jobs_expected_done": expected_done, "aarch64_helped": helped,
    "levels": out_levels, "checks": [c for c in checks.split("|") if c],
    "elapsed_s": int(elapsed), "ok": ok,
}
print(json.dumps(summary))
EOF
)
python3 - "$summary" >&2 <<'EOF'
import json, sys
s = json.loads(sys.argv[1])
print("lab: %d hosts, %d robots (%d aarch64)%s: %d of %d jobs done (%d infeasible; %d expected done)"
      % (s["hosts"], s["robots"], s["aarch64_robots"],
         ", mTLS + ACL over QUIC" if s["secure"] else "", s["jobs_done"], s["jobs_total"],
         s["jobs_infeasible"], s["jobs_expected_done"]))
for l in s["levels"]:
    what = ("loss %d%%" % l["loss_pct"]) if "loss_pct" in l else l["phase"]
    print("lab:   %-14s %d/%d done, Phase 1 p50 %s ms, p99 %s ms" % (what, l["done"], l["jobs"], l["p50_ms"], l["p99_ms"]))
for h in s["aarch64_helped"]:
    print("lab:   aarch64: " + h)
for c in s["checks"]:
    print("lab:   checked: " + c)
EOF
[ "$json" = 1 ] && echo "$summary"
ok=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["ok"])' "$summary")
[ "$ok" = True ] || fail "not every job the fleet can do was done, or none had an aarch64 robot in its team"
say "ok ($(now) s)"
