"""Mode identification of one deck axis: frequencies, amplitudes and phases of its sinusoids (paper §III-A).

Model (paper eq. 1), written relative to a reference time ``t_ref_s`` (the end of the window)::

    b(t) = offset + Σ_i amp_i · sin(2π freq_hz_i · (t − t_ref_s) + phase_rad_i)

This is the **sine convention** used everywhere in the forecaster: ``phase_rad`` is the phase of a *sine* at
``t_ref_s``.  The observer state of a mode at ``t_ref_s`` is then ``[amp·sin(phase), ω·amp·cos(phase)]``
(paper eq. 5, ω = 2π·freq_hz); :func:`mode_state` does that conversion and the tests pin it.

Pipeline (:func:`identify_modes`), for camera samples that arrive at ~30 Hz with jitter, drops and outliers:

1. **Uniform grid** — the valid samples are averaged into bins of width 1/f_g, f_g = min(fit_rate_hz, the data's
   own rate); each bin keeps the mean time and mean value of its samples (this removes the timestamp jitter the
   paper blames for mis-identified modes and averages the noise).  Empty bins (dropped frames) are left out of
   the least-squares fit and linearly interpolated for the FFT.  The averaging attenuates a mode by the
   Dirichlet gain of the bin (:func:`bin_gain`, 1 % at 0.39 Hz for 5 Hz bins of 30 Hz data); the identified
   amplitudes are divided by it.
2. **FFT** — Hann-windowed, zero-padded FFT of the gridded window: amplitude spectrum in signal units (window
   gain corrected).  :func:`fft_peaks` lists its local maxima in the search band, gated at ``amp_gate × max``
   (paper eq. 2), with sidelobe twins (a weaker maximum in the main lobe or at sidelobe level next to a
   stronger one) merged into the stronger one; phases are converted to the sine convention.
3. **Joint refinement beyond the bin** — with a short window (the FFT bin is 1/T = 0.05 Hz at 20 s) close modes
   such as 0.083/0.119 Hz share one FFT peak, so peak-picking alone cannot separate them.  The modes are found
   greedily and refined *jointly*: start from the FFT peaks (and the previous identification's frequencies),
   fit all frequencies by nonlinear least squares with the amplitudes and phases solved linearly (variable
   projection, Golub & Pereyra 1973, Kaufman's Jacobian, Levenberg–Marquardt steps), then try to grow the
   model — add the strongest peak of the *residual* spectrum, or split a strong mode into two close ones
   (a pair the short window merged) — refit jointly, and keep the best trial only if it pays for its three
   parameters (Bayesian information criterion); stop at ``max_modes``.  A small ridge on the amplitudes keeps
   two modes from collapsing onto one frequency with huge opposite amplitudes.  With ``cold_start`` a second
   search from the FFT peaks alone runs too and the lower BIC wins (the previous frequencies can trap the fit
   while the window is short).
4. **Robust pass** — bins whose residual exceeds 5 robust σ (outliers) are removed and the fit repeated once.

Everything here is pure numpy: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import lapack

_dpotrf = lapack.dpotrf
_dpotrs = lapack.dpotrs
TWO_PI = 2.0 * math.pi
LM_REL_TOL = 1e-7  # Levenberg–Marquardt stops when a step improves the cost by less than this fraction
SCREEN_ITERS = 2  # LM iterations a growth trial gets before the best one is refined fully (same fits as 4)


@dataclass(frozen=True)
class ModeSet:
    """Identified modes of one axis, sine convention relative to ``t_ref_s`` (see the module docstring).

    ``residual_rms`` is the RMS of the gridded fit residual (axis units); ``noise_var`` is the variance of the
    white measurement noise of the *raw* samples, estimated from successive differences (robust, MAD);
    ``signal_std`` is the standard deviation of the valid samples in the window; ``window_s`` the span used.
    """

    t_ref_s: float
    freq_hz: np.ndarray
    amp: np.ndarray
    phase_rad: np.ndarray
    offset: float
    residual_rms: float = 0.0
    noise_var: float = 0.0
    signal_std: float = 0.0
    window_s: float = 0.0
    # Bayesian information criterion of the search's fit before the robust pass (identify_modes; inf
    # otherwise): lets a caller compare two searches on the same window as identify_modes' cold start does
    bic: float = math.inf

    @property
    def n_modes(self) -> int:
        return int(len(self.freq_hz))

    def sample(self, t_s: np.ndarray) -> np.ndarray:
        """b(t) of the identified model (eq. 1) at absolute times ``t_s``."""
        tau = np.asarray(t_s, dtype=float) - self.t_ref_s
        out = np.full(tau.shape, self.offset, dtype=float)
        for f, a, p in zip(self.freq_hz, self.amp, self.phase_rad):
            out += a * np.sin(TWO_PI * f * tau + p)
        return out


def mode_state(amp: float, phase_rad: float, freq_hz: float) -> tuple[float, float]:
    """Observer state of one mode (paper eq. 5): ``[A sin Φ, 2π f A cos Φ]`` for b = A sin Φ."""
    w = TWO_PI * freq_hz
    return amp * math.sin(phase_rad), w * amp * math.cos(phase_rad)


def state_amp_phase(v1: np.ndarray, v2: np.ndarray, omega_rad_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`mode_state`: A = ‖(v1, v2/ω)‖, Φ = atan2(ω v1, v2) (atan2 keeps the quadrant)."""
    return np.hypot(v1, v2 / omega_rad_s), np.arctan2(omega_rad_s * v1, v2)


