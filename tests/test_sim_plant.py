"""SimPlant and the model tier's plant (model.plant): determinism, collisions, tunnelling,
odometry, frames, noise. The engine's plant rows are held to these in test_core."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from omni_env.model.geometry import WallBatch, cast_rays, circle_clearance, sensor_rays
from omni_env.model.ir_sensor import adc_sums
from omni_env.model.kinematics import (
    body_velocity_robot,
    clip_wheels,
    motion_model,
    wheel_speeds_robot,
)
from omni_env.model.noise import STREAM_ADC, STREAM_SLIP, counter_normals
from omni_env.model.plant import PlantParams, PlantState, plant_step, reset_rows, sense
from omni_env.robot import default_robot
from omni_env.sim_plant import SimPlant
from omni_env.wallmap import walls_from_blocks
from omni_env.world import Block, World

ROBOT = default_robot()
R = ROBOT.body_radius
FORWARD = np.array([1.0, -1.0, 0.0])  # SimTwo layout: straight ahead at the rim limit


def make_world(boxes, start=(1.0, 1.0, 0.0), robot=ROBOT) -> World:
    blocks = tuple(Block((x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0) for x0, y0, x1, y1 in boxes)
    return World("test", blocks, walls_from_blocks(blocks), robot=robot, start=start)


def room(size=2.0, t=0.02):
    return [(-t, -t, size + t, 0.0), (-t, size, size + t, size + t),
            (-t, 0.0, 0.0, size), (size, 0.0, size + t, size)]


ROOM = make_world(room())


def drive(plant: SimPlant, refs, steps: int):
    return [plant.step(refs) for _ in range(steps)]


def frames_equal(a, b) -> bool:
    return (a.t == b.t and a.seq == b.seq and a.collision == b.collision
            and np.array_equal(a.encoders, b.encoders) and np.array_equal(a.ir_adc, b.ir_adc)
            and np.array_equal(a.ir, b.ir, equal_nan=True)
            and np.array_equal(a.true_pose, b.true_pose))


def test_same_seed_same_frames() -> None:
    refs = np.random.default_rng(0).uniform(-0.6, 0.6, (80, 3))

    def run(seed: int):
        p = SimPlant(ROOM, np.random.default_rng(seed), slip_std=0.05)
        return [p.reset()] + [p.step(r) for r in refs]

    a, b, c = run(42), run(42), run(43)
    assert all(frames_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x.ir_adc, y.ir_adc) for x, y in zip(a, c))
    assert not all(np.array_equal(x.true_pose, y.true_pose) for x, y in zip(a, c))  # slip


def test_frame_contents() -> None:
    p = SimPlant(ROOM, np.random.default_rng(1), sensor_noise=False)
    f0 = p.reset()
    assert f0.seq == 0 and f0.t == 0.0 and not f0.collision
    np.testing.assert_array_equal(f0.encoders, 0)
    np.testing.assert_array_equal(f0.true_pose, ROOM.start)
    for k in range(1, 26):
        f = p.step(np.array([0.2, 0.3, -0.1]))
        assert f.seq == k and f.t == pytest.approx(0.04 * k, abs=1e-12)
    assert f.encoders.dtype == np.int64 and f.encoders.shape == (3,)
    assert f.ir_adc.shape == (6,) and f.ir.shape == (6,)
    np.testing.assert_array_equal(f.true_pose, p.pose)
    o, a = sensor_rays(p.pose, ROBOT.sensor_array())
    np.testing.assert_allclose(p.ir_true, cast_rays(o, a, ROOM.walls)[0])
    # noise-free readings are the quantized voltage of the exact distances
    np.testing.assert_array_equal(f.ir_adc, adc_sums(p.ir_true[None], p.params.ir, None)[0])
    assert p.wheel_speeds.shape == (3,) and np.all(p.wheel_speeds != 0)
    p2 = SimPlant(ROOM, np.random.default_rng(1))
    f = p2.reset(np.array([0.5, 0.6, 0.3]))
    np.testing.assert_array_equal(f.true_pose, [0.5, 0.6, 0.3])


def test_drive_into_wall_stops_at_wall() -> None:
    p = SimPlant(ROOM, np.random.default_rng(2), slip_std=0.0)  # exact: no sideways creep
    p.reset()
    frames = drive(p, FORWARD, 50)  # 1.15 m/s for 2 s: far more than the 0.91 m to the wall
    assert p.pose[0] == pytest.approx(2.0 - R, abs=1e-9)
    assert p.pose[1] == pytest.approx(1.0, abs=1e-9) and p.pose[2] == pytest.approx(0.0, abs=1e-9)
    hits = [f.collision for f in frames]
    first = hits.index(True)
    assert 15 <= first <= 25 and all(hits[first:]) and not any(hits[:first])
    # backing away frees it (once the wheels have reversed: 0.25 s at 4 m/s^2)
    back = drive(p, -FORWARD, 15)
    assert back[0].collision and not back[-1].collision and p.pose[0] < 2.0 - R - 0.05


def test_stop_versus_slide() -> None:
    # forward and to the right at heading 0 (towards +x, -y), no rotation
    diag = wheel_speeds_robot(np.array([0.5, -0.3, 0.0]), ROBOT.wheels.angles_array,
                              ROBOT.wheels.center_dist)
    stuck = SimPlant(ROOM, np.random.default_rng(3))
    slide = SimPlant(ROOM, np.random.default_rng(3), slide=True)
    for p in (stuck, slide):
        p.reset(np.array([1.8, 1.0, 0.0]))
        drive(p, diag, 25)
        assert p.pose[0] == pytest.approx(2.0 - R, abs=1e-9)
    assert stuck.pose[1] == pytest.approx(1.0 - 0.3 / 0.5 * (2.0 - R - 1.8), abs=0.01)
    assert slide.pose[1] < stuck.pose[1] - 0.1  # kept moving along the wall


@pytest.mark.parametrize("heading", [0.0, math.pi / 3, -0.4])
def test_no_tunnelling_through_thin_wall(heading: float) -> None:
    # a 2 cm wall at x in [1.0, 1.02] across a wide room; top speed and a 10x faster robot
    fast = dataclasses.replace(ROBOT, wheels=dataclasses.replace(
        ROBOT.wheels, max_speed=10.0, max_accel=1e4, motor_tau=0.0))
    for robot in (ROBOT, fast):
        w = make_world(room(4.0) + [(1.0, 0.0, 1.02, 4.0)], start=(0.5, 2.0, heading), robot=robot)
        p = SimPlant(w, np.random.default_rng(4))
        p.reset()
        # robot-frame velocity that points the robot world-frame +x at its heading
        th = heading
        vel_r = np.array([math.cos(-th), math.sin(-th), 0.0]) * 5.0
        refs = clip_wheels(wheel_speeds_robot(vel_r, robot.wheels.angles_array,
                                              robot.wheels.center_dist), robot.wheels.max_speed)
        xs = [f.true_pose[0] for f in drive(p, refs, 60)]
        assert max(xs) <= 1.0 - R + 1e-9
        assert p.pose[0] == pytest.approx(1.0 - R, abs=1e-6)
        assert circle_clearance(p.pose[:2], w.walls) >= R - 1e-9


def test_encoder_odometry_matches_truth_without_slip() -> None:
    p = SimPlant(ROOM, np.random.default_rng(5), slip=False)
    pose = p.reset(np.array([0.6, 0.6, 0.2])).true_pose.copy()
    inv_b, L = ROBOT.wheels.angles_array, ROBOT.wheels.center_dist
    mpc = ROBOT.wheels.metres_per_count
    for k in range(100):  # a curve: translate and turn at once, refs changing
        refs = np.array([0.25, -0.15, 0.05]) * (1.0 + 0.5 * math.sin(k / 10))
        f = p.step(refs)
        assert not f.collision
        pose = motion_model(pose, body_velocity_robot(f.encoders * mpc, inv_b, L))
    err = np.hypot(*(pose[:2] - p.pose[:2]))
    assert err < 3e-3
    assert abs(math.remainder(pose[2] - p.pose[2], 2 * math.pi)) < 5e-3
    assert np.hypot(*(p.pose[:2] - [0.6, 0.6])) > 0.3  # it did move


def test_slip_makes_ground_deviate_from_encoders() -> None:
    errs = []
    for slip_std in (0.0, 0.1):
        p = SimPlant(ROOM, np.random.default_rng(6), slip_std=slip_std)
        pose = p.reset(np.array([0.6, 1.0, 0.0])).true_pose.copy()
        for _ in range(50):
            f = p.step(np.array([0.3, -0.3, 0.02]))
            d = body_velocity_robot(f.encoders * ROBOT.wheels.metres_per_count,
                                    ROBOT.wheels.angles_array, ROBOT.wheels.center_dist)
            pose = motion_model(pose, d)
        errs.append(np.hypot(*(pose[:2] - p.pose[:2])))
    assert errs[0] < 2e-3 < errs[1]


def test_ir_latency_reports_previous_frame() -> None:
    p = SimPlant(ROOM, np.random.default_rng(7), sensor_noise=False, ir_latency=True)
    p.reset(np.array([0.5, 1.0, 0.0]))
    prev = p.ir_true
    for _ in range(10):
        f = p.step(FORWARD * 0.5)
        np.testing.assert_array_equal(f.ir_adc, adc_sums(prev[None], p.params.ir, None)[0])
        prev = p.ir_true


def test_batch_equals_single_plants_and_wall_batch() -> None:
    other = make_world(room(1.0), start=(0.5, 0.5, 1.0))
    worlds = [ROOM, other, ROOM]
    starts = np.array([[1.0, 1.0, 0.0], [0.5, 0.5, 1.0], [0.3, 1.5, -2.0]])
    params = PlantParams.from_robot(ROBOT)
    walls = WallBatch.stack([w.walls for w in worlds])
    state = PlantState.zeros(3, params.n_sensors)
    reset_rows(state, slice(None), starts, walls, params)
    singles = [SimPlant(w, np.random.default_rng(0), sensor_noise=False, slip=False)
               for w in worlds]
    for s, p in zip(singles, starts):
        s.reset(p)
    rng = np.random.default_rng(10)
    for _ in range(60):
        refs = rng.uniform(-1, 1, (3, 3))
        out = plant_step(state, refs, walls, params)
        for i, s in enumerate(singles):
            f = s.step(refs[i])
            np.testing.assert_allclose(state.pose[i], f.true_pose, atol=1e-12)
            np.testing.assert_array_equal(out.encoders[i], f.encoders)
            np.testing.assert_array_equal(out.ir_adc[i], f.ir_adc)
            assert out.collision[i] == f.collision
    assert np.all(state.t == pytest.approx(60 * 0.04))


def test_fast_adc_params() -> None:
    params = PlantParams.from_robot(ROBOT, fast_adc=True)
    state = PlantState.zeros(200, params.n_sensors)
    reset_rows(state, slice(None), np.tile([0.4, 0.5, 0.3], (200, 1)), ROOM.walls, params)
    out = plant_step(state, np.zeros((200, 3)), ROOM.walls, params,
                           sensor_rng=np.random.default_rng(12))
    near = out.ir_true < 0.9
    assert near.sum() > 400
    ok = np.isfinite(out.ir) & near
    assert ok.sum() / near.sum() > 0.95
    err = (out.ir - out.ir_true)[ok]
    assert np.abs(np.mean(err)) < 0.01 and 0.0 < np.std(err) < 0.05


def test_bad_inputs() -> None:
    p = SimPlant(ROOM, np.random.default_rng(11))
    with pytest.raises(RuntimeError):
        p.step(np.zeros(3))
    p.reset()
    with pytest.raises(ValueError):
        p.step(np.zeros(2))
    with pytest.raises(ValueError):
        p.step(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError):
        p.reset(np.array([0.0, np.inf, 0.0]))
    with pytest.raises(TypeError):
        SimPlant(ROOM, 5)  # type: ignore[arg-type]


def test_reset_rows_touches_only_those_rows() -> None:
    n = 6
    params = PlantParams.from_robot(ROBOT)
    worlds = [ROOM, make_world(room(1.0))]
    walls = WallBatch.stack([worlds[i % 2].walls for i in range(n)])
    state = PlantState.zeros(n, params.n_sensors)
    start = np.tile([0.5, 0.5, 0.0], (n, 1))
    reset_rows(state, slice(None), start, walls, params)
    for _ in range(5):
        plant_step(state, np.tile(FORWARD * 0.3, (n, 1)), walls, params)
    before = {f.name: getattr(state, f.name).copy() for f in dataclasses.fields(PlantState)}
    rows = np.array([1, 4])
    poses = np.array([[0.4, 0.3, 1.0], [0.6, 0.7, -2.0]])
    reset_rows(state, rows, poses, walls, params)
    keep = np.setdiff1d(np.arange(n), rows)
    for name, old in before.items():
        np.testing.assert_array_equal(getattr(state, name)[keep], old[keep], err_msg=name)
    np.testing.assert_array_equal(state.pose[rows], poses)
    assert np.all(state.wheel[rows] == 0) and np.all(state.seq[rows] == 0)
    for k, i in enumerate(rows):  # each row cast against its own map
        o, a = sensor_rays(poses[k], params.mounts)
        np.testing.assert_allclose(state.ir_delay[i], cast_rays(o, a, worlds[i % 2].walls)[0],
                                   rtol=0, atol=1e-12)
    reset_rows(state, np.zeros(n, dtype=bool), np.zeros((0, 3)), walls, params)
    np.testing.assert_array_equal(state.pose[rows], poses)


# --- the counter-based noise (ADC samples and slip generated inside the kernel) ---------------

def _kernel_normals(key, stream, count):
    from omni_env.engine.noise import normal

    return np.array([normal(np.uint64(key), stream, f) for f in range(count)])


def test_counter_normals_distribution_and_independence() -> None:
    from scipy import stats

    n = 100_000
    key = np.uint64(0x0123456789ABCDEF)
    z = counter_normals(key, (n,), STREAM_ADC)
    se = 1.0 / math.sqrt(n)
    assert abs(z.mean()) < 4 * se
    assert abs(z.var() - 1.0) < 4 * math.sqrt(2.0) * se
    assert abs(stats.kurtosis(z)) < 4 * math.sqrt(24.0) * se  # excess kurtosis 0
    assert abs(stats.skew(z)) < 4 * math.sqrt(6.0) * se
    for lag in (1, 2, 3, 10, 60):  # neighbouring counters (samples, sensors, robots)
        assert abs(np.corrcoef(z[:-lag], z[lag:])[0, 1]) < 4 * se, lag
    other = [counter_normals(key, (n,), STREAM_SLIP), counter_normals(key + np.uint64(1), (n,),
                                                                      STREAM_ADC)]
    for o in other:  # the other stream, the neighbouring key
        assert abs(np.corrcoef(z, o)[0, 1]) < 4 * se
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # chi-square on 40 bins of equal normal probability
    edges = stats.norm.ppf(np.linspace(0, 1, 41))
    counts = np.histogram(z, bins=edges)[0]
    assert counts.sum() == n
    assert stats.chisquare(counts).pvalue > 1e-3
    # the tails are there (the ziggurat's slow paths): P(|z| > 3.44) = 5.8e-4
    assert 20 < np.sum(np.abs(z) > 3.442619855899) < 110
    np.testing.assert_array_equal(counter_normals(key, (n,), STREAM_ADC), z)  # pure function
    np.testing.assert_array_equal(counter_normals(key, (100, 1000), STREAM_ADC).ravel(), z)
    with pytest.raises(ValueError):
        counter_normals(key, (3,), 64)


def test_counter_normals_kernel_equals_numpy() -> None:
    n = 60_000
    for key in (0, 2**64 - 1, 987654321987654321):
        z = counter_normals(key, (n,), STREAM_SLIP)
        zk = _kernel_normals(key, STREAM_SLIP, n)
        assert np.sum(np.abs(z) > 3.442619855899) > 5  # tail cases included
        np.testing.assert_array_equal(zk, z)


def test_one_key_per_stream_and_period() -> None:
    """A period draws one raw 64-bit key from each stream (slip first, then the ADC), nothing
    else: the engine's kernel draws the same keys (SimCore.step) and computes every normal from
    them."""
    n = 12
    params = PlantParams.from_robot(ROBOT, slip_std=0.05)
    rng = np.random.default_rng(5)
    start = np.column_stack([rng.uniform(0.2, 1.8, n), rng.uniform(0.2, 1.8, n),
                             rng.uniform(-3, 3, n)])
    refs = rng.uniform(-1, 1, (n, 3))
    state = PlantState.zeros(n, params.n_sensors)
    reset_rows(state, slice(None), start, ROOM.walls, params)
    slip_rng, sensor_rng = np.random.default_rng(7), np.random.default_rng(8)
    outs = [plant_step(state, refs, ROOM.walls, params, slip_rng, sensor_rng) for _ in range(5)]
    a, b = np.random.default_rng(7), np.random.default_rng(8)
    for _ in range(5):
        a.integers(0, 2**64, dtype=np.uint64)
        b.integers(0, 2**64, dtype=np.uint64)
    assert slip_rng.integers(2**62) == a.integers(2**62)
    assert sensor_rng.integers(2**62) == b.integers(2**62)
    assert np.any(outs[0].ir_adc != outs[1].ir_adc)  # fresh noise every period


@pytest.mark.parametrize("d", [0.2, 0.5, 0.9])
def test_plant_sensor_noise_matches_eq5_plus_quantization(d) -> None:
    # the simulator's own noise (counter-based): variance of 10,000 readings vs eq. 5 + q^2/12n
    from omni_env.model.ir_sensor import distance_variance, sums_to_voltage, voltage_to_distance

    params = PlantParams.from_robot(ROBOT)
    m = params.ir
    truth = np.full((10_000, params.n_sensors), d)
    pose = np.zeros((10_000, 3))
    _, sums, _ = sense(pose, ROOM.walls, params, np.random.default_rng(int(d * 10)),
                       true_dist=truth)
    readings = voltage_to_distance(sums_to_voltage(sums, m), m)
    expected = distance_variance(truth[0], m, include_quantization=True)
    np.testing.assert_allclose(np.var(readings, axis=0), expected, rtol=0.10)
    se = np.sqrt(expected / 10_000)
    assert np.all(np.abs(readings.mean(axis=0) - d) < 4 * se + 1e-3)

