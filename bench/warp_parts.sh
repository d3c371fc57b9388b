#!/usr/bin/env bash
# warp-lang for a device call that carries at most 64 MiB: the wheel (~150 MB) repacked as one
# tar.xz of its installed tree (~101 MB for 1.20.1) and split into two parts, .wp1/ and .wp2/
# (ignored by git), that two calls to the same warm machine carry one after the other.
#
#   bash bench/warp_parts.sh pack [VERSION]     # here, with network: writes .wp1/ and .wp2/
#   bash bench/warp_parts.sh stash              # device call 1 (carry .wp1): keeps part 1 in /tmp
#   bash bench/warp_parts.sh unpack [SITE]      # device call 2 (carry .wp2): installs into SITE
#                                               # (default /tmp/site, on PYTHONPATH after it)
# MJX ships its own mujoco_warp, so warp-lang is all that physics="warp" adds.
set -euo pipefail
case "${1:-}" in
  pack)
    version=${2:-1.20.1}
    tmp=$(mktemp -d)
    python3 -m pip download -q --only-binary=:all: --no-deps --python-version 3.12 --implementation cp \
      --platform manylinux_2_28_x86_64 -d "$tmp" "warp-lang==$version"
    mkdir -p "$tmp/tree" && (cd "$tmp/tree" && python3 -m zipfile -e "$tmp"/warp_lang-*.whl .)
    rm -rf "$tmp/tree/warp/examples" "$tmp/tree/warp/tests"
    tar cf - -C "$tmp/tree" . | xz -T0 -7 > "$tmp/warp.tar.xz"
    rm -rf .wp1 .wp2 && mkdir -p .wp1 .wp2
    size=$(stat -c %s "$tmp/warp.tar.xz")
    split -b $(( (size + 1) / 2 + 1 )) "$tmp/warp.tar.xz" "$tmp/part_"
    mv "$tmp/part_aa" .wp1/ && mv "$tmp/part_ab" .wp2/
    for d in .wp1 .wp2; do grep -qx "/$d/" .git/info/exclude 2>/dev/null || echo "/$d/" >> .git/info/exclude; done
    rm -rf "$tmp"
    du -sh .wp1 .wp2
    ;;
  stash)
    mkdir -p /tmp/warp_parts && cp .wp1/part_aa /tmp/warp_parts/ && ls -la /tmp/warp_parts
    ;;
  unpack)
    site=${2:-/tmp/site}
    [ -f /tmp/warp_parts/part_aa ] || { echo "no /tmp/warp_parts/part_aa: run 'stash' in the call before, on the same machine"; exit 1; }
    mkdir -p "$site" && cat /tmp/warp_parts/part_aa .wp2/part_ab | xz -d | tar xf - -C "$site"
    PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}" python3 -c "import warp; print('warp', warp.__version__)"
    ;;
  *)
    echo "usage: bash bench/warp_parts.sh pack [VERSION] | stash | unpack [SITE]"; exit 2
    ;;
esac
