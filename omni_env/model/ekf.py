"""The pose EKF (paper section V, eq. 14-21): filterpy for one robot, pure numpy for a batch.

State ``x = (x, y, theta)`` in the world frame [m, m, rad], always a 1-D array (3,) (batched:
(N, 3)); covariance ``P`` (3, 3) (batched: (N, 3, 3)).

Predict (eq. 14-18): ``x <- motion_model(x, delta)`` (the odometry displacement integrated over
the period with the midpoint rule), ``P <- F P F^T + Q`` with ``F = motion_jacobian(x, delta)``,
the true Jacobian of that model (the printed eq. 15 drops the wheel-speed factors; see
docs/localization.md).

Q (the model, documented in docs/localization.md): the odometry displacement is
``delta = M^-1 s`` (inverse of eq. 13, ``s`` = wheel rim travel over the period), and each wheel's
travel is uncertain by encoder quantization (one count, uniform: ``count^2 / 12``) and by slip
proportional to the travel (``(slip * |s_i|)^2``), independently per wheel:

    W = diag(count^2 / 12 + (slip * |s_i|)^2)
    Q = G M^-1 W M^-T G^T + diag(q_xy^2, q_xy^2, q_theta^2)

with ``G = motion_jacobian_delta(x, delta)`` and a small constant process noise for what the
midpoint model leaves out (speed changes inside the period).

Update (eq. 19-21): H = I restricted to the components of the fused absolute pose with finite
variance (R and H shrink to those rows and columns; R is the fused pose's covariance, whose
off-diagonal terms carry the position-angle correlation of each pair); the heading innovation is
wrapped (filterpy's ``residual`` hook), the heading is wrapped after the update, and P is updated
in Joseph form (filterpy's ``update`` does: ``P = (I-KH) P (I-KH)^T + K R K^T``) and
symmetrized.

Odometry drift calibration (docs/localization.md, "Odometry drift calibration"): optionally the
state is augmented with seven constant calibration states ``kappa`` (:data:`DRIFT_NAMES`), the
entries of the wheel errors' linear map that matter (true displacement ``A delta``,
``K = A - I``): the heading row ``(k_x [rad/m], k_y [rad/m], k_th [-]) = K[2, :]`` and the
translation block ``(t_xx, t_xy, t_yx, t_yy) [-] = K[:2, :2]``; the translation a rotation
gives, ``K[:2, 2]`` (about 1 mm per radian turned for the tolerances of docs/localization.md),
is left out. The odometry becomes ``delta' = (I + K) delta`` (:func:`drift_correction`)
wherever ``delta`` enters the model (eq. 14-18). The state is then
``(x, y, theta, kappa)`` (11,), P (11, 11); kappa has no process noise and its prior is
N(0, ``drift_cov``).

IR latency state (docs/localization.md, "The latency state"): kappa's last entry ``d_tau`` [s]
is the readings' true age minus the stated one (``LocalizerConfig.ir_latency``), a constant of
the unit like the drift. The odometry does not depend on it (its column of ``drift_input`` is
zero); the fix does: moved forward from the sample time over the estimated latency, it is off by
about ``-d_tau`` times the motion's rate then, so the update's H is ``[I 0 h]`` with
``h = d fix / d d_tau`` [m/s, m/s, rad/s] (``lat_col`` of :func:`ekf_update`). With a prior of
0 (no latency, or no stated spread) it stays 0 and H is ``[I 0]``: the pose alone is measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from ..robot import WheelParams
from .kinematics import motion_jacobian, motion_jacobian_delta, motion_model, wrap_angle

__all__ = [
    "CALIBRATED_STATES",
    "CALIBRATION_NAMES",
    "CALIBRATION_STATES",
    "DRIFT_NAMES",
    "DRIFT_STATES",
    "LATENCY_STATE",
    "OdometryNoise",
    "PoseEKF",
    "drift_correction",
    "drift_input",
    "drift_matrix",
    "drift_jacobian",
    "ekf_predict",
    "ekf_update",
    "odometry_covariance",
    "process_noise",
]


# the odometry drift calibration states (module docstring): K = A - I's heading row [rad/m, rad/m,
# -], then its translation block [-]
DRIFT_NAMES = ("k_x", "k_y", "k_th", "t_xx", "t_xy", "t_yx", "t_yy")
DRIFT_STATES = len(DRIFT_NAMES)
# kappa: the drift states, then the IR latency offset d_tau [s] (module docstring)
CALIBRATION_NAMES = (*DRIFT_NAMES, "d_tau")
CALIBRATION_STATES = len(CALIBRATION_NAMES)
LATENCY_STATE = DRIFT_STATES  # d_tau's index in kappa
CALIBRATED_STATES = 3 + CALIBRATION_STATES  # the calibrated filter's state: the pose, then kappa


@dataclass(frozen=True)
class OdometryNoise:
    """Parameters of the process noise Q (see the module docstring)."""

    count: float  # [m] rim travel of one encoder count (quantization step)
    slip: float = 0.0  # [-] std of wheel slip relative to the wheel's travel in the period
    q_xy: float = 5e-5  # [m] std of unmodelled motion per period, x and y
    q_theta: float = 1e-4  # [rad] std of unmodelled rotation per period

    def __post_init__(self) -> None:
        if not (self.count > 0 and self.slip >= 0 and self.q_xy >= 0 and self.q_theta >= 0):
            raise ValueError(f"invalid odometry noise {self}")

    @classmethod
    def for_wheels(cls, wheels: WheelParams, **kw: float) -> OdometryNoise:
        return cls(count=wheels.metres_per_count, **kw)


def odometry_covariance(
    travel: np.ndarray, inv_wheel_matrix: np.ndarray, noise: OdometryNoise
) -> np.ndarray:
    """(..., 3, 3) covariance of the robot-frame displacement ``delta = M^-1 s`` from the wheel
    travel ``s`` (..., 3) [m]: ``M^-1 W M^-T`` with ``W = diag(count^2/12 + (slip |s_i|)^2)``."""
    s = np.asarray(travel, dtype=np.float64)
    w = noise.count**2 / 12.0 + (noise.slip * s) ** 2
    Minv = np.asarray(inv_wheel_matrix, dtype=np.float64)
    return np.einsum("ij,...j,kj->...ik", Minv, w, Minv)


def process_noise(
    pose: np.ndarray,
    delta: np.ndarray,
    travel: np.ndarray,
    inv_wheel_matrix: np.ndarray,
    noise: OdometryNoise,
    correction: np.ndarray | None = None,
) -> np.ndarray:
    """Q (..., 3, 3) for one period: ``G cov(delta) G^T + diag(q_xy^2, q_xy^2, q_theta^2)``.

    With drift calibration ``delta`` is the corrected displacement and ``correction`` (..., 3, 3)
    its Jacobian ``J`` in the odometry's (:func:`drift_correction`): cov(delta) = J C J^T."""
    G = motion_jacobian_delta(pose, delta)
    C = odometry_covariance(travel, inv_wheel_matrix, noise)
    if correction is not None:
        C = correction @ C @ np.swapaxes(correction, -1, -2)
    Q = G @ C @ np.swapaxes(G, -1, -2)
    Q = Q + np.diag([noise.q_xy**2, noise.q_xy**2, noise.q_theta**2])
    return 0.5 * (Q + np.swapaxes(Q, -1, -2))


