"""Sea generator: deck roll, pitch and heave, and camera-like observations of them.

Two seas (DESIGN.md §7, paper §IV):

- :func:`paper_harsh` — the paper's harsh multi-sine deck: 4–5 modes per axis, roll modes up to 0.28 rad
  around 0.08–0.14 Hz (the authors' Gazebo generator), tilt up to 0.5 rad, incommensurate frequencies so
  that brief near-zero-tilt windows exist.
- :func:`irregular` — a broadband sea: a JONSWAP wave spectrum (Hasselmann et al. 1973, DNV-RP-C205 §3.5.5)
  discretised into many components with seeded random phases and jittered frequencies (so the record does not
  repeat), passed through a second-order roll and pitch response (natural frequency, damping) of the hull to
  the wave slope, plus heave.

Both are :class:`MultiSineSea` objects: b(t) = b_off + Σ A sin(2π f t + φ) per axis (paper eq. 1).

:func:`camera_observations` samples a sea as a camera would see it: ~30 Hz with timestamp jitter, dropped
frames, Gaussian noise (≈0.3°) and rare outliers of a few degrees.

This module is part of the SITL stub: it must never import ``companion.pipeline``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G_M_S2 = 9.80665


@dataclass(frozen=True)
class AxisModes:
    """Sinusoidal modes of one axis: b(t) = offset + Σ amp_i sin(2π freq_hz_i t + phase_rad_i)."""

    freq_hz: tuple[float, ...]
    amp: tuple[float, ...]
    phase_rad: tuple[float, ...]
    offset: float = 0.0

    def sample(self, t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        out = np.full(t.shape, self.offset, dtype=float)
        for f, a, p in zip(self.freq_hz, self.amp, self.phase_rad):
            out += a * np.sin(2.0 * np.pi * f * t + p)
        return out

    def rate(self, t_s: np.ndarray) -> np.ndarray:
        """Time derivative db/dt at ``t_s`` (units of the axis per second)."""
        t = np.asarray(t_s, dtype=float)
        out = np.zeros(t.shape, dtype=float)
        for f, a, p in zip(self.freq_hz, self.amp, self.phase_rad):
            w = 2.0 * np.pi * f
            out += a * w * np.cos(w * t + p)
        return out

    def scaled(self, k: float) -> "AxisModes":
        return AxisModes(self.freq_hz, tuple(a * k for a in self.amp), self.phase_rad, self.offset * k)


@dataclass(frozen=True)
class DeckMotion:
    """Sampled deck motion: times (s), roll b4 and pitch b5 (rad, pad relative to the world horizontal), heave
    (NED z offset of the pad centre from its mean, metres, down positive)."""

    t_s: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    heave_m: np.ndarray

    @property
    def tilt_rad(self) -> np.ndarray:
        return np.arccos(np.clip(np.cos(self.roll_rad) * np.cos(self.pitch_rad), -1.0, 1.0))


@dataclass(frozen=True)
class MultiSineSea:
    """A deck whose roll, pitch and heave are sums of sinusoids (paper eq. 1)."""

    name: str
    roll: AxisModes
    pitch: AxisModes
    heave: AxisModes

    def sample(self, t_s: np.ndarray) -> DeckMotion:
        t = np.asarray(t_s, dtype=float)
        return DeckMotion(t, self.roll.sample(t), self.pitch.sample(t), self.heave.sample(t))


def _max_tilt(roll: AxisModes, pitch: AxisModes, duration_s: float = 1800.0) -> float:
    t = np.arange(0.0, duration_s, 0.05)
    return float(np.max(np.arccos(np.clip(np.cos(roll.sample(t)) * np.cos(pitch.sample(t)), -1, 1))))


def paper_harsh(seed: int = 0, max_tilt_rad: float = 0.5) -> MultiSineSea:
    """The paper's harsh multi-sine deck (4 roll and 5 pitch modes, heave 0.28 m).

    Frequencies and relative amplitudes are fixed (after the authors' Gazebo generator: dominant roll
    0.28 rad at 0.10 Hz); phases are drawn from ``seed``.  Amplitudes are scaled so that the largest tilt
    over 30 minutes is ``max_tilt_rad``.
    """
    rng = np.random.default_rng(seed)
    roll_f = (0.100, 0.137, 0.211, 0.323)
    roll_a = (0.28, 0.12, 0.07, 0.04)
    pitch_f = (0.083, 0.119, 0.173, 0.262, 0.389)
    pitch_a = (0.20, 0.10, 0.06, 0.04, 0.025)
    roll = AxisModes(roll_f, roll_a, tuple(rng.uniform(-np.pi, np.pi, len(roll_f))))
    pitch = AxisModes(pitch_f, pitch_a, tuple(rng.uniform(-np.pi, np.pi, len(pitch_f))))
    k = max_tilt_rad / _max_tilt(roll, pitch)
    heave = AxisModes((0.095, 0.150), (0.28, 0.08), tuple(rng.uniform(-np.pi, np.pi, 2)))
    return MultiSineSea("paper-harsh", roll.scaled(k), pitch.scaled(k), heave)


def calm(seed: int = 0) -> MultiSineSea:
    """A gentle deck: the harsh sea's shape at 0.08 rad maximum tilt and a fifth of its heave."""
    harsh = paper_harsh(seed, max_tilt_rad=0.08)
    return MultiSineSea("calm", harsh.roll, harsh.pitch, harsh.heave.scaled(0.2))


