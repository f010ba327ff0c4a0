"""``omni-nav paper``: the paper's Fig. 3 and 4 in simulation.

    omni-nav paper --out out/paper

The waypoint navigator drives the paper maze route (``worlds/paper_maze.xml``) in the simulator.
Fig. 3: the trajectory over the maze: true pose, EKF estimate, and odometry alone (the encoder
increments of each RobotFrame integrated by the inverse of eq. 13 and the motion model, from the
same start pose, with no IR correction). Fig. 4: the EKF error in x, y and theta over time with its
2-sigma bound from the EKF covariance (the paper plots the error and its variance). Prints the RMSE
of the EKF and of odometry against the true pose; writes ``fig3_trajectory.png``,
``fig4_error.png`` and ``paper.json`` to ``out``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from omni_env.model.kinematics import body_velocity_robot, motion_model, wrap_angle

__all__ = ["Args", "RecordingPlant", "main", "odometry_poses", "run_paper", "summarize_run"]


@dataclass
class Args:
    """Options of ``omni-nav paper``."""

    world: Path = Path("paper_maze.xml")
    """world file or a shipped world's name (the paper's maze by default)"""
    seed: int = 0
    """seed of the simulator noise"""
    slip_std: float | None = None
    """wheel slip of the simulated robot (relative std per 10 ms wheel loop step); None keeps
    the robot file's (0.05 in omni3.xml; with 0 odometry alone is almost exact)"""
    max_steps: int = 1500
    """step limit (25 Hz: 1500 steps = 60 s)"""
    out: Path = Path("out/paper")
    """output directory"""


class RecordingPlant:
    """A plant that passes everything to another one and keeps the RobotFrames it delivers."""

    def __init__(self, plant: Any) -> None:
        self.plant = plant
        self.frames: list[Any] = []

    def reset(self, pose: np.ndarray | None = None) -> Any:
        frame = self.plant.reset(pose)
        self.frames = [frame]
        return frame

    def step(self, refs: np.ndarray) -> Any:
        frame = self.plant.step(refs)
        self.frames.append(frame)
        return frame

    @property
    def ir_true(self) -> np.ndarray | None:
        return getattr(self.plant, "ir_true", None)

    def close(self) -> None:
        if hasattr(self.plant, "close"):
            self.plant.close()


def odometry_poses(frames: list[Any], start: np.ndarray, robot: Any) -> np.ndarray:
    """(n, 3) poses from the encoder increments alone [m, m, rad], starting at ``start``.

    Wheel rim travel = counts * metres per count; the robot-frame displacement is the inverse of
    eq. 13 applied to it; the pose follows ``motion_model`` (eq. 14 integrated over T).
    """
    w = robot.wheels
    travel = np.array([f.encoders for f in frames[1:]], dtype=np.float64) * w.metres_per_count
    delta = body_velocity_robot(travel.reshape(-1, 3), w.angles_array, w.center_dist)
    poses = [np.asarray(start, dtype=np.float64).reshape(3)]
    for d in delta:
        poses.append(motion_model(poses[-1], d))
    return np.array(poses)


def run_paper(world_path: Path, seed: int = 0, max_steps: int = 1500,
              slip_std: float | None = None) -> dict[str, Any]:
    """Drive the route with the navigator; returns the traces (t, true, est, std, odo, route),
    the world and whether the route was completed. ``slip_std`` replaces the robot's wheel slip."""
    import dataclasses

    import gymnasium as gym

    import omni_env  # noqa: F401
    from baselines.waypoint import WaypointNavigator
    from omni_env.sim_plant import SimPlant
    from omni_env.world_xml import load_world

    world = load_world(Path(world_path))
    if slip_std is not None:
        wheels = dataclasses.replace(world.robot.wheels, slip_std=float(slip_std))
        world = dataclasses.replace(world, robot=dataclasses.replace(world.robot, wheels=wheels))
    plant = RecordingPlant(SimPlant(world, np.random.default_rng(seed)))
    env = gym.make("OmniEnv/Nav-v0", world=world, plant=plant, max_episode_steps=max_steps)
    agent = WaypointNavigator(world.robot, action_mode="wheels")
    obs, info = env.reset(seed=seed)
    true, est, std = [info["true_pose"]], [info["pose_estimate"]], [np.diag(info["pose_cov"])]
    state, start = None, np.ones(1, dtype=bool)
    done, collided = False, False
    while not done:
        action, state = agent.predict(obs, state=state, episode_start=start)
        start = np.zeros(1, dtype=bool)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        collided |= bool(info["collision"])
        true.append(info["true_pose"])
        est.append(info["pose_estimate"])
        std.append(np.diag(info["pose_cov"]))
    route = np.asarray(info["route"])
    success = int(info["waypoint_index"]) >= len(route) and not collided
    frames = plant.frames
    env.close()
    true_a = np.array(true)
    return {
        "world": world,
        "t": np.arange(len(true_a)) * world.robot.period,
        "true": true_a,
        "est": np.array(est),
        "std": np.sqrt(np.clip(np.array(std), 0.0, None)),
        "odo": odometry_poses(frames, true_a[0], world.robot),
        "route": route,
        "success": success,
        "collision": collided,
    }


