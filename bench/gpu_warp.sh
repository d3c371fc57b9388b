#!/usr/bin/env bash
# One device call: MJX's Warp implementation against its JAX one on the GPU (BENCHMARKS.md, "Warp").
# Run after `bash bench/warp_parts.sh unpack` on the same machine, with the wheels installed:
#
#   bash bench/gpu_warp.sh                          # peg at 64, 1024, 4096 envs, then the Warp tests
#   ENVS="lever door" BATCH=1024,4096 TESTS=0 bash bench/gpu_warp.sh
#
# Writes ${OUT:-bench/results}/warp/: device.txt, env_bench_<env>.json (jax and warp rows of one
# process, written after each row, with C MuJoCo's rollout on every host core), pytest_warp.xml.
# Each step gets STEP_TIMEOUT seconds (default 240) and none starts after CALL_BUDGET (540).
set -u
out=${OUT:-bench/results}/warp; mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/device.txt"
python -c "import warp; print('warp', warp.__version__)" 2>&1 | tail -n 1 | tee -a "$out/device.txt"
step() {
  local left=$(( ${CALL_BUDGET:-540} - SECONDS ))
  [ "$left" -gt 30 ] || { echo "== skipped (no time left): $*"; return; }
  local limit=$(( left < ${STEP_TIMEOUT:-240} ? left : ${STEP_TIMEOUT:-240} ))
  echo "== $* (${limit} s at most)"; local t=$SECONDS
  timeout "$limit" "$@" 2>&1 | grep -v "^Module " | tail -n 20
  echo "   ${PIPESTATUS[0]} after $((SECONDS - t)) s"
}
for e in ${ENVS:-peg}; do
  step python bench/env_bench.py --env "$e" --batch "${BATCH:-64,1024,4096}" --physics jax,warp --json "$out/env_bench_$e.json"
done
if [ "${TESTS:-1}" = 1 ]; then
  step python -m pytest -q -p no:cacheprovider -rf tests/test_physics_warp.py --junitxml "$out/pytest_warp.xml"
fi
