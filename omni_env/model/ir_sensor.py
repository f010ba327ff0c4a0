"""The Sharp GP2D120 infra-red distance sensor model (paper section III, DESIGN section 5).

All functions work over arrays whose last dimension is the sensor index (n sensors, each with its
own constants in an :class:`IRModel`); leading dimensions (robots, time) broadcast. Distances in
metres, voltages in volts (at the ADC input, after the divider), variances in V^2 and m^2.

The chain from a true distance to a reading:

1. ``voltage(d)``: ``v = 1 / (k2 d + k1)`` (eq. 2 inverted) on [d_min, inf); below d_min the
   fold-back curve, a Gaussian bump ``v_p exp(-(d - d_peak)^2 / (2 w^2))`` peaking at d_peak
   (0.06 m) and joined to eq. 2 at d_min with equal value and slope. A wall closer than d_peak
   gives a voltage that falls again, so it reads as farther (at 0.03 m: about 0.12 m). No hit
   (``d = inf``) gives 0 V; beyond d_max the eq. 2 curve continues (a low voltage, read as > d_max,
   i.e. invalid, except that noise can carry a reading just beyond d_max back inside the range, as
   with the real sensor).
2. ``adc_sums(d, model, rng)``: each of the ``samples`` (10) ADC samples per period is the voltage
   plus Gaussian noise, quantized to ``adc_bits`` (8) against Vref (2.56 V): ``round(v / Vref *
   255)``, clipped to [0, 255]; the robot sends the sum. Noise choice: the paper's ``var_v`` (and
   SimTwo's ``var_v = var_d d + var_k``) is the variance of the voltage ``v`` of eq. 1, the
   average of the n samples, measured over 256 periods. So each sample gets independent noise of
   variance ``n var_v`` and the average has variance ``var_v``. Quantization then adds about
   ``q^2 / (12 n)`` (q = Vref / 255, the noise dithers it): :func:`quantization_variance`.
   Rounding (not truncation) makes eq. 1 an unbiased inverse.
3. ``adc_to_distance(sums, model)``: eq. 1 then eq. 2; NaN outside [d_min, d_max] (invalid).

``adc_sums_fast`` replaces step 2 by one moment-matched normal per reading (10x fewer random
numbers) for large vector envs, also with a held ADC output (``hold``).

The localizer weights a reading by :func:`distance_variance` (eq. 4, 5) at the measured distance;
``inf`` for an invalid (NaN) reading.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from ..robot import IRParams

__all__ = [
    "FOLD_PEAK",
    "IRModel",
    "adc_sums",
    "adc_sums_fast",
    "adc_to_distance",
    "distance_for_std",
    "distance_variance",
    "held_rounding_cov",
    "quantization_variance",
    "slope",
    "sums_to_voltage",
    "voltage",
    "voltage_to_distance",
    "voltage_variance",
]

FOLD_PEAK = 0.06  # [m] distance of the voltage peak of the fold-back curve (below d_min)
# [counts] below this own-noise std, held_rounding_cov's closed form (exact while the two
# samples' difference stays within one count), above it the first three Fourier terms
HELD_SMALL_STD = 0.18
HELD_TERMS = 3


@dataclass(frozen=True, eq=False)
class IRModel:
    """Per-sensor constants of the GP2D120 model as (n,) arrays (see IRParams for the meaning).

    ``fold_v`` [V] and ``fold_w`` [m] are the derived fold-back curve parameters (peak voltage and
    width), computed by :meth:`from_params` so the curve joins eq. 2 smoothly at d_min.
    """

    k1: np.ndarray  # [1/V]
    k2: np.ndarray  # [1/(V m)]
    var_k: np.ndarray  # [V^2]
    var_d: np.ndarray  # [V^2/m]
    vref: np.ndarray  # [V]
    adc_max: np.ndarray  # [counts] full scale of one sample (255)
    samples: np.ndarray  # [-] samples summed per period (int)
    d_min: np.ndarray  # [m]
    d_max: np.ndarray  # [m]
    d_peak: np.ndarray  # [m] fold-back peak
    fold_v: np.ndarray  # [V] fold-back peak voltage
    fold_w: np.ndarray  # [m] fold-back width

    def __post_init__(self) -> None:
        n = None
        for f in fields(self):
            dtype = np.int64 if f.name in ("adc_max", "samples") else np.float64
            a = np.array(getattr(self, f.name), dtype=dtype).reshape(-1)
            if n is None:
                n = len(a)
            elif len(a) != n:
                raise ValueError(f"IRModel.{f.name} has {len(a)} entries, expected {n}")
            a.setflags(write=False)
            object.__setattr__(self, f.name, a)

    @property
    def n(self) -> int:
        return len(self.k1)

    @property
    def count_volts(self) -> np.ndarray:
        """(n,) voltage of one ADC count, Vref / 255 [V]."""
        return self.vref / self.adc_max

    @classmethod
    def from_params(
        cls, sensors: Sequence[IRParams] | IRParams, d_peak: float = FOLD_PEAK
    ) -> IRModel:
        """Pack the sensors' constants (``robot.sensors``) into arrays (empty for a robot
        without IR sensors)."""
        if isinstance(sensors, IRParams):
            sensors = [sensors]
        sensors = list(sensors)

        def col(name: str) -> np.ndarray:
            return np.array([getattr(s, name) for s in sensors], dtype=np.float64)

        k1, k2, d_min = col("k1"), col("k2"), col("d_min")
        if np.any(d_min <= d_peak):
            raise ValueError(f"d_min must exceed the fold-back peak {d_peak} m")
        # fold-back Gaussian through (d_min, v0) with slope m0 = -k2 v0^2 (eq. 4) there
        v0 = 1.0 / (k2 * d_min + k1)
        x = d_min - d_peak
        w2 = x / (k2 * v0)  # from m0 = -v0 x / w^2
        fold_v = v0 * np.exp(x * x / (2.0 * w2))
        return cls(
            k1=k1,
            k2=k2,
            var_k=col("var_k"),
            var_d=col("var_d"),
            vref=col("vref"),
            adc_max=np.array([s.adc_max for s in sensors], dtype=np.int64),
            samples=np.array([s.samples for s in sensors], dtype=np.int64),
            d_min=d_min,
            d_max=col("d_max"),
            d_peak=np.full(len(sensors), d_peak),
            fold_v=fold_v,
            fold_w=np.sqrt(w2),
        )


def voltage(d: np.ndarray, model: IRModel) -> np.ndarray:
    """Noise-free sensor voltage [V] at true distance d [m] (..., n).

    ``1 / (k2 d + k1)`` for d >= d_min (eq. 2 inverted); the fold-back curve below; 0 V for
    d = inf (no wall) and NaN; negative d is treated as 0.
    """
    d = np.asarray(d, dtype=np.float64)
    d = np.where(d >= 0.0, d, np.where(np.isnan(d), np.inf, 0.0))
    with np.errstate(over="ignore"):
        v = 1.0 / (model.k2 * d + model.k1)  # eq. 2 inverted
    z = (d - model.d_peak) / model.fold_w
    fold = model.fold_v * np.exp(-0.5 * z * z)
    return np.where(d < model.d_min, fold, v)


def slope(d: np.ndarray, model: IRModel) -> np.ndarray:
    """Voltage derivative m = dv/dd [V/m] of the eq. 2 fit (eq. 4): ``-k2 / (d k2 + k1)^2``."""
    d = np.asarray(d, dtype=np.float64)
    return -model.k2 / (d * model.k2 + model.k1) ** 2  # eq. 4


def voltage_variance(d: np.ndarray, model: IRModel) -> np.ndarray:
    """Variance of the averaged voltage v of eq. 1 [V^2]: SimTwo's ``var_d d + var_k``."""
    d = np.asarray(d, dtype=np.float64)
    return model.var_d * d + model.var_k


