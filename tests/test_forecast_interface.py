"""The forecaster interface (INTERFACES.md) for every model, and the AR(p) / persistence baselines."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import loads_config
from companion.messages import DeckForecast, DeckObservation
from companion.pipeline.ar_forecast import ar_stable
from companion.pipeline.forecaster import DeckForecaster, SampleBuffer, make_forecaster
from companion.schema.forecast import ForecastConfig
from sitl.sea import camera_observations, paper_harsh

MODELS = ("fft_kalman", "ar", "auto", "persistence")


def feed(f, obs, until_s=None):
    for t, r, p in zip(obs.t_s, obs.roll_rad, obs.pitch_rad):
        if until_s is not None and t > until_s:
            break
        f.update(DeckObservation(float(t), float(r), float(p)))


@pytest.fixture(scope="module")
def harsh_obs():
    return camera_observations(paper_harsh(0), 30.0, seed=1)


@pytest.mark.parametrize("model", MODELS)
def test_interface_shape_and_finiteness(model, harsh_obs):
    cfg = ForecastConfig(horizon_s=1.0, step_s=0.01)
    f = make_forecaster(cfg, model)
    assert isinstance(f, DeckForecaster)
    assert f.model_name == model
    # before any observation: a finite forecast, not ready
    fc = f.forecast(0.0)
    assert isinstance(fc, DeckForecast) and len(fc.roll_rad) == 101 and not fc.ready
    assert np.all(np.isfinite(fc.roll_rad)) and np.all(np.isfinite(fc.roll_var_rad2)) and np.all(fc.roll_var_rad2 > 0)
    feed(f, harsh_obs)
    t_last = float(harsh_obs.t_s[-1])
    for t0 in (t_last, t_last + 0.37):  # later than the last observation: extrapolate
        fc = f.forecast(t0)
        assert fc.t0_s == t0 and fc.step_s == 0.01 and len(fc.roll_rad) == len(fc.pitch_rad) == 101
        assert np.allclose(fc.t_s, t0 + 0.01 * np.arange(101))
        for arr in (fc.roll_rad, fc.pitch_rad, fc.roll_var_rad2, fc.pitch_var_rad2, fc.tilt_rad):
            assert np.all(np.isfinite(arr))
        assert np.all(fc.roll_var_rad2 >= 0) and np.all(fc.pitch_var_rad2 >= 0)
        assert fc.ready == f.ready
    assert (f.ready_since_s is None) == (not f.ready)


def test_horizon_and_step_from_config():
    f = make_forecaster(ForecastConfig(horizon_s=2.0, step_s=0.05))
    assert len(f.forecast(1.0).roll_rad) == 41


def test_config_rules():
    assert ForecastConfig().validate() == []
    keys = {k for k, _ in ForecastConfig(ready_holdback_s=0.4, min_window_s=0.3, auto_switch_ratio=1.5,
                                         ar_order=500).validate()}
    assert keys == {"ready_holdback_s", "min_window_s", "auto_switch_ratio", "ar_order"}


def test_model_by_config_and_unknown_model():
    cfg = loads_config("version: 1\nforecast:\n  model: ar\n").forecast
    assert make_forecaster(cfg).model_name == "ar"
    with pytest.raises(ValueError, match="unknown forecast model"):
        make_forecaster(ForecastConfig(), "prophet")


def test_missing_and_out_of_order_observations_are_handled():
    f = make_forecaster(ForecastConfig())
    f.update(DeckObservation(1.0, 0.1, 0.0))
    f.update(DeckObservation(1.03, math.nan, math.nan))
    f.update(DeckObservation(0.5, 0.3, 0.3))  # older than the last one: ignored
    assert f.n_updates == 2 and f.n_missing == 1
    assert np.all(np.isfinite(f.forecast(1.1).roll_rad))


def test_fft_kalman_forecast_accuracy_on_the_harsh_sea(harsh_obs):
    sea = paper_harsh(0)
    f = make_forecaster(ForecastConfig(model="fft_kalman"))
    feed(f, harsh_obs, until_s=28.0)
    t0 = f.t_last
    fc = f.forecast(t0)
    truth = sea.sample(fc.t_s)
    std = np.std(sea.roll.sample(np.linspace(0, 600, 6000)))
    assert np.sqrt(np.mean((fc.roll_rad - truth.roll_rad) ** 2)) / std < 0.1
    assert np.sqrt(np.mean((fc.pitch_rad - truth.pitch_rad) ** 2)) / std < 0.1


def test_ar_forecasts_a_sinusoid_and_persistence_holds_the_last_value():
    t = np.arange(0, 40, 1 / 30)
    y = 0.2 * np.sin(2 * np.pi * 0.15 * t)
    ar = make_forecaster(ForecastConfig(), "ar")
    per = make_forecaster(ForecastConfig(), "persistence")
    for tk, yk in zip(t, y):
        ar.update(DeckObservation(float(tk), float(yk), float(-yk)))
        per.update(DeckObservation(float(tk), float(yk), float(-yk)))
    fc = ar.forecast(float(t[-1]))
    truth = 0.2 * np.sin(2 * np.pi * 0.15 * fc.t_s)
    assert np.max(np.abs(fc.roll_rad - truth)) < 0.01
    assert np.max(np.abs(fc.pitch_rad + truth)) < 0.01
    assert np.all(np.diff(fc.roll_var_rad2) >= -1e-15)
    fp = per.forecast(float(t[-1]))
    assert np.all(fp.roll_rad == y[-1]) and fp.roll_var_rad2[0] == 0.0


def test_sample_buffer_keeps_the_window_while_growing():
    b = SampleBuffer(keep_s=10.0, capacity=64)
    for k in range(2000):
        b.append(k * 0.033, float(k), -float(k))
    t, v = b.window(2000 * 0.033 - 5.0)
    assert len(t) == len(v[0]) and np.all(np.diff(t) > 0)
    assert t[-1] == pytest.approx(1999 * 0.033) and v[1][-1] == -1999.0
    assert b.window(0.0)[0][0] <= 1999 * 0.033 - 10.0


@settings(max_examples=60, deadline=None)
@given(order=st.integers(1, 30), scale=st.floats(0.05, 1.5), seed=st.integers(0, 2**31 - 1))
def test_ar_stability_test_agrees_with_the_companion_eigenvalues(order, scale, seed):
    """ar_stable (Schur–Cohn step-down) ⇔ every eigenvalue of the AR companion matrix strictly inside the unit
    circle; random coefficient sets, plus AR filters built from known roots just inside and just outside it."""
    rng = np.random.default_rng(seed)
    coef = rng.normal(0.0, scale / math.sqrt(order), order)

    def companion_radius(a):
        c = np.zeros((len(a), len(a)))
        c[0] = a
        c[1:, :-1] = np.eye(len(a) - 1)
        return float(np.max(np.abs(np.linalg.eigvals(c))))

    r = companion_radius(coef)
    if abs(r - 1.0) > 1e-9:  # a root on the circle within rounding: either answer is right
        assert ar_stable(coef) == (r < 1.0)
    # roots of known radius: λ^q − a_1 λ^{q−1} − … = Π (λ − ρ e^{±iθ}) (and one real root for odd q)
    for radius in (0.98, 1.02):
        theta = rng.uniform(0.05, 3.0, order // 2)
        roots = np.concatenate([radius * np.exp(1j * theta), radius * np.exp(-1j * theta),
                                [radius * (1 if rng.random() < 0.5 else -1)] * (order % 2)])
        a = -np.real(np.poly(roots))[1:]
        assert ar_stable(a) == (radius < 1.0)
