#!/usr/bin/env bash
# deploy/zenohd.sh: zenoh's router, zenohd 1.10.2, built with capmesh's two patches:
# - zenoh-transport (patches/zenoh-transport/PATCH.md): a link that claims a known zenoh id is
#   refused unless its certificate names the same subject. A secure fleet's routers need it:
#   a stock zenohd 1.10.2 that dialled another router takes a forged link as that router.
# - zenoh (patches/zenoh/PATCH.md, a diff applied to the published crate): a declaration
#   visits only the client faces with an interest in its kind, and the key tree walk looks a
#   literal chunk up by name; a stock zenohd costs N face visits and N key tests per
#   declaration with N clients, so a large fleet's leases expired under the load.
#
#   deploy/zenohd.sh [--debug] [--out PATH]
#
# Builds with `cargo install zenohd --version 1.10.2 --locked` (zenohd's own Cargo.lock) and
# both patches as `[patch.crates-io]` given on the command line: zenoh's source is the one
# the workspace's Cargo.lock pins (in cargo's registry after `cargo fetch`), copied and
# patched (`patch -p1`) in a temporary directory. The result is cached by the patches' contents: ~/.cache/capmesh/bin/zenohd-1.10.2-<hash>[-debug] (or $CAPMESH_CACHE),
# rebuilt only when the patch changes; --out PATH copies it there too. Prints the path.
# --debug builds the dev profile (minutes instead of about half an hour; CI's lab test asks
# the router for correctness, not speed).
#
# Exit codes: 0 built (or cached); 2 bad arguments; 1 the build failed.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
cache=${CAPMESH_CACHE:-$HOME/.cache/capmesh}
profile=release
out=""
while [ $# -gt 0 ]; do
  case "$1" in
    --debug) profile=debug; shift ;;
    --out) [ $# -ge 2 ] || { echo "zenohd.sh: --out needs a path" >&2; exit 2; }; out=$2; shift 2 ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) echo "zenohd.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done

patch_dir="$repo/patches/zenoh-transport"
zenoh_diffs=("$repo"/patches/zenoh/*.diff)
# What goes into the binary: the sources and the manifest (not PATCH.md), and zenoh's diffs.
hash=$( (cd "$patch_dir" && find src Cargo.toml -type f -print0 | sort -z | xargs -0 sha256sum
  sha256sum "${zenoh_diffs[@]}" | sed "s|$repo/||") | sha256sum | cut -c1-12)
suffix=""
[ "$profile" = debug ] && suffix="-debug"
binary="$cache/bin/zenohd-1.10.2-$hash$suffix"

if ! "$binary" --version 2>/dev/null | grep -q "v1.10.2"; then
  build=$(mktemp -d)
  trap 'rm -rf "$build"' EXIT
  flags=()
  [ "$profile" = debug ] && flags+=(--debug)
  # zenoh 1.10.2's published source, as the workspace's Cargo.lock pins it (fetched into
  # cargo's registry if it is not there yet).
  cargo fetch --manifest-path "$repo/Cargo.toml" --locked >&2 ||
    { echo "zenohd.sh: cargo fetch of the workspace failed" >&2; exit 1; }
  zenoh_src=$(ls -d "${CARGO_HOME:-$HOME/.cargo}"/registry/src/*/zenoh-1.10.2 2>/dev/null | head -1)
  [ -f "$zenoh_src/Cargo.toml" ] ||
    { echo "zenohd.sh: zenoh 1.10.2's source is not in cargo's registry" >&2; exit 1; }
  cp -r "$zenoh_src" "$build/zenoh"
  chmod -R u+w "$build/zenoh"
  for diff in "${zenoh_diffs[@]}"; do
    patch --quiet --forward -p1 -d "$build/zenoh" <"$diff" >&2 ||
      { echo "zenohd.sh: $diff does not apply to zenoh 1.10.2" >&2; exit 1; }
  done
  echo "zenohd.sh: building zenohd 1.10.2 ($profile) with patches/zenoh-transport and patches/zenoh" >&2
  CARGO_TARGET_DIR="$build/target" cargo install zenohd --version 1.10.2 --locked \
    "${flags[@]}" --root "$build/root" \
    --config "patch.crates-io.zenoh-transport.path=\"$patch_dir\"" \
    --config "patch.crates-io.zenoh.path=\"$build/zenoh\"" >&2 ||
    { echo "zenohd.sh: cargo install zenohd failed" >&2; exit 1; }
  mkdir -p "$cache/bin"
  cp "$build/root/bin/zenohd" "$binary"
fi
if [ -n "$out" ]; then
  mkdir -p "$(dirname "$out")"
  cp "$binary" "$out"
  binary=$out
fi
echo "$binary"
