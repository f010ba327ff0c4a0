"""IR calibration (section III): eq. 1, the eq. 2 line fit, the variance fit, the snippet, the
sweep and calibrate-ir commands."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import ROOT

from omni_env.calibration import (
    SweepData,
    calibrate_ir,
    fit_inverse_voltage,
    fit_voltage_variance,
    noise_snippet,
    patch_robot_xml,
    quantization_variance,
    read_sweep_csv,
    simulate_sweep,
    sweep_statistics,
    voltage_from_sums,
    write_sweep_csv,
)
from omni_env.model import ir_sensor
from omni_env.robot import IRParams, default_robot

K1, K2, VAR_K, VAR_D = 0.1881, 4.6779, 3e-5, 3e-5
DISTANCES = np.arange(7, 101) / 100.0  # 7 .. 100 cm every cm


@pytest.fixture(scope="module")
def sweep() -> SweepData:
    """The paper's protocol on the simulated sensors: 256 periods per distance, 7-100 cm."""
    return simulate_sweep(default_robot().sensors, DISTANCES, 256, np.random.default_rng(2026))


def test_eq1_voltage_by_hand():
    # 10 samples of 100 counts: v = 2.56 * 1000 / (10 * 255) = 1.00392... V
    assert voltage_from_sums(1000, 10, 2.56, 8) == pytest.approx(2.56 * 1000 / 2550, rel=1e-15)
    assert voltage_from_sums(2550, 10) == pytest.approx(2.56)  # full scale = Vref
    assert voltage_from_sums(0, 10) == 0.0
    # 10-bit ADC, 4 samples: 2.56 * 2046 / (4 * 1023) = 1.28 V
    assert voltage_from_sums(2046, 4, 2.56, 10) == pytest.approx(1.28, rel=1e-15)
    # the same numbers as the simulator's eq. 1
    model = ir_sensor.IRModel.from_params(default_robot().sensors)
    sums = np.array([[0, 1, 500, 1234, 2000, 2550]])
    np.testing.assert_allclose(voltage_from_sums(sums, 10), ir_sensor.sums_to_voltage(sums, model),
                               rtol=1e-15)
    with pytest.raises(ValueError):
        voltage_from_sums(100, 0)


def test_sweep_statistics_by_hand():
    d = np.array([0.2, 0.1, 0.2, 0.1, 0.2])
    v = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    s = sweep_statistics(d, v)
    np.testing.assert_allclose(s.distance, [0.1, 0.2])
    np.testing.assert_array_equal(s.count, [2, 3])
    np.testing.assert_allclose(s.v_mean, [3.0, 3.0])
    np.testing.assert_allclose(s.v_var, [2.0, 4.0])  # unbiased: (1 + 1) / 1, (4 + 0 + 4) / 2
    np.testing.assert_allclose(s.inv_v, [1 / 3, 1 / 3])


@pytest.mark.parametrize("weighted", [True, False])
def test_line_and_variance_fits_exact_on_model_data(weighted):
    """Noise-free model statistics give back the model's constants exactly (both weightings)."""
    d = np.linspace(0.07, 1.0, 12)
    v = 1.0 / (K2 * d + K1)  # eq. 2 inverted
    var = VAR_D * d + VAR_K
    from omni_env.calibration import SweepStats

    s = SweepStats(d, np.full(d.size, 256), v, var)
    line = fit_inverse_voltage(s, weighted)
    assert line.k1 == pytest.approx(K1, rel=1e-10) and line.k2 == pytest.approx(K2, rel=1e-10)
    assert line.rms < 1e-12 and line.distance_rms < 1e-12
    vf = fit_voltage_variance(s, weighted)
    assert vf.var_k == pytest.approx(VAR_K, rel=1e-9) and vf.var_d == pytest.approx(VAR_D, rel=1e-9)
    # a quantization variance is removed before the fit
    q = 1e-6
    vq = fit_voltage_variance(SweepStats(d, s.count, v, var + q), weighted, quantization=q)
    assert vq.var_k == pytest.approx(VAR_K, rel=1e-9) and vq.quantization == q