def jonswap_spectrum(omega_rad_s: np.ndarray, hs_m: float, tp_s: float, gamma: float = 3.3) -> np.ndarray:
    """JONSWAP wave-elevation spectrum S(ω) in m²·s/rad (DNV-RP-C205 eq. 3.5.5.1, Pierson–Moskowitz scaled)."""
    w = np.asarray(omega_rad_s, dtype=float)
    wp = 2.0 * np.pi / tp_s
    sigma = np.where(w <= wp, 0.07, 0.09)
    a_gamma = 1.0 - 0.287 * np.log(gamma)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        pm = 5.0 / 16.0 * hs_m**2 * wp**4 * w**-5.0 * np.exp(-1.25 * (w / wp) ** -4.0)
        s = a_gamma * pm * gamma ** np.exp(-0.5 * ((w - wp) / (sigma * wp)) ** 2)
    return np.where(w > 0, s, 0.0)


def irregular(
    seed: int = 0,
    hs_m: float = 3.5,
    tp_s: float = 9.0,
    heading_rad: float = math.radians(60.0),
    roll_natural_s: float = 7.0,
    pitch_natural_s: float = 5.0,
    damping: float = 0.15,
    roll_std_rad: float = 0.10,
    components: int = 160,
) -> MultiSineSea:
    """A broadband deck from a JONSWAP sea through a second-order hull response.

    Wave component i has elevation amplitude a_i = sqrt(2 S(ω_i) Δω) and slope amplitude k_i a_i with
    k_i = ω_i²/g (deep water).  Roll sees the slope times sin(heading), pitch times cos(heading), each through
    H(ω) = ω_n² / (ω_n² − ω² + 2jζω_nω).  Roll is then scaled to ``roll_std_rad`` and pitch by the same
    factor.  Frequencies are jittered within their bins so the record does not repeat.
    """
    rng = np.random.default_rng(seed)
    wp = 2.0 * np.pi / tp_s
    edges = np.linspace(0.35 * wp, 3.5 * wp, components + 1)
    dw = np.diff(edges)
    w = edges[:-1] + rng.uniform(0.0, 1.0, components) * dw
    a = np.sqrt(2.0 * jonswap_spectrum(w, hs_m, tp_s) * dw)
    slope = a * w**2 / G_M_S2
    phase = rng.uniform(-np.pi, np.pi, components)

    def response(wn: float) -> np.ndarray:
        return wn**2 / (wn**2 - w**2 + 2j * damping * wn * w)

    hr = response(2.0 * np.pi / roll_natural_s) * slope * math.sin(heading_rad)
    hp = response(2.0 * np.pi / pitch_natural_s) * slope * math.cos(heading_rad)
    roll_std = math.sqrt(0.5 * float(np.sum(np.abs(hr) ** 2)))
    k = roll_std_rad / roll_std
    f = tuple(w / (2.0 * np.pi))
    roll = AxisModes(f, tuple(np.abs(hr) * k), tuple(phase + np.angle(hr)))
    pitch = AxisModes(f, tuple(np.abs(hp) * k), tuple(phase + np.angle(hp)))
    heave = AxisModes(f, tuple(a), tuple(phase))
    return MultiSineSea("irregular", roll, pitch, heave)


SEAS = {"paper-harsh": paper_harsh, "calm": calm, "irregular": irregular}


def make_sea(name: str, seed: int = 0) -> MultiSineSea:
    """A named sea (``paper-harsh``, ``calm``, ``irregular``) with its seed."""
    try:
        return SEAS[name](seed)
    except KeyError:
        raise ValueError(f"unknown sea {name!r}; known: {', '.join(SEAS)}") from None


@dataclass(frozen=True)
class CameraObservations:
    """What a camera-based pose pipeline delivers: capture times, observed roll/pitch (rad; NaN = dropped
    frame), the truth at the same times, and which samples are outliers."""

    t_s: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    true_roll_rad: np.ndarray
    true_pitch_rad: np.ndarray
    outlier: np.ndarray


