"""Reference solvers outside JAX (SciPy), used as test oracles and benchmark baselines.

Import the submodules explicitly, e.g. ``from landing_jax.baselines import scipy_quadrotor``;
importing this package does not import SciPy.
"""
