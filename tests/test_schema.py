"""omni_env.engine.schema and .arena: the declared records, their views in Python and in the
kernel, and views without reference counts."""

from __future__ import annotations

import dataclasses

import numba
import numpy as np

from omni_env.engine import schema
from omni_env.engine.arena import bare, repeat_row
from omni_env.robot import default_robot


def test_records_are_sized_by_the_robot_and_fields_are_named_once():
    for sensors, pairs in ((0, 0), (1, 0), (6, 3), (8, 4)):
        dt = schema.STATE.dtype(sensors, pairs)
        assert dt.names == schema.STATE.names
        assert dt["ir"].shape == ((sensors,) if sensors else (0,))
        assert schema.LOCAL.dtype(sensors, pairs)["pz"].shape == (pairs, 3)
        assert schema.TASK.dtype(sensors, pairs)["obs_low"].shape == (11 + sensors,)
    for record in (schema.STATE, schema.LOCAL, schema.PLANT, schema.NOMINAL, schema.TASK):
        assert len(set(record.names)) == len(record.names)
        assert all(f.doc for f in record.fields)


def test_robots_up_to_the_capacity_share_one_layout():
    assert schema.capacity(0, 0) == schema.capacity(1, 0) == schema.capacity(8, 4) == (8, 4)
    assert schema.capacity(6, 3) == (6, 3)  # the paper's robot: its own exact layout
    assert schema.capacity(12, 6) == (12, 6)
    from omni_env.engine.core import SimCore
    from omni_env.model.task import TaskParams

    robot = default_robot()
    four = dataclasses.replace(robot, sensors=robot.sensors[:4], pairs=robot.pairs[:2])
    core = SimCore(3, four, TaskParams(), diagnostics=True)
    assert core._S.dtype == schema.STATE.dtype(8, 4)
    assert core.ir.shape == (3, 4) and core.pz.shape == (3, 2, 3)


def test_python_views_are_robot_major_and_share_the_records():
    s = schema.STATE.zeros(4, 6, 3)
    pose, P = s["pose"], s["P"]
    assert pose.shape == (4, 3) and P.shape == (4, 3, 3)
    assert np.shares_memory(pose, s) and pose.strides[0] == s.dtype.itemsize
    P[2, 1, 2] = 7.0
    assert s[2]["P"][1, 2] == 7.0


@numba.njit
def _kernel(S, L):
    pose, seq = bare(S.pose), bare(S.seq)
    xp = repeat_row(L.xp, S.shape[0])
    total = 0.0
    for r in range(S.shape[0]):
        pose[r, 1] = r
        seq[r] += 1
        xp[r, 0] += 1.0  # one record for all rows
        total += S[r].P[1, 2]
    return total


def test_kernel_reads_and_writes_fields_by_name():
    s = schema.STATE.zeros(5, 6, 3)
    local = schema.LOCAL.zeros(1, 6, 3)
    s["P"][:, 1, 2] = np.arange(5)
    assert _kernel(s, local) == 10.0
    np.testing.assert_array_equal(s["pose"][:, 1], np.arange(5))
    np.testing.assert_array_equal(s["seq"], 1)
    assert local["xp"][0, 0] == 5.0


def test_the_tables_hold_every_physical_parameter_of_the_robot_file():
    from omni_env.localization import LocalizerModel
    from omni_env.model.plant import PlantParams

    robot = default_robot()
    plant = schema.plant_table(PlantParams.from_robot(robot), 6, 3)[0]
    assert plant["metres_per_count"] == robot.wheels.metres_per_count
    assert plant["max_speed"] == robot.wheels.max_speed
    assert plant["n_sensors"] == 6 and plant["k1"].shape == (6,)
    np.testing.assert_array_equal(plant["k1"][:6], [s.k1 for s in robot.sensors])
    np.testing.assert_array_equal(plant["mount_x"][:6], robot.sensor_array()[:, 0])
    nominal = schema.nominal_table(LocalizerModel.from_robot(robot), robot, "body")[0]
    assert nominal["n_sensors"] == 6 and nominal["n_pairs"] == 3
    np.testing.assert_array_equal(nominal["pair_first"][:3], [0, 2, 4])
    np.testing.assert_allclose(nominal["mount_cos"][:6], np.cos(robot.sensor_array()[:, 2]),
                               atol=1e-15)
    assert nominal["act_scale"][2] == robot.wheels.max_speed / robot.wheels.center_dist
