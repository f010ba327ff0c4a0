"""Calibration math: the GP2D120 model of section III and the odometry constants of eq. 13.

IR sensor (section III): readings at known distances, each an ADC sum of ``n`` 8-bit samples, give
the voltage by eq. 1; the inverse of the per-distance mean voltage is fitted to a line in the
distance, ``1/v = k1 + k2 d`` (eq. 2, Fig. 10), and the per-distance voltage variance to
``var_v = var_d d + var_k`` (SimTwo's model, Fig. 11). Both fits are weighted least squares (the
weights are documented on each function and in ``docs/calibration.md``); ``weighted=False`` gives
the paper's plain least squares.

Odometry: from a run with ground truth, the wheel radius ``r`` and the wheel distance ``L`` follow
by linear least squares from eq. 13 written per wheel and per period,
``(2 pi / ppr) n_i = (1/r) (-sin b_i dx + cos b_i dy) + (L/r) dtheta``, with ``n_i`` the encoder
increments and ``(dx, dy, dtheta)`` the true robot-frame motion over the period.

Units: distances [m], voltages [V], variances [V^2] and [V^2/m], angles [rad]. Pure numpy, no
plotting, no randomness.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .model import ir_sensor
from .model.kinematics import wrap_angle
from .robot import IRParams, RobotParams

__all__ = [
    "SWEEP_COLUMNS",
    "IRCalibration",
    "InverseVoltageFit",
    "OdometryFit",
    "SweepData",
    "SweepStats",
    "VarianceFit",
    "calibrate_ir",
    "fit_inverse_voltage",
    "fit_odometry",
    "fit_odometry_log",
    "fit_voltage_variance",
    "noise_snippet",
    "patch_robot_xml",
    "quantization_variance",
    "read_sweep_csv",
    "robot_displacements",
    "simulate_sweep",
    "sweep_statistics",
    "voltage_from_sums",
    "write_sweep_csv",
]


# --------------------------------------------------------------------------------------------
# IR sensor
# --------------------------------------------------------------------------------------------


def voltage_from_sums(
    sums: np.ndarray, samples: np.ndarray | int = 10, vref: float = 2.56, adc_bits: int = 8
) -> np.ndarray:
    """Eq. 1: ``v = Vref * sum(s_i) / (n * (2^bits - 1))`` [V] from ADC sums of ``n`` samples."""
    s = np.asarray(sums, dtype=np.float64)
    n = np.asarray(samples, dtype=np.float64)
    if np.any(n <= 0):
        raise ValueError("the number of ADC samples per sum must be positive")
    adc_max = float((1 << int(adc_bits)) - 1)
    return vref * s / (n * adc_max)  # eq. 1


def quantization_variance(vref: float = 2.56, adc_bits: int = 8, samples: int = 10) -> float:
    """Variance [V^2] the ADC adds to the averaged voltage, ``q^2 / (12 n)`` with q one count
    (the per-sample noise dithers the quantizer): ``ir_sensor.quantization_variance``."""
    p = IRParams(0.0, 0.0, 0.0, vref=vref, adc_bits=adc_bits, samples=samples)
    return float(ir_sensor.quantization_variance(0.0, ir_sensor.IRModel.from_params(p))[0])


SWEEP_COLUMNS = ("distance_m", "sensor", "adc_sum", "samples")


@dataclass(frozen=True, eq=False)
class SweepData:
    """Raw calibration readings, one row per sensor and robot period.

    Attributes:
        distance: (N,) obstacle distance from the sensor [m].
        sensor: (N,) sensor index.
        adc_sum: (N,) the ADC sum the robot sent (eq. 1 numerator).
        samples: (N,) ADC samples in that sum (n of eq. 1).
    """

    distance: np.ndarray
    sensor: np.ndarray
    adc_sum: np.ndarray
    samples: np.ndarray

    def __post_init__(self) -> None:
        d = np.asarray(self.distance, np.float64).reshape(-1)
        cols = {
            "distance": d,
            "sensor": np.broadcast_to(np.asarray(self.sensor, np.int64), d.shape).copy(),
            "adc_sum": np.broadcast_to(np.asarray(self.adc_sum, np.int64), d.shape).copy(),
            "samples": np.broadcast_to(np.asarray(self.samples, np.int64), d.shape).copy(),
        }
        if np.any(cols["samples"] <= 0):
            raise ValueError("samples per ADC sum must be positive")
        for k, v in cols.items():
            object.__setattr__(self, k, v)

    def __len__(self) -> int:
        return len(self.distance)

    @property
    def sensors(self) -> list[int]:
        return sorted(set(self.sensor.tolist()))

    def select(self, sensor: int | None) -> SweepData:
        """The rows of one sensor (``None``: all rows)."""
        if sensor is None:
            return self
        m = self.sensor == sensor
        return SweepData(self.distance[m], self.sensor[m], self.adc_sum[m], self.samples[m])

    @staticmethod
    def concatenate(parts: Iterable[SweepData]) -> SweepData:
        parts = list(parts)
        if not parts:
            return SweepData(np.zeros(0), 0, 0, 1)
        return SweepData(*(np.concatenate([getattr(p, k) for p in parts])
                           for k in ("distance", "sensor", "adc_sum", "samples")))


def simulate_sweep(
    sensors: Sequence[IRParams],
    distances: np.ndarray,
    periods: int,
    rng: np.random.Generator,
) -> SweepData:
    """Readings of every sensor with an obstacle at each distance, ``periods`` robot periods per
    distance (the paper: 256), from the simulator's sensor model (``ir_sensor.adc_sums``).

    Args:
        sensors: the sensors (``robot.sensors``), each with its own constants.
        distances: (m,) obstacle distances [m].
        periods: robot periods recorded per distance.
        rng: the noise source.
    """
    model = ir_sensor.IRModel.from_params(sensors)
    d = np.asarray(distances, np.float64).reshape(-1)
    if periods < 1 or d.size == 0:
        raise ValueError("need at least one distance and one period")
    true = np.broadcast_to(d[:, None, None], (d.size, periods, model.n))
    sums = ir_sensor.adc_sums(true, model, rng)  # (m, periods, n)
    sensor = np.broadcast_to(np.arange(model.n), sums.shape)
    samples = np.broadcast_to(model.samples, sums.shape)
    return SweepData(true.reshape(-1), sensor.reshape(-1), sums.reshape(-1), samples.reshape(-1))


def write_sweep_csv(data: SweepData, path: str | Path, append: bool = False) -> None:
    """Write (or append) rows ``distance_m, sensor, adc_sum, samples`` with a header line."""
    p = Path(path)
    new = not (append and p.exists() and p.stat().st_size > 0)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "a" if append else "w", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(SWEEP_COLUMNS)
        for row in zip(data.distance, data.sensor, data.adc_sum, data.samples):
            w.writerow((repr(float(row[0])), int(row[1]), int(row[2]), int(row[3])))


def read_sweep_csv(path: str | Path, default_samples: int = 10) -> SweepData:
    """Read a sweep CSV: columns ``distance_m, sensor, adc_sum`` and optionally ``samples``
    (default ``default_samples``); any column order; extra columns are ignored."""
    p = Path(path)
    with open(p, newline="") as f:
        reader = csv.DictReader(f)
        fields = [c.strip() for c in (reader.fieldnames or [])]
        need = {"distance_m", "sensor", "adc_sum"}
        if not need <= set(fields):
            raise ValueError(f"{p}: columns {sorted(need - set(fields))} missing "
                             f"(found {fields}; expected {', '.join(SWEEP_COLUMNS)})")
        cols: dict[str, list] = {c: [] for c in SWEEP_COLUMNS}
        for line, row in enumerate(reader, start=2):
            row = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
            try:
                cols["distance_m"].append(float(row["distance_m"]))
                cols["sensor"].append(int(row["sensor"]))
                cols["adc_sum"].append(int(float(row["adc_sum"])))
                s = row.get("samples", "")
                cols["samples"].append(int(s) if s else default_samples)
            except ValueError as e:
                raise ValueError(f"{p}:{line}: {e}") from None
    return SweepData(*(np.array(cols[c]) for c in SWEEP_COLUMNS))


@dataclass(frozen=True)
class SweepStats:
    """Per-distance statistics of a sweep (one sensor, or several pooled).

    Attributes:
        distance: (m,) the distinct obstacle distances, ascending [m].
        count: (m,) number of readings at each distance.
        v_mean: (m,) mean voltage (eq. 1) [V].
        v_var: (m,) unbiased sample variance of the voltage [V^2].
        inv_v: (m,) ``1 / v_mean`` [1/V], the ordinate of Fig. 10.
    """

    distance: np.ndarray
    count: np.ndarray
    v_mean: np.ndarray
    v_var: np.ndarray

    @property
    def inv_v(self) -> np.ndarray:
        return 1.0 / self.v_mean

    def __len__(self) -> int:
        return len(self.distance)


def sweep_statistics(
    distance: np.ndarray, voltage: np.ndarray, resolution: float = 1e-6
) -> SweepStats:
    """Group readings by distance (to ``resolution`` [m]) and reduce them to mean and variance.

    Args:
        distance: (N,) obstacle distance of each reading [m].
        voltage: (N,) voltage of each reading (eq. 1) [V].
        resolution: distances closer than this are one station [m].
    """
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    v = np.asarray(voltage, dtype=np.float64).reshape(-1)
    if d.shape != v.shape:
        raise ValueError(f"{d.size} distances but {v.size} voltages")
    ok = np.isfinite(d) & np.isfinite(v)
    d, v = d[ok], v[ok]
    if d.size == 0:
        raise ValueError("no finite readings")
    key = np.round(d / resolution).astype(np.int64)
    keys, inverse, count = np.unique(key, return_inverse=True, return_counts=True)
    m = len(keys)
    d_mean = np.bincount(inverse, d, m) / count
    v_mean = np.bincount(inverse, v, m) / count
    dev = v - v_mean[inverse]
    with np.errstate(invalid="ignore", divide="ignore"):
        v_var = np.bincount(inverse, dev * dev, m) / (count - 1)
    v_var = np.where(count > 1, v_var, np.nan)
    return SweepStats(d_mean, count, v_mean, v_var)


def _wls(A: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares ``min sum w (y - A p)^2``: parameters and their covariance, scaled
    by the reduced chi-square when there are spare degrees of freedom."""
    sw = np.sqrt(w)
    p, *_ = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)
    r = y - A @ p
    dof = len(y) - A.shape[1]
    scale = float(np.sum(w * r * r) / dof) if dof > 0 else 1.0
    cov = np.linalg.inv((A * w[:, None]).T @ A) * scale
    return p, cov


