"""Generate the NumPy canonical system of the quadrotor landing problem with SymPy.

The script derives, from the dynamics ``f(x, u)`` and the running cost ``L(x, u)`` alone,

* the optimal control ``u* = argmin_u H`` (from ``dH/du = 0``),
* the canonical right-hand side ``F(y) = (dH/dlam, -dH/dx)`` at ``u = u*``, ``y = (x, lam)``,
* its Jacobian ``dF/dy`` (24 x 24),
* the Hamiltonian ``H(x, lam, u*)`` and the running cost ``L(x, u*)``,

applies common-subexpression elimination and writes plain, vectorised NumPy functions to
``landing_jax/baselines/_quadrotor_numpy.py``. The generated module is committed, so the project
does not need SymPy at run time. Regenerate with::

    python3 tools/generate_numpy_quadrotor.py
"""

from __future__ import annotations

import argparse
from pathlib import Path

import sympy as sp
from sympy.printing.numpy import NumPyPrinter

STATE_NAMES = ("px", "py", "pz", "vx", "vy", "vz", "phi", "theta", "psi", "wx", "wy", "wz")
COSTATE_NAMES = tuple("l_" + name for name in STATE_NAMES)
PARAM_NAMES = ("m", "g", "Jx", "Jy", "Jz")
DEFAULT_OUTPUT = (
    Path(__file__).resolve().parents[1] / "landing_jax" / "baselines" / "_quadrotor_numpy.py"
)


def derive():
    """Return the symbols and the symbolic expressions of the canonical system."""
    x = sp.Matrix(sp.symbols(STATE_NAMES, real=True))
    lam = sp.Matrix(sp.symbols(COSTATE_NAMES, real=True))
    params = sp.symbols(PARAM_NAMES, positive=True)
    m, g, Jx, Jy, Jz = params
    u = sp.Matrix(sp.symbols("T tau_x tau_y tau_z", real=True))

    v, eta, w = x[3:6, 0], x[6:9, 0], x[9:12, 0]
    phi, theta, psi = eta
    wp, wq, wr = w
    sph, cph = sp.sin(phi), sp.cos(phi)
    sth, cth = sp.sin(theta), sp.cos(theta)
    sps, cps = sp.sin(psi), sp.cos(psi)

    R = sp.Matrix(
        [
            [cth * cps, cth * sps, -sth],
            [sth * cps * sph - sps * cph, sth * sps * sph + cps * cph, cth * sph],
            [sth * cps * cph + sps * sph, sth * sps * cph - cps * sph, cth * cph],
        ]
    )
    # tan and sec written through sin / cos, so that every derivative stays in sin / cos.
    K = sp.Matrix(
        [
            [1, sph * sth / cth, cph * sth / cth],
            [0, cph, -sph],
            [0, sph / cth, cph / cth],
        ]
    )
    S = sp.Matrix([[0, wr, -wq], [-wr, 0, wp], [wq, -wp, 0]])
    J = sp.diag(Jx, Jy, Jz)
    Jinv = J.inv()
    gravity = sp.Matrix([0, 0, g])
    thrust = sp.Matrix([0, 0, u[0] / m])
    torque = sp.Matrix(u[1:4])

    f = sp.Matrix.vstack(
        R.T * v,
        S * v - R * gravity + thrust,
        K * w,
        Jinv * S * J * w + Jinv * torque,
    )
    u_d = sp.Matrix([m * g, 0, 0, 0])
    L = 1 + ((u - u_d).T * (u - u_d))[0, 0]
    H = L + (lam.T * f)[0, 0]

    # H is strictly convex and quadratic in u: u* is the unique root of dH/du = 0.
    u_star_sol = sp.solve(list(H.diff(uu) for uu in u), list(u), dict=True)
    assert len(u_star_sol) == 1
    u_star = sp.Matrix([sp.simplify(u_star_sol[0][uu]) for uu in u])
    at_u_star = dict(zip(u, u_star))

    x_dot = sp.Matrix([H.diff(li) for li in lam]).subs(at_u_star)
    lam_dot = sp.Matrix([-H.diff(xi) for xi in x]).subs(at_u_star)
    F = sp.Matrix.vstack(x_dot, lam_dot)
    y = sp.Matrix.vstack(x, lam)
    dF = F.jacobian(y)

    return {
        "x": x,
        "lam": lam,
        "params": params,
        "eta": (phi, theta, psi),
        "f": f,
        "u": u,
        "u_star": u_star,
        "F": F,
        "dF": dF,
        "H": H.subs(at_u_star),
        "L": L.subs(at_u_star),
    }


def _trig_symbols(eta):
    """Map sin / cos of the Euler angles to plain symbols (computed once in the generated code)."""
    mapping, preamble = {}, []
    for angle in eta:
        s = sp.Symbol(f"s_{angle.name}", real=True)
        c = sp.Symbol(f"c_{angle.name}", real=True)
        mapping[sp.sin(angle)] = s
        mapping[sp.cos(angle)] = c
        preamble.append((s, f"np.sin({angle.name})"))
        preamble.append((c, f"np.cos({angle.name})"))
    return mapping, preamble


