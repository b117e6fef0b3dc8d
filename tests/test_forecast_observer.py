"""Kalman observer (companion/pipeline/observer.py): transition, noise model, conventions, mode management."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.pipeline.modes import ModeSet, mode_state
from companion.pipeline.observer import AxisObserver, DeckObserver, continuous_matrix, transition


def modeset(freq, amp, phase, offset=0.0, t_ref=0.0, residual_rms=0.003):
    return ModeSet(t_ref, np.array(freq, float), np.array(amp, float), np.array(phase, float), offset, residual_rms)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.02, 1.5), min_size=0, max_size=6), st.floats(1e-4, 3.0))
def test_exact_transition_equals_the_matrix_exponential(freqs, dt):
    w = 2 * np.pi * np.array(freqs)
    assert np.allclose(transition(w, dt), scipy.linalg.expm(continuous_matrix(w) * dt), atol=1e-9)


def test_joint_transition_is_exact_for_every_actual_interval():
    obs = DeckObserver(2)
    obs.set_modes(0, modeset([0.1, 0.3], [0.2, 0.1], [0.0, 1.0]))
    obs.set_modes(1, modeset([0.083], [0.1], [2.0]))
    w = np.concatenate(obs.omega_axis)
    for dt in (0.0333, 0.029, 0.041):
        psi = obs.transition(dt)
        b = scipy.linalg.block_diag(continuous_matrix(obs.omega_axis[0]), continuous_matrix(obs.omega_axis[1]))
        assert np.allclose(psi, scipy.linalg.expm(b * dt), atol=1e-12)
    assert len(w) == 3


def test_process_noise_is_the_papers_formula():
    obs = AxisObserver(process_noise_lambda=0.01)
    obs.set_axis_modes(modeset([0.2, 0.35], [0.2, 0.1], [0.5, -1.0]))
    p0 = obs.p.copy()
    t0 = obs.t_s
    dt = 0.037
    obs.predict_to(t0 + dt)
    psi = transition(obs.omega_axis[0], dt)
    qi = 0.01 * np.eye(5)
    expect = psi @ p0 @ psi.T + 0.5 * (psi @ qi @ psi.T + qi) * dt
    assert np.allclose(obs.p, expect, atol=1e-14)


def test_sine_cosine_convention_between_identification_and_observer():
    """A mode identified as A sin(ωτ + φ) (τ from t_ref) becomes x = [A sin φ, ωA cos φ] and forecasts the same sine."""
    f, a, phi = 0.13, 0.25, 2.4
    obs = AxisObserver()
    obs.set_axis_modes(modeset([f], [a], [phi], offset=0.0, t_ref=5.0))
    x, _ = obs.axis_state(0)
    assert np.allclose(x[:2], mode_state(a, phi, f))
    assert np.allclose(x[:2], [a * math.sin(phi), 2 * math.pi * f * a * math.cos(phi)])
    tau = np.linspace(0, 3, 31)
    mean, var = obs.forecast_scalar(tau)
    assert np.allclose(mean, a * np.sin(2 * np.pi * f * tau + phi), atol=1e-12)
    amp, ph = obs.amplitude_phase(0)
    assert amp[0] == pytest.approx(a) and ph[0] == pytest.approx(phi)
    assert np.all(var >= 0) and np.all(np.diff(var) >= -1e-15)


def test_observer_tracks_a_noisy_sinusoid_and_rejects_an_outlier():
    rng = np.random.default_rng(0)
    f, a, phi = 0.11, 0.2, 0.3
    obs = AxisObserver(process_noise_lambda=1e-5, observation_noise=0.005**2)
    # identification slightly off in amplitude and phase: the observer corrects them
    obs.set_axis_modes(modeset([f], [0.8 * a], [phi + 0.2], t_ref=0.0))
    t = 0.0
    for k in range(900):
        t += 1 / 30 + rng.normal(0, 0.003)
        y = a * math.sin(2 * math.pi * f * t + phi) + rng.normal(0, 0.005)
        assert obs.update_scalar(t, y)
    amp, ph = obs.amplitude_phase(0)
    assert amp[0] == pytest.approx(a, rel=0.03)
    truth_phase = (2 * math.pi * f * t + phi + math.pi) % (2 * math.pi) - math.pi
    assert abs((ph[0] - truth_phase + math.pi) % (2 * math.pi) - math.pi) < 0.05
    before = obs.x.copy()
    t += 1 / 30
    assert not obs.update_scalar(t, a * math.sin(2 * math.pi * f * t + phi) + 0.1)  # 20 σ spike
    assert np.allclose(obs.x[:2], transition(obs.omega_axis[0], 1 / 30)[:2, :2] @ before[:2])


def test_joint_observer_equals_independent_axes():
    rng = np.random.default_rng(1)
    joint = DeckObserver(2, 1e-4, 1e-4)
    singles = [AxisObserver(1e-4, 1e-4), AxisObserver(1e-4, 1e-4)]
    ms = [modeset([0.1, 0.2], [0.2, 0.05], [0.1, 0.2]), modeset([0.09], [0.1], [1.0])]
    for a in range(2):
        joint.set_modes(a, ms[a])
        singles[a].set_axis_modes(ms[a])
    t = 0.0
    for k in range(200):
        t += 0.03 + 0.01 * rng.random()
        y = rng.normal(0, 0.1, 2)
        if k % 7 == 0:
            y[k % 2] = np.nan
        joint.update(t, y)
        for a in range(2):
            singles[a].update_scalar(t, y[a])
    for a in range(2):
        xj, pj = joint.axis_state(a)
        xs, ps = singles[a].axis_state(0)
        assert np.allclose(xj, xs, atol=1e-12) and np.allclose(pj, ps, atol=1e-12)
    # the cross-covariance stays zero
    assert np.all(joint.p[joint.slices[0], joint.slices[1]] == 0.0)


def _sym_psd(p: np.ndarray) -> bool:
    return np.allclose(p, p.T, atol=1e-12) and np.linalg.eigvalsh(0.5 * (p + p.T)).min() > -1e-12


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.lists(st.floats(0.03, 0.9), min_size=1, max_size=5),
    st.floats(1e-7, 1e-2),
    st.floats(1e-6, 1e-1),
)
def test_covariance_stays_symmetric_psd(seed, freqs, lam, r):
    rng = np.random.default_rng(seed)
    obs = DeckObserver(2, lam, r)
    for a in range(2):
        obs.set_modes(a, modeset(freqs, rng.uniform(0.01, 0.3, len(freqs)), rng.uniform(-3, 3, len(freqs))))
    t = 0.0
    for k in range(300):
        t += rng.uniform(0.001, 0.2)
        y = rng.normal(0, 0.2, 2)
        y[rng.random(2) < 0.1] = np.nan
        if rng.random() < 0.02:
            y[0] += 5.0
        obs.update(t, y)
        if k % 97 == 50:  # re-identification: keep some modes, add and drop others
            a = int(rng.integers(0, 2))
            nf = list(obs.freq_hz[a][: int(rng.integers(0, len(obs.freq_hz[a]) + 1))]) + list(rng.uniform(0.03, 0.9, 2))
            obs.set_modes(a, modeset(nf, rng.uniform(0.01, 0.3, len(nf)), rng.uniform(-3, 3, len(nf)), t_ref=t - 0.5))
        assert _sym_psd(obs.p)
    assert np.all(np.isfinite(obs.x))


@pytest.mark.parametrize("reid_state", ["fit", "keep"])
def test_adding_and_dropping_modes_keeps_the_forecast_continuous(reid_state):
    rng = np.random.default_rng(2)
    comps = [(0.1, 0.2, 0.0), (0.23, 0.05, 1.0), (0.37, 0.03, 0.0)]

    def signal(t):
        return sum(a * math.sin(2 * math.pi * f * t + p) for f, a, p in comps)

    def identified(idx, t_ref, amp_scale=1.0):
        """What an identification at t_ref reports for the given components (sine phase at t_ref)."""
        return modeset([comps[i][0] for i in idx], [comps[i][1] * amp_scale for i in idx],
                       [2 * math.pi * comps[i][0] * t_ref + comps[i][2] for i in idx], 0.0, t_ref)

    obs = AxisObserver(1e-5, 1e-5, reid_state=reid_state)
    obs.set_axis_modes(identified([0, 1], 0.0))
    t = 0.0
    for _ in range(300):
        t += 1 / 30
        obs.update_scalar(t, signal(t) + rng.normal(0, 0.002))
    tau = np.linspace(0.0, 0.05, 6)  # the first 50 ms: the value is continuous, the slope changes by the
    before = obs.forecast_scalar(tau)[0]  # changed modes' ωA at most
    # add the 0.37 Hz mode (identified with 3 % amplitude error, 10 ms before the observer time)
    counts = obs.set_axis_modes(identified([0, 1, 2], t - 0.01, 1.03))
    assert counts == {"kept": 2, "added": 1, "dropped": 0}
    after = obs.forecast_scalar(tau)[0]
    assert abs(after[0] - before[0]) < 1e-9
    assert np.max(np.abs(after - before)) < 0.01
    # drop the 0.23 Hz mode
    before = after
    counts = obs.set_axis_modes(identified([0, 2], t))
    assert counts == {"kept": 2, "added": 0, "dropped": 1}
    after = obs.forecast_scalar(tau)[0]
    assert abs(after[0] - before[0]) < 1e-9
    assert np.max(np.abs(after - before)) < 0.01
    assert obs.n_modes == 2


def test_mode_management_resets_only_new_covariance_blocks():
    obs = AxisObserver(1e-4, 1e-4)
    obs.set_axis_modes(modeset([0.1, 0.2], [0.2, 0.1], [0.0, 0.0]))
    t = 0.0
    for _ in range(100):
        t += 0.033
        obs.update_scalar(t, 0.2 * math.sin(2 * math.pi * 0.1 * t))
    _, p_old = obs.axis_state(0)
    # 0.2 Hz kept (now first, the stronger one), 0.1 Hz dropped, 0.45 Hz new
    obs.set_axis_modes(modeset([0.2, 0.45], [0.3, 0.01], [0.0, 0.0], residual_rms=0.01, t_ref=t))
    _, p_new = obs.axis_state(0)
    assert np.allclose(p_new[0:2, 0:2], p_old[2:4, 2:4])  # kept block (same frequency, no rescale)
    assert np.allclose(p_new[2:4, 2:4], np.diag([1e-4, (2 * np.pi * 0.45) ** 2 * 1e-4]))  # fresh block
    assert np.allclose(p_new[0:2, 2:4], 0.0)
    assert p_new[-1, -1] >= p_old[-1, -1]


def test_point_mean_of_all_axes_equals_the_forecast():
    obs = DeckObserver(2)
    obs.set_modes(0, modeset([0.1, 0.2], [0.2, 0.1], [0.3, 1.0], offset=0.01))
    obs.set_modes(1, modeset([0.083], [0.2], [2.0], offset=-0.02))
    for k in range(50):
        obs.update(0.03 * k, (0.1, 0.05))
    obs.set_modes(0, modeset([0.1, 0.2, 0.3], [0.2, 0.1, 0.05], [0.3, 1.0, 0.1], 0.01, t_ref=1.5))  # with fade-out
    for tau in (0.0, 0.37, 1.0):
        expect = [float(obs.forecast(a, np.array([tau]), with_var=False)[0][0]) for a in range(2)]
        assert np.allclose(obs.mean_at(tau), expect, atol=1e-14)


@pytest.mark.parametrize("reid_state", ["fit", "keep"])
def test_re_identification_with_unchanged_frequencies_equals_the_full_mode_management(reid_state):
    """A linear re-fit (same frequencies, same order) is written in place; the result is bit for bit what the
    general mode management (manage_modes and a new layout) gives."""
    rng = np.random.default_rng(5)
    fast = DeckObserver(2, 1e-5, 1e-5, reid_state=reid_state)
    full = DeckObserver(2, 1e-5, 1e-5, reid_state=reid_state)
    for a, m in enumerate((4, 5)):
        ms = modeset(np.sort(rng.uniform(0.05, 0.3, m)), rng.uniform(0.01, 0.1, m), rng.uniform(0, 6, m), 0.01)
        fast.set_modes(a, ms)
        full.set_modes(a, ms)
    t = 0.0
    for k in range(1200):
        t += 1 / 30 + rng.uniform(-0.003, 0.003)
        y = rng.normal(0, 0.05, 2)
        fast.update(t, y)
        full.update(t, y)
        if k % 150 == 75:
            a = k % 2
            f = fast.freq_hz[a].copy()
            ms = modeset(f, rng.uniform(0.01, 0.1, len(f)), rng.uniform(0, 6, len(f)), rng.normal(0, 0.01), t - 0.4)
            counts = fast.set_modes(a, ms)
            before = full.value(a)
            expect = full._remodel(a, ms, full.t_s - ms.t_ref_s, 1.0)
            full.jump[a] = before - float(full.h[a] @ full.x)
            full.jump_t[a] = full.t_s
            assert counts == expect == {"kept": len(f), "added": 0, "dropped": 0}
            assert np.array_equal(fast.x, full.x) and np.array_equal(fast.p, full.p)
            assert fast.jump[a] == full.jump[a]
