"""UAV prediction model (paper eq. 13–15) and landing cost (eq. 17–18)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.pipeline import landing_cost, uav_model


def test_model_matrices_are_the_kronecker_products_of_eq_14_15():
    d, e = uav_model.model_matrices(0.01)
    assert d.shape == (12, 12) and e.shape == (12, 4)
    a = np.array([[1, 0.01, 0.00005], [0, 1, 0.01], [0, 0, 1]])
    b = np.array([0.01**3 / 6, 0.01**2 / 2, 0.01])
    for i in range(4):
        np.testing.assert_allclose(d[3 * i: 3 * i + 3, 3 * i: 3 * i + 3], a)
        np.testing.assert_allclose(e[3 * i: 3 * i + 3, i], b)
    off = d.copy()
    for i in range(4):
        off[3 * i: 3 * i + 3, 3 * i: 3 * i + 3] = 0
    assert not off.any()


def test_constant_jerk_integrates_exactly():
    # With jerk j from rest: p = j t³/6, v = j t²/2, a = j t (the discretisation is exact for constant jerk).
    states = uav_model.simulate(np.zeros(12), np.full((40, 4), 2.0), 0.01, 100)
    t = 1.0
    np.testing.assert_allclose(states[-1, 0:3], [2 * t**3 / 6, 2 * t**2 / 2, 2 * t], rtol=1e-12)


@pytest.mark.parametrize("mp, mc", [(100, 40), (10, 10), (7, 1), (50, 13)])
def test_lifted_prediction_equals_the_recursion_with_inputs_held_after_mc(mp, mc):
    rng = np.random.default_rng(mp * 100 + mc)
    lifted = uav_model.lifted_axis(0.01, mp, mc)
    x0 = rng.normal(size=12)
    u = rng.normal(size=(mc, 4)) * 5
    states = uav_model.simulate(x0, u, 0.01, mp)
    for axis in range(4):
        x = lifted.predict(x0[uav_model.axis_slice(axis)], u[:, axis])
        np.testing.assert_allclose(x[:mp], states[1:, 3 * axis], atol=1e-12)
        np.testing.assert_allclose(x[mp: 2 * mp], states[1:, 3 * axis + 1], atol=1e-12)
        np.testing.assert_allclose(x[2 * mp:], states[1:, 3 * axis + 2], atol=1e-12)


def test_expand_inputs_holds_the_last_input():
    u = np.arange(8.0).reshape(4, 2)
    out = uav_model.expand_inputs(u, 7)
    assert out.shape == (7, 2)
    np.testing.assert_array_equal(out[3:], np.repeat(u[-1:], 4, axis=0))


def test_lifted_rejects_bad_horizons():
    with pytest.raises(ValueError):
        uav_model.lifted_axis(0.01, 10, 11)


def _paper_f(h: float, hd: float = 1.1) -> float:
    """Eq. 18 typed literally, double negatives included."""
    if h >= 0.16:
        return (1.0 + math.exp(-(h - hd) / -0.15)) ** -1
    return (1.0 + math.exp((h - 0.1) / -0.01)) ** -1


def test_landing_weight_is_eq_18_literally():
    heights = np.concatenate([np.linspace(-0.2, 3.0, 321), [0.16, 0.1599999, 0.1, 1.1]])
    expected = np.array([_paper_f(h) for h in heights])
    np.testing.assert_allclose(landing_cost.landing_weight(heights), expected, rtol=1e-12, atol=1e-300)
    f, _ = landing_cost.landing_weight_and_slope(heights)
    np.testing.assert_allclose(f, expected, rtol=1e-12, atol=1e-300)
    # Shape: ~1 in the barrier, 1/2 at h_d and at 0.1 m, ~0 far above and on the deck.
    assert landing_cost.landing_weight(1.1) == pytest.approx(0.5)
    assert landing_cost.landing_weight(0.1) == pytest.approx(0.5)
    assert landing_cost.landing_weight(0.6) > 0.95 and landing_cost.landing_weight(3.0) < 1e-5
    assert landing_cost.landing_weight(0.0) < 1e-4
    # No overflow for extreme heights.
    assert np.all(np.isfinite(landing_cost.landing_weight(np.array([-1e6, 1e6]))))


def test_landing_weight_slope_matches_finite_differences():
    h = np.array([-0.05, 0.05, 0.09, 0.12, 0.15, 0.2, 0.7, 1.0, 1.1, 1.3, 2.0])
    _, slope = landing_cost.landing_weight_and_slope(h)
    eps = 1e-7
    num = (landing_cost.landing_weight(h + eps) - landing_cost.landing_weight(h - eps)) / (2 * eps)
    np.testing.assert_allclose(slope, num, rtol=1e-5, atol=1e-8)


def test_g_and_j2():
    h = np.array([0.5, 2.0])
    roll = np.array([0.1, 0.2])
    pitch = np.array([-0.2, 0.0])
    g = landing_cost.landing_cost_g(h, roll, pitch)
    np.testing.assert_allclose(g, [_paper_f(0.5) * 0.05, _paper_f(2.0) * 0.04])
    assert landing_cost.landing_cost_j2(h, roll, pitch, alpha_landing=1200.0) == pytest.approx(1200.0 * g.sum())
