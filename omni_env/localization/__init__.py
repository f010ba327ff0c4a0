"""Localization: the paper's "remote application" (sections IV.C-D and V).

Expected readings from the prior (eq. 6-8), absolute pose from IR pairs (eq. 9, 10, 12), fusion
(eq. 11) and the pose EKF (eq. 14-21), for one robot (:class:`Localizer`, on filterpy) and for a
batch (:func:`localize_step`, fused numba kernels; :func:`localize_step_numpy` is its numpy
reference). See ``docs/localization.md``.
"""

from .ekf import OdometryNoise, PoseEKF, ekf_predict, ekf_update, odometry_covariance, process_noise
from .expected import expected_readings
from .fusion import fuse
from .localizer import (
    AbsoluteFix,
    Estimate,
    Localizer,
    LocalizerConfig,
    LocalizerModel,
    absolute_pose,
    localize_step,
    localize_step_numpy,
    odometry,
)
from .pairs import PairEstimates, PairGates, PairGeometry, pair_estimates

__all__ = [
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
    "ekf_predict",
    "ekf_update",
    "expected_readings",
    "fuse",
    "localize_step",
    "localize_step_numpy",
    "odometry",
    "odometry_covariance",
    "pair_estimates",
    "process_noise",
]
