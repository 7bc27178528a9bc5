#!/usr/bin/env bash
# What happened to the sessions of a zenohd while N capmesh robots joined it: `capmesh bench
# router` with the router's transport log on (debug), then per side (capmesh, floor) how many
# transports the router opened, how many links' leases expired and how many transports it
# closed before the bench ended. A router that keeps up opens N (+1, the bench's observer)
# and closes none; one that does not lets clients' leases expire (its receiving tasks wait on
# the routing tables), the clients reconnect and declare everything again.
#
#   scripts/router-sessions.sh CAPMESH_BIN ZENOHD_BIN [ROBOTS] [OUT_DIR]
#
# e.g. scripts/router-sessions.sh target/debug/capmesh "$(deploy/zenohd.sh)" 4000
#
# The bench starts zenohd through a wrapper in OUT_DIR that sets RUST_LOG and keeps each
# router's log there (zenohd logs to stdout). Removes nothing it did not create.
set -euo pipefail

bin=${1:?capmesh binary}
zenohd=$(readlink -f "${2:?zenohd binary}")
robots=${3:-4000}
out=${4:-$(mktemp -d -t capmesh-router-sessions-XXXX)}
mkdir -p "$out"

wrapper="$out/zenohd-logged"
cat >"$wrapper" <<EOF
#!/bin/sh
# zenohd with its transport log at debug, into $out/zenohd.<pid>.log
export RUST_LOG=warn,zenoh_transport=debug
exec "$zenohd" "\$@" >>"$out/zenohd.\$\$.log" 2>&1
EOF
chmod +x "$wrapper"

status=0
"$bin" bench router --robots "$robots" --zenohd "$wrapper" --json >"$out/bench.json" 2>"$out/bench.err" ||
  status=$?
[ "$status" = 0 ] || echo "router-sessions: the bench exited $status (see $out/bench.err)" >&2

# The bench runs the capmesh side first, then the floor: the logs in order of their pids'
# start (oldest first).
side=(capmesh floor)
i=0
for log in $(ls -tr "$out"/zenohd.*.log); do
  plain() { sed 's/\x1b\[[0-9;]*m//g' "$log"; }
  opened=$(plain | grep -c "New transport opened" || true)
  expired=$(plain | grep -c "RX task failed: .*expired after" || true)
  closed=$(plain | grep -c "Closing transport with peer" || true)
  [ "$opened" -gt 0 ] || continue # not a router of the bench (e.g. a version check)
  echo "${side[$i]:-router $i}: transports opened $opened, leases expired $expired, transports closed $closed (robots $robots)"
  i=$((i + 1))
done
echo "router-sessions: bench figures in $out/bench.json"
exit "$status"
