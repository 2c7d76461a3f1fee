"""Pseudo-transient Newton iteration, with implicit differentiation of its root.

The steady state z* of B dz/dt = R(z, theta) (B: a diagonal mass, 1 on rows
that evolve in time, 0 on algebraic rows such as boundary conditions) is found
by pseudo-transient continuation (PTC): implicit-Euler steps
(B / dt - dR/dz) dz = R whose step dt grows as the residual falls
("switched evolution relaxation"), so the iteration follows the physical
transient while far from the solution — which selects the stable, flowing
branch — and becomes Newton's method near it. Started with dt = inf it is plain
Newton; a step that does not reduce the residual is retried with a finite dt.

The root is differentiated by the implicit function theorem,
dz* = -(dR/dz)^{-1} (dR/dtheta) dtheta, never through the iterations: `root`
is a `jax.custom_jvp`, and reverse mode follows by transposing that linear rule.

References: C. T. Kelley & D. E. Keyes, SIAM J. Numer. Anal. 35, 508 (1998)
(PTC); B. M. Bell & J. V. Burke, "Algorithmic differentiation of implicit
functions and optimal values" (2008).
"""

from __future__ import annotations

import functools
from typing import Protocol

import equinox as eqx
import jax
import jax.numpy as jnp


class RootProblem(Protocol):
    """A hashable description of B dz/dt = R(z, theta) with a starting point."""

    max_iter: int
    tol: float

    def residual(self, z, theta): ...

    def mass(self) -> jax.Array: ...

    def guess(self, theta) -> tuple[jax.Array, jax.Array]:
        """Starting point and first pseudo-time step (inf for plain Newton)."""

    def is_rigid(self, z, theta) -> jax.Array: ...


class Iteration(eqx.Module):
    """How the iteration ended."""

    steps: jax.Array  # float, so that every output has a float tangent
    last_step: jax.Array  # relative size of the last update
    dt: jax.Array  # last pseudo-time step; inf means it ended as Newton
    converged: jax.Array  # 1.0 when the iterate is a steady state to round-off, else 0.0


_DT_NEWTON = 1e12  # a pseudo-time step this long is Newton's method to round-off
_DT_RETRY = 1.0
# Once dt exceeds this many relaxation times, B dz / dt is far below round-off of R
# at a step of relative size `tol`: the iterate is the steady state.
_DT_CONVERGED = 1e4
# The residual rows are scaled to O(1): below this they are round-off, and a step that
# leaves them there is accepted whatever it does to the norm.
_ROUND_OFF = 1e-11
# Newton steps this small (relative to the iterate) that no longer reduce the residual
# have reached its round-off floor: with a large A the diffusion rows carry round-off
# of (A d n^2 / H)^2 eps, far above `_ROUND_OFF`, and the strict test never passes
# (shear at A = 50: n = 32 and n = 64 agree to 1.8e-13 of U, yet no step met `tol`).
_STALLED_STEP = 1e-9


def _norm(r):
    n = jnp.sqrt(jnp.sum(r**2))
    return jnp.where(jnp.isfinite(n), n, jnp.inf)


def pseudo_transient(residual, mass, z0, dt0, *, max_iter: int, tol: float, is_rigid):
    """Solve residual(z) = 0 by PTC from z0 with first step dt0 (see module docstring).

    Returns the root, an `Iteration` and the Jacobian at the last iterate but one (which
    differs from the Jacobian at the root by the last, round-off sized, step).
    """
    r0 = _norm(residual(z0))

    def step(state):
        z, dt, r_norm, it, _, _, _ = state
        r = residual(z)
        J = jax.jacfwd(residual)(z)
        dz = jnp.linalg.solve(jnp.diag(mass / dt) - J, r)
        z_new = z + dz
        r_new = _norm(residual(z_new))
        ok = jnp.isfinite(r_new) & ((r_new < 2.0 * r_norm) | (r_new < _ROUND_OFF))
        # Switched evolution relaxation: dt grows as the residual falls.
        dt_new = jnp.where(
            ok,
            jnp.minimum(dt * jnp.clip(r_norm / jnp.maximum(r_new, 1e-300), 0.5, 10.0), jnp.inf),
            jnp.where(jnp.isinf(dt), _DT_RETRY, 0.25 * dt),
        )
        dt_new = jnp.where(ok & (dt_new > _DT_NEWTON), jnp.inf, dt_new)
        size = jnp.max(jnp.abs(dz)) / jnp.maximum(jnp.max(jnp.abs(z)), 1e-300)
        # Taken or rejected: at the round-off floor a step that doubles the noise of the
        # residual is rejected, yet says just as well that Newton has nothing left to do
        # (before, such a rejection switched to finite steps that wandered in the noise
        # until dt vanished: NOT_CONVERGED for steady shear at A = 17.5, 35, 45, 55).
        stalled = (jnp.isinf(dt) & jnp.isfinite(r_new) & (size < _STALLED_STEP)
                   & ~(r_new < 0.5 * r_norm))
        rel = jnp.where((ok | stalled) & jnp.isfinite(size), size, 1.0)
        return (jnp.where(ok, z_new, z), dt_new, jnp.where(ok, r_new, r_norm), it + 1, rel, J,
                stalled)

    def converged(state):
        _, dt, r_norm, _, rel, _, stalled = state
        return ((rel < tol) & ((dt >= _DT_CONVERGED) | (r_norm < _ROUND_OFF))) | stalled

    def keep_going(state):
        z, dt, _, it, _, _, _ = state
        return (it < max_iter) & ~converged(state) & ~is_rigid(z) & (dt > 1e-12)

    J0 = jnp.zeros((z0.size, z0.size))
    init = (z0, jnp.asarray(dt0, dtype=float), r0, jnp.asarray(0.0), jnp.asarray(1.0), J0,
            jnp.asarray(False))
    final = jax.lax.while_loop(keep_going, step, init)
    z, dt, _, it, rel, J, _ = final
    done = converged(final).astype(float)
    return z, Iteration(steps=it, last_step=rel, dt=dt, converged=done), J


def _solve(problem: RootProblem, theta):
    z0, dt0 = problem.guess(theta)
    return pseudo_transient(
        lambda z: problem.residual(z, theta), problem.mass(), z0, dt0,
        max_iter=problem.max_iter, tol=problem.tol,
        is_rigid=lambda z: problem.is_rigid(z, theta),
    )


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def root(problem: RootProblem, theta):
    """The steady state z*(theta) and how the iteration ended."""
    z, info, _ = _solve(problem, theta)
    return z, info


@root.defjvp
def _root_jvp(problem, primals, tangents):
    (theta,), (dtheta,) = primals, tangents
    z, info, J = _solve(problem, theta)
    # Newton's last Jacobian serves the tangent solve. On the rigid branch it is singular
    # (tau0 is free when g = 0) and the velocity does not depend on theta: solve a
    # harmless system there instead.
    rigid = problem.is_rigid(z, theta)
    J = jnp.where(rigid, jnp.eye(J.shape[0]), J)
    _, dr = jax.jvp(lambda th: problem.residual(z, th), (theta,), (dtheta,))
    dz = -jnp.linalg.solve(J, jnp.where(rigid, 0.0, dr))
    return (z, info), (dz, jax.tree.map(jnp.zeros_like, info))
