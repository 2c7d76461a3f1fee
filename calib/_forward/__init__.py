"""The forward problem: the NGF equations written once (`physics`), the material
(`params`), the spectral discretisation (`chebyshev`, `newton`), the steady and transient
solvers (`steady`, `transient`), the models a user picks (`models`), `calib.solve` and
`calib.simulate` (`solve`, `solution`, `status`), sensitivities and wall slip.
"""
