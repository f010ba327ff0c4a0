"""The GP2D120 model (section III): eq. 1, 2, 4, 5, noise, quantization, fold-back, invalid range."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omni_env.model.ir_sensor import (
    FOLD_PEAK,
    IRModel,
    adc_sums,
    adc_sums_fast,
    adc_to_distance,
    distance_variance,
    quantization_variance,
    slope,
    sums_to_voltage,
    voltage,
    voltage_to_distance,
    voltage_variance,
)
from omni_env.robot import IRParams, default_robot

MODEL6 = IRModel.from_params(default_robot().sensors)
MODEL1 = IRModel.from_params(default_robot().sensors[0])
COUNT = 2.56 / 255  # [V] one ADC count


def test_from_params_packs_arrays() -> None:
    assert MODEL6.n == 6
    np.testing.assert_allclose(MODEL6.k1, 0.1881)
    np.testing.assert_allclose(MODEL6.k2, 4.6779)
    assert MODEL6.samples.dtype == np.int64 and np.all(MODEL6.samples == 10)
    assert np.all(MODEL6.adc_max == 255)
    odd = dataclasses.replace(default_robot().sensors[0], k1=0.2)
    m = IRModel.from_params([default_robot().sensors[0], odd])
    np.testing.assert_allclose(m.k1, [0.1881, 0.2])
    blind = IRModel.from_params([])  # a robot without IR sensors
    assert blind.n == 0 and blind.k1.shape == (0,)


def test_voltage_at_10cm() -> None:
    assert float(voltage(np.array([0.10]), MODEL1)[0]) == pytest.approx(1.0 / (0.1881 + 0.46779))
    # eq. 2 inverts it over the valid range
    d = np.linspace(0.07, 1.0, 50)[:, None]
    np.testing.assert_allclose(voltage_to_distance(voltage(d, MODEL1), MODEL1), d, atol=1e-12)


def test_slope_eq4_vs_finite_differences() -> None:
    d = np.linspace(0.075, 1.2, 40)[:, None]
    h = 1e-6
    fd = (voltage(d + h, MODEL1) - voltage(d - h, MODEL1)) / (2 * h)
    np.testing.assert_allclose(slope(d, MODEL1), fd, rtol=1e-6)
    assert np.all(slope(d, MODEL1) < 0)


def test_variances_eq5() -> None:
    d = np.array([[0.2], [0.5], [0.9]])
    var_v = voltage_variance(d, MODEL1)
    np.testing.assert_allclose(var_v, 3e-5 * d + 3e-5)
    m = -4.6779 / (d * 4.6779 + 0.1881) ** 2
    np.testing.assert_allclose(distance_variance(d, MODEL1), var_v / m**2)  # eq. 5
    q = quantization_variance(d, MODEL1)
    np.testing.assert_allclose(q, COUNT**2 / 120)
    np.testing.assert_allclose(distance_variance(d, MODEL1, include_quantization=True),
                               (var_v + q) / m**2)
    # invalid readings carry infinite variance
    v = distance_variance(np.array([np.nan, 0.3, np.inf, np.nan, 0.5, 0.6]), MODEL6)
    assert np.isinf(v[[0, 2, 3]]).all() and np.isfinite(v[[1, 4, 5]]).all()


@pytest.mark.parametrize("d", [0.2, 0.5, 0.9])
def test_empirical_variance_matches_eq5_plus_quantization(d: float) -> None:
    rng = np.random.default_rng(int(d * 100))
    truth = np.full((10_000, 1), d)
    sums = adc_sums(truth, MODEL1, rng)
    assert np.mean(np.isfinite(adc_to_distance(sums, MODEL1))) > 0.99
    # eq. 1 and eq. 2 without the range check: the tail beyond d_max must not be cut off
    readings = voltage_to_distance(sums_to_voltage(sums, MODEL1), MODEL1)
    expected = float(distance_variance(np.array([d]), MODEL1, include_quantization=True)[0])
    assert np.var(readings) == pytest.approx(expected, rel=0.10)
    # and the averaged voltage has the paper's var_v (plus the small quantization term)
    v = sums_to_voltage(adc_sums(truth, MODEL1, rng), MODEL1)
    var_v = float(voltage_variance(np.array([d]), MODEL1)[0] + COUNT**2 / 120)
    assert np.var(v) == pytest.approx(var_v, rel=0.10)
    assert np.mean(readings) == pytest.approx(d, abs=3 * np.sqrt(expected / 10_000) + 1e-3)


@pytest.mark.parametrize("d", [0.2, 0.5, 0.9])
def test_fast_sums_match_exact_chain_moments(d: float) -> None:
    rng = np.random.default_rng(int(d * 1000))
    truth = np.full((20_000, 1), d)
    exact = adc_sums(truth, MODEL1, rng)
    fast = adc_sums_fast(truth, MODEL1, rng)
    assert fast.dtype == np.int64
    assert np.mean(fast) == pytest.approx(np.mean(exact), abs=0.2)  # counts (of ~200-900)
    assert np.var(fast) == pytest.approx(np.var(exact), rel=0.05)
    readings = voltage_to_distance(sums_to_voltage(fast, MODEL1), MODEL1)
    expected = float(distance_variance(np.array([d]), MODEL1, include_quantization=True)[0])
    assert np.var(readings) == pytest.approx(expected, rel=0.10)
    np.testing.assert_array_equal(adc_sums_fast(truth[:5], MODEL1, None),
                                  adc_sums(truth[:5], MODEL1, None))


def test_noise_free_sum_within_one_count() -> None:
    # up to 0.97 m: from 0.9986 m the voltage rounds to 20 counts per sample, read as 1.024 m
    d = np.linspace(0.07, 0.97, 500)[:, None]
    sums = adc_sums(d, MODEL1, None)
    assert sums.dtype == np.int64
    assert np.all(sums % 10 == 0)  # all ten samples equal
    back = adc_to_distance(sums, MODEL1)
    assert np.isfinite(back).all()
    one_count = COUNT / np.abs(slope(d, MODEL1))  # [m] distance worth of one ADC count
    assert np.all(np.abs(back - d) <= one_count)
    # quantization is visible at long range: ~5 cm per count at 1 m
    assert 0.04 < float(COUNT / abs(slope(np.array([1.0]), MODEL1)[0])) < 0.06
    edge = adc_to_distance(adc_sums(np.array([[0.999], [1.0]]), MODEL1, None), MODEL1)
    assert np.isnan(edge).all()


def test_fold_back_below_d_min() -> None:
    d_min = 0.07
    eps = 1e-7
    # continuous with equal slope at d_min, peak at FOLD_PEAK, falling towards the sensor
    v_lo, v_hi = voltage(np.array([[d_min - eps], [d_min + eps]]), MODEL1)[:, 0]
    assert v_lo == pytest.approx(v_hi, abs=1e-5)
    s_lo = (voltage(np.array([[d_min - eps]]), MODEL1) - voltage(np.array([[d_min - 3 * eps]]),
                                                                 MODEL1)) / (2 * eps)
    assert float(s_lo[0, 0]) == pytest.approx(float(slope(np.array([[d_min]]), MODEL1)[0, 0]),
                                              rel=1e-3)
    near = np.linspace(0.0, d_min, 200)[:, None]
    v = voltage(near, MODEL1)[:, 0]
    peak = near[np.argmax(v), 0]
    assert peak == pytest.approx(FOLD_PEAK, abs=1e-3)
    assert np.all(np.diff(v[near[:, 0] < FOLD_PEAK]) > 0)
    # a near wall reads as farther (valid, beyond d_min); between the peak and d_min: invalid
    read = adc_to_distance(adc_sums(np.array([[0.03], [0.065], [0.01]]), MODEL1, None), MODEL1)
    assert read[0, 0] > 0.07 and np.isnan(read[1, 0]) and read[2, 0] > read[0, 0]


def test_invalid_beyond_range_and_no_hit() -> None:
    rng = np.random.default_rng(3)
    far = np.array([[np.inf], [1.5], [1.2], [3.0]])
    assert np.isnan(adc_to_distance(adc_sums(far, MODEL1, None), MODEL1)).all()
    noisy = adc_to_distance(adc_sums(np.repeat(far[[0, 1]], 500, axis=0), MODEL1, rng), MODEL1)
    assert np.isnan(noisy).all()
    assert float(voltage(np.array([np.inf]), MODEL1)[0]) == 0.0
    assert float(voltage(np.array([np.nan]), MODEL1)[0]) == 0.0  # unknown: as no wall
    assert float(voltage(np.array([-0.01]), MODEL1)[0]) == float(voltage(np.array([0.0]), MODEL1)[0])
    assert np.all(adc_sums(np.array([[np.nan]]), MODEL1, np.random.default_rng(0)) >= 0)
    assert np.all(adc_sums(np.array([[np.inf]]), MODEL1, None) == 0)


def test_samples_clipped_to_8_bits() -> None:
    loud = IRModel.from_params(IRParams(0.0, 0.0, 0.0, var_k=1.0, var_d=0.0))
    rng = np.random.default_rng(4)
    s = adc_sums(np.full((2000, 1), 0.07), loud, rng)
    assert s.min() >= 0 and s.max() <= 2550
    assert s.max() > 2000 and s.min() < 500  # the noise is large enough to clip often


def test_bad_shape() -> None:
    with pytest.raises(ValueError):
        adc_sums(np.zeros((3, 5)), MODEL6, None)


def test_same_generator_same_readings() -> None:
    d = np.full((4, 6), 0.4)
    a = adc_sums(d, MODEL6, np.random.default_rng(9))
    b = adc_sums(d, MODEL6, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)


def test_sensor_figures_command(tmp_path) -> None:
    from scripts.sensor_figures import FIGURES, main

    assert main(["-o", str(tmp_path), "--periods", "16", "--dpi", "40"]) == 0
    for name in FIGURES:
        assert (tmp_path / name).stat().st_size > 1000


def test_sums_from_given_normals_equal_the_drawn_ones() -> None:
    truth = np.tile([0.1, 0.2, 0.35, 0.5, 0.8, np.inf], (50, 1))
    z = np.random.default_rng(9).standard_normal(truth.shape + (10,))
    np.testing.assert_array_equal(adc_sums(truth, MODEL6, None, normals=z),
                                  adc_sums(truth, MODEL6, np.random.default_rng(9)))
    z1 = np.random.default_rng(9).standard_normal(truth.shape)
    np.testing.assert_array_equal(adc_sums_fast(truth, MODEL6, None, normals=z1),
                                  adc_sums_fast(truth, MODEL6, np.random.default_rng(9)))
    np.testing.assert_array_equal(adc_sums(truth, MODEL6, None, normals=0.0 * z),
                                  adc_sums(truth, MODEL6, None))  # zero noise = noise-free
    keep = z.copy()
    adc_sums(truth, MODEL6, None, normals=z)
    np.testing.assert_array_equal(z, keep)  # the caller's normals are not modified
    with pytest.raises(ValueError):
        adc_sums(truth, MODEL6, np.random.default_rng(0), normals=z)
    with pytest.raises(ValueError):
        adc_sums(truth, MODEL6, None, normals=z[..., :5])
    with pytest.raises(ValueError):
        adc_sums_fast(truth, MODEL6, None, normals=z)
