"""`python -m landing_jax ...`: see `landing_jax.cli`."""

import sys

from .cli import run

sys.exit(run())
