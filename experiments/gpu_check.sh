#!/usr/bin/env bash
# One-GPU check (not run in CI; no GPU was available to this project so far): installs the CUDA
# build of jax, then runs the solver and pipeline benchmarks at large batch, writing JSON to
# results/gpu/. Budget: under 5 minutes on an H100 (compiles dominate).
#   bash experiments/gpu_check.sh
# float32 is not covered yet: the model parameters are float64 arrays, so float32 inputs are
# promoted to float64 under jax_enable_x64 (see the issue notes).
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p results/gpu
python -m pip install -q -e '.[test]' 'jax[cuda12]'
python -c "import jax; print(jax.devices())" | tee results/gpu/devices.txt
timeout 150 python experiments/bench_solver.py --batch 1024 --scipy-count 16 --repeats 2 \
  | tee results/gpu/bench_solver.log | tail -n 1 > results/gpu/bench_solver.json
timeout 240 python experiments/bench_pipeline.py --batch 1024 --scipy-count 2 --out results/gpu/bench_pipeline.json \
  | tee results/gpu/bench_pipeline.log