def test_line_fit_is_eq2_least_squares():
    """The unweighted fit is the ordinary least-squares line of 1/v against d (numpy polyfit)."""
    rng = np.random.default_rng(0)
    d = np.linspace(0.07, 1.0, 30)
    v = 1.0 / (K2 * d + K1) * (1 + 0.01 * rng.standard_normal(d.size))
    from omni_env.calibration import SweepStats

    fit = fit_inverse_voltage(SweepStats(d, np.full(d.size, 5), v, np.full(d.size, 1e-5)), False)
    k2, k1 = np.polyfit(d, 1.0 / v, 1)
    assert fit.k1 == pytest.approx(k1, rel=1e-12) and fit.k2 == pytest.approx(k2, rel=1e-12)
    np.testing.assert_allclose(fit.residuals, 1.0 / v - (k1 + k2 * d), atol=1e-12)
    np.testing.assert_allclose(fit.distance_residuals, (1 / v - k1) / k2 - d, atol=1e-12)  # eq. 2


def test_quantization_variance_is_the_sensor_models():
    q = 2.56 / 255
    assert quantization_variance(2.56, 8, 10) == pytest.approx(q * q / 120, rel=1e-12)


def test_simulated_sweep_recovers_the_model(sweep):
    """Section III on the simulator: k1, k2 within 1 % for every sensor; var_k, var_d within 15 %
    (pooled over the six sensors; one sensor alone scatters ~5 % in var_d)."""
    assert len(sweep) == len(DISTANCES) * 256 * 6
    for k in range(6):
        c = calibrate_ir(sweep, k)
        assert c.k1 == pytest.approx(K1, rel=0.01), k
        assert c.k2 == pytest.approx(K2, rel=0.01), k
        assert c.var_k == pytest.approx(VAR_K, rel=0.30), k
        assert c.var_d == pytest.approx(VAR_D, rel=0.30), k
        assert c.line.distance_rms < 0.005  # [m]
    pooled = calibrate_ir(sweep, None)
    assert pooled.k1 == pytest.approx(K1, rel=0.01) and pooled.k2 == pytest.approx(K2, rel=0.01)
    assert pooled.var_k == pytest.approx(VAR_K, rel=0.15)
    assert pooled.var_d == pytest.approx(VAR_D, rel=0.15)
    # the reported uncertainties are honest: the truth lies within 4 standard deviations
    assert abs(pooled.k1 - K1) < 4 * pooled.line.k1_std
    assert abs(pooled.k2 - K2) < 4 * pooled.line.k2_std
    assert abs(pooled.var_d - VAR_D) < 4 * pooled.variance.var_d_std


def test_calibration_follows_other_constants():
    """A sensor with other constants (a different unit) is recovered as itself."""
    s = IRParams(0.0, 0.0, 0.0, k1=0.25, k2=5.2, var_k=2e-5, var_d=5e-5)
    data = simulate_sweep([s], DISTANCES, 256, np.random.default_rng(7))
    c = calibrate_ir(data, 0)
    assert c.k1 == pytest.approx(0.25, rel=0.01) and c.k2 == pytest.approx(5.2, rel=0.01)
    assert c.var_k == pytest.approx(2e-5, rel=0.15) and c.var_d == pytest.approx(5e-5, rel=0.15)
    assert c.apply(s) == IRParams(0.0, 0.0, 0.0, k1=c.k1, k2=c.k2, var_k=c.var_k, var_d=c.var_d)


def test_snippet_is_xml_with_simtwo_names(sweep):
    c = calibrate_ir(sweep, 0)
    el = ET.fromstring(noise_snippet(c))
    assert el.tag == "IRSharp"
    noise = el.find("noise").attrib
    assert float(noise["offset"]) == pytest.approx(c.k1, rel=1e-5)
    assert float(noise["gain"]) == pytest.approx(c.k2, rel=1e-5)
    assert float(noise["var_k"]) == pytest.approx(c.var_k, rel=1e-5)
    assert float(noise["var_d"]) == pytest.approx(c.var_d, rel=1e-5)


