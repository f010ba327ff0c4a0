"""``omni-nav replay``: run a recorded log's frames through a fresh localizer.

    omni-nav replay out/logs/episode_0000.omnilog -o out/replay
    omni-nav replay LOG --robot out/ir_cal/omni3_calibrated.xml -o out/replay_cal
    omni-nav replay LOG --fit-odometry

The localizer starts from the pose and covariance the recorded one started from (the reset
record) and gets every step's RobotFrame (encoder increments, IR distances) in order, exactly as
the env fed its own. With the log's own robot parameters the estimates reproduce the recorded
ones (to rounding: 1e-9 is tested). With ``--robot FILE`` the localizer uses that file's
parameters and, by default, re-derives the IR distances from the raw ADC sums with that file's
sensor model (eq. 1-2), so a new IR calibration is judged on the same raw data.

Prints the RMSE against the ground truth (when the log has one) of the recorded and of the
replayed estimates, and how far the replay is from the recording; ``-o DIR`` writes
``replay_errors.png`` (the paper's Fig. 4: error and 2-sigma bound over time for x, y, theta) and
``replay.json``. ``--fit-odometry`` also fits the wheel radius and L to the ground truth by least
squares on eq. 13 (``omni_env.calibration.fit_odometry``) and prints the robot-file values.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import tyro

from omni_env.frames import RobotFrame
from omni_env.model.kinematics import wrap_angle
from omni_env.recorder import RunLog, list_logs, load_log, to_json_data
from omni_env.robot import RobotParams
from omni_env.safe_paths import output_path

__all__ = ["Args", "ReplayResult", "errors", "main", "plot_errors", "replay", "rmse"]


@dataclass
class Args:
    """Options of ``omni-nav replay``."""

    log: tyro.conf.Positional[Path]
    """a run log (.omnilog) or a directory of them"""
    robot: Path | None = None
    """robot XML file whose parameters the replay localizer uses (default: the log's)"""
    world: Path | None = None
    """world file for the map when the log has none"""
    ir_from_adc: Literal["auto", "yes", "no"] = "auto"
    """recompute the IR distances from the ADC sums with the replay robot's sensor model
    (auto: only with --robot)"""
    out: Annotated[Path | None, tyro.conf.arg(aliases=["-o"])] = None
    """output directory for the figure and replay.json"""
    fit_odometry: bool = False
    """fit the wheel radius and L to the ground truth (eq. 13 least squares)"""
    window: int = 1
    """control periods per row of the odometry fit"""


@dataclass(frozen=True, eq=False)
class ReplayResult:
    """The replayed estimates, one row per step record of the log.

    Attributes:
        rows: (m,) indices of the step records in the log.
        t: (m,) robot time [s].
        pose: (m, 3) replayed estimates (x, y, theta) [m, m, rad].
        cov: (m, 3, 3) their covariances.
        robot: the parameters the localizer used.
    """

    rows: np.ndarray
    t: np.ndarray
    pose: np.ndarray
    cov: np.ndarray
    robot: RobotParams


def _walls(log: RunLog, world: Path | None) -> Any:
    if world is not None:
        from omni_env.world_xml import load_world

        return load_world(world).walls
    walls = log.walls
    if walls is None:
        raise ValueError(f"{log.path}: the log holds no map; give --world")
    return walls


def replay(
    log: RunLog,
    robot: RobotParams | None = None,
    walls: Any = None,
    ir_from_adc: bool | None = None,
    config: Any = None,
) -> ReplayResult:
    """Feed the log's step frames through a fresh ``Localizer``.

    Args:
        log: the run log.
        robot: localizer parameters (default: the log's robot).
        walls: the map (default: the log's).
        ir_from_adc: re-derive ``frame.ir`` from ``frame.ir_adc`` with ``robot``'s sensor model
            (eq. 1-2); default True when ``robot`` is given, else False.
        config: a ``LocalizerConfig`` (default: the localizer's defaults, as in the env).
    """
    from omni_env.localization import Localizer
    from omni_env.model.ir_sensor import IRModel, adc_to_distance

    own = robot is None
    robot = log.robot if own else robot
    if robot.n_sensors != log.ir.shape[1]:
        raise ValueError(f"the robot has {robot.n_sensors} sensors, the log {log.ir.shape[1]}")
    walls = _walls(log, None) if walls is None else walls
    recompute = (not own) if ir_from_adc is None else bool(ir_from_adc)
    model = IRModel.from_params(robot.sensors) if recompute else None
    loc = Localizer(walls, robot) if config is None else Localizer(walls, robot, config)
    pose0, cov0 = log.localizer_init
    loc.reset(pose0, cov0)
    rows = np.flatnonzero(log.steps)
    poses = np.zeros((len(rows), 3))
    covs = np.zeros((len(rows), 3, 3))
    for j, i in enumerate(rows):
        frame = log.frame(int(i))
        if recompute:
            frame = RobotFrame(frame.t, frame.seq, frame.encoders, frame.ir_adc,
                               adc_to_distance(frame.ir_adc, model), frame.collision,
                               frame.true_pose, frame.flags)
        est = loc.update(frame)
        poses[j], covs[j] = est.pose, est.cov
    return ReplayResult(rows, log.t[rows].copy(), poses, covs, robot)


def errors(pose: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(m, 3) estimate minus truth, the angle wrapped to (-pi, pi] [m, m, rad]."""
    e = np.asarray(pose, float) - np.asarray(truth, float)
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def rmse(err: np.ndarray) -> dict[str, float]:
    """RMSE of x, y [m], the position [m] and theta [rad] over the finite rows."""
    ok = np.all(np.isfinite(err), 1)
    e = err[ok]
    if len(e) == 0:
        return {"x": math.nan, "y": math.nan, "position": math.nan, "theta": math.nan}
    r = np.sqrt(np.mean(e**2, 0))
    return {"x": float(r[0]), "y": float(r[1]), "position": float(np.hypot(r[0], r[1])),
            "theta": float(r[2])}


def plot_errors(t: np.ndarray, series: list[tuple[str, np.ndarray, np.ndarray]], path: Path,
                title: str) -> Path:
    """Fig. 4: per component, the error (estimate - truth) and the +-2 sigma bound over time.

    ``series``: (label, error (m, 3), cov (m, 3, 3)) for each estimate drawn.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    units = [("x", "[cm]", 100.0), ("y", "[cm]", 100.0), ("theta", "[deg]", 180.0 / np.pi)]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for c, (ax, (name, unit, k)) in enumerate(zip(axes, units)):
        for s, (label, err, cov) in enumerate(series):
            col = colors[s % len(colors)]
            two_sigma = 2.0 * np.sqrt(np.maximum(cov[:, c, c], 0.0)) * k
            ls = "-" if s == 0 else "--"
            ax.plot(t, err[:, c] * k, ls, color=col, lw=1.0, label=f"{label}: error")
            ax.plot(t, two_sigma, ":", color=col, lw=1.0, label=f"{label}: ±2σ")
            ax.plot(t, -two_sigma, ":", color=col, lw=1.0)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"{name} error {unit}")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time t [s]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _report(log: RunLog, args: Args, robot: RobotParams | None, walls: Any,
            out: Path | None) -> dict:
    res = replay(log, robot, walls, {"auto": None, "yes": True, "no": False}[args.ir_from_adc])
    rows = res.rows
    truth = log.true_pose[rows]
    has_truth = bool(np.any(np.all(np.isfinite(truth), 1)))
    diff = errors(res.pose, log.pose[rows])
    summary: dict[str, Any] = {
        "log": str(log.path),
        "steps": len(rows),
        "duration_s": float(res.t[-1] - log.t[0]) if len(rows) else 0.0,
        "robot": "log" if robot is None else str(args.robot),
        "max_abs_diff_vs_recorded": {
            "pose": float(np.max(np.abs(diff))) if len(rows) else 0.0,
            "cov": float(np.max(np.abs(res.cov - log.cov[rows]))) if len(rows) else 0.0,
        },
        "truncated_bytes": log.truncated_bytes,
    }
    print(f"{log.path}: {len(rows)} steps, {summary['duration_s']:.2f} s"
          + (f" (partial last record of {log.truncated_bytes} bytes dropped)"
             if log.truncated_bytes else ""))
    print(f"  replay vs recorded: max |pose diff| {summary['max_abs_diff_vs_recorded']['pose']:.3g}"
          f", max |cov diff| {summary['max_abs_diff_vs_recorded']['cov']:.3g}")
    if has_truth:
        e_rec, e_rep = errors(log.pose[rows], truth), errors(res.pose, truth)
        summary["rmse_recorded"], summary["rmse_replayed"] = rmse(e_rec), rmse(e_rep)
        for name, r in (("recorded", summary["rmse_recorded"]),
                        ("replayed", summary["rmse_replayed"])):
            print(f"  RMSE {name:>8}: x {r['x'] * 100:.2f} cm, y {r['y'] * 100:.2f} cm, "
                  f"position {r['position'] * 100:.2f} cm, theta {np.degrees(r['theta']):.2f} deg")
        if out is not None:
            series = [("replayed", e_rep, res.cov)]
            if robot is not None:
                series.append(("recorded", e_rec, log.cov[rows]))
            p = plot_errors(res.t, series, output_path(out, log.path.stem, "_errors.png"), f"{log.path.name}: estimate error "
                            "and 2σ (Fig. 4)")
            print(f"  wrote {p}")
    else:
        print("  the log has no ground truth: no RMSE")
    if args.fit_odometry:
        from omni_env.calibration import fit_odometry_log

        try:
            fit = fit_odometry_log(log, window=args.window)
        except ValueError as e:
            print(f"  odometry fit: {e}")
        else:
            w = log.robot.wheels
            summary["odometry_fit"] = {
                "radius_m": fit.radius, "center_dist_m": fit.center_dist,
                "radius_std_m": float(np.sqrt(fit.cov[0, 0])),
                "center_dist_std_m": float(np.sqrt(fit.cov[1, 1])),
                "residual_rms_m": fit.residual_rms, "periods": fit.periods,
                "nominal_radius_m": w.radius, "nominal_center_dist_m": w.center_dist,
            }
            print(f"  odometry fit over {fit.periods} periods: radius {fit.radius * 1e3:.3f} mm "
                  f"(±{np.sqrt(fit.cov[0, 0]) * 1e3:.3f}; log: {w.radius * 1e3:.3f}), "
                  f"L {fit.center_dist * 1e3:.3f} mm (±{np.sqrt(fit.cov[1, 1]) * 1e3:.3f}; "
                  f"log: {w.center_dist * 1e3:.3f}), residual rms {fit.residual_rms * 1e3:.3f} mm")
            print(f'  robot file: <tyre radius="{fit.radius:.6g}" '
                  f'centerdist="{fit.center_dist:.6g}"/>')
    return summary


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav replay")
    paths = list_logs(args.log) if args.log.is_dir() else [args.log]
    if not paths:
        print(f"replay: no .omnilog files in {args.log}", file=sys.stderr)
        return 2
    robot = None
    summaries = []
    try:
        if args.robot is not None:
            from omni_env.robot_xml import load_robot

            robot = load_robot(args.robot)
        for p in paths:
            log = load_log(p)
            walls = _walls(log, args.world)
            summaries.append(_report(log, args, robot, walls, args.out))
    except (ValueError, FileNotFoundError) as e:
        print(f"replay: {e}", file=sys.stderr)
        return 2
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        text = json.dumps(to_json_data(summaries), indent=1, allow_nan=False)
        (args.out / "replay.json").write_text(text)
    return 0

if __name__ == "__main__":
    sys.exit(main())
