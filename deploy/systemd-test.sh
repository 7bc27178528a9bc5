#!/usr/bin/env bash
# deploy/systemd-test.sh: the capmesh-agent Debian package under a real systemd, on this
# machine. A Debian root boots as a container with systemd as its PID 1
# (systemd-nspawn --boot), on a network namespace of its own linked to a "laptop" namespace;
# the package and a robot's bundle are installed in it the way a Pi gets them, and the unit
# is checked against what its comments say.
#
#   deploy/systemd-test.sh --deb FILE [--bin-dir DIR] [--agent FILE] [--suite bookworm|trixie]
#                          [--cache DIR] [--timeout S] [--keep-logs DIR] [--json]
#
# --deb      the amd64 capmesh-agent package (deploy/package.sh writes it)
# --bin-dir  where the laptop's x86 binaries are: capmesh (world, inject, alive, certs,
#            provision) and capmesh-agent (the robot S2); default: target/debug
# --agent    the laptop's capmesh-agent elsewhere (default: DIR/capmesh-agent)
# --suite    the container's Debian: trixie (default; Raspberry Pi OS trixie, systemd 257)
#            or bookworm (Raspberry Pi OS bookworm, systemd 252)
# --cache    the container's root is made once (debootstrap) and kept in DIR/nspawn-<suite>
#            (default $CAPMESH_CACHE or ~/.cache/capmesh); each run boots a copy of it
#
# The network: namespace <tag>-lab is the laptop, 192.168.1.22 (the second seed of
# deploy/zenoh/wifi-peer.json5): `capmesh world` (the bodies) on port 7447, the x86 robot S2
# on 7448, the injector. The container (namespace <tag>-pi, link wlan0, 192.168.1.21: the
# first seed) runs robot S1 from its bundle. A veth pair between the two, nothing else:
# nothing on this machine's own network changes.
#
# Checks, in order (each says what it measured):
#   plain bundle (deploy/zenoh/wifi-peer.json5 as shipped), the unit enabled before boot:
#    1 boot: the container boots, the service starts and S1 is on the mesh (boot_to_mesh_s);
#    2 a job: Job 2 offered to S2 is done with S1 as its helper;
#    3 the journal: `journalctl -u capmesh-agent` holds the agent's log lines;
#    4 stop: `systemctl stop` exits the agent 0 ("left the mesh") within TimeoutStopSec
#      (stop_s); S1's token goes;
#    5 kill -9: systemd restarts it after RestartSec (restart_s) and it is back on the mesh;
#    6 a broken robot file: exit code 2, the unit failed, no restart (RestartPreventExitStatus);
#   secure bundle (capmesh certs + capmesh provision: mutual TLS over QUIC, the fleet's rules):
#    7 the bundle replaces the plain one, the laptop restarts with certificates; under the
#      unit's sandboxing (dynamic user, the key by LoadCredential=) S1 is on the mesh and
#      Job 2 is done with it again; the key stays root's 0600 in /etc/capmesh/tls;
#    8 an upgrade (the package installed again) leaves /etc/capmesh as it was;
#    9 `systemd-analyze security capmesh-agent` (exposure, printed) and poweroff.
#
# Exit codes: 0 every check passed; 1 a check failed (the logs are printed); 2 bad arguments
# or something missing. Needs root, systemd-nspawn (systemd-container), debootstrap, iproute2.
# Bounded by --timeout (default 600 s); on any exit a trap stops the container and every
# process it started, deletes its namespaces (and with them the veth pair) and the copy of
# the root.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
cache=${CAPMESH_CACHE:-$HOME/.cache/capmesh}
mirror=${CAPMESH_DEBIAN_MIRROR:-http://deb.debian.org/debian}
deb=""
bin_dir="$repo/target/debug"
agent=""
suite=trixie
timeout_s=600
keep_logs=""
json=0
# Bump when the root's recipe changes: an older root is made again.
root_recipe=1

usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; }
bad() { echo "systemd-test: $*" >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --deb) [ $# -ge 2 ] || bad "--deb needs a file"; deb=$2; shift 2 ;;
    --bin-dir) [ $# -ge 2 ] || bad "--bin-dir needs a directory"; bin_dir=$2; shift 2 ;;
    --agent) [ $# -ge 2 ] || bad "--agent needs a file"; agent=$2; shift 2 ;;
    --suite)
      [ $# -ge 2 ] || bad "--suite needs bookworm or trixie"
      case "$2" in bookworm|trixie) suite=$2 ;; *) bad "--suite: expected bookworm or trixie, got '$2'" ;; esac
      shift 2 ;;
    --cache) [ $# -ge 2 ] || bad "--cache needs a directory"; cache=$2; shift 2 ;;
    --timeout) [ $# -ge 2 ] || bad "--timeout needs seconds"; timeout_s=$2; shift 2 ;;
    --keep-logs) [ $# -ge 2 ] || bad "--keep-logs needs a directory"; keep_logs=$2; shift 2 ;;
    --json) json=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) bad "unknown argument '$1' (see --help)" ;;
  esac
