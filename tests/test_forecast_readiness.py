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
    """Irregular (JONSWAP) sea: after auto_background_after_s, FFT-Kalman axes that have rarely been ready and
    measure worse than AR(p) go on the background pace, where the nonlinear searches try no new modes, and past
    the warm-up they are suspended (forecast with AR(p), the observer idling when both are); with
    auto_background_after_s = 0 nothing is.  On the harsh sea nothing goes on the background pace.  Anywhere
    else a search tries no new modes only on an axis that is ready."""
    import companion.pipeline.forecaster as fmod

    calls = []  # (grow, axis ready, axis throttled) of every identification search
    real_identify_modes = fmod.identify_modes
    real_identify = fmod.FftKalmanForecaster._identify
    axis = {}

    def spy_identify(self, i, t):
        axis["fk"], axis["i"] = self, i
        return real_identify(self, i, t)

    def spy(*args, **kw):
        if "split_candidates" in kw:  # the identification searches (not the warm-up's full-window re-fit)
            fk, i = axis["fk"], axis["i"]
            calls.append((kw.get("grow", True), fk._axis_ready[i], fk.throttled[i]))
        return real_identify_modes(*args, **kw)

    monkeypatch.setattr(fmod.FftKalmanForecaster, "_identify", spy_identify)
    monkeypatch.setattr(fmod, "identify_modes", spy)

    def replay(sea, after, duration_s=60.0):
        obs = camera_observations(sea, duration_s, seed=1)
        f = make_forecaster(ForecastConfig(model="auto", auto_background_after_s=after))
        fk = f.models[0]
        calls.clear()
        throttled = suspended = idle = 0
        for k in range(len(obs.t_s)):
            f.update(DeckObservation(float(obs.t_s[k]), float(obs.roll_rad[k]), float(obs.pitch_rad[k])))
            throttled += any(fk.throttled)
            suspended += any(fk.suspended)
            for i in range(2):
                if fk.suspended[i]:
                    assert f.choice[i] == 1 and not fk.axis_ready(i)  # a suspended axis is forecast by AR(p)
            if all(fk.suspended):
                idle += fk.observer.t_s < obs.t_s[k]  # no axis carries modes: the observer idles
        for grow, ready, thr in calls:
            assert grow or ready or thr  # no new modes only on a ready axis or on the background pace
        return throttled, suspended, idle, list(calls)

    throttled, suspended, idle, calls_bg = replay(irregular(0), 20.0)
    assert throttled > 0 and any(not g and thr for g, _, thr in calls_bg)
    assert suspended > 0 and idle > 0
    throttled, suspended, _, calls_never = replay(irregular(0), 0.0)
    assert throttled == 0 and suspended == 0
    throttled, suspended, _, calls_harsh = replay(paper_harsh(0), 20.0)
    assert throttled == 0 and suspended == 0
    assert any(not g for g, _, _ in calls_harsh)  # the ready axes' steady searches


def test_auto_recovers_fft_kalman_when_a_broadband_sea_turns_regular():
    """90 s of the irregular sea (FFT-Kalman suspended on both axes), then the harsh multi-sine: the suspended
    axes' searches from the FFT peaks find the new modes once the window holds mostly the new sea, and auto is
    ready on FFT-Kalman within 80 s of the change -- no later than FFT-Kalman alone."""
    t_change = 90.0
    a = camera_observations(irregular(0), t_change, seed=1)
    b = camera_observations(paper_harsh(0), 100.0, seed=2, t_start_s=t_change)
    t = np.concatenate([a.t_s, b.t_s])
    roll = np.concatenate([a.roll_rad, b.roll_rad])
    pitch = np.concatenate([a.pitch_rad, b.pitch_rad])
    f = make_forecaster(ForecastConfig(model="auto"))
    fk = f.models[0]
    both_suspended = np.zeros(len(t), dtype=bool)
    on_fk = np.zeros(len(t), dtype=bool)
    for k in range(len(t)):
        f.update(DeckObservation(float(t[k]), float(roll[k]), float(pitch[k])))
        both_suspended[k] = all(fk.suspended)
        on_fk[k] = f.chosen == ("fft_kalman", "fft_kalman") and f.ready
    alone = make_forecaster(ForecastConfig(model="fft_kalman"))
    ready = run(alone, t, roll, pitch)
    before = (t >= 40.0) & (t < t_change)
    assert both_suspended[before].mean() > 0.7
    after = t > t_change
    assert on_fk[after].any()
    t_auto = t[after][np.argmax(on_fk[after])]
    t_alone = t[after][np.argmax(ready[after])] if ready[after].any() else np.inf
    assert t_auto - t_change <= 80.0
    assert t_auto <= t_alone + 5.0
    assert on_fk[t > t_auto + 10.0].mean() > 0.8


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
