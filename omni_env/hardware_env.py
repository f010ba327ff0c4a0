"""``OmniEnv/Hardware-v0``: the navigation env on the real robot, through the serial gate.

The same class as the simulated env (``OmniNavEnv``: spaces, localizer, observation, reward and
therefore agents are shared), with the simulator swapped for a ``SerialPlant`` (Fig. 5): every
``step`` sends the wheel references and returns when the robot's next 25 Hz telemetry frame is in.

- Ground truth is the global-vision pose beside each frame (``vision_port``); without vision the
  task falls back to the EKF estimate. Collisions are not sensed (``collision`` is always False).
- ``reset()`` starts the EKF at ``options["pose"]`` or else at the current vision pose (a real
  robot is not teleported: put it at the start, or give the pose where it stands).
- A pre-flight check runs before the first episode: it holds the wheels still for a second and
  prints the frame rate, the CRC error rate, the vision rate and age, and the sensor readings; it
  raises ``PreflightError`` when any is off (``PreflightLimits``).
- Link loss (no frame within ``timeout``, the port failing), stale telemetry (a frame more than
  ``max_age``, 2 periods by default, old by the robot's clock), the robot's watchdog (commands do
  not reach it) or a stalled robot (wheels still while commanded) end the episode:
  ``truncated=True`` and ``info["reason"]``; the wheels are stopped.
- Recovery: the ``reset()`` after any of these reopens the port (the device may come back under
  the same path), runs the pre-flight check again and goes on; only a failed pre-flight raises.
- References are limited to the robot file's ``max_speed`` and ``max_accel`` (``SerialPlant``).
- Stopping: ``close()``, an exception in ``step`` (also ``KeyboardInterrupt``, SIGINT), SIGTERM
  (when the env lives in the main thread; the previous handler runs afterwards) and the
  interpreter's exit without ``close()`` send stop frames first.
- ``info["link"]`` carries the link statistics (frames, CRC errors, partial frames, sequence gaps,
  lost and estimated frames, watchdog frames, clipped commands, telemetry age, vision alignment)
  at every step.
- Vision (``vision_host``/``vision_port``): poses outside the world's blocks, non-finite, or with an
  implausible capture time are rejected and counted; each frame gets the pose at its capture
  time (``SerialPlant``): interpolated, or (the newest pose is a latency old when the frame
  arrives) extrapolated along a line fitted to the last poses, over at most the robot file's
  vision latency plus 2.5 periods.
- The robot file's ``<vision>`` block (``RobotParams.vision``: latency, noise) is the nominal
  camera: ``info["true_pose_cov"]`` is the covariance of ``true_pose``, the camera's covariance
  times the interpolation's or extrapolation's variance factor (NaN on a frame without a vision pose).
  The ground truth is a measurement, so a consistency check on hardware uses ``pose_cov +
  true_pose_cov``. The EKF's initial std is at least the vision noise (``reset()`` starts it at
  a vision pose).

Example (with ``omni-nav robot-emulator --world worlds/paper_maze.xml --vision-port 9900``)::

    env = gym.make("OmniEnv/Hardware-v0", port="/dev/pts/3", vision_port=9900,
                   world="worlds/paper_maze.xml")
"""

from __future__ import annotations

import atexit
import contextlib
import signal
import threading
import weakref
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .env import OmniNavEnv, resolve_robot, resolve_world
from .localization import LocalizerConfig
from .model.task import TERMS, TaskParams
from .plants.errors import LinkError
from .plants.serial_plant import PreflightLimits, PreflightReport, SerialPlant
from .robot import RobotParams
from .vision import VisionLimits
from .world import World

__all__ = ["HardwareEnv", "PreflightError"]


class PreflightError(RuntimeError):
    """The pre-flight check failed; ``report`` has the figures."""

    def __init__(self, report: PreflightReport) -> None:
        super().__init__("pre-flight check failed: " + "; ".join(report.problems)
                         + "\n" + report.table())
        self.report = report


