"""Trust-region primitives for HATRPO and MACPO (SPEC §4): KL, conjugate gradient, Fisher-vector
product, the natural-gradient step and the backtracking line search.

Everything here is a pure, jittable JAX function. Parameters are handled as one flat vector
(`jax.flatten_util.ravel_pytree`), so the solvers do not care about the network's structure.

The step solves the TRPO sub-problem on the linearised objective and quadratic KL:

    max_x  g' x   s.t.  (1/2) x' H x <= delta,

where g is the gradient of the surrogate objective and H the Fisher matrix (the Hessian of the
mean KL at the old parameters). Its solution is x = sqrt(2 delta / (g' H^-1 g)) H^-1 g, with
H^-1 g found by conjugate gradient from Fisher-vector products alone; the expected improvement
of the linear model is g' x. The line search then shrinks x until the true KL bound and a
positive true improvement both hold, or gives up and keeps the old parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from tasrp.algos.distributions import kl_divergence as diag_gaussian_kl
from tasrp.config import TrustRegionConfig

Array = jax.Array
FlatFn = Callable[[Array], Array]

# Guards divisions by quadratic forms that are exactly zero when a gradient vanishes.
_TINY = 1e-12


def mean_diag_gaussian_kl(
    mean_old: Array, log_std_old: Array, mean_new: Array, log_std_new: Array
) -> Array:
    """Batch mean of KL(pi_old || pi_new) (a scalar).

    `diag_gaussian_kl` is `distributions.kl_divergence` (the one implementation), re-exported
    here: means `[..., act]`, log-stds `[..., act]` or `[act]`, per-sample KL summed over `act`.
    """
    return jnp.mean(diag_gaussian_kl(mean_old, log_std_old, mean_new, log_std_new))


def policy_mean_kl_fn(
    policy_fn: Callable[[Any, Array], tuple[Array, Array]], old_params: Any, obs: Array
) -> Callable[[Any], Array]:
    """The mean KL from the fixed old policy to the policy at `params`, as a function of params.

    `policy_fn(params, obs) -> (mean [..., act], log_std [..., act] or [act])`. The old policy's
    outputs on `obs` (`[..., obs_dim]`) are computed once and held under `stop_gradient`, so the
    returned function is zero with zero gradient at `old_params` and its Hessian there is the
    Fisher matrix.
    """
    mean_old, log_std_old = jax.lax.stop_gradient(policy_fn(old_params, obs))

    def mean_kl(params: Any) -> Array:
        mean_new, log_std_new = policy_fn(params, obs)
        return mean_diag_gaussian_kl(mean_old, log_std_old, mean_new, log_std_new)

    return mean_kl


class _CgState(NamedTuple):
    x: Array
    residual: Array
    direction: Array
    residual_sq: Array


def conjugate_gradient(
    matvec: FlatFn, b: Array, iterations: int = 10, residual_tol: float = 1e-10
) -> Array:
    """Approximately solve A x = b for symmetric positive-definite A given only `matvec(v) = A v`.

    `b` is `[n]`. Runs exactly `iterations` steps under `lax.fori_loop` (a fixed cost, as
    jit needs); once the squared residual norm r'r drops below `residual_tol` the iterate is
    frozen, so an early exact solve (or b = 0) never divides 0 by 0. Starts from x = 0.
    """
    def body(_: int, state: _CgState) -> _CgState:
        done = state.residual_sq < residual_tol
        a_direction = matvec(state.direction)
        curvature = jnp.dot(state.direction, a_direction)
        alpha = jnp.where(done, 0.0, state.residual_sq / jnp.where(done, 1.0, curvature))
        x = state.x + alpha * state.direction
        residual = state.residual - alpha * a_direction
        residual_sq = jnp.dot(residual, residual)
        beta = jnp.where(done, 0.0, residual_sq / jnp.where(done, 1.0, state.residual_sq))
        direction = jnp.where(done, state.direction, residual + beta * state.direction)
        return _CgState(x, residual, direction, jnp.where(done, state.residual_sq, residual_sq))

    init = _CgState(jnp.zeros_like(b), b, b, jnp.dot(b, b))
    return jax.lax.fori_loop(0, iterations, body, init).x


def fisher_vector_product(
    kl_fn: Callable[[Any], Array], params: Any, damping: float
) -> FlatFn:
    """Return v -> (F + damping I) v on flat vectors `[n]` (n = number of parameters).

    `kl_fn(params) -> scalar` is the mean KL between the fixed (stop_gradient) old policy and the
    policy at `params` (see `policy_mean_kl_fn`); F is its Hessian at `params`, which is the
    Fisher matrix when `params` are the old parameters. The product is a forward-mode derivative
    of the reverse-mode gradient (one jvp of grad), never forming F.
    """
    flat_params, unravel = ravel_pytree(params)
    kl_grad = jax.grad(lambda flat: kl_fn(unravel(flat)))

    def fvp(vector: Array) -> Array:
        _, hessian_vector = jax.jvp(kl_grad, (flat_params,), (vector,))
        return hessian_vector + damping * vector

    return fvp


def trust_region_step(
    grad: Array, fvp: FlatFn, max_kl: float, cg_iterations: int = 10
) -> tuple[Array, Array]:
    """Maximal step of the linearised objective inside the quadratic KL ball.

    `grad` `[n]` is the gradient g of the objective to maximise, `fvp` gives H v. With
    x = H^-1 g (conjugate gradient), the step is sqrt(2 delta / (x' H x)) x, so that
    (1/2) step' H step = delta. Returns (step `[n]`, expected improvement g' step, a scalar);
    both are zero when g = 0.
    """
    natural_grad = conjugate_gradient(fvp, grad, iterations=cg_iterations)
    curvature = jnp.dot(natural_grad, fvp(natural_grad))
    step = natural_grad * jnp.sqrt(2.0 * max_kl / jnp.maximum(curvature, _TINY))
    return step, jnp.dot(grad, step)


class _SearchState(NamedTuple):
    index: Array
    accepted: Array
    fraction: Array


def backtracking_search(
    accept_fn: Callable[[Array, Array], Array],
    params_flat: Array,
    full_step: Array,
    steps: int,
    decay: float,
) -> tuple[Array, Array, Array]:
    """Generic backtracking: try params + decay^i full_step for i = 0..steps-1 and stop at the
    first candidate that `accept_fn(candidate [n], fraction) -> bool` accepts. Runs under
    `lax.while_loop`, so nothing is evaluated past the accepted fraction.

    Returns (new params `[n]`, accepted bool, accepted fraction or 0.0); without acceptance the
    parameters are returned unchanged.
    """
    def keep_searching(state: _SearchState) -> Array:
        return jnp.logical_and(state.index < steps, jnp.logical_not(state.accepted))

    def try_fraction(state: _SearchState) -> _SearchState:
        fraction = jnp.asarray(decay, params_flat.dtype) ** state.index
        accepted = accept_fn(params_flat + fraction * full_step, fraction)
        return _SearchState(state.index + 1, accepted, jnp.where(accepted, fraction, 0.0))

    init = _SearchState(jnp.asarray(0), jnp.asarray(False), jnp.asarray(0.0, params_flat.dtype))
    final = jax.lax.while_loop(keep_searching, try_fraction, init)
    return params_flat + final.fraction * full_step, final.accepted, final.fraction


def backtracking_line_search(
    objective_fn: FlatFn,
    kl_fn: FlatFn,
    params_flat: Array,
    full_step: Array,
    expected_improve: Array,
    max_kl: float,
    steps: int = 10,
    decay: float = 0.8,
    accept_ratio: float = 0.0,
) -> tuple[Array, Array, Array]:
    """Backtracking line search of HATRPO (SPEC §4: 10 steps, factor 0.8).

    `objective_fn(flat) -> scalar` is the surrogate to maximise, `kl_fn(flat) -> scalar` the mean
    KL from the old policy; `params_flat`, `full_step` are `[n]`. Fractions 1, decay, decay^2, ...
    are tried in turn; the first with KL <= max_kl and actual improvement > 0 (and, when
    `accept_ratio` > 0, improvement > accept_ratio * fraction * expected_improve, the linear
    model's prediction) is taken. Returns (new params `[n]`, accepted, fraction); when no
    fraction passes, the old parameters and fraction 0.
    """
    objective_old = objective_fn(params_flat)

    def accept(candidate: Array, fraction: Array) -> Array:
        improvement = objective_fn(candidate) - objective_old
        predicted = accept_ratio * fraction * expected_improve
        return (kl_fn(candidate) <= max_kl) & (improvement > 0.0) & (improvement > predicted)

    return backtracking_search(accept, params_flat, full_step, steps, decay)


def flat_grad(fn: Callable[[Any], Array], params: Any) -> Array:
    """Gradient of a scalar function of a parameter pytree, flattened to `[n]`
    (the order of `ravel_pytree(params)`)."""
    return ravel_pytree(jax.grad(fn)(params))[0]


class TrustRegionInfo(NamedTuple):
    """Diagnostics of one trust-region update (all scalars)."""

    accepted: Array
    step_fraction: Array
    expected_improve: Array
    kl: Array


def trpo_update(
    objective_fn: Callable[[Any], Array],
    kl_fn: Callable[[Any], Array],
    params: Any,
    config: TrustRegionConfig,
) -> tuple[Any, TrustRegionInfo]:
    """One HATRPO step for one agent's policy parameters (a pytree).

    `objective_fn(params)` is the surrogate to maximise (for HATRPO, the batch mean of
    M * ratio * advantage), `kl_fn(params)` the mean KL from the old policy (zero at `params`).
    Uses config.max_kl, cg_iterations, cg_damping, line_search_steps and line_search_decay.
    Returns the updated pytree (unchanged if the line search fails) and diagnostics.
    """
    flat_params, unravel = ravel_pytree(params)
    grad = flat_grad(objective_fn, params)
    fvp = fisher_vector_product(kl_fn, params, config.cg_damping)
    full_step, expected_improve = trust_region_step(
        grad, fvp, config.max_kl, config.cg_iterations
    )
    new_flat, accepted, fraction = backtracking_line_search(
        lambda flat: objective_fn(unravel(flat)),
        lambda flat: kl_fn(unravel(flat)),
        flat_params,
        full_step,
        expected_improve,
        config.max_kl,
        config.line_search_steps,
        config.line_search_decay,
    )
    new_params = unravel(new_flat)
    return new_params, TrustRegionInfo(accepted, fraction, expected_improve, kl_fn(new_params))
