"""Absolute pose from a pair of parallel IR beams on one wall (paper section IV.D, eq. 9, 10, 12).

The paper works one case: a pair at angle 0 in the robot frame, sensors at (0, +Ls) and (0, -Ls),
facing a vertical wall x = x_l from its left. Here the same result for any pair and any of the four
wall orientations.

Geometry (derivation in ``docs/localization.md``). A pair has its axis at angle ``a`` in the
robot frame (both beams along ``e = (cos a, sin a)``), lateral unit ``w = (-sin a, cos a)``,
centre ``c = c_e e + c_w w`` (the midpoint of the two mounts), sensor 1 at ``c + Ls w + l_1 e``
and sensor 2 at ``c - Ls w + l_2 e``. A wall is hit from its visible side, so the beam travels
along the wall's normal ``n`` at angle ``psi`` (0: vertical wall hit towards +x, pi/2: horizontal
towards +y, pi: vertical towards -x, -pi/2: horizontal towards -y). With ``beta = theta + a - psi``
(the beam's angle to that normal) and ``d_k' = d_k + l_k``:

    d_1' cos(beta) = D + Ls sin(beta),   d_2' cos(beta) = D - Ls sin(beta)

(D: distance from the pair centre to the wall along n), so that

    beta  = arctan((d_1' - d_2') / (2 Ls))                                          # eq. 9
    theta = psi - a + beta
    q     = c_wall - s [((d_1' + d_2') / 2 + c_e) cos(beta) - c_w sin(beta)]         # eq. 10

where ``q`` is the robot's x (vertical wall) or y (horizontal wall), ``c_wall`` the wall's constant
coordinate and ``s = +1`` if the beam travels towards increasing q, -1 otherwise. For the paper's
case (a = 0, c = 0, psi = 0) these are exactly eq. 9 and eq. 10.

Everything is batched over leading dimensions (robots); pairs are the last axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..robot import RobotParams
from ..wallmap import VERTICAL
from .geometry import WallBatch, Walls
from .kinematics import wrap_angle

__all__ = [
    "PairEstimates",
    "PairGates",
    "PairGeometry",
    "pair_derivatives",
    "pair_estimates",
    "pair_solve",
    "wall_normal",
]


@dataclass(frozen=True)
class PairGates:
    """Acceptance gates of section IV.D on |measured - expected| distance, per sensor [m]."""

    angle: float = 0.012  # [m] theta estimate rejected above this (paper: 1.2 cm)
    position: float = 0.05  # [m] x / y estimate rejected above this (paper: 5 cm)
    # True: a position estimate is kept only when its pair's angle passes too (eq. 10 is
    # evaluated at eq. 9's angle). False, the paper's independent gates and the default: with
    # the noise gate below the far readings that made that rule necessary are out of the pairs,
    # and the rule locks an estimate that is 1.2 cm off out of every position fix
    # (docs/localization.md, "Gates").
    position_needs_angle: bool = False
    # a reading enters a pair only where its noise std (eq. 5) is at most noise_ratio * angle:
    # a gate narrower than about two stds keeps only the readings that agree with the prior, and
    # the filter then takes as news what mostly echoes its own prediction (overconfident: mean
    # NEES 23 in the open room, docs/localization.md). inf = the paper's gates literally.
    noise_ratio: float = 0.5
    # [sigma] the innovation gate: a pair's position (angle) estimate is rejected where it is
    # more than this many standard deviations from the prior's, the std of the difference
    # sqrt(P_cc + var_c) (P the predicted covariance, var the estimate's, eq. 12). The distance
    # gates above compare each reading with its expectation and let a pair whose beams hit
    # another wall than the expected one (a corner, a beam past an edge) through when both
    # readings happen to be within 5 cm: one such fix pulled an estimate 4 cm off
    # (docs/localization.md, "Innovation gate"). inf = off (the paper).
    innovation: float = np.inf

    def __post_init__(self) -> None:
        if not (self.angle > 0 and self.position > 0 and self.noise_ratio > 0
                and self.innovation > 0):
            raise ValueError(f"gates must be positive, got {self}")


@dataclass(frozen=True, eq=False)
class PairGeometry:
    """Sensor pairs in the robot frame, derived from the sensor mounts. Arrays are (n_pairs,).

    Attributes:
        first, second: sensor indices; ``first`` is the one at +Ls (left of the pair axis).
        axis: pair axis angle a [rad], robot frame (both beams point along it).
        half_spacing: Ls [m] = (p_first - p_second) . w / 2 (positive when ``first`` is left).
        along_first, along_second: l_1, l_2 [m], mount offsets along the beam from the centre.
        centre_along, centre_lateral: c_e, c_w [m], pair centre (mid-mount) in (e, w) coordinates.
    """

    first: np.ndarray
    second: np.ndarray
    axis: np.ndarray
    half_spacing: np.ndarray
    along_first: np.ndarray
    along_second: np.ndarray
    centre_along: np.ndarray
    centre_lateral: np.ndarray

    @property
    def n_pairs(self) -> int:
        return len(self.first)

    @classmethod
    def from_mounts(
        cls, mounts: np.ndarray, pairs: tuple[tuple[int, int], ...] | np.ndarray
    ) -> PairGeometry:
        """From (n, 3) sensor mounts (x [m], y [m], angle [rad], robot frame) and index pairs."""
        m = np.asarray(mounts, dtype=np.float64)
        idx = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if m.ndim != 2 or m.shape[1] != 3:
            raise ValueError(f"mounts must be (n, 3), got {m.shape}")
        if idx.size and (idx.min() < 0 or idx.max() >= len(m)):
            raise ValueError(f"pair indices {idx.tolist()} out of range for {len(m)} sensors")
        i, j = idx[:, 0], idx[:, 1]
        a1, a2 = m[i, 2], m[j, 2]
        if np.any(np.abs(wrap_angle(a1 - a2)) > 1e-9):
            raise ValueError("the two beams of a pair must be parallel (same mount angle)")
        a = a1
        e = np.stack([np.cos(a), np.sin(a)], -1)
        w = np.stack([-np.sin(a), np.cos(a)], -1)
        p1, p2 = m[i, :2], m[j, :2]
        c = 0.5 * (p1 + p2)
        ls = 0.5 * np.sum((p1 - p2) * w, -1)
        if np.any(np.abs(ls) < 1e-6):
            raise ValueError("the two sensors of a pair must be laterally apart (Ls != 0)")
        return cls(
            first=i,
            second=j,
            axis=a,
            half_spacing=ls,
            along_first=np.sum((p1 - c) * e, -1),
            along_second=np.sum((p2 - c) * e, -1),
            centre_along=np.sum(c * e, -1),
            centre_lateral=np.sum(c * w, -1),
        )

    @classmethod
    def from_robot(cls, robot: RobotParams) -> PairGeometry:
        return cls.from_mounts(robot.sensor_array(), robot.pairs)


@dataclass(frozen=True, eq=False)
class PairEstimates:
    """Per-pair absolute estimates, shape (..., n_pairs, 3) for ``z`` and ``var``.

    Attributes:
        z: (x [m], y [m], theta [rad]) world frame; NaN where not estimated.
        var: variances (eq. 12) [m^2, m^2, rad^2]; ``inf`` where rejected or not observable
            (a vertical wall says nothing about y, a horizontal one nothing about x).
        accept: (..., n_pairs, 2) bool, (angle accepted, position accepted).
        line: (..., n_pairs) int64 wall index both sensors expect, -1 if they disagree or none.
        cross: (..., n_pairs) covariance [m rad] of the pair's position and angle estimates
            (both come from the same d1, d2: ``sum_k dq/dd_k dtheta/dd_k var(d_k)``, eq. 12's
            off-diagonal term); 0 unless both are accepted.
    """

    z: np.ndarray
    var: np.ndarray
    accept: np.ndarray
    line: np.ndarray
    cross: np.ndarray

    @property
    def cov(self) -> np.ndarray:
        """(..., n_pairs, 3, 3) covariance of each pair's (x, y, theta): ``var`` on the diagonal
        (inf where rejected), ``cross`` between the observed coordinate and theta."""
        c = np.where(np.eye(3, dtype=bool), self.var[..., :, None], 0.0)
        c[..., 0, 2] = c[..., 2, 0] = np.where(np.isfinite(self.var[..., 0]), self.cross, 0.0)
        c[..., 1, 2] = c[..., 2, 1] = np.where(np.isfinite(self.var[..., 1]), self.cross, 0.0)
        return c


def _wall_rows(walls: Walls, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map rows (..., 4) and visibility flags (...) of line indices (...) (all >= 0)."""
    if isinstance(walls, WallBatch):  # one map per env: line is (B, ...)
        flat = line.reshape(walls.n_envs, -1)
        rows = np.take_along_axis(walls.lines, flat[..., None], axis=1)
        vis = np.take_along_axis(walls.visible_from_low, flat, axis=1)
        return rows.reshape(line.shape + (4,)), vis.reshape(line.shape)
    return walls.lines[line], walls.visible_from_low[line]


