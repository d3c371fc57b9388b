#!/usr/bin/env bash
# One device call: bench/step_latency.py under each XLA_FLAGS variant, JSON per variant in $OUT.
#   bash bench/gpu_xla_flags.sh peg 64,640
set -u
env=${1:-peg}; batch=${2:-64,640}
variants=(
  ""
  "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL"
  "--xla_gpu_enable_command_buffer="
  "--xla_gpu_deterministic_ops=true"
)
for i in "${!variants[@]}"; do
  echo "== variant $i: '${variants[$i]}'"
  XLA_FLAGS="${variants[$i]}" timeout "${VARIANT_TIMEOUT:-150}" python bench/step_latency.py --env "$env" \
    --batch "$batch" --json "${OUT:-/tmp}/step_latency_${env}_v$i.json" 2>&1 | grep -v -i warp | tail -n 4
done
