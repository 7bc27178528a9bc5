#!/usr/bin/env bash
# deploy/build-pi.sh: the Raspberry Pi build of capmesh-agent (64-bit Raspberry Pi OS,
# aarch64-unknown-linux-gnu), stripped, from the committed Cargo.lock.
#
#   deploy/build-pi.sh [--out PATH] [--cache DIR] [--root-only] [--toolchain host|root]
#
# Output: target/aarch64-unknown-linux-gnu/release/capmesh-agent under the repository
# (whatever CARGO_TARGET_DIR says: the build's own target is cached apart); --out PATH puts
# it elsewhere.
#
# Two ways, the first that works:
#   host: rustup has the aarch64-unknown-linux-gnu target installed and aarch64-linux-gnu-gcc
#         is on PATH: plain `cargo build --target aarch64-unknown-linux-gnu`.
#   root: otherwise (e.g. where `rustup target add` cannot download anything) a Debian trixie
#         root made with debootstrap, holding trixie-backports' rustc and cargo,
#         libstd-rust-dev:arm64 and gcc-aarch64-linux-gnu; the build runs chrooted in it.
#         Needs root (debootstrap, chroot, bind mounts) and the Debian mirror. The root is made
#         once and kept in the cache; mounts live in a private mount namespace (unshare), so
#         nothing stays mounted when the script stops, however it stops.
#
# The cache (--cache, default $CAPMESH_CACHE or ~/.cache/capmesh) keeps between runs:
#   pi-root/    the trixie root (about 1.3 GB), its cargo registry included
#   pi-target/  the cargo target directories of the aarch64 build, one per clone
# so a second run with unchanged sources rebuilds nothing. Delete pi-root to make it anew.
#
# Exit codes: 0 built; 2 bad arguments; 1 the build failed (the message says which step).
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
target=aarch64-unknown-linux-gnu
cache=${CAPMESH_CACHE:-$HOME/.cache/capmesh}
out=""
toolchain=auto
root_only=0
mirror=${CAPMESH_DEBIAN_MIRROR:-http://deb.debian.org/debian}
# Bump when the root's recipe below changes: an older root is then provisioned again.
root_recipe=1

usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; }
die() { echo "build-pi: error: $*" >&2; exit 1; }

while [ $# -gt 0 ]; do
  case "$1" in
    --out) [ $# -ge 2 ] || { echo "build-pi: --out needs a path" >&2; exit 2; }; out=$2; shift 2 ;;
    --cache) [ $# -ge 2 ] || { echo "build-pi: --cache needs a directory" >&2; exit 2; }; cache=$2; shift 2 ;;
    --toolchain)
      [ $# -ge 2 ] || { echo "build-pi: --toolchain needs host or root" >&2; exit 2; }
      case "$2" in host|root) toolchain=$2 ;; *) echo "build-pi: --toolchain: expected host or root, got '$2'" >&2; exit 2 ;; esac
      shift 2 ;;
    --root-only) root_only=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "build-pi: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done

if [ -z "$out" ]; then
  out="$repo/target/$target/release/capmesh-agent"
fi
mkdir -p "$cache"
cache=$(cd "$cache" && pwd)
root="$cache/pi-root"
# One cargo target per clone: inside the root every clone is /src, so two clones sharing a
# target could be taken for each other (cargo's fingerprints see the same paths).
pi_target="$cache/pi-target/$(basename "$repo")-$(printf %s "$repo" | sha256sum | cut -c1-8)"

host_has_target() {
  command -v rustup >/dev/null 2>&1 &&
    rustup target list --installed 2>/dev/null | grep -qx "$target" &&
    command -v aarch64-linux-gnu-gcc >/dev/null 2>&1
}

if [ "$toolchain" = auto ]; then
  if [ "$root_only" = 0 ] && host_has_target; then toolchain=host; else toolchain=root; fi
fi

finish() {
  # $1: the binary the build produced; $2: the same, stripped.
  local built=$1 stripped=$2
  [ -f "$stripped" ] || die "the build produced no $stripped"
  mkdir -p "$(dirname "$out")"
  cp -f "$stripped" "$out.tmp"
  mv -f "$out.tmp" "$out"
  echo "build-pi: $out"
  file "$out" 2>/dev/null || true
  echo "build-pi: $(stat -c %s "$built") bytes unstripped, $(stat -c %s "$out") bytes stripped"
}

if [ "$toolchain" = host ]; then
  host_has_target || die "--toolchain host: needs 'rustup target add $target' and aarch64-linux-gnu-gcc"
  echo "build-pi: host toolchain ($(rustc --version)) with rustup's $target"
  (cd "$repo" &&
    CARGO_TARGET_DIR="$pi_target" \
    CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc \
    CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc \
    cargo build --release --locked -p capmesh-agent --bin capmesh-agent --target "$target") ||
    die "cargo build failed (host toolchain)"
  command -v aarch64-linux-gnu-strip >/dev/null 2>&1 || die "aarch64-linux-gnu-strip is not on PATH (Debian: binutils-aarch64-linux-gnu)"
  built="$pi_target/$target/release/capmesh-agent"
  aarch64-linux-gnu-strip -o "$built.stripped" "$built" || die "strip failed"
  finish "$built" "$built.stripped"
  exit 0
