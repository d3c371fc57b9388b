#!/usr/bin/env bash
# One device call: the GPU figures of BENCHMARKS.md. Run from the repo root on the GPU image
# after installing the wheels (README, "GPU"); results go to ${OUT:-bench/results}/gpu/.
set -u
out=${OUT:-bench/results}/gpu; mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/device.txt"
run() { echo "== $*"; timeout "${STEP_TIMEOUT:-240}" "$@" 2>&1 | grep -v -i warp | tail -n 14; }
# Every figure of BENCHMARKS.md has been measured on an H100 or H200 (2026-12-15/16); ALL=1
# reruns them. By default: the tests below, and TRAIN=1 a short training run.
if [ "${ALL:-0}" = 1 ]; then
  for e in lever door; do run python bench/env_bench.py --env $e --batch 1,1024,4096 --json "$out/env_bench_${e}_gpu.json"; done
  run python bench/gmr_bench.py --max-queries 1e8 --gmr-max 1e5 --out "$out/gmr_bench_gpu.json"
  run python bench/camera_bench.py --batch 64 --json "$out/camera_bench_gpu.json"
  run python bench/sac_updates.py --seeds 1 8 64 --modes state image --n-updates 20 --out "$out/sac_updates_gpu.json"
  run python bench/env_bench.py --env peg --batch 1,64,1024,4096,16384 --json "$out/env_bench_peg_gpu.json"
fi
if [ "${TESTS:-1}" = 1 ]; then  # the SAC / GMM tests on the GPU image's jax
  echo "== pytest"; timeout "${PYTEST_TIMEOUT:-300}" python -m pytest -q -p no:cacheprovider -rf tests/test_sac.py tests/test_replay.py \
    tests/test_autoencoder.py tests/test_gmr.py tests/test_gmm.py tests/test_adapt.py 2>&1 | tail -n 8 | tee "$out/pytest.txt"
fi
# TRAIN=1: with what is left of a 10-minute call, a short lever run (measured 2026-12-15: 169 s).
left=$(( ${CALL_BUDGET:-570} - SECONDS ))
if [ "${TRAIN:-0}" = 1 ] && [ "$left" -gt 60 ]; then
  echo "== train.py lever, 2048 decisions ($left s left)"
  start=$SECONDS
  # Outside $OUT: its checkpoints (the replay buffer) are too big to bring back.
  timeout "$left" python train.py --env lever --num-envs 64 --steps 2048 --no-progress --out /tmp/lever_2048 2>&1 \
    | grep -v -i warp | tail -n 8
  mkdir -p "$out/lever_2048" && cp /tmp/lever_2048/*.json* /tmp/lever_2048/*.yaml "$out/lever_2048/" 2>/dev/null
  echo "train wall $((SECONDS - start)) s" | tee "$out/lever_2048_wall.txt"
fi