def _emit_function(name, doc, exprs, out_shape, trig_map, trig_preamble, needed_angles=True):
    """Emit one vectorised function: CSE over ``exprs``, then fill an output array.

    ``exprs`` is a list of ``(index, expression)``; indices not listed are zero.
    """
    printer = NumPyPrinter({"fully_qualified_modules": False})
    indices = [idx for idx, _ in exprs]
    bodies = [sp.sympify(e).subs(trig_map) for _, e in exprs]
    for body in bodies:
        leftover = body.atoms(sp.Function)
        assert not leftover, f"{name}: functions left after trig substitution: {leftover}"
    replacements, reduced = sp.cse(bodies, symbols=sp.numbered_symbols("t"), order="none")
    used = set()
    for _, sub in replacements:
        used |= sub.free_symbols
    for r in reduced:
        used |= r.free_symbols

    lines = [f"def {name}(y, params):", f'    """{doc}"""']
    lines.append("    m, g, Jx, Jy, Jz = (float(c) for c in params)")
    state_line = ", ".join(STATE_NAMES)
    costate_line = ", ".join(COSTATE_NAMES)
    lines.append(f"    {state_line} = y[0:12]")
    lines.append(f"    {costate_line} = y[12:24]")
    for sym, code in trig_preamble:
        if sym in used or any(sym in sub.free_symbols for _, sub in replacements):
            lines.append(f"    {sym.name} = {code}")
    for sym, sub in replacements:
        lines.append(f"    {sym.name} = {printer.doprint(sub)}")
    shape = ", ".join(str(s) for s in out_shape)
    if len(out_shape) == 0:
        (expr,) = reduced
        lines.append(f"    return {printer.doprint(expr)} + np.zeros(y.shape[1:])")
    else:
        alloc = "np.zeros" if len(indices) < _numel(out_shape) else "np.empty"
        lines.append(f"    out = {alloc}(({shape},) + y.shape[1:])")
        for idx, expr in zip(indices, reduced):
            key = ", ".join(str(i) for i in idx)
            lines.append(f"    out[{key}] = {printer.doprint(expr)}")
        lines.append("    return out")
    return "\n".join(lines) + "\n"


def _numel(shape):
    n = 1
    for s in shape:
        n *= s
    return n


HEADER = '''# ruff: noqa: E501
# fmt: off
"""Quadrotor landing problem: canonical system in plain NumPy.

GENERATED by ``tools/generate_numpy_quadrotor.py`` with SymPy -- do not edit by hand.

Layout: ``y = (x, lam)`` with ``x = (p (3), v_b (3), eta = (phi, theta, psi), w_b (3))`` and ``lam``
its costate; ``params = (m, g, Jx, Jy, Jz)``. Every function is vectorised over the trailing axes
of ``y`` (shape ``(24, ...)``), as ``scipy.integrate.solve_bvp`` wants (``(24, M)``).
Time is the original (unscaled) time.
"""

import numpy as np

__all__ = [
    "canonical_rhs",
    "canonical_jacobian",
    "hamiltonian",
    "running_cost",
    "optimal_control",
]
'''


def generate() -> str:
    """Return the source code of the generated module."""
    d = derive()
    trig_map, trig_preamble = _trig_symbols(d["eta"])
    F, dF = d["F"], d["dF"]

    rhs = [((i,), F[i]) for i in range(24)]
    jac = [((i, j), dF[i, j]) for i in range(24) for j in range(24) if dF[i, j] != 0]
    control = [((i,), d["u_star"][i]) for i in range(4)]

    parts = [HEADER]
    parts.append(
        _emit_function(
            "canonical_rhs",
            "Canonical system F(y) = (dH/dlam, -dH/dx) at u = u*; (24, ...) -> (24, ...).",
            rhs,
            (24,),
            trig_map,
            trig_preamble,
        )
    )
    parts.append(
        _emit_function(
            "canonical_jacobian",
            "Jacobian dF/dy of the canonical system; (24, ...) -> (24, 24, ...).",
            jac,
            (24, 24),
            trig_map,
            trig_preamble,
        )
    )
    parts.append(
        _emit_function(
            "hamiltonian",
            "Hamiltonian H(x, lam, u*) = L + lam . f; (24, ...) -> (...).",
            [((), d["H"])],
            (),
            trig_map,
            trig_preamble,
        )
    )
    parts.append(
        _emit_function(
            "running_cost",
            "Running cost L(x, u*) = 1 + |u* - u_d|^2; (24, ...) -> (...).",
            [((), d["L"])],
            (),
            trig_map,
            trig_preamble,
        )
    )
    parts.append(
        _emit_function(
            "optimal_control",
            "Optimal control u* = (T, tau_x, tau_y, tau_z) = argmin_u H; (24, ...) -> (4, ...).",
            control,
            (4,),
            trig_map,
            trig_preamble,
        )
    )
    return "\n\n".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()
    source = generate()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(source)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
