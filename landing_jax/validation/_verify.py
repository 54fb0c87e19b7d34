"""Independent verification of returned solutions by re-integration with diffrax.

The collocation solution is cut into S segments; on each, the state-costate system with
u = u*(x, lambda) is integrated at tight tolerance (Dopri8) from the solution's value at the
segment start, together with the running cost, and compared with the solution at the segment
end. A small defect on every segment (multiple shooting) proves an exact extremal lies near the
returned one, which a single open-loop rollout over [0, t_f] cannot (it amplifies 1e-5 errors
into metres). Boundary conditions, transversality and H(t_f) = 0 are checked on the returned
values, and the cost is recomputed from the integrated running cost.

diffrax is imported where a solution is verified, not with the package: `import landing_jax`
(every new process that solves) need not pay for it.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._batching import bucket_size, pad_rows
from ..models import Quadrotor
from ..ocp import PontryaginSystem


class Verification(eqx.Module):
    """Per-path results of `verify` (B,). NaN where the solution is a failed row.

    - `defect`: max over segments of |x_integrated - x_returned| at the segment ends (state units).
    - `costate_defect`: the same for lambda (checked relative to 1 + max |lambda|).
    - `landing_error`: |g(x(t_f))|, the distance of the returned end state to the terminal set.
    - `initial_error`: |x(0) - x0|; `transversality`: |N^T lambda(t_f)|; `hamiltonian`: |H(t_f)|.
    - `cost_rel_gap`: |cost_integrated - cost| / cost.
    - `passed`: success and all of the above within the thresholds given to `verify`.
    """

    defect: Float[Array, " B"]
    costate_defect: Float[Array, " B"]
    landing_error: Float[Array, " B"]
    initial_error: Float[Array, " B"]
    transversality: Float[Array, " B"]
    hamiltonian: Float[Array, " B"]
    cost_rel_gap: Float[Array, " B"]
    passed: Bool[Array, " B"]


def _segment(pmp: PontryaginSystem, model, y0, length, rtol, atol):
    """Integrate (y, cost) over [0, length] from y0; return (y(length), cost)."""
    import diffrax

    def field(t, state, args):
        y = state[:-1]
        x, lam = y[:12], y[12:]
        u = pmp.optimal_control(x, lam)
        return jnp.concatenate([pmp.canonical_rhs(y), model.running_cost(x, u)[None]])

    state0 = jnp.concatenate([y0, jnp.zeros(1, y0.dtype)])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), diffrax.Dopri8(), 0.0, length, None, state0,
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=4096, throw=False,
    )
    end = sol.ys[-1]
    ok = sol.result == diffrax.RESULTS.successful
    return jnp.where(ok, end[:-1], jnp.nan), jnp.where(ok, end[-1], jnp.nan)


@eqx.filter_jit
def _verify(model, t, x, lam, x0, cost, success, n_segments, rtol, atol, thresholds):
    pmp = PontryaginSystem(model)
    y = jnp.concatenate([x, lam], axis=-1)  # (B, M, 24)
    m = y.shape[1]
    stride = max(1, (m - 1) // n_segments)
    starts = jnp.arange(0, m - 1, stride)
    ends = jnp.minimum(starts + stride, m - 1)
    y_start, y_end = y[:, starts], y[:, ends]
    lengths = t[:, ends] - t[:, starts]
    integrate = jax.vmap(jax.vmap(lambda y0, h: _segment(pmp, model, y0, h, rtol, atol)))
    y_int, seg_cost = integrate(y_start, lengths)
    defect = jnp.max(jnp.abs(y_int[..., :12] - y_end[..., :12]), axis=(1, 2))
    costate_defect = jnp.max(jnp.abs(y_int[..., 12:] - y_end[..., 12:]), axis=(1, 2))
    x_end, lam_end = x[:, -1], lam[:, -1]
    landing = jnp.linalg.norm(jax.vmap(model.terminal_constraint)(x_end), axis=-1)
    initial = jnp.linalg.norm(x[:, 0] - x0, axis=-1)
    trans = jnp.linalg.norm(jax.vmap(pmp.transversality)(x_end, lam_end), axis=-1)
    ham = jnp.abs(jax.vmap(pmp.optimal_hamiltonian)(x_end, lam_end))
    gap = jnp.abs(jnp.sum(seg_cost, axis=1) - cost) / jnp.abs(cost)
    max_defect, max_landing, max_gap = thresholds
    lam_scale = 1.0 + jnp.max(jnp.abs(lam), axis=(1, 2))
    passed = success & (defect < max_defect) & (landing < max_landing) & (gap < max_gap)
    passed = passed & (costate_defect / lam_scale < max_defect)
    passed = passed & (initial < max_landing) & (trans < max_landing) & (ham < 1e-4)
    nan = lambda a: jnp.where(success, a, jnp.nan)
    return Verification(nan(defect), nan(costate_defect), nan(landing), nan(initial), nan(trans),
                        nan(ham), nan(gap), passed)


def verify(solution, model: Quadrotor | None = None, *, n_segments: int = 33, rtol: float = 1e-10,
           atol: float = 1e-10, max_defect: float = 1e-4, max_landing_error: float = 1e-6,
           max_cost_gap: float = 1e-4) -> Verification:
    """Verify each path of a `LandingSolution` independently; returns a `Verification` (B,).

    Segments join every `(M - 1) // n_segments`-th sample of the returned trajectories.
    """
    model = Quadrotor() if model is None else model
    success = jnp.asarray(solution.success)
    clean = lambda a: jnp.where(
        success.reshape(success.shape + (1,) * (jnp.ndim(a) - 1)), jnp.asarray(a), 0.0
    )
    t, x, lam = clean(solution.t), clean(solution.x), clean(solution.lam)
    # Failed rows get a harmless one-second zero path so that nothing non-finite is integrated.
    t = jnp.where(success[:, None], t, jnp.linspace(0.0, 1.0, t.shape[1])[None])
    # Padded to `solve`'s batch buckets, so that small batches share compiled programs.
    batch = success.shape[0]
    rows = pad_rows((t, x, lam, jnp.asarray(solution.x0), clean(solution.cost), success),
                    bucket_size(batch))
    check = _verify(model, *rows, n_segments, rtol, atol, (max_defect, max_landing_error, max_cost_gap))
    return jax.tree.map(lambda a: a[:batch], check)