fi

# --- The trixie root ------------------------------------------------------------------------
[ "$(id -u)" = 0 ] || die "the trixie-root build needs root (debootstrap, chroot, mounts); run it with sudo, or install rustup's $target and aarch64-linux-gnu-gcc"
for tool in debootstrap unshare chroot file; do
  command -v "$tool" >/dev/null 2>&1 || die "$tool is not installed (Debian: apt-get install debootstrap util-linux coreutils file)"
done

stamp="$root/.capmesh-pi-root"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$root_recipe" ]; then
  if [ ! -x "$root/usr/bin/apt-get" ]; then
    echo "build-pi: making the trixie root in $root (debootstrap; a few minutes)"
    rm -rf "$root.partial"
    debootstrap --variant=minbase trixie "$root.partial" "$mirror" >"$cache/pi-root-debootstrap.log" 2>&1 ||
      die "debootstrap failed; see $cache/pi-root-debootstrap.log"
    rm -rf "$root"
    mv "$root.partial" "$root"
  fi
  echo "build-pi: installing rustc, cargo, libstd-rust-dev:arm64 and gcc-aarch64-linux-gnu in the root"
  cat >"$root/etc/apt/sources.list.d/capmesh.sources" <<EOF
Types: deb
URIs: $mirror
Suites: trixie trixie-updates trixie-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
  # debootstrap's own sources.list names trixie once; the file above covers it.
  : >"$root/etc/apt/sources.list"
  cp -L /etc/resolv.conf "$root/etc/resolv.conf"
  unshare --mount --propagation private bash -euo pipefail -c '
    root=$1
    mount --bind /proc "$root/proc"
    mount --bind /dev "$root/dev"
    chroot "$root" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin DEBIAN_FRONTEND=noninteractive HOME=/root \
      bash -euo pipefail -c "
        dpkg --add-architecture arm64
        apt-get update -q
        apt-get install -y -q --no-install-recommends ca-certificates file
        apt-get install -y -q --no-install-recommends -t trixie-backports rustc cargo libstd-rust-dev:arm64
        apt-get install -y -q --no-install-recommends gcc-aarch64-linux-gnu libc6-dev-arm64-cross binutils-aarch64-linux-gnu
        apt-get clean
      "
  ' provision "$root" >"$cache/pi-root-apt.log" 2>&1 || die "installing the toolchain in the root failed; see $cache/pi-root-apt.log"
  echo "$root_recipe" >"$stamp"
fi
echo "build-pi: root $root: $(chroot "$root" rustc --version), $(chroot "$root" aarch64-linux-gnu-gcc --version | head -1)"
[ "$root_only" = 1 ] && exit 0

# --- The build, chrooted --------------------------------------------------------------------
mkdir -p "$pi_target" "$root/src" "$root/build/target"
cp -L /etc/resolv.conf "$root/etc/resolv.conf"
# This machine's CA bundle, for cargo's TLS to the crate registry: where a proxy re-signs TLS
# (as on the machine capmesh is developed on), the root's own Debian bundle does not trust it.
if [ -f /etc/ssl/certs/ca-certificates.crt ]; then
  cp -L /etc/ssl/certs/ca-certificates.crt "$root/etc/ssl/certs/host-ca-certificates.crt"
  cainfo=/etc/ssl/certs/host-ca-certificates.crt
else
  cainfo=/etc/ssl/certs/ca-certificates.crt
fi
unshare --mount --propagation private bash -euo pipefail -c '
  root=$1 repo=$2 pi_target=$3 target=$4 cainfo=$5
  mount --bind /proc "$root/proc"
  mount --bind /dev "$root/dev"
  # The sources read-only: the build must not write into the clone (Cargo.lock is --locked).
  mount --bind "$repo" "$root/src"
  mount -o remount,bind,ro "$root/src"
  mount --bind "$pi_target" "$root/build/target"
  chroot "$root" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin HOME=/root \
    CARGO_HOME=/root/.cargo CARGO_TARGET_DIR=/build/target CARGO_TERM_COLOR=never CARGO_INCREMENTAL=0 \
    CARGO_HTTP_CAINFO="$cainfo" \
    ${http_proxy:+http_proxy=$http_proxy} ${https_proxy:+https_proxy=$https_proxy} \
    CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc \
    CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc \
    AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar \
    bash -euo pipefail -c "
      cargo build --release --locked --manifest-path /src/Cargo.toml \
        -p capmesh-agent --bin capmesh-agent --target $target
      aarch64-linux-gnu-strip -o /build/target/$target/release/capmesh-agent.stripped \
        /build/target/$target/release/capmesh-agent
    "
' build "$root" "$repo" "$pi_target" "$target" "$cainfo" || die "cargo build failed in the trixie root"
built="$pi_target/$target/release/capmesh-agent"
finish "$built" "$built.stripped"
