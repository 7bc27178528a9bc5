#!/usr/bin/env bash
# Checked by looking: serves a `capmesh sim` run to rerun's web viewer in headless Chromium
# and takes screenshots of the default layout mid-job, at the end, and of the Matrices tab;
# fails when a page shows no recording (scripts/viewer_shot.py drives Chromium over its
# DevTools protocol and scripts/png_check.py looks for capmesh's colours).
#
#   scripts/viewer-screenshots.sh [OUT_DIR]        (default: docs/screenshots)
#
# Needs Debian's `chromium` (apt-get install -y chromium) and python3 (standard library). Builds the capmesh
# binary with the web viewer (`--features web`) unless CAPMESH names one. Environment:
#   CAPMESH=PATH       the capmesh binary (built with --features web)
#   CHROMIUM=NAME      the browser (default: chromium)
#   TIME_SCALE=X       simulated seconds per wall second of the run (default 2)
#   MID_AFTER_S=S      when the mid-job screenshot starts, after the viewer is up (default 5)
#   ROBOTS=N           fleet size (default: the scenario's 12)
#   PAGE_TIMEOUT_S=S   how long a page may take to show the recording, and the saved one to
#                      arrive whole (default 600; the viewer under a software renderer on
#                      two busy cores took up to 150 s for the paper's run)
# Every step is bounded (timeout, in the foreground: a timeout around the whole script, as
# in .ci/run, signals every process of it); the run, the viewers and the browser are stopped
# and the temporary directory removed on exit, also on failure.
set -euo pipefail
cd "$(dirname "$0")/.."

OUT=${1:-docs/screenshots}
CHROMIUM=${CHROMIUM:-chromium}
TIME_SCALE=${TIME_SCALE:-2}
MID_AFTER_S=${MID_AFTER_S:-5}
PAGE_TIMEOUT_S=${PAGE_TIMEOUT_S:-600}
ROBOTS_ARGS=()
if [ -n "${ROBOTS:-}" ]; then ROBOTS_ARGS=(--robots "$ROBOTS"); fi

command -v "$CHROMIUM" >/dev/null || { echo "error: $CHROMIUM not found (apt-get install -y chromium)" >&2; exit 2; }
command -v python3 >/dev/null || { echo "error: python3 not found" >&2; exit 2; }
if [ -z "${CAPMESH:-}" ]; then
  timeout --foreground --kill-after=60 1800 cargo build --locked -p capmesh-orchestrator --features web --bin capmesh
  CAPMESH=${CARGO_TARGET_DIR:-target}/debug/capmesh
fi

work=$(mktemp -d)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do
    for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$p" 2>/dev/null || true
  done
  rm -rf "$work"
}
trap cleanup EXIT
mkdir -p "$OUT"

# wait_for FILE PATTERN SECONDS: until a line of FILE matches, or fail.
wait_for() {
  local file=$1 pattern=$2 secs=$3
  for _ in $(seq $((secs * 10))); do
    if grep -q -- "$pattern" "$file" 2>/dev/null; then return 0; fi
    sleep 0.1
  done
  echo "error: no \`$pattern\` in $file after ${secs} s:" >&2
  cat "$file" >&2
  return 1
}

# url_in FILE: the web viewer's URL printed there.
url_in() { grep -o 'http://[^ ]*proxy' "$1" | head -1; }

# shot URL PNG KIND [viewer_shot.py options]: the page once it shows the recording.
shot() {
  local url=$1 png=$2 kind=$3
  shift 3
  timeout --foreground --kill-after=30 $((PAGE_TIMEOUT_S + 180)) python3 scripts/viewer_shot.py "$url" "$png" --kind "$kind" \
    --timeout "$PAGE_TIMEOUT_S" --chromium "$CHROMIUM" "$@"
}

echo "== capmesh sim, served to the web viewer (time scale $TIME_SCALE)"
"$CAPMESH" sim "${ROBOTS_ARGS[@]}" --out "$work/out" --time-scale "$TIME_SCALE" \
  --rerun web=127.0.0.1:0 >"$work/sim.out" 2>"$work/sim.err" &
pids+=($!)
wait_for "$work/sim.err" "web viewer at" 600
url=$(url_in "$work/sim.err")
echo "viewer: $url"

sleep "$MID_AFTER_S"
echo "== mid-job"
shot "$url" "$OUT/viewer-mid-job.png" fleet --after 8
grep -q "the run is over" "$work/sim.err" && {
  echo "error: the run ended before the mid-job screenshot; lower MID_AFTER_S or TIME_SCALE" >&2
  exit 1
}

echo "== the end: the run's saved copy served again; once it is all in, the fleet, then a click on the Matrices tab"
wait_for "$work/sim.err" "the run is over" 1800
cat "$work/sim.out"
kill -INT "${pids[0]}" 2>/dev/null || true
# serve_saved TAB: `capmesh viz --open` of the run's recording, opening on TAB; sets url.
serve_saved() {
  "$CAPMESH" viz --open "$work/out/sim.rrd" --rerun web=127.0.0.1:0 --tab "$1" \
    >"$work/viz-$1.out" 2>"$work/viz-$1.err" &
  pids+=($!)
  wait_for "$work/viz-$1.err" "Ctrl-C to stop" 300
  url=$(url_in "$work/viz-$1.err")
}
serve_saved fleet
# Settled: two screenshots 10 s apart alike (the log and the plots change with every
# message, so the recording is all in). The Matrices tab's name is at (150, 40) at 1600x1000.
shot "$url" "$OUT/viewer-end.png" fleet --settle 10 --click-matrices 150 40
mv "$OUT/viewer-end-matrices.png" "$OUT/viewer-matrices.png"

echo "== do they show the recording (every pixel counted)?"
python3 scripts/png_check.py fleet "$OUT/viewer-mid-job.png" "$OUT/viewer-end.png"
python3 scripts/png_check.py matrices "$OUT/viewer-matrices.png"
python3 scripts/png_check.py differ "$OUT/viewer-mid-job.png" "$OUT/viewer-end.png"
echo "ok: screenshots in $OUT"
