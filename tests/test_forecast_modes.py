"""Mode identification (companion/pipeline/modes.py): amplitudes, phases, frequencies, conventions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.pipeline.modes import (
    amplitude_spectrum,
    bin_gain,
    fft_peaks,
    grid_samples,
    identify_modes,
    median,
    mode_state,
    noise_variance,
    refit_modes,
    state_amp_phase,
)
from sitl.sea import camera_observations, paper_harsh


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def camera_times(duration_s: float, seed: int, rate_hz: float = 30.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz)
    t = np.arange(n) / rate_hz + rng.normal(0.0, 0.004, n)
    return np.maximum.accumulate(t) + 1e-6 * np.arange(n)


def phase_at(t_ref: float, f: float, phase0: float) -> float:
    """Sine phase at t_ref of A sin(2π f t + phase0)."""
    return wrap(2 * math.pi * f * t_ref + phase0)


def test_pure_sinusoid_identified_to_1_percent_and_10_mrad():
    t = camera_times(30.0, 1)
    f, a, p0 = 0.137, 0.21, 0.9
    y = 0.01 + a * np.sin(2 * np.pi * f * t + p0)
    m = identify_modes(t, y)
    assert m.n_modes == 1
    assert abs(m.freq_hz[0] - f) < 1e-4
    assert abs(m.amp[0] - a) / a < 0.01
    assert abs(wrap(m.phase_rad[0] - phase_at(m.t_ref_s, f, p0))) < 0.01
    assert abs(m.offset - 0.01) < 1e-3
    assert m.t_ref_s == t[-1]


def test_sum_of_three_identified_with_noise_drops_and_outliers():
    rng = np.random.default_rng(3)
    t = camera_times(40.0, 2)
    comps = [(0.10, 0.20, 0.3), (0.17, 0.10, -2.0), (0.29, 0.05, 2.5)]
    y = sum(a * np.sin(2 * np.pi * f * t + p) for f, a, p in comps) + rng.normal(0, 0.002, len(t))
    y[rng.random(len(t)) < 0.05] = np.nan
    out = rng.random(len(t)) < 0.003
    y[out] += 0.07
    m = identify_modes(t, y)
    assert m.n_modes == 3
    order = np.argsort(m.freq_hz)
    for (f, a, p), i in zip(comps, order):
        assert abs(m.freq_hz[i] - f) < 1e-3
        assert abs(m.amp[i] - a) / a < 0.01, (f, m.amp[i], a)
        assert abs(wrap(m.phase_rad[i] - phase_at(m.t_ref_s, f, p))) < 0.01, f


def test_model_sample_reproduces_the_signal_sine_convention():
    """ModeSet.sample(t) = offset + Σ A sin(2πf(t − t_ref) + φ): evaluating it on the data reproduces the data."""
    t = camera_times(25.0, 4)
    y = 0.3 * np.sin(2 * np.pi * 0.11 * t - 1.0) + 0.1 * np.cos(2 * np.pi * 0.23 * t)
    m = identify_modes(t, y)
    assert np.max(np.abs(m.sample(t) - y)) < 3e-3


def test_fft_phase_convention_is_sine_at_the_last_sample():
    fs, n = 5.0, 150
    t = np.arange(n) / fs
    for f, p0 in ((0.2, 0.7), (0.2137, -2.9), (0.31, 1.6)):
        y = 0.3 * np.sin(2 * np.pi * f * t + p0)
        peaks = fft_peaks(amplitude_spectrum(y, fs), 0.01, 0.03, 2.0, 6)
        assert len(peaks) == 1
        pf, pa, pp = peaks[0]
        assert abs(pf - f) < 2e-3
        assert abs(pa - 0.3) < 0.01
        assert abs(wrap(pp - phase_at(t[-1], f, p0))) < 0.02


def test_sidelobe_twins_are_merged_even_with_a_low_gate():
    fs, n = 5.0, 100
    t = np.arange(n) / fs
    y = np.sin(2 * np.pi * 0.4 * t)
    peaks = fft_peaks(amplitude_spectrum(y, fs), 0.005, 0.03, 2.0, 6)
    assert len(peaks) == 1
    # two real modes 4 bins apart are both kept
    y2 = y + 0.3 * np.sin(2 * np.pi * (0.4 + 4 * fs / n) * t)
    assert len(fft_peaks(amplitude_spectrum(y2, fs), 0.005, 0.03, 2.0, 6)) == 2


def test_amp_gate_drops_weak_modes():
    t = camera_times(40.0, 5)
    y = 0.3 * np.sin(2 * np.pi * 0.1 * t) + 0.006 * np.sin(2 * np.pi * 0.31 * t)
    assert identify_modes(t, y, amp_gate=0.05).n_modes == 1
    assert identify_modes(t, y, amp_gate=0.01).n_modes == 2


def test_close_modes_of_the_harsh_sea_are_resolved_within_20_s():
    """The harsh sea's pitch has modes at 0.083 and 0.119 Hz: 0.7 FFT bins apart in a 20 s window."""
    sea = paper_harsh(0)
    obs = camera_observations(sea, 20.0, seed=1)
    m = identify_modes(obs.t_s, obs.pitch_rad)
    for f_true, a_true in zip(sea.pitch.freq_hz[:2], sea.pitch.amp[:2]):
        i = int(np.argmin(np.abs(m.freq_hz - f_true)))
        assert abs(m.freq_hz[i] - f_true) < 0.005
        assert abs(m.amp[i] - a_true) / a_true < 0.15


