"""The landing mission: a finite-state automaton (paper §III intro and "Landing approach"; DESIGN.md §5).

    IDLE ──start──▶ ARMING ──armed──▶ PRESTREAM (zero velocity ≥ 1 s) ──start_offboard──▶ ENGAGING ──OFFBOARD──▶
    SEARCH (climb until the tag is seen) ──▶ ALIGN (hover align_height_m above the pad) ──settled──▶
    WAIT (collect deck motion until the forecast is ready) ──ready & x/y settled──▶ LAND (J2 on: the MPC holds
    in the waiting region and descends through a near-zero-tilt window) ──contact──▶ TOUCHDOWN (press, disarm)
    ──disarmed──▶ DONE

    LAND ──no window in time / forecast lost──▶ ABORT (climb to abort_height_m above the pad) ──▶ ALIGN (retry)
                                                                               or HANDBACK when out of attempts
    ALIGN/WAIT/LAND ──tag lost──▶ REACQUIRE (hold x/y, climb) ──tag seen──▶ ALIGN;  ──timeout──▶ HANDBACK
    any engaged phase ──pilot/PX4 leaves OFFBOARD──▶ STAND_DOWN (no setpoints, latched until a new command)
    battery critical, box breach, search/align/forecast timeouts ──▶ HANDBACK (offboard stop into Hold) ──▶ HANDED_BACK

Pure and synchronous: :meth:`Mission.update` takes what the core knows at ``t_s`` and returns a
:class:`MissionDecision` — either an MPC reference (pad position, heading, deck height, whether J2 is on), a direct
velocity command (climb, hold, press), or no setpoint at all — plus actions for the autopilot adapter
(``arm``, ``start_offboard``, ``disarm``, ``hand_back``) and event strings for the flight record.

Touchdown (deck contact) is confirmed from any of: height above the deck ≤ touchdown_height_m for
touchdown_confirm_s; PX4 ``landed_state`` = 1 (on ground); thrust fraction low while near the deck.

Frames: NED metres; heights above the deck are of the landing gear: ``z_pad − gear_height_m − z`` (up positive);
the deck height handed to MPC-NE (``deck_z_ned_m``, for z̃) is that gear-contact plane.  Seconds; radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from companion.messages import DeckPose, FlightControllerStatus, VehicleState
from companion.safety import OffboardWatch, battery_level, box_excess_m
from companion.schema.mission import MissionConfig
from companion.schema.safety import SafetyConfig


class Phase(str, Enum):
    IDLE = "IDLE"
    ARMING = "ARMING"
    PRESTREAM = "PRESTREAM"
    ENGAGING = "ENGAGING"
    SEARCH = "SEARCH"
    ALIGN = "ALIGN"
    WAIT = "WAIT"
    LAND = "LAND"
    TOUCHDOWN = "TOUCHDOWN"
    DONE = "DONE"
    ABORT = "ABORT"
    REACQUIRE = "REACQUIRE"
    HANDBACK = "HANDBACK"
    HANDED_BACK = "HANDED_BACK"
    STAND_DOWN = "STAND_DOWN"
    FAILED = "FAILED"


PHASE_CODES = {p.value: i for i, p in enumerate(Phase)}
#: Phases in which we stream setpoints while PX4 is (or is about to be) in OFFBOARD.
ENGAGED = {Phase.SEARCH, Phase.ALIGN, Phase.WAIT, Phase.LAND, Phase.TOUCHDOWN, Phase.ABORT, Phase.REACQUIRE}
TERMINAL = {Phase.DONE, Phase.HANDED_BACK, Phase.FAILED}
#: Below this gear height above the deck during LAND the descent is committed: the camera may lose the tag (too close)
#: and the forecast may lapse — keep landing on the last pad pose instead of climbing back out.
BLIND_HEIGHT_M = 0.8
ENGAGE_TIMEOUT_S = 5.0
ARM_TIMEOUT_S = 10.0
DISARM_RETRY_S = 1.0
#: LAND reference this far below the gear-contact plane (m).
LAND_AIM_BELOW_M = 0.1
#: In LAND the x/y gate closes above this multiple of landing_xy_tolerance_m and reopens below 1×.
XY_GATE_CLOSE = 1.6


@dataclass(frozen=True)
class MissionInputs:
    """What the mission knows at ``t_s``.

    ``pad``: the newest deck pose, ``pad_fresh``: whether it is at most deck_pose_max_age_s old.  ``command``:
    an operator command this tick (``start`` or ``abort``) or None.  ``deadman_tripped``: our deadman acted.
    ``audit_ok``: the preflight parameter audit passed (or policy ``warn``).
    """

    vehicle: VehicleState | None
    fc: FlightControllerStatus | None
    pad: DeckPose | None
    pad_fresh: bool
    forecast_ready: bool
    command: str | None = None
    deadman_tripped: bool = False
    audit_ok: bool = True
    deck_z_ned_m: float | None = None


@dataclass(frozen=True)
class MissionDecision:
    """What to do this tick.

    ``mode``: ``mpc`` (solve MPC-NE toward ``reference_ned_m``/``heading_rad`` with J2 iff ``landing``),
    ``velocity`` (send ``velocity_ned_m_s``/``yaw_rate_rad_s`` directly), or ``none`` (send nothing).
    """

    phase: Phase
    mode: str = "none"
    reference_ned_m: tuple[float, float, float] | None = None
    heading_rad: float = 0.0
    deck_z_ned_m: float | None = None
    landing: bool = False
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rate_rad_s: float = 0.0
    actions: tuple[str, ...] = ()
    events: tuple[str, ...] = ()
    height_above_deck_m: float = float("nan")
    attempt: int = 0


@dataclass
class _Touchdown:
    t_s: float
    reason: str
    height_above_deck_m: float
    sink_m_s: float
    offset_m: float


@dataclass
class Mission:
    """The state machine.  One instance per run; :meth:`update` once per control tick."""

    cfg: MissionConfig
    safety: SafetyConfig
    autostart: bool = False
    arm_allowed: bool = True
    phase: Phase = Phase.IDLE
    phase_since_s: float = 0.0
    attempt: int = 1
    offboard: OffboardWatch = field(default_factory=OffboardWatch)
    touchdown: _Touchdown | None = None
    phase_log: list[tuple[float, str]] = field(default_factory=list)
    _started: bool = False
    _start_z_m: float | None = None
    _heading_rad: float = 0.0
    _last_pad: DeckPose | None = None
    _settled_since_s: float | None = None
    _low_since_s: float | None = None
    _not_ready_since_s: float | None = None
    _lost_since_s: float | None = None
    _reacquire_z_m: float | None = None
    _resume_phase: Phase = Phase.ALIGN
    _lapse_hold_h: float | None = None
    _xy_gate_open: bool = True
    _committed_j2: bool | None = None  # J2 when the descent became committed (None: not committed)
    _hold_xy: tuple[float, float] | None = None
    _last_action_s: float = -1e9
    _land_started_s: float | None = None
    _stand_down_reason: str = ""

    # ------------------------------------------------------------------ helpers
    def _goto(self, phase: Phase, t_s: float, events: list[str], why: str) -> None:
        if phase == self.phase:
            return
        events.append(f"phase {self.phase.value} -> {phase.value}: {why}")
        self.phase = phase
        self.phase_since_s = t_s
        self.phase_log.append((t_s, phase.value))
        self._settled_since_s = None
        self._low_since_s = None
        self._not_ready_since_s = None
        if phase == Phase.LAND:
            self._land_started_s = t_s
            self._xy_gate_open = True
            self._committed_j2 = None
        if phase == Phase.REACQUIRE:
            self._reacquire_z_m = None

    def _in_phase_s(self, t_s: float) -> float:
        return t_s - self.phase_since_s

    def _decision(self, mode: str = "none", **kw) -> MissionDecision:
        return MissionDecision(phase=self.phase, mode=mode, attempt=self.attempt, **kw)

    # ------------------------------------------------------------------ main
    def update(self, inp: MissionInputs, t_s: float) -> MissionDecision:
        events: list[str] = []
        actions: list[str] = []
        if not self.phase_log:
            self.phase_log.append((t_s, self.phase.value))
            self.phase_since_s = t_s
        if inp.pad is not None and inp.pad_fresh:
            self._last_pad = inp.pad
        v, fc = inp.vehicle, inp.fc

        # Operator commands first: a new command is the only way out of STAND_DOWN.
        if inp.command == "abort" and self.phase in ENGAGED - {Phase.TOUCHDOWN}:
            if self.phase in (Phase.ALIGN, Phase.WAIT, Phase.LAND, Phase.REACQUIRE) and self._last_pad is not None:
                # Climb to the safe height above the pad first, then hand back (no further attempt).
                self.attempt = self.cfg.max_attempts
                self._goto(Phase.ABORT, t_s, events, "operator abort: climbing to the safe height, then hand back")
            else:
                self._goto(Phase.HANDBACK, t_s, events, "operator abort")
        elif inp.command == "start":
            if self.phase in (Phase.IDLE, Phase.STAND_DOWN, Phase.HANDED_BACK, Phase.FAILED):
                self.offboard.new_command()
                self._started = True
                self.attempt = 1
                self._goto(Phase.ARMING, t_s, events, "start command")
        if self.phase == Phase.IDLE and self.autostart and not self._started and fc is not None:
            self._started = True
            if fc.armed and fc.landed_state != 1:
                # Already flying (e.g. systemd restarted us after a crash and PX4's failsafe holds the vehicle, or
                # the pilot is flying): autostart must not grab it.  Only an operator start command engages.
                events.append("autostart suppressed: the vehicle is already armed in the air; "
                              "waiting for an operator start command")
            else:
                self._goto(Phase.ARMING, t_s, events, "autostart")

        # The pilot or PX4 leaving OFFBOARD: stand down at once, this very tick, no setpoint.
        if fc is not None and self.offboard.update(fc.flight_mode, fc.armed) and self.phase in ENGAGED | {Phase.ENGAGING}:
            self._stand_down_reason = f"flight mode is {self.offboard.trip_mode}"
            self._goto(Phase.STAND_DOWN, t_s, events, f"OFFBOARD left by pilot/PX4 ({self.offboard.trip_mode}); standing down")
        if inp.deadman_tripped and self.phase not in TERMINAL | {Phase.STAND_DOWN, Phase.IDLE}:
            self.offboard.release()
            self._goto(Phase.STAND_DOWN, t_s, events, "deadman acted (control loop stalled)")

        if self.phase in (Phase.IDLE, Phase.STAND_DOWN) or self.phase in TERMINAL:
            return self._decision(events=tuple(events))

        if v is None or fc is None:
            # Without vehicle state nothing may be commanded; the deadman / PX4 failsafe covers us.
            if self.phase in ENGAGED:
                events.append("no vehicle state: holding (zero velocity)")
                return self._decision("velocity", events=tuple(events))
            return self._decision(events=tuple(events))

        pos = v.position_ned_m
        pad = self._last_pad
        pad_z = inp.deck_z_ned_m if inp.deck_z_ned_m is not None else (pad.position_ned_m[2] if pad else None)
        # The plane the reported (body-origin) position reaches at gear contact: deck minus gear height.
        deck_z = pad_z - self.cfg.gear_height_m if pad_z is not None else None
        height = (deck_z - pos[2]) if deck_z is not None else float("nan")

        # Whole-mission guards while engaged.
        if self.phase in ENGAGED and self.phase != Phase.TOUCHDOWN:
            batt = battery_level(fc.battery_fraction, self.safety)
            if batt == "critical":
                self._goto(Phase.HANDBACK, t_s, events, f"battery critical ({fc.battery_fraction:.0%})")
            elif batt == "reserve" and self.phase not in (Phase.LAND, Phase.HANDBACK):
                self._goto(Phase.HANDBACK, t_s, events, f"battery below reserve ({fc.battery_fraction:.0%}): no new attempt")
            if pad is not None and box_excess_m(pos, pad.position_ned_m, self.safety) > self.safety.box_margin_m:
                self._goto(Phase.HANDBACK, t_s, events, "left the box around the deck")

        if self.phase == Phase.ARMING:
            if fc.armed:
                self._goto(Phase.PRESTREAM, t_s, events, "armed")
            else:
                if fc.landed_state == 2 and not fc.armed:
                    self._goto(Phase.FAILED, t_s, events, "in air but disarmed")
                    return self._decision(events=tuple(events))
                if not self.arm_allowed:
                    # autopilot.arm_in_daemon false: the pilot arms; wait for it without a timeout.
                    return self._decision(events=tuple(events))
                if t_s - self._last_action_s > 1.0:
                    actions.append("arm")
                    self._last_action_s = t_s
                if self._in_phase_s(t_s) > ARM_TIMEOUT_S:
                    self._goto(Phase.FAILED, t_s, events, "vehicle did not arm")
                return self._decision(actions=tuple(actions), events=tuple(events))

        if self.phase == Phase.PRESTREAM:
            if self._start_z_m is None:
                self._start_z_m = pos[2]
                self._heading_rad = v.yaw_rad
            if self._in_phase_s(t_s) >= self.cfg.offboard_prestream_s:
                self.offboard.expect_offboard()
                actions.append("start_offboard")
                self._last_action_s = t_s
                self._goto(Phase.ENGAGING, t_s, events, f"{self.cfg.offboard_prestream_s:g} s of setpoints streamed")
            return self._decision("velocity", actions=tuple(actions), events=tuple(events))

        if self.phase == Phase.ENGAGING:
            if fc.flight_mode == "OFFBOARD":
                self._goto(Phase.SEARCH, t_s, events, "OFFBOARD engaged")
            elif self._in_phase_s(t_s) > ENGAGE_TIMEOUT_S:
                self.offboard.release()
                self._goto(Phase.FAILED, t_s, events, f"PX4 did not enter OFFBOARD (mode {fc.flight_mode})")
                return self._decision(events=tuple(events))
            else:
                if t_s - self._last_action_s > 1.0:
                    actions.append("start_offboard")
                    self._last_action_s = t_s
                return self._decision("velocity", actions=tuple(actions), events=tuple(events))

        # Tag loss (ALIGN / WAIT / LAND): hold, climb, re-acquire, give up after a timeout.
        if self.phase in (Phase.ALIGN, Phase.WAIT, Phase.LAND, Phase.ABORT):
            blind_ok = self.phase == Phase.LAND and math.isfinite(height) and height < BLIND_HEIGHT_M
            if not inp.pad_fresh and not blind_ok:
                if self._lost_since_s is None:
                    self._lost_since_s = t_s
                if t_s - self._lost_since_s > self.cfg.deck_pose_max_age_s:
                    self._resume_phase = Phase.ALIGN if self.phase == Phase.ABORT else self.phase
                    self._hold_xy = (pos[0], pos[1])
                    self._goto(Phase.REACQUIRE, t_s, events, "tag lost")
            elif inp.pad_fresh:
                self._lost_since_s = None

        if self.phase == Phase.SEARCH:
            if inp.pad_fresh and pad is not None:
                self._goto(Phase.ALIGN, t_s, events, "tag found")
            elif self._in_phase_s(t_s) > self.cfg.search_timeout_s:
                self._goto(Phase.HANDBACK, t_s, events, "search timed out: no tag")
            else:
                target_z = self._start_z_m - self.cfg.search_height_m
                rate = self.cfg.search_climb_rate_m_s
                vz = min(rate, max(-rate, target_z - pos[2]))
                return self._decision("velocity", velocity_ned_m_s=(0.0, 0.0, vz), events=tuple(events),
                                      height_above_deck_m=height)

        if self.phase == Phase.REACQUIRE:
            if self._lost_since_s is None:
                self._lost_since_s = t_s
            if self._reacquire_z_m is None:
                self._reacquire_z_m = pos[2]
            if inp.pad_fresh and pad is not None:
                self._lost_since_s = None
                resume = self._resume_phase
                # Resume the landing if still roughly over the pad (MPC-NE gates J2 on its own x/y error, so the last
                # metres are re-centred there); further off, align again first.
                if resume in (Phase.LAND, Phase.WAIT) and not self._settled(
                        v, (pad.position_ned_m[0], pad.position_ned_m[1], 0.0), 2.0 * self.cfg.landing_xy_tolerance_m,
                        2.0 * self.cfg.landing_speed_tolerance_m_s):
                    resume = Phase.ALIGN
                if resume == Phase.LAND and not inp.forecast_ready:
                    resume = Phase.WAIT
                self._goto(resume, t_s, events, f"tag re-acquired; resuming {resume.value}")
            elif t_s - self._lost_since_s > self.safety.tag_loss_timeout_s:
                self._goto(Phase.HANDBACK, t_s, events, f"tag not re-acquired within {self.safety.tag_loss_timeout_s:g} s")
            else:
                # Hold over the last known pad position (the boat keeps station; the tag is usually lost because the
                # vehicle drifted off it or tilted in a gust — MPC J1 fights the wind) and climb to widen the view.
                ceiling = (pad.position_ned_m[2] if pad else pos[2]) - self.safety.tag_loss_max_height_m
                z_ref = max(ceiling, self._reacquire_z_m - self.safety.tag_loss_climb_rate_m_s * self._in_phase_s(t_s))
                if pad is not None:
                    hx, hy = pad.position_ned_m[0], pad.position_ned_m[1]
                else:
                    hx, hy = self._hold_xy if self._hold_xy is not None else (pos[0], pos[1])
                if deck_z is None:
                    return self._decision("velocity", velocity_ned_m_s=(0.0, 0.0, -self.safety.tag_loss_climb_rate_m_s),
                                          events=tuple(events), height_above_deck_m=height)
                return self._mpc((hx, hy, z_ref), deck_z, False, events, actions, height)

        if self.phase == Phase.ALIGN:
            if self._in_phase_s(t_s) > self.cfg.align_timeout_s:
                self._goto(Phase.HANDBACK, t_s, events, "could not align above the pad in time")
            else:
                ref = (pad.position_ned_m[0], pad.position_ned_m[1], deck_z - self.cfg.align_height_m)
                if self._settled(v, ref, self.cfg.align_tolerance_m, self.cfg.align_speed_tolerance_m_s, z_tol_m=0.5):
                    if self._settled_since_s is None:
                        self._settled_since_s = t_s
                    if t_s - self._settled_since_s >= self.cfg.align_settle_s:
                        self._goto(Phase.WAIT, t_s, events, f"hovering {self.cfg.align_height_m:g} m above the pad")
                else:
                    self._settled_since_s = None
                if self.phase == Phase.ALIGN:
                    return self._mpc(ref, deck_z, False, events, actions, height)

        if self.phase == Phase.WAIT:
            ref = (pad.position_ned_m[0], pad.position_ned_m[1], deck_z - self.cfg.align_height_m)
            xy_ok = self._settled(v, ref, self.cfg.landing_xy_tolerance_m, self.cfg.landing_speed_tolerance_m_s)
            if inp.forecast_ready and xy_ok:
                self._goto(Phase.LAND, t_s, events, f"forecast ready; attempt {self.attempt}: J2 on")
            elif self._in_phase_s(t_s) > self.cfg.forecast_timeout_s:
                self._goto(Phase.HANDBACK, t_s, events, "forecast not ready in time")
            else:
                return self._mpc(ref, deck_z, False, events, actions, height)

        if self.phase == Phase.LAND:
            td = self._touchdown(v, fc, height, pad, t_s)
            if td is not None:
                self.touchdown = td
                self._goto(Phase.TOUCHDOWN, t_s, events,
                           f"touchdown ({td.reason}): height {td.height_above_deck_m:.3f} m, sink {td.sink_m_s:.2f} m/s, "
                           f"offset {td.offset_m:.2f} m")
            elif math.isfinite(height) and height < BLIND_HEIGHT_M:
                # Committed: this close the descent is finished whatever the forecast or the camera says now.  A
                # descent committed with J2 keeps J2 to the deck: the tag leaves the view below about half a metre
                # and the forecast may lapse with it, and dropping J2 then slowed the dive that J2 had timed into
                # a low-tilt window (SITL: 1.5 -> 0.2 m/s over the last 0.5 m, touchdown 0.75 s late at 17 deg
                # instead of the 3 deg the dive aimed at).  The core keeps feeding the forecaster's extrapolation.
                if self._committed_j2 is None:
                    self._committed_j2 = bool(inp.forecast_ready and self._xy_gate_open)
                ref = (pad.position_ned_m[0], pad.position_ned_m[1], deck_z + LAND_AIM_BELOW_M)
                return self._mpc(ref, deck_z, self._committed_j2 or inp.forecast_ready, events, actions, height)
            else:
                if not inp.forecast_ready:
                    if self._not_ready_since_s is None:
                        self._not_ready_since_s = t_s
                        self._lapse_hold_h = None
                    if t_s - self._not_ready_since_s > self.cfg.forecast_loss_grace_s and height > BLIND_HEIGHT_M:
                        self._goto(Phase.ABORT, t_s, events, "forecast lost confidence")
                else:
                    self._not_ready_since_s = None
                if self.phase == Phase.LAND and self._in_phase_s(t_s) > self.cfg.landing_window_timeout_s and height > BLIND_HEIGHT_M:
                    self._goto(Phase.ABORT, t_s, events, f"no landing window within {self.cfg.landing_window_timeout_s:g} s")
                if self.phase == Phase.LAND:
                    # x/y gate with hysteresis (J2 only with small x/y error, paper "Landing approach"): drifted off
                    # the pad (gusts), hold lapse_hold_height_m with J2 off and re-centre — lower down the pad
                    # would leave the camera's view.
                    err = math.hypot(pos[0] - pad.position_ned_m[0], pos[1] - pad.position_ned_m[1])
                    if self._xy_gate_open and err > XY_GATE_CLOSE * self.cfg.landing_xy_tolerance_m:
                        self._xy_gate_open = False
                        events.append(f"x/y error {err:.2f} m: holding {self.cfg.lapse_hold_height_m:g} m above the "
                                      "deck to re-centre (J2 off)")
                    elif not self._xy_gate_open and err < self.cfg.landing_xy_tolerance_m:
                        self._xy_gate_open = True
                    if inp.forecast_ready and not self._xy_gate_open:
                        ref = (pad.position_ned_m[0], pad.position_ned_m[1], deck_z - self.cfg.lapse_hold_height_m)
                        return self._mpc(ref, deck_z, False, events, actions, height)
                    if inp.forecast_ready:
                        # Aim slightly below the contact plane so the descent ends in contact, not a hover.
                        ref = (pad.position_ned_m[0], pad.position_ned_m[1], deck_z + LAND_AIM_BELOW_M)
                        return self._mpc(ref, deck_z, True, events, actions, height)
                    # No forecast, no J2: the deck reference would descend blind.  Hold the height where the lapse
                    # began (at least lapse_hold_height_m, above the MPC's waiting region) until it is ready again.
                    if self._lapse_hold_h is None:
                        self._lapse_hold_h = min(self.cfg.align_height_m, max(self.cfg.lapse_hold_height_m, height))
                    ref = (pad.position_ned_m[0], pad.position_ned_m[1], deck_z - self._lapse_hold_h)
                    return self._mpc(ref, deck_z, False, events, actions, height)

        if self.phase == Phase.TOUCHDOWN:
            if not fc.armed:
                self.offboard.release()
                self._goto(Phase.DONE, t_s, events, "disarmed on the deck")
                return self._decision(events=tuple(events), height_above_deck_m=height)
            if self.cfg.disarm_after_touchdown and t_s - self._last_action_s > DISARM_RETRY_S:
                actions.append("disarm")
                self._last_action_s = t_s
            return self._decision("velocity", velocity_ned_m_s=(0.0, 0.0, self.cfg.touchdown_press_m_s),
                                  actions=tuple(actions), events=tuple(events), height_above_deck_m=height)

        if self.phase == Phase.ABORT:
            ref = (pad.position_ned_m[0], pad.position_ned_m[1], deck_z - self.cfg.abort_height_m) if pad else \
                (pos[0], pos[1], pos[2] - 0.5)
            if deck_z is not None and height >= self.cfg.abort_height_m - 0.3:
                if self.attempt < self.cfg.max_attempts:
                    self.attempt += 1
                    self._goto(Phase.ALIGN, t_s, events, f"at safe height; retry, attempt {self.attempt}")
                else:
                    self._goto(Phase.HANDBACK, t_s, events, f"no landing after {self.attempt} attempt(s)")
            if self.phase == Phase.ABORT:
                if pad is None:
                    return self._decision("velocity", velocity_ned_m_s=(0.0, 0.0, -self.cfg.abort_climb_rate_m_s),
                                          events=tuple(events), height_above_deck_m=height)
                return self._mpc(ref, deck_z, False, events, actions, height)
            if self.phase == Phase.ALIGN:
                ref = (pad.position_ned_m[0], pad.position_ned_m[1], deck_z - self.cfg.align_height_m)
                return self._mpc(ref, deck_z, False, events, actions, height)

        if self.phase == Phase.HANDBACK:
            self.offboard.release()
            actions.append("hand_back")
            self._goto(Phase.HANDED_BACK, t_s, events, "offboard stopped into Hold; pilot has the vehicle")
            return self._decision(actions=tuple(actions), events=tuple(events), height_above_deck_m=height)

        return self._decision(events=tuple(events), actions=tuple(actions), height_above_deck_m=height)

    # ------------------------------------------------------------------ pieces
    def _mpc(self, ref, deck_z, landing, events, actions, height) -> MissionDecision:
        return self._decision("mpc", reference_ned_m=tuple(float(r) for r in ref), heading_rad=self._heading_rad,
                              deck_z_ned_m=float(deck_z), landing=landing, events=tuple(events),
                              actions=tuple(actions), height_above_deck_m=height)

    @staticmethod
    def _settled(v: VehicleState, ref, xy_tol_m: float, speed_tol_m_s: float, z_tol_m: float | None = None) -> bool:
        dx = v.position_ned_m[0] - ref[0]
        dy = v.position_ned_m[1] - ref[1]
        if math.hypot(dx, dy) > xy_tol_m:
            return False
        if math.hypot(v.velocity_ned_m_s[0], v.velocity_ned_m_s[1]) > speed_tol_m_s:
            return False
        if z_tol_m is not None and abs(v.position_ned_m[2] - ref[2]) > z_tol_m:
            return False
        return True

    def _touchdown(self, v: VehicleState, fc: FlightControllerStatus, height: float, pad: DeckPose | None,
                   t_s: float) -> _Touchdown | None:
        """Deck contact from height above the deck (held touchdown_confirm_s), PX4 landed_state, or low thrust
        near the deck."""
        sink = float(v.velocity_ned_m_s[2])
        offset = math.hypot(v.position_ned_m[0] - pad.position_ned_m[0], v.position_ned_m[1] - pad.position_ned_m[1]) \
            if pad else float("nan")
        reason = None
        if math.isfinite(height) and height <= self.cfg.touchdown_height_m:
            if self._low_since_s is None:
                self._low_since_s = t_s
            if t_s - self._low_since_s >= self.cfg.touchdown_confirm_s:
                reason = "height above deck"
        else:
            self._low_since_s = None
        if reason is None and fc.landed_state == 1:
            reason = "landed_state on ground"
        if reason is None and math.isfinite(fc.thrust_fraction) and fc.thrust_fraction < 0.1 and \
                math.isfinite(height) and height < 2 * self.cfg.touchdown_height_m:
            reason = "thrust low near the deck"
        if reason is None:
            return None
        return _Touchdown(t_s, reason, height, sink, offset)
