#!/usr/bin/env bash
# The GPU check, as one short script for a machine with an NVIDIA GPU (run from the repo root
# after `make setup`): which device Cycles selects (OptiX, then CUDA), the first render's
# kernel JIT cost, frames/s of the default config with 1, 2 and 4 workers on the GPU, and the
# quality grid on the GPU against the CPU references (cached) where they are there, each frame
# with a second reference of another seed (the references' own noise).
# Figures go to stdout and to $OUT (default /tmp/gpu-check). Cycles denoises on the card
# (render.denoise_prefilter_quality unset: default.yaml's own denoiser runs on the CPU).
set -euo pipefail
OUT=${OUT:-/tmp/gpu-check}
mkdir -p "$OUT"
export CUDA_CACHE_PATH=${CUDA_CACHE_PATH:-$OUT/cuda-cache}   # keep the JIT-compiled kernels between runs
PY=.venv/bin/python
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || true
$PY - <<'PY'
import time
from datagen.render.blender import select_device
t = time.perf_counter()
print("[gpu] Cycles device:", select_device("gpu"), f"({time.perf_counter() - t:.1f} s)")
PY
start=$(date +%s.%N)
.venv/bin/datagen generate --config configs/default.yaml --out "$OUT/first" --scenes 1 --split trainval \
    --no-progress render.device=gpu render.denoise_prefilter_quality=null
echo "[gpu] first scene (3 frames, kernel JIT included): $(echo "$(date +%s.%N) - $start" | bc) s"
$PY -m benchmarks scale --scale-executors local --scale-workers 1 2 4 --scale-scenes 4 \
    --set render.device=gpu --set render.denoise_prefilter_quality=null --json "$OUT/scale.json"
$PY -m benchmarks quality --set render.device=gpu --quality-scale 1 --quality-frames 7 --quality-cameras 3 --reference-noise \
    --json "$OUT/quality.json" --quality-table "$OUT/quality.md"
