"""Safety: what holds whatever the controller asks (DESIGN.md §5-6).

Pure, synchronous pieces used by the per-tick core (:mod:`companion.core`):

- :func:`limit_setpoint` — NaN guard (a non-finite setpoint becomes zero velocity, never reaches the FC),
  horizontal speed (norm), vertical speed and yaw-rate limits.
- :func:`box_filter` — the box around the deck the vehicle must not leave: velocity components that push further
  out of the box are removed; far outside it the caller hands back.
- :func:`battery_level` — ``ok`` / ``reserve`` / ``critical`` from the remaining charge fraction.
- :class:`OffboardWatch` — the pilot or PX4 leaving OFFBOARD: stand down at once (latched), never re-engage
  without a new command.
- :func:`audit_parameters` — preflight audit of FC parameters and measured stream rates: findings with severity
  ``refuse`` or ``warn``.

And one thread-based piece the real-time orchestrator owns:

- :class:`Deadman` — our own deadman.  MAVSDK re-sends (offboard plugin) or PX4 keeps flying the last velocity
  while our loop hangs; the deadman watches the time of the last setpoint the control loop produced and, when it
  is older than ``deadman_s``, streams zero velocity itself for ``deadman_handback_s`` and then hands back
  (offboard stop into PX4 Hold).  Once tripped it stays tripped: the mission stands down.

Frames: NED, metres, seconds, radians.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Literal

import numpy as np

from companion.messages import Setpoint
from companion.schema.safety import SafetyConfig

ZERO_VELOCITY = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LimitResult:
    """A limited setpoint and the names of the limits that acted (``nan``, ``h_speed``, ``v_speed``, ``yaw_rate``,
    ``box_xy``, ``box_z``)."""

    setpoint: Setpoint
    flags: tuple[str, ...] = ()


def limit_setpoint(sp: Setpoint, cfg: SafetyConfig) -> LimitResult:
    """NaN guard, then limits: horizontal speed ‖(vx, vy)‖ ≤ horizontal_speed_max_m_s (direction kept),
    |vz| ≤ vertical_speed_max_m_s, |yaw rate| ≤ yaw_rate_max_rad_s.

    Any non-finite component makes the whole setpoint zero velocity and zero yaw rate (a half-NaN command says
    the controller is broken; holding still is the only safe reading)."""
    flags: list[str] = []
    v = np.asarray(sp.velocity_ned_m_s, dtype=float)
    r = float(sp.yaw_rate_rad_s)
    if not (np.all(np.isfinite(v)) and math.isfinite(r)):
        return LimitResult(Setpoint(sp.t_s if math.isfinite(sp.t_s) else 0.0, ZERO_VELOCITY, 0.0), ("nan",))
    h = math.hypot(v[0], v[1])
    if h > cfg.horizontal_speed_max_m_s:
        v[:2] *= cfg.horizontal_speed_max_m_s / h
        flags.append("h_speed")
    if abs(v[2]) > cfg.vertical_speed_max_m_s:
        v[2] = math.copysign(cfg.vertical_speed_max_m_s, v[2])
        flags.append("v_speed")
    if abs(r) > cfg.yaw_rate_max_rad_s:
        r = math.copysign(cfg.yaw_rate_max_rad_s, r)
        flags.append("yaw_rate")
    return LimitResult(Setpoint(sp.t_s, (float(v[0]), float(v[1]), float(v[2])), r), tuple(flags))


def box_excess_m(position_ned_m, pad_ned_m, cfg: SafetyConfig) -> float:
    """How far (metres) the vehicle is outside the box around the pad (0 inside).

    The box: |x − x_pad| ≤ box_half_width_m, |y − y_pad| ≤ box_half_width_m, and height above the pad
    (z_pad − z) ≤ box_height_m.  Below the pad is not checked (the deck is there)."""
    p = np.asarray(position_ned_m, dtype=float)
    c = np.asarray(pad_ned_m, dtype=float)
    dx = max(0.0, abs(p[0] - c[0]) - cfg.box_half_width_m)
    dy = max(0.0, abs(p[1] - c[1]) - cfg.box_half_width_m)
    dz = max(0.0, (c[2] - p[2]) - cfg.box_height_m)
    return float(math.sqrt(dx * dx + dy * dy + dz * dz))


def box_filter(sp: Setpoint, position_ned_m, pad_ned_m, cfg: SafetyConfig) -> LimitResult:
    """Remove the velocity components that push the vehicle further out of the box around the pad.

    On each horizontal axis where the vehicle is outside the box and the setpoint points further away, that
    component becomes zero; above the box ceiling an upward (negative NED z) component becomes zero."""
    v = list(sp.velocity_ned_m_s)
    p = np.asarray(position_ned_m, dtype=float)
    c = np.asarray(pad_ned_m, dtype=float)
    flags: list[str] = []
    for i in (0, 1):
        d = p[i] - c[i]
        if abs(d) > cfg.box_half_width_m and v[i] * d > 0:
            v[i] = 0.0
            if "box_xy" not in flags:
                flags.append("box_xy")
    if (c[2] - p[2]) > cfg.box_height_m and v[2] < 0:
        v[2] = 0.0
        flags.append("box_z")
    return LimitResult(Setpoint(sp.t_s, (float(v[0]), float(v[1]), float(v[2])), sp.yaw_rate_rad_s), tuple(flags))


def battery_level(fraction: float, cfg: SafetyConfig) -> Literal["ok", "reserve", "critical", "unknown"]:
    """Classify the remaining charge: ``critical`` below battery_critical_fraction, ``reserve`` below
    battery_reserve_fraction, ``unknown`` when the FC does not report it (NaN)."""
    if not math.isfinite(fraction):
        return "unknown"
    if fraction < cfg.battery_critical_fraction:
        return "critical"
    if fraction < cfg.battery_reserve_fraction:
        return "reserve"
    return "ok"


class OffboardWatch:
    """Latch that stands the daemon down when OFFBOARD is left by anyone but us.

    Call :meth:`expect_offboard` when we ask for OFFBOARD, :meth:`release` when *we* leave it (hand back),
    and :meth:`update` with every FC mode.  Once we have seen OFFBOARD, any other mode (the pilot flipped a
    switch, PX4 failed over, RC override) trips the latch; it stays tripped until :meth:`new_command`.
    """

    def __init__(self) -> None:
        self.requested = False
        self.engaged = False
        self.tripped = False
        self.trip_mode: str | None = None

    def expect_offboard(self) -> None:
        if not self.tripped:
            self.requested = True

    def release(self) -> None:
        self.requested = False
        self.engaged = False

    def new_command(self) -> None:
        """A new operator command: the latch is cleared (the mission may engage again)."""
        self.tripped = False
        self.trip_mode = None
        self.requested = False
        self.engaged = False

    def update(self, flight_mode: str, armed: bool) -> bool:
        """Feed the current mode; returns True exactly on the tick the latch trips."""
        if self.tripped:
            return False
        if flight_mode == "OFFBOARD" and self.requested:
            self.engaged = True
            return False
        if self.engaged and (flight_mode != "OFFBOARD" or not armed):
            self.tripped = True
            self.trip_mode = flight_mode if armed else f"{flight_mode} (disarmed)"
            self.requested = False
            self.engaged = False
            return True
        return False


# ---------------------------------------------------------------- preflight parameter audit

# COM_OBL_RC_ACT (PX4): action when offboard is lost and RC is available.
OBL_RC_ACT_NAMES = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold", 6: "Terminate",
                    7: "Disarm"}


@dataclass(frozen=True)
class AuditFinding:
    """One finding: ``severity`` ``refuse`` (mission must not start under policy ``refuse``), ``warn`` or ``ok``."""

    severity: Literal["refuse", "warn", "ok"]
    name: str
    message: str

    def __str__(self) -> str:
        return f"[{self.severity.upper()}] {self.name}: {self.message}"


@dataclass(frozen=True)
class AuditResult:
    findings: tuple[AuditFinding, ...] = field(default_factory=tuple)
    policy: Literal["refuse", "warn"] = "refuse"

    @property
    def refusals(self) -> tuple[AuditFinding, ...]:
        return tuple(f for f in self.findings if f.severity == "refuse")

    @property
    def warnings(self) -> tuple[AuditFinding, ...]:
        return tuple(f for f in self.findings if f.severity == "warn")

    @property
    def ok(self) -> bool:
        """True if the mission may start: no refusals, or policy ``warn`` (refusals are then only logged)."""
        return not self.refusals or self.policy == "warn"


def audit_parameters(params: dict[str, float | None], rates_hz: dict[str, float], cfg: SafetyConfig) -> AuditResult:
    """Audit FC parameters and the measured telemetry stream rates before the mission.

    - ``COM_OF_LOSS_T`` (s): offboard-loss timeout; missing or above offboard_loss_timeout_max_s → refuse
      (the vehicle would keep flying our last velocity that long), 0 → refuse.
    - ``COM_OBL_RC_ACT``: offboard-loss action.  Return (3) is wrong at sea — the launch point is where the boat
      *was* — refuse; Terminate (6) and Disarm (7) drop the vehicle → refuse; Land (4) lands in the water if the
      boat has moved → warn; Position/Altitude/Manual (0-2) hand to the pilot → ok; Hold (5) → ok.
    - ``COM_RC_OVERRIDE``: bit 1 (value 2) lets stick movement take over in offboard; unset → warn (the pilot then
      needs the mode switch to take over).
    - Stream rates (Hz): ``position``, ``attitude``, ``landed_state`` below their minimum → refuse (the controller
      and the touchdown check would act on stale state).
    """
    findings: list[AuditFinding] = []
    t = params.get("COM_OF_LOSS_T")
    if t is None:
        findings.append(AuditFinding("refuse", "COM_OF_LOSS_T", "could not be read from the FC"))
    elif t <= 0 or t > cfg.offboard_loss_timeout_max_s:
        findings.append(AuditFinding("refuse", "COM_OF_LOSS_T",
                                     f"{t:g} s: must be in (0, {cfg.offboard_loss_timeout_max_s:g}] s so that PX4 "
                                     "stops flying a stale setpoint quickly"))
    else:
        findings.append(AuditFinding("ok", "COM_OF_LOSS_T", f"{t:g} s"))
    a = params.get("COM_OBL_RC_ACT")
    if a is None:
        findings.append(AuditFinding("refuse", "COM_OBL_RC_ACT", "could not be read from the FC"))
    else:
        ai = int(round(a))
        name = OBL_RC_ACT_NAMES.get(ai, f"unknown ({ai})")
        if ai == 3:
            findings.append(AuditFinding("refuse", "COM_OBL_RC_ACT",
                                         "3 (Return): wrong at sea — Return flies to where the boat used to be; "
                                         "set 5 (Hold) or 0 (Position)"))
        elif ai in (6, 7):
            findings.append(AuditFinding("refuse", "COM_OBL_RC_ACT", f"{ai} ({name}) drops the vehicle on offboard loss"))
        elif ai == 4:
            findings.append(AuditFinding("warn", "COM_OBL_RC_ACT",
                                         "4 (Land): lands where the vehicle is, in the water if the boat moved; "
                                         "prefer 5 (Hold)"))
        elif ai in OBL_RC_ACT_NAMES:
            findings.append(AuditFinding("ok", "COM_OBL_RC_ACT", f"{ai} ({name})"))
        else:
            findings.append(AuditFinding("refuse", "COM_OBL_RC_ACT", f"unknown value {ai}"))
    o = params.get("COM_RC_OVERRIDE")
    if o is None:
        findings.append(AuditFinding("warn", "COM_RC_OVERRIDE", "could not be read from the FC"))
    elif not (int(round(o)) & 2):
        findings.append(AuditFinding("warn", "COM_RC_OVERRIDE",
                                     f"{int(round(o))}: bit 1 (offboard) unset — stick movement does not take over "
                                     "in OFFBOARD; the pilot must use the mode switch"))
    else:
        findings.append(AuditFinding("ok", "COM_RC_OVERRIDE", f"{int(round(o))}"))
    for key, minimum in (("position", cfg.min_position_rate_hz), ("attitude", cfg.min_attitude_rate_hz),
                         ("landed_state", cfg.min_landed_state_rate_hz)):
        r = rates_hz.get(key)
        if r is None or not math.isfinite(r) or r < minimum:
            shown = "none" if r is None or not math.isfinite(r) else f"{r:.1f} Hz"
            findings.append(AuditFinding("refuse", f"rate.{key}", f"{shown} received, need >= {minimum:g} Hz"))
        else:
            findings.append(AuditFinding("ok", f"rate.{key}", f"{r:.1f} Hz"))
    return AuditResult(tuple(findings), cfg.param_audit)


# ---------------------------------------------------------------- deadman


class Deadman:
    """Our own deadman, on its own thread (see module docstring).

    ``send_zero()`` must be safe to call from this thread (the autopilot adapter's thread-safe setpoint path);
    ``hand_back()`` stops offboard into Hold.  ``clock`` is CLOCK_MONOTONIC by default (injectable for tests).
    States: ``armed`` (watching) → ``zeroing`` (stall seen, streaming zero velocity) → ``handed_back``.
    """

    def __init__(self, cfg: SafetyConfig, send_zero: Callable[[], None], hand_back: Callable[[], None],
                 clock: Callable[[], float] = time.monotonic, on_event: Callable[[str], None] | None = None):
        self.cfg = cfg
        self._send_zero = send_zero
        self._hand_back = hand_back
        self._clock = clock
        self._on_event = on_event or (lambda _msg: None)
        self._lock = threading.Lock()
        self._last_kick_s: float | None = None
        self._zero_since_s: float | None = None
        self.state: Literal["idle", "armed", "zeroing", "handed_back"] = "idle"
        self.trips = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def tripped(self) -> bool:
        return self.state in ("zeroing", "handed_back")

    def kick(self, t_s: float | None = None) -> None:
        """The control loop produced (and sent) a setpoint: arm the deadman and reset its timer."""
        with self._lock:
            if self.tripped:
                return
            self._last_kick_s = self._clock() if t_s is None else t_s
            self.state = "armed"

    def reset(self) -> None:
        """A new operator command after the deadman acted: watch again from scratch (it stays idle until kicked)."""
        with self._lock:
            self.state = "idle"
            self._last_kick_s = None
            self._zero_since_s = None
        if self._thread is not None and not self._thread.is_alive():
            self._thread = None
            self.start()

    def disarm(self) -> None:
        """We no longer stream setpoints on purpose (stood down, handed back, landed): stop watching."""
        with self._lock:
            if not self.tripped:
                self.state = "idle"
                self._last_kick_s = None

    def check(self, now_s: float | None = None) -> str:
        """One watchdog step (the thread calls this every deadman_s / 5); returns the state after it."""
        now = self._clock() if now_s is None else now_s
        action = None
        with self._lock:
            if self.state == "armed" and self._last_kick_s is not None and now - self._last_kick_s > self.cfg.deadman_s:
                self.state = "zeroing"
                self._zero_since_s = now
                self.trips += 1
                action = "trip"
            elif self.state == "zeroing":
                action = "zero"
                if self._zero_since_s is not None and now - self._zero_since_s >= self.cfg.deadman_handback_s - 1e-9:
                    self.state = "handed_back"
                    action = "handback"
            state = self.state
            stall = None if self._last_kick_s is None else now - self._last_kick_s
        if action == "trip":
            self._on_event(f"deadman: control loop stalled ({stall:.3f} s without a setpoint): commanding zero velocity")
            self._safe(self._send_zero)
        elif action == "zero":
            self._safe(self._send_zero)
        elif action == "handback":
            self._safe(self._send_zero)
            self._on_event("deadman: handing back (offboard stop into Hold)")
            self._safe(self._hand_back)
        return state

    def _safe(self, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception as exc:  # the deadman must keep running whatever the link does
            self._on_event(f"deadman: action failed: {exc!r}")

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="deadman", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _run(self) -> None:
        period = max(0.005, self.cfg.deadman_s / 5.0)
        while not self._stop.wait(period):
            if self.check() == "handed_back":
                break
