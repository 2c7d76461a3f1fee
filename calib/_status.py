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


MESSAGES = {
    Status.SUCCESS: "success",
    Status.NOT_CONVERGED: (
        "the solver did not converge. Try a higher resolution (`n=`), a larger step budget "
        "(`max_steps=`), or check that the parameters are physical."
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
    Status.NONFINITE: (
        "the solution contains NaN or infinite values. Check the parameters, or try a tighter "
        "tolerance or a higher resolution."
    ),
}


def message(code: int) -> str:
    """The message for a status code."""
    return MESSAGES[Status(int(code))]


def raise_if_failed(x, status, where: str):
    """Return `x`, raising (also inside jit) when any `status` is non-zero."""
    msgs = [f"{where}: {MESSAGES[s]}" for s in Status]
    status = jnp.asarray(status)
    index = jnp.max(jnp.atleast_1d(status))
    return eqx.branched_error_if(x, index != 0, index, msgs)
