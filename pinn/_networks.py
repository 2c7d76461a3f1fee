"""Fully connected networks: an MLP with Glorot initialisation and optional Fourier features.

References: X. Glorot & Y. Bengio, AISTATS 2010 (initialisation); M. Tancik et al.,
NeurIPS 2020 (random Fourier features against the spectral bias of tanh networks).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray


def _glorot_linear(in_size: int, out_size: int, *, key: PRNGKeyArray) -> eqx.nn.Linear:
    """A linear layer with Glorot-normal weights and zero bias (equinox defaults to a
    uniform LeCun-like scheme; PINN practice, and the paper, use Glorot)."""
    layer = eqx.nn.Linear(in_size, out_size, key=key)
    std = jnp.sqrt(2.0 / (in_size + out_size))
    weight = std * jax.random.normal(key, (out_size, in_size))
    return eqx.tree_at(lambda lin: (lin.weight, lin.bias), layer, (weight, jnp.zeros(out_size)))


class FourierFeatures(eqx.Module):
    """x -> [cos(2 pi B x), sin(2 pi B x)] with a fixed random matrix B ~ N(0, scale^2).

    B is not trained (a stop-gradient keeps optimisers off it), so the features are a
    fixed change of basis that lets a tanh network represent fine scales.
    """

    B: Float[Array, "n_features n_in"]

    def __init__(self, in_size: int, n_features: int, scale: float = 1.0, *,
                 key: PRNGKeyArray):
        if n_features < 1:
            raise ValueError(f"pinn.FourierFeatures: `n_features` must be >= 1, got {n_features}")
        self.B = scale * jax.random.normal(key, (n_features, in_size))

    @property
    def out_size(self) -> int:
        return 2 * self.B.shape[0]

    def __call__(self, x: Float[Array, " n_in"]) -> Float[Array, " n_out"]:
        z = 2 * jnp.pi * jax.lax.stop_gradient(self.B) @ x
        return jnp.concatenate([jnp.cos(z), jnp.sin(z)])


class MLP(eqx.Module):
    """A fully connected network R^in -> R^out: `depth` hidden layers of `width` units.

    Args:
        in_size, out_size: input and output dimensions.
        width: units per hidden layer; depth: number of hidden layers (>= 1).
        activation: hidden activation (tanh).
        fourier: optional number of random Fourier features in front of the first layer
            (None: the raw inputs), with standard deviation `fourier_scale`.
        key: PRNG key (keyword only; the same key gives the same network).
    """

    layers: tuple[eqx.nn.Linear, ...]
    features: FourierFeatures | None
    activation: Callable = eqx.field(static=True)

    def __init__(self, in_size: int, out_size: int, width: int = 32, depth: int = 3, *,
                 activation: Callable = jnp.tanh, fourier: int | None = None,
                 fourier_scale: float = 1.0, key: PRNGKeyArray):
        for name, value in (("in_size", in_size), ("out_size", out_size), ("width", width),
                            ("depth", depth)):
            if int(value) != value or value < 1:
                raise ValueError(f"pinn.MLP: `{name}` must be a positive integer, got {value!r}")
        fkey, *keys = jax.random.split(key, depth + 2)
        if fourier is not None:
            self.features = FourierFeatures(in_size, fourier, fourier_scale, key=fkey)
            first = self.features.out_size
        else:
            self.features = None
            first = in_size
        sizes: Sequence[int] = [first] + [width] * depth + [out_size]
        self.layers = tuple(_glorot_linear(a, b, key=k)
                            for a, b, k in zip(sizes[:-1], sizes[1:], keys, strict=True))
        self.activation = activation

    def __call__(self, x: Float[Array, " n_in"]) -> Float[Array, " n_out"]:
        h = x if self.features is None else self.features(x)
        for layer in self.layers[:-1]:
            h = self.activation(layer(h))
        return self.layers[-1](h)
