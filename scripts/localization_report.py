"""``omni-nav localization-report``: Monte-Carlo check of the localizer on a world.

Runs N seeded runs of a closed route at once (the simulator's batched core, the batched
localization pipeline), and prints the position and heading RMSE of the EKF, of odometry alone and
of the absolute (IR pair) estimates alone, the share of steps each pair was accepted, and the mean
NEES with its two-sided 95% chi-square band. Writes the error and 2-sigma figure (the paper's
Fig. 4) of run 0 and the NEES over time to the output directory.

The robot is driven by a proportional controller on the TRUE pose (only the estimator is under
test here): it holds a fixed heading and moves toward the current waypoint of the world's route,
switching to the next (cyclically) within ``reach`` of it.

Example::

    omni-nav localization-report --world worlds/paper_maze.xml --runs 50 --steps 1000 --out out/loc
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from omni_env.localization import (
    MAX_LATENCY_PERIODS,
    LocalizerConfig,
    LocalizerModel,
    localize_step,
    odometry,
)
from omni_env.model.kinematics import clip_wheels, motion_model, wheel_speeds, wrap_angle
from omni_env.model.plant import PlantParams, PlantState, plant_step, reset_rows
from omni_env.robot import RobotParams
from omni_env.world import World

__all__ = [
    "ControllerParams",
    "MonteCarloResult",
    "latency_markdown",
    "latency_table",
    "main",
    "nees",
    "nees_band",
    "route_controller",
    "run_monte_carlo",
    "summarize",
]

DEFAULT_SLIP_STD = 0.05  # [-] per 10 ms speed-loop tick (2.5% per 40 ms period), Monte-Carlo runs


@dataclass(frozen=True)
class ControllerParams:
    """Proportional waypoint follower on the true pose (test driver, not an agent)."""

    speed: float = 0.2  # [m/s] cruise speed
    reach: float = 0.06  # [m] switch to the next waypoint inside this radius
    heading: float = 0.0  # [rad] heading held (pairs square to the walls)
    k_heading: float = 2.0  # [1/s] heading gain


def route_controller(
    pose: np.ndarray,
    route: np.ndarray,
    index: np.ndarray,
    robot: RobotParams,
    ctrl: ControllerParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Rim speed references (N, 3) [m/s] toward ``route[index]`` and the updated indices (N,)."""
    target = route[index]
    err = target - pose[:, :2]
    dist = np.hypot(err[:, 0], err[:, 1])
    index = np.where(dist < ctrl.reach, (index + 1) % len(route), index)
    err = route[index] - pose[:, :2]
    dist = np.maximum(np.hypot(err[:, 0], err[:, 1]), 1e-9)
    v = ctrl.speed * err / dist[:, None]
    w = ctrl.k_heading * wrap_angle(ctrl.heading - pose[:, 2])
    vel = np.column_stack([v, w])
    wheels = wheel_speeds(vel, pose[:, 2], robot.wheels.angles_array, robot.wheels.center_dist)
    return clip_wheels(wheels, robot.wheels.max_speed), index


@dataclass(eq=False)
class MonteCarloResult:
    """Arrays over (runs, steps, ...): truth, EKF, odometry, absolute fix, inputs."""

    true_pose: np.ndarray  # (R, T, 3)
    est_pose: np.ndarray  # (R, T, 3)
    est_cov: np.ndarray  # (R, T, 3, 3)
    odo_pose: np.ndarray  # (R, T, 3)
    abs_pose: np.ndarray  # (R, T, 3), NaN where none
    abs_var: np.ndarray  # (R, T, 3), inf where none
    pair_accept: np.ndarray  # (R, T, n_pairs, 2)
    encoders: np.ndarray  # (R, T, 3) int64
    ir: np.ndarray  # (R, T, n)
    start_est: np.ndarray  # (R, 3) initial estimates
    collisions: int = 0
    period: float = 0.04


