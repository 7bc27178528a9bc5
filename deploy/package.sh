#!/usr/bin/env bash
# deploy/package.sh: the Debian packages of the robot, capmesh-agent_<version>_amd64.deb and
# capmesh-agent_<version>_arm64.deb, built with cargo-deb from the release builds.
#
#   deploy/package.sh [--arch amd64|arm64|both] [--out DIR] [--no-build] [--no-lintian]
#                     [--amd64-profile release|dev]
#
# amd64: `cargo build --release --locked -p capmesh-agent` (this machine's target);
#        --amd64-profile dev packages the dev build instead (stripped by cargo-deb): CI's
#        test package, so that CI does not build the robot a third time (the workspace's
#        dev build and the aarch64 release build are already there). Release packages are
#        the release build.
# arm64: the aarch64 build of deploy/build-pi.sh (as root, where rustup has no aarch64
#        target: see that script), put where cargo-deb looks for it
#        ($CARGO_TARGET_DIR/aarch64-unknown-linux-gnu/release/capmesh-agent).
# Then, for each: `cargo deb -p capmesh-agent --no-build` (the package's metadata is in
# agent/Cargo.toml, [package.metadata.deb]), and checks of what came out:
#   - dpkg-deb --info: the architecture, the version and the dependencies, printed;
#   - dpkg-deb --contents: the binary (of the right architecture) and the unit are in it,
#     nothing under /etc/capmesh, and no file holds a private key;
#   - lintian (when installed, unless --no-lintian): no error (its tags are printed).
#
# --out DIR: where the .deb files go (default: target/debian under the repository).
# --no-build: package the binaries already built.
# cargo-deb: `cargo install cargo-deb --version 3.8.0 --locked` (CI keeps it in
# ~/.cache/capmesh/cargo-deb/bin); $CARGO_DEB points at another binary.
#
# Exit codes: 0 packages written and checked; 1 a build or a check failed; 2 bad arguments
# or a tool missing.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
arch=both
out="$repo/target/debian"
build=1
lintian=1
profile=release
usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; }
bad() { echo "package: $*" >&2; exit 2; }
die() { echo "package: error: $*" >&2; exit 1; }
while [ $# -gt 0 ]; do
  case "$1" in
    --arch)
      [ $# -ge 2 ] || bad "--arch needs amd64, arm64 or both"
      case "$2" in amd64|arm64|both) arch=$2 ;; *) bad "--arch: expected amd64, arm64 or both, got '$2'" ;; esac
      shift 2 ;;
    --out) [ $# -ge 2 ] || bad "--out needs a directory"; out=$2; shift 2 ;;
    --no-build) build=0; shift ;;
    --no-lintian) lintian=0; shift ;;
    --amd64-profile)
      [ $# -ge 2 ] || bad "--amd64-profile needs release or dev"
      case "$2" in release|dev) profile=$2 ;; *) bad "--amd64-profile: expected release or dev, got '$2'" ;; esac
      shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) bad "unknown argument '$1' (see --help)" ;;
  esac
done

cargo_deb=${CARGO_DEB:-}
if [ -z "$cargo_deb" ]; then
  cargo_deb=$(command -v cargo-deb || true)
  [ -n "$cargo_deb" ] || cargo_deb="$HOME/.cache/capmesh/cargo-deb/bin/cargo-deb"
fi
[ -x "$cargo_deb" ] || bad "cargo-deb is not installed (cargo install cargo-deb --version 3.8.0 --locked)"
command -v dpkg-deb >/dev/null 2>&1 || bad "dpkg-deb is not installed (Debian: apt-get install dpkg)"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$repo/target}"
pi_sysroot="${CAPMESH_CACHE:-$HOME/.cache/capmesh}/pi-root/usr/aarch64-linux-gnu"
mkdir -p "$out"
out=$(cd "$out" && pwd)
cd "$repo"

