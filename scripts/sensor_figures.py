"""``omni-nav sensor-figures -o DIR``: the paper's Fig. 9-14 from the GP2D120 model.

    omni-nav sensor-figures -o out/sensor

Writes, from ``omni_env.model.ir_sensor`` with the default robot's sensor constants (or a robot file's):

- ``fig09_voltage.png``: voltage characteristic v(d) (eq. 2 inverted, fold-back below 7 cm) and the
  mean of simulated readings;
- ``fig10_inverse_voltage.png``: 1/v against distance with the line fit ``k2 d + k1`` (7-100 cm);
- ``fig11_voltage_variance.png``: voltage variance, model ``var_d d + var_k`` and simulated;
- ``fig12_voltage_derivative.png``: voltage derivative m (eq. 4);
- ``fig13_distance_variance.png``: distance variance (eq. 5), with quantization, and simulated;
- ``fig14_simulated_sensors.png``: two simulated sensors at two distances, with and without noise.

"Simulated" points use ``periods`` control periods per distance (the paper recorded 256), each the
ADC sum of 10 noisy 8-bit samples, converted by eq. 1 and 2.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

__all__ = ["FIGURES", "Args", "main", "make_figures"]

FIGURES = (
    "fig09_voltage.png",
    "fig10_inverse_voltage.png",
    "fig11_voltage_variance.png",
    "fig12_voltage_derivative.png",
    "fig13_distance_variance.png",
    "fig14_simulated_sensors.png",
)


@dataclass
class Args:
    """Options of ``omni-nav sensor-figures``."""

    output: Annotated[Path, tyro.conf.arg(aliases=("-o",))] = Path("out/sensor")
    """directory to write the PNGs into"""
    robot: Path | None = None
    """robot XML file for the sensor constants (default: the built-in Omni3 defaults)"""
    seed: int = 0
    """seed of the simulated readings"""
    periods: int = 256
    """simulated control periods per distance (the paper: 256)"""
    dpi: int = 130
    """resolution [dots per inch]"""


def make_figures(out: Path, sensor=None, seed: int = 0, periods: int = 256,
                 dpi: int = 130, progress: bool = True) -> list[Path]:
    """Write the six figures into ``out``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    from omni_env.model import ir_sensor as irs
    from omni_env.robot import default_robot

    sensor = default_robot().sensors[0] if sensor is None else sensor
    m = irs.IRModel.from_params(sensor)
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    d_min, d_max = float(m.d_min[0]), float(m.d_max[0])

    # simulated readings at the paper's kind of grid: every cm from 4 to 110 cm
    grid = np.arange(0.04, 1.105, 0.01)
    sums = irs.adc_sums(np.repeat(grid[:, None, None], periods, axis=1), m, rng)[..., 0]
    v_sim = irs.sums_to_voltage(sums[..., None], m)[..., 0]  # (distances, periods) [V]
    d_sim = irs.voltage_to_distance(v_sim[..., None], m)[..., 0]
    valid = (grid >= d_min) & (grid <= d_max)

    dd = np.linspace(0.0, 1.2, 600)
    dv = np.linspace(d_min, d_max, 400)
    col = lambda x: np.asarray(x)[:, None]

    def new(title: str):
        fig, ax = plt.subplots(figsize=(6.0, 4.0))
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        return fig, ax

    def shade(ax) -> None:
        ax.axvspan(0, d_min * 100, color="0.9", zorder=0)
        ax.axvspan(d_max * 100, 120, color="0.9", zorder=0)

    paths = []

    def fig09():
        fig, ax = new("Fig. 9  IR distance sensor characteristic (GP2D120)")
        shade(ax)
        ax.plot(dd * 100, irs.voltage(col(dd), m)[:, 0], "k-", lw=1.3,
                label="model: 1/(k2 d + k1), fold-back below 7 cm")
        ax.plot(grid * 100, v_sim.mean(axis=1), "o", ms=3, color="tab:blue",
                label=f"simulated mean of {periods} readings")
        ax.set_xlabel("distance d [cm]")
        ax.set_ylabel("voltage v [V]")
        ax.set_xlim(0, 120)
        ax.legend()
        return fig

    def fig10():
        fig, ax = new("Fig. 10  Voltage inverse vs distance")
        shade(ax)
        ax.plot(grid[valid] * 100, 1.0 / v_sim[valid].mean(axis=1), "o", ms=3, color="tab:blue",
                label="simulated readings (1 / mean v)")
        k1, k2 = float(m.k1[0]), float(m.k2[0])
        ax.plot(dv * 100, k2 * dv + k1, "k-", lw=1.3,
                label=f"line fit: 1/v = {k2:.4f} d + {k1:.4f}")
        ax.set_xlabel("distance d [cm]")
        ax.set_ylabel("1 / v [1/V]")
        ax.set_xlim(0, 120)
        ax.legend()
        return fig

    def fig11():
        fig, ax = new("Fig. 11  Voltage variance")
        ax.plot(dv * 100, irs.voltage_variance(col(dv), m)[:, 0] * 1e6, "k-", lw=1.3,
                label="model: var_d d + var_k")
        ax.plot(dv * 100, (irs.voltage_variance(col(dv), m)
                           + irs.quantization_variance(col(dv), m))[:, 0] * 1e6, "k--", lw=1,
                label="model + 8-bit quantization")
        ax.plot(grid[valid] * 100, v_sim[valid].var(axis=1) * 1e6, "o", ms=3, color="tab:blue",
                label=f"simulated ({periods} readings per distance)")
        ax.set_xlabel("distance d [cm]")
        ax.set_ylabel("voltage variance [mV^2]")
        ax.legend()
        return fig

    def fig12():
        fig, ax = new("Fig. 12  Voltage derivative (eq. 4)")
        ax.plot(dv * 100, irs.slope(col(dv), m)[:, 0], "k-", lw=1.3,
                label="m = -k2 / (d k2 + k1)^2")
        ax.set_xlabel("distance d [cm]")
        ax.set_ylabel("dv/dd [V/m]")
        ax.legend()
        return fig

    def fig13():
        fig, ax = new("Fig. 13  Simulated sensors variance (eq. 5)")
        ax.semilogy(dv * 100, irs.distance_variance(col(dv), m)[:, 0] * 1e4, "k-", lw=1.3,
                    label="var(d) = var(v) / m^2")
        ax.semilogy(dv * 100, irs.distance_variance(col(dv), m, True)[:, 0] * 1e4, "k--", lw=1,
                    label="with quantization")
        ax.semilogy(grid[valid] * 100, d_sim[valid].var(axis=1) * 1e4, "o", ms=3,
                    color="tab:blue", label=f"simulated ({periods} readings per distance)")
        ax.set_xlabel("distance d [cm]")
        ax.set_ylabel("distance variance [cm^2]")
        ax.legend()
        return fig

    def fig14():
        fig, ax = new("Fig. 14  Simulated sensors with and without noise")
        t = np.arange(100) * 0.04
        for d, c in ((0.30, "tab:blue"), (0.60, "tab:orange")):
            truth = np.full((len(t), 1), d)
            noisy = irs.adc_to_distance(irs.adc_sums(truth, m, rng), m)[:, 0]
            clean = irs.adc_to_distance(irs.adc_sums(truth, m, None), m)[:, 0]
            ax.plot(t, noisy * 100, "-", color=c, lw=0.9, label=f"{d * 100:.0f} cm, with noise")
            ax.plot(t, clean * 100, "--", color=c, lw=1.5,
                    label=f"{d * 100:.0f} cm, without noise (quantized)")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("measured distance [cm]")
        ax.legend(fontsize=8)
        return fig

    makers = (fig09, fig10, fig11, fig12, fig13, fig14)
    for name, make in tqdm(list(zip(FIGURES, makers)), desc="sensor figures", disable=not progress):
        fig = make()
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav sensor-figures")
    sensor = None
    if args.robot is not None:
        from omni_env.robot_xml import load_robot

        sensor = load_robot(args.robot).sensors[0]
    for p in make_figures(args.output, sensor, args.seed, args.periods, args.dpi):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