def run_monte_carlo(
    world: World,
    runs: int = 50,
    steps: int = 1000,
    seed: int = 0,
    slip_std: float = DEFAULT_SLIP_STD,
    config: LocalizerConfig | None = None,
    ctrl: ControllerParams = ControllerParams(),
    progress: bool = False,
    ir_latency: bool = False,
) -> MonteCarloResult:
    """``runs`` independent runs (rows of one batch) of ``steps`` periods on ``world.route``.

    ``slip_std`` (per 10 ms tick) replaces the robot file's for the simulator only: the
    estimator runs on the world's robot file and ``config`` (its stated slip margin), never on
    the plant's value. ``ir_latency``: the plant reports the previous period's distances (the
    estimator compensates only if ``config.ir_latency`` says so). Every run starts at
    ``world.start`` and follows the route cyclically; the estimator starts from the truth plus
    an error drawn from its initial covariance. Randomness: one SeedSequence(seed) spawns the
    slip, sensor and initial-error streams.
    """
    # the true robot moves (its slip), the localizer believes the file (model mismatch)
    robot = replace(world.robot, wheels=replace(world.robot.wheels, slip_std=slip_std))
    route = world.route
    if len(route) < 2:
        raise ValueError(f"world {world.name!r} needs a route of at least 2 waypoints")
    model = LocalizerModel.from_robot(world.robot, config)
    history = np.zeros((runs, MAX_LATENCY_PERIODS, 3))
    params = PlantParams.from_robot(robot)
    slip_rng, sensor_rng, init_rng = [
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)
    ]
    state = PlantState.zeros(runs, params.n_sensors)
    start = np.tile(world.start, (runs, 1))
    reset_rows(state, slice(None), start, world.walls, params)
    L0 = np.linalg.cholesky(model.init_cov)
    x, P = model.initial_state(start)  # (with drift calibration: the 6-state filter's)
    x[:, :3] += init_rng.standard_normal((runs, 3)) @ L0.T
    x[:, 2] = wrap_angle(x[:, 2])
    odo = x[:, :3].copy()
    index = np.zeros(runs, dtype=np.int64)
    n_pairs = model.geometry.n_pairs
    out = MonteCarloResult(
        true_pose=np.empty((runs, steps, 3)),
        est_pose=np.empty((runs, steps, 3)),
        est_cov=np.empty((runs, steps, 3, 3)),
        odo_pose=np.empty((runs, steps, 3)),
        abs_pose=np.empty((runs, steps, 3)),
        abs_var=np.empty((runs, steps, 3)),
        pair_accept=np.empty((runs, steps, n_pairs, 2), dtype=bool),
        encoders=np.empty((runs, steps, 3), dtype=np.int64),
        ir=np.empty((runs, steps, params.n_sensors)),
        start_est=x[:, :3].copy(),
        period=robot.period,
    )
    it = range(steps)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="monte-carlo", unit="step")
    collisions = 0
    for k in it:
        refs, index = route_controller(state.pose, route, index, robot, ctrl)
        po = plant_step(state, refs, world.walls, params, slip_rng, sensor_rng, ir_latency)
        collisions += int(po.collision.sum())
        x, P, fix = localize_step(x, P, po.encoders, po.ir, world.walls, model, history)
        odo = motion_model(odo, odometry(po.encoders, model)[0])
        out.true_pose[:, k] = state.pose
        out.est_pose[:, k] = x[:, :3]
        out.est_cov[:, k] = P[:, :3, :3]
        out.odo_pose[:, k] = odo
        out.abs_pose[:, k] = fix.z
        out.abs_var[:, k] = fix.var
        out.pair_accept[:, k] = fix.pairs.accept
        out.encoders[:, k] = po.encoders
        out.ir[:, k] = po.ir
    out.collisions = collisions
    return out


