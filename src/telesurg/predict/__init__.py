"""Predictors that reconstruct an impaired tele-operation stream (paper section 3.1).

One interface, :class:`Predictor`: ``reset(y0, t0_s)``, then at every receive
tick ``step(t_s, y_or_None, aux=None) -> reconstruction`` with the
reconstruction's covariance in ``predictor.cov``.  A received sample that the
predictor accepts is rendered as-is; the predictor fills the ticks where
nothing arrived or the sample was rejected.

PED (the expert model as prior knowledge, :mod:`telesurg.predict._ped_force`, :mod:`telesurg.predict._ped_position`):

* :class:`PEDForcePredictor` -- the wrench stream at the master (knows its depth);
* :class:`PEDPositionPredictor` -- the position stream at the slave (knows its force);
* :class:`AheadForcePredictor` -- the wrench stream at the master, predicted ahead of the delay from the
  received sample's age and the master's own depth (:mod:`telesurg.predict._ahead`).

Baselines (fields independent, no expert model):

* :class:`HoldPredictor` -- zero-order hold;
* :class:`LinearPredictor` -- linear extrapolation, optional horizon cap;
* :class:`KalmanPredictor` -- the paper's EKF baseline (CV / CA, Joseph form),
  dropping only non-finite values;
* :class:`GatedKalmanPredictor` -- the same filter with innovation gating,
  jump recovery and gap inflation: the strong baseline.

Ablations of PED's force predictor (what its parts add, ``docs/predictors.md``):

* :class:`GatedBreakthroughPredictor` -- the gated filter with PED's
  breakthrough rule (the training breakthroughs, no mixture);
* :class:`DepthResidualPredictor` -- the gated filter on the residual of a
  smoothing-spline regression of force on depth (:func:`fit_depth_regression`);
* ``PEDForcePredictor(use_depth=False)`` -- PED without the master's depth.

:class:`GapAdaptivePredictor` renders one of a bank of predictors, each tuned
for one loss model, chosen by the gaps the receiver has seen.

:func:`run_stream` feeds an :class:`~telesurg.channel.ImpairedStream` tick by
tick; :func:`run_batch` gives the same result for many streams at once through
vectorised kernels (bit for bit); :func:`tune` grid-searches parameters on
training streams only.

Example
-------
>>> import numpy as np
>>> from telesurg.channel import BernoulliLoss, ChannelConfig, impair
>>> from telesurg.predict import GatedKalmanPredictor, rms, run_stream
>>> truth = np.cumsum(np.full((2000, 3), 0.01), axis=0)
>>> imp = impair(truth, ChannelConfig(loss=BernoulliLoss(0.1)), np.random.default_rng(0))
>>> rec = run_stream(GatedKalmanPredictor(q=10.0, r=1e-4), imp, np.arange(2000) * 1e-3)
>>> rms(rec, truth) < 1e-3
True
"""

from ._adaptive import GapAdaptivePredictor
from ._ahead import AheadForcePredictor, ahead_aux
from ._base import MAX_ABS, Predictor
from ._depth_residual import DepthResidualPredictor, fit_depth_regression
from ._gated import GatedKalmanPredictor
from ._gated_breakthrough import GatedBreakthroughPredictor
from ._kalman import KalmanPredictor, kinematic_transition
from ._ped_force import PEDForcePredictor
from ._ped_position import PEDPositionPredictor
from ._run import rms, rms_per_field, run_batch, run_stream, start_value
from ._simple import HoldPredictor, LinearPredictor
from ._tuning import TunedResult, tune

__all__ = [
    "MAX_ABS",
    "DepthResidualPredictor",
    "GapAdaptivePredictor",
    "GatedBreakthroughPredictor",
    "AheadForcePredictor",
    "GatedKalmanPredictor",
    "HoldPredictor",
    "KalmanPredictor",
    "LinearPredictor",
    "PEDForcePredictor",
    "PEDPositionPredictor",
    "Predictor",
    "TunedResult",
    "ahead_aux",
    "fit_depth_regression",
    "kinematic_transition",
    "rms",
    "rms_per_field",
    "run_batch",
    "run_stream",
    "start_value",
    "tune",
]
