"""The cost of an extremal by quadrature on its Hermite interpolant (`landing_jax.ocp`)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from helpers import running_cost_along

from landing_jax.bvp import hermite_evaluate
from landing_jax.models import Quadrotor
from landing_jax.ocp import LandingArgs, PontryaginBVP
from landing_jax.ocp import cost_to_go as _cost_to_go
from landing_jax.ocp import path_cost as _path_cost

path_cost, cost_to_go = eqx.filter_jit(_path_cost), eqx.filter_jit(_cost_to_go)

INDEX = 5


def _reference_extremal(reference):
    bvp = PontryaginBVP(Quadrotor(), free_time=True)
    tau = jnp.asarray(reference["tau"])
    y = jnp.asarray(np.concatenate([reference["x"][INDEX], reference["lam"][INDEX]], axis=1))
    tf = jnp.asarray(reference["tf"][INDEX])
    args = LandingArgs(jnp.asarray(reference["x0"][INDEX]), jnp.zeros(()))
    slopes = eqx.filter_jit(lambda b, *a: jax.vmap(b.rhs, in_axes=(0, 0, None, None))(*a))
    f = slopes(bvp, tau, y, tf[None], args)
    return bvp, tau, y, f, tf


def test_path_cost_matches_the_independent_reference_cost(reference):
    bvp, tau, y, f, tf = _reference_extremal(reference)
    cost = float(path_cost(bvp.pmp, tau, y, f, tf))
    np.testing.assert_allclose(cost, reference["cost"][INDEX], rtol=1e-4)


def test_cost_to_go_runs_from_the_path_cost_to_zero_at_the_rate_of_the_running_cost(reference):
    bvp, tau, y, f, tf = _reference_extremal(reference)
    s = jnp.linspace(0.0, 1.0, 41)
    v = np.asarray(cost_to_go(bvp.pmp, tau, y, f, tf, s))
    np.testing.assert_allclose(v[0], float(path_cost(bvp.pmp, tau, y, f, tf)), rtol=1e-12)
    assert abs(v[-1]) < 1e-12
    assert np.all(np.diff(v) < 0)  # L >= 1 > 0
    # dV/ds = -t_f L(x(s), u*(s)) at interior points, by central differences of V.
    h = 1e-4
    mid = jnp.asarray([0.2, 0.5, 0.8])
    dv = (np.asarray(cost_to_go(bvp.pmp, tau, y, f, tf, mid + h))
          - np.asarray(cost_to_go(bvp.pmp, tau, y, f, tf, mid - h))) / (2 * h)
    y_mid = np.asarray(hermite_evaluate(tau, y, f, mid)[0])
    np.testing.assert_allclose(dv, -float(tf) * running_cost_along(bvp.pmp, y_mid), rtol=1e-6)
