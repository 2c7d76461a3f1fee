"""ngf-calib: Bayesian inverse calibration of the nonlocal granular fluidity (NGF) model.

The solvers need float64. Turn it on once, in your entry point, before any JAX
array is made::

    import jax
    jax.config.update("jax_enable_x64", True)

The package never changes JAX's configuration on import; every public solver
raises a `RuntimeError` that says the above when float64 is off.
"""

import importlib.metadata

from . import dem as dem
from ._belief import Belief as Belief
from ._boundary import FluidityCondition as FluidityCondition
from ._boundary import LocalFluidity as LocalFluidity
from ._boundary import ZeroFluidity as ZeroFluidity
from ._boundary import ZeroFlux as ZeroFlux
from ._candidates import Candidate as Candidate
from ._candidates import design_grid as design_grid
from ._candidates import read_candidates as read_candidates
from ._checks import compare as compare
from ._couette import Couette as Couette
from ._data import Data as Data
from ._design import DesignTable as DesignTable
from ._design import Fisher as Fisher
from ._design import NestedMC as NestedMC
from ._design import design as design
from ._fit import NotIdentifiableError as NotIdentifiableError
from ._fit import fit as fit
from ._hstop import HStopData as HStopData
from ._incline import Incline as Incline
from ._incline import h_stop as h_stop
from ._many import fit_many as fit_many
from ._methods import MAP as MAP
from ._methods import NUTS as NUTS
from ._methods import PINN as PINN
from ._models import Inertial as Inertial
from ._models import QuasiStatic as QuasiStatic
from ._models import Steady as Steady
from ._noise import GPDiscrepancy as GPDiscrepancy
from ._noise import KnownNoise as KnownNoise
from ._noise import NoiseFloor as NoiseFloor
from ._noise import ScaledNoise as ScaledNoise
from ._noise import StudentT as StudentT
from ._params import Material as Material
from ._pinn import PinnBranchError as PinnBranchError
from ._pinn import PinnCollapseError as PinnCollapseError
from ._pinn import PinnEstimate as PinnEstimate
from ._pinn import pinn_estimate as pinn_estimate
from ._pinn import pinn_forward as pinn_forward
from ._pinn_problems import Paper as Paper
from ._pinn_problems import Reduced as Reduced
from ._programs import clear_caches as clear_caches
from ._results import Fit as Fit
from ._sbc import Calibration as Calibration
from ._sbc import sbc as sbc
from ._scenes import Channel as Channel
from ._scenes import Shear as Shear
from ._slip import InferSlip as InferSlip
from ._solution import Solution as Solution
from ._solve import choose_model as choose_model
from ._solve import simulate as simulate
from ._solve import solve as solve
from ._status import SolverError as SolverError
from ._status import Status as Status

try:
    __version__ = importlib.metadata.version("ngf-calib")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"