@dataclass(frozen=True)
class InverseVoltageFit:
    """The line of eq. 2 / Fig. 10, ``1/v = k1 + k2 d``.

    Attributes:
        k1: offset [1/V] (SimTwo ``offset``).
        k2: gain [1/(V m)] (SimTwo ``gain``).
        cov: (2, 2) covariance of (k1, k2).
        residuals: (m,) ``1/v_mean - (k1 + k2 d)`` per distance [1/V].
        distance_residuals: (m,) eq. 2 applied to ``v_mean`` minus the true distance [m].
    """

    k1: float
    k2: float
    cov: np.ndarray
    residuals: np.ndarray
    distance_residuals: np.ndarray

    @property
    def k1_std(self) -> float:
        return float(math.sqrt(self.cov[0, 0]))

    @property
    def k2_std(self) -> float:
        return float(math.sqrt(self.cov[1, 1]))

    @property
    def rms(self) -> float:
        """RMS of the inverse-voltage residuals [1/V]."""
        return float(np.sqrt(np.mean(self.residuals**2)))

    @property
    def distance_rms(self) -> float:
        """RMS of the distance residuals [m]."""
        return float(np.sqrt(np.mean(self.distance_residuals**2)))


def fit_inverse_voltage(stats: SweepStats, weighted: bool = True) -> InverseVoltageFit:
    """Least-squares line ``1/v = k1 + k2 d`` (eq. 2, Fig. 10) through the per-distance means.

    The ordinate is ``1 / v_mean`` (the noise is additive in the voltage, so the mean voltage is
    unbiased while the mean of ``1/v`` is not). With ``weighted``, each distance is weighted by
    the inverse of the delta-method variance of its ordinate, ``var(1/v_mean) = var_v / (N v^4)``:
    far readings (low voltage) carry much more noise in ``1/v`` than near ones.
    """
    if len(stats) < 2:
        raise ValueError("the line fit needs readings at two distances at least")
    d, y = stats.distance, stats.inv_v
    A = np.column_stack([np.ones_like(d), d])
    w = np.ones_like(d)
    if weighted:
        var_y = stats.v_var / (stats.count * stats.v_mean**4)
        good = np.isfinite(var_y) & (var_y > 0)
        if np.any(good):  # a station without spread (one reading, or noise-free) gets the
            w = 1.0 / np.where(good, var_y, np.min(var_y[good]))  # smallest variance seen
    (k1, k2), cov = _wls(A, y, w)
    res = y - (k1 + k2 * d)
    d_hat = (y - k1) / k2  # eq. 2
    return InverseVoltageFit(float(k1), float(k2), cov, res, d_hat - d)


