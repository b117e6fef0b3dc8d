"""The PX4-like autopilot logic of the SITL stub: modes, arming, commands, offboard rules, failsafes, parameters
and the land detector.  Transport-independent: the MAVLink endpoint (:mod:`sitl.mavlink_px4`) and the lockstep
world (:mod:`sitl.world`) both call it.

What it mimics (DESIGN.md §6, PX4 v1.14+/main behaviour as a companion computer sees it):

- Modes: HEARTBEAT ``custom_mode`` = main << 16 | sub << 24 (MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4 with sub
  TAKEOFF 2 / LOITER 3 (“Hold”) / MISSION 4 / RTL 5 / LAND 6 / PRECLAND 9, ACRO 5, OFFBOARD 6, STABILIZED 7).
  The boot mode is Hold.  Pilot modes (POSCTL, ALTCTL, MANUAL, STABILIZED) need RC (available only after a
  ``pilot_takeover`` event) and fly as position hold with centred sticks.
- OFFBOARD entry, as PX4's commander decides it (HealthAndArmingChecks offboardCheck: the offboard signal is
  available while the last offboard setpoint is younger than ``COM_OF_LOSS_T``): one valid setpoint received before
  the mode request is enough — MAVSDK's own pattern (set a setpoint, then ``offboard.start()`` at once) works, as on
  a real PX4.  No setpoint, or none for ``COM_OF_LOSS_T`` → DENIED "no offboard signal".
- The failsafe chain as PX4's commander resolves it (failsafe.cpp / framework.cpp; the same chain as
  ``companion.safety.predict_failsafes``, documented in docs/failsafes.md):

  * offboard loss (in OFFBOARD, no setpoint for ``COM_OF_LOSS_T``) is a mode fallback, acted on at once (no
    ``COM_FAIL_ACT_T`` hold): ``COM_OBL_RC_ACT`` 0 Position, 1 Altitude, 2 Stabilized (these need manual control:
    without RC the action becomes ``NAV_RCL_ACT``'s — 0/7: no failsafe, the vehicle stays in OFFBOARD on the last
    setpoint), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm;
  * RC loss (``rc_loss`` event, RC seen since arming, ``COM_RC_IN_MODE`` ≠ 4, mode not excepted by
    ``COM_RCL_EXCEPT``) → ``NAV_RCL_ACT`` (1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm, 7 Hold without failsafe);
  * data-link loss (a ground station's HEARTBEAT, once seen, missing for ``COM_DL_LOSS_T`` while armed, not while
    landing, mode not excepted by ``COM_DLL_EXCEPT``) → ``NAV_DLL_ACT`` (0 disabled, else as NAV_RCL_ACT);
  * RC and data-link Return/Land are preceded by Hold for ``COM_FAIL_ACT_T`` (when > 0.1 s).
- ``SET_POSITION_TARGET_LOCAL_NED`` in LOCAL_NED (1), LOCAL_OFFSET_NED (7), BODY_NED (8) and BODY_OFFSET_NED
  (9; body frames rotate by the current yaw only); type-mask bits (set = ignore) 1..4 position, 8..32 velocity,
  64..256 acceleration (feed-forward), 1024 yaw, 2048 yaw rate — e.g. 0x05C7 = velocity + yaw rate, 0x09C7 =
  velocity + yaw, 0x0DF8/0x09F8 = position (+ yaw).  Setpoints with a NaN in a used field are rejected.
- Land detector (PX4 ``LNDMC_*``): landed when the gear is on the deck, the vehicle is not commanding a climb,
  and |v_z| < LNDMC_Z_VEL_MAX, |v_xy| < LNDMC_XY_VEL_MAX and |ω| < LNDMC_ROT_MAX have held for
  LNDMC_TRIG_TIME — a rolling deck delays it.  Auto-disarm COM_DISARM_LAND after landing, COM_DISARM_PRFLT
  after arming without taking off.
- Battery: BAT_LOW_THR warning; BAT_CRIT_THR / BAT_EMERGEN_THR with COM_LOW_BAT_ACT (2 Land, 3 Return then
  Land at emergency).

Units: SI, NED, radians (parameters keep PX4's own units: degrees where PX4 uses degrees).
This module is part of the SITL stub: it must never import ``companion``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sitl.physics import wrap_pi

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED, IN_PROGRESS = 0, 1, 2, 3, 4, 5
# MAV_LANDED_STATE
LANDED_UNDEFINED, ON_GROUND, IN_AIR, TAKEOFF, LANDING = 0, 1, 2, 3, 4

MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "TAKEOFF": (4, 2), "HOLD": (4, 3), "MISSION": (4, 4),
    "RTL": (4, 5), "LAND": (4, 6), "PRECLAND": (4, 9), "ACRO": (5, 0), "OFFBOARD": (6, 0), "STABILIZED": (7, 0),
}
PILOT_MODES = ("MANUAL", "ALTCTL", "POSCTL", "STABILIZED", "ACRO")
AUTO_MODES = ("TAKEOFF", "HOLD", "MISSION", "RTL", "LAND", "PRECLAND")
STREAM_MAX_GAP_S = 0.5  # a gap that restarts the stream count (stream_start_s), for tools and tests
# COM_OBL_RC_ACT → mode (None: needs manual control); NAV_RCL_ACT / NAV_DLL_ACT → action
OBL_ACTION = {0: "POSCTL", 1: "ALTCTL", 2: "STABILIZED", 3: "RTL", 4: "LAND", 5: "HOLD", 6: "TERMINATE", 7: "DISARM"}
LINK_ACTION = {1: "HOLD", 2: "RTL", 3: "LAND", 5: "TERMINATE", 6: "DISARM"}
EXCEPT_BITS = {"MISSION": 1, "TAKEOFF": 2, "HOLD": 2, "RTL": 2, "LAND": 2, "PRECLAND": 2, "OFFBOARD": 4}

INT32, REAL32 = 6, 9  # MAV_PARAM_TYPE
# name: (default, type).  PX4 defaults except where noted in the module docstring.
DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    "COM_OF_LOSS_T": (1.0, REAL32), "COM_OBL_RC_ACT": (0, INT32), "COM_RC_OVERRIDE": (1, INT32),
    "COM_FAIL_ACT_T": (5.0, REAL32), "COM_DISARM_LAND": (2.0, REAL32), "COM_DISARM_PRFLT": (10.0, REAL32),
    "COM_LOW_BAT_ACT": (0, INT32), "COM_RCL_EXCEPT": (0, INT32), "COM_ARM_WO_GPS": (1, INT32),
    "NAV_DLL_ACT": (0, INT32), "NAV_RCL_ACT": (2, INT32), "COM_DLL_EXCEPT": (0, INT32), "COM_RC_IN_MODE": (3, INT32),
    "COM_DL_LOSS_T": (10.0, REAL32), "COM_RC_LOSS_T": (0.5, REAL32),
    "BAT_LOW_THR": (0.15, REAL32), "BAT_CRIT_THR": (0.07, REAL32), "BAT_EMERGEN_THR": (0.05, REAL32),
    "MIS_TAKEOFF_ALT": (2.5, REAL32), "MPC_TKO_SPEED": (1.5, REAL32), "MPC_LAND_SPEED": (0.7, REAL32),
    "MPC_XY_CRUISE": (5.0, REAL32), "MPC_XY_VEL_MAX": (12.0, REAL32), "MPC_Z_VEL_MAX_UP": (3.0, REAL32),
    "MPC_Z_VEL_MAX_DN": (1.5, REAL32), "MPC_TILTMAX_AIR": (45.0, REAL32), "MPC_THR_HOVER": (0.5, REAL32),
    "MPC_XY_P": (0.95, REAL32), "MPC_Z_P": (1.0, REAL32), "MPC_YAW_MODE": (0, INT32),
    "MC_YAWRATE_MAX": (200.0, REAL32), "MPC_YAWRAUTO_MAX": (45.0, REAL32), "MC_YAW_P": (2.8, REAL32),
    "RTL_RETURN_ALT": (30.0, REAL32), "RTL_DESCEND_ALT": (10.0, REAL32),
    "LNDMC_Z_VEL_MAX": (0.25, REAL32), "LNDMC_XY_VEL_MAX": (1.5, REAL32), "LNDMC_ROT_MAX": (20.0, REAL32),
    "LNDMC_TRIG_TIME": (1.0, REAL32),
    "MAV_SYS_ID": (1, INT32), "MAV_COMP_ID": (1, INT32), "MAV_TYPE": (2, INT32), "SYS_AUTOSTART": (4001, INT32),
    "SYS_HITL": (0, INT32), "CBRK_SUPPLY_CHK": (894281, INT32), "EKF2_HGT_REF": (1, INT32),
}

MASK_POS = 0x007
MASK_VEL = 0x038
MASK_ACC = 0x1C0
MASK_FORCE = 0x200
MASK_YAW = 0x400
MASK_YAW_RATE = 0x800
FRAMES_SUPPORTED = (1, 7, 8, 9)


@dataclass
class OffboardSetpoint:
    """The last valid offboard setpoint, converted to world NED: position (m) or None, velocity (m/s) or None,
    acceleration feed-forward (m/s²) or None, yaw (rad) or None, yaw rate (rad/s) or None."""

    t_s: float
    position: tuple[float, float, float] | None
    velocity: tuple[float, float, float] | None
    accel: tuple[float, float, float] | None
    yaw: float | None
    yaw_rate: float | None


@dataclass
class Guidance:
    """What the autopilot asks of the velocity controller in one step."""

    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_ff_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rate_rad_s: float = 0.0
    motors_on: bool = False
    want_liftoff: bool = False


@dataclass
class KinematicState:
    """The vehicle as the autopilot's estimator sees it (truth in the stub): world NED."""

    t_s: float
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    yaw: float
    body_rate_norm_rad_s: float
    on_deck: bool


