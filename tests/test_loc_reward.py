"""The ``loc`` reward term: the EKF's true position error, linear up to ``loc_scale``, capped.

Checked against hand values on the model tier (``model.task``), and in the vector env against
its formula written here on the info's ``pose_estimate`` and ``true_pose`` (no code shared with
the engine's ``task_row``); the engine-vs-reference equality of the row itself is in
``tests/test_core.py`` (``test_task_row_equals_batched``, the component-path tests).
"""

from __future__ import annotations

import numpy as np
import pytest

import omni_env  # noqa: F401  (registers the ids)
from omni_env.model import task as tk
from tests.test_clearance import vector_steps


def test_loc_term_is_last_and_off_by_default():
    assert tk.TERMS[-1] == "loc" and tk.TERMS[-2] == "clear"
    p = tk.TaskParams()
    assert p.w_loc == 0.0 and p.loc_scale == 0.02
    terms, reward = tk.reward_terms(np.zeros(2), np.zeros(2, bool), np.zeros(2, bool), p,
                                    estimate_xy=np.array([[0.0, 0.0], [1.0, 1.0]]),
                                    true_xy=np.zeros((2, 2)))
    np.testing.assert_array_equal(terms["loc"], [0.0, 0.0])  # weight 0: not computed
    np.testing.assert_array_equal(reward, terms["time"])


def test_localization_penalty_by_hand():
    """min(|e - t| / scale, 1) with scale 2 cm: 1 cm is half, 2 cm and beyond the cap of 1;
    a NaN position (no ground truth) gives nothing, an infinite error the cap."""
    est = np.array([[0.01, 0.0], [0.0, 0.0], [0.006, 0.008], [0.02, 0.0], [0.3, -0.4],
                    [1.0, 1.0], [np.inf, 0.0]])
    true = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0],
                     [np.nan, np.nan], [0.0, 0.0]])
    np.testing.assert_allclose(tk.localization_penalty(est, true, 0.02),
                               [0.5, 0.0, 0.5, 1.0, 1.0, 0.0, 1.0], rtol=1e-15, atol=0)
    assert tk.localization_penalty(None, true, 0.02) == 0.0
    assert tk.localization_penalty(est, None, 0.02) == 0.0


def test_loc_term_weighted_by_hand():
    """w_loc -0.5, loc_scale 2 cm: an error of 1 cm costs -0.25, of 5 cm the capped -0.5; a
    (..., 3) pose works as the position (its angle ignored)."""
    p = tk.TaskParams(w_loc=-0.5, loc_scale=0.02)
    est = np.array([[1.01, 2.0, 0.3], [1.0, 2.05, -3.0], [1.0, 2.0, 1.0]])
    true = np.array([[1.0, 2.0, 0.0], [1.0, 2.0, 0.0], [1.0, 2.0, 0.0]])
    terms, reward = tk.reward_terms(np.zeros(3), np.zeros(3, bool), np.zeros(3, bool), p,
                                    estimate_xy=est, true_xy=true)
    np.testing.assert_allclose(terms["loc"], [-0.25, -0.5, 0.0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(reward, terms["time"] + terms["loc"], rtol=0, atol=1e-15)
    # without the positions (a caller that passes none): no term
    terms, _ = tk.reward_terms(np.zeros(3), np.zeros(3, bool), np.zeros(3, bool), p)
    np.testing.assert_array_equal(terms["loc"], 0.0)


@pytest.mark.parametrize("scale", [0.0, -0.01, float("nan")])
def test_loc_scale_must_be_positive(scale):
    with pytest.raises(ValueError, match="loc_scale must be > 0"):
        tk.TaskParams(loc_scale=scale)


def test_loc_term_in_the_vector_env():
    """Weight 0 (the default) leaves every reward as it was (the same numbers with another
    scale, the term reported as 0); a weight adds exactly w_loc * min(|x - pose| / scale, 1)
    of the info's estimate and true pose and changes nothing else (the same motion)."""
    def run(task):
        return vector_steps(task, "realistic", ("pose_estimate", "true_pose"))

    base = run(tk.TaskParams())
    other_scale = run(tk.TaskParams(loc_scale=0.002))
    weighted = run(tk.TaskParams(w_loc=-0.2, loc_scale=0.002))
    capped = within = 0
    for (o0, r0, t0, tr0, x0, p0, k0), (_, r1, *_, k1), (o2, r2, t2, tr2, x2, p2, k2) in zip(
            base, other_scale, weighted):
        np.testing.assert_array_equal(r0, r1)
        assert np.all(k0["loc"] == 0.0) and np.all(k1["loc"] == 0.0)
        np.testing.assert_array_equal(o0, o2)
        np.testing.assert_array_equal(x0, x2)
        np.testing.assert_array_equal(p0, p2)
        np.testing.assert_array_equal(t0 | tr0, t2 | tr2)
        started = k0["time"] != 0.0  # an env that reset this step has reward 0
        err = np.sqrt((x0[:, 0] - p0[:, 0]) ** 2 + (x0[:, 1] - p0[:, 1]) ** 2)
        want = np.where(started, -0.2 * np.minimum(err / 0.002, 1.0), 0.0)
        np.testing.assert_allclose(k2["loc"], want, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(r2, r0 + k2["loc"], rtol=0, atol=1e-12)
        capped += int(np.sum(started & (err >= 0.002)))
        within += int(np.sum(started & (err < 0.002)))
    assert capped > 0 and within > 0  # both branches of the term were seen
