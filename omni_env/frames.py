"""The RobotFrame: what a plant (simulator, UDP link or serial gate) delivers every 40 ms."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RobotFrame"]


@dataclass(frozen=True, eq=False)
class RobotFrame:
    """One control period of robot data.

    Attributes:
        t: robot timestamp at the end of the period [s].
        seq: sequence number of the frame.
        encoders: (3,) int64 encoder increments counted during the period [counts].
        ir_adc: (6,) int64 ADC sums per sensor (eq. 1: ``samples`` 8-bit samples added).
        ir: (6,) float64 distances [m] recovered from the sums (eq. 1-2); NaN = no valid reading.
        collision: the robot touched a wall during the period (simulator / emulator only).
        true_pose: (3,) ground truth (x, y, theta) in the world frame [m, m, rad], or None.
            Travels beside the frame for metrics; the localizer never reads it.
        flags: plant status bits (serial protocol), 0 for the simulator.
    """

    t: float
    seq: int
    encoders: np.ndarray
    ir_adc: np.ndarray
    ir: np.ndarray
    collision: bool = False
    true_pose: np.ndarray | None = None
    flags: int = 0

    @property
    def ir_valid(self) -> np.ndarray:
        """(6,) bool mask of valid IR readings."""
        return np.isfinite(self.ir)
