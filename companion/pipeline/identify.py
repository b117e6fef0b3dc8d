"""Identification of the vehicle's closed-loop answer to velocity and yaw-rate setpoints (issue 12, item 2).

What is fitted, per axis (x, y, z velocity in PX4 local NED, m/s; heading rate, rad/s): the first-order lag with
dead time (FOPDT) that the MPC's vehicle model uses (``companion.schema.mpc``, ``*_response_*`` keys)::

    τ·v̇(t) + v(t) = K·v_sp(t − θ)          gain K, time constant τ (s), dead time θ (s)

from time series of setpoints and measured velocities on their own, possibly irregular, timestamps.  The setpoint
is a zero-order-hold signal: the value sent at ``t_i`` holds until ``t_{i+1}`` (PX4 keeps the last offboard
setpoint).  The fit is on velocities, never positions (PX4's estimated positions drift from the integral of its
velocities).  The heading axis uses the measured yaw rate (MAVLink ATTITUDE ``yawspeed``, body z rate; it equals
the NED heading rate at small tilt).

Method.  The data are cut into segments (windows of flight with their own name, e.g. one step and the time
until the next step); an axis uses only the segments in which its setpoint moved by at least ``min_step``
(steps at the segment's start count).  Contiguous used segments form a run, simulated as one piece; each run
has its own free initial velocity ``v0`` (the state the previous, unused, flight left), so the model of a run
starting at ``t0`` is::

    v(t) = v0·exp(−(t − t0)/τ) + K·s(t; τ, θ),   s = the unit-gain zero-state answer to v_sp(· − θ)

(a step back to zero alone says nothing about K: from a free initial state its answer is a pure decay; inside a
run its initial state is the model's own, so it does).

s is simulated on a uniform grid of ``grid_step_s`` with the exact discretisation of the lag for an input held
over one grid step, the input of a step being the mean of the delayed ZOH setpoint over it (exact integral of a
piecewise-constant signal, so a setpoint change between grid points is neither lost nor rounded to the grid and
the answer is continuous in θ), then linearly interpolated at the measurement times.  For given (τ, θ) the model
is linear in K and the v0's, which are solved exactly (variable projection).  θ is searched on a grid (a global
search: the output-error cost is not convex in θ), τ by a bounded scalar minimisation at each θ
(``scipy.optimize.minimize_scalar``), and the best point is polished by ``scipy.optimize.least_squares`` over
(K, τ, θ, v0…) jointly with a soft-L1 loss whose scale is three robust standard deviations of the grid fit's
residuals (noise plus model error), so rare glitches do not pull the fit while the common residuals are treated
as in ordinary least squares.  The measurement noise is estimated from the median absolute first difference.

Fit quality: RMSE, R² (variance explained, 1 − SSE/SST over the samples used), the number of samples, of
setpoint steps (jumps ≥ ``min_step``) and the setpoint range used, the noise estimate, standard errors of K, τ, θ
from the polish's Jacobian (they assume white residuals, so model error makes them optimistic), and a breakdown
per segment: the pooled model's RMSE/R² on each segment and, where the segment alone has enough excitation, its
own FOPDT (its own v0; for a segment whose setpoint is held at zero, K is fixed to the pooled fit's).

What a FOPDT averages.  A multicopter under PX4's velocity PID does not answer with one lag: with drag, the
proportional part gives a fast rise to a fraction of the command and the integral part a slow creep to the
rest (time constant of seconds).  One lag fitted over windows of several seconds settles between the two: its K is
below the eventual steady state, its τ longer than the fast rise alone.  That is the model the MPC's horizon (about
one second) sees best, so the shipped keys are the FOPDT's.  As extra information :func:`fit_axis` also fits the
two-part model ``K·e^{−θs}[(1 − c)/(τ_f s + 1) + c/(τ_c s + 1)]`` (same θ, a fast part and a creep part with
share c) and reports τ_f, τ_c, c, and its RMSE (:class:`CreepFit`); no config key uses it.

Refusals (:class:`NotIdentifiable`, with a message saying what to fly): no segment in which the setpoint moved
by ``min_step``, too few samples or seconds, a measured answer buried in the noise, a time constant or dead time
that runs to its search bound, or a fit that explains less than ``min_r2`` of the variance.

Pure: numpy and scipy only, no I/O, no clock; timestamps come in as arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
from scipy import optimize, signal

AXES = ("x", "y", "z", "heading")
UNITS = {"x": "m/s", "y": "m/s", "z": "m/s", "heading": "rad/s", "xy": "m/s"}
#: Smallest setpoint change (axis unit) that counts as excitation: a step, or the range of a sweep.
DEFAULT_MIN_STEP = {"x": 0.2, "y": 0.2, "z": 0.2, "heading": 0.15, "xy": 0.2}


class NotIdentifiable(ValueError):
    """The record does not allow the fit of an axis; the message says why and what to fly."""


@dataclass(frozen=True)
class Segment:
    """A window of flight [t_start_s, t_end_s) (record time, s) whose measurements may be used; ``name`` labels
    it in the breakdown (a step-sequence label, a mission phase)."""

    name: str
    t_start_s: float
    t_end_s: float


@dataclass(frozen=True)
class AxisRecord:
    """One axis of a flight record: the setpoint as ZOH events (``setpoint[i]`` holds from ``setpoint_t_s[i]``),
    the measured velocity / rate at ``t_s``, and the windows of flight that may be used.  Units: m/s (x, y, z NED)
    or rad/s (heading); times in one clock, seconds."""

    axis: str
    setpoint_t_s: np.ndarray
    setpoint: np.ndarray
    t_s: np.ndarray
    measured: np.ndarray
    segments: tuple[Segment, ...]

    def __post_init__(self) -> None:
        ts, us = np.asarray(self.setpoint_t_s, float), np.asarray(self.setpoint, float)
        t, y = np.asarray(self.t_s, float), np.asarray(self.measured, float)
        if ts.shape != us.shape or t.shape != y.shape:
            raise ValueError(f"{self.axis}: times and values differ in length")
        ok_u, ok_y = np.isfinite(ts) & np.isfinite(us), np.isfinite(t) & np.isfinite(y)
        i, j = np.argsort(ts[ok_u], kind="stable"), np.argsort(t[ok_y], kind="stable")
        object.__setattr__(self, "setpoint_t_s", ts[ok_u][i])
        object.__setattr__(self, "setpoint", us[ok_u][i])
        object.__setattr__(self, "t_s", t[ok_y][j])
        object.__setattr__(self, "measured", y[ok_y][j])
        object.__setattr__(self, "segments", tuple(self.segments))


@dataclass(frozen=True)
class SegmentFit:
    """One segment of an axis fit: the pooled model on it and, if the segment alone is identifiable, its own
    FOPDT (``gain`` … ``r2_own``; None otherwise, with the reason in ``note``)."""

    name: str
    t_start_s: float
    t_end_s: float
    n_samples: int
    setpoint_range: float
    rmse: float
    r2: float
    gain: float | None = None
    time_constant_s: float | None = None
    dead_time_s: float | None = None
    rmse_own: float | None = None
    r2_own: float | None = None
    note: str = ""


@dataclass(frozen=True)
class CreepFit:
    """Extra information: the two-part answer K·e^{−θs}[(1 − c)/(τ_f s + 1) + c/(τ_c s + 1)] (same θ as the
    FOPDT), K = ``gain``, c = ``creep_share``."""

    gain: float
    fast_time_constant_s: float
    creep_time_constant_s: float
    creep_share: float
    rmse: float
    r2: float


@dataclass(frozen=True)
class AxisFit:
    """The FOPDT of one axis (or of x and y pooled, ``axis == "xy"``) with its fit quality."""

    axis: str
    gain: float
    time_constant_s: float
    dead_time_s: float
    gain_stderr: float
    time_constant_stderr_s: float
    dead_time_stderr_s: float
    rmse: float
    r2: float
    n_samples: int
    n_steps: int
    setpoint_range: float
    duration_s: float
    noise_std: float
    segments: tuple[SegmentFit, ...] = ()
    creep: CreepFit | None = None
    warnings: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in (
            "axis", "gain", "time_constant_s", "dead_time_s", "gain_stderr", "time_constant_stderr_s",
            "dead_time_stderr_s", "rmse", "r2", "n_samples", "n_steps", "setpoint_range", "duration_s", "noise_std")}
        d["unit"] = UNITS.get(self.axis, "")
        d["segments"] = [dict(vars(s)) for s in self.segments]
        d["creep"] = dict(vars(self.creep)) if self.creep is not None else None
        d["warnings"] = list(self.warnings)
        return d


@dataclass(frozen=True)
class FitSettings:
    """Search ranges and acceptance limits of :func:`fit_axis` (s, axis units)."""

    min_step: float = 0.2                 # smallest setpoint change that is excitation (axis unit)
    dead_time_max_s: float = 0.6          # θ searched on [0, dead_time_max_s] ...
    dead_time_grid_step_s: float = 0.02   # ... on this grid, then refined continuously
    time_constant_min_s: float = 0.02     # τ search range
    time_constant_max_s: float = 10.0
    grid_step_s: float = 0.002            # simulation grid
    min_segment_s: float = 1.0            # shorter pieces of flight are not used
    response_window_s: float | None = None  # fit only this long after each piece's start (None: all of it)
    min_samples: int = 40                 # refuse below this many samples ...
    min_duration_s: float = 2.0           # ... or seconds of excited flight
    min_r2: float = 0.8                   # refuse a fit that explains less of the variance
    per_segment: bool = True              # also fit each piece alone (the breakdown)
    creep: bool = True                    # also fit the two-part model (information)


# ---------------------------------------------------------------------------------------------------- the model


def _zoh_integral(ts: np.ndarray, us: np.ndarray, t: np.ndarray) -> np.ndarray:
    """∫_{ts[0]}^{t} u(s) ds of the ZOH signal (u = us[0] before ts[0]), at each t."""
    if len(ts) == 1:
        return us[0] * (t - ts[0])
    knots = np.concatenate(([0.0], np.cumsum(us[:-1] * np.diff(ts))))
    i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1)
    return knots[i] + us[i] * (t - ts[i])


def _zoh_value(ts: np.ndarray, us: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1)
    return us[i]


@dataclass
class _Part:
    """A segment inside a run: its samples are ``slice(lo, hi)`` of the run's arrays."""

    name: str
    t0: float
    t1: float
    lo: int
    hi: int
    u_range: float
    n_steps: int
    gain_informative: bool


