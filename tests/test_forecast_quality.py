"""AR(p) against the sliding-window least-squares baseline, calibration of the published σ, and the landing mode
(companion/pipeline/ar_forecast.py, companion/pipeline/forecast_quality.py, companion/bench/forecast.py)."""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
import pytest

from companion.bench.forecast import origin_indices, origin_nrmse, sliding_ar_baseline
from companion.commands.predict import read_deck_csv
from companion.messages import DeckForecast, DeckObservation
from companion.pipeline.forecast_quality import tilt_upper_rad
from companion.pipeline.forecaster import make_forecaster
from companion.schema.forecast import ForecastConfig

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HUMBOLDT = os.path.join(REPO, "..", "shared", "data", "deck-motion", "real_buoy_humboldt_z05_10hz.csv")
H = (0.25, 0.5, 1.0)


def ar_process(seed: int, duration_s: float, rate_hz: float = 10.0, offset_s: float = -0.009):
    """A seeded Gaussian AR(4) process (two resonances, 0.08 and 0.2 Hz, poles at radius 0.985 and 0.97) per
    axis, in rad; the pitch carries a nonzero mean (a static list).  The times: 0.5 s, then every 1/rate_hz but
    ``offset_s`` earlier — the phase shift a short step causes in the Humboldt record, which puts the
    observations just before the points of a grid started at the first observation."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz)
    out = []
    for axis in range(2):
        poly = np.array([1.0])
        for f_hz, r in ((0.08, 0.985), (0.2, 0.97)):
            w = 2 * np.pi * f_hz / rate_hz
            poly = np.convolve(poly, [1.0, -2 * r * np.cos(w), r * r])
        a = -poly[1:]
        z = np.zeros(n + 200)
        e = rng.normal(0.0, 1.0, n + 200)
        for k in range(4, n + 200):
            z[k] = a @ z[k - 4:k][::-1] + e[k]
        z = z[200:]
        out.append(0.03 * z / z.std() + (0.05 if axis == 1 else 0.0))
    t = np.arange(n) / rate_hz + 0.5
    t[1:] += offset_s
    return t, out[0], out[1]


def forecasts_at_origins(cfg, t, roll, pitch, origins, model="ar"):
    """Feed every observation causally; at each origin index, the published forecast at H (both axes)."""
    f = make_forecaster(cfg, model)
    idx = [int(round(h / cfg.step_s)) for h in H]
    want = set(int(k) for k in origins)
    out = np.full((len(origins), 2, len(H)), np.nan)
    r = 0
    for k in range(len(t)):
        f.update(DeckObservation(float(t[k]), float(roll[k]), float(pitch[k])))
        if k in want:
            fc = f.forecast(float(t[k]))
            out[r, 0] = fc.roll_rad[idx]
            out[r, 1] = fc.pitch_rad[idx]
            r += 1
    return f, out


def compare_with_baseline(t, roll, pitch, start_s=62.0):
    origins = origin_indices(t, start_s, 1.0, max(H))
    _, pred = forecasts_at_origins(ForecastConfig(), t, roll, pitch, origins)
    ours, base = [], []
    for i, y in enumerate((roll, pitch)):
        ours.append(origin_nrmse(t, y, origins, pred[:, i], H))
        base.append(origin_nrmse(t, y, origins, sliding_ar_baseline(t, y, origins, H), H))
    return ours, base


def test_ar_beats_or_ties_the_sliding_baseline_on_a_seeded_ar_process():
    t, roll, pitch = ar_process(seed=5, duration_s=240.0)
    ours, base = compare_with_baseline(t, roll, pitch)
    for i in range(2):
        for h in H:
            # the stale grid start made the 0.25 s error ~1.5-2x the baseline's; a tie is within 2 %
            assert ours[i][h] <= 1.02 * base[i][h], (i, h, ours[i][h], base[i][h])


def test_ar_beats_or_ties_the_sliding_baseline_on_the_real_record():
    assert os.path.exists(HUMBOLDT), f"shared data missing: {HUMBOLDT}"
    log = read_deck_csv(HUMBOLDT)
    keep = log.t_s <= 400.0
    t, roll, pitch = log.t_s[keep], log.roll_rad[keep], log.pitch_rad[keep]
    ours, base = compare_with_baseline(t, roll, pitch)
    for i in range(2):
        for h in H:
            # before the fix: 1.9x (roll) and 2x (pitch) the baseline's error at 0.25 s; a tie is within 2 %
            assert ours[i][h] <= 1.02 * base[i][h], (i, h, ours[i][h], base[i][h])


def run(cfg, t, roll, pitch, model=None):
    f = make_forecaster(cfg, model)
    fc = None
    modes = []
    for k in range(len(t)):
        f.update(DeckObservation(float(t[k]), float(roll[k]), float(pitch[k])))
        if k % 10 == 0 or k == len(t) - 1:
            fc = f.forecast(float(t[k]))
            modes.append(fc.landing_mode)
    return f, fc, modes


def test_published_sigma_is_calibrated_on_a_gaussian_process():
    t, roll, pitch = ar_process(seed=2, duration_s=400.0)
    f, fc, _ = run(ForecastConfig(quality_window_s=300.0), t, roll, pitch, model="ar")
    fig = f.quality_figures()
    for axis in ("roll", "pitch"):
        for h in H:
            c1 = fig["axes"][axis]["coverage_1sigma"][h]
            c2 = fig["axes"][axis]["coverage_2sigma"][h]
            # (the errors of overlapping forecasts are correlated: ~300 s hold a few hundred independent ones)
            assert abs(c1 - 0.683) <= 0.07, (axis, h, c1)
            assert abs(c2 - 0.954) <= 0.03, (axis, h, c2)
    # the per-step σ on the forecast: finite, zero-lead σ ≈ 0, growing with the lead
    for s in (fc.roll_sigma_rad, fc.pitch_sigma_rad):
        assert s.shape == fc.roll_rad.shape and np.all(np.isfinite(s))
        assert s[0] <= 1e-6 and s[-1] > s[25] > 0


def test_white_noise_is_never_trusted_and_falls_back_as_configured():
    rng = np.random.default_rng(11)
    t = np.arange(0.0, 60.0, 1 / 30)
    # (0.15 rad per axis: the deck is below the window threshold too rarely for a window mode)
    roll, pitch = rng.normal(0, 0.15, len(t)), rng.normal(0, 0.15, len(t))
    for fallback in ("tilt_agnostic", "abort"):
        f, fc, modes = run(ForecastConfig(landing_fallback=fallback), t, roll, pitch, model="ar")
        assert not f.ready and fc.trusted_horizon_s == 0.0
        assert set(modes) == {fallback}
        assert "trusted to 0 s" in fc.landing_mode_reason


def test_a_clean_sinusoid_sea_is_trusted_over_the_descent():
    t = np.arange(0.0, 60.0, 1 / 30)
    rng = np.random.default_rng(3)
    roll = 0.08 * np.sin(2 * np.pi * 0.1 * t) + rng.normal(0, 0.002, len(t))
    pitch = 0.05 * np.sin(2 * np.pi * 0.13 * t + 1.0) + rng.normal(0, 0.002, len(t))
    f, fc, modes = run(ForecastConfig(), t, roll, pitch)
    assert f.ready and fc.ready
    assert fc.trusted_horizon_s == ForecastConfig().touchdown_horizon_s and fc.landing_mode == "forecast"
    assert modes[-100:] == ["forecast"] * 100  # the last 30 s of forecasts
    w = f.quality_figures()["window"]
    assert w["predicted"] > 0 and w["precision"] >= 0.95


def test_a_sea_forecast_only_to_half_a_second_lands_through_predicted_windows():
    """The Humboldt buoy: trusted to 0.5 s, not 1 s; the windows it predicts at the touchdown time are right."""
    assert os.path.exists(HUMBOLDT), f"shared data missing: {HUMBOLDT}"
    log = read_deck_csv(HUMBOLDT)
    keep = log.t_s <= 300.0
    f, fc, modes = run(ForecastConfig(), log.t_s[keep], log.roll_rad[keep], log.pitch_rad[keep], model="ar")
    assert fc.trusted_horizon_s == 0.5
    assert fc.landing_mode == "window", fc.landing_mode_reason
    assert modes.count("window") > 0.7 * len(modes)
    assert fc.window_precision >= 0.9 and 0 < fc.window_recall < 1
    # window_now agrees with the published bound at every step within window_halfwidth_s of the touchdown
    cfg = ForecastConfig()
    k0 = int(round((cfg.touchdown_horizon_s - cfg.window_halfwidth_s) / fc.step_s))
    k1 = min(int(round((cfg.touchdown_horizon_s + cfg.window_halfwidth_s) / fc.step_s)), len(fc.roll_rad) - 1)
    sl = slice(k0, k1 + 1)
    bound = tilt_upper_rad(fc.roll_rad[sl], fc.pitch_rad[sl], fc.roll_sigma_rad[sl], fc.pitch_sigma_rad[sl],
                           cfg.window_sigma_k)
    assert fc.window_now == bool(np.all(bound < cfg.window_tilt_threshold_rad))


def test_tilt_bound_and_deck_forecast_defaults():
    assert tilt_upper_rad(0.0, 0.0, 0.0, 0.0, 2.0) == 0.0
    b = tilt_upper_rad(0.03, -0.04, 0.01, 0.01, 2.0)
    assert b == pytest.approx(math.acos(math.cos(0.05) * math.cos(0.06)))
    arr = tilt_upper_rad(np.array([0.0, 0.1]), np.array([0.0, 0.0]), np.array([0.0, 0.0]), np.zeros(2), 1.0)
    assert arr[1] == pytest.approx(0.1)
    # a producer without the quality fields (positional construction, as before) still works
    fc = DeckForecast(0.0, 0.01, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), True)
    assert fc.landing_mode == "" and fc.roll_sigma_rad is None and math.isnan(fc.window_precision)


def test_quality_config_rules():
    base = ForecastConfig()
    keys = {k for k, _ in replace(base, quality_horizons_s=(0.5, 2.0)).validate()}
    assert "quality_horizons_s" in keys
    assert "touchdown_horizon_s" in {k for k, _ in replace(base, touchdown_horizon_s=base.horizon_s + 0.1).validate()}
    assert "window_min_precision" in {k for k, _ in replace(base, window_min_precision=0.0).validate()}
    assert "quality_min_scored_s" in {k for k, _ in replace(base, quality_min_scored_s=100.0).validate()}
    assert base.validate() == []


def test_ar_quality_fast_path_equals_the_full_forecast():
    t, roll, pitch = ar_process(seed=1, duration_s=80.0)
    f = make_forecaster(ForecastConfig(), "ar")
    for k in range(len(t)):
        f.update(DeckObservation(float(t[k]), float(roll[k]), float(pitch[k])))
    times = float(t[-1]) + np.array([0.0, 0.03, 0.25, 0.5, 1.0])
    for axis in range(2):
        m_full, v_full = f._predict_axis(axis, times)
        m_few, v_few = f._predict_few(axis, times)
        assert np.allclose(m_few, m_full, rtol=0, atol=1e-12) and np.allclose(v_few, v_full, rtol=1e-12, atol=0)


def test_forgetting_normal_equations_equal_the_weighted_least_squares_sums():
    """The batch fold (recursive least squares in information form) = Σ λ^age x xᵀ over the grid rows."""
    t, roll, pitch = ar_process(seed=4, duration_s=100.0)
    cfg = ForecastConfig()
    f = make_forecaster(cfg, "ar")
    for k in range(len(t)):
        f.update(DeckObservation(float(t[k]), float(roll[k]), float(pitch[k])))
    ax = f.axes[0]
    ax._fold()
    p, z = ax.p, ax.z[:ax.n]
    assert ax.n == ax.n_since  # no restart, no compaction in 100 s
    rows = np.array([np.r_[z[k - 1::-1][:p], 1.0] for k in range(p, ax.n)])
    w = ax.forget ** np.arange(len(rows) - 1, -1, -1)
    assert ax.forget == pytest.approx(math.exp(-0.1 / cfg.ar_forgetting_s))
    assert np.allclose(ax.g_acc, (rows * w[:, None]).T @ rows, rtol=1e-10, atol=1e-14)
    assert np.allclose(ax.b_acc, (rows * w[:, None]).T @ z[p:], rtol=1e-10, atol=1e-14)
    assert ax.w_acc == pytest.approx(w.sum())


def test_sliding_window_memory_also_ties_the_baseline():
    t, roll, pitch = ar_process(seed=5, duration_s=240.0)
    origins = origin_indices(t, 62.0, 1.0, max(H))
    _, pred = forecasts_at_origins(ForecastConfig(ar_forgetting_s=0.0), t, roll, pitch, origins)
    for i, y in enumerate((roll, pitch)):
        ours = origin_nrmse(t, y, origins, pred[:, i], H)
        base = origin_nrmse(t, y, origins, sliding_ar_baseline(t, y, origins, H), H)
        assert ours[0.25] <= 1.05 * base[0.25], (i, ours, base)


def _guard_run(guard, deck, forecast_of, t_end_s=6.0, rate_hz=20.0):
    """Feed ``guard`` 20 Hz observations of ``deck(t) -> (roll, pitch)`` and, after each, the forecast the core
    would use (``forecast_of(t) -> (roll (n,), pitch (n,))`` on a 0.01 s grid from t); returns the events."""
    events = []
    for k in range(int(t_end_s * rate_hz)):
        t = k / rate_hz
        ev = guard.observe(t, *deck(t))
        if ev:
            events.append((t, ev))
        roll, pitch = forecast_of(t)
        guard.offer(t, 0.01, roll, pitch)
    return events


def _sine_deck(t):
    return 0.2 * math.sin(2 * math.pi * t / 6.0), 0.1 * math.cos(2 * math.pi * t / 8.0)


def _sine_forecast(t, n=301):
    tt = t + 0.01 * np.arange(n)
    return 0.2 * np.sin(2 * np.pi * tt / 6.0), 0.1 * np.cos(2 * np.pi * tt / 8.0)


def test_the_tracking_guard_stays_quiet_for_a_forecast_that_follows_the_deck():
    from companion.pipeline.forecast_quality import ForecastTrackGuard

    guard = ForecastTrackGuard(0.4, 0.06, 1.0)
    assert _guard_run(guard, _sine_deck, _sine_forecast) == []
    assert not guard.tripped and guard.trips == 0 and guard.last_error_rad < 1e-6


def test_the_tracking_guard_trips_on_a_forecast_that_departs_and_clears_once_it_follows_again():
    """Forecasts issued from t = 2 s to 3 s predict the deck levelling out within about 1 s (the seed-182
    shape) while it keeps rolling, then the right ones again: off track lag_s after the first wrong forecast,
    back on track recover_s after the first observation compared with a right one again."""
    from companion.pipeline.forecast_quality import ForecastTrackGuard

    def forecast_of(t):
        roll, pitch = _sine_forecast(t)
        if 2.0 <= t < 3.0:
            roll = roll[0] * np.exp(-0.01 * np.arange(roll.size) / 0.3)  # decays to 0 within about 1 s
        return roll, pitch

    guard = ForecastTrackGuard(0.4, 0.06, 1.0)
    events = _guard_run(guard, _sine_deck, forecast_of)
    trips = [t for t, e in events if e.startswith("forecast off track")]
    clears = [t for t, e in events if e.startswith("forecast back on track")]
    assert len(trips) == 1 and 2.4 <= trips[0] <= 2.5, events
    assert "J2 suspended" in events[0][1] and "error" in events[0][1]
    assert len(clears) == 1 and 3.4 + 1.0 <= clears[0] <= 3.4 + 1.0 + 0.1, events
    assert not guard.tripped and guard.trips == 1


def test_the_tracking_guard_compares_nothing_across_a_gap_and_is_off_at_zero_tolerance():
    from companion.pipeline.forecast_quality import ForecastTrackGuard

    wrong = lambda t: (np.zeros(301), np.zeros(301))  # noqa: E731 - a forecast of a level deck
    off = ForecastTrackGuard(0.4, 0.0, 1.0)
    assert _guard_run(off, _sine_deck, wrong) == [] and not off.tripped
    # the only forecast was issued 2 s before the observation (a gap): no comparison, no verdict
    guard = ForecastTrackGuard(0.4, 0.06, 1.0)
    guard.offer(0.0, 0.01, np.zeros(301), np.zeros(301))
    assert guard.observe(2.0, 0.3, 0.3) is None and not guard.tripped and math.isnan(guard.last_error_rad)
    assert guard.observe(0.45, 0.3, 0.0) is not None and guard.tripped