def wall_normal(walls: Walls, line: np.ndarray) -> tuple[np.ndarray, ...]:
    """For line indices (...) (>= 0): ``psi`` [rad] (direction a hitting beam travels along),
    ``s`` (+1 towards increasing coordinate), the wall coordinate ``c`` [m] and ``is_vertical``.

    A line is hit only from its visible side, so VFL2R / VFB2T (``visible_from_low``) fix the
    direction: vertical + VFL2R -> psi = 0, vertical -> pi, horizontal + VFB2T -> pi/2, horizontal
    -> -pi/2."""
    rows, vis = _wall_rows(walls, np.asarray(line, dtype=np.int64))
    vertical = rows[..., 0] == VERTICAL
    s = np.where(vis, 1.0, -1.0)
    psi = np.where(vertical, np.where(s > 0, 0.0, np.pi), np.where(s > 0, 0.5, -0.5) * np.pi)
    return psi, s, rows[..., 1], vertical


def pair_solve(
    d1: np.ndarray,
    d2: np.ndarray,
    half_spacing: np.ndarray,
    along1: np.ndarray,
    along2: np.ndarray,
    centre_along: np.ndarray,
    centre_lateral: np.ndarray,
    s: np.ndarray,
    c_wall: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """beta [rad] (beam angle to the wall normal, eq. 9) and the robot coordinate q [m] normal to
    the wall (eq. 10, with the pair's offset rotated into the world) from distances d1, d2 [m]."""
    d1p, d2p = d1 + along1, d2 + along2
    beta = np.arctan((d1p - d2p) / (2.0 * half_spacing))  # eq. 9
    mean = 0.5 * (d1p + d2p)
    q = c_wall - s * (
        (mean + centre_along) * np.cos(beta) - centre_lateral * np.sin(beta)
    )  # eq. 10
    return beta, q


def pair_derivatives(
    d1: np.ndarray,
    d2: np.ndarray,
    half_spacing: np.ndarray,
    along1: np.ndarray,
    along2: np.ndarray,
    centre_along: np.ndarray,
    centre_lateral: np.ndarray,
    s: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Analytic derivatives of :func:`pair_solve` for eq. 12:
    ``(dbeta/dd1, dbeta/dd2, dq/dd1, dq/dd2)`` [rad/m, rad/m, -, -]."""
    d1p, d2p = d1 + along1, d2 + along2
    beta = np.arctan((d1p - d2p) / (2.0 * half_spacing))
    cb, sb = np.cos(beta), np.sin(beta)
    db1 = cb**2 / (2.0 * half_spacing)  # d arctan(r)/dr = 1/(1+r^2) = cos^2(beta)
    db2 = -db1
    mean = 0.5 * (d1p + d2p)
    dq_dbeta = -s * (-(mean + centre_along) * sb - centre_lateral * cb)
    dq1 = -s * 0.5 * cb + dq_dbeta * db1
    dq2 = -s * 0.5 * cb + dq_dbeta * db2
    return db1, db2, dq1, dq2


def pair_estimates(
    measured: np.ndarray,
    variance: np.ndarray,
    expected: np.ndarray,
    expected_line: np.ndarray,
    walls: Walls,
    geometry: PairGeometry,
    gates: PairGates = PairGates(),
    prior: np.ndarray | None = None,
    prior_var: np.ndarray | None = None,
) -> PairEstimates:
    """Eq. 9, 10 and 12 with the gates of section IV.D, for every pair.

    Both sensors must expect the same wall, have valid (finite) readings and expectations; the
    angle is accepted if both |measured - expected| <= ``gates.angle``, the position if both are
    <= ``gates.position`` (and, with ``gates.position_needs_angle``, the angle is accepted).
    With a finite ``gates.innovation`` an accepted component is then rejected where
    ``(z_c - prior_c)^2 > innovation^2 (prior_var_c + var_c)`` (the angle's difference wrapped);
    that needs ``prior`` (..., 3) [m, m, rad], the pose the expectations are from, and
    ``prior_var`` (..., 3) its variances.

    Args:
        measured: (..., n) IR distances [m]; NaN = invalid reading.
        variance: (..., n) var(d) of each reading by eq. 5 at the measured distance [m^2].
        expected: (..., n) expected distances from the prior pose [m] (eq. 6-8; inf = no wall).
        expected_line: (..., n) int index of the wall each beam is expected to hit (-1 = none).
        walls: the map (a WallMap, or a WallBatch whose B is the first leading dimension).
        geometry: the pairs.
        gates: the acceptance gates.

    Returns:
        :class:`PairEstimates`; a rejected component has variance ``inf`` (and z NaN).
    """
    meas = np.asarray(measured, dtype=np.float64)
    var_d = np.asarray(variance, dtype=np.float64)
    exp_d = np.asarray(expected, dtype=np.float64)
    lines = np.asarray(expected_line, dtype=np.int64)
    if not (meas.shape == var_d.shape == exp_d.shape == lines.shape):
        raise ValueError(
            f"shape mismatch: measured {meas.shape}, variance {var_d.shape}, "
            f"expected {exp_d.shape}, lines {lines.shape}"
        )
    g = geometry
    i, j = g.first, g.second
    d1, d2 = meas[..., i], meas[..., j]
    v1, v2 = var_d[..., i], var_d[..., j]
    l1, l2 = lines[..., i], lines[..., j]
    same = (l1 == l2) & (l1 >= 0)
    valid = (
        same
        & np.isfinite(d1)
        & np.isfinite(d2)
        & np.isfinite(v1)
        & np.isfinite(v2)
        & np.isfinite(exp_d[..., i])
        & np.isfinite(exp_d[..., j])
    )
    with np.errstate(invalid="ignore"):
        err = np.maximum(np.abs(d1 - exp_d[..., i]), np.abs(d2 - exp_d[..., j]))
    acc_angle = valid & (err <= gates.angle)
    acc_pos = valid & (err <= gates.position)
    if gates.position_needs_angle:
        acc_pos &= acc_angle  # eq. 10 uses eq. 9's angle: no trust in one, none in the other

    line = np.where(same, l1, -1)
    shape = same.shape + (3,)
    if walls.lines.shape[-2] == 0:  # an empty map: no wall expected, everything rejected
        no = np.zeros(shape[:-1] + (2,), dtype=bool)
        return PairEstimates(
            np.full(shape, np.nan), np.full(shape, np.inf), no, line, np.zeros(shape[:-1])
        )
    psi, s, c_wall, vertical = wall_normal(walls, np.where(same, l1, 0))
    # rejected pairs get harmless placeholder distances so no NaN/inf arithmetic warnings arise
    d1s, d2s = np.where(valid, d1, 0.2), np.where(valid, d2, 0.2)
    v1s, v2s = np.where(valid, v1, 0.0), np.where(valid, v2, 0.0)
    geo = (g.half_spacing, g.along_first, g.along_second, g.centre_along, g.centre_lateral, s)
    beta, q = pair_solve(d1s, d2s, *geo, c_wall)
    db1, db2, dq1, dq2 = pair_derivatives(d1s, d2s, *geo)
    theta = wrap_angle(psi - g.axis + beta)
    var_theta = db1**2 * v1s + db2**2 * v2s  # eq. 12
    var_q = dq1**2 * v1s + dq2**2 * v2s  # eq. 12
    cov_q_theta = dq1 * db1 * v1s + dq2 * db2 * v2s  # eq. 12's cross term
    z = np.full(shape, np.nan)
    var = np.full(shape, np.inf)
    pos_x = acc_pos & vertical
    pos_y = acc_pos & ~vertical
    z[..., 0] = np.where(pos_x, q, np.nan)
    z[..., 1] = np.where(pos_y, q, np.nan)
    z[..., 2] = np.where(acc_angle, theta, np.nan)
    var[..., 0] = np.where(pos_x, var_q, np.inf)
    var[..., 1] = np.where(pos_y, var_q, np.inf)
    var[..., 2] = np.where(acc_angle, var_theta, np.inf)
    if np.isfinite(gates.innovation):  # reject the components far from the prior
        if prior is None or prior_var is None:
            raise ValueError("a finite PairGates.innovation needs the prior pose and variances")
        x0 = np.asarray(prior, dtype=np.float64)[..., None, :]
        v0 = np.asarray(prior_var, dtype=np.float64)[..., None, :]
        g2 = gates.innovation**2
        with np.errstate(invalid="ignore"):
            dq = np.where(vertical, z[..., 0] - x0[..., 0], z[..., 1] - x0[..., 1])
            vq = np.where(vertical, v0[..., 0], v0[..., 1]) + var_q
            acc_pos = acc_pos & (dq * dq <= g2 * vq)
            dth = wrap_angle(z[..., 2] - x0[..., 2])
            acc_angle = acc_angle & (dth * dth <= g2 * (v0[..., 2] + var_theta))
        pos_x, pos_y = acc_pos & vertical, acc_pos & ~vertical
        for c, keep in ((0, pos_x), (1, pos_y), (2, acc_angle)):
            z[..., c] = np.where(keep, z[..., c], np.nan)
            var[..., c] = np.where(keep, var[..., c], np.inf)
    accept = np.stack([acc_angle, acc_pos], -1)
    cross = np.where(acc_pos & acc_angle, cov_q_theta, 0.0)
    return PairEstimates(z=z, var=var, accept=accept, line=line, cross=cross)
