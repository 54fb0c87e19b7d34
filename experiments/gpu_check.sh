#!/usr/bin/env bash
# One-GPU check (not run in CI; no GPU was available to this project so far): installs the CUDA
# build of jax, then runs the solver benchmark and the pipeline benchmark in float64 and in
# float32 at large batch, writing logs and JSON to results/gpu/. Budget: under 5 minutes on an
# H100 (compiles dominate); each step has its own timeout so that one slow step cannot eat the
# others' time.
#   bash experiments/gpu_check.sh
set -uo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-results}/gpu
mkdir -p "$out"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
# Install the CUDA build of jax only where JAX does not already see a GPU (an offline machine
# with a CUDA jax needs no network).
if ! python -c "import sys, jax; sys.exit(jax.default_backend() != 'gpu')" 2>/dev/null; then
  python -m pip install -q -e '.[test]' 'jax[cuda12]'
fi
python -c "import jax; print(jax.devices())" | tee "$out/devices.txt"
timeout 80 python experiments/bench_solver.py --batch 1024 --scipy-count 16 --repeats 2 \
  > "$out/bench_solver.log" 2>&1; echo "bench_solver rc=$?" | tee -a "$out/rc.txt"
for dtype in float64 float32; do
  timeout 100 python experiments/bench_pipeline.py --batch 1024 --scipy-count 1 --dtype "$dtype" \
    --out "$out/bench_pipeline_$dtype.json" > "$out/bench_pipeline_$dtype.log" 2>&1
  echo "bench_pipeline $dtype rc=$?" | tee -a "$out/rc.txt"
done
tail -n 2 "$out"/*.log
