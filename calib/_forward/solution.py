"""The full result of a forward solve."""

from __future__ import annotations

import equinox as eqx
from jaxtyping import Array, Float, Int

from .status import Status, message


class Solution(eqx.Module):
    """Fields at the requested heights (and times) with the outcome of the solve.

    Steady fields have shape (len(y),); transient ones (len(t), len(y)); a solve vmapped
    over parameters or scenes adds leading batch axes (the "*batch" of the annotations).

    Attributes:
        y, t: heights [m] and times [s] (t is None for a steady state).
        u: velocity [m/s]; g: fluidity [1/s]; tau: shear stress [Pa];
        P: pressure [Pa]; mu: stress ratio |tau| / P; inertial_number: |du/dy| d / sqrt(P / rho_s).
        status: `Status` code(s); see `calib.Status` and `.message`.
        iterations: Newton/PTC iterations (steady) or accepted time steps (transient).
        model: the model that produced it ("steady", "quasistatic", "inertial").
        reason: why that model was used.
    """

    y: Float[Array, "*batch ny"]
    t: Float[Array, "*batch nt"] | None
    u: Float[Array, "*batch ny"]  # "*batch nt ny" for a transient
    g: Float[Array, "*batch ny"]
    tau: Float[Array, "*batch ny"]
    P: Float[Array, "*batch ny"]
    mu: Float[Array, "*batch ny"]
    inertial_number: Float[Array, "*batch ny"]
    status: Int[Array, "*batch"]
    iterations: Int[Array, "*batch"]
    model: str = eqx.field(static=True)
    reason: str = eqx.field(static=True)

    @property
    def ok(self) -> bool:
        """True when every solve succeeded (needs concrete values)."""
        return bool((self.status == Status.SUCCESS).all())

    @property
    def message(self) -> str:
        """What the status says, for a single solve."""
        return message(int(self.status))
