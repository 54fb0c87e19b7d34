"""The quadrotor landing problem solved by a direct method: CasADi + IPOPT, the direct baseline.

Hermite-Simpson collocation (separated form) on a uniform mesh of ``N`` intervals in scaled time
``tau = t / t_f`` in ``[0, 1]``, with ``t_f`` a decision variable. Decision variables: the state
and control at the ``N + 1`` nodes and at the ``N`` interval midpoints, and ``t_f``. The cost
``t_f * int_0^1 (1 + |u - u_d|^2) dtau`` is integrated by Simpson's rule on each interval, the
quadrature that matches the collocation. Constraints: ``x(0) = x0``; at ``tau = 1`` the terminal
set ``p = v_b = w_b = 0``, ``phi = theta = 0`` (yaw free); no control bounds (the model has none).

A direct method converges to a local minimiser, the indirect method to a Pontryagin extremal;
both can land on different local optima of the same problem (optimal paths often turn several
radians in yaw, with a mirror branch turning the other way), so :func:`best_direct` tries several
initial guesses (a straight line, and guesses that turn in yaw either way) and keeps the cheapest.
It serves to check that the indirect pipeline's costs are not above the best optimum a direct
method finds. CasADi is an optional dependency (``pip install -e '.[direct]'``), imported lazily.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DEFAULT_PARAMS",
    "DEFAULT_GUESSES",
    "DirectResult",
    "BestDirect",
    "solve_direct",
    "best_direct",
    "initial_guess",
    "dynamics_mismatch",
]

#: ``(m, g, Jx, Jy, Jz)`` of the paper, as in ``scipy_quadrotor.DEFAULT_PARAMS`` and the
#: defaults of ``landing_jax.models.Quadrotor`` (:func:`dynamics_mismatch` checks the latter).
DEFAULT_PARAMS = (2.0, 9.81, 1.2416, 1.2416, 2.4832)

#: Guesses :func:`best_direct` tries: the straight line, and yaw turns of +/- 1, 3 and 6 rad.
#: Optimal paths often turn 3-6 rad in yaw, with a mirror branch turning the other way that costs
#: up to about 1% more; the large turns are what reach both branches.
DEFAULT_GUESSES = ("line", "yaw+1", "yaw-1", "yaw+3", "yaw-3", "yaw+6", "yaw-6")

N_STATE, N_CONTROL = 12, 4
#: State components fixed at tau = 1: p, v_b, phi, theta, w_b (psi is free).
TERMINAL_INDICES = np.array([0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11])

_IPOPT_OPTIONS = {"print_level": 0, "sb": "yes", "max_iter": 1000}


def _casadi():
    try:
        import casadi
    except ImportError as err:  # optional dependency
        raise ImportError(
            "the direct baseline needs CasADi: pip install -e '.[direct]' (or pip install casadi)"
        ) from err
    return casadi


@dataclass(frozen=True)
class DirectResult:
    """Outcome of one :func:`solve_direct` call.

    **Fields:**

    - `success`: IPOPT's return status is ``Solve_Succeeded``.
    - `status`: IPOPT's return status string.
    - `cost`: ``t_f * int_0^1 L dtau`` by Simpson's rule (the NLP objective).
    - `tf`: the final time.
    - `tau`: the mesh, shape ``(N + 1,)``.
    - `x`: the state on the mesh, shape ``(N + 1, 12)``; `u`: the control, shape ``(N + 1, 4)``.
    - `x_mid`, `u_mid`: state and control at the interval midpoints, shapes ``(N, 12)``, ``(N, 4)``.
    - `wall_time`: seconds in the solve (the NLP is built once per mesh and cached; the first
      solve on a mesh also expands it to scalar form, about a second).
    - `iterations`: IPOPT iterations.
    - `guess`: the name of the initial guess.
    - `theta_bound_active`: whether ``|theta|`` reaches the bound `theta_max` somewhere; such a
      point is a minimiser of the bounded problem only, not an extremal of the landing problem.
    """

    success: bool
    status: str
    cost: float
    tf: float
    tau: np.ndarray
    x: np.ndarray
    u: np.ndarray
    x_mid: np.ndarray
    u_mid: np.ndarray
    wall_time: float
    iterations: int
    guess: str
    theta_bound_active: bool = False


@dataclass(frozen=True)
class BestDirect:
    """Outcome of :func:`best_direct`: `best`, the cheapest successful attempt (``None`` if none
    succeeded), and `attempts`, every :class:`DirectResult` in the order of the guesses."""

    best: DirectResult | None
    attempts: tuple[DirectResult, ...]

    @property
    def success(self) -> bool:
        """Whether any guess converged."""
        return self.best is not None

    @property
    def wall_time(self) -> float:
        """Total IPOPT seconds over all attempts."""
        return float(sum(a.wall_time for a in self.attempts))


def _rotation_earth_to_body(ca, phi, theta, psi):
    """R(eta) (3 x 3 CasADi matrix), entry for entry as ``quadrotor.rotation_earth_to_body``."""
    sph, cph = ca.sin(phi), ca.cos(phi)
    sth, cth = ca.sin(theta), ca.cos(theta)
    sps, cps = ca.sin(psi), ca.cos(psi)
    return ca.blockcat(
        [
            [cth * cps, cth * sps, -sth],
            [sth * cps * sph - sps * cph, sth * sps * sph + cps * cph, cth * sph],
            [sth * cps * cph + sps * sph, sth * sps * cph - cps * sph, cth * cph],
        ]
    )


def _attitude_kinematics(ca, phi, theta):
    """K(eta) with eta' = K(eta) w_b (3 x 3), as ``quadrotor.attitude_kinematics``."""
    sph, cph = ca.sin(phi), ca.cos(phi)
    tth, sec = ca.tan(theta), 1.0 / ca.cos(theta)
    return ca.blockcat([[1, sph * tth, cph * tth], [0, cph, -sph], [0, sph * sec, cph * sec]])