def camera_observations(
    sea: MultiSineSea,
    duration_s: float,
    seed: int = 0,
    t_start_s: float = 0.0,
    rate_hz: float = 30.0,
    jitter_s: float = 0.004,
    drop_fraction: float = 0.05,
    noise_rad: float = math.radians(0.3),
    outlier_fraction: float = 0.003,
    outlier_rad: float = math.radians(4.0),
) -> CameraObservations:
    """Camera-like observations of ``sea`` over ``[t_start_s, t_start_s + duration_s)``.

    Frames at ``rate_hz`` with Gaussian timestamp jitter (σ ``jitter_s``, times kept increasing), a fraction
    ``drop_fraction`` dropped (NaN, in short bursts as well as singly), white noise σ ``noise_rad`` and a
    fraction ``outlier_fraction`` of outliers of ±``outlier_rad`` (uniform in [0.5, 1] of it).
    """
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * rate_hz))
    t = t_start_s + np.arange(n) / rate_hz + rng.normal(0.0, jitter_s, n)
    t = np.maximum.accumulate(t)
    t[1:] = np.maximum(t[1:], t[:-1] + 1e-4)
    truth = sea.sample(t)
    roll = truth.roll_rad + rng.normal(0.0, noise_rad, n)
    pitch = truth.pitch_rad + rng.normal(0.0, noise_rad, n)
    outlier = rng.random(n) < outlier_fraction
    k = int(outlier.sum())
    roll[outlier] += rng.choice([-1.0, 1.0], k) * rng.uniform(0.5, 1.0, k) * outlier_rad
    pitch[outlier] += rng.choice([-1.0, 1.0], k) * rng.uniform(0.5, 1.0, k) * outlier_rad
    # Drops: half single frames, half bursts of 2-6 frames.
    dropped = rng.random(n) < drop_fraction / 2
    starts = np.flatnonzero(rng.random(n) < drop_fraction / 2 / 4)
    for s in starts:
        dropped[s : s + rng.integers(2, 7)] = True
    roll[dropped] = np.nan
    pitch[dropped] = np.nan
    return CameraObservations(t, roll, pitch, truth.roll_rad, truth.pitch_rad, outlier & ~dropped)


def write_deck_csv(path: str, obs: CameraObservations, comment: str = "") -> None:
    """Write observations as the deck-motion CSV that ``companion predict`` reads (NaN cells left empty)."""
    with open(path, "w", encoding="utf-8") as fh:
        if comment:
            for line in comment.splitlines():
                fh.write(f"# {line}\n")
        fh.write("t_s,roll_rad,pitch_rad,true_roll_rad,true_pitch_rad\n")
        for row in zip(obs.t_s, obs.roll_rad, obs.pitch_rad, obs.true_roll_rad, obs.true_pitch_rad):
            fh.write(",".join("" if not np.isfinite(v) else f"{v:.6f}" for v in row) + "\n")


# ---------------------------------------------------------------------------------------------------------------
# Added for the SITL world: a slowly drifting spectrum, fast scalar evaluation with rates, heave handling.