done
[[ "$timeout_s" =~ ^[0-9]+$ ]] || bad "--timeout: expected whole seconds, got '$timeout_s'"
[ "$(id -u)" = 0 ] || bad "needs root (namespaces, systemd-nspawn)"
[ -n "$deb" ] || bad "--deb FILE is required (deploy/package.sh builds it)"
[ -f "$deb" ] || bad "--deb $deb: no such file"
deb=$(cd "$(dirname "$deb")" && pwd)/$(basename "$deb")
for tool in systemd-nspawn:systemd-container debootstrap:debootstrap ip:iproute2 nsenter:util-linux python3:python3; do
  command -v "${tool%%:*}" >/dev/null 2>&1 || bad "${tool%%:*} is not installed (Debian: apt-get install ${tool#*:})"
done
capmesh="$bin_dir/capmesh"
agent=${agent:-$bin_dir/capmesh-agent}
[ -x "$capmesh" ] || bad "$capmesh is missing (cargo build -p capmesh-orchestrator --bin capmesh)"
[ -x "$agent" ] || bad "$agent is missing (cargo build -p capmesh-agent)"

tag="cmsd$$"
lab_ns="$tag-lab"
pi_ns="$tag-pi"
work=$(mktemp -d /tmp/capmesh-systemd-test.XXXXXX)
logs="$work/logs"
mkdir -p "$logs"
namespaces=()
pids=()
nspawn_pid=""
watchdog=""
results="$work/results"
: >"$results"
started_s=$(date +%s.%N)

say() { echo "systemd-test: $*" >&2; }
fail() { say "FAILED: $*"; exit 1; }
result() { echo "$1=$2" >>"$results"; }
elapsed() { python3 -c "import sys; print('%.2f' % (float(sys.argv[2]) - float(sys.argv[1])))" "$1" "$2"; }

stop_pid() {
  local pid=$1 wait_s=${2:-15}
  kill -TERM "$pid" 2>/dev/null || return 0
  for _ in $(seq 1 $((wait_s * 10))); do kill -0 "$pid" 2>/dev/null || return 0; sleep 0.1; done
  kill -KILL "$pid" 2>/dev/null || true
}

