"""Deck heave track: the pad's NED z from its recent poses, now and a short time ahead (DESIGN.md §4).

The tilt forecaster predicts roll and pitch only; the landing needs the deck height at the solve time and its
motion over the MPC horizon (the z axis is planned relative to the deck, :mod:`companion.pipeline.mpc.response`),
also while the tag is out of view in the last centimetres.  Over a few seconds the heave of a sea (periods of
6–12 s) is close to a parabola, so the track fits

    z(τ) ≈ c0 + c1 τ + c2 τ²,   τ = t − t_last   (least squares over the poses of the last ``window_s``)

and predicts with it, t_last the newest pose time.  Beyond ``max_extrapolation_s`` after t_last the prediction is
held at its value there (a parabola extrapolated far diverges; a held deck is the stale pose's behaviour).  With
fewer than ``min_points`` poses or a span under half the window the fit is not trusted (None): the caller keeps
the last pose's z.  No clock: times are arguments.

Frames and units: NED z of the pad centre (m, down positive), times in seconds.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class HeaveTrack:
    """Sliding-window quadratic fit of the pad's NED z (see module docstring)."""

    def __init__(self, window_s: float, max_extrapolation_s: float, min_points: int = 8):
        if not window_s > 0.0:
            raise ValueError("window_s must be > 0")
        if not max_extrapolation_s >= 0.0:
            raise ValueError("max_extrapolation_s must be >= 0")
        self.window_s = float(window_s)
        self.max_extrapolation_s = float(max_extrapolation_s)
        self.min_points = max(3, int(min_points))
        self._t: deque[float] = deque()
        self._z: deque[float] = deque()
        self._coef: np.ndarray | None = None  # [c2, c1, c0] in τ = t − t_last, None until fitted / after a change

    def reset(self) -> None:
        self._t.clear()
        self._z.clear()
        self._coef = None

    @property
    def last_t_s(self) -> float | None:
        return self._t[-1] if self._t else None

    def update(self, t_s: float, z_ned_m: float) -> None:
        """Add one pad pose (time s, NED z m); non-finite or out-of-order poses are ignored."""
        t, z = float(t_s), float(z_ned_m)
        if not (np.isfinite(t) and np.isfinite(z)) or (self._t and t <= self._t[-1]):
            return
        self._t.append(t)
        self._z.append(z)
        while self._t and self._t[0] < t - self.window_s:
            self._t.popleft()
            self._z.popleft()
        self._coef = None

    def _fit(self) -> np.ndarray | None:
        if self._coef is not None:
            return self._coef
        n = len(self._t)
        if n < self.min_points:
            return None
        t = np.fromiter(self._t, float, n)
        if t[-1] - t[0] < 0.5 * self.window_s:
            return None
        z = np.fromiter(self._z, float, n)
        tau = t - t[-1]
        coef = np.polyfit(tau, z, 2)
        if not np.isfinite(coef).all():
            return None
        self._coef = coef
        return coef

    def predict(self, times_s) -> np.ndarray | None:
        """Pad NED z (m) at ``times_s`` (absolute s; held beyond t_last + max_extrapolation_s), or None when the
        fit is not trusted."""
        coef = self._fit()
        if coef is None:
            return None
        tau = np.asarray(times_s, float) - self._t[-1]
        tau = np.minimum(tau, self.max_extrapolation_s)
        return np.polyval(coef, tau)

    def at(self, t_s: float) -> float | None:
        """Pad NED z (m) at one time ``t_s`` (s), or None (see :meth:`predict`)."""
        z = self.predict(np.array([float(t_s)]))
        return None if z is None else float(z[0])

    def rate(self, t_s: float) -> float | None:
        """Pad NED vertical velocity (m/s, down positive) at ``t_s``: the fitted parabola's slope d/dτ (c2 τ² + c1 τ
        + c0) = 2 c2 τ + c1, 0 beyond the extrapolation limit (where :meth:`predict` holds), or None when the fit
        is not trusted."""
        coef = self._fit()
        if coef is None:
            return None
        tau = float(t_s) - self._t[-1]
        if tau > self.max_extrapolation_s:
            return 0.0
        return float(2.0 * coef[0] * tau + coef[1])
