"""Steady NGF states by Chebyshev collocation and Newton's method.

Unknowns are the fluidity at the collocation nodes and one stress scalar (the
wall stress tau_w of the shear scene, tau0 = tau(0) of the channel):

    0 = A^2 d^2 g'' - (mu_s - mu) g - b sqrt(rho_s d^2 / P) mu g^2,
    du/dy = g tau / P,   with u(H) = U (shear) or u(H) = 0 (channel),

and at each wall the scene's fluidity condition (`calib._scenes.boundary`): g' = 0 (the
default), g = 0, or g = g_loc at the wall's stress — one residual row per wall, whose
prescribed value may depend on the unknown stress (Newton and the implicit derivative
see that dependence).

Branch selection (docs/model.md, "Four things"). Shear: Newton starts from the positive
ground state of the fluidity operator linearised about g = 0, found by inverse
iteration (with g = 0 rows at walls that prescribe a value); the ground state fixes
the wall stress (the eigenvalue) and the amplitude follows from U, so the
sign-changing higher modes are never approached. A `LocalFluidity` wall above yield
makes the problem inhomogeneous (g = g_loc > 0 there, with the stress below that
eigenvalue): the start is then the linearised problem with that wall value, its
stress found by bisection on u(H) = U.
Channel: pseudo-transient continuation (`_newton`) starts from the local rheology
(tau0 balanced by bisection) and follows the physical transient, which selects the
flowing branch where one exists; when it decays to g = 0 instead, the growth rate
of small g about the rigid state tells NO_FLOW (it decays: A above critical) from
COLLAPSED (it would grow).

The channel's |tau| has a kink at y* = tau0 / G. The domain is split there into
two Chebyshev pieces whose nodes move with the unknown tau0, so each piece sees
a smooth problem and spectral accuracy is kept; g and g' are continuous across.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from . import physics as phys
from .chebyshev import basis, interpolation_matrix

_INVERSE_ITERATIONS = 4
_SHIFTED_ITERATIONS = 6


def _ground_state(K, M, shift=0.0):
    """Eigenpair of K v = s M v with s nearest `shift`, and v > 0 on the whole.

    A few steps of inverse iteration with the fixed shift find the right eigenvector
    roughly; its Rayleigh quotient then becomes the shift of a second factorisation,
    whose inverse iteration converges in a few more steps (the ratio of the distances
    of the nearest and next eigenvalues to the shift is then tiny). M may have zero
    rows (boundary conditions carry no eigenvalue).
    """

    def estimate(v):
        Mv = M @ v
        return jnp.dot(Mv, K @ v) / jnp.dot(Mv, Mv)

    def iterate(shift, v, steps):
        lu = jsl.lu_factor(K - shift * M)

        def step(_, v):
            w = jsl.lu_solve(lu, M @ v)
            w = w / jnp.max(jnp.abs(w))
            # A shift that is an eigenvalue to round-off makes the matrix singular: keep v.
            return jnp.where(jnp.all(jnp.isfinite(w)), w, v)

        return jax.lax.fori_loop(0, steps, step, v)

    v = iterate(shift, jnp.ones(K.shape[0]), _INVERSE_ITERATIONS)
    v = iterate(estimate(v), v, _SHIFTED_ITERATIONS)
    v = v * jnp.sign(jnp.sum(v))
    return estimate(v), v


def _largest_eigenvalue(L, B):
    """Largest real part of the eigenvalues of L v = lambda B v, B diagonal 0/1 (NumPy)."""
    b = np.diag(B) > 0
    Lii, Lia, Lai, Laa = L[np.ix_(b, b)], L[np.ix_(b, ~b)], L[np.ix_(~b, b)], L[np.ix_(~b, ~b)]
    # The boundary and interface rows are algebraic: eliminate them.
    reduced = Lii - Lia @ np.linalg.solve(Laa, Lai)
    return np.linalg.eigvals(reduced).real.max()


def _largest_eigenvalues(L, B, wanted):
    """`_largest_eigenvalue` over a batch (any leading axes), 1.0 where not wanted."""
    L, B, wanted = np.asarray(L), np.asarray(B), np.asarray(wanted)
    batch = np.broadcast_shapes(L.shape[:-2], B.shape[:-2], wanted.shape)
    L = np.broadcast_to(L, batch + L.shape[-2:]).reshape(-1, *L.shape[-2:])
    B = np.broadcast_to(B, batch + B.shape[-2:]).reshape(-1, *B.shape[-2:])
    out = np.ones(L.shape[0], dtype=L.dtype)
    for i in np.flatnonzero(np.broadcast_to(wanted, batch).ravel()):
        out[i] = _largest_eigenvalue(L[i], B[i])
    return out.reshape(batch)


def bisect_increasing(f, lo, hi, steps):
    """The midpoint of [lo, hi] after `steps` bisections for the root of f, which is
    increasing with f(lo) < 0 < f(hi) (traceable: a fixed number of steps)."""
    def step(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        above = f(mid) > 0
        return jnp.where(above, lo, mid), jnp.where(above, mid, hi)

    lo, hi = jax.lax.fori_loop(0, steps, step, (lo, hi))
    return 0.5 * (lo + hi)


def wall_row(condition, value, slope, tau, P, g_s, material, scene):
    """The residual row of one wall, scaled like the unknowns: the scaled slope (zero
    flux) or the scaled value minus the prescribed one."""
    if condition.prescribes_value:
        return value - condition.wall_value(tau, P, material, scene) / g_s
    return slope


def linear_row(condition, value_row, slope_row):
    """The row of one wall in the problem linearised about g = 0 (`homogeneous`)."""
    return value_row if condition.homogeneous().prescribes_value else slope_row


class _ScaledUnknowns:
    """z = (g / g_s at the nodes, stress scalar / tau_s): the physical values back."""

    def stress(self, z, theta):
        scene, material = theta
        return self._scales(scene, material)[1] * z[-1]

    def nodal_fluidity(self, z, theta):
        scene, material = theta
        return self._scales(scene, material)[0] * z[:-1]


class WallDrivenSteady(_ScaledUnknowns):
    """What the steady problems of the wall-driven scenes share (this module's planar
    shear, `calib._scenes.couette`'s annular cell): the unknowns z = (g / g_s at nodes 0..n,
    the stress scalar / tau_s), the residual rows in that order (wall, interior, wall,
    the wall-speed constraint), the start from the positive ground state of the
    fluidity operator linearised about g = 0, and a flow that cannot stop.

    A subclass gives `_scales`, `_ground_guess` (which builds the linearised problem
    and calls `_wall_driven_start`), `_poor_guess`, `residual` and `fields`.

    Options (dataclass fields of the subclasses): the degree n, Newton's budget
    `max_iter` and tolerance `tol`, the `start` ("auto", "flat", "local") and the first
    pseudo-time step `first_step` (`calib.Steady`).
    """

    n: int = 32
    max_iter: int = 60
    tol: float = 1e-13
    start: str = "auto"
    first_step: float | None = None

    @staticmethod
    def _scales(scene, material) -> tuple:
        """(g_s, tau_s): the fluidity and stress scales of the unknowns."""
        raise NotImplementedError

    def _ground_guess(self, theta):
        raise NotImplementedError

    def _poor_guess(self, theta):
        raise NotImplementedError

    def guess(self, theta):
        """The positive ground state ("auto"; plain Newton), or a poor guess for studying
        the iteration, "flat" or "local" (`_poor_guess`), with the stress scalar that
        meets the wall speed; those start with a pseudo-time step of 1 unless
        `first_step`."""
        if self.start == "auto":
            z, dt = self._ground_guess(theta)
        else:
            z, dt = self._poor_guess(theta)
        return z, dt if self.first_step is None else jnp.asarray(self.first_step, float)

    def _wall_driven_start(self, theta, K, M, nodes, P, wall_speed, target):
        """The Newton start from the linearised problem K g = tau M g (wall rows in K,
        zero rows in M), and its pseudo-time step (inf: plain Newton).

        Homogeneous walls: the ground state, whose eigenvalue tau1 is the stress scalar,
        scaled so that `wall_speed(g, tau1) = target` (the wall speed is linear in g). A wall
        with g = g_loc(its stress) (`calib.LocalFluidity`) flows once its stress exceeds
        mu_s P there; between the first such yield and tau1 the linear problem
        (K - tau M) g = (g_loc at those walls) has a positive solution, and the wall speed
        picks tau by bisection. The stress at a wall is `scene.stress(tau, node)`,
        linear in the stress scalar tau.

        Args:
            nodes, P: coordinates and pressure at the nodes 0..n (node 0 is `g_bottom`'s).
            wall_speed: (g at the nodes, tau) -> the wall speed this profile gives (any
                measure of it: the planar shear's u(H), the cell's angular velocity),
                increasing in tau along the linear states.
            target: the scene's value of that wall speed.
        """
        scene, material = theta
        n = self.n
        g_s, tau_s = self._scales(scene, material)
        tau1, shape = _ground_state(K, M)
        c = target / wall_speed(shape, tau1)
        ground = jnp.concatenate([c * shape / g_s, (tau1 / tau_s)[None]])
        local = [(i, cond) for i, cond in ((0, scene.g_bottom), (n, scene.g_top))
                 if cond.homogeneous() != cond]
        if not local:
            return ground, jnp.inf

        def linear_state(tau):
            rhs = jnp.zeros(n + 1)
            for i, cond in local:
                rhs = rhs.at[i].set(cond.wall_value(scene.stress(tau, nodes[i]), P[i],
                                                    material, scene))
            return jnp.linalg.solve(K - tau * M, rhs)

        def excess(tau):
            return wall_speed(linear_state(tau), tau) - target

        # The stress scalar at which each such wall yields (the stress law is linear).
        tau_yield = jnp.min(jnp.stack([material.mu_s * P[i] / scene.stress(1.0, nodes[i])
                                       for i, _ in local]))
        tau = bisect_increasing(excess, tau_yield, tau1, 60)
        inhomogeneous = jnp.concatenate([linear_state(tau) / g_s, (tau / tau_s)[None]])
        return jnp.where(tau_yield < tau1, inhomogeneous, ground), jnp.inf

    def mass(self):
        return jnp.zeros(self.n + 2).at[1:self.n].set(1.0)

    def is_rigid(self, z, theta):
        # The moving wall keeps the scene flowing: g = 0 cannot meet its speed.
        return jnp.asarray(False)


@dataclasses.dataclass(frozen=True)
class ShearSteady(WallDrivenSteady):
    """Steady wall-driven shear: unknowns z = (g / g_s at n + 1 nodes, tau_w / tau_s)."""

    n: int = 32
    max_iter: int = 60
    tol: float = 1e-13
    start: str = "auto"
    first_step: float | None = None

    def _grid(self, scene):
        cb = basis(self.n)
        y = 0.5 * scene.H * (cb.x + 1.0)
        return cb, y, scene.pressure(y), 2.0 / scene.H

    @staticmethod
    def _scales(scene, material):
        tau_s = material.mu_s * scene.Pw
        g_s = scene.U / (scene.H * material.mu_s)
        return g_s, tau_s

    def residual(self, z, theta):
        scene, material = theta
        cb, y, P, jac = self._grid(scene)
        g_s, tau_s = self._scales(scene, material)
        g, tau = g_s * z[:-1], tau_s * z[-1]
        mu = phys.stress_ratio(tau, P)
        rate = phys.fluidity_rate(g, jac**2 * (cb.D2 @ g), mu, P, material, scene) / g_s
        dg = (cb.D[[0, -1]] @ z[:-1]) / self.n**2
        walls = [wall_row(c, z[:-1][i], dg[k], tau, P[i], g_s, material, scene)
                 for k, (i, c) in enumerate(((0, scene.g_bottom), (-1, scene.g_top)))]
        u_top = self._u_top(g, tau, scene, cb, P)
        # Rows line up with the unknowns (see `mass`): wall, interior, wall, constraint.
        return jnp.concatenate([walls[0][None], rate[1:-1], walls[1][None],
                                (u_top / scene.U - 1.0)[None]])

    def _poor_guess(self, theta):
        """"flat" (g uniform at g_s) or "local" (the local rheology at a stress 1.2 times
        the top wall's yield stress mu_s Pw, floored at 1e-2 g_s), each with the tau_w
        that makes u(H) = U."""
        scene, material = theta
        cb, y, P, _ = self._grid(scene)
        g_s, tau_s = self._scales(scene, material)
        if self.start == "flat":
            g = jnp.full_like(y, g_s)
        else:
            mu = 1.2 * material.mu_s * scene.Pw / P
            g = jnp.maximum(phys.local_fluidity(mu, P, material, scene), 1e-2 * g_s)
        # u(H) = tau_w int g / P dy = U fixes tau_w for the guessed g.
        tau = scene.U / ((scene.H / 2) * jnp.dot(cb.weights, g / P))
        return jnp.concatenate([g / g_s, (tau / tau_s)[None]]), jnp.asarray(1.0)

    def _u_top(self, g, tau, scene, cb, P):
        """u(H) = int_0^H g tau / P dy: the top wall's speed the profile gives."""
        return (scene.H / 2) * jnp.dot(cb.weights, phys.shear_rate(g, tau, P))

    def _ground_guess(self, theta):
        scene, material = theta
        cb, y, P, jac = self._grid(scene)
        # Linearised about g = 0 the fluidity equation reads
        # (-A^2 d^2 D^2 + mu_s) g = tau (1/P) g: tau is the eigenvalue, the smallest
        # one belongs to the positive ground state.
        K = -((material.A * scene.d * jac) ** 2) * cb.D2 + material.mu_s * jnp.eye(self.n + 1)
        eye = jnp.eye(self.n + 1)
        K = K.at[0].set(linear_row(scene.g_bottom, eye[0], cb.D[0]))
        K = K.at[-1].set(linear_row(scene.g_top, eye[-1], cb.D[-1]))
        M = jnp.diag(1.0 / P).at[0, 0].set(0.0).at[-1, -1].set(0.0)
        return self._wall_driven_start(
            theta, K, M, y, P, lambda g, tau: self._u_top(g, tau, scene, cb, P), scene.U)

    def fields(self, z, theta, y):
        """u, g, tau, P at heights y."""
        scene, material = theta
        cb, yn, Pn, _ = self._grid(scene)
        g = self.nodal_fluidity(z, theta)
        tau = self.stress(z, theta)
        un = (scene.H / 2) * (cb.cumulative @ phys.shear_rate(g, tau, Pn))
        E = interpolation_matrix(2.0 * y / scene.H - 1.0, self.n)
        return E @ un, E @ g, jnp.full_like(y, tau), scene.pressure(y)


@dataclasses.dataclass(frozen=True)
class ChannelSteady(_ScaledUnknowns):
    """Steady channel split at the kink y* = tau0 / G: z = (g_lo, g_hi) / g_s and tau0 / tau_s.

    Each piece has n + 1 nodes; g_lo[-1] and g_hi[0] both sit at y*.
    """

    n: int = 24
    max_iter: int = 200
    tol: float = 1e-13
    start: str = "auto"
    first_step: float | None = None

    @staticmethod
    def _scales(scene, material):
        return scene.g_scale(), 0.5 * scene.G * scene.H

    def _pieces(self, scene, y_star):
        cb = basis(self.n)
        lo = 0.5 * y_star * (cb.x + 1.0)
        hi = y_star + 0.5 * (scene.H - y_star) * (cb.x + 1.0)
        return cb, (lo, hi), (2.0 / y_star, 2.0 / (scene.H - y_star))

    def _operator(self, scene, material, tau0):
        """Linearised fluidity operator (rows: interiors, walls, interface) and mass matrix."""
        n = self.n
        cb, ys, jacs = self._pieces(scene, tau0 / scene.G)
        N = n + 1
        blocks, masses = [], []
        for y, jac in zip(ys, jacs, strict=True):
            P = scene.pressure(y)
            mu = phys.stress_ratio(tau0 - scene.G * y, P)
            blocks.append((material.A * scene.d * jac) ** 2 * cb.D2 + jnp.diag(mu - material.mu_s))
            masses.append(jnp.ones(N))
        L = jax.scipy.linalg.block_diag(*blocks)
        B = jnp.concatenate(masses)
        Dlo, Dhi = cb.D * jacs[0], cb.D * jacs[1]
        z = jnp.zeros(N)
        # Boundary and interface rows replace the first and last row of each piece.
        eye = jnp.eye(N)
        L = L.at[0].set(jnp.concatenate([linear_row(scene.g_bottom, eye[0], Dlo[0]), z]))
        L = L.at[N - 1].set(jnp.concatenate([z.at[-1].set(1.0), -jnp.eye(N)[0]]))
        L = L.at[N].set(jnp.concatenate([Dlo[-1], -Dhi[0]]))
        L = L.at[2 * N - 1].set(jnp.concatenate([z, linear_row(scene.g_top, eye[-1],
                                                                Dhi[-1])]))
        B = B.at[jnp.array([0, N - 1, N, 2 * N - 1])].set(0.0)
        return L, jnp.diag(B)

    def _tau0_from(self, g, scene, tau0):
        """tau0 that makes u(H) = 0 for the fluidity g on the current nodes (linear in tau0)."""
        cb, ys, _ = self._pieces(scene, tau0 / scene.G)
        N = self.n + 1
        halves = (0.5 * tau0 / scene.G, 0.5 * (scene.H - tau0 / scene.G))
        num = den = 0.0
        for part, y, h in zip((g[:N], g[N:]), ys, halves, strict=True):
            P = scene.pressure(y)
            num = num + h * jnp.dot(cb.weights, part * y / P)
            den = den + h * jnp.dot(cb.weights, part / P)
        return scene.G * num / den

    def growth_rate(self, scene, material, tau0):
        """Largest eigenvalue lambda of the fluidity operator linearised about g = 0 at tau0.

        t0 dg/dt = L g for small g at fixed tau0, with the scene's wall conditions (a
        prescribed value becomes g = 0: where the rigid state exists, g_loc = 0 there).
        Dense eigenvalues (the operator is small) of L with its boundary and interface
        rows eliminated, on the host.
        """
        return self.growth_rate_if(scene, material, tau0, jnp.asarray(True))

    def growth_rate_if(self, scene, material, tau0, wanted):
        """`growth_rate` where `wanted`, else 1.0: one host call for a whole batch, which
        skips the members that do not need it (the eigenvalues cost, the call not)."""
        def on_host():
            L, B = self._operator(scene, material, tau0)
            return jax.pure_callback(_largest_eigenvalues, jax.ShapeDtypeStruct((), L.dtype),
                                     L, B, wanted, vmap_method="broadcast_all")

        # Unbatched, `cond` skips the host call; under vmap it becomes a select and the
        # one batched call skips the members that do not want it.
        return jax.lax.cond(wanted, on_host, lambda: jnp.asarray(1.0, dtype=float))

    def _local_state(self, scene, material, tau0):
        """Local-rheology fluidity on the nodes split at tau0 / G, floored at g_init."""
        _, ys, _ = self._pieces(scene, tau0 / scene.G)
        floor = 1e-2 * scene.g_scale()
        parts = []
        for y in ys:
            P = scene.pressure(y)
            mu = phys.stress_ratio(tau0 - scene.G * y, P)
            parts.append(jnp.maximum(phys.local_fluidity(mu, P, material, scene), floor))
        return jnp.concatenate(parts)

    def guess(self, theta):
        """Local rheology, with tau0 balanced by bisection ("auto" or "local"), or "flat"
        (g uniform at g_init, tau0 = G H / 2); PTC starts with a step of one relaxation
        time unless `first_step` says otherwise (inf: Newton's method)."""
        scene, material = theta
        g_s, tau_s = self._scales(scene, material)
        dt = jnp.asarray(1.0 if self.first_step is None else self.first_step, float)
        if self.start == "flat":
            g = jnp.full(2 * self.n + 2, 1e-2 * scene.g_scale())
            tau0 = 0.5 * scene.G * scene.H
            return jnp.concatenate([g / g_s, (tau0 / tau_s)[None]]), dt

        def imbalance(tau0):
            return tau0 - self._tau0_from(self._local_state(scene, material, tau0), scene, tau0)

        GH = scene.G * scene.H
        tau0 = bisect_increasing(imbalance, 0.02 * GH, 0.98 * GH, 40)
        g = self._local_state(scene, material, tau0)
        return jnp.concatenate([g / g_s, (tau0 / tau_s)[None]]), dt

    def mass(self):
        n = self.n
        m = jnp.zeros(2 * n + 3)
        return m.at[1:n].set(1.0).at[n + 2:2 * n + 1].set(1.0)

    def is_rigid(self, z, theta):
        return jnp.max(jnp.abs(z[:-1])) < 1e-10

    def residual(self, z, theta):
        scene, material = theta
        g_s, tau_s = self._scales(scene, material)
        n, N = self.n, self.n + 1
        tau0 = tau_s * z[-1]
        cb, ys, jacs = self._pieces(scene, tau0 / scene.G)
        parts = (z[:N], z[N:-1])
        rates, slopes, u_top = [], [], 0.0
        for zp, y, jac in zip(parts, ys, jacs, strict=True):
            g = g_s * zp
            P = scene.pressure(y)
            tau = tau0 - scene.G * y
            mu = phys.stress_ratio(tau, P)
            rate = phys.fluidity_rate(g, jac**2 * (cb.D2 @ g), mu, P, material, scene)
            rates.append(rate[1:-1] / g_s)
            slopes.append(jac * (cb.D @ zp) / (n**2 * 2.0 / scene.H))
            u_top = u_top + jnp.dot(cb.weights, phys.shear_rate(g, tau, P)) / jac
        mu_w = 0.5 * scene.G * scene.H / scene.Pw
        u_scale = g_s * mu_w * scene.H
        bottom = wall_row(scene.g_bottom, parts[0][0], slopes[0][0], tau0,
                           scene.pressure(0.0), g_s, material, scene)
        top = wall_row(scene.g_top, parts[1][-1], slopes[1][-1], tau0 - scene.G * scene.H,
                        scene.Pw, g_s, material, scene)
        # Rows line up with the unknowns (see `mass`): wall, interior, interface (value and
        # slope), interior, wall, constraint.
        return jnp.concatenate([
            bottom[None], rates[0], (parts[0][-1] - parts[1][0])[None],
            (slopes[0][-1] - slopes[1][0])[None], rates[1], top[None],
            (u_top / u_scale)[None],
        ])

    def fields(self, z, theta, y):
        """u, g, tau, P at heights y: each point is interpolated on its own piece."""
        scene, material = theta
        N = self.n + 1
        tau0 = self.stress(z, theta)
        y_star = tau0 / scene.G
        cb, ys, jacs = self._pieces(scene, y_star)
        g_all = self.nodal_fluidity(z, theta)
        out_u, out_g = [], []
        u_base = 0.0
        for k, (gp, yn, jac) in enumerate(zip((g_all[:N], g_all[N:]), ys, jacs, strict=True)):
            Pn = scene.pressure(yn)
            un = u_base + (cb.cumulative @ phys.shear_rate(gp, tau0 - scene.G * yn, Pn)) / jac
            u_base = un[-1]
            x = jac * (y - yn[0]) - 1.0
            E = interpolation_matrix(jnp.clip(x, -1.0, 1.0), self.n)
            out_u.append(E @ un)
            out_g.append(E @ gp)
        lower = y <= y_star
        u = jnp.where(lower, out_u[0], out_u[1])
        g = jnp.where(lower, out_g[0], out_g[1])
        return u, g, tau0 - scene.G * y, scene.pressure(y)
