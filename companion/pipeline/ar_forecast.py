"""Baselines behind the forecaster interface: sliding-window AR(p) and persistence.

AR(p) (:class:`ArForecaster`), per axis:

- the observations are put on a uniform grid at ``ar_rate_hz`` (grid point value = linear interpolation between
  the two valid observations around it; a gap longer than 2 s restarts the grid);
- the coefficients of z_k = Σ_{j=1..p} a_j z_{k−j} + c + e_k are fitted on that grid, every
  ``ar_refit_interval_s``, by one of two memories:

  * ``ar_forgetting_s`` > 0 (default): exponentially forgetting least squares — every grid row weighted
    λ^age, λ = exp(−dt / ar_forgetting_s), intercept c included (a deck's mean tilt need not be zero) — the
    normal equations accumulated recursively (recursive least squares in information form, folded in one
    batch per refit, :meth:`_ArAxis._fold`);
  * ``ar_forgetting_s`` = 0: ordinary least squares over the last ``ar_window_s`` of the grid with the window
    mean removed (c = mean·(1 − Σa));

  both ridge-regularised (``ar_ridge`` × mean diagonal of the lag block, raised tenfold until the fitted AR
  filter is stable, i.e. its characteristic polynomial has every root inside the unit circle,
  :func:`ar_stable`); σ_e² = mean squared one-step residual; while fewer than 10·p rows are available the
  order is reduced to (rows / 10), zero-padded to p;
- forecast: the recursion run forward from the p most recent values on a grid that ends **exactly at the
  newest observation** (interpolated from the raw observations, :meth:`_ArAxis._lags`), linearly interpolated
  at the requested times; variance σ_e² Σ_{j<k} ψ_j² with ψ the impulse response of the AR filter.
  Starting from the running grid's last point instead (up to one grid step older than the newest observation)
  doubled the 0.25 s error on a 10 Hz record whose times fall just before the grid points (Humboldt buoy:
  pitch nRMSE 0.066 → 0.037 by this alone);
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
        # exponentially forgetting least squares (cfg.ar_forgetting_s > 0): the normal equations of the lagged
        # design with an intercept, [z_{k−1} … z_{k−p}, 1] → z_k, each grid row weighted λ^age, λ = exp(−dt/τ)
        self.forget = math.exp(-self.dt / cfg.ar_forgetting_s) if cfg.ar_forgetting_s > 0 else 0.0
        self.g_acc = np.zeros((self.p + 1, self.p + 1))
        self.b_acc = np.zeros(self.p + 1)
        self.s_acc = 0.0  # Σ λ^age z_k²
        self.w_acc = 0.0  # Σ λ^age (the effective number of rows)
        self.n_since = 0  # grid points since the last restart
        self.acc_upto = 0  # ... of which the first acc_upto are folded into g_acc, b_acc
        # the accepted observations of the last ~(p + 2) grid steps: the lag vector the forecast starts from is
        # interpolated from them on a grid that ends exactly at the newest observation (see _lags)
        self.raw_keep_s = (self.p + 2) * self.dt
        self.rt = np.empty(1024)
        self.ry = np.empty(1024)
        self.r0 = self.r1 = 0
        self._lag_key = math.nan
        self._lag_vec: np.ndarray | None = None

    @property
    def fitted(self) -> bool:
        return self.coef is not None

    def _grid_t(self, k: int) -> float:
        return self.t0 + k * self.dt

    def _append(self, v: np.ndarray) -> None:
        if self.n + len(v) > len(self.z):
            if self.forget:
                self._fold()  # the rows about to be dropped
            keep = self.n_win + self.p + 1
            self.z[:keep] = self.z[self.n - keep:self.n]
            self.t0 += (self.n - keep) * self.dt
            self.n = keep
        self.z[self.n:self.n + len(v)] = v
        self.n += len(v)
        self.n_since += len(v)

    def _raw_append(self, t_s: float, y: float) -> None:
        if self.r1 == len(self.rt):
            lo = self.r0 + int(np.searchsorted(self.rt[self.r0:self.r1], t_s - self.raw_keep_s - self.dt))
            n = self.r1 - lo
            if n > len(self.rt) // 2:
                self.rt = np.concatenate([self.rt[lo:self.r1], np.empty(len(self.rt))])
                self.ry = np.concatenate([self.ry[lo:self.r1], np.empty(len(self.ry))])
            else:
                self.rt[:n] = self.rt[lo:self.r1]
                self.ry[:n] = self.ry[lo:self.r1]
            self.r0, self.r1 = 0, n
        self.rt[self.r1] = t_s
        self.ry[self.r1] = y
        self.r1 += 1

    def _lags(self) -> np.ndarray:
        """The p most recent values on the uniform grid that ends exactly at the newest accepted observation,
        most recent first: x_j = y(t_last − j·dt), j = 0..p−1, linear interpolation between the accepted
        observations around each point (x_0 = the newest observation itself).  The AR coefficients, fitted on
        the running grid (same spacing, another phase), apply unchanged; starting the recursion here instead of
        at the running grid's last point (up to one step older) is what keeps the newest observation's
        information (on a 10 Hz record whose times sit just before the grid points, the difference is nearly
        a whole step of staleness).  Falls back to the running grid while the observations since a restart
        span less than p steps."""
        if self._lag_key == self.last_t and self._lag_vec is not None:
            return self._lag_vec
        p = self.p
        tq = self.last_t - self.dt * np.arange(p)
        # the observations from the last one at or before the oldest lag on (the ring holds more)
        lo = self.r0 + max(int(np.searchsorted(self.rt[self.r0:self.r1], tq[-1], side="right")) - 1, 0)
        rt = self.rt[lo:self.r1]
        if len(rt) >= 2 and rt[0] <= tq[-1]:
            v = np.interp(tq[::-1], rt, self.ry[lo:self.r1])[::-1].copy()
        else:
            n = self.n
            v = self.z[n - 1:n - 1 - p:-1].copy() if n > p else self.z[n - 1::-1].copy()
            if len(v) < p:
                v = np.concatenate([v, np.full(p - len(v), v[-1])])
        self._lag_key = self.last_t
        self._lag_vec = v
        return v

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
            self.n_since = 0
            self.acc_upto = 0
            self.r0 = self.r1 = 0
            if self.forget:
                self.g_acc[:] = 0.0
                self.b_acc[:] = 0.0
                self.s_acc = self.w_acc = 0.0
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
                    self.n_since += 1
                else:
                    tk = self.t0 + self.dt * np.arange(k_next, k_end + 1)
                    frac = (tk - self.last_t) / (t_s - self.last_t)
                    self._append(self.last_y + (y - self.last_y) * frac)
        self.last_t, self.last_y = t_s, y
        self._raw_append(t_s, y)
        if t_s >= self.next_fit and self.n >= 3 * self.p + 10:
            self._fit()
            self.next_fit = t_s + self.refit_interval
        return True

    def _fold(self) -> None:
        """Fold the grid points not yet folded into the forgetting normal equations, each one a row
        x_k = [z_{k−1} … z_{k−p}, 1] → z_k once p points precede it since the restart:
        G ← λ^m G + Σ_i λ^{m−1−i} x_i x_iᵀ, b likewise (recursive least squares in information form, in one
        batch per refit: the same sums as row by row)."""
        p = self.p
        lo = max(self.acc_upto, p)  # absolute index since the restart
        m = self.n_since - lo
        if m <= 0:
            return
        k0 = self.n - (self.n_since - lo)  # local grid index of the first row's target
        seg = self.z[k0 - p:self.n]
        x = np.ones((m, p + 1))
        x[:, :p] = np.lib.stride_tricks.sliding_window_view(seg[:-1], p)[:, ::-1]
        target = seg[p:]
        w = self.forget ** np.arange(m - 1, -1, -1)
        decay = self.forget ** m
        xw = x * w[:, None]
        self.g_acc = decay * self.g_acc + xw.T @ x
        self.b_acc = decay * self.b_acc + xw.T @ target
        self.s_acc = decay * self.s_acc + float(w @ (target * target))
        self.w_acc = decay * self.w_acc + float(w.sum())
        self.acc_upto = self.n_since

    def _solve_stable(self, g: np.ndarray, xt: np.ndarray, q: int) -> np.ndarray:
        """Ridge-regularised solution of the normal equations g·θ = xt whose first q entries are AR
        coefficients (any further entry, the intercept, is not regularised): ridge ``ar_ridge`` × mean diagonal
        of the lag block (from 1e-10 when ``ar_ridge`` is 0), raised tenfold while the solve is singular or the
        AR filter unstable (:func:`ar_stable`); after 12 tries, no AR part (θ = intercept only)."""
        scale = np.trace(g[:q, :q]) / q + 1e-30
        ridge = self.ridge
        reg = np.zeros(len(xt))
        reg[:q] = 1.0
        theta = np.zeros(len(xt))
        for _ in range(12):
            try:
                theta = np.linalg.solve(g + np.diag(ridge * scale * reg), xt)
            except np.linalg.LinAlgError:  # singular (e.g. a constant signal): regularise
                theta = np.zeros(len(xt))
            else:
                # an explosive fit (a root outside the unit circle) would blow the forecast up: regularise more
                if np.all(np.isfinite(theta)) and ar_stable(theta[:q]):
                    break
            ridge = max(ridge * 10.0, 1e-10)
        else:
            theta = np.zeros(len(xt))  # nothing stable: the AR part predicts no change from the intercept
            theta[q:] = xt[q:] / max(g[-1, -1], 1e-12) if len(xt) > q else 0.0
        return theta

    def _fit(self) -> None:
        if self.forget:
            self._fit_forgetting()
            return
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
        coef_q = self._solve_stable(x.T @ x, x.T @ target, q)
        res = target - x @ coef_q
        coef = np.zeros(self.p)
        coef[:q] = coef_q
        # a·(z − m) + m = a·z + m(1 − Σa): the intercept of the same recursion on the values themselves
        self._set_model(coef, mean * (1.0 - float(coef.sum())), float(res @ res) / max(len(res) - self.p, 1))

    def _fit_forgetting(self) -> None:
        """Solve the exponentially forgetting normal equations (see :meth:`_fold`), with the order reduced
        to (effective rows / AR_SAMPLES_PER_COEF) while few rows have been folded in; σ_e² = the weighted mean
        squared residual (Σλ^age (z_k − θ·x_k)² = S − 2θ·b + θᵀGθ over the effective number of rows)."""
        self._fold()
        p = self.p
        w = self.w_acc
        if w <= 0:
            return
        q = max(2, min(p, int(w) // AR_SAMPLES_PER_COEF))
        sel = np.r_[0:q, p]
        g = self.g_acc[np.ix_(sel, sel)]
        b = self.b_acc[sel]
        theta = self._solve_stable(g, b, q)
        sse = self.s_acc - 2.0 * float(theta @ b) + float(theta @ g @ theta)
        coef = np.zeros(p)
        coef[:q] = theta[:q]
        self._set_model(coef, float(theta[q]), sse / max(w - (q + 1), 1.0))

    def _set_model(self, coef: np.ndarray, intercept: float, sigma2: float) -> None:
        """Install z_k = Σ a_j z_{k−j} + c (values in rad) and precompute its k-step predictors."""
        p = self.p
        self.coef = coef
        self.intercept = intercept
        self._fit_id += 1
        self._coef_rev = coef[::-1].copy()
        self._mean_gain = intercept
        s = float(coef.sum())
        self.mean = intercept / (1.0 - s) if abs(1.0 - s) > 1e-9 else self.last_y  # the process mean, for info
        # k-step predictors: row k (k = 0..K) maps [z_n, z_{n−1}, …, z_{n−p+1}, 1] (most recent first) to ẑ_{n+k}
        # (first row of C^k for the companion matrix C of the recursion augmented with the constant state,
        # computed as the row recursion r_k = r_{k−1} C: one vector-matrix product per step)
        c = np.zeros((p + 1, p + 1))
        c[0, :p] = coef
        c[0, p] = intercept
        c[1:p, :p - 1] = np.eye(p - 1)
        c[p, p] = 1.0
        rows = np.empty((self.k_max + 1, p + 1))
        rows[0] = 0.0
        rows[0, 0] = 1.0
        for k in range(1, self.k_max + 1):
            rows[k] = rows[k - 1] @ c
        self.k_rows = np.ascontiguousarray(rows[:, :p])
        self._k_off = rows[:, p].tolist()
        self.sigma2 = max(sigma2, 1e-12)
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
        u = max((t_s - self.last_t) / self.dt, 0.0)
        steps = int(math.ceil(u))
        if steps == 0:
            return self.last_y
        if steps >= len(self.k_rows):
            return float(self.predict(np.array([t_s]))[0][0])
        recent = self._lags()
        a0, a1 = (self.k_rows[steps - 1:steps + 1] @ recent).tolist()
        a0 += self._k_off[steps - 1]
        a1 += self._k_off[steps]
        return a0 + (a1 - a0) * (u - (steps - 1))

    def predict_few(self, t_s: np.ndarray) -> tuple[list[float], list[float]]:
        """Mean and variance at a few times (the quality records): :meth:`predict_point` for the means and the
        cumulative ψ² for the variances, in plain floats (cheaper than numpy's per-call overhead for a handful
        of times); :meth:`predict` when no fit is there yet or a time lies beyond the precomputed predictors."""
        ts = [float(x) for x in t_s]
        if not self.fitted or self.n < self.p or max(ts) - self.last_t >= (len(self.k_rows) - 1) * self.dt:
            m, v = self.predict(np.array(ts))
            return m.tolist(), v.tolist()
        cum = self._psi2(len(self.k_rows)).tolist()
        means, var = [], []
        for t in ts:
            means.append(self.predict_point(t))
            u = max((t - self.last_t) / self.dt, 0.0)
            k = int(u)
            var.append(self.sigma2 * (cum[k] + (cum[k + 1] - cum[k]) * (u - k)))
        return means, var

    def predict(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t_s = np.asarray(t_s, dtype=float)
        if self.n == 0:
            return np.zeros(t_s.shape), np.full(t_s.shape, UNKNOWN_VAR_RAD2)
        if not self.fitted or self.n < self.p:
            return np.full(t_s.shape, self.last_y), np.full(t_s.shape, UNKNOWN_VAR_RAD2)
        t_last = self.last_t
        steps = int(math.ceil((float(t_s.max()) - t_last) / self.dt)) + 1
        steps = max(steps, 1)
        p = self.p
        buf = np.empty(p + steps)
        buf[:p] = self._lags()[::-1]
        a = self._coef_rev
        c = self.intercept
        for j in range(steps):
            buf[p + j] = a @ buf[j:j + p] + c
        path = buf[p - 1:]  # path[0] = the newest observation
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

    def _predict_few(self, axis: int, t_s: np.ndarray) -> tuple[list[float], list[float]]:
        return self.axes[axis].predict_few(t_s)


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
