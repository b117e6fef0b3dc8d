"""Kalman observer of the deck axes (paper §III-A, eq. 3–9; DESIGN.md §3).

State of one axis (paper eq. 4–6): one oscillator block per mode plus the offset::

    x = [v1_1, v2_1, …, v1_M, v2_M, b_off],   v1_i = A_i sin Φ_i,   v2_i = ω_i A_i cos Φ_i,   ω_i = 2π f_i

continuous dynamics B̄ = blockdiag([[0, 1], [−ω_i², 0]], …, 0) (eq. 3, 6), output h = [1, 0, 1, 0, …, 1] (eq. 7–8).
:class:`DeckObserver` stacks roll and pitch into one block-diagonal filter (identical to two filters, cheaper).

Discrete model for the *actual* interval Δt of each observation (eq. 9 with the exact exponential instead of a
fixed step): Ψ = exp(B̄ Δt), block i = [[cos ωΔt, sin ωΔt / ω], [−ω sin ωΔt, cos ωΔt]], offset block 1
(cached while Δt repeats); Q = ½ (Ψ Q_I Ψᵀ + Q_I) Δt with Q_I = λ I (the paper's trapezoidal integral of the
process noise); R the measurement noise variance (the forecaster sets it from the measured noise).

Outliers: innovation gating, see :class:`DeckObserver` (the gate widens when all innovations are large, i.e.
when the model rather than the observation is wrong).

Mode management on re-identification (:func:`manage_modes`): modes whose frequency matches an existing one
(within ``match_tol_hz``) keep their covariance blocks (velocity rows rescaled to the new ω); new modes are
initialised from the identification with fresh covariance blocks; vanished modes are dropped with their rows
and columns; no other block is reset.  With ``reid_state="fit"`` (default) the state takes the identified
amplitudes, phases and offset and the change of the estimated value is faded out of the published forecast
(continuity); with ``"keep"`` (the paper) matched modes keep the observer's amplitude and phase and the offset
absorbs the added/dropped modes' value.

Forecast (eq. 12 with atan2): A = ‖(v1, v2/ω)‖, Φ = atan2(ω v1, v2), b(t_obs + τ) = Σ A sin(ωτ + Φ) + b_off;
variance g(τ)Pg(τ)ᵀ with g(τ) = hΨ(τ), plus the process noise accumulated over τ (closed form of
∫ λ‖hΨ(s)‖² ds).  See :func:`forecast_axis`.

Units: the axis' units (rad for roll/pitch), seconds.  Pure numpy; times come in as arguments.
"""

from __future__ import annotations

import math

import numpy as np

from companion.pipeline.modes import TWO_PI, ModeSet, mode_state, state_amp_phase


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