class HardwareEnv(OmniNavEnv):
    """``OmniNavEnv`` on a ``SerialPlant`` (see the module docstring).

    Args:
        port: serial device of the robot (or of ``omni-nav robot-emulator``).
        vision_port: UDP port of the global-vision pose (None: no ground truth).
        world: the world the robot is in (walls for the localizer, route for the task).
        robot: robot parameters or file; None keeps the world's.
        action_mode, obs_mode, render_mode, task: as ``OmniNavEnv``.
        preflight: run the pre-flight check before the first episode.
        preflight_limits: its thresholds.
        timeout: [s] link loss after this long without a valid frame.
        stall_time: [s] stalled after this long with still wheels while commanded.
        baudrate: serial speed.
        verbose: print the pre-flight table.
        vision_host: address the vision receiver binds (e.g. "0.0.0.0" for a camera on another
            computer; then give ``vision_clock="auto"``).
        vision_clock: "monotonic" (the camera's clock is this host's) or "auto" (estimated).
        vision_peer: (host, port) of the only vision sender accepted (default: the first).
        max_age: [s] oldest usable telemetry (default 2 periods).
        stop_on_sigterm: install a SIGTERM handler that stops the wheels (main thread only).
        localizer: the estimator's config (``LocalizerConfig``); its ``init_std`` is raised to
            the robot file's vision noise where that is larger.
    """

    def __init__(
        self,
        port: str,
        vision_port: int | None = None,
        world: World | str | Path | None = None,
        robot: RobotParams | str | Path | None = None,
        action_mode: str = "wheels",
        obs_mode: str = "vector",
        render_mode: str | None = None,
        task: TaskParams | None = None,
        preflight: bool = True,
        preflight_limits: PreflightLimits | None = None,
        timeout: float = 0.2,
        stall_time: float = 0.5,
        baudrate: int = 115200,
        verbose: bool = True,
        vision_host: str = "127.0.0.1",
        vision_clock: str = "monotonic",
        vision_peer: tuple[str, int] | None = None,
        max_age: float | None = None,
        stop_on_sigterm: bool = True,
        localizer: LocalizerConfig | None = None,
    ) -> None:
        w = resolve_world(world, resolve_robot(robot))
        limits = VisionLimits(clock=vision_clock, arena=w.bounds if w.blocks else None)
        plant = SerialPlant(port, w.robot, vision_port, baudrate, timeout, stall_time,
                            vision_host=vision_host, max_age=max_age, vision_limits=limits,
                            vision_peer=vision_peer)
        config = localizer or LocalizerConfig()
        cam = w.robot.vision
        vision_std = (cam.noise_xy, cam.noise_xy, cam.noise_theta)
        config = replace(config, init_std=tuple(map(max, config.init_std, vision_std)))
        try:
            super().__init__(world=w, action_mode=action_mode, obs_mode=obs_mode,
                             terminate_on_collision=False, render_mode=render_mode,
                             plant=plant, task=task, localizer=config)
        except Exception:
            plant.close()
            raise
        try:  # build (and import) the localizer now: a slow first reset would starve the robot
            self._core.set_walls(self.world.walls)
        except Exception:
            plant.close()
            raise
        self.preflight_limits = preflight_limits or PreflightLimits()
        self.preflight_report: PreflightReport | None = None
        self._preflight_pending = self._preflight_enabled = bool(preflight)
        self.verbose = verbose
        self.reason: str | None = None
        self._sigterm_previous = None
        if stop_on_sigterm and threading.current_thread() is threading.main_thread():
            self._install_sigterm()
        ref = weakref.ref(self)

        def stop_at_exit() -> None:  # an interpreter that exits without close() stops too
            env = ref()
            if env is not None:
                env.plant.stop()

        self._atexit = stop_at_exit
        atexit.register(stop_at_exit)

    def _install_sigterm(self) -> None:
        """On SIGTERM: stop the wheels, then do what was done before (by default: exit)."""
        ref = weakref.ref(self)
        previous = signal.getsignal(signal.SIGTERM)

        def on_sigterm(signum, frame):
            env = ref()
            if env is not None:
                env.plant.stop()
            if callable(previous):
                previous(signum, frame)
            elif previous != signal.SIG_IGN:
                raise SystemExit(128 + signum)

        signal.signal(signal.SIGTERM, on_sigterm)
        self._sigterm_previous = previous

    def run_preflight(self) -> PreflightReport:
        """Measure the link; print the table; ``PreflightError`` on failure."""
        report = self.plant.preflight(self.preflight_limits)
        self.preflight_report = report
        if self.verbose:
            print("pre-flight check:\n" + report.table(), flush=True)
        if not report.ok:
            raise PreflightError(report)
        self._preflight_pending = False
        return report

    def _recover(self) -> None:
        """After a link loss: reopen the port and ask for the pre-flight check again."""
        try:
            self.plant.reopen()
        except LinkError as e:
            report = PreflightReport(0.0, 0.0, None, None, (), (), (e.reason,))
            self.preflight_report = report
            raise PreflightError(report) from None
        self._preflight_pending = self._preflight_pending or self._preflight_enabled

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if self.plant.lost:
            self._recover()
        if self._preflight_pending:
            self.run_preflight()
        options = dict(options or {})
        if "pose" not in options:
            pose = self.plant.vision_pose(wait=0.5)
            if pose is None:
                raise RuntimeError("no vision pose to start the EKF from: give a vision_port, "
                                   "or reset(options={'pose': (x, y, theta)})")
            options["pose"] = pose
        self.reason = None
        obs, info = super().reset(seed=seed, options=options)
        return obs, self._hardware_info(info)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        try:
            obs, reward, terminated, truncated, info = super().step(action)
        except BaseException as e:
            self.plant.stop()  # whatever went wrong, the wheels stop first
            if not isinstance(e, LinkError):
                raise
            # link lost, stale, watchdog or stalled: end the episode
            self.reason = e.reason
            info = self._info()  # the last good frame's
            info["reward_terms"] = {k: 0.0 for k in TERMS}
            info["reason"] = e.reason
            return self._observation(), 0.0, False, True, self._hardware_info(info)
        return obs, reward, terminated, truncated, self._hardware_info(info)

    def _hardware_info(self, info: dict[str, Any]) -> dict[str, Any]:
        """``info`` plus the link statistics and, with vision, the ground truth's covariance."""
        info["link"] = self.plant.stats.as_dict()
        if self.plant.vision is not None:  # NaN: this frame got no vision pose
            f = self.plant.vision_variance
            info["true_pose_cov"] = self.robot.vision.covariance * (np.nan if f is None else f)
        return info

    def stop(self) -> None:
        """Stop the wheels now (the env stays usable)."""
        self.plant.stop()

    def close(self) -> None:
        """Stop the wheels, close the port and the vision socket, restore the SIGTERM handler."""
        self.plant.stop()
        super().close()
        atexit.unregister(self._atexit)
        if self._sigterm_previous is not None:
            with contextlib.suppress(ValueError, TypeError):  # not the main thread
                signal.signal(signal.SIGTERM, self._sigterm_previous)
            self._sigterm_previous = None
