"""The scenes: each owns its geometry, pressure, stress law, wall kinematics, scales and
Chebyshev layout (`planar`: the base class, shear and channel; `couette`, `incline`,
`hstop` for H_stop data; `boundary`: the fluidity wall conditions).
"""