# check DEB ARCH MACHINE: what `dpkg-deb` shows of it, and the checks above.
check() {
  local deb=$1 want_arch=$2 machine=$3 tmp
  echo "package: $deb"
  dpkg-deb --info "$deb" | sed -n 's/^ \(Package\|Version\|Architecture\|Depends\|Installed-Size\):/  \1:/p'
  [ "$(dpkg-deb --field "$deb" Architecture)" = "$want_arch" ] || die "$deb: Architecture is not $want_arch"
  [ -n "$(dpkg-deb --field "$deb" Depends)" ] || die "$deb: no Depends (cargo-deb's \$auto found none)"
  local contents
  contents=$(dpkg-deb --contents "$deb")
  grep -q ' \./usr/bin/capmesh-agent$' <<<"$contents" || die "$deb: no /usr/bin/capmesh-agent"
  grep -Eq ' \./(usr/)?lib/systemd/system/capmesh-agent\.service$' <<<"$contents" || die "$deb: no capmesh-agent.service"
  if grep -q ' \./etc/capmesh' <<<"$contents"; then die "$deb: ships files in /etc/capmesh (the robot's own)"; fi
  if grep -Eq '\.(key|pem)$' <<<"$contents"; then die "$deb: holds a .key or .pem file"; fi
  tmp=$(mktemp -d)
  dpkg-deb --extract "$deb" "$tmp"
  if grep -rlE -- '-----BEGIN ([A-Z]+ )?PRIVATE KEY-----' "$tmp" >/dev/null; then
    rm -rf "$tmp"; die "$deb: a file holds a private key"
  fi
  local kind ran=""
  kind=$(file -b "$tmp/usr/bin/capmesh-agent")
  grep -q "$machine" <<<"$kind" || { rm -rf "$tmp"; die "$deb: /usr/bin/capmesh-agent is not $machine: $kind"; }
  # The packaged binary runs: natively, or the arm64 one under qemu-user with the Pi root's
  # aarch64 libc (build-pi.sh's), where both are here.
  if [ "$want_arch" = amd64 ] && [ "$(dpkg --print-architecture)" = amd64 ]; then
    ran=$("$tmp/usr/bin/capmesh-agent" --version) || { rm -rf "$tmp"; die "$deb: capmesh-agent --version failed"; }
  elif [ "$want_arch" = arm64 ] && command -v qemu-aarch64-static >/dev/null 2>&1 &&
    [ -f "$pi_sysroot/lib/ld-linux-aarch64.so.1" ]; then
    ran=$(qemu-aarch64-static -L "$pi_sysroot" "$tmp/usr/bin/capmesh-agent" --version) ||
      { rm -rf "$tmp"; die "$deb: capmesh-agent --version under qemu-aarch64-static failed"; }
    ran="$ran (under qemu-aarch64-static)"
  fi
  rm -rf "$tmp"
  [ -n "$ran" ] && echo "  runs: $ran"
  echo "  contents: $(grep -c . <<<"$contents") entries; binary: ${kind%%,*}, $(grep -o 'stripped\|not stripped' <<<"$kind" | head -1)"
  if [ "$lintian" = 1 ] && command -v lintian >/dev/null 2>&1; then
    local tags
    tags=$(lintian --fail-on none "$deb" 2>&1 | grep -v 'running with root privileges' || true)
    if [ -n "$tags" ]; then sed 's/^/  lintian: /' <<<"$tags"; else echo "  lintian: no tags"; fi
    if grep -q '^E: ' <<<"$tags"; then die "$deb: lintian reports errors"; fi
  fi
}

if [ "$arch" = amd64 ] || [ "$arch" = both ]; then
  [ "$build" = 1 ] && cargo build --profile "$profile" --locked -p capmesh-agent
  "$cargo_deb" -p capmesh-agent --profile "$profile" --no-build --locked --output "$out" >"$out/.cargo-deb-amd64.log" 2>&1 ||
    { cat "$out/.cargo-deb-amd64.log" >&2; die "cargo deb (amd64) failed"; }
  deb=$(grep -E "\.deb$" "$out/.cargo-deb-amd64.log" | tail -n 1)
  check "$deb" amd64 "x86-64"
fi
if [ "$arch" = arm64 ] || [ "$arch" = both ]; then
  bin="$CARGO_TARGET_DIR/aarch64-unknown-linux-gnu/release/capmesh-agent"
  [ "$build" = 1 ] && deploy/build-pi.sh --out "$bin"
  [ -f "$bin" ] || die "$bin is missing (deploy/build-pi.sh --out $bin)"
  # Already stripped by build-pi.sh (this machine's strip does not know aarch64).
  "$cargo_deb" -p capmesh-agent --variant arm64 --target aarch64-unknown-linux-gnu --no-build --no-strip --locked \
    --output "$out" >"$out/.cargo-deb-arm64.log" 2>&1 ||
    { cat "$out/.cargo-deb-arm64.log" >&2; die "cargo deb (arm64) failed"; }
  deb=$(grep -E "\.deb$" "$out/.cargo-deb-arm64.log" | tail -n 1)
  check "$deb" arm64 "ARM aarch64"
fi
