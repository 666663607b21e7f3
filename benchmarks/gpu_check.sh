#!/usr/bin/env bash
# The generator's GPU check (issue 29, item 8), for a machine with one CUDA GPU and this repository's
# venv: training steps/s of the paper and cpu-v2 presets on the GPU, and the same presets on one CPU
# thread beside them. About 3 minutes. Usage: bash benchmarks/gpu_check.sh [OUT_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-gpu-check}"
mkdir -p "$out"
export PYTHONPATH=.
python -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name(0))" | tee "$out/device.txt"
for batch in 32 256; do
    timeout 240 python benchmarks/profile_gen_step.py --presets cpu-v2,paper --steps 20 --batch-size "$batch" --device cuda | tee -a "$out/train_steps.jsonl"
done
timeout 240 python benchmarks/profile_gen_step.py --presets cpu-v2 --steps 5 --device cpu | tee -a "$out/train_steps.jsonl"
