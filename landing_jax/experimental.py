"""What the experiments reach for inside the library, in one public place (no promise of
stability: these follow the internals).

- `programs_made()`: this process's compiled programs, where each came from (compiled, or
  loaded from the cache folder) and the seconds it took.
- `wait_for_background_compiles()`: return once no program compiles in the background (the
  benchmarks call it before they time anything).
- `configured(**options)`: `solve`'s `problem` and `warm_start` for the command line's plain
  options (n_steps, n_nodes, n_times, tf_predictor, yaw_wrap, rotated_yaw, library).
- `host_devices_from_environment()`: `LANDING_JAX_HOST_DEVICES=D` host devices, as the command
  line makes them (call it before JAX starts).
- `parse_rotated_yaw(text)`: the command line's `--rotated-yaw` (None, 'none' or radians).
- `extra_solves(check, extremals, tf_pred, far_ratio)`: the rows the cheapest-extremal check solves again,
  and from which yaw-turn class of library landings.
- `collocation`, `staircase`: the modules of the collocation residual and Jacobian, and of
  the staircase LU factorisation (`experiments/profile_solver.py` times their kernels).
"""

from .bvp import _collocation as collocation
from .bvp import _staircase as staircase
from .cli import _configured as configured
from .cli import _rotated_yaw as parse_rotated_yaw
from .cli import _use_host_devices as host_devices_from_environment
from .pipeline._cascade import extra_solves
from .pipeline._programs import programs_made, wait_for_background_compiles

__all__ = ["collocation", "configured", "extra_solves", "host_devices_from_environment", "parse_rotated_yaw",
           "programs_made", "staircase", "wait_for_background_compiles"]
