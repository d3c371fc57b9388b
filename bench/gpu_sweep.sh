#!/usr/bin/env bash
# One GPU job: run (part of) a sweep and bring its outputs back as one tarball, for job runners
# that return flat files only (cells/<cell>/<run>/ came back empty).
#
#   bash bench/gpu_sweep.sh configs/sweeps/sacgmm_vs_gmm.yaml --only env=peg
#   bash bench/gpu_sweep.sh configs/sweeps/table2.yaml --deterministic --compile-workers 2
#
# Resumes from results/<name>/ of the working tree, or from SWEEP_FROM (a directory; "none" copies
# nothing in: a fresh machine starts afresh, e.g. where results/<name>/ holds runs of an older
# scene that sweep.py refuses, and a warm one goes on from its scratch directory's previous call;
# done runs are skipped), writes to the scratch directory /tmp/sweep_<name>, and packs it as
# $OUT/sweep_<name>.tgz (unpack into results/<name>/ here). To rerun a cell, delete it there first. The sweep
# gets SWEEP_TIMEOUT seconds (default 540, inside a 10-minute call), then SIGTERM: a cell cut while
# it trains keeps its state after its chunk (cells/<cell>/partial/), and the next call goes on from
# there (on this machine: the state is not in the tarball); one cut while it builds or evaluates
# starts again. 40 s after the SIGTERM it is killed.
set -u
spec=$1; shift
# SWEEP_NAME: another name for the outputs (e.g. table2_warp for `--set physics=warp`).
name=${SWEEP_NAME:-$(python -c "import sys, pathlib, yaml; d = yaml.safe_load(open(sys.argv[1])); print(d.get('name', pathlib.Path(sys.argv[1]).stem))" "$spec")}
work=/tmp/sweep_$name
mkdir -p "$work" "${OUT:-/tmp}"
from=${SWEEP_FROM:-results/$name}
# -n: a warm machine's scratch directory is newer than the working tree's copy (its timing.json
# holds the calls made since), so only what it lacks is copied in.
[ "$from" != none ] && [ -d "$from" ] && cp -rn "$from/." "$work/"
start=$SECONDS
log=${OUT:-/tmp}/sweep_${name}_stderr.log
# JAX's compile log: each program's tracing and compile time, and whether the kept compiled
# programs (<cache_dir>/xla) served it, go to sweep_<name>_compiles.txt (the builds' share of a
# sweep's wall is what the GPU figures leave open).
xla=runs/cache/xla   # sweep.py's default cache_dir; the sweep's first line names the one it used
echo "compiled programs kept before: $(ls "$xla" 2>/dev/null | wc -l) files"
JAX_LOG_COMPILES=1 timeout -k 40 "${SWEEP_TIMEOUT:-540}" python sweep.py "$spec" --out "$work" "$@" 2> "$log.all"
echo "sweep rc=$? after $((SECONDS - start)) s"
tr '\r' '\n' < "$log.all" > "$log.lines" && rm -f "$log.all"   # the progress bar's updates, one a line
# JAX's log lines start "WARNING:<logger>:" (the GPU image) or "WARNING:<date> <time>:<logger>:<line>:"
# (the CPU venv, which writes each line in both forms), and one may follow a progress bar's text.
jaxlog='WARNING:([0-9-]+ [0-9:,]+:)?jax'
grep -oE "$jaxlog.*" "$log.lines" | grep -E "Finished (tracing|jaxpr|XLA compilation)|cache hit" \
  | sed -E 's/^WARNING:([0-9-]+ [0-9:,]+:)?(jax[^:]*):([0-9]+: )?/\2: /' | uniq \
  | awk '!/Finished/ || $(NF-1) + 0 >= 0.5' | cut -c1-300 > "${OUT:-/tmp}/sweep_${name}_compiles.txt"
sed -E "s/$jaxlog.*//" "$log.lines" | grep -v '^WARNING:' | grep -v '^$' > "$log"; rm -f "$log.lines"
grep -v -i warp "$log" | tail -n 3
grep -c "cache hit" "${OUT:-/tmp}/sweep_${name}_compiles.txt" | sed 's/^/persistent cache hits: /'
grep -m1 "compile cache:" "$log"
echo "compiled programs kept after: $(ls "$xla" 2>/dev/null | wc -l) files, $(du -sh "$xla" 2>/dev/null | cut -f1)"
# A kept group's state (cells/*/partial/, GiBs with images in its buffer) stays in the scratch directory
# for the next call on this machine: a file back from a call holds at most 16 MiB.
tar czf "${OUT:-/tmp}/sweep_$name.tgz" --exclude='./cells/*/partial' -C "$work" .
ls -l "${OUT:-/tmp}/sweep_$name.tgz" | awk '{print "tarball:", $5, "bytes"}'
for f in "$work"/cells/*/summary.json; do
  python -c "import json, sys; s = json.load(open(sys.argv[1])); print(s['cell'], s['done'], '/', s['of'], 'mean', s['mean_success'])" "$f"
done
