"""The three NGF models of docs/model.md ("Which model a scene needs") as solver objects.

Each is an immutable `eqx.Module` whose `solve(scene, material, y, t)` returns a
`Solution`; `"steady"`, `"quasistatic"` and `"inertial"` name their defaults.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from . import physics as phys
from .chebyshev import basis
from .newton import root
from .solution import Solution
from .status import Status, solver_errors_as_nan

_RIGID = 1e-10  # g below this fraction of sqrt(Pw / (rho_s d^2)) everywhere is "no flow"
_RINGING = 1e-3  # min g may dip this far below zero (relative to max g) from ringing
# A Chebyshev interpolant is trusted when its last coefficients are this small relative
# to the largest (chebfun's "happiness" test). Measured on steady shear: tails of 1e-4
# come with velocity errors of ~1e-5 U (A = 0.1, n = 32: tail 1e-6, error 5e-8 U;
# A = 1e-4: tail 0.8, u negative between the nodes).
_TAIL = 1e-4


def _resolved(g_nodes, n):
    """True when the fluidity on each Chebyshev piece (n + 1 nodes each) is resolved: its
    three highest coefficients are below `_TAIL` of its largest."""
    pieces = jnp.reshape(g_nodes, (-1, n + 1))
    coeffs = pieces @ jnp.asarray(basis(n).to_coeffs).T
    tail = jnp.max(jnp.abs(coeffs[:, -3:]), axis=1)
    return jnp.all(tail <= _TAIL * jnp.max(jnp.abs(coeffs), axis=1))


def _flow_status(g_nodes, growth_rate, rigid):
    """WRONG_BRANCH, NO_FLOW or COLLAPSED where they apply, else SUCCESS."""
    g_max = jnp.max(g_nodes)
    wrong = jnp.min(g_nodes) < -_RINGING * jnp.abs(g_max)
    return jnp.where(
        rigid,
        jnp.where(growth_rate > 1e-8, Status.COLLAPSED, Status.NO_FLOW),
        jnp.where(wrong, Status.WRONG_BRANCH, Status.SUCCESS),
    )


def _check_options(where, model):
    n = getattr(model, "n", None)
    if n is not None and (not isinstance(n, int) or n < 4):
        raise ValueError(f"calib.{where}(n=...) must be an integer >= 4 (or None for the "
                         f"default), got {n!r}")
    for name in ("rtol", "atol", "g_floor"):
        value = getattr(model, name, 1.0)
        if not (isinstance(value, int | float) and value > 0):
            raise ValueError(f"calib.{where}({name}=...) must be positive, got {value!r}")
    for name in ("max_steps", "max_iter"):
        value = getattr(model, name, 1)
        if not (isinstance(value, int) and value >= 1):
            raise ValueError(f"calib.{where}({name}=...) must be a positive integer, "
                             f"got {value!r}")


def _finish(status, *arrays):
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in arrays]))
    # A failure code says more than the NaN it left behind.
    status = jnp.where(finite | (status != Status.SUCCESS), status, Status.NONFINITE)
    return status.astype(jnp.int32)


def _growth_rate(scene, material, tau0, rigid):
    """Growth rate of small g about the rigid state where the solve ended rigid, at the
    tau0 it ended with (the balance of the decaying shape); 1.0 elsewhere and for scenes
    that cannot stop (`scene.growth_rate_if`)."""
    if not scene.can_stop:
        return jnp.asarray(1.0)
    # It only classifies the outcome: no derivative flows through it (nor could: the
    # eigenvalues are computed on the host).
    scene, material, tau0 = jax.lax.stop_gradient((scene, material, tau0))
    return scene.growth_rate_if(material, tau0, rigid)


class Steady(eqx.Module):
    """Steady state by Chebyshev collocation and pseudo-transient Newton (see `_steady`).

    Args:
        n: Chebyshev degree (shear: one domain, default 32; channel: each of the two
            pieces split at the kink of |tau|, default 24).
        max_iter: iteration budget.
        start: where the iteration starts. "auto" (default): shear from the positive
            ground state of the fluidity operator linearised about g = 0 (by inverse
            iteration), channel from the local rheology with tau0 balanced. "local"
            (shear: the local rheology at 1.2 mu_s Pw) and "flat" (uniform g) are poor
            guesses, there to study the iteration (`studies/stability.py`): from them
            Newton can end on a sign-changing higher mode (shear, docs/model.md) or on g = 0,
            and the status says so.
        first_step: the first pseudo-time step of the continuation, in relaxation times
            t0 (it grows as the residual falls); None: inf (plain Newton) from the shear
            ground state, 1 otherwise. Newton falls back to a step of 1 whenever a full
            step does not reduce the residual.
    """

    n: int | None = eqx.field(default=None, static=True)
    max_iter: int = eqx.field(default=200, static=True)
    start: str = eqx.field(default="auto", static=True)
    first_step: float | None = eqx.field(default=None, static=True)
    name = "steady"

    def __check_init__(self):
        _check_options("Steady", self)
        if self.start not in ("auto", "local", "flat"):
            raise ValueError("calib.Steady(start=...) must be 'auto', 'local' or 'flat', "
                             f"got {self.start!r}")
        step = self.first_step
        if step is not None and not (isinstance(step, int | float) and step > 0):
            raise ValueError("calib.Steady(first_step=...) must be a positive number "
                             f"(inf for plain Newton) or None, got {step!r}")

    def problem(self, scene):
        return scene.steady_problem(self.n, max_iter=self.max_iter, start=self.start,
                                    first_step=self.first_step)

    def solve(self, scene, material, positions, t=None, g_init=None):
        y = coordinate(positions)
        problem = self.problem(scene)
        theta = (scene, material)
        z, info = root(problem, theta)
        rigid = problem.is_rigid(z, theta)
        # The rigid state is g = 0 exactly, not the round-off PTC stopped at.
        z = z.at[:-1].set(jnp.where(rigid, 0.0, z[:-1]))
        u, g, tau, P = problem.fields(z, theta, y)
        g_nodes = problem.nodal_fluidity(z, theta)
        converged = rigid | (info.converged > 0)
        flow = _flow_status(g_nodes, _growth_rate(scene, material, problem.stress(z, theta),
                                                  rigid), rigid)
        # Under-resolution first: ringing between the nodes can look like a wrong branch.
        flow = jnp.where(rigid | _resolved(g_nodes, problem.n), flow, Status.UNDERRESOLVED)
        status = jnp.where(converged, flow, Status.NOT_CONVERGED)
        mu = scene.stress_ratio(tau, P)
        return Solution(
            positions=positions, t=None, u=u, g=g, tau=tau, P=P, mu=mu,
            inertial_number=phys.inertial_number(scene.shear_rate(g, tau, P), P, scene),
            status=_finish(status, z, u, g), iterations=info.steps.astype(jnp.int32),
            model=self.name, reason="",
        )


class _Transient(eqx.Module):
    """Shared options of the transient models (abstract)."""

    n: int | None = eqx.field(default=None, static=True)
    rtol: float = eqx.field(default=1e-6, static=True)
    atol: float = eqx.field(default=1e-8, static=True)
    max_steps: int = eqx.field(default=16384, static=True)
    adjoint: diffrax.AbstractAdjoint = eqx.field(
        default_factory=diffrax.RecursiveCheckpointAdjoint, static=True)

    def __check_init__(self):
        _check_options(type(self).__name__, self)

    def _solution(self, scene, material, positions, t, res):
        y = coordinate(positions)
        u, g, tau = res.u, res.g, res.tau
        P = jnp.broadcast_to(scene.pressure(y)[None, :], u.shape)
        mu = phys.stress_ratio(tau, P)
        g_last = res.g_last_nodes
        rigid = jnp.max(jnp.abs(g_last)) < _RIGID * scene.g_scale()
        rate = _growth_rate(scene, material, res.tau0_last, rigid)
        status = jnp.where(res.ok, _flow_status(g_last, rate, rigid), Status.NOT_CONVERGED)
        return Solution(
            positions=positions, t=t, u=u, g=g, tau=tau, P=P, mu=mu,
            inertial_number=phys.inertial_number(phys.shear_rate(g, tau, P), P, scene),
            status=_finish(status, u, g, tau), iterations=jnp.asarray(res.steps, jnp.int32),
            model=self.name, reason="",
        )


class QuasiStatic(_Transient):
    """Transient fluidity with algebraic stress (momentum equilibrates instantly).

    The channel is split at the kink of |tau| as in the steady solver; the split moves
    with tau0(t) (an arbitrary Lagrangian-Eulerian form with the split position as one
    more ODE unknown; *How it solves* in the reference).

    Args:
        n: Chebyshev degree (shear: 24; channel: 24 on each piece).
        rtol, atol: diffrax PID step-size tolerances (the state is scaled to O(1)).
        max_steps: step budget.
        adjoint: diffrax adjoint; `diffrax.ForwardMode()` makes `jax.jacfwd` over the few
            material parameters cheaper than reverse mode.
    """

    name = "quasistatic"

    def solve(self, scene, material, positions, t, g_init):
        solver = scene.quasistatic_solver()
        res = solver(scene, material, t, coordinate(positions), g_init,
                     n=self.n or scene.quasistatic_degree, rtol=self.rtol, atol=self.atol,
                     max_steps=self.max_steps, adjoint=self.adjoint)
        return self._solution(scene, material, positions, t, res)


class Inertial(_Transient):
    """Transient velocity and fluidity with inertia, rho du/dt = d tau/dy + G.

    The infinite viscosity P / g where g -> 0 is regularised by a fluidity floor,
    g_eff = (g + sqrt(g^2 + 4 g_floor^2)) / 2 (module `_transient`).

    One Chebyshev domain: the kink of |tau| in the channel sits where du/dy = 0, which
    the state does not give algebraically, so it is not split and its convergence in n
    is algebraic there.

    Args:
        n: Chebyshev degree (shear 32, channel 64).
        g_floor: the floor as a fraction of sqrt(Pw / (rho_s d^2)) (1e-9).
        others: as for `QuasiStatic`.
    """

    g_floor: float = eqx.field(default=1e-9, static=True)
    name = "inertial"

    def solve(self, scene, material, positions, t, g_init):
        n = self.n or scene.inertial_degree
        res = scene.inertial_solver()(scene, material, t, coordinate(positions), g_init, n=n,
                                      rtol=self.rtol, atol=self.atol, max_steps=self.max_steps,
                                      adjoint=self.adjoint, g_floor=self.g_floor)
        return self._solution(scene, material, positions, t, res)


def coordinate(positions):
    """The one coordinate of (n, 1) positions: these models discretise one coordinate
    (Chebyshev in y); a scene of more dimensions brings models of its own."""
    if positions.shape[-1] != 1:
        raise ValueError(f"the 1D spectral models take positions of shape (n, 1), got "
                         f"{positions.shape}")
    return positions[..., 0]


MODELS = {"steady": Steady, "quasistatic": QuasiStatic, "inertial": Inertial}


def as_arrays(scene):
    """The scene with float64 array fields, so that new values reuse compiled programs."""
    return jax.tree.map(lambda v: jnp.asarray(v, dtype=float), scene)


@eqx.filter_jit
def solve_compiled(model, scene, material, positions, t, g_init):
    """`model.solve`, compiled once per model, scene type and array shapes.

    The `Solution.reason` it returns is empty: callers fill it in outside, so that a new
    sentence does not recompile the program. Traced with the libraries' runtime checks
    returning NaN (`calib._forward.status.solver_errors_as_nan`): a failure is reported
    in the status, never by aborting.
    """
    with solver_errors_as_nan():
        return model.solve(scene, material, positions, t, g_init)


def inertia_ratio(scene, steady: Solution, material):
    """Momentum-relaxation time over the fluidity-relaxation time, from a steady state.

    The NGF viscosity is P / g; layers of it in series relax a start-up in
    t_m = rho H int_0^H g / P dy (exact for one dominant layer), while the fluidity
    relaxes in t_f = t0 / mu_s. When t_m << t_f the stress equilibrates long before
    the fluidity changes and the quasi-static model is exact to O(t_m / t_f).
    """
    y = steady.y
    integrand = steady.g / steady.P
    int_g = jnp.sum(0.5 * (integrand[1:] + integrand[:-1]) * jnp.diff(y))
    return scene.rho * scene.H * int_g * material.mu_s / material.t0


def choose(scene, material, t, *, tolerance: float = 0.1):
    """The least model the scene needs, and why (concrete parameters only)."""
    if t is None:
        return Steady(), "t is None: a steady profile needs only the steady model"
    scene.quasistatic_solver()  # a scene without transient models says why (it raises)
    y = jnp.linspace(*scene.domain, 65)[:, None]
    steady = solve_compiled(Steady(), as_arrays(scene), material, y, None, None)
    status = Status(int(steady.status))
    if status not in (Status.SUCCESS, Status.NO_FLOW):
        return Inertial(), (f"inertial: the steady solve used to judge inertia failed "
                            f"({status.name}), so the most complete model")
    ratio = float(inertia_ratio(scene, steady, material))
    i_max = float(jnp.max(steady.inertial_number))
    t_first = float(jnp.min(t[t > 0])) if bool(jnp.any(t > 0)) else float(t[-1])
    t_m = ratio * float(material.t0 / material.mu_s)
    if status == Status.SUCCESS and t_first < 10.0 * t_m:
        return Inertial(), (f"inertial: the first time {t_first:.2g} s falls inside ten "
                            f"momentum-relaxation times ({t_m:.2g} s)")

    facts = (f"in the steady flow momentum relaxes in {ratio:.2g} of the fluidity time "
             f"(t_m / t_f; max inertial number {i_max:.2g})")
    if int(steady.status) == Status.NO_FLOW or ratio < tolerance:
        return QuasiStatic(), f"quasistatic: {facts}, below the threshold {tolerance:g}"
    return Inertial(), f"inertial: {facts}, above the threshold {tolerance:g}"