def _skew(ca, w):
    """S(w) with S(w) v = -w x v (3 x 3), as ``quadrotor.skew``."""
    p, q, r = w[0], w[1], w[2]
    return ca.blockcat([[0, r, -q], [-r, 0, p], [q, -p, 0]])


@functools.cache
def model_functions(params=DEFAULT_PARAMS):
    """Return CasADi Functions ``(f, L)``: ``f(x (12), u (4)) -> x' (12)`` and
    ``L(x, u) -> 1 + |u - u_d|^2`` (scalar), mirroring ``landing_jax.models.Quadrotor``."""
    ca = _casadi()
    m, g, jx, jy, jz = (float(c) for c in params)
    inertia = ca.DM([jx, jy, jz])
    x, u = ca.SX.sym("x", N_STATE), ca.SX.sym("u", N_CONTROL)
    v, w = x[3:6], x[9:12]
    rot = _rotation_earth_to_body(ca, x[6], x[7], x[8])
    p_dot = rot.T @ v
    v_dot = _skew(ca, w) @ v - rot @ ca.DM([0.0, 0.0, g]) + ca.vertcat(0, 0, u[0]) / m
    eta_dot = _attitude_kinematics(ca, x[6], x[7]) @ w
    w_dot = (_skew(ca, w) @ (inertia * w) + u[1:]) / inertia
    du = u - ca.DM([m * g, 0.0, 0.0, 0.0])
    f = ca.Function("f", [x, u], [ca.vertcat(p_dot, v_dot, eta_dot, w_dot)])
    L = ca.Function("L", [x, u], [1.0 + ca.dot(du, du)])
    return f, L


@dataclass(frozen=True)
class _NLP:
    """The cached Opti problem of one mesh: one column per mesh point (or midpoint) in X, U."""

    opti: object
    x0: object
    X: object
    U: object
    Xm: object
    Um: object
    tf: object
    cost: object


