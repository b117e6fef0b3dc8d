"""Safety: what holds whatever the controller asks (DESIGN.md §5-6).

Pure, synchronous pieces used by the per-tick core (:mod:`companion.core`):

- :func:`limit_setpoint` — NaN guard (a non-finite setpoint becomes zero velocity, never reaches the FC),
  horizontal speed (norm), vertical speed and yaw-rate limits.
- :func:`box_filter` — the box around the deck the vehicle must not leave: velocity components that push further
  out of the box are removed; far outside it the caller hands back.
- :func:`battery_level` — ``ok`` / ``reserve`` / ``critical`` from the remaining charge fraction.
- :class:`OffboardWatch` — the pilot or PX4 leaving OFFBOARD: stand down at once (latched), never re-engage
  without a new command.
- :func:`predict_failsafes` — the action PX4 will take on offboard loss, RC loss and data-link loss, resolved
  through PX4's own failsafe chain (RC present or not).
- :func:`audit_parameters` — preflight audit of FC parameters, the predicted failsafes and measured stream rates:
  findings with severity ``refuse`` or ``warn``, in words a pilot understands.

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
#
# PX4's failsafe chain, as its commander resolves it (src/modules/commander/failsafe/failsafe.cpp and framework.cpp,
# PX4 main 2026; read with the search tool, modelled here, not copied):
#
# - Offboard loss (no SET_POSITION_TARGET_* for COM_OF_LOSS_T while in OFFBOARD) is a *mode fallback*
#   (Failsafe::checkModeFallback): COM_OBL_RC_ACT gives the action; the manual modes it can name (0 Position,
#   1 Altitude, 2 Stabilized) need manual control (RC or a MAVLink joystick): with none present the action becomes
#   NAV_RCL_ACT's (Disabled → no action at all: PX4 stays in OFFBOARD on the last setpoint).  A mode fallback allows
#   user takeover at once, so it is not delayed by COM_FAIL_ACT_T: it acts COM_OF_LOSS_T after the last setpoint.
# - Manual-control (RC) loss (no input for COM_RC_LOSS_T) → NAV_RCL_ACT, unless COM_RC_IN_MODE is 4 (no manual
#   control), the current mode is excepted by COM_RCL_EXCEPT (bit 0 Mission, bit 1 Hold/auto modes, bit 2
#   Offboard), or there was no manual control at arming (then RC is optional until it has been seen once).
# - Data-link (GCS) loss (no ground-station HEARTBEAT for COM_DL_LOSS_T; a companion's heartbeat is not a GCS) →
#   NAV_DLL_ACT (0 Disabled), only when armed, not while landing, unless excepted by COM_DLL_EXCEPT (same bits).
# - RC and data-link loss actions are "Auto" takeover actions: when COM_FAIL_ACT_T > 0.1 s, Return/Land are preceded
#   by Hold for COM_FAIL_ACT_T (Hold, Disarm and Terminate are never delayed).
# - An action whose mode cannot run falls through Position → Altitude → Stabilized → Hold → Return → Land → Descend
#   → Terminate (framework.cpp getSelectedAction); Return needs a home position and a global position estimate.

# COM_OBL_RC_ACT: offboard-loss action.
OBL_RC_ACT_NAMES = {0: "Position", 1: "Altitude", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold", 6: "Terminate",
                    7: "Disarm"}
# NAV_RCL_ACT / NAV_DLL_ACT: link-loss action (7 exists for NAV_RCL_ACT only: Hold as a plain mode switch).
LINK_LOSS_ACT_NAMES = {0: "none", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm", 7: "none"}
EXCEPT_OFFBOARD_BIT = 4
RC_IN_MODE_DISABLED = 4

# What each final action does, in a pilot's words, and the audit's verdict at sea.
ACTION_WORDS: dict[str, tuple[str, str]] = {
    "Position": ("ok", "Position mode: the pilot flies it with the sticks (centred sticks hold position)"),
    "Altitude": ("ok", "Altitude mode: the pilot flies it; it drifts with the wind unless the pilot holds it"),
    "Stabilized": ("warn", "Stabilized mode: the pilot must fly it by hand at once (no position or altitude hold)"),
    "Hold": ("ok", "Hold: hovers where it is until someone takes over (or the battery failsafe acts)"),
    "Return": ("refuse", "Return: flies to the launch point and lands there, which at sea is water (the boat has "
                         "moved on)"),
    "Land": ("warn", "Land: descends where it is, into the water unless it is still above the deck"),
    "Terminate": ("refuse", "Terminate: motors off, the vehicle falls"),
    "Disarm": ("refuse", "Disarm: motors off, the vehicle falls"),
    "stale": ("refuse", "no failsafe at all: PX4 stays in OFFBOARD flying the last setpoint"),
    "none": ("ok", "no action"),
}


@dataclass(frozen=True)
class FailsafePrediction:
    """What PX4 will do on one link loss, with or without RC.

    ``trigger``: ``offboard``, ``rc`` or ``datalink``; ``rc_present``: manual control (RC or joystick) present at
    arming and at the loss; ``action``: a key of :data:`ACTION_WORDS`; ``delay_s``: Hold before the action
    (COM_FAIL_ACT_T); ``after_s``: how long after the link stopped the loss is declared; ``chain``: the steps of the
    resolution in words; ``verdict``: ``ok``/``warn``/``refuse``."""

    trigger: Literal["offboard", "rc", "datalink"]
    rc_present: bool
    action: str
    delay_s: float
    after_s: float | None
    chain: tuple[str, ...]
    verdict: Literal["ok", "warn", "refuse"]

    def words(self) -> str:
        what = {"offboard": "offboard loss", "rc": "RC loss", "datalink": "data-link loss"}[self.trigger]
        steps = " → ".join((what,) + self.chain)
        hold = f" (after Hold for {self.delay_s:g} s)" if self.delay_s > 0 else ""
        return f"{steps}{hold}: {ACTION_WORDS[self.action][1]}"


def _int(params: dict, name: str) -> int | None:
    v = params.get(name)
    return None if v is None or not math.isfinite(float(v)) else int(round(float(v)))


def _link_action(value: int) -> str:
    return {1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}.get(value, "none")


def _delay(action: str, params: dict) -> float:
    t = params.get("COM_FAIL_ACT_T")
    t = 0.0 if t is None or not math.isfinite(float(t)) else float(t)
    return t if t > 0.1 and action in ("Return", "Land") else 0.0


def predict_failsafes(params: dict[str, float | None], rc_present: bool) -> list[FailsafePrediction]:
    """Resolve PX4's action on offboard loss, RC loss and data-link loss while the daemon flies in OFFBOARD
    (see the comment above for the rules and their source).  Raises KeyError naming the first parameter the
    resolution needs but ``params`` lacks."""
    def need(name: str) -> int:
        v = _int(params, name)
        if v is None:
            raise KeyError(name)
        return v

    out: list[FailsafePrediction] = []
    # offboard loss
    obl = need("COM_OBL_RC_ACT")
    first = OBL_RC_ACT_NAMES.get(obl, "Position")  # unknown values take PX4's switch default (Position)
    chain = [f"COM_OBL_RC_ACT {obl} ({first})"]
    action = first
    if first in ("Position", "Altitude", "Stabilized") and not rc_present:
        rcl = need("NAV_RCL_ACT")
        action = _link_action(rcl)
        chain.append(f"{first} is impossible without RC")
        chain.append(f"falls through to NAV_RCL_ACT {rcl} ({LINK_LOSS_ACT_NAMES.get(rcl, 'none')})")
        if action == "none":
            action = "stale"
    t_loss = params.get("COM_OF_LOSS_T")
    out.append(FailsafePrediction("offboard", rc_present, action, 0.0, t_loss, tuple(chain),
                                  ACTION_WORDS[action][0]))
    # RC loss
    rcl = need("NAV_RCL_ACT")
    rc_in = need("COM_RC_IN_MODE")
    exc = need("COM_RCL_EXCEPT")
    if not rc_present:
        chain, action = ("no RC at arming: RC is optional until it has been seen once",), "none"
    elif rc_in == RC_IN_MODE_DISABLED:
        chain, action = ("COM_RC_IN_MODE 4: manual control disabled",), "none"
    elif exc & EXCEPT_OFFBOARD_BIT:
        chain, action = (f"COM_RCL_EXCEPT {exc}: ignored in OFFBOARD",), "none"
    elif rcl == 7:
        chain, action = ("NAV_RCL_ACT 7 (Hold as a mode switch)",), "Hold"
    else:
        action = _link_action(rcl)
        chain = (f"NAV_RCL_ACT {rcl} ({LINK_LOSS_ACT_NAMES.get(rcl, 'none')})",)
    out.append(FailsafePrediction("rc", rc_present, action, _delay(action, params), params.get("COM_RC_LOSS_T"),
                                  chain, ACTION_WORDS[action][0]))
    # data-link loss
    dll = need("NAV_DLL_ACT")
    dexc = _int(params, "COM_DLL_EXCEPT") or 0
    if dll == 0:
        chain, action = ("NAV_DLL_ACT 0 (disabled)",), "none"
    elif dexc & EXCEPT_OFFBOARD_BIT:
        chain, action = (f"COM_DLL_EXCEPT {dexc}: ignored in OFFBOARD",), "none"
    else:
        action = _link_action(dll)
        chain = (f"NAV_DLL_ACT {dll} ({LINK_LOSS_ACT_NAMES.get(dll, 'none')})",)
    out.append(FailsafePrediction("datalink", rc_present, action, _delay(action, params), params.get("COM_DL_LOSS_T"),
                                  chain, ACTION_WORDS[action][0]))
    return out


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


FIXES = {
    "offboard": "set COM_OBL_RC_ACT 5 (Hold)",
    "rc": "set NAV_RCL_ACT 1 (Hold) or COM_RCL_EXCEPT bit 2 (4: ignore RC loss in OFFBOARD)",
    "datalink": "set NAV_DLL_ACT 0 (disabled) or 1 (Hold), or COM_DLL_EXCEPT bit 2 (4)",
}


def audit_parameters(params: dict[str, float | None], rates_hz: dict[str, float], cfg: SafetyConfig,
                     rc_present: bool | None = None) -> AuditResult:
    """Audit FC parameters and the measured telemetry stream rates before the mission.

    - ``COM_OF_LOSS_T`` (s): offboard-loss timeout; missing or above offboard_loss_timeout_max_s → refuse
      (the vehicle would keep flying our last velocity that long), 0 → refuse.
    - The failsafe chain (:func:`predict_failsafes`) for offboard loss, RC loss and data-link loss, resolved for
      ``rc_present`` (SYS_STATUS reports an RC receiver; None = unknown: both cases are binding).  Each predicted
      action gets the verdict of :data:`ACTION_WORDS` (Return, Terminate, Disarm, staying in OFFBOARD → refuse; Land,
      Stabilized → warn).  The case the vehicle is not in (RC connected later, or lost before arming) is reported
      too, a refusal there only as a warning.  A parameter the chain needs that cannot be read → refuse.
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
    cases = (True, False) if rc_present is None else (rc_present, not rc_present)
    for i, rc in enumerate(cases):
        binding = i == 0 or rc_present is None
        label = ("with RC" if rc else "without RC") + ("" if binding else " (not the case now)")
        try:
            preds = predict_failsafes(params, rc)
        except KeyError as exc:
            findings.append(AuditFinding("refuse", f"failsafe {label}",
                                         f"{exc.args[0]} could not be read from the FC: the failsafe PX4 will take "
                                         "is unknown"))
            continue
        for p in preds:
            if p.trigger == "datalink" and not binding:
                continue  # the data-link chain does not depend on RC: reported once
            sev = p.verdict if binding or p.verdict != "refuse" else "warn"
            msg = p.words()
            if p.verdict != "ok":
                msg += f" — {FIXES[p.trigger]}"
            findings.append(AuditFinding(sev, f"failsafe.{p.trigger} {label}", msg))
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