@dataclass(frozen=True)
class VarianceFit:
    """The voltage variance model ``var_v = var_d d + var_k`` (Fig. 11).

    Attributes:
        var_k: constant term [V^2].
        var_d: term proportional to the distance [V^2/m].
        cov: (2, 2) covariance of (var_k, var_d).
        residuals: (m,) measured minus modelled variance per distance [V^2].
        quantization: the variance subtracted from the measurements before the fit [V^2].
    """

    var_k: float
    var_d: float
    cov: np.ndarray
    residuals: np.ndarray
    quantization: float = 0.0

    @property
    def var_k_std(self) -> float:
        return float(math.sqrt(self.cov[0, 0]))

    @property
    def var_d_std(self) -> float:
        return float(math.sqrt(self.cov[1, 1]))

    @property
    def rms(self) -> float:
        """RMS of the variance residuals [V^2]."""
        return float(np.sqrt(np.mean(self.residuals**2)))

    def __call__(self, d: np.ndarray) -> np.ndarray:
        """Modelled voltage variance at distance ``d`` [m] -> [V^2]."""
        return self.var_d * np.asarray(d, dtype=np.float64) + self.var_k


def fit_voltage_variance(
    stats: SweepStats, weighted: bool = True, quantization: float = 0.0, iterations: int = 10
) -> VarianceFit:
    """Fit ``var_v = var_d d + var_k`` to the per-distance sample variances (Fig. 11).

    A sample variance of N Gaussian readings with true variance s^2 has variance
    ``2 s^4 / (N - 1)``; with ``weighted`` the fit is iteratively reweighted least squares with
    those weights evaluated on the current model (not on the noisy sample variances themselves,
    which would favour the distances that happen to read low), starting from plain least squares.

    Args:
        stats: per-distance statistics.
        weighted: weighted (default) or plain least squares.
        quantization: a variance [V^2] subtracted from every measured variance first (e.g. the
            ADC's ``q^2 / (12 n)`` when the noise model excludes quantization); 0 keeps them.
        iterations: reweighting passes.
    """
    ok = np.isfinite(stats.v_var) & (stats.count > 1)
    if np.count_nonzero(ok) < 2:
        raise ValueError("the variance fit needs two distances with two readings or more")
    d = stats.distance[ok]
    y = stats.v_var[ok] - quantization
    n = stats.count[ok].astype(np.float64)
    A = np.column_stack([np.ones_like(d), d])
    p, cov = _wls(A, y, np.ones_like(d))
    if weighted:
        for _ in range(iterations):
            model = A @ p
            floor = max(float(np.max(np.abs(y))) * 1e-6, 1e-30)
            model = np.maximum(model, floor)
            w = (n - 1.0) / (2.0 * model**2)
            p_new, cov = _wls(A, y, w)
            if np.allclose(p_new, p, rtol=1e-12, atol=0.0):
                p = p_new
                break
            p = p_new
    var_k, var_d = float(p[0]), float(p[1])
    res = np.full(stats.distance.shape, np.nan)
    res[ok] = y - (var_k + var_d * d)
    return VarianceFit(var_k, var_d, cov, res, float(quantization))