def manage_modes(old_freq_hz: np.ndarray, x: np.ndarray, p: np.ndarray, modes: ModeSet, lead_s: float, r: float,
                 match_tol_hz: float, reid_state: str = "fit", init_var_scale: float = 1.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, int], float]:
    """Mode management of one axis on re-identification; returns (freq_hz, x, P, counts, jump).

    ``x``/``p`` are the axis' state [v1, v2, …, b_off] and covariance at the observer time, which is
    ``lead_s`` ≥ 0 after ``modes.t_ref_s`` (the identified phases are advanced by ω·lead).  New modes are matched
    to old ones by frequency (strongest first, within ``match_tol_hz``).  Matched modes keep their covariance
    blocks (velocity rows rescaled to the new ω); new modes get diag(σ², ω²σ²), σ² = ``init_var_scale ×
    max(residual_rms², R)``; dropped modes disappear with their rows and columns — no other block is reset.

    State: ``reid_state="keep"`` (the paper) keeps the observer's amplitude and phase of matched modes and its
    offset; the offset then absorbs the value of the added and dropped modes at this instant (the estimate
    stays continuous) and its variance grows by the square of that change.  ``"fit"`` (default) takes every
    mode's amplitude and phase and the offset from the identification — the batch least-squares estimate over
    the whole window with the refined frequencies, which is better than a state filtered with the previous,
    less accurate frequencies (in the first seconds a re-identification often splits one mode into two close
    ones, and a kept amplitude would stay wrong by the split-off part for a long time); the change of the
    estimated value at this instant is returned as ``jump`` (old − new) for the caller to fade out
    (:class:`DeckObserver` keeps the published forecast continuous with it).
    """
    old_f = np.asarray(old_freq_hz, dtype=float)
    old_m = len(old_f)
    old_w = TWO_PI * old_f
    h_old = np.ones(2 * old_m + 1)
    h_old[1:-1:2] = 0.0
    value_before = float(h_old @ x)
    new_f = np.asarray(modes.freq_hz, dtype=float)
    m = len(new_f)
    match = -np.ones(m, dtype=int)
    used = np.zeros(old_m, dtype=bool)
    for i, f in enumerate(new_f):  # strongest new modes first (ModeSet is sorted by amplitude)
        if old_m == 0:
            break
        d = np.abs(old_f - f)
        d[used] = np.inf
        j = int(np.argmin(d))
        if d[j] <= match_tol_hz:
            match[i] = j
            used[j] = True
    n = 2 * m + 1
    xn = np.zeros(n)
    pn = np.zeros((n, n))
    omega = TWO_PI * new_f
    sigma2 = init_var_scale * max(modes.residual_rms**2, r)
    src = -np.ones(n, dtype=int)
    scale = np.ones(n)
    for i in range(m):
        j = match[i]
        if j >= 0:
            src[2 * i] = 2 * j
            src[2 * i + 1] = 2 * j + 1
            scale[2 * i + 1] = omega[i] / old_w[j]
    src[-1] = 2 * old_m
    fit_state = reid_state == "fit"
    ki = np.flatnonzero(src >= 0)
    xn[ki] = x[src[ki]] * scale[ki]
    pn[np.ix_(ki, ki)] = p[np.ix_(src[ki], src[ki])] * np.outer(scale[ki], scale[ki])
    for i in range(m):
        if match[i] >= 0 and reid_state == "keep":
            continue
        xn[2 * i], xn[2 * i + 1] = mode_state(modes.amp[i], modes.phase_rad[i] + omega[i] * lead_s, new_f[i])
        if match[i] < 0:
            pn[2 * i, 2 * i] = sigma2
            pn[2 * i + 1, 2 * i + 1] = omega[i] ** 2 * sigma2
    if fit_state:
        xn[-1] = modes.offset
    h = np.ones(n)
    h[1:-1:2] = 0.0
    jump = value_before - float(h @ xn)
    if not fit_state:
        xn[-1] += jump
        pn[-1, -1] += jump * jump
        jump = 0.0
    added = int((match < 0).sum())
    kept = m - added
    return new_f, xn, pn, {"kept": kept, "added": added, "dropped": old_m - kept}, jump


