"""Localization: the paper's "remote application" (sections IV.C-D and V).

Expected readings from the prior (eq. 6-8), absolute pose from IR pairs (eq. 9, 10, 12), fusion
(eq. 11) and the pose EKF (eq. 14-21), for one robot (:class:`Localizer`, on filterpy) and for a
batch (:func:`localize_step`, the batched numpy EKF). The equations live in the model tier
(``omni_env.model.ekf``, ``.pairs``, ``.fusion``, ``.expected``), re-exported here as the
localization API; the fused engine runs the same equations in ``omni_env.engine.localizer``.
See ``docs/localization.md``.
"""

from ..model.ekf import (
    CALIBRATION_NAMES,
    DRIFT_NAMES,
    OdometryNoise,
    PoseEKF,
    drift_correction,
    ekf_predict,
    ekf_update,
    odometry_covariance,
    process_noise,
)
from ..model.expected import expected_readings
from ..model.fusion import fuse
from ..model.pairs import PairEstimates, PairGates, PairGeometry, pair_estimates
from .localizer import (
    MAX_LATENCY_PERIODS,
    AbsoluteFix,
    Estimate,
    Localizer,
    LocalizerConfig,
    LocalizerModel,
    absolute_pose,
    drift_prior_std,
    latency_rate,
    latency_weights,
    localize_step,
    odometry,
)

__all__ = [
    "CALIBRATION_NAMES",
    "DRIFT_NAMES",
    "MAX_LATENCY_PERIODS",
    "AbsoluteFix",
    "Estimate",
    "Localizer",
    "LocalizerConfig",
    "LocalizerModel",
    "OdometryNoise",
    "PairEstimates",
    "PairGates",
    "PairGeometry",
    "PoseEKF",
    "absolute_pose",
    "drift_correction",
    "drift_prior_std",
    "ekf_predict",
    "ekf_update",
    "expected_readings",
    "fuse",
    "latency_rate",
    "latency_weights",
    "localize_step",
    "odometry",
    "odometry_covariance",
    "pair_estimates",
    "process_noise",
]