def _err(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    e = est - true
    e[..., 2] = wrap_angle(e[..., 2])
    return e


def nees(result: MonteCarloResult) -> np.ndarray:
    """(R, T) normalized estimation error squared e^T P^-1 e of the EKF against the truth."""
    e = _err(result.est_pose, result.true_pose)
    return np.einsum("...i,...ij,...j->...", e, np.linalg.inv(result.est_cov), e)


def nees_band(runs: int, dof: int = 3, level: float = 0.95) -> tuple[float, float]:
    """Two-sided chi-square band for the run-averaged NEES (chi2(runs * dof) / runs)."""
    from scipy.stats import chi2

    a = (1.0 - level) / 2.0
    n = runs * dof
    return float(chi2.ppf(a, n) / runs), float(chi2.ppf(1 - a, n) / runs)


def summarize(result: MonteCarloResult) -> dict:
    """RMSE of EKF / odometry / absolute estimates, pair acceptance and NEES."""
    runs, steps = result.true_pose.shape[:2]
    out: dict = {"runs": runs, "steps": steps, "duration_s": steps * result.period}
    for name, est in (("ekf", result.est_pose), ("odometry", result.odo_pose)):
        e = _err(est, result.true_pose)
        out[f"{name}_pos_rmse_m"] = float(np.sqrt(np.mean(e[..., 0] ** 2 + e[..., 1] ** 2)))
        out[f"{name}_heading_rmse_deg"] = float(np.degrees(np.sqrt(np.mean(e[..., 2] ** 2))))
        out[f"{name}_final_pos_err_m"] = float(
            np.sqrt(np.mean(e[:, -1, 0] ** 2 + e[:, -1, 1] ** 2))
        )
    e = _err(result.abs_pose, result.true_pose)
    have = np.isfinite(result.abs_var)
    def rms(c: int) -> float:  # over the steps with a fix (NaN when none had one)
        sel = e[..., c][have[..., c]]
        return float(np.sqrt(np.mean(sel**2))) if sel.size else math.nan

    for i, c in enumerate("xy"):
        out[f"abs_{c}_rmse_m"] = rms(i)
        out[f"abs_{c}_share"] = float(have[..., i].mean())
    out["abs_heading_rmse_deg"] = float(np.degrees(rms(2)))
    out["abs_heading_share"] = float(have[..., 2].mean())
    acc = result.pair_accept.mean(axis=(0, 1))
    out["pair_accept_angle"] = [float(a) for a in acc[:, 0]]
    out["pair_accept_position"] = [float(a) for a in acc[:, 1]]
    n = nees(result)
    lo, hi = nees_band(runs)
    avg_t = n.mean(axis=0)
    out["nees_mean"] = float(n.mean())
    e = _err(result.est_pose, result.true_pose)
    var = np.diagonal(result.est_cov, axis1=-2, axis2=-1)
    out["nees_components"] = [float(c) for c in (e**2 / var).mean(axis=(0, 1))]
    out["nees_band"] = [lo, hi]
    out["nees_time_in_band"] = float(np.mean((avg_t >= lo) & (avg_t <= hi)))
    out["collisions"] = result.collisions
    return out


def latency_table(world: World, runs: int = 50, steps: int = 1000, seed: int = 0,
                  slip_std: float = DEFAULT_SLIP_STD, progress: bool = False) -> list[dict]:
    """The issue-16 target: one period of IR latency on the plant, the localizer without and
    with compensation (and no latency, for reference); one summary per case, same seeds."""
    period = world.robot.period
    cases = (("no latency", False, 0.0), ("latency, uncompensated", True, 0.0),
             ("latency, compensated", True, period))
    rows = []
    for name, late, stated in cases:
        cfg = LocalizerConfig(ir_latency=stated)
        res = run_monte_carlo(world, runs, steps, seed, slip_std, cfg, progress=progress,
                              ir_latency=late)
        rows.append({"case": name, **summarize(res)})
    return rows


def print_latency_table(rows: list[dict]) -> None:
    lo, hi = rows[0]["nees_band"]
    print(f"{'case':26s} {'pos RMSE [mm]':>13s} {'heading RMSE [deg]':>19s} {'mean NEES':>10s}"
          f"   (95% band [{lo:.2f}, {hi:.2f}])")
    for r in rows:
        inside = "inside" if lo <= r["nees_mean"] <= hi else "OUTSIDE"
        print(f"{r['case']:26s} {1000 * r['ekf_pos_rmse_m']:13.2f} "
              f"{r['ekf_heading_rmse_deg']:19.3f} {r['nees_mean']:10.2f}   {inside}")


def latency_markdown(rows: list[dict]) -> str:
    """The latency table as the markdown of docs/localization.md and docs/results.md."""
    lo, hi = rows[0]["nees_band"]
    names = {"latency, uncompensated": "latency, not compensated (`ir_latency=0`)",
             "latency, compensated": "latency, compensated (`ir_latency=0.04`)"}
    out = ["| case | position RMSE | heading RMSE | mean NEES |", "| --- | --- | --- | --- |"]
    for r in rows:
        inside = "inside" if lo <= r["nees_mean"] <= hi else "outside"
        out.append(f"| {names.get(r['case'], r['case'])} | {1000 * r['ekf_pos_rmse_m']:.2f} mm "
                   f"| {r['ekf_heading_rmse_deg']:.3f} deg | {r['nees_mean']:.2f} ({inside}) |")
    return "\n".join(out) + "\n"


def _figures(result: MonteCarloResult, outdir: Path, summary: dict) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir.mkdir(parents=True, exist_ok=True)
    t = (np.arange(result.true_pose.shape[1]) + 1) * result.period
    e = _err(result.est_pose[0], result.true_pose[0])
    sd = np.sqrt(np.diagonal(result.est_cov[0], axis1=-2, axis2=-1))
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    labels = [
        ("x error [cm]", 100.0),
        ("y error [cm]", 100.0),
        ("heading error [deg]", 180 / math.pi),
    ]
    for i, (ax, (lab, scale)) in enumerate(zip(axes, labels)):
        ax.plot(t, e[:, i] * scale, lw=0.8, label="EKF error")
        ax.fill_between(
            t, -2 * sd[:, i] * scale, 2 * sd[:, i] * scale, alpha=0.25, label="EKF 2-sigma"
        )
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Pose estimate error and 2-sigma bound (run 0), cf. the paper's Fig. 4")
    fig.tight_layout()
    p1 = outdir / "localization_error.png"
    fig.savefig(p1, dpi=120)
    plt.close(fig)

    n = nees(result).mean(axis=0)
    lo, hi = summary["nees_band"]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, n, lw=0.8, label=f"NEES averaged over {result.true_pose.shape[0]} runs")
    ax.axhspan(lo, hi, color="g", alpha=0.15, label=f"95% band [{lo:.2f}, {hi:.2f}]")
    ax.axhline(3.0, color="k", lw=0.5)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("NEES [-]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p2 = outdir / "localization_nees.png"
    fig.savefig(p2, dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    eo = _err(result.odo_pose, result.true_pose)
    ee = _err(result.est_pose, result.true_pose)
    ax.plot(
        t, 100 * np.sqrt(np.mean(eo[..., 0] ** 2 + eo[..., 1] ** 2, axis=0)), label="odometry alone"
    )
    ax.plot(t, 100 * np.sqrt(np.mean(ee[..., 0] ** 2 + ee[..., 1] ** 2, axis=0)), label="EKF")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position RMSE over runs [cm]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p3 = outdir / "localization_rmse.png"
    fig.savefig(p3, dpi=120)
    plt.close(fig)
    return [p1, p2, p3]


@dataclass
class Args:
    """Monte-Carlo localization report."""

    world: Path = Path("paper_maze.xml")  # world file (or a shipped world's name) with a <route>
    runs: int = 50  # independent seeded runs (batched)
    steps: int = 1000  # control periods per run (40 ms each)
    seed: int = 0  # master seed
    slip_std: float = DEFAULT_SLIP_STD  # [-] wheel slip std per 10 ms tick
    out: Path = Path("out/localization")  # output directory for figures and summary.json
    ir_latency: bool = False  # the IR-latency table: plant one period late, EKF without / with
    # compensation (issue 16's target), written to OUT/latency.json


def main(argv: list[str] | None = None) -> int:
    import tyro

    from omni_env.world_xml import load_world

    from .cli import UserError, check_world

    args = tyro.cli(Args, args=argv, prog="omni-nav localization-report")
    if args.runs < 1 or args.steps < 1:
        raise UserError("--runs and --steps must be >= 1")
    world = load_world(check_world(args.world))
    if args.ir_latency:
        rows = latency_table(world, args.runs, args.steps, args.seed, args.slip_std, True)
        print(f"{args.runs} runs x {args.steps} steps on {world.name}, slip {args.slip_std:g} "
              f"per tick, IR readings one period late on the plant")
        print_latency_table(rows)
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "latency.json").write_text(json.dumps(rows, indent=2))
        (args.out / "latency.md").write_text(latency_markdown(rows))
        print(f"wrote {args.out / 'latency.json'} and {args.out / 'latency.md'}")
        return 0
    result = run_monte_carlo(world, args.runs, args.steps, args.seed, args.slip_std, progress=True)
    s = summarize(result)
    print(f"{args.runs} runs x {args.steps} steps ({s['duration_s']:.0f} s) on {world.name}")
    print(f"{'':12s} {'pos RMSE [cm]':>14s} {'heading RMSE [deg]':>19s}")
    for name in ("ekf", "odometry"):
        print(
            f"{name:12s} {100 * s[f'{name}_pos_rmse_m']:14.2f} "
            f"{s[f'{name}_heading_rmse_deg']:19.2f}"
        )
    print(
        f"{'absolute':12s} x {100 * s['abs_x_rmse_m']:.2f} / y {100 * s['abs_y_rmse_m']:.2f}"
        f" {s['abs_heading_rmse_deg']:12.2f}   (available: x {s['abs_x_share']:.0%}, "
        f"y {s['abs_y_share']:.0%}, theta {s['abs_heading_share']:.0%} of steps)"
    )
    print(
        f"odometry final position error (RMS over runs): {100 * s['odometry_final_pos_err_m']:.2f}"
        f" cm; EKF: {100 * s['ekf_final_pos_err_m']:.2f} cm"
    )
    for k, (a, p) in enumerate(zip(s["pair_accept_angle"], s["pair_accept_position"])):
        print(f"pair {k}: angle accepted {a:.1%} of steps, position {p:.1%}")
    lo, hi = s["nees_band"]
    print(
        f"mean NEES {s['nees_mean']:.2f}, 95% band [{lo:.2f}, {hi:.2f}] "
        f"({'inside' if lo <= s['nees_mean'] <= hi else 'OUTSIDE'}); run-averaged NEES inside "
        f"the band at {s['nees_time_in_band']:.0%} of the steps"
    )
    cx, cy, ct = s["nees_components"]
    print(f"per component e^2 / P_ii (1 if consistent): x {cx:.2f}, y {cy:.2f}, theta {ct:.2f}")
    print(f"collisions: {s['collisions']}")
    paths = _figures(result, args.out, s)
    (args.out / "summary.json").write_text(json.dumps(s, indent=2))
    for p in paths:
        print(f"wrote {p}")
    return 0
