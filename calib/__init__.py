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
from ._design.belief import Belief as Belief
from ._design.candidates import Candidate as Candidate
from ._design.candidates import design_grid as design_grid
from ._design.candidates import read_candidates as read_candidates
from ._design.design import DesignTable as DesignTable
from ._design.design import Fisher as Fisher
from ._design.design import NestedMC as NestedMC
from ._design.design import design as design
from ._forward.caches import clear_caches as clear_caches
from ._forward.models import Inertial as Inertial
from ._forward.models import QuasiStatic as QuasiStatic
from ._forward.models import Steady as Steady
from ._forward.params import Material as Material
from ._forward.slip import InferSlip as InferSlip
from ._forward.solution import Solution as Solution
from ._forward.status import SolverError as SolverError
from ._forward.status import Status as Status
from ._inference.checks import compare as compare
from ._inference.fit import NotIdentifiableError as NotIdentifiableError
from ._inference.fit import fit as fit
from ._inference.many import fit_many as fit_many
from ._inference.methods import MAP as MAP
from ._inference.methods import NUTS as NUTS
from ._inference.methods import PINN as PINN
from ._inference.results import Fit as Fit
from ._inference.sbc import Calibration as Calibration
from ._inference.sbc import sbc as sbc
from ._observations.data import Data as Data
from ._observations.hstop import HStopData as HStopData
from ._observations.noise import GPDiscrepancy as GPDiscrepancy
from ._observations.noise import KnownNoise as KnownNoise
from ._observations.noise import NoiseFloor as NoiseFloor
from ._observations.noise import ScaledNoise as ScaledNoise
from ._observations.noise import StudentT as StudentT
from ._pinn.ngf import PinnBranchError as PinnBranchError
from ._pinn.ngf import PinnCollapseError as PinnCollapseError
from ._pinn.ngf import PinnEstimate as PinnEstimate
from ._pinn.ngf import pinn_estimate as pinn_estimate
from ._pinn.ngf import pinn_forward as pinn_forward
from ._pinn.problems import Paper as Paper
from ._pinn.problems import Reduced as Reduced
from ._scenes.boundary import FluidityCondition as FluidityCondition
from ._scenes.boundary import LocalFluidity as LocalFluidity
from ._scenes.boundary import ZeroFluidity as ZeroFluidity
from ._scenes.boundary import ZeroFlux as ZeroFlux
from ._scenes.chute import Chute as Chute
from ._scenes.couette import Couette as Couette
from ._scenes.incline import Incline as Incline
from ._scenes.incline import h_stop as h_stop
from ._scenes.planar import Channel as Channel
from ._scenes.planar import Shear as Shear
from ._solve import choose_model as choose_model
from ._solve import simulate as simulate
from ._solve import solve as solve

try:
    __version__ = importlib.metadata.version("ngf-calib")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"