@functools.lru_cache(maxsize=8)
def _build(n_intervals: int, params, tf_bounds: tuple[float, float], theta_max: float | None):
    """Build the Hermite-Simpson NLP for `n_intervals` intervals; cached, as building the
    expression graph costs about as much as a solve. ``x0`` is an Opti parameter."""
    ca = _casadi()
    f, L = model_functions(params)
    n = n_intervals
    fm, Lm = f.map(n + 1), L.map(n + 1)
    fmid, Lmid = f.map(n), L.map(n)
    opti = ca.Opti()
    X, U = opti.variable(N_STATE, n + 1), opti.variable(N_CONTROL, n + 1)
    Xm, Um = opti.variable(N_STATE, n), opti.variable(N_CONTROL, n)
    tf = opti.variable()
    x0 = opti.parameter(N_STATE)
    h = tf / n  # interval length in unscaled time
    F, Fm = fm(X, U), fmid(Xm, Um)
    xa, xb, fa, fb = X[:, :-1], X[:, 1:], F[:, :-1], F[:, 1:]
    # Separated Hermite-Simpson: the cubic through (x_k, f_k), (x_k+1, f_k+1) at the midpoint,
    # and Simpson's rule for the increment.
    opti.subject_to(Xm == 0.5 * (xa + xb) + h / 8 * (fa - fb))
    opti.subject_to(xb - xa == h / 6 * (fa + 4 * Fm + fb))
    opti.subject_to(X[:, 0] == x0)
    opti.subject_to(X[TERMINAL_INDICES.tolist(), n] == 0)
    opti.subject_to(opti.bounded(tf_bounds[0], tf, tf_bounds[1]))
    if theta_max is not None:
        # Keeps IPOPT's trial points off the singularity at |theta| = pi / 2 of K(eta).
        opti.subject_to(opti.bounded(-theta_max, X[7, :], theta_max))
        opti.subject_to(opti.bounded(-theta_max, Xm[7, :], theta_max))
    Lk = Lm(X, U)
    cost = h / 6 * (ca.sum2(Lk[:, :-1] + Lk[:, 1:]) + 4 * ca.sum2(Lmid(Xm, Um)))
    opti.minimize(cost)
    opti.solver("ipopt", {"print_time": False, "expand": True}, dict(_IPOPT_OPTIONS))
    return _NLP(opti, x0, X, U, Xm, Um, tf, cost)


def initial_guess(
    x0, tf_guess: float, n_intervals: int, guess: str = "line", params=DEFAULT_PARAMS
):
    """Return ``(x, u, tf)``: a guess on the ``2 N + 1`` points ``tau = 0, 1/(2N), ..., 1``,
    shapes ``(2 N + 1, 12)`` and ``(2 N + 1, 4)``, and the final time.

    ``"line"``: the straight line from ``x0`` to the terminal state ``(0, ..., psi0, 0, 0, 0)``,
    with ``u = u_d``. ``"yaw+D"`` / ``"yaw-D"`` (``D`` in rad, e.g. ``"yaw-1.5"``): the same with
    ``psi(tau) = psi0 + D (1 - cos(pi tau)) / 2`` and the yaw rate r consistent with it (zero at
    both ends), which leads IPOPT towards extremals that turn in yaw one way or the other.
    """
    x0 = np.asarray(x0, dtype=float).reshape(N_STATE)
    m, g = float(params[0]), float(params[1])
    tau = np.linspace(0.0, 1.0, 2 * n_intervals + 1)
    xf = np.zeros(N_STATE)
    xf[8] = x0[8]
    x = x0 + tau[:, None] * (xf - x0)
    if guess != "line":
        if not guess.startswith("yaw"):
            raise ValueError(f"unknown guess {guess!r}: 'line' or 'yaw+D' / 'yaw-D'")
        delta = float(guess[3:])
        x[:, 8] = x0[8] + delta * 0.5 * (1.0 - np.cos(np.pi * tau))
        x[:, 11] = delta * 0.5 * np.pi * np.sin(np.pi * tau) / tf_guess
    u = np.tile([m * g, 0.0, 0.0, 0.0], (tau.size, 1))
    return x, u, float(tf_guess)


