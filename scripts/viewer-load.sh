#!/usr/bin/env bash
# How fast a saved recording opens in rerun's web viewer, and how fast the viewer then
# answers a click: serves FILE.rrd with `capmesh viz --open FILE --rerun web` and measures
# it in headless Chromium (scripts/viewer_shot.py). Prints the file's size and one JSON line:
# seconds until the recording shows, until the data has stopped arriving (screens alike 5 s
# apart), animation frames per second of the idle page, seconds from a click on the Matrices
# tab until the matrices show.
#
#   scripts/viewer-load.sh FILE.rrd [SCREENSHOT.png]
#
# Needs CAPMESH (a capmesh built with --features web; default target/debug/capmesh or
# $CARGO_TARGET_DIR/debug/capmesh), Debian's chromium and python3. VIZ_ARGS adds options to
# `capmesh viz` (`--as-recorded`: the file's chunks unmerged). Bounded: 20 minutes.
set -euo pipefail
cd "$(dirname "$0")/.."
file=${1:?usage: scripts/viewer-load.sh FILE.rrd [SCREENSHOT.png]}
png=${2:-$(mktemp -u --suffix=.png)}
CAPMESH=${CAPMESH:-${CARGO_TARGET_DIR:-target}/debug/capmesh}
log=$(mktemp)
# shellcheck disable=SC2086 # VIZ_ARGS is a list of options
"$CAPMESH" viz --open "$file" --rerun web=127.0.0.1:0 ${VIZ_ARGS:-} >/dev/null 2>"$log" &
pid=$!
trap 'kill -TERM $pid 2>/dev/null || true; wait $pid 2>/dev/null || true; rm -f "$log"' EXIT
for _ in $(seq 600); do grep -q "Ctrl-C to stop" "$log" && break; sleep 0.5; done
grep -q "Ctrl-C to stop" "$log" || { cat "$log" >&2; exit 1; }
cat "$log" >&2
url=$(grep -o 'http://[^ ]*proxy' "$log" | head -1)
echo "$file: $(stat -c %s "$file") bytes"
timeout --foreground 1200 python3 scripts/viewer_shot.py "$url" "$png" --settle 5 --timeout 900 \
  --fps-seconds 10 --click-matrices 150 40