@dataclass
class _Window:
    """A run of contiguous used segments, simulated as one piece from one free initial velocity: its grid, its
    samples, the setpoint history and its segments (``parts``)."""

    t0: float
    grid: np.ndarray
    t: np.ndarray
    y: np.ndarray
    ts: np.ndarray
    us: np.ndarray
    parts: list = field(default_factory=list)
    _ubar: dict = field(default_factory=dict)

    def ubar(self, theta: float) -> np.ndarray:
        """Mean of the delayed ZOH setpoint over each grid step, u(· − θ)."""
        key = round(float(theta), 12)
        if key not in self._ubar:
            if len(self._ubar) > 64:
                self._ubar.clear()
            F = _zoh_integral(self.ts, self.us, self.grid - theta)
            self._ubar[key] = np.diff(F) / np.diff(self.grid)
        return self._ubar[key]

    def lag(self, theta: float, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """Unit-gain zero-state answer s(t) and the free decay exp(−(t − t0)/τ) at the samples."""
        dt = self.grid[1] - self.grid[0]
        a = math.exp(-dt / tau)
        s = signal.lfilter([1.0 - a], [1.0, -a], self.ubar(theta))
        s = np.interp(self.t, self.grid, np.concatenate(([0.0], s)))
        return s, np.exp(-(self.t - self.t0) / tau)


def fopdt_response(setpoint_t_s, setpoint, t_s, gain: float, time_constant_s: float, dead_time_s: float,
                   t0_s: float | None = None, v0: float = 0.0, grid_step_s: float = 0.002) -> np.ndarray:
    """τ·v̇ + v = K·v_sp(t − θ) from v(t0) = ``v0`` (t0 = first of ``t_s`` by default), sampled at ``t_s``;
    the setpoint is the ZOH signal of (``setpoint_t_s``, ``setpoint``)."""
    ts, us = np.asarray(setpoint_t_s, float), np.asarray(setpoint, float)
    t = np.asarray(t_s, float)
    t0 = float(t[0]) if t0_s is None else float(t0_s)
    n = max(1, int(math.ceil((t[-1] - t0) / grid_step_s)))
    w = _Window(t0, t0 + grid_step_s * np.arange(n + 1), t, np.zeros_like(t), ts, us)
    s, e = w.lag(dead_time_s, time_constant_s)
    return gain * s + v0 * e


def _project(shared: list[np.ndarray], local: list[np.ndarray], ys: list[np.ndarray]):
    """Linear least squares y_j ≈ S_j·a + L_j·b_j over segments j (a shared, b_j per segment), by projecting
    each segment's local columns out (QR).  Returns (a, [b_j], residual vector)."""
    ps, py, qs = [], [], []
    for S, L, y in zip(shared, local, ys):
        Q, _ = np.linalg.qr(L)
        ps.append(S - Q @ (Q.T @ S))
        py.append(y - Q @ (Q.T @ y))
        qs.append(Q)
    A, b = np.vstack(ps), np.concatenate(py)
    a = np.linalg.lstsq(A, b, rcond=None)[0]
    res = b - A @ a
    locs = [np.linalg.lstsq(L, y - S @ a, rcond=None)[0] for S, L, y in zip(shared, local, ys)]
    return a, locs, res


def _fopdt_sse(windows: list[_Window], theta: float, tau: float, fixed_gain: float | None = None):
    """SSE of the best (K, v0…) for (θ, τ) (K = ``fixed_gain`` if given), with K and the v0's."""
    sh, lo, ys = [], [], []
    for w in windows:
        s, e = w.lag(theta, tau)
        if fixed_gain is None:
            sh.append(s[:, None])
            ys.append(w.y)
        else:
            sh.append(np.zeros((len(s), 0)))
            ys.append(w.y - fixed_gain * s)
        lo.append(e[:, None])
    a, locs, res = _project(sh, lo, ys)
    k = float(a[0]) if fixed_gain is None else float(fixed_gain)
    return float(res @ res), k, [float(b[0]) for b in locs]


# ---------------------------------------------------------------------------------------------------- data prep


def _noise_std(windows: list[_Window]) -> float:
    d = np.concatenate([np.diff(w.y) for w in windows if len(w.y) > 2])
    if not len(d):
        return 0.0
    return float(np.median(np.abs(d - np.median(d))) / 0.6745 / math.sqrt(2.0))


def _pieces(rec: AxisRecord, st: FitSettings) -> list[_Part]:
    """The record's segments cut at setpoint jumps ≥ min_step inside them; kept: those at least
    ``min_segment_s`` long in which the setpoint moved by ≥ min_step (a jump at the start included).  ``lo``/``hi``
    index ``rec.t_s``."""
    ts, us = rec.setpoint_t_s, rec.setpoint
    out: list[_Part] = []
    if len(ts) == 0:
        return out
    jump_t = ts[1:][np.abs(np.diff(us)) >= st.min_step]
    for seg in rec.segments:
        a = max(seg.t_start_s, ts[0] + st.dead_time_max_s)
        b = seg.t_end_s
        cuts = [float(c) for c in jump_t if a + st.min_segment_s <= c <= b - st.min_segment_s]
        edges = [a, *cuts, b]
        for k in range(len(edges) - 1):
            t0, t1 = edges[k], edges[k + 1]
            if t1 - t0 < st.min_segment_s:
                continue
            t_use = t1 if st.response_window_s is None else min(t1, t0 + st.response_window_s)
            lo, hi = int(np.searchsorted(rec.t_s, t0, "left")), int(np.searchsorted(rec.t_s, t_use, "left"))
            if hi - lo < 5:
                continue
            before = _zoh_value(ts, us, np.array([t0 - st.dead_time_max_s]))
            own = np.concatenate((_zoh_value(ts, us, np.array([t0])), us[(ts > t0) & (ts < t1)]))
            inside = us[(ts > t0 - st.dead_time_max_s) & (ts < t1)]
            vals = np.concatenate((before, inside))
            u_range = float(vals.max() - vals.min())
            if u_range < st.min_step:
                continue
            out.append(_Part(seg.name if len(edges) == 2 else f"{seg.name}@{t0 - seg.t_start_s:.1f}s", float(t0), float(t1), lo, hi, u_range,
                             int(np.count_nonzero(np.abs(np.diff(vals)) >= st.min_step)),
                             bool(np.max(np.abs(own)) >= st.min_step)))
    return out


def _runs(rec: AxisRecord, parts: list[_Part], st: FitSettings, label: str = "") -> list[_Window]:
    """Group contiguous pieces (one ends where the next starts) into runs, one :class:`_Window` each."""
    groups: list[list[_Part]] = []
    for p in sorted(parts, key=lambda q: q.t0):
        if groups and abs(p.t0 - groups[-1][-1].t1) <= 1e-9:
            groups[-1].append(p)
        else:
            groups.append([p])
    out = []
    for g in groups:
        t0, t1 = g[0].t0, g[-1].t1
        n = max(1, int(math.ceil((t1 - t0) / st.grid_step_s)))
        idx = np.concatenate([np.arange(p.lo, p.hi) for p in g])
        w = _Window(t0, t0 + st.grid_step_s * np.arange(n + 1), rec.t_s[idx], rec.measured[idx],
                    rec.setpoint_t_s, rec.setpoint)
        k = 0
        for p in g:
            w.parts.append(replace(p, name=label + p.name, lo=k, hi=k + p.hi - p.lo))
            k += p.hi - p.lo
        out.append(w)
    return out


# ---------------------------------------------------------------------------------------------------- the fit


def _fit_windows(windows: list[_Window], st: FitSettings, label: str, unit: str, fixed_gain: float | None = None):
    """FOPDT over windows: θ grid × bounded τ search (variable projection), then the joint least-squares
    polish.  Returns (K, τ, θ, v0s, stderrs, residuals, noise); K = ``fixed_gain`` when given."""
    n_samples = sum(len(w.t) for w in windows)
    duration = sum(w.grid[-1] - w.grid[0] for w in windows)
    if n_samples < st.min_samples or duration < st.min_duration_s:
        raise NotIdentifiable(f"{label}: only {n_samples} samples over {duration:.1f} s of excited flight "
                              f"(needs ≥ {st.min_samples} samples and ≥ {st.min_duration_s:g} s): fly longer steps")
    y = np.concatenate([w.y for w in windows])
    noise = _noise_std(windows)
    spread = float(np.std(y))
    if spread < 3.0 * noise:
        raise NotIdentifiable(f"{label}: the measured answer (std {spread:.3g} {unit}) is buried in the noise "
                              f"(σ {noise:.3g} {unit}): fly larger steps")
    lt_min, lt_max = math.log(st.time_constant_min_s), math.log(st.time_constant_max_s)
    best = None
    for theta in np.arange(0.0, st.dead_time_max_s + 1e-9, st.dead_time_grid_step_s):
        r = optimize.minimize_scalar(lambda lt: _fopdt_sse(windows, theta, math.exp(lt), fixed_gain)[0],
                                     bounds=(lt_min, lt_max), method="bounded", options={"xatol": 1e-3})
        if best is None or r.fun < best[0]:
            best = (float(r.fun), float(theta), math.exp(float(r.x)))
    _, theta0, tau0 = best
    _, k0, v0s = _fopdt_sse(windows, theta0, tau0, fixed_gain)
    free_k = fixed_gain is None

    def unpack(p):
        return (p[0], p[1], p[2], p[3:]) if free_k else (fixed_gain, p[0], p[1], p[2:])

    def residuals(p):
        k, tau, theta, v0 = unpack(p)
        out = []
        for w, v in zip(windows, v0):
            s, e = w.lag(theta, tau)
            out.append(k * s + v * e - w.y)
        return np.concatenate(out)

    # soft-L1 scale: three robust standard deviations of the grid fit's residuals (noise and model error), so
    # only residuals far out of the common run (glitches) lose weight
    r_grid = residuals(np.array(([k0] if free_k else []) + [tau0, theta0, *v0s]))
    scale = max(3.0 * 1.4826 * float(np.median(np.abs(r_grid - np.median(r_grid)))), noise, 1e-6)
    head_lo, head_hi = [st.time_constant_min_s, 0.0], [st.time_constant_max_s, st.dead_time_max_s]
    if free_k:
        head_lo, head_hi = [1e-3] + head_lo, [1e3] + head_hi
    nh = len(head_lo)
    lo = np.array(head_lo + [-np.inf] * len(windows))
    hi = np.array(head_hi + [np.inf] * len(windows))
    p0 = np.array(([k0] if free_k else []) + [tau0, theta0, *v0s])
    p0[:nh] = np.clip(p0[:nh], lo[:nh] + 1e-9, hi[:nh] - 1e-9)
    sol = optimize.least_squares(residuals, p0, bounds=(lo, hi), loss="soft_l1", f_scale=scale, x_scale="jac",
                                 diff_step=1e-4)
    p = sol.x  # a descent from the grid point: its robust cost is never above the grid point's
    res = residuals(p)
    stderr = [math.nan, math.nan, math.nan]
    try:
        J = sol.jac
        dof = max(1, len(res) - len(p))
        cov = np.linalg.pinv(J.T @ J) * float(res @ res) / dof
        sd = [float(math.sqrt(max(cov[i, i], 0.0))) for i in range(nh)]
        stderr = sd if free_k else [math.nan] + sd
    except (np.linalg.LinAlgError, ValueError):
        pass
    k, tau, theta, v0 = unpack(p)
    if tau >= 0.99 * st.time_constant_max_s or tau <= 1.01 * st.time_constant_min_s:
        raise NotIdentifiable(f"{label}: the time constant ran to its search bound ({tau:.3g} s, range "
                              f"{st.time_constant_min_s:g}–{st.time_constant_max_s:g} s): not a first-order answer")
    if theta >= st.dead_time_max_s - 1e-3:
        raise NotIdentifiable(f"{label}: the dead time ran to its search bound ({theta:.3g} s): the record does not "
                              f"show when the vehicle answers; fly clean steps (or raise the search range)")
    return float(k), float(tau), float(max(theta, 0.0) if theta > 1e-6 else 0.0), [float(v) for v in v0], \
        tuple(stderr), res, noise


def _r2(res: np.ndarray, y: np.ndarray) -> float:
    sst = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - float(res @ res) / sst if sst > 0 else math.nan


def _creep_fit(windows: list[_Window], k: float, theta: float, tau: float, v0s: list[float]) -> CreepFit | None:
    """Two lags sharing θ, K·[(1 − c)/(τ_f s + 1) + c/(τ_c s + 1)], each with a free initial state per run:
    least squares over (K, c, τ_f, τ_c, initial states) with 0 ≤ c ≤ 1, started from the FOPDT."""
    n = len(windows)

    def residuals(p):
        kk, c, tf, tc = p[:4]
        out = []
        for j, w in enumerate(windows):
            sf, ef = w.lag(theta, tf)
            sc, ec = w.lag(theta, tc)
            out.append(kk * ((1 - c) * sf + c * sc) + p[4 + j] * ef + p[4 + n + j] * ec - w.y)
        return np.concatenate(out)

    p0 = np.array([k, 0.2, 0.7 * tau, max(3.0, 5.0 * tau), *[0.8 * v for v in v0s], *[0.2 * v for v in v0s]])
    lo = np.array([1e-3, 0.0, 0.01, 0.05] + [-np.inf] * (2 * n))
    hi = np.array([1e3, 1.0, 20.0, 30.0] + [np.inf] * (2 * n))
    try:
        sol = optimize.least_squares(residuals, p0, bounds=(lo, hi), x_scale="jac", diff_step=1e-4)
    except (ValueError, np.linalg.LinAlgError):
        return None
    kk, c, tf, tc = (float(v) for v in sol.x[:4])
    if tf > tc:
        tf, tc, c = tc, tf, 1.0 - c
    res = residuals(sol.x)
    y = np.concatenate([w.y for w in windows])
    return CreepFit(gain=kk, fast_time_constant_s=tf, creep_time_constant_s=tc, creep_share=c,
                    rmse=float(math.sqrt(res @ res / len(res))), r2=_r2(res, y))


def fit_records(records: Sequence[AxisRecord], settings: FitSettings = FitSettings(), label: str | None = None) -> AxisFit:
    """One FOPDT (shared K, τ, θ) over every excited segment of ``records`` (several records pool axes, e.g. x
    and y into the controller's one horizontal model).  Raises :class:`NotIdentifiable`."""
    st = settings
    label = label or "+".join(r.axis for r in records)
    unit = UNITS.get(records[0].axis, "") if records else ""
    windows: list[_Window] = []
    singles = []
    for rec in records:
        parts = _pieces(rec, st)
        tag = f"{rec.axis}:" if len(records) > 1 else ""
        windows += _runs(rec, parts, st, tag)
        singles += [(rec, p, tag) for p in parts]
    if not windows:
        ranges = []
        for rec in records:
            u = rec.setpoint
            ranges.append(f"{rec.axis} {float(u.max() - u.min()) if len(u) else 0.0:.3g} {unit}")
        raise NotIdentifiable(f"{label}: not enough excitation: no segment of flight in which the setpoint moved by "
                              f"≥ {st.min_step:g} {unit} (setpoint range over the whole record: {', '.join(ranges)}): "
                              f"fly steps of at least {st.min_step:g} {unit} on this axis")
    k, tau, theta, v0s, se, res, noise = _fit_windows(windows, st, label, unit)
    y = np.concatenate([w.y for w in windows])
    rmse, r2 = float(math.sqrt(res @ res / len(res))), _r2(res, y)
    if not r2 >= st.min_r2:
        raise NotIdentifiable(f"{label}: the FOPDT explains only {100 * r2:.0f} % of the variance (RMSE {rmse:.3g} "
                              f"{unit}; needs ≥ {100 * st.min_r2:.0f} %): this record does not show a first-order "
                              f"answer to the setpoint (were the setpoints reaching the vehicle in OFFBOARD?); fly clean steps of "
                              f"this axis in still air")
    warnings = []
    segs, i = [], 0
    own = {}
    if st.per_segment and len(singles) > 1:
        st1 = replace(st, min_duration_s=st.min_segment_s, min_samples=min(st.min_samples, 20))
        for rec, p, tag in singles:
            w1 = _runs(rec, [p], st, tag)[0]
            try:
                fixed = None if p.gain_informative else k
                ks, ts_, ths, _, _, rs, _ = _fit_windows([w1], st1, tag + p.name, unit, fixed)
                own[(tag + p.name, p.t0)] = (ks, ts_, ths, float(math.sqrt(rs @ rs / len(rs))), _r2(rs, w1.y),
                                             "" if fixed is None else "setpoint held at 0: K fixed to the pooled fit")
            except NotIdentifiable as exc:
                own[(tag + p.name, p.t0)] = str(exc)
    for w in windows:
        r_w = res[i:i + len(w.y)]
        i += len(w.y)
        for p in w.parts:
            r, yy = r_w[p.lo:p.hi], w.y[p.lo:p.hi]
            sf = SegmentFit(p.name, p.t0, p.t1, p.hi - p.lo, p.u_range, float(math.sqrt(r @ r / len(r))), _r2(r, yy))
            o = own.get((p.name, p.t0))
            if isinstance(o, tuple):
                sf = replace(sf, gain=o[0], time_constant_s=o[1], dead_time_s=o[2], rmse_own=o[3], r2_own=o[4], note=o[5])
            elif isinstance(o, str):
                sf = replace(sf, note=o)
            segs.append(sf)
    creep = _creep_fit(windows, k, theta, tau, v0s) if st.creep else None
    return AxisFit(axis=label, gain=k, time_constant_s=tau, dead_time_s=theta, gain_stderr=se[0],
                   time_constant_stderr_s=se[1], dead_time_stderr_s=se[2], rmse=rmse, r2=r2, n_samples=len(y),
                   n_steps=sum(p.n_steps for w in windows for p in w.parts),
                   setpoint_range=max(p.u_range for w in windows for p in w.parts),
                   duration_s=float(sum(w.grid[-1] - w.grid[0] for w in windows)), noise_std=noise,
                   segments=tuple(segs), creep=creep, warnings=tuple(warnings))


def fit_axis(record: AxisRecord, settings: FitSettings | None = None) -> AxisFit:
    """The FOPDT of one axis (settings default: :class:`FitSettings` with the axis's ``DEFAULT_MIN_STEP``)."""
    st = settings or FitSettings(min_step=DEFAULT_MIN_STEP.get(record.axis, 0.2))
    return fit_records([record], st, record.axis)


def identify(records: dict[str, AxisRecord], settings: dict[str, FitSettings] | None = None) -> dict[str, AxisFit | str]:
    """Fit every axis in ``records`` (keys from :data:`AXES`) and the pooled horizontal model ``"xy"`` (x and y
    as one least-squares problem: the controller has one horizontal model, and the pooled fit is the single
    model closest to both in the least-squares sense).  Values: an :class:`AxisFit`, or the refusal message."""
    settings = settings or {}
    out: dict[str, AxisFit | str] = {}
    for axis in AXES:
        if axis in records:
            try:
                out[axis] = fit_axis(records[axis], settings.get(axis))
            except NotIdentifiable as exc:
                out[axis] = str(exc)
    horizontal = [records[a] for a in ("x", "y") if a in records]
    if horizontal:
        st = settings.get("xy") or FitSettings(min_step=DEFAULT_MIN_STEP["xy"])
        try:
            fit = fit_records(horizontal, replace(st, per_segment=False), "xy")
            notes = list(fit.warnings)
            fx, fy = out.get("x"), out.get("y")
            if isinstance(fx, AxisFit) and isinstance(fy, AxisFit):
                for name, a, b in (("gain", fx.gain, fy.gain), ("time constant", fx.time_constant_s, fy.time_constant_s)):
                    if abs(a - b) > 0.25 * max(abs(a), abs(b)):
                        notes.append(f"x and y differ in {name} by more than 25 % ({a:.3g} vs {b:.3g}): the pooled "
                                     f"model is a compromise")
            else:
                notes.append("only one horizontal axis identified: the xy model is that axis alone")
            out["xy"] = replace(fit, segments=(), warnings=tuple(notes))
        except NotIdentifiable as exc:
            out["xy"] = str(exc)
    return out


#: The controller's config keys (companion.schema.mpc) for each identified model.
CONFIG_KEYS = {
    "xy": ("xy_response_gain", "xy_response_time_constant_s", "xy_response_dead_time_s"),
    "z": ("z_response_gain", "z_response_time_constant_s", "z_response_dead_time_s"),
    "heading": ("heading_response_gain", "heading_response_time_constant_s", "heading_response_dead_time_s"),
}


def config_values(fits: dict[str, AxisFit | str], decimals: int = 2) -> dict[str, float]:
    """The ``mpc.*_response_*`` values of the identified models (refused models are left out), rounded."""
    out = {}
    for model, keys in CONFIG_KEYS.items():
        f = fits.get(model)
        if isinstance(f, AxisFit):
            for key, v in zip(keys, (f.gain, f.time_constant_s, f.dead_time_s)):
                out[key] = round(float(v), decimals)
    return out