def test_snippet_round_trips_through_load_robot(sweep, tmp_path):
    from omni_env.robot_xml import load_robot

    src = ROOT / "worlds" / "robots" / "omni3.xml"
    fits = {k: calibrate_ir(sweep, k) for k in range(6)}
    path = tmp_path / "omni3_calibrated.xml"
    path.write_text(patch_robot_xml(src.read_text(), fits))
    before, after = load_robot(src), load_robot(path)
    for k, (a, b) in enumerate(zip(before.sensors, after.sensors)):
        c = fits[k]
        assert (b.k1, b.k2, b.var_k, b.var_d) == pytest.approx((c.k1, c.k2, c.var_k, c.var_d),
                                                               rel=1e-5)
        assert (b.x, b.y, b.angle, b.samples, b.d_min) == (a.x, a.y, a.angle, a.samples, a.d_min)
    assert after.wheels == before.wheels
    # one fit for every sensor (key None), and a sensor without <noise> gets one
    text = src.read_text()
    first = text.index("<noise")
    stripped = text[:first] + text[text.index("/>", first) + 2:]
    path.write_text(patch_robot_xml(stripped, {None: fits[3]}))
    for b in load_robot(path).sensors:
        assert b.k2 == pytest.approx(fits[3].k2, rel=1e-5)


def test_sweep_csv_round_trip_and_errors(tmp_path, sweep):
    part = sweep.select(1)
    p = tmp_path / "sweep.csv"
    write_sweep_csv(part, p)
    back = read_sweep_csv(p)
    for k in ("distance", "sensor", "adc_sum", "samples"):
        np.testing.assert_array_equal(getattr(back, k), getattr(part, k))
    (tmp_path / "nosamples.csv").write_text("sensor,distance_m,adc_sum,comment\n0,0.1,1500,x\n")
    d = read_sweep_csv(tmp_path / "nosamples.csv", default_samples=8)
    assert d.samples.tolist() == [8] and d.distance.tolist() == [0.1]
    (tmp_path / "bad.csv").write_text("distance_m,sensor\n0.1,0\n")
    with pytest.raises(ValueError, match="adc_sum"):
        read_sweep_csv(tmp_path / "bad.csv")
    (tmp_path / "bad2.csv").write_text("distance_m,sensor,adc_sum\n0.1,0,12\n0.2,zero,13\n")
    with pytest.raises(ValueError, match=r"bad2.csv:3"):
        read_sweep_csv(tmp_path / "bad2.csv")


