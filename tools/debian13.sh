#!/usr/bin/env bash
# A Debian 13 (trixie) root file system with Debian's own Blender 4.3.2 (Python 3.13, numpy 2),
# for the real-binary test tier on a Debian 12 host; and a way to run commands in it.
#
#   tools/debian13.sh ensure          create the root unless it is complete (needs root; ≈ 2 min, 1.9 GB)
#   tools/debian13.sh run CMD [ARG…]  run CMD inside it, with /tmp, /dev, /proc and the folder that
#                                     holds this checkout bound at the same paths as outside
#
# The root lives in $MOMO_PRT_DEBIAN13_ROOT (default /var/cache/momo_prt/debian13), outside the
# checkout, so clean clones on the same machine share it. Packages come from the mirror this
# machine's own apt sources name (no address is written here). Mounts are made in a private
# mount namespace (unshare -m): they vanish with the command, nothing is left mounted.
set -euo pipefail
ROOT_FS="${MOMO_PRT_DEBIAN13_ROOT:-/var/cache/momo_prt/debian13}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PACKAGES="blender python3-numpy python3-h5py python3-scipy python3-venv xvfb xauth xdotool x11-apps"
STAMP="$ROOT_FS/.momo_prt-complete"

mirror() {   # the first Debian archive URI of this machine's apt sources
  local uri
  uri=$(grep -hsE '^\s*URIs:' /etc/apt/sources.list.d/*.sources 2>/dev/null | awk '{print $2}' \
        | grep -v -- '-security' | head -1 || true)
  [[ -n "$uri" ]] || uri=$(grep -hsE '^\s*deb\s' /etc/apt/sources.list 2>/dev/null | awk '{print $2}' \
        | grep -v -- '-security' | head -1 || true)
  [[ -n "$uri" ]] || { echo "error: no Debian mirror in /etc/apt/sources*" >&2; exit 2; }
  echo "$uri"
}

ensure() {
  [[ -f "$STAMP" && "$(cat "$STAMP")" == "$PACKAGES" ]] && return 0
  [[ "$(id -u)" -eq 0 ]] || { echo "error: creating $ROOT_FS needs root (debootstrap, chroot)" >&2; exit 2; }
  command -v debootstrap >/dev/null || { echo "error: debootstrap is missing: apt-get install debootstrap" >&2; exit 2; }
  local m; m=$(mirror)
  local t0=$SECONDS
  if [[ ! -x "$ROOT_FS/usr/bin/apt-get" ]]; then
    rm -rf "$ROOT_FS"; mkdir -p "$(dirname "$ROOT_FS")"
    echo "==> debootstrap trixie into $ROOT_FS" >&2
    debootstrap --variant=minbase trixie "$ROOT_FS" "$m" >"$ROOT_FS.log" 2>&1 \
      || { tail -20 "$ROOT_FS.log" >&2; exit 1; }
  fi
  echo "==> apt-get install $PACKAGES (in $ROOT_FS)" >&2
  echo "deb $m trixie main" > "$ROOT_FS/etc/apt/sources.list"
  cp /etc/resolv.conf "$ROOT_FS/etc/resolv.conf" 2>/dev/null || true
  run_in env DEBIAN_FRONTEND=noninteractive apt-get -q update >>"$ROOT_FS.log" 2>&1
  run_in env DEBIAN_FRONTEND=noninteractive apt-get -y -q install --no-install-recommends $PACKAGES \
    >>"$ROOT_FS.log" 2>&1 || { tail -20 "$ROOT_FS.log" >&2; exit 1; }
  run_in apt-get clean
  ln -sf /proc/self/mounts "$ROOT_FS/etc/mtab"     # Blender lists mounted file systems
  echo "$PACKAGES" > "$STAMP"
  echo "==> Debian 13 root ready in $((SECONDS - t0)) s: $(du -sh "$ROOT_FS" | cut -f1)" >&2
}

run_in() {   # run_in CMD...: CMD inside the root, private mounts (EXEC=exec: replaces this shell, so
             # that the caller's signals reach CMD: one process from the wrapper to Blender)
  local share; share="$(dirname "$HERE")"
  # ../shared may be a symlink to elsewhere (a developer's setup): bind where it points too
  local extra=""; [[ -e "$share/shared" ]] && extra="$(realpath "$share/shared")"
  ${EXEC:-} unshare -m -- bash -c '
    set -e; r="$1"; share="$2"; extra="$3"; shift 3
    mount --make-rprivate / 2>/dev/null || true
    for d in /proc /sys /dev /dev/pts /tmp "$share" $extra; do
      [[ -d "$d" ]] || continue
      mkdir -p "$r$d"; mount --rbind "$d" "$r$d"
    done
    exec chroot "$r" "$@"' bash "$ROOT_FS" "$share" "$extra" "$@"
}

case "${1:-}" in
  ensure) ensure ;;
  run) shift; [[ -f "$STAMP" ]] || { echo "error: $ROOT_FS is not set up: tools/debian13.sh ensure" >&2; exit 2; }
       EXEC=exec run_in "$@" ;;
  root) echo "$ROOT_FS" ;;
  *) sed -n '2,8p' "$0" >&2; exit 2 ;;
esac
