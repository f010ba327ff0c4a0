"""The true plant's effects (issue 16), held equal between the fused engine and the model tier.

The engine (``engine.core.SimCore`` with ``set_plant``) and the model tier
(``model.plant.plant_step`` with ``PlantParams.from_truth``) run the same true robot on the
same noise keys; only the parameters' derivation (``PlantParams.from_truth``) is common, the
arithmetic of each step is each tier's own.
"""

from __future__ import annotations

import numpy as np
import pytest

from omni_env import WORLDS_DIR
from omni_env.engine.core import SimCore
from omni_env.env import action_to_wheels, task_route
from omni_env.model import effects
from omni_env.model import task as tk
from omni_env.model.kinematics import wheel_matrix_robot
from omni_env.model.plant import PlantParams, PlantState, plant_step, reset_rows
from omni_env.randomization import PRESETS, sample_plant
from omni_env.world_xml import load_world


@pytest.fixture(scope="module")
def world():
    return load_world(WORLDS_DIR / "paper_maze.xml")


def _both_tiers(world, truths, start, slip=True):
    """A core of len(truths) robots, robot i on true robot i, reset at ``start`` (k, 3), and
    the model tier's (params, state) of each true robot for the same robots."""
    n = len(truths)
    core = SimCore(n, world.robot, tk.TaskParams(terminate_on_collision=False), slip=slip)
    core.set_walls(world.walls)
    core.set_routes(np.arange(n), [task_route(world)] * n)
    for i, t in enumerate(truths):
        core.set_plant(np.array([i]), t)
    core.reset_rows(np.arange(n), start, None)
    models = []
    for t in truths:
        p = PlantParams.from_truth(t)
        s = PlantState.zeros(n, p.n_sensors)
        reset_rows(s, slice(None), start, world.walls, p)
        models.append((p, s))
    return core, models


