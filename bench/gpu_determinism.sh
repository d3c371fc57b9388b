#!/usr/bin/env bash
# One device call: does a seed repeat its run on the GPU, with and without --deterministic, and
# what does the flag cost? Two lever runs of one seed per mode; bench/compare_runs.py on each
# pair; $OUT/determinism_<mode>.json and the runs' logs in $OUT/determinism_runs_<modes>.tgz.
# On the H100 a lever run's build alone passed 110 s (2026-12-23), so one device call takes one
# mode (two fresh processes, --no-compile-cache: each run compiles and autotunes its own kernels):
#   MODES=default STEPS=512 RUN_TIMEOUT=270 bash bench/gpu_determinism.sh
#   MODES=deterministic STEPS=512 RUN_TIMEOUT=270 bash bench/gpu_determinism.sh
set -u
work=/tmp/determinism; mkdir -p "$work" "${OUT:-/tmp}"
for mode in ${MODES:-default deterministic}; do
  flag=""; [ "$mode" = deterministic ] && flag=--deterministic
  for rep in 1 2; do
    start=$SECONDS
    timeout "${RUN_TIMEOUT:-140}" python train.py --env lever --num-envs "${NUM_ENVS:-64}" --steps "${STEPS:-1024}" --no-progress \
      $flag --no-compile-cache --overwrite --out "$work/${mode}_$rep" > "$work/${mode}_$rep.log" 2>&1
    echo "$mode run $rep: rc=$? after $((SECONDS - start)) s"
  done
  python bench/compare_runs.py "$work/${mode}_1" "$work/${mode}_2" --json "${OUT:-/tmp}/determinism_$mode.json" \
    | grep -E '"identical"|decisions|final_success' -A2 | head -n 12
done
tar czf "${OUT:-/tmp}/determinism_runs_$(echo ${MODES:-all} | tr " " _).tgz" -C "$work" --exclude=checkpoints .
