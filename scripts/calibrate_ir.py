"""``omni-nav calibrate-ir``: fit the GP2D120 model (section III, eq. 1-5) to readings at known
distances, draw the paper's Fig. 9-13 from them and write the robot-file snippet.

    omni-nav calibration-sweep -o out/ir_sweep.csv
    omni-nav calibrate-ir out/ir_sweep.csv -o out/ir_cal [--robot worlds/robots/omni3.xml]

Input: a CSV with columns ``distance_m, sensor, adc_sum[, samples]`` (one row per reading; see
``docs/calibration.md``), or a run log (``.omnilog``, e.g. ``calibration-sweep --log``) whose
``ir_true`` holds the known distance and ``ir_adc`` the sums. Each sensor is fitted on its own, and
all together ("pooled") when there are several:

- eq. 1: voltage of each reading; per distance, the mean and the variance over the readings;
- eq. 2 / Fig. 10: weighted least squares of ``1 / v_mean`` against ``d`` -> k1, k2;
- Fig. 11: ``var_v = var_d d + var_k`` by iteratively reweighted least squares, after removing the
  ADC quantization variance ``q^2 / (12 n)`` (``--no-quantization-correction`` keeps it);
- Fig. 12, 13: the slope (eq. 4) and the distance variance (eq. 5) of the fitted model, with the
  measured ones.

Writes to ``-o DIR``: ``fig09_voltage.png`` ... ``fig13_distance_variance.png``,
``ir_calibration.json`` (every number), ``ir_noise.xml`` (the ``<IRSharp><noise .../></IRSharp>``
snippet, pooled fit), ``ir_noise_sensorK.xml`` per sensor, and with ``--robot`` a copy of the
robot file with every sensor's ``<noise>`` replaced by its own fit (``*_calibrated.xml``).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from omni_env.calibration import (
    IRCalibration,
    SweepData,
    calibrate_ir,
    noise_snippet,
    patch_robot_xml,
    read_sweep_csv,
    voltage_from_sums,
)

__all__ = ["Args", "draw_figures", "fit_all", "format_table", "main", "read_readings"]


@dataclass
class Args:
    """Options of ``omni-nav calibrate-ir``."""

    data: tyro.conf.Positional[Path]
    """a sweep CSV (distance_m, sensor, adc_sum[, samples]) or a run log (.omnilog)"""
    out: Annotated[Path, tyro.conf.arg(aliases=["-o"])] = Path("out/ir_calibration")
    """output directory"""
    sensors: tuple[int, ...] = ()
    """sensors to fit (default: every sensor in the data)"""
    fit_min_cm: float = 7.0
    """shortest distance used [cm] (below it the sensor folds back)"""
    fit_max_cm: float = 100.0
    """longest distance used [cm]"""
    resolution_cm: float = 0.01
    """readings closer than this form one station [cm]; widen it for a moving-robot log"""
    vref: float = 2.56
    """ADC reference voltage [V] (eq. 1)"""
    adc_bits: int = 8
    """ADC resolution (eq. 1: 2^bits - 1 = 255)"""
    samples: int = 10
    """ADC samples per sum when the CSV has no samples column"""
    weighted: bool = True
    """weighted least squares (False: the paper's plain least squares)"""
    quantization_correction: bool = True
    """subtract the ADC quantization variance q^2 / (12 n) before the variance fit"""
    robot: Path | None = None
    """robot XML file to copy with the fitted <noise> of each sensor"""
    plots: bool = True
    """draw Fig. 9-13"""


def read_readings(path: Path, samples: int = 10) -> SweepData:
    """Readings from a sweep CSV or a run log (rows with a finite ``ir_true``)."""
    if path.suffix.lower() == ".csv":
        return read_sweep_csv(path, default_samples=samples)
    from omni_env.recorder import load_log

    log = load_log(path)
    robot = log.robot
    n = np.array([s.samples for s in robot.sensors])
    d = log.ir_true[log.steps]
    sums = log.ir_adc[log.steps]
    ok = np.isfinite(d)
    sensor = np.broadcast_to(np.arange(d.shape[1]), d.shape)
    return SweepData(d[ok], sensor[ok], sums[ok], np.broadcast_to(n, d.shape)[ok])


def fit_all(data: SweepData, args: Args) -> dict[int | None, IRCalibration]:
    """One calibration per sensor, plus the pooled one (key None) when there are several."""
    lo, hi = args.fit_min_cm / 100.0, args.fit_max_cm / 100.0
    m = (data.distance >= lo - 1e-9) & (data.distance <= hi + 1e-9)
    data = SweepData(data.distance[m], data.sensor[m], data.adc_sum[m], data.samples[m])
    sensors = list(args.sensors) or data.sensors
    if not sensors:
        raise ValueError(f"no readings between {args.fit_min_cm} and {args.fit_max_cm} cm")
    keep = np.isin(data.sensor, sensors)
    data = SweepData(data.distance[keep], data.sensor[keep], data.adc_sum[keep],
                     data.samples[keep])
    kw = {"vref": args.vref, "adc_bits": args.adc_bits, "weighted": args.weighted,
          "quantization": None if args.quantization_correction else 0.0,
          "resolution": args.resolution_cm / 100.0}
    fits: dict[int | None, IRCalibration] = {k: calibrate_ir(data, k, **kw) for k in sensors}
    if len(sensors) > 1:
        fits[None] = calibrate_ir(data, None, **kw)
    return fits


def format_table(fits: dict[int | None, IRCalibration]) -> str:
    """The fitted values with their standard deviations and residuals, one row per fit."""
    head = (f"{'sensor':>7} {'k1 [1/V]':>18} {'k2 [1/(V m)]':>18} {'var_k [V^2]':>20} "
            f"{'var_d [V^2/m]':>20} {'rms 1/v':>8} {'rms d [mm]':>10} {'rms var':>9}")
    rows = [head, "-" * len(head)]
    for k, c in fits.items():
        name = "pooled" if k is None else str(k)
        rows.append(
            f"{name:>7} {c.k1:>9.5f} ±{c.line.k1_std:<7.1e} {c.k2:>9.5f} ±{c.line.k2_std:<7.1e} "
            f"{c.var_k:>10.3e} ±{c.variance.var_k_std:<8.1e} "
            f"{c.var_d:>10.3e} ±{c.variance.var_d_std:<8.1e} "
            f"{c.line.rms:>8.2e} {c.line.distance_rms * 1e3:>10.3f} {c.variance.rms:>9.2e}")
    return "\n".join(rows)


def draw_figures(data: SweepData, fits: dict[int | None, IRCalibration], out: Path,
                 vref: float = 2.56, adc_bits: int = 8) -> list[Path]:
    """Fig. 9-13 from the data and the fits, as PNGs in ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omni_env.model import ir_sensor
    from omni_env.robot import IRParams

    out.mkdir(parents=True, exist_ok=True)
    per = {k: c for k, c in fits.items() if k is not None} or fits
    main_fit = fits.get(None) or next(iter(fits.values()))
    d_all = np.concatenate([c.stats.distance for c in fits.values()])
    dd = np.linspace(d_all.min(), d_all.max(), 300)

    def model_of(c: IRCalibration) -> ir_sensor.IRModel:
        return ir_sensor.IRModel.from_params(c.apply(IRParams(0.0, 0.0, 0.0, vref=vref,
                                                               adc_bits=adc_bits)))

    paths = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)

    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    label = {k: ("pooled" if k is None else f"sensor {k}") for k in fits}

    # Fig. 9: voltage characteristic
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (k, c) in enumerate(per.items()):
        s = c.stats
        ax.errorbar(s.distance * 100, s.v_mean, yerr=np.sqrt(s.v_var), fmt=".", ms=3,
                    color=colors[i % len(colors)], alpha=0.7, label=f"{label[k]} (mean ± 1 sd)")
    m = model_of(main_fit)
    ax.plot(dd * 100, ir_sensor.voltage(dd[:, None], m)[:, 0], "k-", lw=1.2,
            label=f"fit 1/(k1 + k2 d), {label[main_fit.sensor]}")
    ax.set(xlabel="distance d [cm]", ylabel="voltage v [V]",
           title="Fig. 9: IR distance sensor characteristic (eq. 1)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, "fig09_voltage.png")

    # Fig. 10: inverse voltage vs distance with the line
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (k, c) in enumerate(per.items()):
        ax.plot(c.stats.distance * 100, c.stats.inv_v, ".", ms=4, color=colors[i % len(colors)],
                label=f"{label[k]}: 1 / mean v")
    c = main_fit
    ax.plot(dd * 100, c.k1 + c.k2 * dd, "k-", lw=1.2,
            label=f"least squares: 1/v = {c.k1:.4f} + {c.k2:.4f} d (d in m)")
    ax.set(xlabel="distance d [cm]", ylabel="inverse voltage 1/v [1/V]",
           title="Fig. 10: voltage inverse vs distance (eq. 2)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, "fig10_inverse_voltage.png")

    # Fig. 11: voltage variance with the fit
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (k, c) in enumerate(per.items()):
        ax.plot(c.stats.distance * 100, (c.stats.v_var - c.variance.quantization) * 1e6, ".",
                ms=4, color=colors[i % len(colors)], label=f"{label[k]}: measured")
    c = main_fit
    ax.plot(dd * 100, c.variance(dd) * 1e6, "k-", lw=1.2,
            label=f"fit: {c.var_d:.3g} d + {c.var_k:.3g} V^2")
    q = c.variance.quantization
    note = f" (ADC quantization {q * 1e6:.2g} mV^2 removed)" if q else ""
    ax.set(xlabel="distance d [cm]", ylabel="voltage variance [mV^2]",
           title="Fig. 11: voltage variance" + note)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, "fig11_voltage_variance.png")

    # Fig. 12: voltage derivative (eq. 4), fitted model and finite differences of the data
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (k, c) in enumerate(per.items()):
        s = c.stats
        if len(s) >= 3:
            ax.plot(s.distance * 100, np.gradient(s.v_mean, s.distance), ".", ms=4,
                    color=colors[i % len(colors)], label=f"{label[k]}: finite differences")
    ax.plot(dd * 100, ir_sensor.slope(dd[:, None], model_of(main_fit))[:, 0], "k-", lw=1.2,
            label="eq. 4: -k2 / (d k2 + k1)^2")
    ax.set(xlabel="distance d [cm]", ylabel="voltage derivative m [V/m]",
           title="Fig. 12: voltage derivative (eq. 4)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, "fig12_voltage_derivative.png")

    # Fig. 13: distance variance (eq. 5) and the variance of the distances the readings give
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (k, c) in enumerate(per.items()):
        rows = data.select(k)
        v = voltage_from_sums(rows.adc_sum, rows.samples, vref, adc_bits)  # eq. 1
        d_read = (1.0 / v - c.k1) / c.k2  # eq. 2
        key = np.round(rows.distance / 1e-6)
        u, inv = np.unique(key, return_inverse=True)
        cnt = np.bincount(inv)
        mean = np.bincount(inv, d_read) / cnt
        var = np.bincount(inv, (d_read - mean[inv]) ** 2) / np.maximum(cnt - 1, 1)
        ax.semilogy(u * 1e-6 * 100, var * 1e4, ".", ms=4, color=colors[i % len(colors)],
                    label=f"{label[k]}: variance of eq. 2 distances")
    m = model_of(main_fit)
    ax.semilogy(dd * 100, ir_sensor.distance_variance(dd[:, None], m)[:, 0] * 1e4, "k-",
                lw=1.2, label="eq. 5: var_v / m^2")
    ax.semilogy(dd * 100, ir_sensor.distance_variance(dd[:, None], m, True)[:, 0] * 1e4, "k--",
                lw=1.0, label="eq. 5 with ADC quantization")
    ax.set(xlabel="distance d [cm]", ylabel="distance variance [cm^2]",
           title="Fig. 13: distance variance (eq. 5)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    save(fig, "fig13_distance_variance.png")
    return paths


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav calibrate-ir")
    if not args.data.exists():
        print(f"calibrate-ir: {args.data}: no such file", file=sys.stderr)
        return 2
    try:
        data = read_readings(args.data, args.samples)
        fits = fit_all(data, args)
    except ValueError as e:
        hint = ("; readings of a moving robot need stations: try --resolution-cm 1"
                if "two readings" in str(e) else "")
        print(f"calibrate-ir: {e}{hint}", file=sys.stderr)
        return 2
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    print(f"{len(data)} readings from {args.data}; fits over "
          f"{args.fit_min_cm:g}-{args.fit_max_cm:g} cm "
          f"({'weighted' if args.weighted else 'plain'} least squares)")
    print(format_table(fits))
    main_fit = fits.get(None) or next(iter(fits.values()))
    (out / "ir_noise.xml").write_text(noise_snippet(main_fit))
    for k, c in fits.items():
        if k is not None and len(fits) > 1:
            (out / f"ir_noise_sensor{k}.xml").write_text(noise_snippet(c))
    summary = {
        "source": str(args.data),
        "fit_range_m": [args.fit_min_cm / 100, args.fit_max_cm / 100],
        "weighted": args.weighted,
        "fits": [c.as_dict() for c in fits.values()],
        "per_distance": {
            ("pooled" if k is None else str(k)): {
                "distance_m": c.stats.distance.tolist(), "count": c.stats.count.tolist(),
                "v_mean_V": c.stats.v_mean.tolist(), "v_var_V2": c.stats.v_var.tolist(),
                "inv_v_residual": c.line.residuals.tolist(),
                "distance_residual_m": c.line.distance_residuals.tolist(),
                "var_residual_V2": c.variance.residuals.tolist(),
            } for k, c in fits.items()
        },
    }
    (out / "ir_calibration.json").write_text(_dump(summary))
    print(f"\nrobot-file snippet ({out / 'ir_noise.xml'}):\n{noise_snippet(main_fit)}")
    if args.robot is not None:
        per = {k: c for k, c in fits.items() if k is not None}
        patched = patch_robot_xml(args.robot.read_text(), {None: main_fit, **per})
        dest = out / f"{args.robot.stem}_calibrated.xml"
        dest.write_text(patched)
        print(f"calibrated robot file: {dest}")
    if args.plots:
        for p in draw_figures(data, fits, out, args.vref, args.adc_bits):
            print(f"wrote {p}")
    return 0


def _dump(obj: dict) -> str:
    """JSON with NaN written as null (portable)."""
    def clean(x):
        if isinstance(x, float):
            return x if np.isfinite(x) else None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x

    return json.dumps(clean(obj), indent=1)


if __name__ == "__main__":
    sys.exit(main())
