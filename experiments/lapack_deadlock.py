"""Two host devices factorising at once, with plain and with chunked LAPACK calls.

    python experiments/lapack_deadlock.py --timeout 150

Runs the program of `tests/test_lapack.py` (each of two host devices factorises and solves 32
staircase systems of the quadrotor's size 20 times) in a fresh process, once with
`chunked=False` and once with `chunked=True`, and reports for each whether it finished within
`--timeout` seconds, its wall time and its CPU time (a hung process uses none). The last printed
line is one JSON object.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests"


def run(chunked: bool, timeout: float) -> dict:
    sys.path.insert(0, str(TESTS))
    from test_lapack import _TWO_DEVICES

    script = _TWO_DEVICES if chunked else (
        _TWO_DEVICES.replace("factor(bl, True)", "factor(bl, False)").replace("chunked=True", "chunked=False"))
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-c", script, str(TESTS)], env=env, capture_output=True,
                              text=True, timeout=timeout)
        outcome = "ok" if done.returncode == 0 and done.stdout.strip().endswith("ok") else "error"
    except subprocess.TimeoutExpired:
        outcome = "hung"
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return {"outcome": outcome, "wall_s": round(wall, 1), "cpu_s": round(cpu, 1)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--timeout", type=float, default=150.0)
    args = parser.parse_args(argv)
    out = {"plain": run(False, args.timeout), "chunked": run(True, args.timeout), "timeout_s": args.timeout}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