def test_bin_averaging_gain_is_corrected():
    t = np.arange(0, 40, 1 / 30.0)
    y = 0.1 * np.sin(2 * np.pi * 0.45 * t)
    m = identify_modes(t, y, fit_rate_hz=5.0)
    assert abs(m.amp[0] - 0.1) / 0.1 < 0.005
    assert 0.98 < bin_gain(np.array([0.45]), 30.0, 5.0)[0] < 0.995
    assert bin_gain(np.array([0.45]), 10.0, 10.0)[0] == 1.0


def test_grid_uses_the_datas_own_rate_when_slower():
    t = np.arange(0, 60, 0.1)  # 10 Hz, e.g. the buoy record
    y = 0.05 * np.sin(2 * np.pi * 0.07 * t + 0.2)
    m = identify_modes(t, y, fit_rate_hz=30.0)
    assert abs(m.freq_hz[0] - 0.07) < 1e-4 and abs(m.amp[0] - 0.05) < 5e-4
    tg, yg, filled = grid_samples(t, y, 5.0)
    assert filled.all() and np.allclose(np.diff(tg), 0.2, atol=1e-9)


def test_noise_variance_estimate():
    rng = np.random.default_rng(0)
    t = camera_times(30.0, 0)
    y = 0.2 * np.sin(2 * np.pi * 0.1 * t) + rng.normal(0, 0.005, len(t))
    y[::50] += 0.1  # outliers do not inflate it
    assert noise_variance(y) == pytest.approx(0.005**2, rel=0.2)


def test_refit_modes_with_given_frequencies():
    t = camera_times(20.0, 6)
    y = 0.2 * np.sin(2 * np.pi * 0.1 * t + 1.0) + 0.05 * np.sin(2 * np.pi * 0.21 * t - 0.5)
    m = refit_modes(t, y, np.array([0.1, 0.21]))
    assert np.allclose(np.sort(m.amp), [0.05, 0.2], rtol=0.01)


def test_mode_state_round_trip_uses_atan2_quadrants():
    for phase in (-3.0, -2.0, -0.5, 0.5, 2.0, 3.0):
        v1, v2 = mode_state(0.3, phase, 0.2)
        a, p = state_amp_phase(np.array([v1]), np.array([v2]), np.array([2 * np.pi * 0.2]))
        assert a[0] == pytest.approx(0.3) and wrap(p[0] - phase) == pytest.approx(0.0, abs=1e-12)


def test_too_few_samples():
    assert identify_modes(np.arange(10.0), np.zeros(10)) is None
    t = np.arange(0, 10, 0.1)
    assert identify_modes(t, np.full(len(t), np.nan)) is None


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=400))
def test_fast_median_is_numpys_median(values):
    x = np.array(values)
    assert median(x) == float(np.median(x))
    assert math.isnan(median(np.zeros(0)))