def quantization_variance(d: np.ndarray, model: IRModel) -> np.ndarray:
    """Variance [V^2] the 8-bit quantization adds to the averaged voltage: ``q^2 / (12 n)``,
    q = Vref / 255 (valid while the per-sample noise, std ``sqrt(n var_v)`` >= 2 counts here,
    dithers the quantizer). Broadcast to the shape of d."""
    d = np.asarray(d, dtype=np.float64)
    q = model.count_volts
    shape = np.broadcast_shapes(d.shape, q.shape)
    return np.broadcast_to(q * q / (12.0 * model.samples), shape).copy()


def distance_variance(
    d: np.ndarray, model: IRModel, include_quantization: bool = False
) -> np.ndarray:
    """Distance variance [m^2] at distance d (eq. 5): ``var_v / m^2`` with m from eq. 4.

    ``include_quantization`` adds :func:`quantization_variance` to var_v (the variance of an
    actual ADC reading). Non-finite d (an invalid reading, NaN) gives ``inf``.
    """
    d = np.asarray(d, dtype=np.float64)
    dd = np.where(np.isfinite(d), d, 0.0)
    var_v = voltage_variance(dd, model)
    if include_quantization:
        var_v = var_v + quantization_variance(dd, model)
    var = var_v / slope(dd, model) ** 2  # eq. 5
    return np.where(np.isfinite(d), var, np.inf)


