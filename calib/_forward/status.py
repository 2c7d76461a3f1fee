"""Result codes of the solvers and what to do about each.

Every solver returns a status array (one code per solve, batched under vmap)
instead of raising inside `jit`; `throw=True` turns a non-zero code into an
error through `equinox.branched_error_if`, with the message below.
"""

from __future__ import annotations

import enum

import equinox as eqx
import jax.numpy as jnp


class Status(enum.IntEnum):
    """Outcome of a solve."""

    SUCCESS = 0
    NOT_CONVERGED = 1
    COLLAPSED = 2
    NO_FLOW = 3
    WRONG_BRANCH = 4
    NONFINITE = 5
    UNDERRESOLVED = 6


MESSAGES = {
    Status.SUCCESS: "success",
    Status.NOT_CONVERGED: (
        "the solver did not converge. Try a higher resolution (`n=`), a larger iteration "
        "budget (`calib.Steady(max_iter=...)`, or `max_steps=` of calib.QuasiStatic / "
        "calib.Inertial), or check that the parameters are physical."
    ),
    Status.COLLAPSED: (
        "the solver collapsed onto the rigid branch g = 0 although a flowing state exists "
        "(the linearised fluidity operator has a positive growth rate). Try a transient run "
        "(`model='quasistatic'`) from a positive fluidity, or a higher resolution."
    ),
    Status.NO_FLOW: (
        "no flowing steady state: the rigid state g = 0 is the only steady solution "
        "(the linearised fluidity operator has no positive growth rate, e.g. A is above the "
        "critical value of the channel for this G). The velocity is zero. Pass `throw=False` "
        "to accept it."
    ),
    Status.WRONG_BRANCH: (
        "the solver converged to a sign-changing fluidity (a higher mode of the linearised "
        "operator, not the physical ground state). Try a higher resolution (`n=`)."
    ),
    Status.UNDERRESOLVED: (
        "the Chebyshev resolution is too coarse for this solution: the trailing Chebyshev "
        "coefficients of the fluidity are not small (above 1e-4 of the largest), so the "
        "profile between the nodes is not to be trusted (it can turn negative). This "
        "happens when the cooperativity length A d is far below the node spacing (small "
        "A): raise the resolution (`calib.Steady(n=...)`), or use the local rheology, "
        "which is the A -> 0 limit."
    ),
    Status.NONFINITE: (
        "the solution contains NaN or infinite values. Check the parameters, or try a tighter "
        "tolerance or a higher resolution."
    ),
}


class SolverError(RuntimeError):
    """A forward solve that did not succeed (`throw=True`, called with concrete values).

    Attributes:
        status: the `calib.Status` of the (first) failing solve.
    """

    def __init__(self, text: str, status):
        super().__init__(text)
        self.status = Status(int(status))


# Inside jit the message is fixed when the function is traced, and equinox's "stack inside
# of JIT" shows the call that first traced it: say so, and how to find the failing call.
_INSIDE_JIT = (" [Raised inside jit/vmap: the parameters are those of the failing call, "
               "not necessarily of the call shown in the 'stack inside of JIT' (the one "
               "that first traced this function). Pass throw=False and read "
               "`Solution.status` to find which member failed.]")


def message(code: int) -> str:
    """The message for a status code."""
    return MESSAGES[Status(int(code))]


def raise_if_failed(x, status, where: str):
    """Return `x`, raising (also inside jit) when any `status` is non-zero."""
    msgs = [f"{where}: {MESSAGES[s]}" + _INSIDE_JIT for s in Status]
    status = jnp.asarray(status)
    index = jnp.max(jnp.atleast_1d(status))
    return eqx.branched_error_if(x, index != 0, index, msgs)
