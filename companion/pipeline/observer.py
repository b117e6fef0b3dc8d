"""Kalman observer of one deck axis (paper §III-A, eq. 3–9; DESIGN.md §3).

State (paper eq. 4–6): one oscillator block per mode plus the offset::

    x = [v1_1, v2_1, …, v1_M, v2_M, b_off],   v1_i = A_i sin Φ_i,   v2_i = ω_i A_i cos Φ_i,   ω_i = 2π f_i

continuous dynamics B̄ = blockdiag([[0, 1], [−ω_i², 0]], …, 0) (eq. 3, 6), output h = [1, 0, 1, 0, …, 1] (eq. 7–8).

Discrete model for the *actual* interval Δt of each observation (eq. 9 with the exact exponential instead of a
fixed step): Ψ = exp(B̄ Δt), block i = [[cos ωΔt, sin ωΔt / ω], [−ω sin ωΔt, cos ωΔt]], offset block 1;
Q = ½ (Ψ Q_I Ψᵀ + Q_I) Δt with Q_I = λ I (the paper's trapezoidal integral of the process noise); R the
measurement noise variance.

Outliers: an observation whose innovation exceeds ``gate_sigma`` standard deviations (√S) is rejected; after
``max_rejections`` consecutive rejections the observer accepts again (then it is the model that is wrong, not
the observation; isolated camera outliers never come in such runs).

Mode management on re-identification (:meth:`AxisObserver.set_modes`): modes whose frequency matches an
existing one (within ``match_tol_hz``) keep their state and covariance (amplitude and phase carried over, the
velocity component rescaled to the new ω); new modes are initialised from the identification; vanished modes
are dropped; only the covariance blocks of new modes are reset.  The offset absorbs the value of the added
and dropped modes at that instant so that the estimated deck value, and hence the forecast, stays
continuous.

Forecast (eq. 12 with atan2): A = ‖(v1, v2/ω)‖, Φ = atan2(ω v1, v2), b(t_obs + τ) = Σ A sin(ωτ + Φ) + b_off;
variance gΨ(τ)PΨ(τ)ᵀgᵀ plus the process noise accumulated over τ (closed form of ∫ λ‖hΨ(s)‖² ds).

Units: the axis' units (rad for roll/pitch), seconds.  Pure numpy; times come in as arguments.
"""

from __future__ import annotations

import math

import numpy as np

from companion.pipeline.modes import TWO_PI, ModeSet, state_amp_phase


def transition(omega_rad_s: np.ndarray, dt_s: float) -> np.ndarray:
    """Ψ = exp(B̄ Δt) for oscillator frequencies ``omega_rad_s`` plus the offset (exact, eq. 9)."""
    m = len(omega_rad_s)
    psi = np.eye(2 * m + 1)
    c = np.cos(omega_rad_s * dt_s)
    s = np.sin(omega_rad_s * dt_s)
    i = 2 * np.arange(m)
    psi[i, i] = c
    psi[i, i + 1] = s / omega_rad_s
    psi[i + 1, i] = -omega_rad_s * s
    psi[i + 1, i + 1] = c
    return psi


def continuous_matrix(omega_rad_s: np.ndarray) -> np.ndarray:
    """B̄ of eq. 6: blockdiag([[0, 1], [−ω², 0]], …, 0)."""
    m = len(omega_rad_s)
    b = np.zeros((2 * m + 1, 2 * m + 1))
    i = 2 * np.arange(m)
    b[i, i + 1] = 1.0
    b[i + 1, i] = -(omega_rad_s**2)
    return b