# --------------------------------------------------------------------------------------------------------------
# 1. uniform grid


def grid_samples(t_s: np.ndarray, y: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Average the valid samples into bins of width 1/rate_hz ending at the last sample.

    Returns ``(tg, yg, filled)``: bin mean times (bin centres for empty bins), bin mean values (linearly
    interpolated for empty bins) and a boolean mask of the bins that hold at least one sample.
    """
    ok = np.isfinite(y)
    t = t_s[ok]
    v = y[ok]
    dt = 1.0 / rate_hz
    t_end = t[-1]
    nbins = int(math.floor((t_end - t[0]) / dt)) + 1
    # bin 0 is the last one (ending at t_end), counted backwards, then reversed
    idx = nbins - 1 - np.minimum(((t_end - t) / dt).astype(np.int64), nbins - 1)
    counts = np.bincount(idx, minlength=nbins).astype(float)
    sum_t = np.bincount(idx, weights=t, minlength=nbins)
    sum_v = np.bincount(idx, weights=v, minlength=nbins)
    filled = counts > 0
    centres = t_end - (nbins - 1 - np.arange(nbins) + 0.5) * dt
    tg = np.where(filled, sum_t / np.maximum(counts, 1.0), centres)
    yg = np.empty(nbins)
    yg[filled] = sum_v[filled] / counts[filled]
    if not filled.all():
        yg[~filled] = np.interp(tg[~filled], tg[filled], yg[filled])
    return tg, yg, filled


def median(x: np.ndarray) -> float:
    """Median of a 1-D array of *finite* values (the same number as ``np.median``, by one ``np.partition``:
    ``np.median``'s generic machinery costs ten times more on the few hundred samples used here)."""
    n = len(x)
    if n == 0:
        return math.nan
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return 0.5 * (float(part[k - 1]) + float(part[k]))


def data_rate_hz(t_s: np.ndarray) -> float:
    """The data's own sample rate: 1 / median spacing of the timestamps (finite and positive)."""
    d = np.diff(t_s)
    d = d[d > 0]
    if len(d) == 0:
        return float("inf")
    return 1.0 / median(d)


def noise_variance(y: np.ndarray) -> float:
    """White-noise variance of raw samples from second differences: (1.4826 · MAD(Δ²y))² / 6.

    Robust to outliers and dropped samples (triples with a NaN are skipped); the smooth signal contributes
    only ω²AΔt² per step, far below the camera noise at camera rates.
    """
    d = y[2:] - 2.0 * y[1:-1] + y[:-2]
    d = d[np.isfinite(d)]
    if len(d) < 3:
        return 0.0
    mad = median(np.abs(d - median(d)))
    return (1.4826 * mad) ** 2 / 6.0


# --------------------------------------------------------------------------------------------------------------
# 2. FFT


@dataclass(frozen=True)
class Spectrum:
    """One-sided amplitude spectrum of a uniformly sampled window (signal units; Hann, zero padded)."""

    freq_hz: np.ndarray
    amp: np.ndarray
    phase_rad: np.ndarray  # sine convention, at the window's centre sample
    bin_hz: float  # true resolution 1/T (not the zero-padded spacing)
    half_span_s: float  # from the centre sample to the last one, (n − 1) / (2 f_s)


def amplitude_spectrum(y: np.ndarray, rate_hz: float, pad: int = 8) -> Spectrum:
    """Hann-windowed, zero-padded FFT of uniform samples ``y`` (the last sample at τ = 0).

    Amplitude = 2|Y|/Σw (exact for a sinusoid on a bin).  Phase is converted to the sine convention at the
    centre sample (where the symmetric window leaves it unbiased even off the bin): numpy's FFT phase θ refers
    to a cosine at sample 0, so the sine phase there is θ + π/2, and at the centre, (n−1)/(2f_s) later,
    θ + π/2 + 2π f (n−1)/(2 f_s).  :func:`fft_peaks` advances it to the last sample with the refined frequency.
    """
    n = len(y)
    w = np.hanning(n)
    nfft = 1 << int(math.ceil(math.log2(max(n * pad, 16))))
    spec = np.fft.rfft((y - y.mean()) * w, nfft)
    f = np.fft.rfftfreq(nfft, 1.0 / rate_hz)
    amp = 2.0 * np.abs(spec) / w.sum()
    half = (n - 1) / (2.0 * rate_hz)
    phase = np.angle(spec) + 0.5 * math.pi + TWO_PI * f * half
    phase = (phase + math.pi) % TWO_PI - math.pi
    return Spectrum(f, amp, phase, rate_hz / n, half)


def fft_peaks(spec: Spectrum, amp_gate: float, min_freq_hz: float, max_freq_hz: float,
              max_peaks: int) -> list[tuple[float, float, float]]:
    """Local maxima of the spectrum in [min_freq_hz, max_freq_hz] as (freq_hz, amp, phase_rad), strongest first;
    the phase is the sine phase at the window's last sample.

    Gated at ``amp_gate × max`` (paper eq. 2); a maximum within 1.5 bins (1/T) of a stronger one, or within
    3.5 bins and below the Hann window's sidelobe level (4 % of it), is a sidelobe twin of it and is merged
    (dropped).  The frequency of each peak is refined by a parabola through
    the log amplitudes of the three highest zero-padded samples.
    """
    a = spec.amp
    band = (spec.freq_hz >= min_freq_hz) & (spec.freq_hz <= max_freq_hz)
    interior = np.zeros_like(band)
    interior[1:-1] = (a[1:-1] >= a[:-2]) & (a[1:-1] > a[2:])
    cand = np.flatnonzero(band & interior)
    if len(cand) == 0:
        return []
    cand = cand[np.argsort(-a[cand])]
    top = a[cand[0]]
    df = spec.freq_hz[1] - spec.freq_hz[0]
    peaks: list[tuple[float, float, float]] = []
    for k in cand:
        if a[k] < amp_gate * top:
            break
        la, lb, lc = np.log(a[k - 1:k + 2] + 1e-300)
        den = la - 2 * lb + lc
        off = 0.5 * (la - lc) / den if den < 0 else 0.0
        f = spec.freq_hz[k] + off * df
        # sidelobe twin of a stronger peak: within 1.5 bins (main lobe), or within 3.5 bins and under the Hann
        # sidelobe level (−31 dB ≈ 0.03 of it)
        if any(abs(f - p[0]) < 1.5 * spec.bin_hz or (abs(f - p[0]) < 3.5 * spec.bin_hz and a[k] < 0.04 * p[1])
               for p in peaks):
            continue
        ph = spec.phase_rad[k] + TWO_PI * f * spec.half_span_s
        peaks.append((float(f), float(a[k]), float((ph + math.pi) % TWO_PI - math.pi)))
        if len(peaks) >= max_peaks:
            break
    return peaks


# --------------------------------------------------------------------------------------------------------------
# 3. variable-projection least squares


class _VarPro:
    """Residual and Jacobian of y ≈ X(ω) c with c solved linearly (Golub–Pereyra; Kaufman's Jacobian).

    X = [1, cos ω_1τ, sin ω_1τ, …]; c minimises ‖y − Xc‖² + ridge·‖c_osc‖² (offset not penalised), solved by
    the normal equations (G = XᵀX + ridge·I_osc, Cholesky factor kept for the Jacobian).  Without the small
    ridge two modes can collapse onto one frequency with huge opposite amplitudes (which imitates a beat) and
    trap the fit.  X is held transposed (``xt``, one contiguous row per column of X): the trigonometric
    functions are written straight into it, and every product is one BLAS call.
    """

    def __init__(self, tau: np.ndarray, y: np.ndarray, ridge: float = 0.0):
        self.tau = np.ascontiguousarray(tau, dtype=float)
        self.y = np.ascontiguousarray(y, dtype=float)
        self.ridge = ridge

    def solve(self, w: np.ndarray) -> None:
        w = np.asarray(w, dtype=float)
        m = 2 * len(w) + 1
        xt = np.empty((m, len(self.tau)))
        xt[0] = 1.0
        ph = np.multiply.outer(w, self.tau)
        np.cos(ph, out=xt[1::2])
        np.sin(ph, out=xt[2::2])
        g = xt @ xt.T
        g.flat[m + 1::m + 1] += self.ridge
        cf, info = _dpotrf(g, lower=0, clean=0, overwrite_a=1)
        if info != 0:
            # not positive definite (degenerate frequencies and no ridge): least squares through the SVD
            self._pinv = np.linalg.pinv(xt @ xt.T + np.diag(np.r_[0.0, np.full(m - 1, self.ridge)]))
            self._cf = None
            c = self._pinv @ (xt @ self.y)
        else:
            self._cf = cf
            c, _ = _dpotrs(cf, xt @ self.y)
        self.xt, self.c = xt, c
        self.res = self.y - c @ xt
        co = c[1:]
        self.cost = float(self.res @ self.res + self.ridge * (co @ co))

    def _gsolve(self, b: np.ndarray) -> np.ndarray:
        if self._cf is None:
            return self._pinv @ b
        return _dpotrs(self._cf, b)[0]

    def jacobian_t(self) -> np.ndarray:
        """Kaufman's Jacobian of the residual w.r.t. ω at the last :meth:`solve`, transposed (k × n):
        Jᵀ = −(P⊥ ∂(Xc)/∂ω)ᵀ, with ∂(Xc)/∂ω_i = τ (b_i cos ω_iτ − a_i sin ω_iτ)."""
        xt, c = self.xt, self.c
        d = (xt[1::2] * c[2::2, None] - xt[2::2] * c[1::2, None]) * self.tau
        d -= self._gsolve(xt @ d.T).T @ xt
        return -d


def fit_frequencies(tau: np.ndarray, y: np.ndarray, freq_hz: np.ndarray, min_freq_hz: float,
                    max_freq_hz: float, max_iter: int = 25,
                    ridge_per_sample: float = 1e-4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint nonlinear least-squares refinement of all frequencies (variable projection + Levenberg–Marquardt).

    Amplitudes and phases are solved linearly for every trial set of frequencies (ridge
    ``ridge_per_sample × n``); the frequencies move by damped Gauss–Newton steps on Kaufman's Jacobian,
    (JᵀJ + μ diag(JᵀJ)) δω = −Jᵀr.
    Returns ``(freq_hz, coef, residual)`` with ``coef = [offset, a_1, b_1, a_2, b_2, …]`` for the model
    offset + Σ a_i cos(ω_i τ) + b_i sin(ω_i τ).
    """
    vp = _VarPro(tau, y, ridge_per_sample * len(tau))
    w = TWO_PI * np.clip(np.asarray(freq_hz, dtype=float), min_freq_hz, max_freq_hz)
    vp.solve(w)
    cost = vp.cost
    best = (w, vp.c, vp.res)
    mu = 1e-3
    k = len(w)
    for _ in range(max_iter):
        jt = vp.jacobian_t()
        a = jt @ jt.T
        grad = jt @ vp.res
        dg = a.diagonal() + 1e-12
        improved = False
        for _ in range(8):
            lhs = a.copy()
            lhs.flat[::k + 1] += mu * dg
            cf, info = _dpotrf(lhs, lower=0, clean=0, overwrite_a=1)
            if info != 0:
                mu *= 10.0
                continue
            step = -_dpotrs(cf, grad)[0]
            # converged: the Gauss–Newton model ‖r + Jδ‖² itself promises less than the stopping tolerance
            # (without this, a converged fit spends its last iteration on up to 8 rejected trial solves)
            pred = -(2.0 * (step @ grad) + step @ (a @ step))
            if pred < LM_REL_TOL * cost:
                break
            w_new = w + step
            vp.solve(w_new)
            if vp.cost < cost:
                improved = True
                break
            mu *= 10.0
        if not improved:
            break
        rel = (cost - vp.cost) / max(cost, 1e-300)
        w, cost, best = w_new, vp.cost, (w_new, vp.c, vp.res)
        mu = max(mu / 10.0, 1e-9)
        if rel < LM_REL_TOL or float(np.abs(step).max()) < 1e-5:
            break
    w, c, r = best
    return w / TWO_PI, c.copy(), r.copy()


def _linear_fit(tau: np.ndarray, y: np.ndarray, freq_hz: np.ndarray,
                ridge_per_sample: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    vp = _VarPro(tau, y, ridge_per_sample * len(tau))
    vp.solve(TWO_PI * np.asarray(freq_hz, dtype=float))
    return vp.c.copy(), vp.res.copy()


def _bic(rss: float, n: int, k_params: int, weight: float = 1.0) -> float:
    """Bayesian information criterion n·ln(RSS/n) + weight·k·ln(n) (weight > 1 penalises extra modes more:
    the binned residual is not white, so the plain BIC tends to over-fit)."""
    return n * math.log(max(rss, 1e-300) / n) + weight * k_params * math.log(n)


def _prune(freq: np.ndarray, coef: np.ndarray, bin_hz: float, amp_gate: float, min_freq_hz: float,
           max_freq_hz: float, max_amp: float) -> np.ndarray:
    """Frequencies kept: inside the band, above the amplitude gate, not a degenerate pair (amplitude above
    ``max_amp``, i.e. far beyond the signal), and no twin closer than 0.1 bin."""
    amp = np.hypot(coef[1::2], coef[2::2])
    order = np.argsort(-amp)
    keep: list[int] = []
    top = amp[order[0]] if len(order) else 0.0
    for i in order:
        if not (min_freq_hz <= freq[i] <= max_freq_hz) or amp[i] < amp_gate * top or amp[i] > max_amp:
            continue
        if any(abs(freq[i] - freq[j]) < 0.1 * bin_hz for j in keep):
            continue
        keep.append(int(i))
    return freq[np.array(keep, dtype=int)]


def identify_modes(
    t_s: np.ndarray,
    y: np.ndarray,
    *,
    fit_rate_hz: float = 5.0,
    amp_gate: float = 0.05,
    max_modes: int = 6,
    min_freq_hz: float = 0.03,
    max_freq_hz: float = 1.0,
    prior_freq_hz: np.ndarray | tuple[float, ...] = (),
    residual_candidates: int = 2,
    split_candidates: int = 2,
    bic_weight: float = 1.0,
    cold_start: bool = False,
    grow: bool = True,
) -> ModeSet | None:
    """Identify the sinusoidal modes of one axis from raw samples (NaN = missing); see the module docstring.

    ``t_s`` increasing times (s), ``y`` values (rad).  ``prior_freq_hz`` (the previous identification) seeds the
    joint fit so that persisting modes keep their identity.  The reference time is the last valid sample.
    ``residual_candidates`` / ``split_candidates``: how many residual peaks / mode splits are tried per growth
    step (more is more robust and slower).  ``cold_start``: also search from the FFT peaks alone and keep
    whichever of the two fits has the lower BIC (the forecaster does this until it is ready).  ``grow=False``
    only refines the seeds (prior and FFT peaks) without trying further modes.
    Returns ``None`` when there are too few samples (fewer than 16 filled bins).
    """
    t_s = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(y)
    if ok.sum() < 16:
        return None
    rate = min(fit_rate_hz, data_rate_hz(t_s[ok]))
    tg, yg, filled = grid_samples(t_s, y, rate)
    if filled.sum() < 16:
        return None
    t_ref = float(t_s[ok][-1])
    span = float(tg[-1] - tg[0]) + 1.0 / rate
    bin_hz = 1.0 / span
    max_f = min(max_freq_hz, 0.45 * rate)
    tau_all = tg - t_ref
    tau, yy = tau_all[filled], yg[filled]
    n = len(yy)

    spec = amplitude_spectrum(yg, rate)
    peaks = fft_peaks(spec, amp_gate, min_freq_hz, max_f, max_modes)

    sig_amp = 3.0 * float(np.std(yy)) * math.sqrt(2.0) + 1e-12

    def refine(fr: np.ndarray, iters: int = 25) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        fr_fit, c, r = fit_frequencies(tau, yy, fr, min_freq_hz, max_f, max_iter=iters)
        fr = _prune(fr_fit, c, bin_hz, amp_gate, min_freq_hz, max_f, sig_amp)
        if len(fr) == len(fr_fit):
            return fr_fit, c, r  # nothing pruned: the fit's own linear solution is the re-fit (same numbers)
        if len(fr) == 0:
            c = np.array([float(yy.mean())])
            return fr, c, yy - c[0]
        c, r = _linear_fit(tau, yy, fr)
        return fr, c, r

    def bic_of(fit: tuple[np.ndarray, np.ndarray, np.ndarray]) -> float:
        return _bic(float(fit[2] @ fit[2]), n, 3 * len(fit[0]) + 1, bic_weight)

    def search(seeds: list[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if grow or not seeds:
            for f, _, _ in peaks:
                if all(abs(f - g) > 0.5 * bin_hz for g in seeds):
                    seeds.append(f)
        freq = np.array(seeds[:max_modes])
        if len(freq) == 0:
            c = np.array([float(yy.mean())])
            return freq, c, yy - c[0]
        freq, coef, res = refine(freq)
        if not grow:
            return freq, coef, res
        # greedy growth: candidates are the strongest peaks of the residual spectrum and (split) each of the
        # strongest modes replaced by two at f ± 0.35/T (two close modes that the short window merged into
        # one); all frequencies are refitted jointly and the best trial is kept if it lowers the BIC
        for _ in range(max_modes):
            if len(freq) >= max_modes:
                break
            bic_now = bic_of((freq, coef, res))
            full_res = np.interp(tau_all, tau, res)
            rspec = amplitude_spectrum(full_res, rate)
            amps = np.hypot(coef[1::2], coef[2::2])
            top_amp = float(np.max(amps)) if len(freq) else 0.0
            trials = [np.append(freq, c[0]) for c in fft_peaks(rspec, 0.0, min_freq_hz, max_f, residual_candidates)
                      if c[1] >= amp_gate * top_amp]
            for i in np.argsort(-amps)[:split_candidates]:
                d = 0.35 * bin_hz
                if freq[i] - d >= min_freq_hz and freq[i] + d <= max_f:
                    trials.append(np.concatenate([np.delete(freq, i), [freq[i] - d, freq[i] + d]]))
            # screen the trials with a few iterations, then refine the most promising one fully
            best = None
            for fr in trials:
                trial = refine(fr, SCREEN_ITERS)
                if len(trial[0]) <= len(freq):
                    continue
                b_trial = bic_of(trial)
                if best is None or b_trial < best[0]:
                    best = (b_trial, trial)
            if best is None:
                break
            trial = refine(best[1][0])
            if len(trial[0]) <= len(freq) or bic_of(trial) >= bic_now:
                break
            freq, coef, res = trial
        return freq, coef, res

    prior = [f for f in np.asarray(prior_freq_hz, dtype=float) if min_freq_hz <= f <= max_f]
    fit = search(list(prior))
    if prior and cold_start:
        # the previous frequencies can hold the fit in a local minimum while the window is short
        cold = search([])
        if bic_of(cold) < bic_of(fit):
            fit = cold
    freq, coef, res = fit
    fit_bic = bic_of(fit)
    if len(freq) == 0:
        return replace(_modeset(t_ref, freq, coef, res, y, span), bic=fit_bic)

    # robust pass: remove outlier bins (> 5 robust sigma) and refit once
    mad = median(np.abs(res - median(res)))
    bad = np.abs(res) > 5.0 * 1.4826 * mad + 1e-12
    if bad.any() and (~bad).sum() >= max(16, 3 * len(freq) + 2) and len(freq):
        tau, yy = tau[~bad], yy[~bad]
        freq, coef, res = refine(freq)

    return replace(_modeset(t_ref, freq, coef, res, y, span, bin_gain(freq, data_rate_hz(t_s[ok]), rate)),
                   bic=fit_bic)


def refit_modes(t_s: np.ndarray, y: np.ndarray, freq_hz: np.ndarray, *, fit_rate_hz: float = 5.0) -> ModeSet | None:
    """Amplitudes, phases and offset for *given* frequencies (linear least squares on the binned grid, with
    the same robust pass and bin-gain correction as :func:`identify_modes`), referenced to the last valid
    sample.  Used to bring a model identified on older data up to date without re-fitting its frequencies."""
    t_s = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(y)
    if ok.sum() < 16:
        return None
    data_rate = data_rate_hz(t_s[ok])
    rate = min(fit_rate_hz, data_rate)
    tg, yg, filled = grid_samples(t_s, y, rate)
    t_ref = float(t_s[ok][-1])
    span = float(tg[-1] - tg[0]) + 1.0 / rate
    tau, yy = (tg - t_ref)[filled], yg[filled]
    freq = np.asarray(freq_hz, dtype=float)
    if len(yy) < 3 * len(freq) + 2:
        return None
    coef, res = _linear_fit(tau, yy, freq)
    mad = median(np.abs(res - median(res)))
    bad = np.abs(res) > 5.0 * 1.4826 * mad + 1e-12
    if bad.any() and (~bad).sum() >= 3 * len(freq) + 2:
        coef, res = _linear_fit(tau[~bad], yy[~bad], freq)
    return _modeset(t_ref, freq, coef, res, y, span, bin_gain(freq, data_rate, rate))


def bin_gain(freq_hz: np.ndarray, data_rate: float, grid_rate: float) -> np.ndarray:
    """Amplitude gain of averaging a sinusoid over one grid bin (n = data_rate/grid_rate samples δ apart):
    D(ω) = sin(nωδ/2) / (n sin(ωδ/2)); the phase is unchanged (symmetric average about the bin's mean time)."""
    f = np.asarray(freq_hz, dtype=float)
    nb = max(1, int(round(data_rate / grid_rate))) if math.isfinite(data_rate) else 1
    if nb == 1 or len(f) == 0:
        return np.ones(len(f))
    x = math.pi * f / data_rate  # ωδ/2
    return np.sin(nb * x) / (nb * np.sin(x))


def _modeset(t_ref: float, freq: np.ndarray, coef: np.ndarray, res: np.ndarray, y_raw: np.ndarray,
             span: float, gain: np.ndarray | None = None) -> ModeSet:
    a = coef[1::2]
    b = coef[2::2]
    amp = np.hypot(a, b)
    if gain is not None and len(amp):
        amp = amp / gain
    # a cos ωτ + b sin ωτ = A sin(ωτ + φ) with A sin φ = a, A cos φ = b
    phase = np.arctan2(a, b)
    order = np.argsort(-amp)
    valid = y_raw[np.isfinite(y_raw)]
    return ModeSet(
        t_ref_s=t_ref,
        freq_hz=np.asarray(freq, dtype=float)[order],
        amp=amp[order],
        phase_rad=phase[order],
        offset=float(coef[0]),
        residual_rms=float(np.sqrt(np.mean(res**2))) if len(res) else 0.0,
        noise_var=noise_variance(y_raw),
        signal_std=float(valid.std()) if len(valid) else 0.0,
        window_s=span,
    )
