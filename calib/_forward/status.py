"""Result codes of the solvers and what to do about each.

Every solver returns a status array (one code per solve, batched under vmap)
instead of raising inside `jit`; `throw=True` turns a non-zero code into an
error through `equinox.branched_error_if`, with the message below.
"""

from __future__ import annotations

import contextlib
import enum
import threading

import equinox as eqx
import equinox._errors as eqx_errors  # EQX_ON_ERROR: see solver_errors_as_nan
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


# Held while equinox's EQX_ON_ERROR is patched (`solver_errors_as_nan`).
_ON_ERROR_LOCK = threading.RLock()


@contextlib.contextmanager
def solver_errors_as_nan():
    """While calib traces a solve (`calib._forward.models.solve_compiled`) or a fit's
    programs (`calib._inference.programs`), equinox's runtime checks (lineax's "non-finite
    input" inside diffrax's implicit steps, at a wild NUTS proposal) return NaN instead of
    aborting the process. The solve then reports the failure (NONFINITE, or the solver's
    own code, `calib._forward.models._finish`) and a fit's likelihood rejects the proposal,
    as a failed solve must be (`Experiment.predict` counts a non-finite prediction as
    failed). equinox reads this setting (`EQX_ON_ERROR`) when it traces a check, so the
    change stays inside these traces.

    Why a setting and not an argument: diffrax takes `throw=False` and we pass it, but the
    checks that fire are lineax's in the *tangent* solves of forward-mode derivatives
    (NUTS's `forward_mode_differentiation`, `diffrax.ForwardMode`), which lineax runs
    with throw=True unconditionally (lineax/_solve.py, `_linear_solve_jvp`: "there is
    nowhere we can pipe their error to"). No public argument reaches them; equinox
    documents `EQX_ON_ERROR` as the switch (`equinox.error_if`). Its environment variable
    is read once, at import, so the scoped module value is the narrowest form of it.

    Why every solve and not the fit's programs only: the libraries' own jitted functions
    (`lineax.linear_solve`, equinox's check) cache their traces by shapes and static
    arguments, not by this setting. A check traced first by a plain `calib.simulate`
    (the data a user makes, the model choice) was reused inside a fit with its raising
    host callback: a failed solve would then abort the fit instead of being rejected, and
    the program could not be stored (`jax.export` refuses host callbacks; measured: every
    transient program of a fit was traced again in each process). With every solve
    traced under NaN, calib's traces of these functions agree. One case is left: a
    user's own `jax.jvp` / `jax.jacfwd` of `calib.simulate` outside a fit traces the
    tangent checks (lineax's JVP rule runs when the derivative is taken, outside this
    context) as raising, and a later fit of the same shapes reuses them.

    The setting is a module global of equinox, so it is held by a re-entrant lock (the
    solve's trace nests inside a program's): a second thread tracing at the same time
    waits, and never traces under a value the first one set or restored. Its two users
    are the two places calib traces: `calib._forward.models.solve_compiled` and
    `calib._forward.aot.compile_program` (every program of a fit or a design)."""
    with _ON_ERROR_LOCK:
        # equinox's module global, not exported: read and set by name.
        saved = getattr(eqx_errors, "EQX_ON_ERROR")  # noqa: B009
        setattr(eqx_errors, "EQX_ON_ERROR", "nan")  # noqa: B010
        try:
            yield
        finally:
            setattr(eqx_errors, "EQX_ON_ERROR", saved)  # noqa: B010
