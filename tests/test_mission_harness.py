"""Lockstep harness for the mission/safety/core unit tests: Core + FakeAutopilot + a synthetic deck and camera.

Test doubles (documented, deterministic):
- ``OracleForecaster``: forecasts the true multi-sine deck (sitl.sea) and becomes ready after ``ready_after_n``
  observations; ``lose_at_s`` makes it un-ready from that time (to test "forecast lost confidence").
- ``PController``: a proportional velocity controller toward the reference; with ``landing`` it descends only
  while the forecast tilt at the arrival time (height / 1.5 m/s ahead) is under ``window_rad`` (a crude stand-in for J2) and holds
  above the waiting height otherwise.  It has MPC-NE's solve() signature (typed reference, :class:`DeckTilt`)
  and returns an MpcSolution-like object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.adapters.autopilot import FakeAutopilot
from companion.config import CompanionConfig
from companion.core import Core, CoreInputs
from companion.messages import DeckForecast, DeckPose
from companion.pipeline.mpc import DeckTilt, MpcReference
from sitl.sea import paper_harsh


class OracleForecaster:
    def __init__(self, sea, ready_after_n: int = 60, step_s: float = 0.01, n: int = 101, lose_at_s: float | None = None):
        self.sea, self.ready_after_n, self.step_s, self.n, self.lose_at_s = sea, ready_after_n, step_s, n, lose_at_s
        self.count = 0
        self.t_last = -1.0

    def update(self, obs) -> None:
        self.count += 1
        self.t_last = obs.t_s

    @property
    def ready(self) -> bool:
        if self.lose_at_s is not None and self.t_last >= self.lose_at_s:
            return False
        return self.count >= self.ready_after_n

    @property
    def model_name(self) -> str:
        return "oracle"

    def forecast(self, t_s: float) -> DeckForecast:
        t = t_s + self.step_s * np.arange(self.n)
        m = self.sea.sample(t)
        z = np.zeros(self.n)
        return DeckForecast(t_s, self.step_s, m.roll_rad, m.pitch_rad, z, z, self.ready, "oracle", None)


@dataclass
class _Sol:
    velocity_ned_m_s: np.ndarray
    yaw_rate_rad_s: float
    j1: float = 0.0
    j2: float = 0.0
    iterations: int = 0
    status: str = "ok"
    fallback_reason: str | None = None


class PController:
    def __init__(self, gain: float = 1.0, window_rad: float = 0.12, wait_height_m: float = 1.1, nan_after: int | None = None):
        self.gain, self.window_rad, self.wait_height_m = gain, window_rad, wait_height_m
        self.calls = 0
        self.nan_after = nan_after
        self.landing_calls = 0

    def reset(self) -> None:
        self.calls = 0

    def solve(self, state, reference: MpcReference, deck: DeckTilt | None, landing: bool, t_s: float | None = None,
              state_t_s: float | None = None):
        self.calls += 1
        pos, heading, deck_z = reference.position_ned_m, reference.heading_rad, reference.deck_z_ned_m
        p = state[[0, 3, 6]]
        v = self.gain * (np.asarray(pos) - p)
        if landing and deck is not None:
            self.landing_calls += 1
            height = deck_z - state[6]
            k = min(len(deck.roll_rad) - 1, int(max(0.0, height) / 1.5 / deck.step_s))
            r, q = float(deck.roll_rad[k]), float(deck.pitch_rad[k])
            # tilt = arccos(cos r cos q) (the pad normal's angle to the vertical), in the atan2 form
            tilt = math.atan2(math.hypot(math.sin(q), math.cos(q) * math.sin(r)), math.cos(q) * math.cos(r))
            if height > 0.25 and tilt > self.window_rad:
                v[2] = self.gain * ((deck_z - self.wait_height_m) - state[6])
            else:
                v[2] = 1.5
        if self.nan_after is not None and self.calls > self.nan_after:
            v[0] = float("nan")
        return _Sol(v, self.gain * (heading - state[9]))


@dataclass
class Harness:
    cfg: CompanionConfig = field(default_factory=CompanionConfig)
    seed: int = 0
    pad_xy_m: tuple[float, float] = (2.0, -1.0)
    deck_z_m: float = 0.0
    ready_after_n: int = 90
    camera_hz: float = 30.0
    control_hz: float = 20.0
    sim_dt_s: float = 0.01
    hidden: tuple[tuple[float, float], ...] = ()
    lose_forecast_at_s: float | None = None
    controller: PController | None = None
    start_z_m: float = 0.0

    def __post_init__(self):
        self.sea = paper_harsh(self.seed)
        self.fc = FakeAutopilot(deck_z_fn=lambda t: self.deck_z_m)
        self.fc.position_ned_m = np.array([0.0, 0.0, self.start_z_m])
        self.fc.publish()
        self.forecaster = OracleForecaster(self.sea, self.ready_after_n, lose_at_s=self.lose_forecast_at_s)
        self.controller = self.controller or PController()
        self.core = Core(self.cfg, self.forecaster, self.controller, autostart=True)
        self.outputs = []
        self.events: list[tuple[float, str]] = []
        self._next_frame = 0.0
        self._next_tick = 0.0
        self._pending: list[DeckPose] = []
        self.t_s = 0.0
        self.commands: dict[float, str] = {}

    def camera_sees_pad(self, t: float) -> bool:
        return not any(a <= t < b for a, b in self.hidden)

    def deck_pose(self, t: float) -> DeckPose:
        m = self.sea.sample(np.array([t]))
        r, p = float(m.roll_rad[0]), float(m.pitch_rad[0])
        tilt = math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p))))
        return DeckPose(t, (self.pad_xy_m[0], self.pad_xy_m[1], self.deck_z_m), r, p, 0.0, tilt)

    def run(self, duration_s: float, until_phase: str | None = None, on_tick=None):
        steps = int(round(duration_s / self.sim_dt_s))
        for _ in range(steps):
            self.fc.step(self.sim_dt_s)
            self.t_s = self.fc.t_s
            t = self.t_s
            if t + 1e-9 >= self._next_frame:
                self._next_frame += 1.0 / self.camera_hz
                if self.camera_sees_pad(t):
                    self._pending.append(self.deck_pose(t))
            if t + 1e-9 >= self._next_tick:
                self._next_tick += 1.0 / self.control_hz
                v = self.fc.vehicle.get().value
                s = self.fc.status.get().value
                cmd = None
                for tc in list(self.commands):
                    if t >= tc:
                        cmd = self.commands.pop(tc)
                out = self.core.step(CoreInputs(v, s, tuple(self._pending), cmd), t)
                self._pending = []
                for e in out.events:
                    self.events.append((t, e))
                if out.setpoint is not None:
                    self.fc.apply_setpoint(out.setpoint)
                for a in out.actions:
                    self.fc.do_action(a)
                self.outputs.append((t, out))
                if on_tick is not None:
                    on_tick(self, out)
                if until_phase is not None and out.phase == until_phase:
                    return out
        return self.outputs[-1][1] if self.outputs else None

    def phases(self) -> list[str]:
        seen: list[str] = []
        for _, o in self.outputs:
            if not seen or seen[-1] != o.phase:
                seen.append(o.phase)
        return seen