@dataclass(frozen=True)
class IRCalibration:
    """A sensor's calibration: the two fits and the data they came from."""

    stats: SweepStats
    line: InverseVoltageFit
    variance: VarianceFit
    sensor: int | None = None  # sensor index, None when pooled

    @property
    def k1(self) -> float:
        return self.line.k1

    @property
    def k2(self) -> float:
        return self.line.k2

    @property
    def var_k(self) -> float:
        return self.variance.var_k

    @property
    def var_d(self) -> float:
        return self.variance.var_d

    def apply(self, params: IRParams) -> IRParams:
        """``params`` with this calibration's k1, k2, var_k, var_d."""
        return replace(params, k1=self.k1, k2=self.k2, var_k=self.var_k, var_d=self.var_d)

    def as_dict(self) -> dict:
        """Numbers for JSON: the four parameters, their standard deviations and residual RMS."""
        return {
            "sensor": self.sensor,
            "k1": self.k1,
            "k2": self.k2,
            "var_k": self.var_k,
            "var_d": self.var_d,
            "k1_std": self.line.k1_std,
            "k2_std": self.line.k2_std,
            "var_k_std": self.variance.var_k_std,
            "var_d_std": self.variance.var_d_std,
            "inv_v_rms": self.line.rms,
            "distance_rms_m": self.line.distance_rms,
            "var_rms_V2": self.variance.rms,
            "quantization_V2": self.variance.quantization,
            "distances": len(self.stats),
            "readings": int(np.sum(self.stats.count)),
        }


