"""How many memory maps a process holds for landing_jax's compiled programs (docs/history.md 20.6).

    LANDING_JAX_CACHE_DIR="" python experiments/studies/memory_maps.py   # the programs compiled
    python experiments/studies/memory_maps.py                             # loaded (after a run that stored them)

Linux only (it counts the lines of /proc/self/maps). Prints one JSON object: the maps after
importing landing_jax, after solving 4 S0 states of its own seed (the shipped fast path's
programs compiled or loaded, and the background compiles finished), after dropping every
program's executable, and the kernel's limit (`vm.max_map_count`). XLA's CPU code maps about
three regions per compiled kernel; a process past the limit crashes in jaxlib.
"""

import gc
import json

import jax

jax.config.update("jax_enable_x64", True)

import landing_jax  # noqa: E402
from landing_jax.models import sample_initial_states  # noqa: E402
from landing_jax.pipeline import _programs  # noqa: E402


def main() -> int:
    out = {"limit": _programs._map_limit(), "after_import": _programs._map_count()}
    x0 = sample_initial_states(jax.random.key(4242), 4)
    landing_jax.solve(x0)
    _programs.wait_for_background_compiles()
    out["after_solve"] = _programs._map_count()
    out["programs"] = _programs.programs_made()
    for prog in list(_programs._PROGRAMS.values()):
        prog._compiled = None
    gc.collect()
    out["after_dropping"] = _programs._map_count()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
