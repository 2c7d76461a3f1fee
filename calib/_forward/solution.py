"""The full result of a forward solve."""

from __future__ import annotations

import equinox as eqx
from jaxtyping import Array, Float, Int

from .status import Status, message


class Solution(eqx.Module):
    """Fields at the requested heights (and times) with the outcome of the solve.

    Steady fields have shape (n,) for n positions; transient ones (len(t), n); a solve
    vmapped over parameters or scenes adds leading batch axes (the "*batch" of the
    annotations).

    Attributes:
        positions: the (n, dim) positions [m] of the fields (`scene.dim` coordinates each;
            `y` is their one coordinate in a 1D scene: heights, radii, distances).
        t: times [s] (None for a steady state).
        u: velocity [m/s]; g: fluidity [1/s]; tau: shear stress [Pa];
        P: pressure [Pa]; mu: stress ratio |tau| / P; inertial_number: |du/dy| d / sqrt(P / rho_s).
        status: `Status` code(s); see `calib.Status` and `.message`.
        iterations: Newton/PTC iterations (steady) or accepted time steps (transient).
        model: the model that produced it ("steady", "quasistatic", "inertial").
        reason: why that model was used.
    """

    positions: Float[Array, "*batch n dim"]
    t: Float[Array, "*batch nt"] | None
    u: Float[Array, "*batch n"]  # "*batch nt n" for a transient
    g: Float[Array, "*batch n"]
    tau: Float[Array, "*batch n"]
    P: Float[Array, "*batch n"]
    mu: Float[Array, "*batch n"]
    inertial_number: Float[Array, "*batch n"]
    status: Int[Array, "*batch"]
    iterations: Int[Array, "*batch"]
    model: str = eqx.field(static=True)
    reason: str = eqx.field(static=True)

    @property
    def y(self) -> Float[Array, "*batch n"]:
        """The one coordinate of the positions of a 1D scene (every scene so far): the
        heights [m] (`calib.Couette`: radii; `calib.Chute`: distances across the gap)."""
        if self.positions.shape[-1] != 1:
            raise AttributeError(f"Solution.y: the positions have {self.positions.shape[-1]} "
                                 "coordinates; read Solution.positions")
        return self.positions[..., 0]

    @property
    def ok(self) -> bool:
        """True when every solve succeeded (needs concrete values)."""
        return bool((self.status == Status.SUCCESS).all())

    @property
    def message(self) -> str:
        """What the status says, for a single solve."""
        return message(int(self.status))