def calibrate_ir(
    data: SweepData,
    sensor: int | None = None,
    vref: float = 2.56,
    adc_bits: int = 8,
    weighted: bool = True,
    quantization: float | None = None,
    resolution: float = 1e-6,
) -> IRCalibration:
    """The whole section III fit from raw readings of one sensor (or all pooled).

    Args:
        data: the readings.
        sensor: the sensor to fit; None pools every row.
        vref: ADC reference voltage [V].
        adc_bits: ADC resolution.
        weighted: weighted least squares for both fits (see the fit functions).
        quantization: variance [V^2] removed from the measured variances before the variance fit;
            None = the ADC's ``q^2 / (12 n)`` (Sheppard's correction; the noise model's var_v
            excludes quantization), 0 = none.
        resolution: readings closer than this are one station [m].
    """
    rows = data.select(sensor)
    if len(rows) == 0:
        raise ValueError(f"no readings for sensor {sensor}")
    if quantization is None:
        n = np.unique(rows.samples)
        if len(n) != 1:
            raise ValueError("mixed sample counts: give the quantization variance explicitly")
        quantization = quantization_variance(vref, adc_bits, int(n[0]))
    v = voltage_from_sums(rows.adc_sum, rows.samples, vref, adc_bits)  # eq. 1
    stats = sweep_statistics(rows.distance, v, resolution)
    return IRCalibration(
        stats,
        fit_inverse_voltage(stats, weighted),
        fit_voltage_variance(stats, weighted, quantization),
        sensor,
    )


def _g(x: float) -> str:
    return f"{x:.6g}"


def noise_snippet(cal: IRCalibration, indent: str = "") -> str:
    """The ``<IRSharp><noise var_k= var_d= offset= gain=/></IRSharp>`` element for a robot file
    (SimTwo's attribute names: ``offset`` = k1 [1/V], ``gain`` = k2 [1/(V m)])."""
    note = "" if cal.sensor is None else f" <!-- sensor {cal.sensor} -->"
    return (
        f"{indent}<IRSharp>{note}\n"
        f'{indent}  <noise var_k="{_g(cal.var_k)}" var_d="{_g(cal.var_d)}" '
        f'offset="{_g(cal.k1)}" gain="{_g(cal.k2)}"/>\n'
        f"{indent}</IRSharp>\n"
    )


