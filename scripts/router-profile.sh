#!/usr/bin/env bash
# Where a zenohd spends its CPU while N capmesh robots join it: `capmesh bench router`, with
# `perf` sampling the capmesh side's zenohd (the first of the bench's two routers; the floor's
# is not sampled), then the hottest functions, self time, and the callers of the tree walk
# (`Resource::get_matches`) from a call-graph window.
#
#   scripts/router-profile.sh CAPMESH_BIN ZENOHD_BIN [ROBOTS] [OUT_DIR]
#
# e.g. scripts/router-profile.sh target/debug/capmesh "$(deploy/zenohd.sh)" 4000 /tmp/prof
#
# perf costs the router CPU of its own (at 4,000 robots on 2 cores the bench may give up:
# the profile is still of those first minutes). Needs `perf` (Debian: linux-perf) and root
# or kernel.perf_event_paranoid <= 1. Removes nothing it did not create; stops the bench
# and perf when it is interrupted.
set -euo pipefail

bin=${1:?capmesh binary}
zenohd=${2:?zenohd binary}
robots=${3:-4000}
out=${4:-$(mktemp -d -t capmesh-router-profile-XXXX)}
window_start_s=60
window_s=30
mkdir -p "$out"

pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap cleanup EXIT INT TERM

"$bin" bench router --robots "$robots" --zenohd "$zenohd" --json >"$out/bench.json" 2>"$out/bench.err" &
bench=$!
pids+=("$bench")

# The bench's own command line names the zenohd binary too: match zenohd's argv[0] only.
router=""
for _ in $(seq 1 600); do
  router=$(pgrep -f "^$zenohd " | head -1 || true)
  [ -n "$router" ] && break
  sleep 0.1
done
[ -n "$router" ] || { echo "router-profile: no zenohd started within 60 s" >&2; exit 1; }
echo "router-profile: sampling zenohd $router (the capmesh side), output in $out" >&2

perf record -F 199 -p "$router" -o "$out/flat.data" >"$out/perf-flat.log" 2>&1 &
pids+=("$!")
(sleep "$window_start_s" && timeout -s INT "$window_s" \
  perf record -F 49 --call-graph dwarf,16384 -p "$router" -o "$out/graph.data" \
  >"$out/perf-graph.log" 2>&1) &
pids+=("$!")

while kill -0 "$router" 2>/dev/null; do sleep 0.5; done
wait "$bench" || echo "router-profile: the bench exited $? (see $out/bench.err)" >&2
sleep 1

echo "== self time, capmesh side's zenohd, whole run"
perf report -i "$out/flat.data" --no-children --sort symbol --stdio 2>/dev/null \
  | grep -E '^ +[0-9]+\.[0-9]+%' | head -15 | cut -c1-170
if [ -s "$out/graph.data" ]; then
  echo "== callers of Resource::get_matches, ${window_s} s from ${window_start_s} s"
  perf report -i "$out/graph.data" --no-children --sort symbol --stdio \
    --call-graph=caller,0.5,callee --symbol-filter=get_matches 2>/dev/null \
    | grep -E '%' | sed 's/^ *//' | head -6 | cut -c1-170
fi
