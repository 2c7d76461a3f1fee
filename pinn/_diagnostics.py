"""Is a trainable scalar identifiable from this loss? A gradient check.

When the residual that carries a coefficient is many orders of magnitude below the other
loss terms (a poorly scaled equation), the loss hardly depends on the coefficient: its
gradient vanishes next to those of the network weights, optimisers leave it where it
started or drift, and training "converges" to a wrong value with a small loss. This
module compares each scalar's gradient with the root-mean-square gradient of all the
other trained numbers and flags the negligible ones.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp

from ._params import is_scalar


class NegligibleGradientWarning(UserWarning):
    """A trainable scalar's gradient is negligible: the loss barely constrains it."""


def _name(path) -> str:
    key = path[-1] if path else None
    for attr in ("key", "name"):
        if hasattr(key, attr):
            return str(getattr(key, attr))
    return jax.tree_util.keystr(path)


def gradient_ratios(model, loss, batch) -> dict[str, float]:
    """{scalar name: |dL/d raw scalar| / rms(dL/d every other trained number)}.

    The raw scalar is what the optimiser moves (log value for `Positive`). Names are the
    scalars' keys in the model (e.g. "A" for `model.scalars["A"]`).
    """
    grads = eqx.filter_grad(lambda m: loss(m, batch)[0])(model)
    leaves = jax.tree_util.tree_flatten_with_path(grads, is_leaf=is_scalar)[0]
    scalars, others = {}, []
    for path, leaf in leaves:
        if is_scalar(leaf):
            scalars[_name(path)] = jnp.abs(jax.tree.leaves(leaf)[0])
        elif eqx.is_inexact_array(leaf):
            others.append(jnp.ravel(leaf))
    if not others:
        return {k: float("inf") for k in scalars}
    other = jnp.concatenate(others)
    rms = jnp.sqrt(jnp.mean(jnp.square(other)))
    return {k: float(v / jnp.maximum(rms, 1e-300)) for k, v in scalars.items()}


def check_gradients(model, loss, batch, *, rtol: float = 1e-5, where: str = "pinn",
                    warn: bool = True) -> dict[str, float]:
    """Warn (`NegligibleGradientWarning`) for every scalar whose gradient ratio is below
    `rtol`; return the ratios. Run it before training (and after Adam): a negligible
    ratio there means the scalar is not identifiable at this scaling."""
    ratios = gradient_ratios(model, loss, batch)
    weak = {k: v for k, v in ratios.items() if v < rtol}
    if weak and warn:
        listing = ", ".join(f"{k} ({v:.1e})" for k, v in weak.items())
        warnings.warn(
            f"{where}: the loss gradient with respect to {listing} is negligible next to "
            f"those of the network (ratio < {rtol:g}); the data and equations hardly "
            "constrain it and its estimate will not be trustworthy. Rescale the equations "
            "so that every loss term is O(1) (the residual that carries it is far smaller "
            "than the others).", NegligibleGradientWarning, stacklevel=2)
    return ratios