def test_from_truth_of_the_file_is_the_file(world):
    """An ideal true robot gives the nominal plant's numbers."""
    robot = world.robot
    truth = sample_plant(robot, None, np.random.default_rng(0))
    a, b = PlantParams.from_truth(truth), PlantParams.from_robot(robot)
    np.testing.assert_allclose(a.wheel_inv, b.wheel_inv, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(a.mounts, b.mounts)
    assert a.metres_per_count == b.metres_per_count and a.slip_std == b.slip_std


def test_true_kinematics_by_hand():
    """A wheel 2 % larger moves the body by 2 % more of that wheel's rim travel: the body
    displacement of a rim travel u is inv(M_true) (u * radius_i / radius)."""
    robot = load_world(WORLDS_DIR / "paper_maze.xml").robot
    truth = sample_plant(robot, None, np.random.default_rng(0))
    import dataclasses

    w = robot.wheels
    bigger = dataclasses.replace(truth, wheel_radius=(w.radius * 1.02, w.radius, w.radius))
    inv = PlantParams.from_truth(bigger).wheel_inv
    m = wheel_matrix_robot(w.angles_array, w.center_dist)
    u = np.array([0.01, -0.004, 0.002])
    np.testing.assert_allclose(m @ (inv @ u), u * [1.02, 1.0, 1.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(effects.true_wheel_matrix(w.angles_array, [w.center_dist] * 3),
                               m, rtol=0, atol=1e-15)


@pytest.mark.parametrize("preset", ["realistic", "harsh"])
def test_engine_equals_model_tier_on_true_robots(world, preset):
    """Step by step, with slip and sensor noise on: a core of three robots, each its own true
    robot, equals the model tier's plant of each true robot (pose to 1e-9, encoders, ADC sums
    and readings exactly or to 1e-9)."""
    nominal = world.robot
    n, steps = 3, 120
    rng = np.random.default_rng(11)
    truths = [sample_plant(nominal, PRESETS[preset], rng) for _ in range(n)]
    core, models = _both_tiers(world, truths, np.tile(world.start, (n, 1)))
    assert core.slipping and core.faulty
    actions = np.random.default_rng(5).uniform(-1, 1, (steps, 3))
    refs = np.array([action_to_wheels(a, "wheels", nominal) for a in actions])
    core_slip, core_sense = np.random.default_rng(1), np.random.default_rng(2)
    rngs = [(np.random.default_rng(1), np.random.default_rng(2)) for _ in range(n)]
    moved = 0.0
    for k in range(steps):
        core.step(np.tile(actions[k], (n, 1)), core_slip, core_sense)
        for i, ((p, s), (sr, nr)) in enumerate(zip(models, rngs)):
            out = plant_step(s, np.tile(refs[k], (n, 1)), world.walls, p, sr, nr)
            np.testing.assert_allclose(core.pose[i], s.pose[i], rtol=0, atol=1e-9)
            np.testing.assert_array_equal(core.encoders[i], out.encoders[i])
            np.testing.assert_array_equal(core.ir_adc[i], out.ir_adc[i])
            np.testing.assert_allclose(core.ir[i], out.ir[i], rtol=0, atol=1e-9)
            assert core.collision[i] == out.collision[i]
        moved = max(moved, float(np.abs(core.pose[0, :2] - core.pose[1, :2]).max()))
    assert moved > 1e-3  # the true robots really differ


def test_randomize_ideal_is_the_file_and_realistic_differs():
    """randomize="paper" gives the trajectories of no randomization bit for bit (the true robot
    comes from its own child stream), and "ideal" those of the file without its slip
    (``slip=False``); "realistic" moves another robot, reports it in info["plant_params"] and
    the clearance of the body's edge, and keeps the nominal localizer."""
    import gymnasium as gym

    import omni_env  # noqa: F401  (registers the ids)

    runs = {}
    for name, kw in (("file", {}), ("no slip", {"slip": False}), ("paper", {"randomize": "paper"}),
                     ("ideal", {"randomize": "ideal"}), ("realistic", {"randomize": "realistic"})):
        env = gym.make("OmniEnv/PaperMaze-v0", **kw)
        _, info = env.reset(seed=4)
        poses = [info["true_pose"]]
        for _ in range(30):
            *_, info = env.step(np.array([0.5, -0.5, 0.1]))
            poses.append(info["true_pose"])
        runs[name] = (np.array(poses), info)
        env.close()
    np.testing.assert_array_equal(runs["file"][0], runs["paper"][0])
    np.testing.assert_array_equal(runs["no slip"][0], runs["ideal"][0])
    assert np.abs(runs["file"][0] - runs["no slip"][0]).max() > 1e-4  # the file's 5 % slip
    assert "plant_params" not in runs["file"][1]
    assert np.abs(runs["realistic"][0] - runs["file"][0]).max() > 1e-4
    info = runs["realistic"][1]
    pp = info["plant_params"]
    assert pp["wheel_radius"].shape == (3,) and pp["k1"].shape == (6,)
    assert 0.02 <= pp["slip_std"] <= 0.06
    world = load_world(WORLDS_DIR / "paper_maze.xml")
    edge = world.clearance(info["true_pose"][None, :2])[0] - world.robot.body_radius
    assert abs(info["clearance"] - edge) < 0.021  # blocks vs their wall lines (2 cm walls)
    assert info["clearance"] > 0


def test_vector_env_randomizes_each_env_per_episode():
    """Each env of the vector env draws its own true robot, as the single env of seed + i."""
    from omni_env.env import OmniNavEnv
    from omni_env.vector_env import OmniNavVectorEnv

    n = 3
    venv = OmniNavVectorEnv(n, randomize="realistic", terminate_on_collision=False)
    _, info = venv.reset(seed=7)
    radii = info["plant_params"]["wheel_radius"]
    assert radii.shape == (n, 3) and len({tuple(r) for r in radii}) == n
    assert info["clearance"].shape == (n,) and info["_clearance"].all()
    for i in range(n):
        env = OmniNavEnv(randomize="realistic", terminate_on_collision=False)
        _, one = env.reset(seed=7 + i)
        np.testing.assert_array_equal(one["plant_params"]["wheel_radius"], radii[i])
    before = venv.core._PP["wheel_inv"].copy()
    venv.reset(options={"reset_mask": np.array([False, True, False])})
    after = venv.core._PP["wheel_inv"]  # env i: row i + 1, refilled at env 1's reset only
    assert not np.array_equal(after[2], before[2])
    np.testing.assert_array_equal(after[[1, 3]], before[[1, 3]])
    assert venv.core._NP.shape == (1,)  # the localizer keeps the nominal robot
    venv.close()


def test_randomize_rejects_unknown_presets():
    from omni_env.env import OmniNavEnv

    with pytest.raises(ValueError, match="realistic"):
        OmniNavEnv(randomize="realstic")


def test_counter_uniforms_equal_the_kernel_and_are_uniform():
    import numba

    from omni_env.engine.noise import uniform
    from omni_env.model.noise import STREAM_FAULTS, counter_uniforms

    @numba.njit
    def kernel(key, n):
        out = np.empty(n)
        for f in range(n):
            out[f] = uniform(key, STREAM_FAULTS, f)
        return out

    key = np.uint64(0x1234_5678_9ABC_DEF0)
    u = counter_uniforms(key, (20000,), STREAM_FAULTS)
    np.testing.assert_array_equal(kernel(key, 20000), u)
    assert 0.0 <= u.min() and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.01 and abs(u.var() - 1 / 12) < 0.003
    counts = np.histogram(u, bins=10, range=(0, 1))[0]
    assert counts.min() > 1800 and counts.max() < 2200


def test_dropouts_and_outliers_in_both_tiers(world):
    """With 30 % dropouts and 20 % outliers, the engine's readings equal the model tier's, and
    the rates show in the readings: about 30 % of in-range beams read invalid, outliers read
    far from the true distance."""
    import dataclasses

    nominal = world.robot
    truth = dataclasses.replace(sample_plant(nominal, None, np.random.default_rng(0)),
                                dropout_rate=0.3, outlier_rate=0.2)
    n, steps = 4, 200
    core, models = _both_tiers(world, [truth] * n, np.tile(world.start, (n, 1)))
    p, s = models[0]  # every robot is the same true robot
    assert core.faulty
    rc, rm = np.random.default_rng(2), np.random.default_rng(2)
    invalid = in_range = far = 0
    for k in range(steps):
        a = np.array([0.3 * np.sin(0.1 * k), 0.3, -0.3])
        core.step(np.tile(a, (n, 1)), None, rc)
        out = plant_step(s, np.tile(action_to_wheels(a, "wheels", nominal), (n, 1)), world.walls,
                         p, None, rm)
        np.testing.assert_array_equal(core.ir_adc, out.ir_adc)
        np.testing.assert_allclose(core.pose, s.pose, rtol=0, atol=1e-9)
        ok = (out.ir_true > 0.08) & (out.ir_true < 0.2)  # well inside the valid range
        in_range += ok.sum()
        invalid += (ok & np.isnan(out.ir)).sum()
        far += (ok & (np.abs(out.ir - out.ir_true) > 0.05)).sum()
    assert in_range > 150
    assert 0.2 < invalid / in_range < 0.42  # the dropouts (outliers land in range)
    assert 0.05 < far / in_range < 0.25  # outliers: 0.2 * 0.7 of them, most far from the truth


@pytest.mark.parametrize("stall", [False, True])
def test_stall_on_contact_in_both_tiers(world, stall):
    """Driven into a wall: without stall the encoders go on counting the free rim travel; with
    it they stop (the body does not move, so neither do the wheels), and both tiers agree."""
    import dataclasses

    nominal = world.robot
    truth = dataclasses.replace(sample_plant(nominal, None, np.random.default_rng(0)),
                                stall_on_contact=stall)
    n, steps = 2, 80
    start = np.tile(world.start, (n, 1))
    start[1, 2] += 0.5  # the second robot meets the wall at an angle
    core, models = _both_tiers(world, [truth] * n, start, slip=False)
    p, s = models[0]
    body = np.array([0.3, 0.1, 0.0])  # forward into the wall ahead, slightly left
    a = np.clip(wheel_matrix_robot(nominal.wheels.angles_array, nominal.wheels.center_dist)
                @ body / nominal.wheels.max_speed, -1, 1)
    refs = np.tile(action_to_wheels(a, "wheels", nominal), (n, 1))
    late = np.zeros((n, 3))
    for k in range(steps):
        core.step(np.tile(a, (n, 1)), None, None)
        out = plant_step(s, refs, world.walls, p)
        np.testing.assert_allclose(core.pose, s.pose, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(core.encoders, out.encoders)
        if k >= steps - 10:
            assert out.collision.all()
            late += np.abs(out.encoders)
    free = 10 * np.abs(refs[0]) * nominal.period / nominal.wheels.metres_per_count
    if stall:
        assert (late.sum(axis=1) < 0.3 * free.sum()).all()
    else:
        assert (late.sum(axis=1) > 0.9 * free.sum()).all()


@pytest.mark.parametrize("hold", [0.5, 1.0])
def test_held_adc_output_in_both_tiers(world, hold):
    """The ten samples of a period share the held output's noise: the tiers agree sum for sum;
    with hold = 1 every sample reads one value, so every sum is a multiple of the sample count
    (quantization does not average out), and the sums keep the variance of the period's mean."""
    import dataclasses

    truth = dataclasses.replace(sample_plant(world.robot, None, np.random.default_rng(0)),
                                adc_hold=hold)
    n, steps = 3, 40
    core, models = _both_tiers(world, [truth] * n, np.tile(world.start, (n, 1)))
    p, s = models[0]
    rc, rm = np.random.default_rng(9), np.random.default_rng(9)
    sums = []
    for _ in range(steps):  # at rest: the same distances every period
        core.step(np.zeros((n, 3)), None, rc)
        out = plant_step(s, np.zeros((n, 3)), world.walls, p, None, rm)
        np.testing.assert_array_equal(core.ir_adc, out.ir_adc)
        sums.append(out.ir_adc.copy())
    sums = np.array(sums)
    samples = int(p.ir.samples[0])
    if hold == 1.0:
        assert np.all(sums % samples == 0)
    else:
        assert np.any(sums % samples != 0)
    # the period mean's voltage variance stays the paper's var_v (eq. 5 input): compare the
    # spread of the sums of a sensor in range with var_v from the model
    from omni_env.model.ir_sensor import voltage_variance

    d = out.ir_true[0]
    j = int(np.argmin(np.where((d > 0.06) & (d < 0.2), d, np.inf)))
    var_v = voltage_variance(d, p.ir)[j]
    counts_per_volt = p.ir.adc_max[j] / p.ir.vref[j]
    measured = np.var(sums[:, :, j] / samples / counts_per_volt)
    assert 0.3 * var_v < measured < 3.0 * var_v + (1 / counts_per_volt) ** 2


@pytest.mark.parametrize("periods", [0.5, 1.3, 2.5])
def test_sample_latency_in_both_tiers(world, periods):
    """The ADC reads the beams of the true pose ``latency`` ago (at most two periods): the tiers
    agree, and the distances read are those cast at effects.pose_at of the recorded true
    trajectory."""
    import dataclasses

    from omni_env.model.geometry import cast_rays, sensor_rays

    nominal = world.robot
    truth = dataclasses.replace(sample_plant(nominal, None, np.random.default_rng(0)),
                                ir_latency=periods * nominal.period)
    n, steps = 2, 50
    start = np.tile(world.start, (n, 1))
    start[1, 2] += 3.0  # headings across +-pi
    core, models = _both_tiers(world, [truth] * n, start)
    p, s = models[0]
    times, poses = [0.0], [start.copy()]
    rc, rm = np.random.default_rng(4), np.random.default_rng(4)
    for k in range(steps):
        a = np.array([0.4, -0.2, 0.6 * np.cos(0.2 * k)])
        core.step(np.tile(a, (n, 1)), None, rc)
        out = plant_step(s, np.tile(action_to_wheels(a, "wheels", nominal), (n, 1)), world.walls,
                         p, None, rm)
        np.testing.assert_allclose(core.pose, s.pose, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(core.ir_adc, out.ir_adc)
        np.testing.assert_allclose(core.ir_delay, s.ir_delay, rtol=0, atol=1e-9)
        times.append((k + 1) * nominal.period)
        poses.append(s.pose.copy())
        if k >= 3:  # the reference: the recorded trajectory, interpolated
            hist = np.array(poses)
            t_sample = times[-1] - min(truth.ir_latency, 2 * nominal.period)  # clamped
            past = np.array([effects.pose_at(np.array(times), hist[:, i], t_sample)
                             for i in range(n)])
            o, ang = sensor_rays(past, p.mounts)
            np.testing.assert_allclose(s.ir_delay, cast_rays(o, ang, world.walls)[0], rtol=0,
                                       atol=1e-9)
    assert np.abs(out.ir_true - s.ir_delay)[np.isfinite(out.ir_true)].max() > 1e-3


def test_beam_cone_in_both_tiers(world):
    """A cone of 5 rays over +-3 deg: the tiers agree; one ray reads the beam axis exactly; the
    mix differs from the axis where the rays see different walls."""
    import dataclasses

    nominal = world.robot
    base = sample_plant(nominal, None, np.random.default_rng(0))
    truth = dataclasses.replace(base, cone_rays=5, cone_half_angle=np.radians(3.0),
                                ir_latency=0.02)
    n, steps = 2, 60
    start = np.tile(world.start, (n, 1))
    start[1, 2] += 0.7
    core, models = _both_tiers(world, [truth] * n, start)
    p, s = models[0]
    rc, rm = np.random.default_rng(6), np.random.default_rng(6)
    differs = 0
    for k in range(steps):
        a = np.array([0.5, 0.1, 0.5 * np.sin(0.15 * k)])
        core.step(np.tile(a, (n, 1)), None, rc)
        out = plant_step(s, np.tile(action_to_wheels(a, "wheels", nominal), (n, 1)), world.walls,
                         p, None, rm)
        np.testing.assert_allclose(core.pose, s.pose, rtol=0, atol=1e-9)
        np.testing.assert_allclose(core.ir_delay, s.ir_delay, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(core.ir_adc, out.ir_adc)
        differs += int(np.sum(np.abs(s.ir_delay - out.ir_true) > 0.01))
    assert differs > 0
    one = PlantParams.from_truth(dataclasses.replace(base, cone_rays=1))
    assert not one.coned
    d = np.array([[0.1, 0.2, np.inf]])
    assert effects.mix_cone(d[:, :1], np.ones(1))[0] == 0.1
    np.testing.assert_allclose(effects.mix_cone(d, np.full(3, 1 / 3)),
                               (1 / 0.01 + 1 / 0.04) / (1 / 0.001 + 1 / 0.008), rtol=1e-15)


@pytest.mark.parametrize("env_id", ["OmniEnv/PaperMaze-v0", "OmniEnv/RandomMaze-v0",
                                    "OmniEnv/Nav-v0", "OmniEnv/NavGoal-v0"])
def test_every_simulated_id_takes_randomize(env_id):
    import gymnasium as gym

    import omni_env  # noqa: F401  (registers the ids)

    env = gym.make(env_id, randomize="harsh")
    _, info = env.reset(seed=1)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert 0.04 <= info["plant_params"]["slip_std"] <= 0.10
    assert np.isfinite(info["clearance"])
    env.close()


def _fast(truth):
    """The model tier's plant of ``truth`` with the one-normal ADC (fast_adc)."""
    import dataclasses

    return dataclasses.replace(PlantParams.from_truth(truth), fast_adc=True)


@pytest.mark.parametrize("hold", [0.0, 0.3, 0.9, 1.0])
def test_fast_adc_with_a_held_output_in_both_tiers(world, hold):
    """fast_adc honours adc_hold: the engine and the model tier agree sum for sum while the
    robots drive (the distances, hence the variances, change every period)."""
    import dataclasses

    truth = dataclasses.replace(sample_plant(world.robot, None, np.random.default_rng(0)),
                                adc_hold=hold)
    n = 3
    start = np.tile(world.start, (n, 1))
    core = SimCore(n, world.robot, tk.TaskParams(terminate_on_collision=False), slip=False)
    core.set_walls(world.walls)
    core.set_routes(np.arange(n), [task_route(world)] * n)
    p = _fast(truth)
    core.set_plant(np.arange(n), p)
    core.reset_rows(np.arange(n), start, None)
    s = PlantState.zeros(n, p.n_sensors)
    reset_rows(s, slice(None), start, world.walls, p)
    rc, rm = np.random.default_rng(4), np.random.default_rng(4)
    actions = np.random.default_rng(5).uniform(-0.5, 0.5, (60, n, 3))
    for a in actions:
        core.step(a, None, rc)
        out = plant_step(s, action_to_wheels(np.clip(a, -1, 1), "wheels", world.robot),
                         world.walls, p, None, rm)
        np.testing.assert_allclose(core.pose, s.pose, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(core.ir_adc, out.ir_adc)


def test_held_rounding_cov_by_its_limits_and_by_simulation():
    """1/12 for a value read twice, ~0 for independent samples, the two forms meeting at the
    switch, and the covariance of two rounded samples sharing a dithering part, simulated."""
    from omni_env.model.ir_sensor import HELD_SMALL_STD, held_rounding_cov

    assert held_rounding_cov(0.0) == pytest.approx(1 / 12, rel=1e-15)
    assert held_rounding_cov(1.0) < 1e-15
    below = held_rounding_cov(HELD_SMALL_STD)
    above = held_rounding_cov(np.nextafter(HELD_SMALL_STD, 1.0))
    assert above == pytest.approx(below, abs=5e-6)
    rng = np.random.default_rng(0)
    c = rng.normal(0.0, 3.0, 400_000) + 0.3  # the shared part: dithers the quantizer
    for own in (0.05, 0.15, 0.25, 0.4):
        xk, xl = c + rng.normal(0, own, c.size), c + rng.normal(0, own, c.size)
        ek, el = np.rint(xk) - xk, np.rint(xl) - xl
        assert np.mean(ek * el) == pytest.approx(float(held_rounding_cov(own)), abs=1.5e-3)


@pytest.mark.parametrize("hold", [0.0, 0.5, 0.9, 1.0])
def test_fast_adc_variance_matches_the_ten_sample_chain(world, hold):
    """The spread of the fast sums equals that of the exact ten-sample chain with the same
    hold (model.plant.sense on 20000 readings per sensor, each sensor at its own distance
    across the range): the variances agree within 6 % (the estimates' own error: ~1.4 %),
    the means within 0.2 count. At hold = 1 the correlated rounding adds (S^2 - S) / 12
    counts^2, which the formula without the hold misses by more than the tolerance."""
    import dataclasses

    from omni_env.model.ir_sensor import voltage_variance
    from omni_env.model.plant import sense

    truth = dataclasses.replace(sample_plant(world.robot, None, np.random.default_rng(0)),
                                adc_hold=hold)
    exact, fast = PlantParams.from_truth(truth), _fast(truth)
    n = 20000
    d = np.array([0.07, 0.10, 0.14, 0.18, 0.22, 0.28])[: exact.n_sensors]
    dist = np.tile(d, (n, 1))
    sums = {name: sense(np.zeros((n, 3)), world.walls, p, np.random.default_rng(11),
                        true_dist=dist)[1].astype(float)
            for name, p in (("exact", exact), ("fast", fast))}
    S = exact.ir.samples
    scale = exact.ir.adc_max / exact.ir.vref
    without = S * (S * voltage_variance(d, exact.ir) * scale**2) + S / 12.0  # ignoring hold
    for j in range(len(d)):
        ve, vf = np.var(sums["exact"][:, j]), np.var(sums["fast"][:, j])
        assert vf == pytest.approx(ve, rel=0.06), (j, d[j], ve, vf)
        assert np.mean(sums["fast"][:, j]) == pytest.approx(np.mean(sums["exact"][:, j]),
                                                            abs=0.2)
        if hold == 1.0:
            assert ve > 1.15 * without[j], (j, ve, without[j])
