"""pinn: a small, general physics-informed neural network engine in JAX.

It knows no granular physics; `calib` builds its NGF problems on it. The engine
arrives with its own issue; this package is empty until then.
"""
