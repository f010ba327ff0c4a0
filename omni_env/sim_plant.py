"""``SimPlant``: the simulated robot as a plant, on the numba-free model tier.

Every control period (40 ms) it produces exactly what the real robot sends: a ``RobotFrame``
with encoder increments, IR ADC sums and distances, a timestamp, the collision flag and the
ground-truth pose beside it. It is the N = 1 case of ``omni_env.model.plant`` (the sim server and
the robot emulator run it at 25 Hz, where numpy is fast enough); the envs run the same physics
in the fused engine (``omni_env.engine``), held equal to it by tests.

``SimPlant(world, rng, sensor_noise=True, slip=True, ir_latency=False)`` spawns two independent
streams from ``rng`` (sensor noise, slip): the same seed gives the same frames. ``slip`` uses
``robot.wheels.slip_std`` (0.05 in the shipped robot file; ``slip_std=`` overrides it).
"""

from __future__ import annotations

import numpy as np

from .frames import RobotFrame
from .model.plant import PlantParams, PlantState, plant_step, reset_rows, sense
from .robot import RobotParams
from .world import World

__all__ = ["SimPlant"]


class SimPlant:
    """The simulated robot as a plant: ``reset(pose) -> RobotFrame``, ``step(refs) -> RobotFrame``.

    Args:
        world: walls, robot and default start pose.
        rng: the only source of randomness; two child streams (sensor noise, slip) are spawned.
        sensor_noise: add the GP2D120 noise (quantization always applies).
        slip: apply wheel slip with ``slip_std`` (default ``robot.wheels.slip_std``).
        ir_latency: IR readings one period late.
        robot: overrides ``world.robot``.
        slip_std: overrides the robot's slip std [-].
        pose_substeps: pose/collision substeps per 10 ms speed-loop tick.
        slide: slide along walls on contact instead of stopping.
    """

    def __init__(
        self,
        world: World,
        rng: np.random.Generator,
        sensor_noise: bool = True,
        slip: bool = True,
        ir_latency: bool = False,
        *,
        robot: RobotParams | None = None,
        slip_std: float | None = None,
        pose_substeps: int = 1,
        slide: bool = False,
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.world = world
        self.robot = world.robot if robot is None else robot
        self.params = PlantParams.from_robot(self.robot, slip_std, pose_substeps, slide)
        self.walls = world.walls
        self.sensor_noise = sensor_noise
        self.slip = slip
        self.ir_latency = ir_latency
        self._sensor_rng, self._slip_rng = rng.spawn(2)
        self._state = PlantState.zeros(1, self.params.n_sensors)
        self._ir_true = np.full(self.params.n_sensors, np.inf)
        self._started = False

    @property
    def period(self) -> float:
        return self.params.period

    @property
    def pose(self) -> np.ndarray:
        """(3,) true pose (x, y, theta) [m, m, rad], a copy."""
        return self._state.pose[0].copy()

    @property
    def ir_true(self) -> np.ndarray:
        """(n,) exact distances [m] at the last frame's pose (inf = no wall within range)."""
        return self._ir_true.copy()

    @property
    def wheel_speeds(self) -> np.ndarray:
        """(3,) actual rim speeds [m/s], a copy."""
        return self._state.wheel[0].copy()

    @property
    def state(self) -> PlantState:
        """The N = 1 batched state (live, not a copy)."""
        return self._state

    def reset(self, pose: np.ndarray | None = None) -> RobotFrame:
        """Put the robot at ``pose`` (default ``world.start``) at rest; return the first frame
        (zero encoder increments, readings at that pose, t = 0, seq = 0)."""
        p = self.world.start if pose is None else np.asarray(pose, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"pose must be a finite (3,) (x, y, theta), got {p!r}")
        reset_rows(self._state, slice(None), p[None], self.walls, self.params)
        rng = self._sensor_rng if self.sensor_noise else None
        d, sums, dist = sense(self._state.pose, self.walls, self.params, rng,
                              true_dist=self._state.ir_delay.copy())
        self._started = True
        return self._frame(np.zeros(3, dtype=np.int64), d[0], sums[0], dist[0], False)

    def step(self, wheel_refs: np.ndarray) -> RobotFrame:
        """Advance one period (``robot.period``) with rim speed references (3,) [m/s]."""
        if not self._started:
            raise RuntimeError("SimPlant.step() before reset()")
        refs = np.asarray(wheel_refs, dtype=np.float64)
        if refs.shape != (3,):
            raise ValueError(f"wheel_refs must be (3,) rim speeds [m/s], got shape {refs.shape}")
        out = plant_step(
            self._state,
            refs[None],
            self.walls,
            self.params,
            slip_rng=self._slip_rng if self.slip else None,
            sensor_rng=self._sensor_rng if self.sensor_noise else None,
            ir_latency=self.ir_latency,
        )
        return self._frame(out.encoders[0], out.ir_true[0], out.ir_adc[0], out.ir[0],
                           bool(out.collision[0]))

    def close(self) -> None:
        """Nothing to release (plant interface)."""

    def _frame(self, enc, d_true, sums, dist, collision) -> RobotFrame:
        self._ir_true = np.array(d_true, dtype=np.float64)
        s = self._state
        return RobotFrame(
            t=float(s.t[0]),
            seq=int(s.seq[0]),
            encoders=np.array(enc, dtype=np.int64),
            ir_adc=np.array(sums, dtype=np.int64),
            ir=np.array(dist, dtype=np.float64),
            collision=collision,
            true_pose=s.pose[0].copy(),
        )