def rmse(est: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """RMSE of x, y [m], position [m] and theta [rad] (angle errors wrapped)."""
    e = est - true
    dth = wrap_angle(e[:, 2])
    return {
        "x_m": float(np.sqrt(np.mean(e[:, 0] ** 2))),
        "y_m": float(np.sqrt(np.mean(e[:, 1] ** 2))),
        "position_m": float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
        "theta_rad": float(np.sqrt(np.mean(np.asarray(dth) ** 2))),
    }


def plot_fig3(run: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omni_env.plot_world import draw_world

    fig, ax = plt.subplots(figsize=(7, 7.6))
    draw_world(ax, run["world"])
    if not len(run["world"].route):  # a planned route: draw_world does not know it
        rt = np.vstack([run["true"][:1, :2], run["route"]])
        ax.plot(rt[:, 0], rt[:, 1], "k:", lw=1.0, marker="x", ms=5, label="planned route")
    ax.plot(run["true"][:, 0], run["true"][:, 1], "C0-", lw=2.0, label="true")
    ax.plot(run["est"][:, 0], run["est"][:, 1], "C1--", lw=1.4, label="EKF estimate")
    ax.plot(run["odo"][:, 0], run["odo"][:, 1], "C3-.", lw=1.2, label="odometry only")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Fig. 3 (simulated): robot trajectory on the paper maze")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_fig4(run: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = run["t"]
    err = run["est"] - run["true"]
    err[:, 2] = wrap_angle(err[:, 2])
    odo = run["odo"] - run["true"]
    odo[:, 2] = wrap_angle(odo[:, 2])
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    names = ("x [m]", "y [m]", "theta [deg]")
    for k, ax in enumerate(axes):
        scale = np.degrees(1.0) if k == 2 else 1.0
        ax.fill_between(t, -2 * run["std"][:, k] * scale, 2 * run["std"][:, k] * scale,
                        color="C0", alpha=0.2, label="EKF +-2 sigma")
        ax.plot(t, err[:, k] * scale, "C0-", lw=1.0, label="EKF error")
        ax.plot(t, odo[:, k] * scale, "C3-.", lw=0.8, alpha=0.7, label="odometry error")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"error in {names[k]}")
    axes[0].legend(loc="upper left", fontsize=8, ncol=3)
    axes[0].set_title("Fig. 4 (simulated): estimate error and its 2-sigma bound")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav paper")
    from tqdm import tqdm

    from .cli import UserError, check_world

    args.world = check_world(args.world)
    if args.max_steps < 1:
        raise UserError(f"--max-steps must be >= 1, got {args.max_steps}")

    with tqdm(total=3, desc="paper", unit="step") as bar:
        run = run_paper(args.world, args.seed, args.max_steps, args.slip_std)
        bar.update(1)
        plot_fig3(run, args.out / "fig3_trajectory.png")
        bar.update(1)
        plot_fig4(run, args.out / "fig4_error.png")
        bar.update(1)
    report = {"world": str(args.world), "seed": args.seed, "slip_std": args.slip_std,
              **summarize_run(run)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "paper.json").write_text(json.dumps(report, indent=2))
    print(f"route {'completed' if run['success'] else 'NOT completed'} in "
          f"{run['t'][-1]:.1f} s" + (" (collision)" if run["collision"] else ""))
    print("RMSE         x [m]    y [m]    pos [m]  theta [deg]")
    for name, key in (("EKF", "rmse_ekf"), ("odometry", "rmse_odometry")):
        r = report[key]
        print(f"{name:<10} {r['x_m']:8.4f} {r['y_m']:8.4f} {r['position_m']:8.4f} "
              f"{np.degrees(r['theta_rad']):9.3f}")
    print("EKF error within 2 sigma: x {x:.0%}, y {y:.0%}, theta {theta:.0%}".format(
        **report["fraction_within_2sigma"]))
    print(f"wrote {args.out}/fig3_trajectory.png, fig4_error.png, paper.json")
    return 0


def summarize_run(run: dict[str, Any]) -> dict[str, Any]:
    """Outcome, duration [s], RMSE of the EKF and of odometry alone (``rmse``), and the share of
    steps with the EKF error inside its 2-sigma bound, per component."""
    err = run["est"] - run["true"]
    err[:, 2] = wrap_angle(err[:, 2])
    inside = np.mean(np.abs(err) <= 2 * run["std"] + 1e-12, axis=0)
    return {
        "success": bool(run["success"]), "collision": bool(run["collision"]),
        "duration_s": float(run["t"][-1]),
        "rmse_ekf": rmse(run["est"], run["true"]), "rmse_odometry": rmse(run["odo"], run["true"]),
        "fraction_within_2sigma": {"x": float(inside[0]), "y": float(inside[1]),
                                   "theta": float(inside[2])},
    }