def test_calibration_sweep_and_calibrate_ir_commands(tmp_path):
    from scripts import calibrate_ir as cal_cmd
    from scripts import calibration_sweep

    csv_path = tmp_path / "sweep.csv"
    log_path = tmp_path / "sweep.omnilog"
    assert calibration_sweep.main(["-o", str(csv_path), "--step-cm", "3", "--periods", "64",
                                   "--sensors", "0", "3", "--log", str(log_path)]) == 0
    data = read_sweep_csv(csv_path)
    n_dist = len(np.arange(7, 101, 3))
    assert len(data) == n_dist * 64 * 2 and data.sensors == [0, 3]
    assert data.distance.min() == pytest.approx(0.07) and data.distance.max() == pytest.approx(1.0)
    out = tmp_path / "cal"
    robot = ROOT / "worlds" / "robots" / "omni3.xml"
    assert cal_cmd.main([str(csv_path), "-o", str(out), "--robot", str(robot)]) == 0
    for name in ("fig09_voltage", "fig10_inverse_voltage", "fig11_voltage_variance",
                 "fig12_voltage_derivative", "fig13_distance_variance"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    summary = json.loads((out / "ir_calibration.json").read_text())
    pooled = next(f for f in summary["fits"] if f["sensor"] is None)
    assert pooled["k1"] == pytest.approx(K1, rel=0.02)
    assert pooled["k2"] == pytest.approx(K2, rel=0.02)
    ET.fromstring((out / "ir_noise.xml").read_text())
    assert (out / "ir_noise_sensor3.xml").exists() and (out / "omni3_calibrated.xml").exists()
    # the sweep log gives the same readings as the CSV
    out2 = tmp_path / "cal_log"
    assert cal_cmd.main([str(log_path), "-o", str(out2), "--no-plots"]) == 0
    again = json.loads((out2 / "ir_calibration.json").read_text())
    assert again["fits"] == summary["fits"]
    assert cal_cmd.main([str(tmp_path / "missing.csv"), "-o", str(out2)]) == 2


def test_guided_sweep_on_a_plant(tmp_path):
    """The hardware flow on the simulator as the plant: a wall 30 cm in front of pair 0."""
    from omni_env.sim_plant import SimPlant
    from omni_env.world_xml import load_world
    from scripts.calibration_sweep import run_guided

    world = tmp_path / "wall.xml"
    world.write_text(
        '<scene name="wall"><obstacles>'
        '<cuboid><size x="0.02" y="2.0" z="0.15"/><pos x="1.01" y="0.0" z="0.075"/></cuboid>'
        '<cuboid><size x="0.02" y="2.0" z="0.15"/><pos x="-0.01" y="0.0" z="0.075"/></cuboid>'
        '</obstacles><robot><pos x="0.62" y="0.0"/><rot_deg z="0"/></robot>'
        '<goal x="0.3" y="0.0"/></scene>'
    )  # sensor 0 sits at x = 0.08 in the robot frame: the wall face at x = 1.0 is 0.30 m away
    w = load_world(world)
    plant = SimPlant(w, np.random.default_rng(5))
    answers = iter(["", "s", "q"])
    said: list[str] = []
    out = tmp_path / "guided.csv"
    data = run_guided(plant, w.robot, np.array([0.30, 0.40, 0.50]), 128, [0, 1], out,
                      ask=lambda _prompt: next(answers), say=said.append)
    assert len(data) == 128 * 2 and np.all(data.distance == 0.30)
    assert len(read_sweep_csv(out)) == len(data)
    model = ir_sensor.IRModel.from_params(w.robot.sensors[0])
    v = voltage_from_sums(data.adc_sum, data.samples)
    assert v.mean() == pytest.approx(ir_sensor.voltage(np.array([0.30]), model)[0], rel=0.01)
    assert "30.0 cm" in said[0]


def test_guided_sweep_command_on_the_robot_emulator(tmp_path, monkeypatch):
    """``calibration-sweep --port``: the real serial plant against the firmware emulator on a
    pseudo-terminal (wall 30 cm in front of pair 0); Enter measures, q stops."""
    import threading

    from omni_env.world_xml import load_world
    from scripts import calibration_sweep
    from scripts.robot_emulator import make_emulator

    world = tmp_path / "wall.xml"
    world.write_text(
        '<scene name="wall"><obstacles>'
        '<cuboid><size x="0.02" y="2.0" z="0.15"/><pos x="1.01" y="0.0" z="0.075"/></cuboid>'
        '<cuboid><size x="0.02" y="2.0" z="0.15"/><pos x="-0.01" y="0.0" z="0.075"/></cuboid>'
        '</obstacles><robot><pos x="0.62" y="0.0"/><rot_deg z="0"/></robot>'
        '<goal x="0.3" y="0.0"/></scene>'
    )
    emu = make_emulator(load_world(world), seed=3)
    thread = threading.Thread(target=emu.run, kwargs={"duration": 30.0}, daemon=True)
    thread.start()
    answers = iter(["", "q"])
    monkeypatch.setattr("builtins.input", lambda _prompt="": next(answers))
    out = tmp_path / "hw.csv"
    try:
        rc = calibration_sweep.main(["--port", emu.device, "--d-min-cm", "30", "--d-max-cm", "40",
                                     "--step-cm", "10", "--periods", "25", "--sensors", "0", "1",
                                     "-o", str(out), "--log", str(tmp_path / "hw.omnilog")])
    finally:
        emu.stop()
        thread.join(5)
        emu.close()
    assert rc == 0
    data = read_sweep_csv(out)
    assert len(data) == 25 * 2 and np.all(data.distance == 0.30)
    model = ir_sensor.IRModel.from_params(default_robot().sensors[0])
    v = voltage_from_sums(data.adc_sum, data.samples)
    assert v.mean() == pytest.approx(ir_sensor.voltage(np.array([0.30]), model)[0], rel=0.02)
    from omni_env.recorder import load_log

    log = load_log(tmp_path / "hw.omnilog")
    assert len(log) == 25  # the settle frames are not logged
    np.testing.assert_array_equal(log.ir_adc[:, :2].reshape(-1), data.adc_sum)
