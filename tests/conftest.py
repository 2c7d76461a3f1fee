import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

import calib  # noqa: E402

SHEAR_CASE = dict(A=0.83, mu_s=0.205, b=1.35)  # the paper's first inverse case
CHANNEL_CASE = dict(A=0.48, mu_s=0.382, b=0.938)  # Henann & Kamrin's glass beads

# MODEL.md: the paper's Table 1 and the forward shear cases.
PAPER_SHEAR_CASES = [
    dict(A=0.83, mu_s=0.205, b=1.35),
    dict(A=0.84, mu_s=0.290, b=1.50),
    dict(A=0.85, mu_s=0.245, b=1.35),
    dict(A=1.03, mu_s=0.145, b=1.20),
    dict(A=1.05, mu_s=0.106, b=1.25),
    dict(A=0.97, mu_s=0.145, b=1.20),
]


@pytest.fixture
def shear():
    return calib.Shear()


@pytest.fixture
def channel():
    return calib.Channel()
