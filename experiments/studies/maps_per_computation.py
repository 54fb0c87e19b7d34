"""Memory maps per HLO computation of landing_jax's compiled programs (the constant of
`_programs._map_count`'s estimate where /proc cannot be read; docs/history.md 20.6).

    python experiments/studies/maps_per_computation.py

Linux only. Solves 4 S0 states of its own seed (the shipped fast path's programs compiled or
loaded), then drops each program's executable in turn and prints one JSON line per program: the
maps that dropping it freed, its HLO computations, and their ratio; then the totals.
"""

import gc
import json

import jax

jax.config.update("jax_enable_x64", True)

import landing_jax  # noqa: E402
from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import _programs  # noqa: E402


def main() -> int:
    landing_jax.solve(sample_initial_states(jax.random.key(4242), 4))
    _programs.wait_for_background_compiles()
    total_maps = total_computations = 0
    for prog in list(_programs._PROGRAMS.values()):
        if prog._compiled is None:
            continue
        computations = _programs._computations(prog._compiled)
        before = _programs._map_count()
        prog._compiled = None
        gc.collect()
        maps = before - _programs._map_count()
        total_maps += maps
        total_computations += computations
        print(json.dumps({"program": prog.name, "source": prog.source, "maps": maps, "computations": computations,
                          "ratio": round(maps / max(computations, 1), 2)}))
    print(json.dumps({"maps": total_maps, "computations": total_computations,
                      "ratio": round(total_maps / max(total_computations, 1), 2)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