@dataclass
class SimulatedPx4:
    """PX4-like flight logic (see the module docstring).  Times are simulation seconds."""

    home_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    params: dict[str, float] = field(default_factory=lambda: {k: v for k, (v, _) in DEFAULT_PARAMS.items()})

    def __post_init__(self) -> None:
        self.armed = False
        self.mode = "HOLD"
        self.rc_available = False
        self._rc_optional = True        # no manual control at arming: RC loss is no failsafe until RC is seen
        self.gcs_heartbeat_s: float | None = None
        self._dl_latched = False        # data-link loss acted on; cleared when a GCS heartbeat returns
        self.joystick_s: float | None = None  # last MANUAL_CONTROL (MAVLink joystick) time
        self.landed = True
        self.battery_remaining = 1.0
        self.messages: list[tuple[int, str]] = []   # (MAV_SEVERITY, text) for STATUSTEXT, drained by the endpoint
        self.setpoint: OffboardSetpoint | None = None
        self.stream_start_s: float | None = None
        self.last_setpoint_s: float | None = None
        self.setpoints_received = 0
        self.setpoints_rejected = 0
        self.failsafe: str | None = None
        self._failsafe_action_at: float | None = None
        self._failsafe_action: str | None = None
        self._hold_target: tuple[float, float, float] | None = None
        self._hold_yaw: float | None = None
        self._takeoff_z: float | None = None
        self._rtl_phase = "climb"
        self._quiet_s = 0.0
        self._landed_since: float | None = None
        self._armed_at: float | None = None
        self._airborne_since_arm = False
        self._bat_warned: set[str] = set()
        self.mode_history: list[tuple[float, str]] = [(0.0, "HOLD")]
        self._last: KinematicState | None = None

    # ------------------------------------------------------------------------------------------------ helpers
    def p(self, name: str) -> float:
        return self.params[name]

    def say(self, text: str, severity: int = 6) -> None:
        self.messages.append((severity, text))

    def custom_mode(self) -> int:
        main, sub = MODES[self.mode]
        return (main << 16) | (sub << 24)

    def base_mode(self) -> int:
        """MAV_MODE_FLAG: CUSTOM_MODE_ENABLED | STABILIZE | GUIDED (auto/offboard) | AUTO | SAFETY_ARMED."""
        flags = 1
        if self.mode not in ("MANUAL", "ACRO"):
            flags |= 16
        if self.mode in ("OFFBOARD", "TAKEOFF", "HOLD", "MISSION", "RTL", "LAND", "PRECLAND", "POSCTL"):
            flags |= 8
        if self.mode in ("TAKEOFF", "HOLD", "MISSION", "RTL", "LAND", "PRECLAND"):
            flags |= 4
        if self.mode in PILOT_MODES:
            flags |= 64
        if self.armed:
            flags |= 128
        return flags

    def system_status(self) -> int:
        """MAV_STATE: STANDBY 3, ACTIVE 4, CRITICAL 5 (failsafe active)."""
        if self.failsafe:
            return 5
        return 4 if self.armed else 3

    @property
    def landed_state(self) -> int:
        if self.landed:
            return ON_GROUND
        if self.mode == "TAKEOFF":
            return TAKEOFF
        if self.mode in ("LAND", "PRECLAND") or (self.mode == "RTL" and self._rtl_phase == "land"):
            return LANDING
        return IN_AIR

    def _set_mode(self, t_s: float, mode: str) -> None:
        if mode != self.mode:
            self.mode = mode
            self.mode_history.append((t_s, mode))
            self.say(f"mode {mode}")
        st = self._last
        if st is not None:
            self._hold_target = st.pos
            self._hold_yaw = st.yaw
        if mode == "RTL":
            self._rtl_phase = "climb"

    def stream_ok(self, t_s: float) -> bool:
        """The offboard signal is available: the last valid setpoint is younger than COM_OF_LOSS_T (PX4's
        offboardCheck; this is both the OFFBOARD entry condition and, in OFFBOARD, the loss condition)."""
        return self.last_setpoint_s is not None and (t_s - self.last_setpoint_s) <= self.p("COM_OF_LOSS_T")

    def set_rc(self, t_s: float, available: bool) -> None:
        """Manual control (RC or joystick) appears or disappears; losing it may be a failsafe (NAV_RCL_ACT)."""
        was = self.rc_available
        self.rc_available = bool(available)
        if available:
            self._rc_optional = False
            return
        if not was or not self.armed or self.landed or self._rc_optional:
            return
        if int(self.p("COM_RC_IN_MODE")) == 4 or int(self.p("COM_RCL_EXCEPT")) & EXCEPT_BITS.get(self.mode, 0):
            return
        act = int(self.p("NAV_RCL_ACT"))
        self.say("Manual control lost", 3)
        if act == 7:
            self._set_mode(t_s, "HOLD")
        elif act in LINK_ACTION:
            self._start_failsafe(t_s, "rc_loss", LINK_ACTION[act], delayable=True)

    def on_gcs_heartbeat(self, t_s: float) -> None:
        """A ground station's HEARTBEAT (MAV_TYPE_GCS) arrived: the data link is up."""
        self.gcs_heartbeat_s = t_s
        self._dl_latched = False   # the condition cleared; the action taken stays until a mode change

    def on_joystick(self, t_s: float) -> None:
        """MANUAL_CONTROL from a MAVLink joystick: manual control present, lost after COM_RC_LOSS_T without it."""
        self.joystick_s = t_s
        if not self.rc_available:
            self.set_rc(t_s, True)

    def _start_failsafe(self, t_s: float, cause: str, action: str, delayable: bool) -> None:
        """Take a failsafe action now, or (RC/data-link Return and Land) after Hold for COM_FAIL_ACT_T."""
        self.failsafe = cause
        self.say(f"Failsafe activated: {cause.replace('_', ' ')}", 3)
        delay = float(self.p("COM_FAIL_ACT_T"))
        if delayable and delay > 0.1 and action in ("RTL", "LAND"):
            self._set_mode(t_s, "HOLD")
            self._failsafe_action = action
            self._failsafe_action_at = t_s + delay
            return
        self._failsafe_action, self._failsafe_action_at = None, None
        self._apply_failsafe_action(t_s, action)

    def _apply_failsafe_action(self, t_s: float, action: str) -> None:
        if action == "TERMINATE":
            self.disarm(t_s, force=True, reason="flight termination")
        elif action == "DISARM":
            self.disarm(t_s, force=True, reason="failsafe")
        elif action == "STAY":
            pass
        else:
            self._set_mode(t_s, action)

    # ------------------------------------------------------------------------------------------------ inputs
    def request_mode(self, t_s: float, mode: str, source: str = "mavlink") -> int:
        """A mode change request (DO_SET_MODE, SET_MODE, or the pilot's switch with ``source='rc'``)."""
        if mode not in MODES:
            return UNSUPPORTED
        if source == "rc":
            self.set_rc(t_s, True)
            self._clear_failsafe()
            self._set_mode(t_s, mode)
            return ACCEPTED
        if mode in PILOT_MODES and not self.rc_available:
            self.say("Switching to %s is currently not possible: no manual control input" % mode, 4)
            return DENIED
        if mode == "OFFBOARD":
            if not self.stream_ok(t_s):
                self.say("Switching to Offboard is currently not possible: no offboard signal", 4)
                return DENIED
        if mode == "MISSION":
            self.say("Switching to Mission is currently not possible: no valid mission", 4)
            return DENIED
        if mode == "TAKEOFF":
            if not self.armed:
                return DENIED
            self._start_takeoff(t_s, None)
            return ACCEPTED
        self._clear_failsafe()
        self._set_mode(t_s, mode)
        return ACCEPTED

    def _clear_failsafe(self) -> None:
        self.failsafe = None
        self._failsafe_action_at = None
        self._failsafe_action = None

    def arm(self, t_s: float, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not force:
            if int(self.p("NAV_DLL_ACT")) > 0 and (self.gcs_heartbeat_s is None
                                                   or t_s - self.gcs_heartbeat_s > self.p("COM_DL_LOSS_T")):
                self.say("Arming denied: no connection to the ground control station", 4)
                return DENIED
            if not self.landed:
                self.say("Arming denied: vehicle in air", 4)
                return DENIED
            if self.battery_remaining < self.p("BAT_CRIT_THR"):
                self.say("Arming denied: battery critically low", 4)
                return DENIED
            if self.mode in ("LAND", "RTL", "MISSION"):
                self.say(f"Arming denied: not possible in {self.mode}", 4)
                return DENIED
            if self.mode == "OFFBOARD" and not self.stream_ok(t_s):
                return DENIED
        self.armed = True
        self._rc_optional = not self.rc_available
        self._armed_at = t_s
        self._airborne_since_arm = False
        self.say("Armed")
        return ACCEPTED

    def disarm(self, t_s: float, force: bool = False, reason: str = "") -> int:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self.say("Disarming denied: not landed", 4)
            return DENIED
        self.armed = False
        self.say("Disarmed" + (f" ({reason})" if reason else ""))
        if self.mode in ("TAKEOFF", "LAND", "RTL", "PRECLAND"):
            self._set_mode(t_s, "HOLD")
        return ACCEPTED

    def takeoff(self, t_s: float, target_alt_up_m: float | None = None) -> int:
        """MAV_CMD_NAV_TAKEOFF: climb to ``target_alt_up_m`` above home (default MIS_TAKEOFF_ALT), then Hold."""
        if not self.armed:
            self.say("Takeoff denied: disarmed", 4)
            return DENIED
        if not self.landed:
            self.say("Takeoff denied: already flying", 4)
            return DENIED
        self._start_takeoff(t_s, target_alt_up_m)
        return ACCEPTED

    def _start_takeoff(self, t_s: float, target_alt_up_m: float | None) -> None:
        alt = self.p("MIS_TAKEOFF_ALT") if target_alt_up_m is None or not math.isfinite(target_alt_up_m) \
            else max(1.0, target_alt_up_m)
        self._takeoff_z = self.home_ned_m[2] - alt
        self._clear_failsafe()
        self._set_mode(t_s, "TAKEOFF")

    def land(self, t_s: float) -> int:
        self._clear_failsafe()
        self._set_mode(t_s, "LAND")
        return ACCEPTED

    def on_setpoint(self, t_s: float, frame: int, type_mask: int, pos, vel, acc, yaw: float, yaw_rate: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED.  Returns False (and counts a rejection) for unsupported frames or NaN."""
        if frame not in FRAMES_SUPPORTED:
            self.setpoints_rejected += 1
            return False
        use_pos = (type_mask & MASK_POS) != MASK_POS
        use_vel = (type_mask & MASK_VEL) != MASK_VEL
        use_acc = (type_mask & MASK_ACC) != MASK_ACC and not (type_mask & MASK_FORCE)
        use_yaw = not (type_mask & MASK_YAW)
        use_yaw_rate = not (type_mask & MASK_YAW_RATE)
        used = []
        if use_pos:
            used += list(pos)
        if use_vel:
            used += list(vel)
        if use_acc:
            used += list(acc)
        if use_yaw:
            used.append(yaw)
        if use_yaw_rate:
            used.append(yaw_rate)
        if not (use_pos or use_vel or use_acc) or not all(math.isfinite(v) for v in used):
            self.setpoints_rejected += 1
            return False
        st = self._last
        yaw_now = st.yaw if st else 0.0
        here = st.pos if st else (0.0, 0.0, 0.0)

        def rot(v):
            c, s = math.cos(yaw_now), math.sin(yaw_now)
            return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])

        body = frame in (8, 9)
        p_w = v_w = a_w = None
        if use_pos:
            p_w = tuple(pos)
            if body:
                p_w = rot(p_w)
            if frame in (7, 9):
                p_w = (here[0] + p_w[0], here[1] + p_w[1], here[2] + p_w[2])
        if use_vel:
            v_w = rot(vel) if body else tuple(vel)
        if use_acc:
            a_w = rot(acc) if body else tuple(acc)
        y = wrap_pi(yaw + (yaw_now if body else 0.0)) if use_yaw else None
        self.setpoint = OffboardSetpoint(t_s, p_w, v_w, a_w, y, yaw_rate if use_yaw_rate else None)
        if self.last_setpoint_s is None or t_s - self.last_setpoint_s > STREAM_MAX_GAP_S:
            self.stream_start_s = t_s
        self.last_setpoint_s = t_s
        self.setpoints_received += 1
        if self.failsafe == "offboard_loss" and self.mode == "OFFBOARD":
            self.failsafe = None   # signal back while PX4 stayed in OFFBOARD (no failsafe action was configured)
        return True

    def set_battery(self, remaining: float) -> None:
        self.battery_remaining = remaining

    # ------------------------------------------------------------------------------------------------ update
    def update(self, dt_s: float, st: KinematicState) -> Guidance:
        """Advance the flight logic by ``dt_s`` with the current vehicle state; returns the guidance."""
        t = st.t_s
        first = self._last is None
        self._last = st
        if first or self._hold_target is None:
            self._hold_target, self._hold_yaw = st.pos, st.yaw
        self._check_offboard(t)
        self._check_battery(t)
        g = self._guidance(t, st)
        self._land_detector(t, dt_s, st, g)
        self._auto_disarm(t)
        if not self.armed:
            g.motors_on = False
            g.want_liftoff = False
        return g

    def _check_offboard(self, t: float) -> None:
        if self.mode == "OFFBOARD" and self.failsafe is None and not self.stream_ok(t):
            self.say("Failsafe: no offboard signal", 3)
            action = OBL_ACTION.get(int(self.p("COM_OBL_RC_ACT")), "POSCTL")
            if action in PILOT_MODES and not self.rc_available:
                rcl = int(self.p("NAV_RCL_ACT"))
                action = LINK_ACTION.get(rcl, "STAY")   # Disabled / 7: no failsafe, OFFBOARD on the last setpoint
            self._start_failsafe(t, "offboard_loss", action, delayable=False)
        if self.joystick_s is not None and self.rc_available and t - self.joystick_s > self.p("COM_RC_LOSS_T"):
            self.joystick_s = None
            self.set_rc(t, False)
        if (self.armed and not self._dl_latched and self.gcs_heartbeat_s is not None
                and t - self.gcs_heartbeat_s > self.p("COM_DL_LOSS_T")):
            dll = int(self.p("NAV_DLL_ACT"))
            excepted = int(self.p("COM_DLL_EXCEPT")) & EXCEPT_BITS.get(self.mode, 0)
            self._dl_latched = True
            if dll in LINK_ACTION and not excepted and self.mode not in ("LAND", "PRECLAND"):
                self.say("No connection to the ground control station", 3)
                self._start_failsafe(t, "datalink_loss", LINK_ACTION[dll], delayable=True)
        if self._failsafe_action_at is not None and t >= self._failsafe_action_at:
            action = self._failsafe_action
            self._failsafe_action_at = None
            self._apply_failsafe_action(t, action)

    def _check_battery(self, t: float) -> None:
        r = self.battery_remaining
        act = int(self.p("COM_LOW_BAT_ACT"))
        if r < self.p("BAT_LOW_THR") and "low" not in self._bat_warned:
            self._bat_warned.add("low")
            self.say(f"Low battery level: {r * 100:.0f}%", 4)
        if r < self.p("BAT_CRIT_THR") and "crit" not in self._bat_warned:
            self._bat_warned.add("crit")
            self.say(f"Critical battery level: {r * 100:.0f}%", 2)
            if self.armed and not self.landed and act in (2, 3):
                self.failsafe = "battery"
                self._set_mode(t, "LAND" if act == 2 else "RTL")
        if r < self.p("BAT_EMERGEN_THR") and "emerg" not in self._bat_warned:
            self._bat_warned.add("emerg")
            self.say(f"Emergency battery level: {r * 100:.0f}%", 1)
            if self.armed and not self.landed and act in (2, 3):
                self.failsafe = "battery"
                self._set_mode(t, "LAND")

    def _pos_to_vel(self, st: KinematicState, target, cruise: float) -> tuple[float, float, float]:
        kxy, kz = self.p("MPC_XY_P"), self.p("MPC_Z_P")
        vx, vy = kxy * (target[0] - st.pos[0]), kxy * (target[1] - st.pos[1])
        vz = kz * (target[2] - st.pos[2])
        h = math.hypot(vx, vy)
        if h > cruise:
            vx, vy = vx * cruise / h, vy * cruise / h
        vz = max(-self.p("MPC_Z_VEL_MAX_UP"), min(self.p("MPC_Z_VEL_MAX_DN"), vz))
        return (vx, vy, vz)

    def _yaw_hold_rate(self, st: KinematicState, yaw_target: float | None) -> float:
        if yaw_target is None:
            return 0.0
        lim = math.radians(self.p("MPC_YAWRAUTO_MAX"))
        return max(-lim, min(lim, self.p("MC_YAW_P") * wrap_pi(yaw_target - st.yaw)))

    def _guidance(self, t: float, st: KinematicState) -> Guidance:
        g = Guidance(motors_on=self.armed)
        cruise = self.p("MPC_XY_CRUISE")
        hold = self._hold_target or st.pos
        if not self.armed:
            return g
        mode = self.mode
        if mode == "TAKEOFF":
            z_t = self._takeoff_z if self._takeoff_z is not None else self.home_ned_m[2] - self.p("MIS_TAKEOFF_ALT")
            v = self._pos_to_vel(st, (hold[0], hold[1], z_t), cruise)
            vz = max(-self.p("MPC_TKO_SPEED"), v[2])
            g.velocity_ned_m_s = (v[0], v[1], vz)
            g.yaw_rate_rad_s = self._yaw_hold_rate(st, self._hold_yaw)
            if abs(st.pos[2] - z_t) < 0.15:
                self._set_mode(t, "HOLD")
                self._hold_target = (hold[0], hold[1], z_t)
        elif mode in ("LAND", "PRECLAND"):
            v = self._pos_to_vel(st, hold, cruise)
            g.velocity_ned_m_s = (v[0], v[1], self.p("MPC_LAND_SPEED"))
            g.yaw_rate_rad_s = self._yaw_hold_rate(st, self._hold_yaw)
        elif mode == "RTL":
            home = self.home_ned_m
            z_rtl = min(st.pos[2], home[2] - self.p("RTL_RETURN_ALT"))
            if self._rtl_phase == "climb":
                z_rtl = min(hold[2], home[2] - self.p("RTL_RETURN_ALT"))
                g.velocity_ned_m_s = self._pos_to_vel(st, (hold[0], hold[1], z_rtl), cruise)
                if abs(st.pos[2] - z_rtl) < 0.5:
                    self._rtl_phase = "return"
                    self._hold_target = (hold[0], hold[1], z_rtl)
            if self._rtl_phase == "return":
                g.velocity_ned_m_s = self._pos_to_vel(st, (home[0], home[1], hold[2]), cruise)
                if math.hypot(st.pos[0] - home[0], st.pos[1] - home[1]) < 0.5:
                    self._rtl_phase = "land"
                    self.say("RTL: landing")
            if self._rtl_phase == "land":
                v = self._pos_to_vel(st, (home[0], home[1], st.pos[2]), cruise)
                g.velocity_ned_m_s = (v[0], v[1], self.p("MPC_LAND_SPEED"))
            g.yaw_rate_rad_s = self._yaw_hold_rate(st, self._hold_yaw)
        elif mode == "OFFBOARD" and self.setpoint is not None:
            sp = self.setpoint
            vel = (0.0, 0.0, 0.0)
            if sp.position is not None:
                vel = self._pos_to_vel(st, sp.position, self.p("MPC_XY_VEL_MAX"))
                if sp.velocity is not None:
                    vel = tuple(a + b for a, b in zip(vel, sp.velocity))
            elif sp.velocity is not None:
                vel = sp.velocity
            vmax = self.p("MPC_XY_VEL_MAX")
            h = math.hypot(vel[0], vel[1])
            if h > vmax:
                vel = (vel[0] * vmax / h, vel[1] * vmax / h, vel[2])
            vz = max(-self.p("MPC_Z_VEL_MAX_UP"), min(self.p("MPC_Z_VEL_MAX_DN"), vel[2]))
            g.velocity_ned_m_s = (vel[0], vel[1], vz)
            if sp.accel is not None:
                g.accel_ff_m_s2 = sp.accel
            if sp.yaw_rate is not None:
                lim = math.radians(self.p("MC_YAWRATE_MAX"))
                g.yaw_rate_rad_s = max(-lim, min(lim, sp.yaw_rate))
            elif sp.yaw is not None:
                g.yaw_rate_rad_s = self._yaw_hold_rate(st, sp.yaw)
        else:  # HOLD, pilot modes with centred sticks, OFFBOARD without a setpoint
            if self.landed:
                g.velocity_ned_m_s = (0.0, 0.0, 0.3)  # ground idle: stay on the deck
            else:
                g.velocity_ned_m_s = self._pos_to_vel(st, hold, cruise)
                g.yaw_rate_rad_s = self._yaw_hold_rate(st, self._hold_yaw)
        g.want_liftoff = self.armed and g.velocity_ned_m_s[2] < -0.2 and mode not in ("LAND", "PRECLAND")
        return g

    def _land_detector(self, t: float, dt: float, st: KinematicState, g: Guidance) -> None:
        if not self.armed:
            self.landed = st.on_deck or self.landed
            self._quiet_s = 0.0
            return
        if not st.on_deck:
            if self.landed:
                self.landed = False
                self._landed_since = None
                self._airborne_since_arm = True
            self._quiet_s = 0.0
            return
        if self.landed:
            return
        quiet = (abs(st.vel[2]) < self.p("LNDMC_Z_VEL_MAX")
                 and math.hypot(st.vel[0], st.vel[1]) < self.p("LNDMC_XY_VEL_MAX")
                 and st.body_rate_norm_rad_s < math.radians(self.p("LNDMC_ROT_MAX"))
                 and not g.want_liftoff)
        self._quiet_s = self._quiet_s + dt if quiet else 0.0
        if self._quiet_s >= self.p("LNDMC_TRIG_TIME"):
            self.landed = True
            self._landed_since = t
            self.say("Landing detected")
            if self.mode == "TAKEOFF":
                self._set_mode(t, "HOLD")

    def _auto_disarm(self, t: float) -> None:
        if not self.armed or not self.landed:
            return
        if self._airborne_since_arm:
            d = self.p("COM_DISARM_LAND")
            if d > 0 and self._landed_since is not None and t - self._landed_since >= d:
                self.disarm(t, reason="auto disarm on land")
        else:
            d = self.p("COM_DISARM_PRFLT")
            if d > 0 and self._armed_at is not None and t - self._armed_at >= d and self.mode not in ("TAKEOFF",):
                self.disarm(t, reason="auto disarm: no takeoff")