cleanup() {
  local code=$?
  trap - EXIT INT TERM
  [ -n "$watchdog" ] && kill "$watchdog" 2>/dev/null || true
  if [ -n "$nspawn_pid" ] && kill -0 "$nspawn_pid" 2>/dev/null; then
    # systemd-nspawn turns SIGTERM into a clean poweroff of the container; then SIGKILL.
    stop_pid "$nspawn_pid" 30
    wait "$nspawn_pid" 2>/dev/null || true
  fi
  for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
  for pid in "${pids[@]}"; do stop_pid "$pid"; done
  for ns in "${namespaces[@]}"; do
    for pid in $(ip netns pids "$ns" 2>/dev/null); do kill -KILL "$pid" 2>/dev/null || true; done
    ip netns del "$ns" 2>/dev/null || true
  done
  if [ "$code" != 0 ]; then
    for f in "$logs"/*.log; do
      [ -s "$f" ] || continue
      echo "---- $(basename "$f") (last 40 lines)" >&2
      tail -n 40 "$f" >&2
    done
  fi
  if [ -n "$keep_logs" ]; then
    mkdir -p "$keep_logs" && cp -r "$logs"/. "$keep_logs"/ && say "logs in $keep_logs"
  fi
  rm -rf "$work"
  exit "$code"
}
trap cleanup EXIT
trap 'say "interrupted"; exit 1' INT TERM

# The whole run is bounded.
(
  trap 'kill "$nap" 2>/dev/null; exit 0' TERM
  sleep "$timeout_s" >/dev/null 2>&1 </dev/null &
  nap=$!
  wait "$nap"
  say "timed out after $timeout_s s"
  kill -TERM $$
) &
watchdog=$!

# --- The container's root (made once, cached) -------------------------------------------------
mkdir -p "$cache"
cache=$(cd "$cache" && pwd)
base="$cache/nspawn-$suite"
if [ "$(cat "$base/.capmesh-recipe" 2>/dev/null)" != "$root_recipe" ]; then
  say "making the $suite root in $base (debootstrap; a few minutes, once)"
  rm -rf "$base" "$base.partial"
  # systemd as init, dbus for systemctl's bus, nothing that configures the network (the
  # container's link is configured from outside, before it boots).
  debootstrap --variant=minbase --include=systemd,systemd-sysv,dbus,iproute2 "$suite" "$base.partial" "$mirror" \
    >"$cache/nspawn-$suite-debootstrap.log" 2>&1 ||
    bad "debootstrap failed; see $cache/nspawn-$suite-debootstrap.log"
  rm -rf "$base.partial/var/cache/apt/archives/"*.deb "$base.partial/var/lib/apt/lists/"*_Packages
  echo capmesh-pi >"$base.partial/etc/hostname"
  # No login prompt on the console, no getty waiting for a terminal.
  ln -sf /dev/null "$base.partial/etc/systemd/system/console-getty.service"
  echo "$root_recipe" >"$base.partial/.capmesh-recipe"
  mv "$base.partial" "$base"
fi
root="$work/root"
cp -a "$base" "$root"

# --- The network ---------------------------------------------------------------------------
ip netns add "$lab_ns"; namespaces+=("$lab_ns")
ip netns add "$pi_ns"; namespaces+=("$pi_ns")
ip link add wlan0 netns "$lab_ns" type veth peer name wlan0 netns "$pi_ns"
for ns in "$lab_ns" "$pi_ns"; do ip -n "$ns" link set lo up; done
ip -n "$lab_ns" addr add 192.168.1.22/24 dev wlan0
ip -n "$pi_ns" addr add 192.168.1.21/24 dev wlan0
for ns in "$lab_ns" "$pi_ns"; do
  ip -n "$ns" link set wlan0 up
  ip -n "$ns" route add 224.0.0.0/4 dev wlan0
done

# --- The laptop's side ---------------------------------------------------------------------
declare -A pid_of=()
start() {
  # start NAME COMMAND...: in the laptop's namespace, output to its log.
  local name=$1; shift
  ip netns exec "$lab_ns" env RUST_LOG=warn "$@" >>"$logs/$name.log" 2>&1 &
  pids+=($!)
  pid_of[$name]=$!
}
stop() { [ -n "${pid_of[$1]:-}" ] && stop_pid "${pid_of[$1]}"; unset "pid_of[$1]"; }
laptop() {
  # laptop OUT ARGS...: `capmesh ARGS` in the laptop's namespace, stdout to OUT; waited for in
  # the background so the watchdog's signal is handled at once.
  local out=$1; shift
  ip netns exec "$lab_ns" env RUST_LOG=warn "$capmesh" "$@" >"$out" 2>>"$logs/laptop.log" &
  wait $!
}
fleet_dir="$work/fleet"
plain_mesh() {
  world_mesh=(--listen "tcp/192.168.1.22:7447")
  s2_mesh=(--listen "tcp/192.168.1.22:7448" --connect "tcp/192.168.1.22:7447")
  op_mesh=(--connect "tcp/192.168.1.22:7447")
  view_mesh=(--connect "tcp/192.168.1.22:7447")
}
secure_mesh() {
  world_mesh=(--zenoh-config "$fleet_dir/world/zenoh.json5")
  s2_mesh=(--zenoh-config "$fleet_dir/S2/zenoh.json5" --listen "quic/192.168.1.22:7448")
  op_mesh=(--zenoh-config "$fleet_dir/operator/zenoh.json5")
  view_mesh=(--zenoh-config "$fleet_dir/viewer/zenoh.json5")
}
start_laptop() {
  start world "$capmesh" world --scenario "$repo/orchestrator/scenarios/paper.toml" \
    --robots S1,S2 "${world_mesh[@]}"
  start S2 "$agent" --robot "$repo/deploy/robots/S2.toml" "${s2_mesh[@]}"
}
stop_laptop() { stop S2; stop world; }
# alive SECONDS: S1 (and S2) seen on the mesh from the laptop within SECONDS.
alive() {
  laptop "$work/alive.json" alive --robots "${2:-S1,S2}" --timeout-ms "$(($1 * 1000))" --json "${view_mesh[@]}"
}
# gone SECONDS: S1's token gone within SECONDS (capmesh alive exits 1 naming it missing).
gone() {
  local t
  for t in $(seq 1 "$1"); do
    if ! laptop "$work/alive.json" alive --robots S1 --timeout-ms 1000 --json "${view_mesh[@]}"; then return 0; fi
  done
  return 1
}
job2() {
  # job2 NAME: Job 2 to S2 on the world's site, to its end; S1 must be its helper.
  laptop "$work/$1.json" inject --job job2 --to S2 --site --json --timeout-ms 30000 \
    --done-timeout-ms 240000 "${op_mesh[@]}" || fail "$1: capmesh inject failed (see laptop.log)"
  python3 - "$work/$1.json" "$1" <<'EOF' || fail "$1: Job 2 was not done with S1 as a helper: $(cat "$work/$1.json")"
import json, sys
rec = json.load(open(sys.argv[1]))
ok = rec.get("status") == "done" and "S1" in (rec.get("helpers") or [])
print("systemd-test: %s: job2 to S2 %s, helpers %s, completion %s s" % (
    sys.argv[2], rec.get("status"), rec.get("helpers"), rec.get("completion_s")), file=sys.stderr)
sys.exit(0 if ok else 1)
EOF
}

# --- The bundles ---------------------------------------------------------------------------
"$capmesh" provision --robot S1 --scenario "$repo/orchestrator/scenarios/paper.toml" \
  --zenoh-config "$repo/deploy/zenoh/wifi-peer.json5" --out "$work/S1-plain.tar.gz" >"$logs/provision.log"
"$capmesh" certs --dir "$fleet_dir" --fleet capmesh --robot S1 --robot S2 \
  --listen quic/0.0.0.0:7447 --connect quic/192.168.1.22:7447 >"$logs/certs.log"
"$capmesh" provision --robot S1 --scenario "$repo/orchestrator/scenarios/paper.toml" \
  --fleet-dir "$fleet_dir" --out "$work/S1-secure.tar.gz" >>"$logs/provision.log"
if tar -tzf "$work/S1-secure.tar.gz" | grep -q 'ca.key'; then fail "the secure bundle holds ca.key"; fi

# --- Into the container, as on a Pi: install, unpack, enable ---------------------------------
# (Before it boots, with systemd-nspawn running one command in the root; the package's
# maintainer scripts run as they would on a Pi.)
in_root() { systemd-nspawn --quiet --register=no --keep-unit --private-network -D "$root" "$@"; }
cp "$deb" "$root/var/tmp/capmesh-agent.deb"
in_root dpkg -i /var/tmp/capmesh-agent.deb >"$logs/install.log" 2>&1 || fail "dpkg -i of the package failed (see install.log)"
tar -xzf "$work/S1-plain.tar.gz" -C "$root/etc/capmesh"
in_root systemctl enable capmesh-agent >>"$logs/install.log" 2>&1 || fail "systemctl enable failed (see install.log)"
say "installed $(basename "$deb"), unpacked S1's plain bundle into /etc/capmesh, enabled the unit"

# --- Boot -----------------------------------------------------------------------------------
plain_mesh
start_laptop
boot_s=$(date +%s.%N)
systemd-nspawn --quiet --boot --register=no --keep-unit -D "$root" --machine "$tag" \
  --network-namespace-path="/run/netns/$pi_ns" --console=passive >"$logs/container.log" 2>&1 &
nspawn_pid=$!
# The container's PID 1: nsenter reaches its namespaces (no machined on the host needed).
leader=""
for _ in $(seq 1 100); do
  for child in $(ps -o pid= --ppid "$nspawn_pid" 2>/dev/null); do
    [ "$(cat "/proc/$child/comm" 2>/dev/null)" = systemd ] && leader=$child
  done
  [ -n "$leader" ] && break
  kill -0 "$nspawn_pid" 2>/dev/null || fail "systemd-nspawn exited (see container.log)"
  sleep 0.1
done
[ -n "$leader" ] || fail "no systemd in the container after 10 s (see container.log)"
inside() { nsenter --target "$leader" --mount --uts --ipc --net --pid -- "$@"; }
unit() { inside systemctl show capmesh-agent -p "$1" --value; }

# 1. On the mesh after boot.
alive 90 || fail "1 boot: S1 not on the mesh 90 s after boot: $(cat "$work/alive.json")"
on_mesh_s=$(date +%s.%N)
result boot_to_mesh_s "$(elapsed "$boot_s" "$on_mesh_s")"
say "1 boot: S1 on the mesh $(elapsed "$boot_s" "$on_mesh_s") s after the container started"

# 2. A job with it as a helper.
job2 plain_job
result plain_job done

# 3. The journal.
inside journalctl -u capmesh-agent --no-pager -o cat >"$logs/journal-plain.log" 2>&1 || true
grep -q "zenoh session open" "$logs/journal-plain.log" || fail "3 journal: no 'zenoh session open' in journalctl -u capmesh-agent"
say "3 journal: $(grep -c . "$logs/journal-plain.log") lines, 'zenoh session open' among them"

# 4. Stop.
t0=$(date +%s.%N)
inside systemctl stop capmesh-agent
t1=$(date +%s.%N)
stop_s=$(elapsed "$t0" "$t1")
status=$(unit ExecMainStatus); res=$(unit Result)
[ "$status" = 0 ] && [ "$res" = success ] || fail "4 stop: exit status $status, result $res (expected 0, success)"
python3 -c "import sys; sys.exit(0 if float(sys.argv[1]) < 15 else 1)" "$stop_s" || fail "4 stop took $stop_s s (TimeoutStopSec=15)"
inside journalctl -u capmesh-agent --no-pager -o cat | grep -q "left the mesh" || fail "4 stop: no 'left the mesh' in the journal"
gone 10 || fail "4 stop: S1's token still on the mesh 10 s after the stop"
result stop_s "$stop_s"
say "4 stop: exit 0 (left the mesh) in $stop_s s"

# 5. kill -9, restarted after RestartSec.
inside systemctl start capmesh-agent
alive 60 || fail "5: S1 not back on the mesh after systemctl start"
before=$(unit NRestarts); old_pid=$(unit MainPID)
t0=$(date +%s.%N)
inside sh -c "kill -KILL $old_pid"
new_pid=0
for _ in $(seq 1 300); do
  new_pid=$(unit MainPID)
  [ "$new_pid" != 0 ] && [ "$new_pid" != "$old_pid" ] && break
  sleep 0.1
done
t1=$(date +%s.%N)
[ "$new_pid" != 0 ] && [ "$new_pid" != "$old_pid" ] || fail "5 kill -9: not restarted within 30 s"
[ "$(unit NRestarts)" = $((before + 1)) ] || fail "5 kill -9: NRestarts $(unit NRestarts), expected $((before + 1))"
restart_s=$(elapsed "$t0" "$t1")
alive 60 || fail "5 kill -9: S1 not back on the mesh after the restart"
t2=$(date +%s.%N)
result restart_s "$restart_s"
result kill_to_mesh_s "$(elapsed "$t0" "$t2")"
say "5 kill -9: restarted after $restart_s s (RestartSec=5), on the mesh again $(elapsed "$t0" "$t2") s after the kill"

# 6. A broken robot file: exit 2, failed for good.
cp "$root/etc/capmesh/robot.toml" "$work/robot.toml.good"
printf 'id = "S1"\nbattery_pct = "full"\n' >"$root/etc/capmesh/robot.toml"
before=$(unit NRestarts)
inside systemctl restart capmesh-agent || true
sleep 12   # more than twice RestartSec
state=$(unit ActiveState); status=$(unit ExecMainStatus); after=$(unit NRestarts)
[ "$state" = failed ] && [ "$status" = 2 ] || fail "6 broken robot file: state $state, exit status $status (expected failed, 2)"
[ "$after" -le "$before" ] || fail "6 broken robot file: restarted ($before -> $after restarts)"
inside journalctl -u capmesh-agent --no-pager -o cat | grep -q "error: /etc/capmesh/robot.toml" ||
  fail "6: the journal does not name the robot file"
result broken_file "exit 2, failed, no restart"
say "6 broken robot file: exit 2, unit failed, $after restarts 12 s later; journal: $(inside journalctl -u capmesh-agent --no-pager -o cat | grep -m1 'error: /etc/capmesh/robot.toml')"

# 7. The secure bundle, under the unit's sandboxing.
stop_laptop
rm -rf "${root:?}/etc/capmesh/"*
tar -xzf "$work/S1-secure.tar.gz" -C "$root/etc/capmesh"
key_mode=$(stat -c '%a %U' "$root/etc/capmesh/tls/key.pem")
[ "$key_mode" = "600 root" ] || fail "7: /etc/capmesh/tls/key.pem is $key_mode, expected 600 root"
secure_mesh
start_laptop
inside systemctl reset-failed capmesh-agent
t0=$(date +%s.%N)
inside systemctl start capmesh-agent
alive 60 || fail "7 secure: S1 not on the mesh: $(cat "$work/alive.json")"
t1=$(date +%s.%N)
inside journalctl -u capmesh-agent --no-pager -o cat >"$logs/journal-secure.log" 2>&1 || true
grep -q "mutual TLS" "$logs/journal-secure.log" || fail "7 secure: no 'mutual TLS' in the journal"
# The dynamic user: a uid systemd allocated (61184-65519), not root.
uid=$(inside stat -c %u "/proc/$(unit MainPID)" 2>/dev/null || echo "?")
[ "$uid" != "?" ] && [ "$uid" -ge 61184 ] && [ "$uid" -le 65519 ] || fail "7 secure: the agent runs as uid $uid, not a dynamic user"
job2 secure_job
result secure_start_to_mesh_s "$(elapsed "$t0" "$t1")"
result secure_job done
say "7 secure: on the mesh $(elapsed "$t0" "$t1") s after start, as dynamic uid $uid; key.pem $key_mode; Job 2 done with S1"

# 8. An upgrade leaves the robot's files alone.
sums_before=$(cd "$root/etc/capmesh" && find . -type f -exec sha256sum {} + | sort)
cp "$deb" "$root/var/tmp/capmesh-agent.deb"
inside dpkg -i /var/tmp/capmesh-agent.deb >>"$logs/install.log" 2>&1 || fail "8: dpkg -i again failed (see install.log)"
sums_after=$(cd "$root/etc/capmesh" && find . -type f -exec sha256sum {} + | sort)
[ "$sums_before" = "$sums_after" ] || fail "8: installing the package again changed /etc/capmesh"
[ "$(unit ActiveState)" = active ] || fail "8: not active after the package was installed again"
alive 60 || fail "8: S1 not on the mesh after the package was installed again"
result upgrade "keeps /etc/capmesh"
say "8 upgrade: /etc/capmesh unchanged, the service active and on the mesh"

# 9. The unit's exposure, then poweroff.
inside systemd-analyze security capmesh-agent --no-pager >"$logs/security.log" 2>&1 || true
exposure=$(sed -n 's/.*Overall exposure level for capmesh-agent.service: \([0-9.]*\).*/\1/p' "$logs/security.log")
result exposure "${exposure:-?}"
say "9 systemd-analyze security: $(grep 'Overall exposure' "$logs/security.log" || echo '?')"
t0=$(date +%s.%N)
inside systemctl poweroff || true
for _ in $(seq 1 300); do kill -0 "$nspawn_pid" 2>/dev/null || break; sleep 0.1; done
kill -0 "$nspawn_pid" 2>/dev/null && fail "9: the container did not power off within 30 s"
wait "$nspawn_pid" 2>/dev/null || true
nspawn_pid=""
result poweroff_s "$(elapsed "$t0" "$(date +%s.%N)")"
result total_s "$(elapsed "$started_s" "$(date +%s.%N)")"
say "every check passed ($suite, $(elapsed "$started_s" "$(date +%s.%N)") s)"
if [ "$json" = 1 ]; then
  python3 - "$results" "$suite" <<'EOF'
import json, sys
out = {"suite": sys.argv[2]}
for line in open(sys.argv[1]):
    k, v = line.rstrip("\n").split("=", 1)
    try:
        out[k] = float(v)
    except ValueError:
        out[k] = v
print(json.dumps(out))
EOF
fi
