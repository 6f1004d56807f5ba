#!/usr/bin/env bash
# Planning speed and training throughput on one GPU, in one run: the same bench_plan.py and
# flags as on CPU (N 400, H 6, K 8, I 8), for `small` and `base` (V-JEPA 2 ViT-L latent width,
# random weights: speed does not depend on them), bf16 autocast against the measured bf16
# matmul peak, then a sample-count sweep of `base` for the 333 ms budget.
# Needs only PyTorch with CUDA (no LeRobot, no MuJoCo), from the repository root:
#   bash benchmarks/gpu_plan.sh [OUT_DIR]        # default: $OUT if set, else bench_out/
set -euo pipefail
OUT_DIR="${1:-${OUT:-bench_out}}"
mkdir -p "$OUT_DIR"
OUT_DIR="$(cd "$OUT_DIR" && pwd)"
cd "$(dirname "${BASH_SOURCE[0]}")"
export PYTHONPATH="$(cd .. && pwd)${PYTHONPATH:+:$PYTHONPATH}"
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv | tee "$OUT_DIR/gpu.txt"
python -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda)" | tee -a "$OUT_DIR/gpu.txt"
python bench_plan.py --presets small base --train --max-reference-seconds 60 \
  --json "$OUT_DIR/plan_gpu.json" 2>&1 | tee "$OUT_DIR/plan_gpu.log"
python bench_plan.py --presets base --no-scaling --max-reference-seconds 5 \
  --sweep-samples 100 200 400 800 1600 --json "$OUT_DIR/plan_gpu_base_sweep.json" 2>&1 | tee "$OUT_DIR/plan_gpu_base_sweep.log"
echo "results in $OUT_DIR"