def forecast_axis(omega_rad_s: np.ndarray, x: np.ndarray, p: np.ndarray, lam: float, tau_s: np.ndarray,
                  with_var: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Forecast of one axis at τ seconds after the observer time (eq. 12).

    Mean: b(t + τ) = Σ A sin(ωτ + Φ) + b_off with A = ‖(v1, v2/ω)‖, Φ = atan2(ω v1, v2) — evaluated as
    g(τ)·x with g(τ) = hΨ(τ) = [cos ωτ, sin ωτ / ω, …, 1], which is the same number (A sin Φ cos ωτ +
    A cos Φ sin ωτ) without the square root and the arctangent (:func:`state_amp_phase` gives A and Φ).
    Variance: g(τ) P gᵀ(τ) plus the process noise accumulated over τ > 0,
    λ ∫₀^τ ‖g(s)‖² ds = λ[τ + Σ (τ/2 + sin 2ωτ/4ω) + (τ/2 − sin 2ωτ/4ω)/ω²].
    """
    tau = np.asarray(tau_s, dtype=float)
    w = omega_rad_s
    m = len(w)
    if m == 0:
        mean = np.full(tau.shape, x[-1])
        return mean, (np.full(tau.shape, p[-1, -1]) + lam * np.maximum(tau, 0.0)) if with_var else None
    z = np.exp(1j * np.multiply.outer(tau, w))
    cs, sn = z.real, z.imag
    g = np.empty((len(tau), 2 * m + 1))
    g[:, 0:-1:2] = cs
    g[:, 1:-1:2] = sn / w
    g[:, -1] = 1.0
    mean = g @ x
    if not with_var:
        return mean, None
    var = ((g @ p) * g).sum(axis=1)
    tp = np.maximum(tau, 0.0)
    s2 = (sn * cs) * (0.5 / w) * (tau > 0.0)[:, None]  # sin 2ωτ / 4ω; nothing accumulates for τ ≤ 0
    half = 0.5 * tp[:, None]
    acc = tp + ((half + s2) + (half - s2) / (w * w)).sum(axis=1)
    return mean, var + lam * acc


class DeckObserver:
    """Kalman observers of several axes (roll, pitch), run as one filter for speed.

    The joint state stacks each axis' [v1, v2, …, b_off] (module docstring); Ψ, P and the measurement matrix
    are block diagonal, R is diagonal, so the joint filter *is* the independent per-axis filters (the
    cross-covariance blocks stay zero) at the cost of one set of small matrix products instead of one per
    axis.  Per-axis missing observations (NaN) and innovation gating are honoured.

    Innovation gate: an observation is rejected when ν² > gate² · max(S, ν̄²), with S = hPhᵀ + R the
    predicted innovation variance and ν̄² an exponential average (≈ 30 samples) of recent squared innovations:
    isolated outliers are rejected, but when the model itself is off (all innovations large), the gate opens
    instead of starving the filter; after ``max_rejections`` consecutive rejections the next observation is
    accepted regardless.

    Continuity on re-identification with ``reid_state="fit"``: the change of the estimated value (old − new)
    is faded out of the *published* forecast as jump · exp(−(t − t_reid)/``blend_tau_s``); the filter itself
    runs on the new state.  (Not on the first identification of an axis, which replaces the offset-only
    estimate.)
    """

    def __init__(self, n_axes: int = 2, process_noise_lambda: float = 0.001, observation_noise: float = 1e-4,
                 gate_sigma: float = 5.0, max_rejections: int = 5, match_tol_hz: float = 0.01,
                 offset_var: float = 1e-2, reid_state: str = "fit", symmetrize_every: int = 8,
                 blend_tau_s: float = 0.5):
        self.n_axes = n_axes
        self.lam = float(process_noise_lambda)
        self.r = np.full(n_axes, float(observation_noise))
        self.gate2 = float(gate_sigma) ** 2
        self.max_rejections = int(max_rejections)
        self.match_tol_hz = float(match_tol_hz)
        self.reid_state = reid_state
        self.symmetrize_every = symmetrize_every
        self.t_s: float | None = None
        self.freq_hz = [np.zeros(0) for _ in range(n_axes)]
        self._set_state(np.zeros(n_axes), np.eye(n_axes) * offset_var)
        self.rejected = [0] * n_axes
        self.rejections_total = 0
        self.nu2 = [0.0] * n_axes
        self.blend_tau_s = float(blend_tau_s)
        self.jump = [0.0] * n_axes
        self.jump_t = [0.0] * n_axes
        self._count = 0
        self._layout()

    # ---------------------------------------------------------------------------------------------------------
    def _layout(self) -> None:
        sizes = [2 * len(f) + 1 for f in self.freq_hz]
        self.starts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        n = int(self.starts[-1])
        self.slices = [slice(int(self.starts[a]), int(self.starts[a + 1])) for a in range(self.n_axes)]
        self.omega_axis = [TWO_PI * f for f in self.freq_hz]
        self.omega = np.concatenate(self.omega_axis) if n > self.n_axes else np.zeros(0)
        self.h = np.zeros((self.n_axes, n))
        osc = []
        for a, sl in enumerate(self.slices):
            self.h[a, sl.start:sl.stop - 1:2] = 1.0
            self.h[a, sl.stop - 1] = 1.0
            osc.append(sl.start + 2 * np.arange(len(self.freq_hz[a])))
        i = np.concatenate(osc).astype(int) if osc else np.zeros(0, dtype=int)
        self._blk = np.concatenate([i * n + i, i * n + i + 1, (i + 1) * n + i, (i + 1) * n + i + 1])
        self._ht = np.ascontiguousarray(self.h.T)
        self._iomega = 1j * self.omega
        self._inv_omega = 1.0 / self.omega if len(self.omega) else self.omega
        self._omega_inv = [[(float(w), 1.0 / float(w)) for w in om] for om in self.omega_axis]
        # Ψ's 2×2 blocks in one call: Re(e^{iωΔt} · k) with k = 1, −i/ω, iω, 1 gives cos, sin/ω, −ω sin, cos
        self._iomega4 = np.tile(self._iomega, 4)
        self._blk_k = np.concatenate((np.ones(len(self.omega)), -1j * self._inv_omega, self._iomega,
                                      np.ones(len(self.omega))))
        self._psi = np.eye(n)
        self._dt_key: float | None = None
        # work buffers of the filter step (no allocation per observation)
        self._bm = np.empty((n, n + 1))
        self._hm = np.empty((self.n_axes, n + 1))
        self._kbuf = np.empty((n, self.n_axes))

    def _set_state(self, x: np.ndarray, p: np.ndarray) -> None:
        """Store x and P side by side in one array M = [P | x] (n × n+1): one matrix product then propagates
        both (ΨM = [ΨP | Ψx]), and one product gives H P and H x together (HM)."""
        n = len(x)
        self._m = np.empty((n, n + 1))
        self._m[:, :n] = p
        self._m[:, n] = x
        self.p = self._m[:, :n]  # views into M
        self.x = self._m[:, n]
        self._pdiag = self._m.reshape(-1)[::n + 2][:n]  # P's diagonal

    def axis_state(self, a: int) -> tuple[np.ndarray, np.ndarray]:
        """Copies of axis ``a``'s state and covariance."""
        sl = self.slices[a]
        return self.x[sl].copy(), self.p[sl, sl].copy()

    def value(self, a: int) -> float:
        """The estimated value of axis ``a`` at the observer time, as published (including the fade-out)."""
        return float(self.forecast(a, np.zeros(1), with_var=False)[0][0])

    def amplitude_phase(self, a: int) -> tuple[np.ndarray, np.ndarray]:
        """Amplitude and sine phase of every mode of axis ``a`` now: A = ‖(v1, v2/ω)‖, Φ = atan2(ω v1, v2)."""
        x, _ = self.axis_state(a)
        return state_amp_phase(x[0:-1:2], x[1:-1:2], self.omega_axis[a])

    def transition(self, dt: float) -> np.ndarray:
        """Joint Ψ = exp(B̄ Δt) (exact; cached while Δt repeats)."""
        if dt != self._dt_key:
            if len(self.omega):
                self._psi.flat[self._blk] = (np.exp(self._iomega4 * dt) * self._blk_k).real
            self._dt_key = dt
        return self._psi

    def predict_to(self, t_s: float) -> None:
        """x ← Ψx, P ← ΨPΨᵀ + Q, Q = ½(ΨQ_IΨᵀ + Q_I)Δt, Q_I = λI (eq. 9), computed as Ψ(P + ½λΔtI)Ψᵀ + ½λΔtI."""
        if self.t_s is None:
            self.t_s = t_s
            return
        dt = t_s - self.t_s
        if dt <= 0.0:
            return
        psi = self.transition(dt)
        q = 0.5 * self.lam * dt
        diag = self._pdiag
        diag += q
        n = len(psi)
        bm = np.matmul(psi, self._m, out=self._bm)  # [Ψ(P + qI) | Ψx]
        np.matmul(bm[:, :n], psi.T, out=self.p)
        self.x[:] = bm[:, n]
        diag += q
        self._count += 1
        if self._count % self.symmetrize_every == 0:
            p = self.p
            p[...] = 0.5 * (p + p.T)
        self.t_s = t_s

    def update(self, t_s: float, y) -> list[bool]:
        """Predict to ``t_s`` and correct with the observations ``y`` (one per axis, NaN = missing).

        Returns per axis whether its observation was used (False = missing or rejected as an outlier).
        Per accepted axis a: S_a = h_a P h_aᵀ + R_a, K_a = PHᵀ_a / S_a, x ← x + K_a ν_a, P ← P − K_a (H_a P)
        (the axes' blocks of P are independent, so the per-axis corrections are one joint update).  With
        M = [P | x]: HM = [HP | Hx] in one product, PHᵀ = (HP)ᵀ (P symmetric), and both corrections are one
        rank-update M ← M − K [HP | −ν] (K's column is zero for an axis not used).
        """
        self.predict_to(t_s)
        ys = [float(v) for v in y]
        accept = [v == v for v in ys]
        if not any(accept):
            return accept
        hm = np.matmul(self.h, self._m, out=self._hm)  # [HP | Hx]
        n = len(self.x)
        hp = hm[:, :n]
        hph = (hp @ self._ht).tolist()
        hx = hm[:, n].tolist()
        r = self.r
        na = self.n_axes
        w = [0.0] * na
        nu = [0.0] * na
        rej = self.rejected
        for a in range(na):
            if not accept[a]:
                continue
            s_a = hph[a][a] + float(r[a])  # S = HPHᵀ + R
            e = ys[a] - hx[a]
            e2 = e * e
            if e2 > self.gate2 * max(s_a, self.nu2[a]) and rej[a] < self.max_rejections:
                accept[a] = False
                rej[a] += 1
                self.rejections_total += 1
                continue
            rej[a] = 0
            self.nu2[a] += (e2 - self.nu2[a]) * (1.0 / 30.0)
            w[a] = 1.0 / s_a
            nu[a] = -e
        if not any(accept):
            return accept
        hm[:, n] = nu  # [HP | −ν]
        np.multiply(hp.T, w, out=self._kbuf)  # K = PHᵀ / S
        self._m -= np.matmul(self._kbuf, hm, out=self._bm)
        return accept

    def set_modes(self, a: int, modes: ModeSet, init_var_scale: float = 1.0) -> dict[str, int]:
        """Mode management of axis ``a`` on re-identification (:func:`manage_modes`).

        The observer is first propagated to ``modes.t_ref_s`` if it lags; if it is already later, the
        identified phases are advanced to the observer time.
        """
        if self.t_s is None or self.t_s < modes.t_ref_s:
            self.predict_to(modes.t_ref_s)
        lead = self.t_s - modes.t_ref_s
        before = self.value(a)
        old_f = self.freq_hz[a]
        if len(old_f) and np.array_equal(old_f, modes.freq_hz):
            # the same frequencies in the same order (a linear re-fit): manage_modes would keep every block of
            # P as it is and (reid_state "fit") take the identified amplitudes, phases and offset -- the same
            # numbers, written in place without a new layout
            if self.reid_state == "fit":
                x = self.x
                sl = self.slices[a]
                j = sl.start
                for w, f, amp, ph0 in zip(self.omega_axis[a].tolist(), old_f.tolist(), modes.amp.tolist(),
                                          modes.phase_rad.tolist()):
                    x[j], x[j + 1] = mode_state(amp, ph0 + w * lead, f)
                    j += 2
                x[sl.stop - 1] = modes.offset
            counts = {"kept": len(old_f), "added": 0, "dropped": 0}
        else:
            counts = self._remodel(a, modes, lead, init_var_scale)
        self.rejected[a] = 0
        # the first identification replaces an offset-only estimate: nothing to be continuous with
        self.jump[a] = before - float(self.h[a] @ self.x) if counts["kept"] + counts["dropped"] > 0 else 0.0
        self.jump_t[a] = self.t_s
        return counts

    def _remodel(self, a: int, modes: ModeSet, lead: float, init_var_scale: float) -> dict[str, int]:
        """:func:`manage_modes` for axis ``a`` and a new layout of the joint state."""
        xs = [self.axis_state(b) for b in range(self.n_axes)]
        f, xa, pa, counts, _ = manage_modes(self.freq_hz[a], xs[a][0], xs[a][1], modes, lead, float(self.r[a]),
                                            self.match_tol_hz, self.reid_state, init_var_scale)
        xs[a] = (xa, pa)
        self.freq_hz[a] = f
        self._layout()
        n = int(self.starts[-1])
        pj = np.zeros((n, n))
        for b, sl in enumerate(self.slices):
            pj[sl, sl] = xs[b][1]
        self._set_state(np.concatenate([x for x, _ in xs]), pj)
        return counts

    def mean_at(self, tau_s: float) -> list[float]:
        """Forecast mean of every axis at one time ``t_s + tau_s`` (same as :meth:`forecast`, all axes at once):
        Σ_i v1_i cos ω_iτ + v2_i sin ω_iτ / ω_i + b_off per axis, plus the fade-out.  In plain floats: with a
        dozen modes, scalar arithmetic costs a third of the vectorised form (this runs at every score)."""
        xs = self.x.tolist()
        res = []
        cos, sin = math.cos, math.sin
        for a, sl in enumerate(self.slices):
            j = sl.start
            acc = xs[sl.stop - 1]
            for w, iw in self._omega_inv[a]:
                ph = w * tau_s
                acc += xs[j] * cos(ph) + xs[j + 1] * iw * sin(ph)
                j += 2
            if self.jump[a] != 0.0:
                age = (self.t_s - self.jump_t[a]) + tau_s
                acc += self.jump[a] * math.exp(-max(age, 0.0) / self.blend_tau_s)
            res.append(acc)
        return res

    def forecast(self, a: int, tau_s: np.ndarray, with_var: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Forecast of axis ``a`` at ``t_s + tau_s`` (:func:`forecast_axis`)."""
        sl = self.slices[a]
        mean, var = forecast_axis(self.omega_axis[a], self.x[sl], self.p[sl, sl], self.lam, tau_s, with_var)
        if self.jump[a] != 0.0:
            age = (self.t_s - self.jump_t[a]) + np.asarray(tau_s, dtype=float)
            mean = mean + self.jump[a] * np.exp(-np.maximum(age, 0.0) / self.blend_tau_s)
            if age.min() > 20.0 * self.blend_tau_s:
                self.jump[a] = 0.0
        return mean, var


class AxisObserver(DeckObserver):
    """The observer of a single axis (a :class:`DeckObserver` with one axis and scalar convenience calls)."""

    def __init__(self, process_noise_lambda: float = 0.001, observation_noise: float = 1e-4, **kw):
        super().__init__(1, process_noise_lambda, observation_noise, **kw)

    @property
    def n_modes(self) -> int:
        return len(self.freq_hz[0])

    def update_scalar(self, t_s: float, y: float) -> bool:
        return self.update(t_s, (y,))[0]

    def set_axis_modes(self, modes: ModeSet, init_var_scale: float = 1.0) -> dict[str, int]:
        return self.set_modes(0, modes, init_var_scale)

    def forecast_scalar(self, tau_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, v = self.forecast(0, tau_s)
        return m, v