def drift_matrix(kappa: np.ndarray) -> np.ndarray:
    """(..., 3, 3) ``K = A - I`` from the calibration states ``kappa`` (..., 7 or 8; the drift
    states :data:`DRIFT_NAMES` first): rows ``(t_xx, t_xy, 0)``, ``(t_yx, t_yy, 0)``, ``(k_x, k_y, k_th)``."""
    k = np.asarray(kappa, dtype=np.float64)
    K = np.zeros(k.shape[:-1] + (3, 3))
    K[..., 2, :] = k[..., 0:3]
    K[..., 0, 0], K[..., 0, 1] = k[..., 3], k[..., 4]
    K[..., 1, 0], K[..., 1, 1] = k[..., 5], k[..., 6]
    return K


def drift_correction(delta: np.ndarray, kappa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The odometry displacement with the drift corrected, and its Jacobian.

    Args:
        delta: (..., 3) robot-frame odometry displacement (dx, dy, dth) [m, m, rad].
        kappa: (..., 8) calibration states (:data:`CALIBRATION_NAMES`; the drift states
            are read).

    Returns ``(delta', J)``: ``delta' = (I + K) delta`` (..., 3) with ``K = drift_matrix(kappa)``,
    that is ``(dx + t_xx dx + t_xy dy, dy + t_yx dx + t_yy dy, dth + k_x dx + k_y dy +
    k_th dth)``, and ``J = d delta' / d delta = I + K`` (..., 3, 3)."""
    d = np.asarray(delta, dtype=np.float64)
    J = drift_matrix(kappa)
    out = d + np.einsum("...ij,...j->...i", J, d)
    J[..., 0, 0] += 1.0
    J[..., 1, 1] += 1.0
    J[..., 2, 2] += 1.0
    return out, J


def drift_input(delta: np.ndarray) -> np.ndarray:
    """(..., 3, 8) ``D = d delta' / d kappa`` at the odometry as measured ``delta`` (..., 3)
    (``delta'`` is linear in kappa): the heading row ``delta`` in the k columns, ``(dx, dy)``
    in the t columns of the x and y rows, zeros in d_tau's (the odometry is on time)."""
    d = np.asarray(delta, dtype=np.float64)
    D = np.zeros(d.shape[:-1] + (3, CALIBRATION_STATES))
    D[..., 2, 0:3] = d
    D[..., 0, 3], D[..., 0, 4] = d[..., 0], d[..., 1]
    D[..., 1, 5], D[..., 1, 6] = d[..., 0], d[..., 1]
    return D


def drift_jacobian(pose: np.ndarray, delta: np.ndarray, corrected: np.ndarray) -> np.ndarray:
    """(..., 11, 11) Jacobian of the calibrated motion model ``(x, kappa) -> (motion_model(x,
    delta'), kappa)`` with respect to the state ``(x, y, theta, kappa)``, from the odometry as
    measured ``delta`` and ``corrected`` = delta' (:func:`drift_correction`): the pose block is
    eq. 15-17's ``motion_jacobian`` at ``delta'``, the kappa block the chain rule
    ``d motion / d delta' * d delta' / d kappa = G D`` (``G = motion_jacobian_delta``,
    ``D = drift_input(delta)``), kappa's own rows the identity (a constant)."""
    dc = np.asarray(corrected, dtype=np.float64)
    n = CALIBRATED_STATES
    F = np.zeros(dc.shape[:-1] + (n, n))
    F[..., :3, :3] = motion_jacobian(pose, dc)
    F[..., :3, 3:] = motion_jacobian_delta(pose, dc) @ drift_input(delta)
    F[..., 3:, 3:] = np.eye(CALIBRATION_STATES)
    return F


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def _sym33(P: np.ndarray) -> np.ndarray:
    """_sym for one (n, n) matrix, with one temporary: (P + P^T) * 0.5 is 0.5 * (P + P^T)."""
    S = P + P.T
    S *= 0.5
    return S


def _check_state(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    n = x.shape[-1] if x.ndim else 0
    if n not in (3, CALIBRATED_STATES) or P.shape != x.shape + (n,):
        raise ValueError(f"state must be (..., 3) with P (..., 3, 3), or (..., {CALIBRATED_STATES}) "
                         f"with P (..., {CALIBRATED_STATES}, {CALIBRATED_STATES}) (drift "
                         f"calibration), got {x.shape}, {P.shape}")
    return x, P


def ekf_predict(
    x: np.ndarray, P: np.ndarray, delta: np.ndarray, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Batched EKF predict (eq. 14-18): ``(motion_model(x, delta), F P F^T + Q)``.

    Args:
        x: (N, 3) states [m, m, rad]; P: (N, 3, 3); delta: (N, 3) robot-frame odometry displacement
        [m, m, rad]; Q: (N, 3, 3) process noise. Leading dimensions broadcast.

    With drift calibration x is (N, 11) (pose and kappa), P (N, 11, 11), ``delta`` the odometry
    as measured (corrected here, :func:`drift_correction`) and Q the pose's process noise
    (N, 3, 3) of the corrected displacement (kappa has none).
    """
    x, P = _check_state(x, P)
    if x.shape[-1] == CALIBRATED_STATES:
        dc, _ = drift_correction(delta, x[..., 3:])
        F = drift_jacobian(x[..., :3], delta, dc)
        x_new = x.copy()
        x_new[..., :3] = motion_model(x[..., :3], dc)  # eq. 14 with delta'
        Qa = np.zeros(P.shape)
        Qa[..., :3, :3] = Q
        return x_new, _sym(F @ P @ np.swapaxes(F, -1, -2) + Qa)  # eq. 18
    F = motion_jacobian(x, delta)  # eq. 15-17, the true Jacobian of the model integrated
    x_new = motion_model(x, delta)  # eq. 14
    P_new = F @ P @ np.swapaxes(F, -1, -2) + Q  # eq. 18
    return x_new, _sym(P_new)


def ekf_update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, r: np.ndarray, lat_col: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Batched EKF update (eq. 19-21) with H = I restricted to the components with finite ``r``.

    Args:
        x: (N, 3) prior states; P: (N, 3, 3) prior covariances.
        z: (N, 3) measured poses (NaN allowed where the variance is inf).
        r: (N, 3) measurement variances, or (N, 3, 3) a full measurement covariance (the fused
            pose's, with cross terms); an ``inf`` variance = component not measured (skipped
            exactly: its row and column of R are ignored).

    Equivalent to the update with the shrunk H (m x 3) and R (m x m): the selection M = diag(mask)
    embeds it in 3 x 3 form, ``S~ = M (P + R) M + (I - M)``, ``K = P M S~^-1 M``; the skipped rows
    get zero gain. Joseph form, heading innovation and result wrapped, P symmetrized. With drift
    calibration (x (N, 11), P (N, 11, 11)) the measurement is of the pose and, with ``lat_col``
    (N, 3) (``h = d z / d d_tau`` [m/s, m/s, rad/s], module docstring), of the latency offset:
    H = [M 0 M h] (3 x 11); without it H = [M 0].
    """
    x, P = _check_state(x, P)
    z = np.asarray(z, dtype=np.float64)
    Rin = _as_covariance(r, x.shape[:-1] + (3,))
    mask = np.isfinite(np.diagonal(Rin, axis1=-2, axis2=-1))
    m = mask.astype(np.float64)
    eye = np.eye(3)
    M = m[..., :, None] * eye
    R = np.where(mask[..., :, None] & mask[..., None, :], Rin, 0.0)
    n = x.shape[-1]
    if n > 3:  # H = [I 0 h] on the measured rows; the kappa rows get their gain
        H = np.zeros(M.shape[:-1] + (n,))
        H[..., :, :3] = eye
        if lat_col is not None:
            H[..., :, 3 + LATENCY_STATE] = lat_col
        H = M @ H
        HP = H @ P
        S = HP @ np.swapaxes(H, -1, -2) + M @ R @ M + (eye - M)  # eq. 19 (embedded)
        K = np.swapaxes(HP, -1, -2) @ inv3(S) @ M  # eq. 19, (N, n, 3)
        IKH = np.eye(n) - K @ H
    else:
        S = M @ (P + R) @ M + (eye - M)  # eq. 19 (H P H^T + R, embedded)
        K = P @ M @ inv3(S) @ M  # eq. 19
        IKH = eye - K @ M
    y = np.where(mask, z - x[..., :3], 0.0)
    y[..., 2] = np.where(mask[..., 2], wrap_angle(y[..., 2]), 0.0)
    x_new = x + np.einsum("...ij,...j->...i", K, y)  # eq. 21
    x_new[..., 2] = wrap_angle(x_new[..., 2])
    P_new = IKH @ P @ np.swapaxes(IKH, -1, -2) + K @ R @ np.swapaxes(K, -1, -2)  # eq. 20, Joseph
    return x_new, _sym(P_new)


def inv3(S: np.ndarray) -> np.ndarray:
    """Inverse of (..., 3, 3) matrices in closed form (adjugate / determinant): one numpy pass
    per entry instead of LAPACK's per-matrix call (10x faster on (N, 3, 3))."""
    a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 0, 2]
    d, e, f = S[..., 1, 0], S[..., 1, 1], S[..., 1, 2]
    g, h, i = S[..., 2, 0], S[..., 2, 1], S[..., 2, 2]
    c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c00 + b * c01 + c * c02
    out = np.empty(S.shape)
    out[..., 0, 0], out[..., 1, 0], out[..., 2, 0] = c00, c01, c02
    out[..., 0, 1], out[..., 1, 1], out[..., 2, 1] = c * h - b * i, a * i - c * g, b * g - a * h
    out[..., 0, 2], out[..., 1, 2], out[..., 2, 2] = b * f - c * e, c * d - a * f, a * e - b * d
    out /= det[..., None, None]
    return out


def _as_covariance(r: np.ndarray, state_shape: tuple[int, ...]) -> np.ndarray:
    """(..., 3, 3) measurement covariance from variances (..., 3) or a covariance (..., 3, 3)."""
    r = np.asarray(r, dtype=np.float64)
    if r.shape == state_shape:
        return np.where(np.eye(3, dtype=bool), r[..., :, None], 0.0)
    if r.shape == state_shape + (3,):
        return r
    raise ValueError(
        f"r must be {state_shape} variances or {state_shape + (3,)} covariance, got {r.shape}"
    )


class _MotionFilter(ExtendedKalmanFilter):
    """filterpy's EKF with the state prediction replaced by the odometry motion model (on the
    pose; calibration states, when there are, stay: constants)."""

    _next_x: np.ndarray | None = None  # the motion model already evaluated (Localizer's kernel)

    def predict_x(self, u: np.ndarray = 0) -> None:  # type: ignore[override]
        if self._next_x is not None:
            self.x, self._next_x = self._next_x, None  # = motion_model(x, u), computed upstream
        elif self.x.shape == (CALIBRATED_STATES,):
            self.x = np.concatenate([motion_model(self.x[:3], u), self.x[3:]])  # eq. 14
        else:
            self.x = motion_model(self.x, u)  # eq. 14


def _selection(code: int, n: int) -> tuple:
    """For a bit mask of measured pose components (bit j: component j has finite variance) and
    an n-state filter: the index array, the flat indices of R's (m x m) block and filterpy's
    hooks (H (m x n), h(x), and the residual with the heading row wrapped)."""
    mask = np.array([(code >> j) & 1 for j in range(3)], dtype=bool)
    idx = np.flatnonzero(mask)
    H = np.eye(n)[:3][mask]
    theta_row = len(idx) - 1 if mask[2] else -1

    def residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        y = np.asarray(a, dtype=np.float64) - b
        if theta_row >= 0:
            y[theta_row] = wrap_angle(y[theta_row])
        return y

    take = (3 * idx[:, None] + idx[None, :]).ravel()  # R[np.ix_(idx, idx)] as flat indices
    return idx, take, (lambda _x: H), (lambda x: x[idx]), residual


_SELECTIONS = {n: [None] + [_selection(c, n) for c in range(1, 8)]
               for n in (3, CALIBRATED_STATES)}


class PoseEKF:
    """One robot's pose EKF on filterpy's ``ExtendedKalmanFilter`` (never ``predict_update``:
    it evaluates the Jacobian before predicting).

    The state is kept 1-D (3,): filterpy initialises ``x`` as (3, 1), and a (3, 1) state plus a 1-D
    correction ``K @ y`` broadcasts silently to (3, 3); we overwrite it with a (3,) array and check
    the shape after every step.

    With ``drift_cov`` (8, 8) (the prior covariance of the calibration states, the odometry
    drift and the IR latency offset, module docstring) the filter is the 11-state one,
    ``(x, y, theta, kappa)``, kappa starting at 0; :attr:`x` and :attr:`P` stay the pose's (3,) and (3, 3), :attr:`kappa`,
    :attr:`kappa_cov` and :attr:`cross_cov` hold the rest.
    """

    def __init__(self, x0: np.ndarray, P0: np.ndarray, drift_cov: np.ndarray | None = None
                 ) -> None:
        if drift_cov is not None:
            drift_cov = np.asarray(drift_cov, dtype=np.float64)
            k = CALIBRATION_STATES
            if drift_cov.shape != (k, k) or not np.all(np.isfinite(drift_cov)):
                raise ValueError(f"drift_cov must be a finite ({k}, {k}) covariance of "
                                 f"{', '.join(CALIBRATION_NAMES)}, got {drift_cov.shape}")
        self._drift_cov = drift_cov
        self._n = 3 if drift_cov is None else CALIBRATED_STATES
        self._f = _MotionFilter(dim_x=self._n, dim_z=3)
        self.reset(x0, P0)

    def reset(self, x0: np.ndarray, P0: np.ndarray) -> None:
        """Pose x0 (3,) with covariance P0 (3, 3); the calibration states (if any) at 0 with the
        prior ``drift_cov``, uncorrelated with the pose."""
        x0 = np.asarray(x0, dtype=np.float64)
        P0 = np.asarray(P0, dtype=np.float64)
        if x0.shape != (3,) or P0.shape != (3, 3):
            raise ValueError(f"x0 must be (3,) and P0 (3, 3), got {x0.shape}, {P0.shape}")
        if not np.all(np.isfinite(x0)) or not np.all(np.isfinite(P0)):
            raise ValueError("x0 and P0 must be finite")
        pose = np.array([x0[0], x0[1], wrap_angle(x0[2])])
        if self._drift_cov is None:
            self._f.x, self._f.P = pose, _sym33(P0)
        else:
            P = np.zeros((self._n, self._n))
            P[:3, :3], P[3:, 3:] = P0, self._drift_cov
            self._f.x, self._f.P = np.concatenate([pose, np.zeros(CALIBRATION_STATES)]), _sym(P)
        self._check()

    @property
    def calibrated(self) -> bool:
        """Whether the filter estimates the calibration states (the 11-state filter)."""
        return self._n == CALIBRATED_STATES

    @property
    def x(self) -> np.ndarray:
        """State (3,) (x [m], y [m], theta [rad]), a copy."""
        return self._f.x[:3].copy()

    @property
    def P(self) -> np.ndarray:
        """Covariance (3, 3) of the pose, a copy."""
        return self._f.P[:3, :3].copy()

    @property
    def kappa(self) -> np.ndarray:
        """Calibration estimate (8,) (:data:`CALIBRATION_NAMES`: the odometry drift, then the IR
        latency offset [s]), a copy (zeros without calibration)."""
        return self._f.x[3:].copy() if self.calibrated else np.zeros(CALIBRATION_STATES)

    @property
    def kappa_cov(self) -> np.ndarray:
        """Covariance (8, 8) of :attr:`kappa` (zeros without calibration)."""
        k = CALIBRATION_STATES
        return self._f.P[3:, 3:].copy() if self.calibrated else np.zeros((k, k))

    @property
    def cross_cov(self) -> np.ndarray:
        """Cross covariance (3, 8) of the pose (rows) and kappa (columns)."""
        return self._f.P[:3, 3:].copy() if self.calibrated else np.zeros((3, CALIBRATION_STATES))

    @property
    def filter(self) -> ExtendedKalmanFilter:
        """The underlying filterpy object (for inspection)."""
        return self._f

    def _check(self) -> None:
        n = self._n
        if self._f.x.shape != (n,) or self._f.P.shape != (n, n):
            raise RuntimeError(f"EKF state shape broke: x {self._f.x.shape}, P {self._f.P.shape}")

    def predict(self, delta: np.ndarray, Q: np.ndarray) -> None:
        """Eq. 14-18 with the robot-frame odometry displacement ``delta`` (3,) [m, m, rad] (as
        measured; corrected by kappa when calibrated) and the pose's process noise Q (3, 3)."""
        delta = np.asarray(delta, dtype=np.float64)
        if delta.shape != (3,) or np.shape(Q) != (3, 3):
            raise ValueError(f"delta must be (3,) and Q (3, 3), got {delta.shape}, {np.shape(Q)}")
        f = self._f
        Q = np.asarray(Q, dtype=np.float64)
        if self.calibrated:
            dc, _ = drift_correction(delta, f.x[3:])
            F = drift_jacobian(f.x[:3], delta, dc)  # at the prior state
            Qa = np.zeros((self._n, self._n))
            Qa[:3, :3] = Q
            self.predict_prepared(F, Qa, dc, None)
            return
        F = motion_jacobian(f.x, delta)  # at the prior state, before the state moves
        self.predict_prepared(F, Q, delta, None)

    def predict_prepared(
        self, F: np.ndarray, Q: np.ndarray, delta: np.ndarray, x_new: np.ndarray | None
    ) -> None:
        """:meth:`predict` with F (n, n) (the motion Jacobian at the prior; n = 3, or 11 when
        calibrated), Q (n, n), the displacement ``delta`` the pose moves by (corrected) and
        optionally the predicted state ``x_new`` (n,) already evaluated (the localizer's
        kernel does both); filterpy then computes ``P = F P F^T + Q`` (eq. 18)."""
        f = self._f
        f.F = F
        f.Q = Q
        f._next_x = x_new
        f.predict(u=delta)  # x = motion_model(x, delta); P = F P F^T + Q  (eq. 18)
        f.P = _sym33(f.P)
        self._check()

    def update(self, z: np.ndarray, r: np.ndarray, lat_col: np.ndarray | None = None) -> bool:
        """Eq. 19-21 with the fused absolute pose ``z`` (3,) and its variances ``r`` (3,) or
        covariance (3, 3); components with infinite variance are left out (H and R shrink to the
        others). ``lat_col`` (3,) when calibrated: the fix's sensitivity to the latency offset
        d_tau [m/s, m/s, rad/s] (H's d_tau column, module docstring). Returns False if nothing
        was updated."""
        z = np.asarray(z, dtype=np.float64)
        if z.shape != (3,):
            raise ValueError(f"z must be (3,), got {z.shape}")
        return self.update_cov(z, _as_covariance(r, (3,)), lat_col)

    def update_cov(self, z: np.ndarray, R: np.ndarray, lat_col: np.ndarray | None = None
                   ) -> bool:
        """:meth:`update` with z (3,) float64 and the full covariance R (3, 3) float64."""
        var = R.diagonal().tolist()
        code = math.isfinite(var[0]) | (math.isfinite(var[1]) << 1) | (math.isfinite(var[2]) << 2)
        if code == 0:
            return False
        idx, take, HJ, hx, residual = _SELECTIONS[self._n][code]
        zl = z.tolist()
        for j in idx.tolist():
            if not (var[j] > 0 and math.isfinite(zl[j])):
                raise ValueError(f"measured components need finite z and r > 0, got z={z}, "
                                 f"r={R}")
        m = len(idx)
        # the shrunk z and R (all of them when every component is measured; filterpy only reads)
        zm, Rm = (z, R) if m == 3 else (z[idx], R.take(take).reshape(m, m))
        f = self._f
        # filterpy: K = P H^T (H P H^T + R)^-1 (eq. 19), x += K residual(z, H x) (eq. 21),
        # P = (I - K H) P (I - K H)^T + K R K^T (eq. 20 in Joseph form)
        if lat_col is not None and self.calibrated:  # H = [I 0 h] on the measured rows
            H = HJ(None).copy()
            H[:, 3 + LATENCY_STATE] = np.asarray(lat_col, dtype=np.float64)[idx]
            HJ = lambda _x: H  # noqa: E731 (filterpy takes a function of the state)
        f.update(zm, HJacobian=HJ, Hx=hx, R=Rm, residual=residual)
        f.x[2] = wrap_angle(f.x[2])
        f.P = _sym33(f.P)
        self._check()
        return True