_IRSHARP = re.compile(r"<IRSharp\b.*?</IRSharp\s*>", re.DOTALL)
_NOISE = re.compile(r"<noise\b[^>]*?/>", re.DOTALL)


def patch_robot_xml(text: str, calibrations: dict[int | None, IRCalibration]) -> str:
    """A robot file's text with the ``<noise>`` of its ``<IRSharp>`` sensors replaced.

    ``calibrations`` maps a sensor index (document order of the ``<IRSharp>`` elements) to its
    calibration; the key ``None`` applies to every sensor without its own entry. Sensors without
    a ``<noise>`` element get one before their closing tag. Everything else is kept byte for byte.
    """
    blocks = list(_IRSHARP.finditer(text))
    if not blocks:
        raise ValueError("the robot file has no <IRSharp> element")
    out, last = [], 0
    for k, m in enumerate(blocks):
        cal = calibrations.get(k, calibrations.get(None))
        out.append(text[last : m.start()])
        block = m.group(0)
        if cal is not None:
            noise = (
                f'<noise var_k="{_g(cal.var_k)}" var_d="{_g(cal.var_d)}" '
                f'offset="{_g(cal.k1)}" gain="{_g(cal.k2)}"/>'
            )
            if _NOISE.search(block):
                block = _NOISE.sub(lambda _m, new=noise: new, block, count=1)
            else:
                close = block.rindex("</IRSharp")
                block = block[:close] + noise + block[close:]
        out.append(block)
        last = m.end()
    out.append(text[last:])
    return "".join(out)


# --------------------------------------------------------------------------------------------
# Odometry
# --------------------------------------------------------------------------------------------


def robot_displacements(poses: np.ndarray) -> np.ndarray:
    """(N, 3) robot-frame motion ``(dx, dy, dtheta)`` over each period from (N + 1, 3) poses.

    Exact for a constant body twist over the period: the chord rotated into the frame at the
    mid-period heading, divided by ``sinc(dtheta / 2)`` to turn the chord into the body-frame
    travel that eq. 13 maps onto the wheels [m, m, rad].
    """
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise ValueError(f"poses must be (N + 1, 3) with N >= 1, got {p.shape}")
    dth = np.asarray(wrap_angle(np.diff(p[:, 2])))
    mid = p[:-1, 2] + 0.5 * dth
    dxw, dyw = np.diff(p[:, 0]), np.diff(p[:, 1])
    c, s = np.cos(mid), np.sin(mid)
    half = 0.5 * dth
    safe = np.where(np.abs(half) > 1e-12, half, 1.0)
    sinc = np.where(np.abs(half) > 1e-12, np.sin(safe) / safe, 1.0 - half**2 / 6.0)
    dx = (c * dxw + s * dyw) / sinc
    dy = (-s * dxw + c * dyw) / sinc
    return np.column_stack([dx, dy, dth])


@dataclass(frozen=True)
class OdometryFit:
    """Fitted wheel radius and wheel distance.

    Attributes:
        radius: wheel radius r [m].
        center_dist: L [m].
        cov: (2, 2) covariance of (radius, center_dist) [m^2].
        residual_rms: RMS of the rim-travel residuals per wheel and window [m].
        periods: control periods used.
    """

    radius: float
    center_dist: float
    cov: np.ndarray
    residual_rms: float
    periods: int

    def apply(self, robot: RobotParams) -> RobotParams:
        """``robot`` with the fitted wheel radius and L."""
        return replace(robot, wheels=replace(robot.wheels, radius=self.radius,
                                             center_dist=self.center_dist))


