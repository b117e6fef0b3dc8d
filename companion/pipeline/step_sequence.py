"""A step sequence for identifying the vehicle's answer to setpoints (the input of ``companion identify``).

The setpoint as a function of the time since the sequence started: per axis (x, y, z velocity in PX4 local NED,
m/s, z positive down; heading rate, rad/s) a step of ``value`` held ``hold_s``, then zero for ``rest_s``, one axis
at a time.  Steps come in opposite pairs (+v then −v) so that the commanded displacement of each pair is zero
and the vehicle ends near where it started; :func:`commanded_displacement` gives the integral of the sequence.

Guards, evaluated on the caller's measurements at each call (pure: no clock, no I/O):

- height: a step that would descend (vz > 0) while the vehicle is below ``min_height_m`` above the deck, or climb
  (vz < 0) above ``max_height_m``, is replaced by zero on that axis;
- excursion: a horizontal step that points further away from the start while the vehicle is more than
  ``max_excursion_m`` from it is replaced by zero on that axis;
- limits: :func:`validate` refuses a sequence whose steps exceed the speed / yaw-rate limits.

A guarded step is reported in :class:`StepSetpoint` (``guarded``), so the record shows it; ``companion identify``
sees the setpoint actually sent, so a guarded step is simply less excitation, never a wrong fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

AXES = ("x", "y", "z", "heading")


@dataclass(frozen=True)
class Step:
    """One step: ``axis`` at ``value`` (m/s or rad/s) for ``hold_s``, then zero for ``rest_s``."""

    axis: str
    value: float
    hold_s: float
    rest_s: float

    @property
    def duration_s(self) -> float:
        return self.hold_s + self.rest_s

    @property
    def label(self) -> str:
        return f"{self.axis}{self.value:+g}"


def default_steps(horizontal_m_s: float = 1.0, vertical_m_s: float = 0.5, yaw_rate_rad_s: float = 0.5,
                  horizontal_hold_s: float = 6.0, vertical_hold_s: float = 4.0, yaw_hold_s: float = 4.0) -> tuple[Step, ...]:
    """x +v/−v, y +v/−v, z down/up, heading +r/−r, each followed by as long at zero (like the PX4 SIH recording,
    about 100 s)."""
    out = []
    for axis, v, hold in (("x", horizontal_m_s, horizontal_hold_s), ("y", horizontal_m_s, horizontal_hold_s),
                          ("z", vertical_m_s, vertical_hold_s), ("heading", yaw_rate_rad_s, yaw_hold_s)):
        out += [Step(axis, v, hold, hold), Step(axis, -v, hold, hold)]
    return tuple(out)


@dataclass(frozen=True)
class StepSequence:
    """The sequence and its guards (m, m/s, rad/s)."""

    steps: tuple[Step, ...] = default_steps()
    lead_in_s: float = 3.0
    min_height_m: float = 4.0
    max_height_m: float = 30.0
    max_excursion_m: float = 8.0
    horizontal_speed_max_m_s: float = 2.0
    vertical_speed_max_m_s: float = 1.0
    yaw_rate_max_rad_s: float = 1.0

    @property
    def duration_s(self) -> float:
        return self.lead_in_s + sum(s.duration_s for s in self.steps)

    def validate(self) -> list[tuple[str, str]]:
        """Problems as (field, message), empty if the sequence may be flown."""
        problems = []
        limit = {"x": self.horizontal_speed_max_m_s, "y": self.horizontal_speed_max_m_s,
                 "z": self.vertical_speed_max_m_s, "heading": self.yaw_rate_max_rad_s}
        for i, s in enumerate(self.steps):
            if s.axis not in AXES:
                problems.append((f"steps[{i}].axis", f"'{s.axis}' is not one of {', '.join(AXES)}"))
                continue
            if not math.isfinite(s.value) or abs(s.value) > limit[s.axis]:
                problems.append((f"steps[{i}].value", f"{s.value:g} beyond the {s.axis} limit {limit[s.axis]:g}"))
            if not (s.hold_s > 0 and s.rest_s >= 0):
                problems.append((f"steps[{i}]", "hold_s must be > 0 and rest_s >= 0"))
        if not 0 < self.min_height_m < self.max_height_m:
            problems.append(("min_height_m", "must be > 0 and < max_height_m"))
        if self.max_excursion_m <= 0:
            problems.append(("max_excursion_m", "must be > 0"))
        if self.lead_in_s < 0:
            problems.append(("lead_in_s", "must be >= 0"))
        return problems


@dataclass(frozen=True)
class StepSetpoint:
    """The setpoint at one instant: NED velocity (m/s) and yaw rate (rad/s), the step's label (``lead-in``,
    ``x+1``, ``rest``, ``done``), and the axes a guard zeroed."""

    velocity_ned_m_s: tuple[float, float, float]
    yaw_rate_rad_s: float
    label: str
    done: bool
    guarded: tuple[str, ...] = ()


def step_at(seq: StepSequence, t_s: float) -> tuple[Step | None, bool]:
    """The step active ``t_s`` after the start and whether it is in its hold part (None: lead-in or done)."""
    t = t_s - seq.lead_in_s
    if t < 0:
        return None, False
    for s in seq.steps:
        if t < s.duration_s:
            return s, t < s.hold_s
        t -= s.duration_s
    return None, False


def setpoint_at(seq: StepSequence, t_s: float, height_above_deck_m: float | None = None,
                offset_ned_m: tuple[float, float] | None = None) -> StepSetpoint:
    """The (guarded) setpoint ``t_s`` seconds after the sequence started.  ``height_above_deck_m``: the vehicle's
    height above the deck (m, up positive); ``offset_ned_m``: its horizontal position minus the start's (N, E, m).
    A guard whose measurement is None (or NaN) is not applied, except the height guard, which then holds z."""
    if t_s >= seq.duration_s:
        return StepSetpoint((0.0, 0.0, 0.0), 0.0, "done", True)
    step, holding = step_at(seq, t_s)
    if step is None:
        return StepSetpoint((0.0, 0.0, 0.0), 0.0, "lead-in", False)
    if not holding:
        return StepSetpoint((0.0, 0.0, 0.0), 0.0, "rest", False)
    v = {"x": 0.0, "y": 0.0, "z": 0.0, "heading": 0.0}
    v[step.axis] = float(step.value)
    guarded = []
    if step.axis == "z":
        h = height_above_deck_m
        if h is None or not math.isfinite(h) or (v["z"] > 0 and h < seq.min_height_m) or \
                (v["z"] < 0 and h > seq.max_height_m):
            v["z"] = 0.0
            guarded.append("z")
    if step.axis in ("x", "y") and offset_ned_m is not None:
        n, e = offset_ned_m
        if math.isfinite(n) and math.isfinite(e) and math.hypot(n, e) > seq.max_excursion_m:
            outward = v["x"] * n + v["y"] * e
            if outward > 0:
                v[step.axis] = 0.0
                guarded.append(step.axis)
    return StepSetpoint((v["x"], v["y"], v["z"]), v["heading"], step.label, False, tuple(guarded))


def commanded_displacement(seq: StepSequence) -> dict[str, float]:
    """∫ setpoint dt of the unguarded sequence per axis (m, m, m, rad): zero for opposite pairs."""
    out = {a: 0.0 for a in AXES}
    for s in seq.steps:
        out[s.axis] += s.value * s.hold_s
    return out
