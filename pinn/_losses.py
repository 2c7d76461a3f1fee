"""The PINN loss: a weighted sum of mean squared residuals.

    L = sum_k w_k mean_i r_k(x_i)^2

over terms k of four kinds — the PDE residual on collocation points, the initial and
boundary conditions, and data misfits (Raissi, Perdikaris & Karniadakis, J. Comput.
Phys. 378, 686 (2019)). Each term is a function `residual(model, points) -> array`;
the points (or data) it sees come from the batch under the term's name, so Adam can
resample collocation points every step while L-BFGS keeps them fixed.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp

KINDS = ("residual", "ic", "bc", "data")


class Term(eqx.Module):
    """One loss term.

    Args:
        residual: `residual(model, points) -> array` of dimensionless residuals (any
            shape); the term's value is their mean square.
        weight: its weight w_k (e.g. 50 for initial and 20 for boundary conditions, as in
            Mahmoudabadbozchelou et al., nn-PINNs, 2022).
        kind: "residual", "ic", "bc" or "data" — for reports only.
    """

    residual: Callable = eqx.field(static=True)
    weight: float = eqx.field(static=True, default=1.0)
    kind: str = eqx.field(static=True, default="residual")

    def __check_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"pinn.Term: `kind` must be one of {KINDS}, got {self.kind!r}")
        if not self.weight >= 0:
            raise ValueError(f"pinn.Term: `weight` must be non-negative, got {self.weight}")


class Loss(eqx.Module):
    """A weighted sum of named `Term`s; `loss(model, batch) -> (total, {name: mean square})`."""

    terms: dict[str, Term]

    def __check_init__(self):
        if not self.terms:
            raise ValueError("pinn.Loss: `terms` is empty")

    def __call__(self, model, batch: dict):
        missing = set(self.terms) - set(batch)
        if missing:
            raise ValueError(f"pinn.Loss: the batch lacks points for the term(s) "
                             f"{sorted(missing)}")
        parts = {name: jnp.mean(jnp.square(term.residual(model, batch[name])))
                 for name, term in self.terms.items()}
        total = sum(self.terms[name].weight * value for name, value in parts.items())
        return total, parts
