"""The quadrotor landing problem solved with ``scipy.integrate.solve_bvp``: the SciPy baseline.

This is the indirect method of the paper (Pontryagin's minimum principle, sections 2.2-3) as a
competent SciPy user writes it: a vectorised NumPy right-hand side, analytic Jacobians of the
ODE and of the boundary conditions, and time scaled to ``tau = t / t_f`` in ``[0, 1]``. It serves
as a test oracle and as the fair baseline of the benchmarks; it never calls JAX.

Column layout: ``y = (x, lam)`` in ``R^24`` with ``x = (p, v_b, eta, w_b)`` and ``lam`` its costate.

Boundary conditions, in this order:

* ``x(0) = x0`` (12),
* at ``tau = 1``: ``p, v_b`` (6), ``phi, theta`` (2), ``w_b`` (3), ``lam_psi`` (1) vanish (12),
* free final time only: ``H(1) = 0``, or ``t_f H(1) = 0`` with ``free_time_condition="scaled"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy.integrate import solve_bvp

from ._quadrotor_numpy import (
    canonical_jacobian,
    canonical_rhs,
    hamiltonian,
    optimal_control,
    running_cost,
)

__all__ = [
    "DEFAULT_PARAMS",
    "BVPResult",
    "MarchingResult",
    "solve_fixed_time",
    "solve_free_time",
    "space_marching",
    "cost",
    "canonical_rhs",
    "canonical_jacobian",
    "hamiltonian",
    "running_cost",
    "optimal_control",
]

#: ``(m, g, Jx, Jy, Jz)`` of the paper (after Madani and Benallegue, 2006).
DEFAULT_PARAMS = (2.0, 9.81, 1.2416, 1.2416, 2.4832)

N_STATE = 12
N = 2 * N_STATE
#: Components of ``y`` that vanish at ``tau = 1``: p, v_b, phi, theta, w_b, lam_psi.
TERMINAL_INDICES = np.array([0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11, N_STATE + 8])

FreeTimeCondition = Literal["hamiltonian", "scaled"]


@dataclass(frozen=True)
class BVPResult:
    """Outcome of one ``solve_bvp`` call.

    **Fields:**

    - `success`: ``status == 0``.
    - `status`, `message`, `niter`: as reported by ``solve_bvp``.
    - `sol`: the ``solve_bvp`` result object (``sol.sol`` is the C1 cubic interpolant in tau).
    - `tau`: the final mesh, shape ``(M,)``.
    - `y`: ``(x, lam)`` on the mesh, shape ``(24, M)``.
    - `tf`: the final time (given, or solved for).
    - `cost`: ``tf * int_0^1 L dtau`` by Simpson's rule on the mesh intervals.
    """

    success: bool
    status: int
    message: str
    sol: Any
    tau: np.ndarray
    y: np.ndarray
    tf: float
    cost: float
    niter: int

    @property
    def x(self) -> np.ndarray:
        """State on the mesh, shape ``(12, M)``."""
        return self.y[:N_STATE]

    @property
    def lam(self) -> np.ndarray:
        """Costate on the mesh, shape ``(12, M)``."""
        return self.y[N_STATE:]


@dataclass(frozen=True)
class MarchingResult:
    """Outcome of :func:`space_marching`.

    **Fields:**

    - `result`: the free-time result when the march reached it, else the failing fixed-time
      result (``None`` only if nothing was solved).
    - `fixed`: the last successful fixed-time result (``None`` if the first step failed).
    - `n_solves`: number of ``solve_bvp`` calls made.
    - `failure`: ``None`` on success, else which stage failed and why.
    - `failed_step`: the marching step ``k`` (``1..K``) that failed, ``K + 1`` for the free-time
      solve, ``None`` on success.
    """

    result: BVPResult | None
    fixed: BVPResult | None
    n_solves: int
    failure: str | None
    failed_step: int | None

    @property
    def success(self) -> bool:
        """Whether the whole algorithm (every fixed-time step and the free-time solve) succeeded."""
        return self.failure is None


def cost(tau: np.ndarray, y: np.ndarray, tf: float, sol=None, params=DEFAULT_PARAMS) -> float:
    """Cost ``tf * int_0^1 L(x, u*) dtau`` of a path, by composite Simpson's rule.

    **Arguments:**

    - `tau`: mesh, shape ``(M,)``; `y`: values on it, shape ``(24, M)``; `tf`: final time.
    - `sol`: interpolant ``sol(tau) -> (24, ...)`` giving the interval midpoints; if ``None``,
      Simpson's rule is applied on pairs of intervals (``M`` odd and a uniform mesh expected).

    **Returns:** the cost, a float.
    """
    tau = np.asarray(tau, dtype=float)
    L = running_cost(np.asarray(y, dtype=float), params)
    if sol is not None:
        h = np.diff(tau)
        L_mid = running_cost(sol(tau[:-1] + 0.5 * h), params)
        integral = np.sum(h / 6.0 * (L[:-1] + 4.0 * L_mid + L[1:]))
    else:
        from scipy.integrate import simpson

        integral = simpson(L, x=tau)
    return float(tf * integral)


def _terminal_rows(n_rows: int) -> np.ndarray:
    """``d(bc)/d(yb)`` of the fixed-time boundary conditions, shape ``(n_rows, 24)``."""
    dyb = np.zeros((n_rows, N))
    dyb[N_STATE + np.arange(N_STATE), TERMINAL_INDICES] = 1.0
    return dyb


def _initial_rows(n_rows: int) -> np.ndarray:
    """``d(bc)/d(ya)`` of the boundary conditions, shape ``(n_rows, 24)``."""
    dya = np.zeros((n_rows, N))
    dya[:N_STATE, :N_STATE] = np.eye(N_STATE)
    return dya


def _hamiltonian_gradient(y: np.ndarray, params) -> np.ndarray:
    """``dH/dy`` at ``u = u*`` (envelope theorem: ``dH/du* = 0``) ``= (-lam', x')``."""
    F = canonical_rhs(y, params)
    return np.concatenate([-F[N_STATE:], F[:N_STATE]])


def _result(sol, tf: float, params) -> BVPResult:
    with np.errstate(all="ignore"):  # a diverged solve may hold huge values
        path_cost = cost(sol.x, sol.y, tf, sol=sol.sol, params=params)
    return BVPResult(
        success=bool(sol.status == 0),
        status=int(sol.status),
        message=str(sol.message),
        sol=sol,
        tau=sol.x,
        y=sol.y,
        tf=float(tf),
        cost=path_cost,
        niter=int(sol.niter),
    )


def _check_guess(x0, tau, y_guess):
    x0 = np.asarray(x0, dtype=float).reshape(N_STATE)
    tau = np.asarray(tau, dtype=float)
    y_guess = np.asarray(y_guess, dtype=float)
    if y_guess.shape != (N, tau.shape[0]):
        raise ValueError(f"y_guess must have shape (24, {tau.shape[0]}), got {y_guess.shape}")
    return x0, tau, y_guess


def solve_fixed_time(
    x0,
    tf: float,
    tau,
    y_guess,
    tol: float = 1e-3,
    max_nodes: int = 1000,
    params=DEFAULT_PARAMS,
) -> BVPResult:
    """Solve the fixed-final-time TPBVP (24 ODEs, 24 boundary conditions) with ``solve_bvp``.

    **Arguments:**

    - `x0`: initial state, shape ``(12,)``.
    - `tf`: the final time.
    - `tau`: initial mesh on ``[0, 1]``, shape ``(M,)``; `y_guess`: guess on it, ``(24, M)``.
    - `tol`: ``solve_bvp``'s ``tol`` and ``bc_tol``; `max_nodes`: its node limit.
    - `params`: ``(m, g, Jx, Jy, Jz)``.

    **Returns:** a :class:`BVPResult` (``tf`` as given).
    """
    x0, tau, y_guess = _check_guess(x0, tau, y_guess)
    tf = float(tf)
    dya = _initial_rows(N)
    dyb = _terminal_rows(N)

    def fun(_, y):
        return tf * canonical_rhs(y, params)

    def fun_jac(_, y):
        return tf * canonical_jacobian(y, params)

    def bc(ya, yb):
        return np.concatenate([ya[:N_STATE] - x0, yb[TERMINAL_INDICES]])

    def bc_jac(ya, yb):
        return dya, dyb

    sol = solve_bvp(
        fun,
        bc,
        tau,
        y_guess,
        fun_jac=fun_jac,
        bc_jac=bc_jac,
        tol=tol,
        bc_tol=tol,
        max_nodes=max_nodes,
    )
    return _result(sol, tf, params)


def solve_free_time(
    x0,
    tf_guess: float,
    tau,
    y_guess,
    tol: float = 1e-3,
    free_time_condition: FreeTimeCondition = "hamiltonian",
    max_nodes: int = 1000,
    params=DEFAULT_PARAMS,
) -> BVPResult:
    """Solve the free-final-time TPBVP (unknown parameter ``t_f``) with ``solve_bvp``.

    **Arguments:**

    - `x0`: initial state, shape ``(12,)``; `tf_guess`: initial guess of ``t_f``.
    - `tau`: initial mesh on ``[0, 1]``, shape ``(M,)``; `y_guess`: guess on it, ``(24, M)``.
    - `tol`: ``solve_bvp``'s ``tol`` and ``bc_tol``; `max_nodes`: its node limit.
    - `free_time_condition`: ``"hamiltonian"`` for ``H(1) = 0``, ``"scaled"`` for
      ``t_f H(1) = 0`` (the time-scaled Hamiltonian; same roots for ``t_f > 0``, but it does not
      vanish identically in ``t_f`` at the zero guess).
    - `params`: ``(m, g, Jx, Jy, Jz)``.

    **Returns:** a :class:`BVPResult` with the solved ``tf`` (``success`` does not check
    ``tf > 0``).
    """
    if free_time_condition not in ("hamiltonian", "scaled"):
        raise ValueError(f"unknown free_time_condition {free_time_condition!r}")
    scaled = free_time_condition == "scaled"
    x0, tau, y_guess = _check_guess(x0, tau, y_guess)
    dya = _initial_rows(N + 1)
    dyb_fixed = _terminal_rows(N + 1)

    def fun(_, y, p):
        return p[0] * canonical_rhs(y, params)

    def fun_jac(_, y, p):
        return p[0] * canonical_jacobian(y, params), canonical_rhs(y, params)[:, None, :]

    def bc(ya, yb, p):
        H1 = hamiltonian(yb, params)
        last = p[0] * H1 if scaled else H1
        return np.concatenate([ya[:N_STATE] - x0, yb[TERMINAL_INDICES], [last]])

    def bc_jac(ya, yb, p):
        dyb = dyb_fixed.copy()
        grad = _hamiltonian_gradient(yb, params)
        dp = np.zeros((N + 1, 1))
        if scaled:
            dyb[N] = p[0] * grad
            dp[N, 0] = hamiltonian(yb, params)
        else:
            dyb[N] = grad
        return dya, dyb, dp

    sol = solve_bvp(
        fun,
        bc,
        tau,
        y_guess,
        p=[float(tf_guess)],
        fun_jac=fun_jac,
        bc_jac=bc_jac,
        tol=tol,
        bc_tol=tol,
        max_nodes=max_nodes,
    )
    return _result(sol, sol.p[0], params)


def space_marching(
    x0,
    tf_guess: float = 24.0,
    K: int = 60,
    tol: float = 1e-3,
    nodes: int = 101,
    free_time_condition: FreeTimeCondition = "scaled",
    max_nodes: int = 1000,
    params=DEFAULT_PARAMS,
) -> MarchingResult:
    """The paper's Algorithm 3: fixed-time solves marched along a segment, then the free-time solve.

    The initial states ``x0^k = (k / K) x0``, ``k = 1..K``, are solved in turn at ``t_f =
    tf_guess``, each warm-started from the previous solution (the first from the zero path on a
    uniform mesh of ``nodes`` nodes); the free-time problem is then solved from the last one.

    **Arguments:**

    - `x0`: initial state, shape ``(12,)``; `tf_guess`: the fixed final time and the ``t_f``
      guess of the free-time solve; `K`: number of marching steps.
    - `tol`, `max_nodes`, `params`: passed to every solve; `nodes`: size of the first mesh.
    - `free_time_condition`: see :func:`solve_free_time` (``"scaled"`` by default).

    **Returns:** a :class:`MarchingResult`. A free-time solve converging to ``t_f <= 0`` counts as
    a failure.
    """
    x0 = np.asarray(x0, dtype=float).reshape(N_STATE)
    tau = np.linspace(0.0, 1.0, nodes)
    y = np.zeros((N, nodes))
    fixed = None
    n_solves = 0
    for k in range(1, K + 1):
        res = solve_fixed_time(
            k / K * x0, tf_guess, tau, y, tol=tol, max_nodes=max_nodes, params=params
        )
        n_solves += 1
        if not res.success:
            failure = f"fixed-time step {k}/{K} failed: {res.message}"
            return MarchingResult(res, fixed, n_solves, failure, k)
        fixed = res
        tau, y = res.tau, res.y

    res = solve_free_time(
        x0,
        tf_guess,
        tau,
        y,
        tol=tol,
        free_time_condition=free_time_condition,
        max_nodes=max_nodes,
        params=params,
    )
    n_solves += 1
    failure = None
    if not res.success:
        failure = f"free-time solve failed: {res.message}"
    elif not res.tf > 0.0:
        failure = f"free-time solve converged to a non-positive final time {res.tf:.6g}"
    return MarchingResult(res, fixed, n_solves, failure, None if failure is None else K + 1)