def solve_direct(
    x0,
    tf_guess: float,
    n_intervals: int = 100,
    guess: str = "line",
    params=DEFAULT_PARAMS,
    tf_bounds: tuple[float, float] = (1.0, 60.0),
    theta_max: float | None = 1.45,
) -> DirectResult:
    """Solve the free-final-time landing problem from one state by Hermite-Simpson + IPOPT.

    **Arguments:**

    - `x0`: the initial state, shape ``(12,)``; `tf_guess`: the initial guess of ``t_f``.
    - `n_intervals`: mesh intervals ``N``; `guess`: see :func:`initial_guess`.
    - `tf_bounds`: bounds of ``t_f``; `theta_max`: bound on ``|theta|`` (``None``: none), which
      keeps IPOPT off the model's singularity at ``pi / 2``. The cheap optima seen so far stay
      below 0.8; IPOPT can still converge onto the bound from a poor guess (a costlier point,
      flagged by `theta_bound_active`).

    **Returns:** a :class:`DirectResult`.
    """
    nlp = _build(int(n_intervals), tuple(float(c) for c in params), tuple(tf_bounds), theta_max)
    opti = nlp.opti
    x_guess, u_guess, tf0 = initial_guess(x0, tf_guess, n_intervals, guess, params)
    opti.set_value(nlp.x0, np.asarray(x0, dtype=float).reshape(N_STATE))
    opti.set_initial(nlp.X, x_guess[::2].T)
    opti.set_initial(nlp.U, u_guess[::2].T)
    opti.set_initial(nlp.Xm, x_guess[1::2].T)
    opti.set_initial(nlp.Um, u_guess[1::2].T)
    opti.set_initial(nlp.tf, tf0)
    start = time.perf_counter()
    sol = opti.solve_limited()  # returns (not raises) on failure; values are the last iterate
    wall = time.perf_counter() - start
    stats = opti.stats()
    status = str(stats.get("return_status", "unknown"))

    def value(v):
        return np.asarray(sol.value(v), dtype=float)

    x, x_mid = value(nlp.X).T, value(nlp.Xm).T
    theta_peak = max(np.max(np.abs(x[:, 7])), np.max(np.abs(x_mid[:, 7])))
    return DirectResult(
        success=status == "Solve_Succeeded",
        status=status,
        cost=float(value(nlp.cost)),
        tf=float(value(nlp.tf)),
        tau=np.linspace(0.0, 1.0, n_intervals + 1),
        x=x,
        u=value(nlp.U).T,
        x_mid=x_mid,
        u_mid=value(nlp.Um).T,
        wall_time=wall,
        iterations=int(stats.get("iter_count", -1)),
        guess=guess,
        theta_bound_active=theta_max is not None and theta_peak > theta_max - 1e-4,
    )


def best_direct(
    x0, tf_guess: float, guesses=DEFAULT_GUESSES, n_intervals: int = 100,
    tie_rtol: float = 1e-9, **kwargs
) -> BestDirect:
    """Solve from each guess in `guesses` (names as in :func:`initial_guess`) and return a
    :class:`BestDirect`: the cheapest successful attempt (the first guess among those within
    `tie_rtol` of the lowest cost) and all the attempts. Attempts that end on the ``|theta|``
    bound are not candidates. `kwargs` go to :func:`solve_direct`."""
    attempts = tuple(solve_direct(x0, tf_guess, n_intervals, g, **kwargs) for g in guesses)
    ok = [a for a in attempts if a.success and not a.theta_bound_active]
    if not ok:
        return BestDirect(None, attempts)
    # Guesses that reach the same optimum differ in cost by round-off only: credit the first.
    lowest = min(a.cost for a in ok)
    best = next(a for a in ok if a.cost <= lowest * (1.0 + tie_rtol))
    return BestDirect(best, attempts)


def dynamics_mismatch(n: int = 100, seed: int = 0, params=DEFAULT_PARAMS) -> float:
    """Return the largest absolute difference between the CasADi dynamics and running cost and
    those of ``landing_jax.models.Quadrotor()`` (float64: enable it with
    ``jax.config.update("jax_enable_x64", True)``; in float32 the mismatch is round-off, about
    1e-6, and this warns) at `n` random states and controls (``|phi|, |theta| < 1.2``), a float."""
    import warnings

    import jax

    from landing_jax.models import Quadrotor

    if not jax.config.jax_enable_x64:
        warnings.warn("dynamics_mismatch runs in float32 because JAX's x64 mode is off; enable it with "
                      'jax.config.update("jax_enable_x64", True)', UserWarning, stacklevel=2)

    rng = np.random.default_rng(seed)
    scale = np.array([10, 10, 50, 2, 2, 2, 1.2, 1.2, np.pi, 1, 1, 1], dtype=float)
    x = rng.uniform(-1.0, 1.0, (n, N_STATE)) * scale
    u = np.array([params[0] * params[1], 0, 0, 0]) + rng.uniform(-5.0, 5.0, (n, N_CONTROL))
    model = Quadrotor()
    f_jax = np.asarray(jax.vmap(model.dynamics)(x, u))
    L_jax = np.asarray(jax.vmap(model.running_cost)(x, u))
    f, L = model_functions(tuple(float(c) for c in params))
    f_ca = np.asarray(f.map(n)(x.T, u.T)).T
    L_ca = np.asarray(L.map(n)(x.T, u.T)).ravel()
    return float(max(np.max(np.abs(f_ca - f_jax)), np.max(np.abs(L_ca - L_jax))))
