"""pinn: a small, general physics-informed neural network engine in JAX.

It knows no granular physics; `calib` builds its NGF problems on it. The pieces:

* networks: `MLP` (tanh, Glorot initialisation, optional `FourierFeatures`);
* scaling and hard constraints: `Affine`, `Field` (input scaling, output transform);
* trainable scalars: `Positive` (log-parameterised), `Real`;
* collocation points: `uniform`, `stratified`, `grid`, and `residual_adaptive` (RAD);
* derivatives: `derivative`, `value_and_derivatives` (forward mode);
* the loss: `Term`, `Loss` (weighted residual, IC, BC and data terms);
* training: `train` (Adam then L-BFGS, compiled chunks, early stopping, progress);
* diagnostics: `check_gradients`, `gradient_ratios`, `NegligibleGradientWarning`.

Like `calib`, it expects float64 (`jax.config.update("jax_enable_x64", True)` in the
entry point) and never changes JAX's configuration itself.
"""

from ._derivatives import derivative as derivative
from ._derivatives import value_and_derivatives as value_and_derivatives
from ._diagnostics import NegligibleGradientWarning as NegligibleGradientWarning
from ._diagnostics import check_gradients as check_gradients
from ._diagnostics import gradient_ratios as gradient_ratios
from ._losses import Loss as Loss
from ._losses import Term as Term
from ._networks import MLP as MLP
from ._networks import FourierFeatures as FourierFeatures
from ._params import Positive as Positive
from ._params import Real as Real
from ._params import values as values
from ._sampling import grid as grid
from ._sampling import residual_adaptive as residual_adaptive
from ._sampling import stratified as stratified
from ._sampling import uniform as uniform
from ._scaling import Affine as Affine
from ._scaling import Field as Field
from ._training import TrainInfo as TrainInfo
from ._training import evaluate as evaluate
from ._training import train as train
