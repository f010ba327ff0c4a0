"""``omni-nav record``: a video (MP4) or animated GIF of one episode, any agent, any world.

    omni-nav record --agent waypoint --world paper_maze.xml --out out/record
    omni-nav record --agent ppo --world mazes/classic_6x6.txt --format gif --every 2
    omni-nav record --agent random --world test/maze_003.xml --seed 4

The env renders ``rgb_array`` frames (walls, robot, IR beams, true and EKF trails, covariance
ellipse; ``omni_env.render``) and imageio writes them: MP4 (H.264) through its ffmpeg plugin,
GIF through Pillow. Needs the ``video`` extra (``pip install 'omni-nav[video]'``), which also
makes gymnasium's ``RecordVideo`` wrapper work (it needs moviepy). Writes
``OUT/<agent>_<world>_seed<seed>.<format>`` and prints the episode's outcome.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from .cli import UserError, check_choices, check_file, check_kwargs, check_world, parse_kwargs
from .evaluate import AGENTS, DEFAULT_MODEL, make_agent

__all__ = ["Args", "main", "record_episode", "write_video"]

FORMATS = ("mp4", "gif")


@dataclass
class Args:
    """Options of ``omni-nav record``."""

    agent: str = "waypoint"
    """waypoint, waypoint-body, ppo or random"""
    world: Path = Path("paper_maze.xml")
    """world file or a shipped world's name"""
    seed: int = 0
    """episode seed (sensor noise and slip)"""
    max_steps: int = 1500
    """step limit (25 Hz: 1500 steps = 60 s)"""
    format: str = "mp4"
    """mp4 (H.264 through imageio's ffmpeg plugin) or gif"""
    every: int = 1
    """keep every N-th frame (the video still plays in real time)"""
    model: Path = DEFAULT_MODEL
    """PPO model for the ppo agent (loading unpickles it: trusted files only)"""
    out: Path = Path("out/record")
    """output directory (relative to the current folder)"""
    env_kwargs: tuple[str, ...] = ()
    """extra KEY=VALUE arguments of OmniEnv/Nav-v0, e.g. sensor_noise=False slip=False"""


class RandomAgent:
    """Uniform random actions in [-1, 1]^3 (SB3's predictor protocol), seeded."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.rng.uniform(-1.0, 1.0, 3).astype(np.float32), state


def check_video_backend(fmt: str) -> None:
    """Raise a UserError unless imageio (and for MP4 its ffmpeg plugin) is installed."""
    try:
        import imageio  # noqa: F401

        if fmt == "mp4":
            import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise UserError(f"writing {fmt} needs imageio with its ffmpeg plugin: "
                        "pip install 'omni-nav[video]'") from None


def write_video(frames: list[np.ndarray], path: Path, fps: float) -> Path:
    """Write (H, W, 3) uint8 frames as MP4 (H.264) or GIF, by the suffix of ``path``."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)  # duration per frame [ms]
    else:
        with imageio.get_writer(path, fps=fps, codec="libx264", quality=7,
                                macro_block_size=8) as writer:
            for frame in frames:
                writer.append_data(frame)
    return path


def record_episode(agent, world: Path, action_mode: str, seed: int, max_steps: int,
                   every: int = 1, **env_kwargs) -> tuple[list[np.ndarray], dict]:
    """Run one episode with ``rgb_array`` rendering; returns the frames (every ``every``-th,
    the first and the last always) and the final info. ``env_kwargs`` go to the env."""
    import gymnasium as gym

    import omni_env  # noqa: F401

    env = gym.make("OmniEnv/Nav-v0", world=str(world), action_mode=action_mode,
                   render_mode="rgb_array", max_episode_steps=max_steps, **env_kwargs)
    obs, info = env.reset(seed=seed)
    agent.reset()
    frames = [env.render()]
    done, k, state = False, 0, None
    start = np.ones(1, dtype=bool)
    while not done:
        action, state = agent.predict(obs, state=state, episode_start=start, deterministic=True)
        start = np.zeros(1, dtype=bool)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        k += 1
        if done or k % every == 0:
            frames.append(env.render())
    info["steps"] = k
    info["duration_s"] = k * env.unwrapped.robot.period
    env.close()
    return frames, info


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav record")
    (name,) = check_choices([args.agent], (*AGENTS, "random"), "agent")
    (fmt,) = check_choices([args.format], FORMATS, "format")
    world = check_world(args.world)
    if args.every < 1 or args.max_steps < 1:
        raise UserError("--every and --max-steps must be >= 1")
    if name == "ppo":
        check_file(args.model, "model")
    check_video_backend(fmt)
    env_kwargs = parse_kwargs(args.env_kwargs)
    check_kwargs("OmniEnv/Nav-v0", env_kwargs, world=str(world))
    if name == "random":
        agent, mode = RandomAgent(args.seed), "wheels"
    else:
        agent, mode = make_agent(name, args.model)
    frames, info = record_episode(agent, world, mode, args.seed, args.max_steps, args.every,
                                  **env_kwargs)
    path = Path(args.out) / f"{name}_{world.stem}_seed{args.seed}.{fmt}"
    write_video(frames, path, fps=25.0 / args.every)
    outcome = "reached the goal" if info["is_success"] else (
        "collided" if info["collision"] else "did not finish")
    print(f"{name} on {world.name}, seed {args.seed}: {outcome} after {info['steps']} steps "
          f"({info['duration_s']:.1f} s)")
    print(f"wrote {path} ({len(frames)} frames, {path.stat().st_size / 1e6:.2f} MB)")
    return 0