def distance_for_std(
    max_std: float, model: IRModel, include_quantization: bool = False
) -> np.ndarray:
    """(n,) the largest distance [m] in [d_min, d_max] whose eq. 5 std is at most ``max_std``
    [m] (0 where even d_min is noisier; d_max where all of the range is within it). Eq. 5's
    std grows with the distance (var_v grows, the slope of eq. 4 falls), so this is a
    bisection on [d_min, d_max] (60 halvings: to 1e-18 of the range)."""
    lo = np.asarray(model.d_min, dtype=np.float64).copy()
    hi = np.asarray(model.d_max, dtype=np.float64).copy()
    limit = float(max_std) ** 2

    def ok(d: np.ndarray) -> np.ndarray:
        return distance_variance(d, model, include_quantization) <= limit

    top, bottom = ok(hi), ok(lo)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        good = ok(mid)
        lo, hi = np.where(good, mid, lo), np.where(good, hi, mid)
    return np.where(top, np.asarray(model.d_max, dtype=np.float64), np.where(bottom, lo, 0.0))


def adc_sums(
    d_true: np.ndarray,
    model: IRModel,
    rng: np.random.Generator | None,
    *,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """The robot's ADC sums (..., n) int64 for true distances (..., n) [m] (eq. 1 chain).

    Each of ``samples`` samples: voltage + N(0, samples * var_v) noise (so the average has the
    paper's var_v), ``round(v / Vref * 255)`` clipped to [0, 255]; the samples are summed.
    The noise is one ``rng.standard_normal(d.shape + (max samples,))`` draw, or ``normals`` of
    that shape when given (the simulator's counter-based normals; then ``rng`` must be None).
    ``rng=None`` and no ``normals``: noise-free (every sample equals the quantized voltage).
    """
    d = np.asarray(d_true, dtype=np.float64)
    if d.shape[-1:] != (model.n,):
        raise ValueError(f"adc_sums: last dimension must be the {model.n} sensors, got {d.shape}")
    v = voltage(d, model)
    scale = model.adc_max / model.vref  # counts per volt
    s_max = int(model.samples.max(initial=1))
    x = _noise(rng, normals, d.shape + (s_max,), "adc_sums")
    if x is None:
        counts = np.clip(np.rint(v * scale), 0, model.adc_max)
        return (counts * model.samples).astype(np.int64)
    std = np.sqrt(model.samples * voltage_variance(np.where(np.isfinite(d), d, 0.0), model))
    # in place from here: one big temporary
    x *= (std * scale)[..., None]
    x += (v * scale)[..., None]
    np.rint(x, out=x)
    np.clip(x, 0, model.adc_max[:, None], out=x)
    if np.any(model.samples != s_max):
        x *= np.arange(s_max) < model.samples[:, None]
    return x.sum(axis=-1).astype(np.int64)


def held_rounding_cov(own_std: np.ndarray) -> np.ndarray:
    """Covariance [counts^2] of the rounding errors of two ADC samples that share one held
    output's noise and differ by their own noises of std ``own_std`` [counts] each.

    A sample is ``x = c + u`` (c: the part two samples share, u: the own part), its rounding
    error ``e = rint(x) - x``, the sawtooth ``-sum_m (-1)^(m+1) sin(2 pi m x) / (pi m)``. With
    the shared part dithering the quantizer (c mod 1 uniform), the errors of two samples depend
    only on the difference of their own parts, ``W = u_k - u_l ~ N(0, 2 own_std^2)``:

        Cov(e_k, e_l) = sum_m E[cos(2 pi m W)] / (2 pi^2 m^2)
                      = sum_m exp(-4 pi^2 m^2 own_std^2) / (2 pi^2 m^2),

    1/12 (= Var e) for own_std = 0 (one value read twice: identical errors) and negligible from
    own_std ~ 0.5 count (independent errors). The series converges slowly for small own_std;
    there ``sum_m cos(2 pi m w) / m^2 = pi^2 B2(|w|)`` (B2(w) = w^2 - w + 1/6, for |w| <= 1)
    gives the closed form ``E[B2(|W|)] / 2 = 1/12 - own_std / sqrt(pi) + own_std^2``. The two
    agree to 3e-6 counts^2 at ``HELD_SMALL_STD``, where the form switches.
    """
    su = np.asarray(own_std, dtype=np.float64)
    small = 1.0 / 12.0 - su / np.sqrt(np.pi) + su * su
    series = np.zeros_like(su)
    for m in range(1, HELD_TERMS + 1):
        series = series + np.exp(-4.0 * np.pi**2 * m * m * (su * su)) / (2.0 * np.pi**2 * m * m)
    return np.where(su <= HELD_SMALL_STD, small, series)


def adc_sums_fast(
    d_true: np.ndarray,
    model: IRModel,
    rng: np.random.Generator | None,
    *,
    normals: np.ndarray | None = None,
    hold: float = 0.0,
) -> np.ndarray:
    """A moment-matched approximation of :func:`adc_sums` with one normal per reading.

    The exact chain's sum has mean ``n * v / q`` counts and variance ``n (sigma_s^2 + 1/12)``
    (sigma_s = per-sample noise in counts, the quantizer dithered by it); here the sum is
    ``rint(n v / q + sqrt(n sigma_s^2 + (n - 1) / 12) z)`` clipped to [0, n * 255] (the final
    rounding adds the last 1/12). Valid while sigma_s >= about 1 count (1.8-2.5 counts with the
    defaults); 10 times fewer random numbers, for big vector envs. ``normals`` (shape of d)
    replace the ``rng.standard_normal(d.shape)`` draw. ``rng=None`` and no ``normals``:
    identical to :func:`adc_sums`. Consumes ``rng`` differently from :func:`adc_sums`.

    ``hold`` in [0, 1]: the held ADC output of the exact chain (``model.plant.sense``,
    ``effects.adc_sample_noise``), the correlation of two samples of a period. There sample k
    is ``x_k = mu + s (sqrt(h) z_c + sqrt(1 - h) z_k)`` counts with ``s^2 = sigma_s^2 / (n h + 1
    - h)``, so

    - the unrounded sum keeps its variance: ``n s^2 + n (n - 1) h s^2 = n s^2 (n h + 1 - h) = n
      sigma_s^2`` (the held output keeps the paper's var_v of the mean);
    - the rounding errors are no longer independent: each still has variance 1/12, but two of
      them covary by :func:`held_rounding_cov` of the samples' own std ``s sqrt(1 - h)``, so the
      sum gains ``n (n - 1) held_rounding_cov(s sqrt(1 - h))`` (at h = 1: the n identical errors
      of one value, n^2 / 12 in all).

    The fast sum's variance is then ``n sigma_s^2 + (n - 1) / 12 + n (n - 1) C`` before its
    final rounding; h = 0 adds nothing (the errors of independent samples are independent).
    """
    if not 0.0 <= hold <= 1.0:
        raise ValueError(f"adc_sums_fast: hold must be in [0, 1], got {hold!r}")
    d = np.asarray(d_true, dtype=np.float64)
    if d.shape[-1:] != (model.n,):
        raise ValueError(f"adc_sums_fast: last dimension must be the {model.n} sensors, got "
                         f"{d.shape}")
    x = _noise(rng, normals, d.shape, "adc_sums_fast")
    if x is None:
        return adc_sums(d, model, None)
    scale = model.adc_max / model.vref  # counts per volt
    n = model.samples
    var_s = n * voltage_variance(np.where(np.isfinite(d), d, 0.0), model) * scale**2
    if hold > 0.0:
        own = np.sqrt(var_s * (1.0 - hold) / (n * hold + 1.0 - hold))
        x *= np.sqrt(n * var_s + (n - 1) / 12.0 + n * (n - 1.0) * held_rounding_cov(own))
    else:
        x *= np.sqrt(n * var_s + (n - 1) / 12.0)
    x += n * scale * voltage(d, model)
    np.rint(x, out=x)
    np.clip(x, 0, n * model.adc_max, out=x)
    return x.astype(np.int64)


def _noise(
    rng: np.random.Generator | None, normals: np.ndarray | None, shape: tuple[int, ...], who: str
) -> np.ndarray | None:
    """A fresh float64 array of standard normals of ``shape`` (drawn or copied), None: no noise."""
    if normals is None:
        return None if rng is None else rng.standard_normal(shape)
    if rng is not None:
        raise ValueError(f"{who}: pass rng or normals, not both")
    normals = np.asarray(normals, dtype=np.float64)
    if normals.shape != shape:
        raise ValueError(f"{who}: normals must have shape {shape}, got {normals.shape}")
    return normals.copy()


def sums_to_voltage(sums: np.ndarray, model: IRModel) -> np.ndarray:
    """Eq. 1: ``v = Vref * sum / (n * 255)`` [V] from ADC sums (..., n)."""
    return model.vref * np.asarray(sums, dtype=np.float64) / (model.samples * model.adc_max)


def voltage_to_distance(v: np.ndarray, model: IRModel) -> np.ndarray:
    """Eq. 2: ``d = (1/v - k1) / k2`` [m], without the validity check (inf for v = 0)."""
    with np.errstate(divide="ignore"):
        return (1.0 / np.asarray(v, dtype=np.float64) - model.k1) / model.k2  # eq. 2


def adc_to_distance(sums: np.ndarray, model: IRModel) -> np.ndarray:
    """Distances [m] (..., n) from ADC sums (eq. 1 then eq. 2); NaN outside [d_min, d_max]."""
    d = voltage_to_distance(sums_to_voltage(sums, model), model)
    return np.where((d >= model.d_min) & (d <= model.d_max), d, np.nan)