class AxisObserver:
    """Linear Kalman observer of one axis over the identified modes (see the module docstring)."""

    def __init__(
        self,
        process_noise_lambda: float = 0.001,
        observation_noise: float = 1e-4,
        gate_sigma: float = 5.0,
        max_rejections: int = 5,
        match_tol_hz: float = 0.01,
        offset_var: float = 1e-2,
    ):
        self.lam = float(process_noise_lambda)
        self.r = float(observation_noise)
        self.gate_sigma = float(gate_sigma)
        self.max_rejections = int(max_rejections)
        self.match_tol_hz = float(match_tol_hz)
        self.t_s: float | None = None
        self.freq_hz = np.zeros(0)
        self.omega = np.zeros(0)
        self.x = np.zeros(1)
        self.p = np.array([[offset_var]])
        self.h = np.ones(1)
        self.rejected = 0
        self.rejections_total = 0
        self._dt_key: float | None = None
        self._psi = np.eye(1)
        self._q = np.zeros((1, 1))
        self._eye = np.eye(1)

    # ---------------------------------------------------------------------------------------------------------
    @property
    def n_modes(self) -> int:
        return len(self.freq_hz)

    def value(self) -> float:
        """Estimated deck value at the observer time (h x)."""
        return float(self.h @ self.x)

    def _resize(self, m: int) -> None:
        self.h = np.ones(2 * m + 1)
        self.h[1:-1:2] = 0.0
        self._eye = np.eye(2 * m + 1)
        self._dt_key = None

    def _matrices(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if dt != self._dt_key:
            self._psi = transition(self.omega, dt)
            self._q = (0.5 * self.lam * dt) * (self._psi @ self._psi.T + self._eye)
            self._dt_key = dt
        return self._psi, self._q

    def predict_to(self, t_s: float) -> None:
        """Propagate state and covariance to ``t_s`` (x ← Ψx, P ← ΨPΨᵀ + Q, eq. 9)."""
        if self.t_s is None:
            self.t_s = t_s
            return
        dt = t_s - self.t_s
        if dt <= 0.0:
            return
        psi, q = self._matrices(dt)
        self.x = psi @ self.x
        self.p = psi @ self.p @ psi.T + q
        self.t_s = t_s

    def update(self, t_s: float, y: float) -> bool:
        """Predict to ``t_s`` and correct with observation ``y`` (NaN = missing).  Returns True if accepted."""
        self.predict_to(t_s)
        if not math.isfinite(y):
            return False
        ph = self.p @ self.h
        s = float(self.h @ ph) + self.r
        nu = y - float(self.h @ self.x)
        if nu * nu > self.gate_sigma**2 * s and self.rejected < self.max_rejections:
            self.rejected += 1
            self.rejections_total += 1
            return False
        self.rejected = 0
        k = ph / s
        self.x = self.x + k * nu
        p = self.p - np.outer(k, ph)
        self.p = 0.5 * (p + p.T)
        return True

    # ---------------------------------------------------------------------------------------------------------
    def set_modes(self, modes: ModeSet, init_var_scale: float = 1.0) -> dict[str, int]:
        """Mode management on re-identification (see the module docstring).

        ``modes`` is referenced to ``modes.t_ref_s``; the observer is first propagated there (if it lags).
        New modes start from the identified amplitude and phase with covariance diag(σ², ω²σ²), σ² =
        ``init_var_scale × max(residual_rms², R)``.  Returns counts ``{"kept", "added", "dropped"}``.
        """
        if self.t_s is None or self.t_s < modes.t_ref_s:
            self.predict_to(modes.t_ref_s)
        # the identification is at t_ref; if the observer is already later, advance the new modes' phases
        lead = (self.t_s - modes.t_ref_s) if self.t_s is not None else 0.0
        old_f = self.freq_hz
        old_m = len(old_f)
        value_before = self.value()
        new_f = np.asarray(modes.freq_hz, dtype=float)
        m = len(new_f)
        # greedy matching by frequency, strongest new modes first (ModeSet is sorted by amplitude)
        match = -np.ones(m, dtype=int)
        used = np.zeros(old_m, dtype=bool)
        for i, f in enumerate(new_f):
            if old_m == 0:
                break
            d = np.abs(old_f - f)
            d[used] = np.inf
            j = int(np.argmin(d))
            if d[j] <= self.match_tol_hz:
                match[i] = j
                used[j] = True
        n = 2 * m + 1
        x = np.zeros(n)
        p = np.zeros((n, n))
        omega = TWO_PI * new_f
        sigma2 = init_var_scale * max(modes.residual_rms**2, self.r)
        # index map new -> old state components (−1 = new mode)
        src = -np.ones(n, dtype=int)
        scale = np.ones(n)
        for i in range(m):
            j = match[i]
            if j >= 0:
                src[2 * i] = 2 * j
                src[2 * i + 1] = 2 * j + 1
                scale[2 * i + 1] = omega[i] / self.omega[j]
        src[-1] = 2 * old_m
        kept = src >= 0
        ki = np.flatnonzero(kept)
        x[ki] = self.x[src[ki]] * scale[ki]
        p[np.ix_(ki, ki)] = self.p[np.ix_(src[ki], src[ki])] * np.outer(scale[ki], scale[ki])
        for i in range(m):
            if match[i] >= 0:
                continue
            ph = modes.phase_rad[i] + omega[i] * lead
            x[2 * i] = modes.amp[i] * math.sin(ph)
            x[2 * i + 1] = omega[i] * modes.amp[i] * math.cos(ph)
            p[2 * i, 2 * i] = sigma2
            p[2 * i + 1, 2 * i + 1] = omega[i] ** 2 * sigma2
        self.freq_hz = new_f.copy()
        self.omega = omega
        self.x = x
        self.p = p
        self._resize(m)
        # keep the estimated deck value continuous: the offset absorbs added/dropped modes
        self.x[-1] += value_before - self.value()
        self.rejected = 0
        added = int((match < 0).sum())
        kept_n = m - added
        return {"kept": kept_n, "added": added, "dropped": old_m - kept_n}

    # ---------------------------------------------------------------------------------------------------------
    def forecast(self, tau_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Deck value and its variance at ``t_s + tau_s`` (τ ≥ 0 s after the observer time), eq. 12.

        Mean: Σ A sin(ωτ + Φ) + b_off with A, Φ from the state via atan2.  Variance: g(τ) P g(τ)ᵀ with
        g(τ) = h Ψ(τ) = [cos ωτ, sin ωτ / ω, …, 1], plus λ ∫₀^τ ‖g(s)‖² ds (closed form).
        """
        tau = np.asarray(tau_s, dtype=float)
        m = self.n_modes
        off = self.x[-1]
        if m == 0:
            var = np.full(tau.shape, self.p[0, 0]) + self.lam * tau
            return np.full(tau.shape, off), var
        w = self.omega
        amp, phi = state_amp_phase(self.x[0:-1:2], self.x[1:-1:2], w)
        ph = np.outer(tau, w)
        sn = np.sin(ph)
        cs = np.cos(ph)
        # sin(ωτ + Φ) = sin ωτ cos Φ + cos ωτ sin Φ
        mean = off + cs @ (amp * np.sin(phi)) + sn @ (amp * np.cos(phi))
        g = np.empty((len(tau), 2 * m + 1))
        g[:, 0:-1:2] = cs
        g[:, 1:-1:2] = sn / w
        g[:, -1] = 1.0
        var = np.einsum("ij,jk,ik->i", g, self.p, g)
        s2 = np.sin(2.0 * ph) / (4.0 * w)
        half = 0.5 * tau[:, None]
        acc = tau + np.sum((half + s2) + (half - s2) / w**2, axis=1)
        return mean, var + self.lam * acc
