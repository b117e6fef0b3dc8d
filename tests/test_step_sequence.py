"""The identification step sequence: shape, limits, guards, and that `companion identify` recovers a vehicle
flown through it."""

from __future__ import annotations

import math

import numpy as np

from companion.pipeline.identify import AxisRecord, Segment, fit_axis
from companion.pipeline.step_sequence import Step, StepSequence, commanded_displacement, setpoint_at


def test_default_sequence_shape_and_limits():
    seq = StepSequence()
    assert seq.validate() == []
    assert 80.0 <= seq.duration_s <= 120.0
    assert all(abs(d) < 1e-12 for d in commanded_displacement(seq).values())
    # lead-in, the first x step, its rest, the end
    assert setpoint_at(seq, 0.5, 10.0).label == "lead-in"
    sp = setpoint_at(seq, seq.lead_in_s + 1.0, 10.0)
    assert sp.velocity_ned_m_s == (1.0, 0.0, 0.0) and sp.yaw_rate_rad_s == 0.0 and sp.label == "x+1"
    assert setpoint_at(seq, seq.lead_in_s + 7.0, 10.0).velocity_ned_m_s == (0.0, 0.0, 0.0)
    end = setpoint_at(seq, seq.duration_s + 0.1, 10.0)
    assert end.done and end.velocity_ned_m_s == (0.0, 0.0, 0.0)
    # every axis is stepped both ways
    seen = {}
    for t in np.arange(0.0, seq.duration_s, 0.05):
        sp = setpoint_at(seq, float(t), 10.0)
        for axis, v in zip(("x", "y", "z", "heading"), (*sp.velocity_ned_m_s, sp.yaw_rate_rad_s)):
            if v:
                seen.setdefault(axis, set()).add(math.copysign(1.0, v))
    assert seen == {a: {1.0, -1.0} for a in ("x", "y", "z", "heading")}


def test_limits_are_validated():
    bad = StepSequence(steps=(Step("x", 3.0, 5.0, 5.0), Step("q", 1.0, 5.0, 5.0), Step("z", 0.5, 0.0, 1.0)))
    fields = [f for f, _ in bad.validate()]
    assert fields == ["steps[0].value", "steps[1].axis", "steps[2]"]


def test_guards():
    seq = StepSequence(steps=(Step("z", 0.5, 4.0, 4.0), Step("z", -0.5, 4.0, 4.0), Step("x", 1.0, 4.0, 4.0)),
                       lead_in_s=0.0, min_height_m=4.0, max_height_m=20.0, max_excursion_m=5.0)
    down, up, x = 1.0, 9.0, 17.0
    assert setpoint_at(seq, down, 10.0).velocity_ned_m_s[2] == 0.5
    low = setpoint_at(seq, down, 3.0)  # no descent below the safe height
    assert low.velocity_ned_m_s[2] == 0.0 and low.guarded == ("z",)
    assert setpoint_at(seq, down, None).velocity_ned_m_s[2] == 0.0  # height unknown: hold z
    assert setpoint_at(seq, up, 3.0).velocity_ned_m_s[2] == -0.5  # climbing out of it is allowed
    assert setpoint_at(seq, up, 25.0).velocity_ned_m_s[2] == 0.0
    assert setpoint_at(seq, x, 10.0, (6.0, 0.0)).velocity_ned_m_s[0] == 0.0  # further out: refused
    assert setpoint_at(seq, x, 10.0, (-6.0, 0.0)).velocity_ned_m_s[0] == 1.0  # back towards the start: allowed
    assert setpoint_at(seq, x, 10.0, (2.0, 0.0)).velocity_ned_m_s[0] == 1.0


def test_identify_recovers_a_vehicle_flown_through_the_sequence():
    """The sequence at 20 Hz into a known first-order lag with dead time (x axis), measured at ~42 Hz with noise:
    the identification recovers it."""
    seq = StepSequence()
    rng = np.random.default_rng(2)
    ts = np.arange(0.0, seq.duration_s, 0.05)
    us = np.array([setpoint_at(seq, float(t), 10.0).velocity_ned_m_s[0] for t in ts])
    t = np.cumsum(rng.uniform(0.018, 0.030, int(seq.duration_s / 0.02)))
    t = t[t < seq.duration_s]
    k, tau, theta = 0.8, 0.6, 0.17
    # exact solution for a ZOH input delayed by θ, on a 1 ms grid
    grid = np.arange(0.0, seq.duration_s, 0.001)
    u_grid = us[np.clip(np.searchsorted(ts, grid - theta, side="right") - 1, 0, None)] * (grid >= theta)
    v = np.zeros_like(grid)
    a = math.exp(-0.001 / tau)
    for i in range(1, len(grid)):
        v[i] = a * v[i - 1] + (1 - a) * k * u_grid[i - 1]
    y = np.interp(t, grid, v) + rng.normal(0.0, 0.01, len(t))
    fit = fit_axis(AxisRecord("x", ts, us, t, y, (Segment("identify", 0.0, seq.duration_s),)))
    assert abs(fit.gain - k) < 0.015 and abs(fit.time_constant_s - tau) < 0.03 and abs(fit.dead_time_s - theta) < 0.01
    assert fit.n_steps == 4
