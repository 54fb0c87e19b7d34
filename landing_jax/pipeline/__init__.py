"""The paper's method end to end: `solve(x0)` for one state or a batch.

This package only re-exports. The configuration is in `_config` (`LandingProblem`,
`Homotopy`, `WarmStart`, `ExtremalCheck`) and `_execution` (`Execution`); the stages in
`_stages`, the cascade between them in `_cascade`, the compiled programs in `_programs`,
`solve` in `_solve`, the verified and chunked solves in `_verified`.
"""

from ._config import ROTATED_YAW, ExtremalCheck, Homotopy, LandingProblem, WarmStart
from ._execution import Execution, batch_mesh, default_execution
from ._programs import CacheWarning, cache_dir
from ._solution import LandingSolution
from ._solve import default_problem, default_warm_start, solve, solve_sharded
from ._stages import Extremals, LandingPipeline
from ._verified import VerifiedLanding, refine_unverified, solve_chunked, solve_verified

__all__ = ["CacheWarning", "Execution", "ExtremalCheck", "Extremals", "Homotopy", "LandingPipeline",
           "LandingProblem", "LandingSolution", "ROTATED_YAW", "VerifiedLanding", "WarmStart", "batch_mesh",
           "cache_dir", "default_execution", "default_problem", "default_warm_start", "refine_unverified",
           "solve", "solve_chunked", "solve_sharded", "solve_verified"]
