"""Baselines behind the forecaster interface: sliding-window AR(p) and persistence.

AR(p) (:class:`ArForecaster`), per axis:

- the observations are put on a uniform grid at ``ar_rate_hz`` (grid point value = linear interpolation between
  the two valid observations around it; a gap longer than 2 s restarts the grid);
- every ``ar_refit_interval_s`` the coefficients of z_k = Σ_{j=1..p} a_j z_{k−j} + e_k (z = value − window mean)
  are fitted by ridge-regularised least squares over the last ``ar_window_s`` of the grid (ridge
  ``ar_ridge`` × mean diagonal of the normal matrix, raised tenfold until the fitted AR filter is stable, i.e.
  its characteristic polynomial has every root inside the unit circle, :func:`ar_stable`); σ_e² = mean
  squared one-step residual; while the window holds fewer than 10·p samples the order is reduced to
  (samples / 10), zero-padded to p;
- forecast: the recursion run forward from the latest grid values (observations newer than the last grid point
  are not lost: the grid reaches the last valid observation's time within 1/ar_rate_hz), linearly interpolated
  at the requested times; variance σ_e² Σ_{j<k} ψ_j² with ψ the impulse response of the AR filter.
- outliers: an observation farther than 5·max(σ_e, recent RMS one-step error) from the AR one-step prediction
  is treated as missing (at most 5 in a row), once 100 observations have been checked after the first fit,
  and only within one grid step of the last grid point (a prediction from an older grid point says little,
  and rejecting on it would feed on itself);
  the recent RMS (exponential, ≈ 30 samples) keeps the gate open when the grid-rate σ_e understates the error
  at the observation times.

Persistence (:class:`PersistenceForecaster`): the last valid observation held; variance (σ_v τ)² capped at
2·var(signal), with σ_v² the mean squared rate of change between successive observations.

Before a model has anything to go on, the mean is the last value (or 0) and the variance
``UNKNOWN_VAR_RAD2`` (1 rad²): always finite.

Readiness is the common criterion of :mod:`companion.pipeline.forecaster` (measured held-back error).
Units: rad, s.  Pure numpy.
"""

from __future__ import annotations

import math

import numpy as np

from companion.pipeline.forecaster import _ForecasterBase
from companion.schema.forecast import ForecastConfig

GAP_RESTART_S = 2.0
UNKNOWN_VAR_RAD2 = 1.0  # variance reported while a model has nothing to go on (1 rad standard deviation)
AR_OUTLIER_SIGMA = 5.0
AR_MAX_REJECTIONS = 5
AR_SAMPLES_PER_COEF = 10


def ar_stable(coef: np.ndarray) -> bool:
    """Whether the AR filter z_k = Σ_{j=1..q} a_j z_{k−j} is stable: every root of its characteristic polynomial
    λ^q − a_1 λ^{q−1} − … − a_q strictly inside the unit circle.

    Schur–Cohn test by the Levinson step-down recursion: with c = (−a_1, …, −a_q), the reflection coefficient
    of order m is k_m = c_m, and c_j ← (c_j − k_m c_{m−j}) / (1 − k_m²) (j < m) gives the polynomial of order
    m − 1; stable ⇔ |k_m| < 1 for every m.  O(q²) scalar operations instead of an eigenvalue problem
    (the companion matrix's eigenvalues: same answer, a third of the cost at q = 30).
    """
    c = [-float(v) for v in coef]
    m = len(c)
    while m > 0:
        k = c[m - 1]
        if not -1.0 < k < 1.0:
            return False
        d = 1.0 / (1.0 - k * k)
        c = [(c[j] - k * c[m - 2 - j]) * d for j in range(m - 1)]
        m -= 1
    return True


