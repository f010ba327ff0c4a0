"""Fusion of pair estimates (eq. 11)."""

import math

import numpy as np
import pytest

from omni_env.model.fusion import fuse

INF = np.inf
NAN = np.nan


def test_hand_computed_weights():
    z = np.array([[1.0, NAN, 0.10], [1.1, 2.0, 0.20], [NAN, 2.3, NAN]])
    var = np.array([[1e-4, INF, 1e-3], [4e-4, 1e-4, 3e-3], [INF, 2e-4, INF]])
    p, v = fuse(z, var, theta_ref=0.0)
    # x: (1.0/1e-4 + 1.1/4e-4) / (1e4 + 2500) = 12750 / 12500 = 1.02, var = 1/12500 = 8e-5
    # y: (2.0/1e-4 + 2.3/2e-4) / (1e4 + 5e3) = 31500 / 15000 = 2.1, var = 1/15000
    # theta: (0.1/1e-3 + 0.2/3e-3) / (1000 + 333.33) = 166.667 / 1333.33 = 0.125, var = 7.5e-4
    np.testing.assert_allclose(p, [1.02, 2.1, 0.125], rtol=1e-12)
    np.testing.assert_allclose(v, [8e-5, 1 / 15000, 7.5e-4], rtol=1e-12)


def test_all_rejected():
    z = np.full((3, 3), NAN)
    p, v = fuse(z, np.full((3, 3), INF), theta_ref=1.0)
    assert np.all(np.isnan(p)) and np.all(v == INF)


def test_one_valid_passes_through_exactly():
    z = np.full((3, 3), NAN)
    var = np.full((3, 3), INF)
    z[1] = [0.4, NAN, -2.9]
    var[1] = [2e-5, INF, 3e-4]
    p, v = fuse(z, var, theta_ref=3.0)
    np.testing.assert_allclose([p[0], v[0]], [0.4, 2e-5], rtol=1e-15)
    assert np.isnan(p[1]) and v[1] == INF
    np.testing.assert_allclose(p[2], -2.9, atol=1e-15)
    np.testing.assert_allclose(v[2], 3e-4, rtol=1e-15)


@pytest.mark.parametrize("ref", [math.pi - 0.02, -math.pi + 0.02, math.pi])
def test_wrap_around_near_pi(ref):
    z = np.array([[NAN, NAN, math.pi - 0.01], [NAN, NAN, -math.pi + 0.03]])
    var = np.array([[INF, INF, 1e-4], [INF, INF, 1e-4]])
    p, v = fuse(z, var, theta_ref=ref)
    # the two are 0.04 rad apart across the cut; their mean is pi + 0.01 -> -pi + 0.01, not 0
    np.testing.assert_allclose(p[2], -math.pi + 0.01, atol=1e-12)
    np.testing.assert_allclose(v[2], 5e-5, rtol=1e-12)


def test_batched_leading_dims():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(4, 2, 3, 3))
    var = rng.uniform(0.1, 1.0, size=z.shape)
    var[rng.random(z.shape) < 0.3] = INF
    ref = rng.uniform(-3, 3, (4, 2))
    p, v = fuse(z, var, ref)
    for idx in np.ndindex(4, 2):
        pi, vi = fuse(z[idx], var[idx], ref[idx])
        np.testing.assert_array_equal(p[idx], pi)
        np.testing.assert_array_equal(v[idx], vi)


def test_bad_input():
    with pytest.raises(ValueError, match="positive"):
        fuse(np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="n_pairs, 3"):
        fuse(np.zeros(3), np.ones(3))


def test_fused_covariance_by_hand():
    from omni_env.model.fusion import fused_covariance

    # pair A: y (var 1e-4) and theta (var 1e-3), cross 2e-4; pair B: y (var 4e-4) only
    C = np.zeros((2, 3, 3))
    C[0] = [[INF, 0, 0], [0, 1e-4, 2e-4], [0, 2e-4, 1e-3]]
    C[1] = [[INF, 0, 0], [0, 4e-4, 0], [0, 0, INF]]
    F = fused_covariance(C)
    # eq. 11 weights for y: A 1e4 / 1.25e4 = 0.8, B 0.2; for theta: A alone, 1
    # cov(y, theta) = 0.8 * 1 * 2e-4 = 1.6e-4; var y = 1 / 12500 = 8e-5; var theta = 1e-3
    np.testing.assert_allclose(F[1:, 1:], [[8e-5, 1.6e-4], [1.6e-4, 1e-3]], rtol=1e-12)
    assert F[0, 0] == INF and np.all(F[0, 1:] == 0) and np.all(F[1:, 0] == 0)
    # the diagonal is fuse()'s variance
    z = np.array([[NAN, 1.0, 0.1], [NAN, 1.1, NAN]])
    _, v = fuse(z, np.diagonal(C, axis1=-2, axis2=-1))
    np.testing.assert_allclose(np.diag(F), v, rtol=1e-12)
    # no pair at all: inf diagonal, zero elsewhere
    G = fused_covariance(np.broadcast_to(np.diag([INF, INF, INF]), (3, 3, 3)))
    assert np.all(np.diag(G) == INF) and np.all(G[~np.eye(3, dtype=bool)] == 0)
