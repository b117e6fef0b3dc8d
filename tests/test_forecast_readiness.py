"""Readiness criterion of the forecasters (companion/pipeline/forecaster.py): measured held-back error."""

from __future__ import annotations

import numpy as np
import pytest

from companion.messages import DeckObservation
from companion.pipeline.forecaster import make_forecaster
from companion.schema.forecast import ForecastConfig
from sitl.sea import camera_observations, irregular, paper_harsh


def run(f, t, roll, pitch):
    ready = np.zeros(len(t), dtype=bool)
    for k in range(len(t)):
        f.update(DeckObservation(float(t[k]), float(roll[k]), float(pitch[k])))
        ready[k] = f.ready
    return ready


@pytest.mark.parametrize("seed", [0, 1])
def test_ready_within_20_s_on_the_harsh_sea(seed):
    obs = camera_observations(paper_harsh(seed), 20.0, seed=seed + 1)
    f = make_forecaster(ForecastConfig(model="fft_kalman"))
    ready = run(f, obs.t_s, obs.roll_rad, obs.pitch_rad)
    assert ready.any(), "not ready within 20 s of the first observation"
    k = int(np.argmax(ready))
    assert obs.t_s[k] - obs.t_s[0] <= 20.0
    # ready_since_s is the time it became ready (it may have come and gone before)
    if f.ready:
        assert f.ready_since_s is not None and f.ready_since_s <= obs.t_s[-1]
    else:
        assert f.ready_since_s is None


@pytest.mark.parametrize("model", ["fft_kalman", "ar", "persistence"])
def test_never_ready_on_pure_noise(model):
    rng = np.random.default_rng(4)
    n = 40 * 30
    t = np.arange(n) / 30.0 + rng.normal(0, 0.003, n)
    t = np.maximum.accumulate(t) + 1e-6 * np.arange(n)
    f = make_forecaster(ForecastConfig(), model)
    ready = run(f, t, rng.normal(0, 0.05, n), 0.02 + rng.normal(0, 0.05, n))
    assert not ready.any()
    assert f.ready_since_s is None


def test_not_ready_right_after_a_regime_change():
    t_change = 45.0
    a = camera_observations(paper_harsh(0), t_change, seed=1)
    b_sea = paper_harsh(5, max_tilt_rad=0.35)
    b = camera_observations(b_sea, 15.0, seed=2, t_start_s=t_change)
    t = np.concatenate([a.t_s, b.t_s])
    roll = np.concatenate([a.roll_rad, b.roll_rad])
    pitch = np.concatenate([a.pitch_rad, b.pitch_rad])
    f = make_forecaster(ForecastConfig(model="fft_kalman"))
    ready = run(f, t, roll, pitch)
    before = (t >= t_change - 10.0) & (t < t_change)
    assert ready[before].mean() > 0.8
    after = (t >= t_change + 0.6) & (t < t_change + 2.0)
    assert not ready[after].any()


def test_ar_becomes_ready_on_a_regular_sea_and_auto_follows_the_better_model():
    obs = camera_observations(paper_harsh(2), 45.0, seed=3)
    f = make_forecaster(ForecastConfig(model="auto"))
    ready = run(f, obs.t_s, obs.roll_rad, obs.pitch_rad)
    assert ready[obs.t_s > 30].mean() > 0.8
    # on a multi-sine sea the FFT-Kalman forecaster measures better than AR(p): auto picks it
    assert f.chosen == ("fft_kalman", "fft_kalman")
    fk, ar = f.models
    for axis in range(2):
        assert fk.recent_mse(axis) < ar.recent_mse(axis)


def test_auto_puts_fft_kalman_on_the_background_pace_on_a_broadband_sea(monkeypatch):
    """Irregular (JONSWAP) sea: after the warm-up, FFT-Kalman axes that have rarely been ready and measure worse
    than AR(p) are on the background pace, where the steady nonlinear searches try no new modes; with
    auto_background_after_s = 0 they always may.  On the harsh sea nothing is put on the background pace."""
    import companion.pipeline.forecaster as fmod

    calls = []
    real = fmod.identify_modes

    def spy(*args, **kw):
        if "split_candidates" in kw:  # the identification searches (not the warm-up's full-window re-fit)
            calls.append(kw.get("grow", True))
        return real(*args, **kw)

    monkeypatch.setattr(fmod, "identify_modes", spy)

    def replay(sea, after, duration_s=60.0):
        obs = camera_observations(sea, duration_s, seed=1)
        f = make_forecaster(ForecastConfig(model="auto", auto_background_after_s=after))
        calls.clear()
        throttled = 0
        for k in range(len(obs.t_s)):
            f.update(DeckObservation(float(obs.t_s[k]), float(obs.roll_rad[k]), float(obs.pitch_rad[k])))
            throttled += any(f.models[0].throttled)
        return throttled, list(calls)

    throttled, grows = replay(irregular(0), 20.0)
    assert throttled > 0 and False in grows
    throttled, grows = replay(irregular(0), 0.0)
    assert throttled == 0 and False not in grows
    throttled, grows = replay(paper_harsh(0), 20.0)
    assert throttled == 0 and False not in grows


def test_readiness_survives_short_gaps_in_the_observations():
    """1.5 s without observations (the tag out of view) three times: an identification falling due in or just
    after a gap waits for the held-back second to be observed again instead of scoring nothing, so readiness
    does not lapse for the 5 s until the next identification."""
    obs = camera_observations(paper_harsh(0), 90.0, seed=1)
    roll, pitch = obs.roll_rad.copy(), obs.pitch_rad.copy()
    gaps = (40.0, 55.0, 70.0)
    for g0 in gaps:
        hidden = (obs.t_s >= g0) & (obs.t_s < g0 + 1.5)
        roll[hidden] = np.nan
        pitch[hidden] = np.nan
    f = make_forecaster(ForecastConfig(model="fft_kalman"))
    ready = run(f, obs.t_s, roll, pitch)
    assert ready[(obs.t_s > 30.0) & (obs.t_s < 40.0)].mean() > 0.9
    for g0 in gaps:
        after = (obs.t_s >= g0 + 1.5) & (obs.t_s < g0 + 13.5)
        assert ready[after].mean() > 0.9, (g0, ready[after].mean())