class _ArAxis:
    """AR(p) model of one axis on a uniform grid (see the module docstring)."""

    def __init__(self, cfg: ForecastConfig):
        self.p = cfg.ar_order
        self.dt = 1.0 / cfg.ar_rate_hz
        self.n_win = int(round(cfg.ar_window_s * cfg.ar_rate_hz))
        self.ridge = cfg.ar_ridge
        self.refit_interval = cfg.ar_refit_interval_s
        self.k_max = int(math.ceil(max(cfg.horizon_s, cfg.ready_horizon_s) * cfg.ar_rate_hz)) + 2
        cap = 4 * self.n_win + 16
        self.z = np.empty(cap)
        self.n = 0  # grid points stored
        self.t0 = math.nan  # time of grid point 0
        self.last_t = math.nan
        self.last_y = math.nan
        self.coef: np.ndarray | None = None
        self._fit_id = 0
        self._os_key: tuple | None = None  # one_step's cache key (grid length, grid origin, fit)
        self._os_last = self._os_next = math.nan
        self.mean = 0.0
        self.sigma2 = math.inf
        self.psi2_cum: np.ndarray | None = None
        self.next_fit = -math.inf
        self.rejected = 0
        self.e2_avg = 0.0
        self.n_checked = 0

    @property
    def fitted(self) -> bool:
        return self.coef is not None

    def _grid_t(self, k: int) -> float:
        return self.t0 + k * self.dt

    def _append(self, v: np.ndarray) -> None:
        if self.n + len(v) > len(self.z):
            keep = self.n_win + self.p + 1
            self.z[:keep] = self.z[self.n - keep:self.n]
            self.t0 += (self.n - keep) * self.dt
            self.n = keep
        self.z[self.n:self.n + len(v)] = v
        self.n += len(v)

    def one_step(self, t_s: float) -> float:
        """AR prediction of the value at ``t_s`` (for outlier gating): cheap when ``t_s`` lies within one grid step
        of the last grid point (the usual case at camera rates), else the full recursion."""
        k_last = self.n - 1
        u = (t_s - self._grid_t(k_last)) / self.dt
        if 0.0 <= u <= 1.0:
            key = (self.n, self.t0, self._fit_id)
            if key != self._os_key:  # the next grid value changes only with the grid or the fit
                z = self.z[self.n - self.p:self.n]
                self._os_last = float(z[-1])
                self._os_next = float(self._coef_rev @ z) + self._mean_gain  # a·(z − m) + m = a·z + m(1 − Σa)
                self._os_key = key
            return self._os_last + (self._os_next - self._os_last) * u
        return float(self.predict(np.array([t_s]))[0][0])

    def update(self, t_s: float, y: float) -> bool:
        """Add one observation (NaN = missing); returns whether it was used (False: missing or outlier)."""
        if not math.isfinite(y):
            return False
        fresh = self.n > 0 and t_s - self._grid_t(self.n - 1) <= self.dt  # within one grid step of the grid
        if self.fitted and self.n >= self.p and fresh:
            e = y - self.one_step(t_s)
            e2 = e * e
            # gate only once the recent one-step error is known (100 samples after the first fit)
            if (self.n_checked >= 100 and e2 > AR_OUTLIER_SIGMA**2 * max(self.sigma2, self.e2_avg)
                    and self.rejected < AR_MAX_REJECTIONS):
                self.rejected += 1
                return False
            self.n_checked += 1
            self.e2_avg += (e2 - self.e2_avg) / min(self.n_checked, 30)
        self.rejected = 0
        if not math.isfinite(self.last_t) or t_s - self.last_t > GAP_RESTART_S:
            self.t0 = t_s
            self.n = 0
            self._append(np.array([y]))
        else:
            k_next = self.n  # next grid index to fill
            t_next = self._grid_t(k_next)
            if t_next <= t_s:
                k_end = int(math.floor((t_s - self.t0) / self.dt + 1e-9))
                if k_end == k_next and self.n < len(self.z):
                    # the usual case at camera rates: one new grid point, in plain floats (same arithmetic)
                    frac = (self.t0 + self.dt * k_next - self.last_t) / (t_s - self.last_t)
                    self.z[self.n] = self.last_y + (y - self.last_y) * frac
                    self.n += 1
                else:
                    tk = self.t0 + self.dt * np.arange(k_next, k_end + 1)
                    frac = (tk - self.last_t) / (t_s - self.last_t)
                    self._append(self.last_y + (y - self.last_y) * frac)
        self.last_t, self.last_y = t_s, y
        if t_s >= self.next_fit and self.n >= 3 * self.p + 10:
            self._fit()
            self.next_fit = t_s + self.refit_interval
        return True

    def _fit(self) -> None:
        n = min(self.n, self.n_win)
        z = self.z[self.n - n:self.n]
        mean = float(z.mean())
        z = z - mean
        # while the window is short, a lower order (at least AR_SAMPLES_PER_COEF samples per coefficient):
        # an AR(30) fitted on 100 samples extrapolates wildly; the coefficients are zero-padded to order p
        q = max(2, min(self.p, n // AR_SAMPLES_PER_COEF))
        # lagged design: row k predicts z[k] from z[k-1..k-q]
        x = np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(z[:-1], q)[:, ::-1])
        target = z[q:]
        g = x.T @ x
        xt = x.T @ target
        scale = np.trace(g) / q + 1e-12
        ridge = self.ridge
        eye_q = np.eye(q)
        for _ in range(6):
            coef_q = np.linalg.solve(g + ridge * scale * eye_q, xt)
            # an explosive fit (a root outside the unit circle) would blow the forecast up: regularise more
            if ar_stable(coef_q):
                break
            ridge = max(ridge * 10.0, 1e-8)
        res = target - x @ coef_q
        p = self.p
        coef = np.zeros(p)
        coef[:q] = coef_q
        self.coef = coef
        self._fit_id += 1
        self._coef_rev = coef[::-1].copy()
        self._mean_gain = mean * (1.0 - float(coef.sum()))
        # k-step predictors: row k−1 (k = 0..K) maps [z_n, z_{n−1}, …] (most recent first) to ẑ_{n+k}
        # (first row of C^k, computed as the row recursion r_k = r_{k−1} C: one vector-matrix product per step)
        c = np.zeros((p, p))
        c[0] = coef
        c[1:, :-1] = np.eye(p - 1)
        rows = np.empty((self.k_max + 1, p))
        rows[0] = 0.0
        rows[0, 0] = 1.0
        for k in range(1, self.k_max + 1):
            rows[k] = rows[k - 1] @ c
        self.k_rows = rows
        self._k_off = (mean * (1.0 - rows.sum(axis=1))).tolist()
        self.mean = mean
        self.sigma2 = max(float(res @ res) / max(len(res) - p, 1), 1e-12)
        self.psi2_cum = None

    def _psi2(self, k: int) -> np.ndarray:
        """Cumulative Σ_{j<k} ψ_j² for k = 0..K (impulse response of the AR filter)."""
        if self.psi2_cum is None or len(self.psi2_cum) <= k:
            kk = max(k + 1, 64)
            psi = np.zeros(kk)
            psi[0] = 1.0
            a = self.coef
            for j in range(1, kk):
                m = min(j, self.p)
                psi[j] = a[:m] @ psi[j - m:j][::-1]
            self.psi2_cum = np.concatenate([[0.0], np.cumsum(psi**2)])
        return self.psi2_cum

    def predict_point(self, t_s: float) -> float:
        """Mean forecast at one time (no variance; used for scoring): two rows of the precomputed k-step
        predictor (first rows of the companion matrix powers) applied to the latest p grid values."""
        if not self.fitted or self.n < self.p:
            return self.last_y if math.isfinite(self.last_y) else 0.0
        n = self.n
        u = max((t_s - self._grid_t(n - 1)) / self.dt, 0.0)
        steps = int(math.ceil(u))
        if steps == 0:
            return float(self.z[n - 1])
        if steps >= len(self.k_rows):
            return float(self.predict(np.array([t_s]))[0][0])
        recent = self.z[n - 1:n - 1 - self.p:-1] if n > self.p else self.z[n - 1::-1]
        # row_k · (recent − m) + m = row_k · recent + m (1 − Σ row_k)
        a0, a1 = (self.k_rows[steps - 1:steps + 1] @ recent).tolist()
        a0 += self._k_off[steps - 1]
        a1 += self._k_off[steps]
        return a0 + (a1 - a0) * (u - (steps - 1))

    def predict(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t_s = np.asarray(t_s, dtype=float)
        if self.n == 0:
            return np.zeros(t_s.shape), np.full(t_s.shape, UNKNOWN_VAR_RAD2)
        if not self.fitted or self.n < self.p:
            return np.full(t_s.shape, self.last_y), np.full(t_s.shape, UNKNOWN_VAR_RAD2)
        k_last = self.n - 1
        t_last = self._grid_t(k_last)
        steps = int(math.ceil((float(t_s.max()) - t_last) / self.dt)) + 1
        steps = max(steps, 1)
        p = self.p
        buf = np.empty(p + steps)
        buf[:p] = self.z[self.n - p:self.n] - self.mean
        a = self.coef[::-1]
        for j in range(steps):
            buf[p + j] = a @ buf[j:j + p]
        path = buf[p - 1:] + self.mean  # path[0] = last grid point
        u = (t_s - t_last) / self.dt
        u = np.clip(u, 0.0, steps)
        mean = np.interp(u, np.arange(steps + 1), path)
        cum = self._psi2(steps + 1)
        var = self.sigma2 * np.interp(u, np.arange(len(cum)), cum)
        return mean, var


class ArForecaster(_ForecasterBase):
    """Sliding-window AR(p) forecaster (baseline; see the module docstring)."""

    name = "ar"

    def __init__(self, cfg: ForecastConfig):
        super().__init__(cfg)
        self.axes = [_ArAxis(cfg), _ArAxis(cfg)]

    def _model_usable(self, axis: int) -> bool:
        return self.axes[axis].fitted

    def _update_model(self, t_s: float, ys: tuple[float, float]) -> list[bool]:
        return [ax.update(t_s, y) for ax, y in zip(self.axes, ys)]

    def _predict_axis(self, axis: int, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.axes[axis].predict(t_s)

    def _predict_point(self, axis: int, t_s: float) -> float:
        return self.axes[axis].predict_point(t_s)


class PersistenceForecaster(_ForecasterBase):
    """The last valid observation held (reference baseline; see the module docstring)."""

    name = "persistence"

    def __init__(self, cfg: ForecastConfig):
        super().__init__(cfg)
        self.last = [math.nan, math.nan]
        self.last_t = [math.nan, math.nan]
        self.rate2 = [0.0, 0.0]
        self.n_rate = [0, 0]

    def _model_usable(self, axis: int) -> bool:
        return math.isfinite(self.last[axis])

    def _update_model(self, t_s: float, ys: tuple[float, float]) -> list[bool]:
        for i, y in enumerate(ys):
            if not math.isfinite(y):
                continue
            if math.isfinite(self.last[i]) and t_s > self.last_t[i]:
                r2 = ((y - self.last[i]) / (t_s - self.last_t[i])) ** 2
                self.n_rate[i] += 1
                self.rate2[i] += (r2 - self.rate2[i]) / min(self.n_rate[i], 1000)
            self.last[i], self.last_t[i] = y, t_s
        return [math.isfinite(y) for y in ys]

    def _predict_axis(self, axis: int, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t_s = np.asarray(t_s, dtype=float)
        if not math.isfinite(self.last[axis]):
            return np.zeros(t_s.shape), np.full(t_s.shape, UNKNOWN_VAR_RAD2)
        tau = np.maximum(t_s - self.last_t[axis], 0.0)
        std = self.signal_std[axis]
        cap = 2.0 * std**2 if std > 0 else UNKNOWN_VAR_RAD2
        var = np.minimum(self.rate2[axis] * tau**2, cap)
        return np.full(t_s.shape, self.last[axis]), var
