"""``omni-nav calibration-sweep``: IR readings at known distances, for ``omni-nav calibrate-ir``.

    omni-nav calibration-sweep -o out/ir_sweep.csv                 # simulated sensors
    omni-nav calibration-sweep --port /dev/ttyUSB0 --sensors 0     # a real robot, guided

Without ``--port`` the simulator's sensor model (``omni_env.model.ir_sensor.adc_sums``, seeded) reads an
obstacle at each distance (default 7 to 100 cm, every 1 cm) for 256 robot periods, as the paper
did with its industrial robot (section III), for every sensor of the robot file.

With ``--port`` the robot is read through the serial link (``omni_env.plants.serial_plant.
SerialPlant``): for each distance the command asks you to place the obstacle (a flat, matt, light
surface square to the beam) at that distance from the sensor's front face, waits for Enter, then
records ``--periods`` frames with a progress bar, showing the mean voltage and its spread. Enter
``s`` to skip a distance, ``r`` to redo the last one, ``q`` to stop (the rows so far are kept: the
CSV is appended after every distance). The wheels get zero references throughout.

Output: a CSV with columns ``distance_m, sensor, adc_sum, samples`` (one row per sensor and period);
``--log`` also writes the frames as a run log (``docs/logs.md``) with the obstacle distance in
``ir_true`` for the sensors under test.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import tyro

from omni_env.calibration import SweepData, simulate_sweep, voltage_from_sums, write_sweep_csv
from omni_env.robot import RobotParams, default_robot

__all__ = ["Args", "main", "run_guided", "run_simulated", "sweep_distances"]


@dataclass
class Args:
    """Options of ``omni-nav calibration-sweep``."""

    output: Annotated[Path, tyro.conf.arg(aliases=["-o"])] = Path("out/ir_sweep.csv")
    """CSV to write (distance_m, sensor, adc_sum, samples)"""
    robot: Path | None = None
    """robot XML file (sensor constants, ADC samples per sum); default: the built-in robot"""
    d_min_cm: float = 7.0
    """first distance [cm]"""
    d_max_cm: float = 100.0
    """last distance [cm]"""
    step_cm: float = 1.0
    """distance step [cm]"""
    periods: int = 256
    """robot periods (ADC sums) recorded per distance (the paper: 256)"""
    sensors: tuple[int, ...] = ()
    """sensor indices to record; default: all in simulation, sensor 0 on hardware"""
    seed: int = 0
    """seed of the simulated sensor noise"""
    port: str | None = None
    """serial device of a real robot: run the guided sweep on hardware"""
    baud: int = 115200
    """serial baud rate"""
    log: Path | None = None
    """also write the frames as a run log (.omnilog)"""


def sweep_distances(d_min_cm: float, d_max_cm: float, step_cm: float) -> np.ndarray:
    """The obstacle distances [m], ``d_min`` to ``d_max`` inclusive every ``step`` [cm]."""
    if step_cm <= 0 or d_max_cm < d_min_cm or d_min_cm <= 0:
        raise ValueError("need 0 < d_min <= d_max and step > 0")
    n = int(np.floor((d_max_cm - d_min_cm) / step_cm + 1e-9)) + 1
    return np.round(d_min_cm + step_cm * np.arange(n), 9) / 100.0


def _load_robot(path: Path | None) -> RobotParams:
    if path is None:
        return default_robot()
    from omni_env.robot_xml import load_robot

    return load_robot(path)


def _sensor_list(robot: RobotParams, sensors: tuple[int, ...], default: list[int]) -> list[int]:
    chosen = list(sensors) or default
    bad = [k for k in chosen if not 0 <= k < robot.n_sensors]
    if bad:
        raise ValueError(f"sensor indices {bad} out of range 0..{robot.n_sensors - 1}")
    return chosen


def run_simulated(robot: RobotParams, distances: np.ndarray, periods: int, seed: int,
                  sensors: list[int]) -> SweepData:
    """The simulated sweep: ``periods`` readings per distance from the seeded sensor model."""
    data = simulate_sweep(robot.sensors, distances, periods, np.random.default_rng(seed))
    keep = np.isin(data.sensor, sensors)
    return SweepData(data.distance[keep], data.sensor[keep], data.adc_sum[keep],
                     data.samples[keep])


def run_guided(
    plant: Any,
    robot: RobotParams,
    distances: np.ndarray,
    periods: int,
    sensors: list[int],
    output: Path,
    ask: Callable[[str], str] | None = None,
    say: Callable[[str], None] | None = None,
    log: Any = None,
    settle: int = 3,
) -> SweepData:
    """The guided sweep on any plant (``reset() / step(refs) -> RobotFrame``).

    For each distance: prompt, restart the plant (queued frames dropped), skip ``settle``
    frames, read ``periods`` frames with zero wheel references (progress bar), append the rows
    to ``output`` and summarize. ``ask`` / ``say``: the prompt and the report lines (default
    ``input`` / ``print``); ``log``: an optional ``LogWriter``.
    """
    from tqdm import tqdm

    from omni_env.recorder import KIND_STEP

    ask = input if ask is None else ask
    say = print if say is None else say
    samples = np.array([robot.sensors[k].samples for k in sensors])
    vref = np.array([robot.sensors[k].vref for k in sensors])
    bits = np.array([robot.sensors[k].adc_bits for k in sensors])
    zero = np.zeros(3)
    parts: list[SweepData] = []
    names = ", ".join(str(k) for k in sensors)
    i = 0
    while i < len(distances):
        d = float(distances[i])
        reply = ask(f"[{i + 1}/{len(distances)}] obstacle at {d * 100:.1f} cm from sensor(s) "
                    f"{names}; Enter = measure, s = skip, r = redo previous, q = quit: ")
        reply = reply.strip().lower()
        if reply == "q":
            break
        if reply == "s":
            i += 1
            continue
        if reply == "r" and i > 0:
            i -= 1
            if parts and parts[-1].distance[0] == distances[i]:
                parts.pop()
            continue
        plant.reset(None)  # drops the frames queued while you moved the obstacle
        for _ in range(settle):
            plant.step(zero)
        sums = np.zeros((periods, len(sensors)), np.int64)
        for j in tqdm(range(periods), desc=f"{d * 100:.1f} cm", unit="frame", leave=False):
            frame = plant.step(zero)
            sums[j] = np.asarray(frame.ir_adc)[sensors]
            if log is not None:
                rec = log.blank()
                rec["kind"], rec["wall_time"] = KIND_STEP, time.time()
                rec["t"], rec["seq"], rec["flags"] = frame.t, frame.seq, frame.flags
                rec["encoders"], rec["ir_adc"], rec["ir"] = frame.encoders, frame.ir_adc, frame.ir
                rec["collision"] = frame.collision
                if frame.true_pose is not None:
                    rec["true_pose"] = frame.true_pose
                rec["ir_true"][sensors] = d
                rec["wheel_refs"] = zero
                log.append(rec)
        part = SweepData(np.full(sums.size, d), np.tile(sensors, periods), sums.reshape(-1),
                         np.tile(samples, periods))
        write_sweep_csv(part, output, append=True)
        parts.append(part)
        v = voltage_from_sums(sums, samples, vref[0], int(bits[0]))  # eq. 1
        say(f"  {d * 100:.1f} cm: " + ", ".join(
            f"sensor {k}: v = {v[:, c].mean():.4f} V, std {v[:, c].std(ddof=1) * 1e3:.2f} mV"
            for c, k in enumerate(sensors)))
        i += 1
    return SweepData.concatenate(parts)


def _make_log(path: Path, robot: RobotParams, source: str) -> Any:
    from omni_env.recorder import LogWriter, package_version, robot_to_dict

    return LogWriter(path, {
        "package": {"name": "omni-nav", "version": package_version()},
        "kind": "calibration-sweep", "source": source, "robot": robot_to_dict(robot),
        "world": {}}, robot.n_sensors)


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav calibration-sweep")
    robot = _load_robot(args.robot)
    distances = sweep_distances(args.d_min_cm, args.d_max_cm, args.step_cm)
    if args.periods < 2:
        print("calibration-sweep: --periods must be at least 2 (variances)", file=sys.stderr)
        return 2
    if args.port is None:
        sensors = _sensor_list(robot, args.sensors, list(range(robot.n_sensors)))
        data = run_simulated(robot, distances, args.periods, args.seed, sensors)
        write_sweep_csv(data, args.output)
        if args.log is not None:
            log = _make_log(args.log, robot, f"simulated, seed {args.seed}")
            per = data.distance.reshape(len(distances), args.periods, len(sensors))
            sums = data.adc_sum.reshape(per.shape)
            from omni_env.model import ir_sensor

            model = ir_sensor.IRModel.from_params(robot.sensors)
            for a in range(len(distances)):
                for j in range(args.periods):
                    rec = log.blank()
                    rec["kind"], rec["seq"] = 1, a * args.periods + j
                    rec["t"] = rec["seq"] * robot.period
                    full = np.zeros(robot.n_sensors, np.int64)
                    full[sensors] = sums[a, j]
                    rec["ir_adc"] = full
                    rec["ir"] = ir_sensor.adc_to_distance(full, model)
                    rec["ir_true"][sensors] = distances[a]
                    rec["encoders"] = 0
                    log.append(rec)
            log.close()
        print(f"{len(distances)} distances x {args.periods} periods x {len(sensors)} sensors "
              f"-> {len(data)} rows in {args.output}")
        return 0
    from omni_env.plants.errors import LinkError
    from omni_env.plants.serial_plant import SerialPlant

    sensors = _sensor_list(robot, args.sensors, [0])
    args.output.parent.mkdir(parents=True, exist_ok=True)
    if args.output.exists():
        args.output.unlink()  # a fresh file; run_guided appends distance by distance
    try:
        plant = SerialPlant(args.port, robot=robot, baudrate=args.baud)
    except LinkError as e:
        print(f"calibration-sweep: {e}", file=sys.stderr)
        return 2
    log = None if args.log is None else _make_log(args.log, robot, f"serial {args.port}")
    try:
        data = run_guided(plant, robot, distances, args.periods, sensors, args.output, log=log)
    except KeyboardInterrupt:
        print("\ninterrupted; the distances done so far are in the CSV")
        return 130
    except LinkError as e:
        print(f"calibration-sweep: {e}; the distances done so far are in {args.output}",
              file=sys.stderr)
        return 1
    finally:
        plant.close()
        if log is not None:
            log.close()
    print(f"{len(data)} rows in {args.output}; next: omni-nav calibrate-ir {args.output} -o DIR")
    return 0


if __name__ == "__main__":
    sys.exit(main())