def fit_odometry(
    encoders: np.ndarray,
    poses: np.ndarray,
    angles: np.ndarray,
    ppr: int,
    mask: np.ndarray | None = None,
    window: int = 1,
) -> OdometryFit:
    """Least-squares wheel radius and L from encoder increments and the true motion (eq. 13).

    Per wheel i and period k, eq. 13 in the robot frame reads
    ``r * phi_ik = -sin(b_i) dx_k + cos(b_i) dy_k + L dtheta_k`` with ``phi = 2 pi n / ppr`` the
    wheel rotation [rad]. Divided by r it is linear in ``a = 1/r`` and ``c = L/r`` with the noisy
    quantity (the quantized encoder count) alone on the left:
    ``phi_ik = a (-sin b_i dx_k + cos b_i dy_k) + c dtheta_k``. Rows are summed over ``window``
    consecutive periods (the encoder remainder carries over, so sums are less quantized; noise in
    the true poses largely telescopes); windows containing a masked period are dropped.

    Args:
        encoders: (N, 3) encoder increments of each period [counts].
        poses: (N + 1, 3) true poses at the period boundaries (world frame) [m, m, rad].
        angles: (3,) wheel angles b_i [rad].
        ppr: encoder counts per wheel revolution.
        mask: (N,) bool, periods to use (e.g. no collision, no slip); default all.
        window: periods per least-squares row.
    """
    n = np.asarray(encoders, dtype=np.float64)
    p = np.asarray(poses, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 3 or p.shape != (len(n) + 1, 3):
        raise ValueError(f"need encoders (N, 3) and poses (N + 1, 3), got {n.shape}, {p.shape}")
    if window < 1:
        raise ValueError("window must be >= 1")
    use = np.ones(len(n), bool) if mask is None else np.asarray(mask, bool).reshape(len(n))
    use &= np.all(np.isfinite(p[:-1]), 1) & np.all(np.isfinite(p[1:]), 1)
    b = np.asarray(angles, dtype=np.float64)
    delta = np.nan_to_num(robot_displacements(np.nan_to_num(p)))
    phi = 2.0 * np.pi * n / ppr  # wheel rotation per period [rad]
    trans = -np.sin(b) * delta[:, 0:1] + np.cos(b) * delta[:, 1:2]  # (N, 3), eq. 13 rows
    rot = np.broadcast_to(delta[:, 2:3], trans.shape)
    m = len(n) // window
    if m == 0:
        raise ValueError(f"{len(n)} periods, fewer than one window of {window}")

    def windows(x: np.ndarray) -> np.ndarray:
        return x[: m * window].reshape(m, window, *x.shape[1:]).sum(1)

    keep = windows(use.astype(np.float64)) == window
    if not np.any(keep):
        raise ValueError("no usable periods (all masked or without ground truth)")
    y = windows(phi)[keep].reshape(-1)
    A = np.column_stack([windows(trans)[keep].reshape(-1), windows(rot)[keep].reshape(-1)])
    if np.linalg.matrix_rank(A) < 2:
        raise ValueError("the run must both translate and rotate to separate r and L")
    (a, c), cov_ac = _wls(A, y, np.ones_like(y))
    r, L = 1.0 / a, c / a
    J = np.array([[-1.0 / a**2, 0.0], [-c / a**2, 1.0 / a]])  # d(r, L) / d(a, c)
    res = (y - A @ np.array([a, c])) * r  # rim travel [m]
    return OdometryFit(
        float(r), float(L), J @ cov_ac @ J.T, float(np.sqrt(np.mean(res**2))),
        int(np.count_nonzero(keep) * window),
    )


def fit_odometry_log(log, window: int = 1) -> OdometryFit:
    """``fit_odometry`` on a run log (``omni_env.recorder.RunLog``) with ground truth.

    Record k's encoder increments cover the period from record k - 1 to record k; periods with
    a collision (the wheels turn, the robot does not) or without a true pose at both ends are
    left out. The nominal ``angles`` and ``ppr`` come from the log's robot parameters.
    """
    robot = log.robot
    steps = np.flatnonzero(log.steps)
    if len(steps) == 0 or steps[0] == 0:
        raise ValueError("the log has no steps after its reset record")
    rows = np.concatenate([[steps[0] - 1], steps])
    poses = log.true_pose[rows]
    mask = ~np.asarray(log.collision[steps], bool)
    if not np.any(np.all(np.isfinite(poses), 1)):
        raise ValueError("the log has no ground truth (true_pose): odometry cannot be fitted")
    return fit_odometry(log.encoders[steps], poses, robot.wheels.angles_array, robot.wheels.ppr,
                        mask=mask, window=window)
