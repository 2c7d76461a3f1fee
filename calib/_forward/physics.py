"""The NGF equations of docs/model.md, written once and used by every solver.

Planar scenes: u(y, t), shear stress tau(y, t) and fluidity g(y, t) >= 0, with
the lithostatic pressure P(y). References: K. Kamrin & G. Koval, PRL 108,
178301 (2012); D. L. Henann & K. Kamrin, PNAS 110, 6730 (2013).
"""

from __future__ import annotations

import jax.numpy as jnp


def stress_ratio(tau, P):
    """mu = |tau| / P."""
    return jnp.abs(tau) / P


def shear_rate(g, tau, P):
    """The constitutive law du/dy = g tau / P (i.e. g = |gamma_dot| / mu)."""
    return g * tau / P


def fluidity_source(g, mu, P, material, scene):
    """Local part of the fluidity equation: -(mu_s - mu) g - b sqrt(rho_s d^2 / P) mu g^2."""
    rate_term = material.b * jnp.sqrt(scene.rho_s * scene.d**2 / P) * mu * g**2
    return -(material.mu_s - mu) * g - rate_term


def fluidity_rate(g, g_yy, mu, P, material, scene):
    """t0 dg/dt = A^2 d^2 g_yy - (mu_s - mu) g - b sqrt(rho_s d^2 / P) mu g^2."""
    diffusion = (material.A * scene.d) ** 2 * g_yy
    return diffusion + fluidity_source(g, mu, P, material, scene)


def local_fluidity(mu, P, material, scene):
    """Local rheology g_loc = sqrt(P / (rho_s d^2)) (mu - mu_s) / (b mu) for mu > mu_s, else 0."""
    excess = jnp.maximum(mu - material.mu_s, 0.0)
    scale = jnp.sqrt(P / (scene.rho_s * scene.d**2))
    return scale * excess / (material.b * jnp.maximum(mu, 1e-300))


def inertial_number(gamma_dot, P, scene):
    """I = |gamma_dot| d / sqrt(P / rho_s)."""
    return jnp.abs(gamma_dot) * scene.d / jnp.sqrt(P / scene.rho_s)
