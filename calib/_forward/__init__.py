"""The core and the shared numerics: the NGF equations written once (`physics`), the
material (`params`), status codes, the spectral discretisation (`chebyshev`, `newton`),
the steady and transient machinery (`steady`, `transient`), the models a user picks
(`models`), `solution`, wall slip, the store of compiled programs (`aot`) and the
registry of in-process caches (`caches`). It imports no other floor of calib.
"""
