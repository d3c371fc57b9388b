#!/usr/bin/env bash
# warp-lang for a device call that carries at most 64 MiB with the working tree (~23 MiB since 2026-12-25): the
# wheel (~150 MB) repacked as one tar.xz of its installed tree (~101 MB for 1.20.1) and split into
# three parts, .wp1/ .wp2/ .wp3/ (ignored by git), that calls to the same warm machine carry one
# after the other (each call's own work beside it). PART_MB="34 34" cuts the first two parts at
# those sizes (MiB) and leaves the rest to the third (29 MiB for 1.20.1), each beside the tree and
# none beside .whl's wheels, which the call before them carries; unset, the three parts are equal.
#
#   bash bench/warp_parts.sh pack [VERSION]     # here, with network: writes .wp1/ .wp2/ .wp3/
#   bash bench/warp_parts.sh split              # here: re-split an older .wp1/ + .wp2/ pack in three
#   bash bench/warp_parts.sh stash              # device calls 1, 2 (carry .wp1, then .wp2): keep the part in /tmp
#   bash bench/warp_parts.sh unpack [SITE]      # device call 3 (carry .wp3): installs into SITE
#                                               # (default /tmp/site, on PYTHONPATH after it)
# MJX ships its own mujoco_warp, so warp-lang is all that physics="warp" adds.
set -euo pipefail
PARTS=3
split_in_parts() {   # $1: the tar.xz; writes one part_* file into each of .wp1/ .. .wp$PARTS/
  local size tmp
  tmp=$(mktemp -d)
  size=$(stat -c %s "$1")
  if [ -n "${PART_MB:-}" ]; then
    local skip=0 k=0 mb
    for mb in $PART_MB; do
      dd if="$1" of="$tmp/part_$((k + 1))" bs=1M skip=$skip count="$mb" status=none
      skip=$((skip + mb)); k=$((k + 1))
    done
    [ "$k" -eq $((PARTS - 1)) ] || { echo "PART_MB: give $((PARTS - 1)) sizes, got '$PART_MB'"; exit 2; }
    dd if="$1" of="$tmp/part_$((k + 1))" bs=1M skip=$skip status=none
  else
    split -b $(( size / PARTS + 1 )) "$1" "$tmp/part_"
  fi
  rm -rf .wp[0-9] && local i=1
  for f in "$tmp"/part_*; do
    mkdir -p ".wp$i" && mv "$f" ".wp$i/" && i=$((i + 1))
  done
  for i in $(seq 1 $PARTS); do grep -qx "/.wp$i/" .git/info/exclude 2>/dev/null || echo "/.wp$i/" >> .git/info/exclude; done
  rm -rf "$tmp"
  du -sh .wp[0-9]
}
case "${1:-}" in
  pack)
    version=${2:-1.20.1}
    tmp=$(mktemp -d)
    python3 -m pip download -q --only-binary=:all: --no-deps --python-version 3.12 --implementation cp \
      --platform manylinux_2_28_x86_64 -d "$tmp" "warp-lang==$version"
    mkdir -p "$tmp/tree" && (cd "$tmp/tree" && python3 -m zipfile -e "$tmp"/warp_lang-*.whl .)
    rm -rf "$tmp/tree/warp/examples" "$tmp/tree/warp/tests"
    tar cf - -C "$tmp/tree" . | xz -T0 -7 > "$tmp/warp.tar.xz"
    split_in_parts "$tmp/warp.tar.xz"
    rm -rf "$tmp"
    ;;
  split)
    tmp=$(mktemp -d)
    cat .wp[0-9]/part_* > "$tmp/warp.tar.xz"
    xz -t "$tmp/warp.tar.xz"
    split_in_parts "$tmp/warp.tar.xz"
    rm -rf "$tmp"
    ;;
  stash)
    mkdir -p /tmp/warp_parts && cp .wp[0-9]/part_* /tmp/warp_parts/ && ls -la /tmp/warp_parts
    ;;
  unpack)
    site=${2:-/tmp/site}
    mkdir -p /tmp/warp_parts && cp .wp[0-9]/part_* /tmp/warp_parts/
    n=$(ls /tmp/warp_parts | wc -l)
    [ "$n" -eq $PARTS ] || { echo "$n of $PARTS parts in /tmp/warp_parts: run 'stash' in the calls before, on the same machine"; exit 1; }
    mkdir -p "$site" && cat /tmp/warp_parts/part_* | xz -d | tar xf - -C "$site"
    PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}" python3 -c "import warp; print('warp', warp.__version__)"
    ;;
  *)
    echo "usage: bash bench/warp_parts.sh pack [VERSION] | split | stash | unpack [SITE]"; exit 2
    ;;
esac