class DriftingSea:
    """A :class:`MultiSineSea` whose spectrum drifts slowly (non-stationary sea).

    Mode i of every axis has amplitude and frequency modulated with period ``period_s`` (Ω = 2π/period_s):
    a_i(t) = A_i (1 + d_a sin(Ωt + χ_i)),  f_i(t) = F_i (1 + d_f sin(Ωt + ψ_i)),
    and phase θ_i(t) = φ_i + 2π F_i [t − (d_f/Ω)(cos(Ωt + ψ_i) − cos ψ_i)] (the integral of 2π f_i), so that
    b(t) = b_off + Σ a_i(t) sin θ_i(t)  and  db/dt = Σ [a_i'(t) sin θ_i + a_i(t) 2π f_i(t) cos θ_i].
    With ``period_s`` = 0 (or both fractions 0) this is exactly the base sea (paper eq. 1).  Heave is scaled by
    ``heave_scale``.  χ_i, ψ_i are drawn from ``seed``.

    Units: roll/pitch rad (pad relative to the world horizontal), heave m (NED z of the pad centre, down positive).
    """

    def __init__(self, base: MultiSineSea, period_s: float = 0.0, freq_fraction: float = 0.0,
                 amp_fraction: float = 0.0, heave_scale: float = 1.0, seed: int = 0):
        self.base = base
        self.name = base.name
        axes = (base.roll, base.pitch, base.heave.scaled(heave_scale))
        self._counts = [len(a.freq_hz) for a in axes]
        self._f = np.concatenate([np.asarray(a.freq_hz, float) for a in axes])
        self._a = np.concatenate([np.asarray(a.amp, float) for a in axes])
        self._p = np.concatenate([np.asarray(a.phase_rad, float) for a in axes])
        self._off = np.array([a.offset for a in axes])
        self._seg = np.repeat(np.arange(3), self._counts)
        drift = period_s > 0 and (freq_fraction > 0 or amp_fraction > 0)
        self._omega = 2.0 * math.pi / period_s if drift else 0.0
        self._df = freq_fraction if drift else 0.0
        self._da = amp_fraction if drift else 0.0
        rng = np.random.default_rng(seed + 7919)
        n = self._f.size
        self._psi = rng.uniform(-math.pi, math.pi, n)
        self._chi = rng.uniform(-math.pi, math.pi, n)

    def state(self, t_s: float) -> tuple[float, float, float, float, float, float]:
        """(roll_rad, pitch_rad, heave_m, roll_rate_rad_s, pitch_rate_rad_s, heave_rate_m_s) at time ``t_s``."""
        t = float(t_s)
        if self._f.size <= 48:
            return self._state_scalar(t)
        return self._state_vector(t)

    def _state_vector(self, t: float) -> tuple[float, float, float, float, float, float]:
        w2 = 2.0 * math.pi * self._f
        if self._omega:
            om = self._omega
            s_psi = np.sin(om * t + self._psi)
            theta = self._p + w2 * (t - (self._df / om) * (np.cos(om * t + self._psi) - np.cos(self._psi)))
            a = self._a * (1.0 + self._da * np.sin(om * t + self._chi))
            a_dot = self._a * self._da * om * np.cos(om * t + self._chi)
            f_now = w2 * (1.0 + self._df * s_psi)
        else:
            theta = self._p + w2 * t
            a = self._a
            a_dot = 0.0
            f_now = w2
        s, c = np.sin(theta), np.cos(theta)
        val = np.bincount(self._seg, a * s, minlength=3) + self._off
        rate = np.bincount(self._seg, a_dot * s + a * f_now * c, minlength=3)
        return (float(val[0]), float(val[1]), float(val[2]), float(rate[0]), float(rate[1]), float(rate[2]))

    def _state_scalar(self, t: float) -> tuple[float, float, float, float, float, float]:
        """Same as the vectorised path, in plain floats (faster for a few modes: the lockstep world's hot loop).
        The per-mode constants (A_i d_a Ω, cos ψ_i), d_f/Ω and Ωt are computed once: the same products as above."""
        om, df, da = self._omega, self._df, self._da
        modes = self.__dict__.get("_modes")
        if modes is None:
            modes = self._modes = list(zip(self._seg.tolist(), (2.0 * math.pi * self._f).tolist(), self._a.tolist(),
                                           self._p.tolist(), self._psi.tolist(), self._chi.tolist(),
                                           np.cos(self._psi).tolist(), (self._a * da * om).tolist()))
            self._off_list = [float(v) for v in self._off]
        val = list(self._off_list)
        rate = [0.0, 0.0, 0.0]
        sin, cos = math.sin, math.cos
        if om:
            omt = om * t
            k = df / om
            for seg, w2, a0, p0, psi, chi, cpsi, a0_da_om in modes:
                arg = omt + psi
                theta = p0 + w2 * (t - k * (cos(arg) - cpsi))
                argc = omt + chi
                a = a0 * (1.0 + da * sin(argc))
                s_, c_ = sin(theta), cos(theta)
                val[seg] += a * s_
                rate[seg] += (a0_da_om * cos(argc)) * s_ + a * (w2 * (1.0 + df * sin(arg))) * c_
        else:
            for seg, w2, a0, p0, _psi, _chi, _cpsi, _a0_da_om in modes:
                theta = p0 + w2 * t
                s_, c_ = sin(theta), cos(theta)
                val[seg] += a0 * s_
                rate[seg] += 0.0 * s_ + a0 * w2 * c_
        return (val[0], val[1], val[2], rate[0], rate[1], rate[2])

    def sample(self, t_s: np.ndarray) -> DeckMotion:
        """Vectorised over times (for plots and tests)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.array([self.state(ti)[:3] for ti in t]).reshape(-1, 3)
        return DeckMotion(t, out[:, 0], out[:, 1], out[:, 2])


def scenario_sea(model: str, seed: int = 0, max_tilt_deg: float = 0.0, heave_scale: float = 1.0,
                 drift_period_s: float = 0.0, drift_freq_fraction: float = 0.0,
                 drift_amp_fraction: float = 0.0) -> DriftingSea:
    """The sea of a SITL scenario: a named model (``max_tilt_deg`` > 0 rescales ``paper-harsh``/``calm``), heave
    scaled by ``heave_scale``, wrapped in a :class:`DriftingSea`."""
    if model in ("paper-harsh", "calm") and max_tilt_deg > 0:
        base = paper_harsh(seed, max_tilt_rad=math.radians(max_tilt_deg))
        if model == "calm":
            base = MultiSineSea("calm", base.roll, base.pitch, base.heave.scaled(0.2))
    else:
        base = make_sea(model, seed)
    return DriftingSea(base, drift_period_s, drift_freq_fraction, drift_amp_fraction, heave_scale, seed)
