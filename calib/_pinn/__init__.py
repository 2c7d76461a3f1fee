"""The NGF problems on the general `pinn` engine (`problems`: the reduced and the paper's
formulations) and the PINN forward solves and estimates (`ngf`).
"""
