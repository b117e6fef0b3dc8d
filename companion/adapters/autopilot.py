"""The autopilot adapters: the vehicle port (:mod:`companion.vehicle_port`) for PX4 and for tests (DESIGN.md §6).

- :class:`MavsdkAutopilot` — PX4 over MAVLink through MAVSDK 4 (``mavsdk.asyncio``).  MAVSDK is configured as a
  companion computer, so it sends our own HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) once a second.  Telemetry is read
  with the MavlinkDirect plugin's message callbacks (HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE_QUATERNION,
  EXTENDED_SYS_STATE, SYS_STATUS, BATTERY_STATUS, VFR_HUD for the throttle) straight into latest-value mailboxes on MAVSDK's callback thread
  (no queue), at the rates we ask for with MAV_CMD_SET_MESSAGE_INTERVAL (511).  Setpoints:

  * ``local_ned`` (default): SET_POSITION_TARGET_LOCAL_NED, frame MAV_FRAME_LOCAL_NED (1), type_mask 0x05C7 (1479:
    ignore position, acceleration and yaw; use vx, vy, vz and yaw_rate), sent by MavlinkDirect.  Nothing re-sends it
    for us: if our loop stops, the stream stops (PX4's COM_OF_LOSS_T then acts, our deadman first).
  * ``body_ned``: MAVSDK Offboard ``set_velocity_body`` with the NED velocity rotated into the yaw-only body frame
    (forward = cos ψ vN + sin ψ vE, right = −sin ψ vN + cos ψ vE, down = vD) and yawspeed in deg/s.  MAVSDK re-sends
    it every 50 ms from its own thread, which is exactly why the deadman exists.

  Actions (:meth:`MavsdkAutopilot.perform`, synchronous: it blocks for the COMMAND_ACK, so the daemon calls it on a
  worker thread) go as COMMAND_LONG through MavlinkDirect ``send_command``: arm/disarm
  MAV_CMD_COMPONENT_ARM_DISARM (400, param2 21196 forces), MAV_CMD_DO_SET_MODE (176, param1
  MAV_MODE_FLAG_CUSTOM_MODE_ENABLED; OFFBOARD main 6; Hold = AUTO 4 / LOITER 3).  The asyncio façade (connect,
  health, rates, parameters; the same actions awaitable) serves the preflight.  Parameters are read with the
  Param plugin.
- :class:`FakeAutopilot` — an in-process PX4-like vehicle for unit tests: first-order velocity tracking, arming,
  the offboard entry rule (setpoints at > 2 Hz for about 1 s), offboard loss after COM_OF_LOSS_T into the
  COM_OBL_RC_ACT mode, landed state on a deck plane, battery drain, and a pilot who can take over.

Time: every measurement is stamped on the daemon's monotonic clock; FC ``time_boot_ms`` is mapped to it with
:class:`FcClock` (the smallest observed receive-minus-boot offset, i.e. the least-delayed message).
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Protocol

import numpy as np

from companion.mailbox import Mailbox
from companion.messages import FlightControllerStatus, Setpoint, VehicleState
from companion.vehicle_port import Action, ActionResult, VehiclePort, VehicleSnapshot

TYPE_MASK_VELOCITY_YAW_RATE = 0x05C7
MAV_FRAME_LOCAL_NED = 1
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
FORCE_DISARM_MAGIC = 21196
MAV_RESULT_ACCEPTED = 0
#: DO_SET_MODE param1 (base mode): MAV_MODE_FLAG_CUSTOM_MODE_ENABLED — param2/param3 are PX4's main/sub mode.
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MSG_ID = {"HEARTBEAT": 0, "SYS_STATUS": 1, "ATTITUDE_QUATERNION": 31, "LOCAL_POSITION_NED": 32,
          "BATTERY_STATUS": 147, "EXTENDED_SYS_STATE": 245}

PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW", 9: "PRECLAND"}
# Every parameter PX4's failsafe chain reads on offboard, RC and data-link loss (companion.safety.predict_failsafes).
AUDIT_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_OVERRIDE", "NAV_RCL_ACT", "NAV_DLL_ACT", "COM_RCL_EXCEPT",
                "COM_DLL_EXCEPT", "COM_RC_IN_MODE", "COM_FAIL_ACT_T", "COM_DL_LOSS_T", "COM_RC_LOSS_T")
MAV_SYS_STATUS_SENSOR_RC_RECEIVER = 0x10000
MAV_AUTOPILOT_INVALID = 8
# MAV_TYPE values that are vehicles (an autopilot's own HEARTBEAT); everything else on the link — ground stations (6),
# onboard controllers (18), gimbals (26), ADS-B (27), cameras (30), servos, batteries, parachutes, OSDs, IMUs, GPS,
# winches, grippers, antenna trackers (5), generic (0) — is another component's and never the vehicle's state.
VEHICLE_MAV_TYPES = frozenset({1, 2, 3, 4, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 19, 20, 21, 22, 23, 24, 25, 28, 29,
                               35, 43, 45, 46, 47})
# Messages that carry time_boot_ms and whose order the FC defines: an older or equal stamp than the last one accepted
# is a duplicated or reordered datagram and is dropped (a jump back by more than REBOOT_JUMP_MS is an FC reboot).
REBOOT_JUMP_MS = 2000


def is_autopilot_heartbeat(mav_type: int, autopilot: int) -> bool:
    """A HEARTBEAT that an autopilot sends about its vehicle: a vehicle MAV_TYPE and a real MAV_AUTOPILOT."""
    return int(mav_type) in VEHICLE_MAV_TYPES and int(autopilot) != MAV_AUTOPILOT_INVALID


class SourceFilter:
    """Which MAVLink traffic is the vehicle's (DESIGN.md §6): a companion link also carries the HEARTBEATs and
    telemetry of ground stations, cameras, gimbals and other companions, which PX4 forwards.

    The autopilot is chosen once: the first HEARTBEAT from ``system_id`` with a vehicle ``type`` and a real
    ``autopilot`` field fixes its component id.  After that a message is accepted only from (system_id, that
    component); a HEARTBEAT from those ids that does not describe a vehicle (someone impersonating the autopilot) is
    ignored too; before the choice nothing is accepted (counted, not reported: normal at start).  Time-stamped telemetry (``time_boot_ms``) older than or equal
    to the last accepted of its kind is a duplicate or reordered datagram and is dropped.  Every ignored message is
    counted by reason and source; :meth:`check` returns the first notice of each kind exactly once (for the event
    log).  Thread-safe (MAVSDK calls back from its own thread)."""

    def __init__(self, system_id: int = 1):
        self.system_id = int(system_id)
        self.component_id: int | None = None
        self.ignored: dict[str, int] = {}
        self.other_systems: set[int] = set()
        self._last_boot_ms: dict[str, int] = {}
        self._noticed: set[str] = set()
        self._lock = threading.Lock()

    def _ignore(self, reason: str, key: str, notice: str) -> tuple[bool, str | None]:
        self.ignored[reason] = self.ignored.get(reason, 0) + 1
        if key in self._noticed:
            return False, None
        self._noticed.add(key)
        return False, notice

    def note_system(self, sysid: int) -> str | None:
        """MAVSDK discovered a system on the link (it keeps each system's traffic apart, so messages of other
        systems never reach :meth:`check`): returns a one-time notice for a system that is not the vehicle's."""
        with self._lock:
            if sysid == self.system_id or sysid in self.other_systems:
                return None
            self.other_systems.add(int(sysid))
            return (f"autopilot: ignoring system {sysid} on the link (its traffic never reaches the vehicle state; "
                    f"the vehicle is system {self.system_id})")

    def check(self, name: str, sysid: int, compid: int, fields: dict) -> tuple[bool, str | None]:
        """(accept, notice): ``notice`` is a one-time event-log line for a new kind of ignored traffic (or the
        choice of the autopilot)."""
        with self._lock:
            src = f"{sysid}/{compid}"
            if sysid != self.system_id:
                return self._ignore("other_system", f"sys:{sysid}",
                                    f"autopilot: ignoring traffic of system {sysid} (component {compid}, first "
                                    f"{name}); the vehicle is system {self.system_id}")
            hb_ok = name == "HEARTBEAT" and is_autopilot_heartbeat(fields.get("type", 0),
                                                                   fields.get("autopilot", MAV_AUTOPILOT_INVALID))
            if self.component_id is None:
                if hb_ok:
                    self.component_id = int(compid)
                    return True, (f"autopilot: system {sysid} component {compid} chosen (HEARTBEAT type "
                                  f"{fields.get('type')}, autopilot {fields.get('autopilot')})")
                # Telemetry arriving before the autopilot's first HEARTBEAT (up to 1 s at PX4's 1 Hz) is normal at
                # start: counted, not reported (what the event log calls a problem should be one).
                self.ignored["before_autopilot"] = self.ignored.get("before_autopilot", 0) + 1
                return False, None
            if compid != self.component_id:
                return self._ignore("other_component", f"comp:{src}",
                                    f"autopilot: ignoring component {compid} of system {sysid} (first {name}"
                                    + (f", HEARTBEAT type {fields.get('type')}" if name == "HEARTBEAT" else "")
                                    + f"): vehicle state comes only from component {self.component_id}")
            if name == "HEARTBEAT" and not hb_ok:
                return self._ignore("impersonating_heartbeat", f"imp:{src}",
                                    f"autopilot: ignoring a HEARTBEAT with the autopilot's ids {src} but type "
                                    f"{fields.get('type')}, autopilot {fields.get('autopilot')}: not a vehicle")
            boot = fields.get("time_boot_ms")
            if boot is not None:
                boot = int(boot)
                last = self._last_boot_ms.get(name)
                if last is not None and last - REBOOT_JUMP_MS < boot <= last:
                    return self._ignore("stale_or_duplicate", "stale",
                                        f"autopilot: dropping duplicated or reordered telemetry ({name} "
                                        f"time_boot_ms {boot} <= {last})")
                self._last_boot_ms[name] = boot
            return True, None



def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode from HEARTBEAT.custom_mode: main mode in bits 16–23, sub mode in bits 24–31."""
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    if main == 4:
        return PX4_AUTO_SUB.get(sub, f"AUTO{sub}")
    return PX4_MAIN.get(main, "UNKNOWN")


def px4_custom_mode(name: str) -> tuple[int, int]:
    """(main, sub) PX4 mode numbers for DO_SET_MODE param2/param3."""
    for k, v in PX4_MAIN.items():
        if v == name:
            return k, 0
    for k, v in PX4_AUTO_SUB.items():
        if v == name:
            return 4, k
    raise ValueError(f"unknown PX4 mode {name!r}")


def ned_to_body_yaw(v_ned, yaw_rad: float) -> tuple[float, float, float]:
    """NED velocity → yaw-only body frame (forward, right, down): rotation by −ψ about down."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return (c * v_ned[0] + s * v_ned[1], -s * v_ned[0] + c * v_ned[1], float(v_ned[2]))


def quaternion_to_euler(q) -> tuple[float, float, float]:
    """(w, x, y, z) body→NED → roll, pitch, yaw (ZYX), radians."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class FcClock:
    """Map FC ``time_boot_ms`` to the daemon's monotonic clock.

    offset = min over messages of (t_receive − time_boot_ms/1000): the least-delayed message bounds the transport
    delay from below.  The minimum is re-learnt over a sliding set of windows so an FC reboot (time going back) or
    clock drift is followed; a boot-time jump backwards resets it."""

    def __init__(self, window_s: float = 10.0):
        self.window_s = window_s
        self._offset: float | None = None
        self._cand: float | None = None
        self._cand_since: float | None = None
        self._last_boot_s: float | None = None

    def update(self, boot_ms: int, t_recv_s: float) -> float:
        boot_s = boot_ms / 1000.0
        if self._last_boot_s is not None and boot_s + 1.0 < self._last_boot_s:
            self._offset = None
        self._last_boot_s = boot_s
        off = t_recv_s - boot_s
        if self._offset is None or off < self._offset:
            self._offset = off
        if self._cand is None or off < self._cand:
            self._cand = off
        if self._cand_since is None:
            self._cand_since = t_recv_s
        elif t_recv_s - self._cand_since > self.window_s:
            self._offset = self._cand
            self._cand, self._cand_since = None, None
        return boot_s + self._offset

    def to_monotonic(self, boot_ms: int) -> float | None:
        return None if self._offset is None else boot_ms / 1000.0 + self._offset


class RateMeter:
    """Counts messages per name to measure stream rates (Hz) over a window."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}

    def tick(self, name: str) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + 1

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)


class Autopilot(VehiclePort, Protocol):
    """What the daemon needs of an autopilot: the synchronous vehicle port (:mod:`companion.vehicle_port`: snapshot,
    setpoint, actions — used by the tick runner and the deadman from worker threads) plus the asyncio preflight
    (connect, health, stream rates, parameters).  Telemetry lands in ``vehicle`` and ``status`` mailboxes."""

    vehicle: Mailbox[VehicleState]
    status: Mailbox[FlightControllerStatus]
    vehicle_listeners: list  # callables fed every VehicleState (e.g. the vision worker's VehicleHistory.append)

    async def connect(self) -> None: ...
    async def wait_healthy(self, timeout_s: float) -> None: ...
    async def request_rates(self) -> None: ...
    async def measure_rates(self, duration_s: float) -> dict[str, float]: ...
    async def read_params(self, names: tuple[str, ...]) -> dict[str, float | None]: ...
    async def close(self) -> None: ...


# =====================================================================================================  MAVSDK


class AutopilotError(RuntimeError):
    pass


class MavsdkAutopilot:
    """PX4 through MAVSDK 4 (see the module docstring).  ``clock``: the daemon's monotonic clock."""

    def __init__(self, cfg, clock: Callable[[], float] = time.monotonic, on_event: Callable[[str], None] | None = None):
        self.cfg = cfg
        self.clock = clock
        self.vehicle: Mailbox[VehicleState] = Mailbox("vehicle")
        self.status: Mailbox[FlightControllerStatus] = Mailbox("fc_status")
        self.vehicle_listeners: list[Callable[[VehicleState], None]] = []
        self.rates = RateMeter()
        self.fc_clock = FcClock()
        self._on_event = on_event or (lambda _m: None)
        self._mavsdk = None
        self._system = None
        self._direct = None
        self._direct_async = None
        self._offboard = None
        self._param = None
        self._subs: list = []
        self.target_system = 1
        self.target_component = 1
        self._lock = threading.Lock()
        self._armed = False
        self._mode = "UNKNOWN"
        self._landed_state = 0
        self._battery = float("nan")
        self._thrust = float("nan")
        self._att_q = (1.0, 0.0, 0.0, 0.0)
        self._yaw_rate = 0.0
        self._last_vel: tuple[float, np.ndarray] | None = None
        self._acc = np.zeros(3)
        self._boot_ms: int | None = None
        self._heartbeat_t: float | None = None
        self._send_lock = threading.Lock()
        self.source_filter = SourceFilter()
        self.rc_present: bool | None = None  # SYS_STATUS: RC receiver present and healthy (None before the first)

    # ------------------------------------------------------------------ connection
    async def connect(self) -> None:
        from mavsdk.asyncio import Configuration, Mavsdk
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.component_type import ComponentType

        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(config)
        await self._mavsdk.add_any_connection(self.cfg.connection_url)
        system = await self._mavsdk.first_autopilot(timeout_s=self.cfg.connect_timeout_s)
        if system is None:
            raise AutopilotError(f"no autopilot on {self.cfg.connection_url} within {self.cfg.connect_timeout_s:g} s")
        self._system = system
        self.target_system = await system.get_system_id()
        self.source_filter.system_id = self.target_system
        self._direct_async = MavlinkDirectAsync(system)
        self._direct = self._direct_async._plugin  # the synchronous plugin: callbacks and thread-safe sends
        self._offboard = OffboardAsync(system)
        self._param = ParamAsync(system)
        for name in ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "EXTENDED_SYS_STATE", "SYS_STATUS",
                     "BATTERY_STATUS", "VFR_HUD"):
            self._subs.append(self._direct.subscribe_message(name, self._on_message))
        raw = self._mavsdk._mavsdk  # the synchronous binding: its callback runs on MAVSDK's user-callback thread
        self._new_system_sub = raw.subscribe_on_new_system(lambda _ud=None: self._on_new_system())
        self._on_new_system()
        self._on_event(f"autopilot: connected to system {self.target_system} on {self.cfg.connection_url}")

    async def wait_healthy(self, timeout_s: float) -> None:
        """Wait until HEARTBEAT, local position and attitude all arrive (the estimator is up)."""
        t_end = self.clock() + timeout_s
        while self.clock() < t_end:
            if self.status.get() is not None and self.vehicle.get() is not None:
                return
            await asyncio.sleep(0.1)
        missing = [n for n, box in (("HEARTBEAT", self.status), ("LOCAL_POSITION_NED", self.vehicle)) if box.get() is None]
        raise AutopilotError(f"vehicle not healthy within {timeout_s:g} s: no {', '.join(missing)}")

    async def request_rates(self) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for the telemetry the daemon needs.  Not HEARTBEAT: PX4 sends it at a fixed
        1 Hz and refuses other rates; mode changes are seen at once through the mode in every HEARTBEAT."""
        for name, rate in (("LOCAL_POSITION_NED", self.cfg.position_rate_hz),
                           ("ATTITUDE_QUATERNION", self.cfg.attitude_rate_hz),
                           ("EXTENDED_SYS_STATE", self.cfg.landed_state_rate_hz),
                           ("SYS_STATUS", self.cfg.battery_rate_hz)):
            ok = await self._command(MAV_CMD_SET_MESSAGE_INTERVAL, MSG_ID[name], 1e6 / rate)
            if not ok:
                self._on_event(f"autopilot: SET_MESSAGE_INTERVAL {name} {rate:g} Hz not accepted")

    async def measure_rates(self, duration_s: float) -> dict[str, float]:
        a = self.rates.snapshot()
        await asyncio.sleep(duration_s)
        b = self.rates.snapshot()
        per = {k: (b.get(k, 0) - a.get(k, 0)) / duration_s for k in set(a) | set(b)}
        return {"position": per.get("LOCAL_POSITION_NED", 0.0), "attitude": per.get("ATTITUDE_QUATERNION", 0.0),
                "landed_state": per.get("EXTENDED_SYS_STATE", 0.0), "heartbeat": per.get("HEARTBEAT", 0.0)}

    async def read_params(self, names: tuple[str, ...] = AUDIT_PARAMS) -> dict[str, float | None]:
        out: dict[str, float | None] = {}
        for n in names:
            value = None
            for getter in (self._param.get_param_int, self._param.get_param_float):
                try:
                    value = float(await asyncio.wait_for(getter(n), self.cfg.command_timeout_s))
                    break
                except Exception:
                    continue
            out[n] = value
        return out

    # ------------------------------------------------------------------ telemetry callbacks (MAVSDK thread)
    def _on_new_system(self) -> None:
        try:
            ids = [int(s.get_system_id()) for s in self._mavsdk._mavsdk.get_systems()]
        except Exception:
            return
        for sid in ids:
            notice = self.source_filter.note_system(sid)
            if notice:
                self._on_event(notice)

    def _on_message(self, msg, _user_data=None) -> None:
        try:
            f = json.loads(msg.fields_json)
        except ValueError:
            self.source_filter.ignored["undecodable"] = self.source_filter.ignored.get("undecodable", 0) + 1
            return
        name = msg.message_name
        accept, notice = self.source_filter.check(name, int(msg.system_id), int(msg.component_id), f)
        if notice:
            self._on_event(notice)
        if not accept:
            return
        if self.source_filter.component_id is not None:
            self.target_component = self.source_filter.component_id
        now = self.clock()
        self.rates.tick(name)
        boot_ms = f.get("time_boot_ms")
        t_meas = self.fc_clock.update(int(boot_ms), now) if boot_ms is not None else now
        if boot_ms is not None:
            self._boot_ms = int(boot_ms)
        with self._lock:
            if name == "HEARTBEAT":
                self._armed = bool(int(f.get("base_mode", 0)) & 128)
                self._mode = px4_mode_name(int(f.get("custom_mode", 0)))
                self._heartbeat_t = now
            elif name == "EXTENDED_SYS_STATE":
                self._landed_state = int(f.get("landed_state", 0))
            elif name == "SYS_STATUS":
                rem = int(f.get("battery_remaining", -1))
                if rem >= 0:
                    self._battery = rem / 100.0
                rc = MAV_SYS_STATUS_SENSOR_RC_RECEIVER
                self.rc_present = bool(int(f.get("onboard_control_sensors_present", 0)) & rc
                                       and int(f.get("onboard_control_sensors_health", 0)) & rc)
            elif name == "BATTERY_STATUS":
                rem = int(f.get("battery_remaining", -1))
                if rem >= 0:
                    self._battery = rem / 100.0
            elif name == "VFR_HUD":
                thr = f.get("throttle")
                if thr is not None:
                    self._thrust = max(0.0, min(1.0, float(thr) / 100.0))
            elif name == "ATTITUDE_QUATERNION":
                self._att_q = (float(f["q1"]), float(f["q2"]), float(f["q3"]), float(f["q4"]))
                self._yaw_rate = float(f.get("yawspeed", 0.0))
            elif name == "LOCAL_POSITION_NED":
                vel = np.array([float(f["vx"]), float(f["vy"]), float(f["vz"])])
                if self._last_vel is not None and t_meas > self._last_vel[0]:
                    dt = t_meas - self._last_vel[0]
                    raw = (vel - self._last_vel[1]) / dt
                    k = min(1.0, dt / 0.1)  # 0.1 s low-pass on the differentiated velocity
                    self._acc = self._acc + k * (raw - self._acc)
                self._last_vel = (t_meas, vel)
                state = VehicleState(t_meas, (float(f["x"]), float(f["y"]), float(f["z"])),
                                     tuple(float(c) for c in vel), tuple(float(c) for c in self._acc),
                                     self._att_q, self._yaw_rate, self._boot_ms)
                self.vehicle.put(state, t_meas)
            if name == "LOCAL_POSITION_NED":
                for listener in self.vehicle_listeners:
                    listener(state)
            if name in ("HEARTBEAT", "EXTENDED_SYS_STATE", "SYS_STATUS", "BATTERY_STATUS", "VFR_HUD"):
                self.status.put(FlightControllerStatus(now, self._armed, self._mode, self._landed_state, self._battery,
                                                       True, self._thrust, self._boot_ms), now)

    # ------------------------------------------------------------------ commands
    def _command_msg(self, command: int, *params: float):
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        p = list(params) + [0.0] * (7 - len(params))
        fields = {"target_system": self.target_system, "target_component": self.target_component,
                  "command": command, "confirmation": 0}
        fields.update({f"param{i + 1}": float(v) for i, v in enumerate(p)})
        return MavlinkMessage("COMMAND_LONG", 0, 0, self.target_system, self.target_component, json.dumps(fields))

    async def _command(self, command: int, *params: float) -> bool:
        try:
            ack = await asyncio.wait_for(self._direct_async.send_command(self._command_msg(command, *params)),
                                         self.cfg.command_timeout_s)
        except Exception as exc:
            self._on_event(f"autopilot: command {command} failed: {exc!r}")
            return False
        try:
            result = int(json.loads(ack.fields_json).get("result", -1))
        except (ValueError, AttributeError):
            return False
        return result == MAV_RESULT_ACCEPTED

    def _command_blocking(self, command: int, *params: float) -> tuple[bool, str]:
        """COMMAND_LONG and wait for its COMMAND_ACK on the calling thread: (accepted, MAV_RESULT or error)."""
        try:
            ack = self._direct.send_command(self._command_msg(command, *params))
            result = int(json.loads(ack.fields_json).get("result", -1))
        except Exception as exc:
            self._on_event(f"autopilot: command {command} failed: {exc!r}")
            return False, repr(exc)
        return result == MAV_RESULT_ACCEPTED, f"MAV_RESULT {result}"

    @staticmethod
    def _action_command(action: Action, force: bool) -> tuple[int, tuple[float, ...]]:
        """The COMMAND_LONG (command, params) of an action."""
        if action is Action.ARM:
            return MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)
        if action is Action.DISARM:
            return MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_DISARM_MAGIC if force else 0.0)
        main, sub = px4_custom_mode("OFFBOARD" if action is Action.START_OFFBOARD else "HOLD")
        return MAV_CMD_DO_SET_MODE, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    # ------------------------------------------------------------------ the vehicle port (companion.vehicle_port)
    def snapshot(self) -> VehicleSnapshot:
        v, s = self.vehicle.get(), self.status.get()
        return VehicleSnapshot(v.value if v else None, s.value if s else None)

    def apply_setpoint(self, sp: Setpoint) -> None:
        self.send_setpoint_threadsafe(sp)

    def perform(self, action: Action, force: bool = False) -> ActionResult:
        """Blocks until PX4's COMMAND_ACK (or MAVSDK's timeout): call it off the event loop."""
        action = Action(action)
        if action is Action.HAND_BACK and self.cfg.setpoint_method == "body_ned" and self._offboard is not None:
            try:
                self._offboard._plugin.stop()  # MAVSDK stops re-sending its body-frame setpoint
            except Exception as exc:
                self._on_event(f"autopilot: offboard stop failed: {exc!r}")
        ok, detail = self._command_blocking(*self._cmd(action, force))
        return ActionResult(action, ok, detail)

    # ------------------------------------------------------------------ asyncio façade (preflight, shutdown)
    async def arm(self) -> bool:
        return await self._command(*self._cmd(Action.ARM))

    async def disarm(self, force: bool = False) -> bool:
        return await self._command(*self._cmd(Action.DISARM, force))

    async def start_offboard(self) -> bool:
        return await self._command(*self._cmd(Action.START_OFFBOARD))

    async def hold(self) -> bool:
        """Offboard stop into PX4 Hold (AUTO.LOITER)."""
        if self.cfg.setpoint_method == "body_ned" and self._offboard is not None:
            try:
                await asyncio.wait_for(self._offboard.stop(), self.cfg.command_timeout_s)
            except Exception:
                pass
        return await self._command(*self._cmd(Action.HAND_BACK))

    def _cmd(self, action: Action, force: bool = False) -> tuple[float, ...]:
        command, params = self._action_command(action, force)
        return (command, *params)


    # ------------------------------------------------------------------ setpoints
    def _setpoint_msg(self, sp: Setpoint):
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        boot = self._boot_ms or 0
        fields = {"time_boot_ms": int(boot), "target_system": self.target_system,
                  "target_component": self.target_component, "coordinate_frame": MAV_FRAME_LOCAL_NED,
                  "type_mask": TYPE_MASK_VELOCITY_YAW_RATE, "x": 0.0, "y": 0.0, "z": 0.0,
                  "vx": sp.velocity_ned_m_s[0], "vy": sp.velocity_ned_m_s[1], "vz": sp.velocity_ned_m_s[2],
                  "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": sp.yaw_rate_rad_s}
        return MavlinkMessage("SET_POSITION_TARGET_LOCAL_NED", 0, 0, self.target_system, self.target_component,
                              json.dumps(fields))

    def send_setpoint_threadsafe(self, sp: Setpoint) -> None:
        if not sp.is_finite():
            raise ValueError("refusing to send a non-finite setpoint")
        if self.cfg.setpoint_method == "body_ned":
            self._send_body_blocking(sp)
            return
        with self._send_lock:
            self._direct.send_message(self._setpoint_msg(sp))

    def _send_body_blocking(self, sp: Setpoint) -> None:
        from mavsdk.plugins.offboard import VelocityBodyYawspeed

        v = self.vehicle.get()
        yaw = v.value.yaw_rad if v is not None else 0.0
        f, r, d = ned_to_body_yaw(sp.velocity_ned_m_s, yaw)
        with self._send_lock:
            self._offboard._plugin.set_velocity_body(VelocityBodyYawspeed(f, r, d, math.degrees(sp.yaw_rate_rad_s)))

    async def send_setpoint(self, sp: Setpoint) -> None:
        # The C call only enqueues a UDP datagram (well under a millisecond): called inline, no executor hop.
        self.send_setpoint_threadsafe(sp)

    async def close(self) -> None:
        for h in self._subs:
            try:
                self._direct.unsubscribe_message(h)
            except Exception:
                pass
        self._subs.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None


# =====================================================================================================  fake


#: EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE).
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
#: PX4 COM_OBL_RC_ACT (offboard loss with RC) → the mode PX4 switches to.
#: The mode each failsafe action of :func:`companion.safety.predict_failsafes` leaves PX4 in (None: disarmed).
FAILSAFE_ACTION_MODE = {"Position": "POSCTL", "Altitude": "ALTCTL", "Stabilized": "STABILIZED", "Hold": "HOLD",
                        "Return": "RTL", "Land": "LAND", "Terminate": None, "Disarm": None}


@dataclass
class FakeParams:
    """PX4's defaults (SITL's COM_RC_IN_MODE 1) except offboard loss → Hold, as a vehicle set up for sea."""

    COM_OF_LOSS_T: float = 1.0
    COM_OBL_RC_ACT: float = 5.0
    COM_RC_OVERRIDE: float = 3.0
    NAV_RCL_ACT: float = 2.0
    NAV_DLL_ACT: float = 0.0
    COM_RCL_EXCEPT: float = 0.0
    COM_DLL_EXCEPT: float = 0.0
    COM_RC_IN_MODE: float = 1.0
    COM_FAIL_ACT_T: float = 5.0
    COM_DL_LOSS_T: float = 10.0
    COM_RC_LOSS_T: float = 0.5


@dataclass
class FakeAutopilot:
    """In-process PX4-like vehicle for tests (lockstep: call :meth:`step`; or async: :meth:`run_realtime`).

    Velocity tracking: v̇ = (v_sp − v)/tau_s in OFFBOARD, v → 0 in HOLD/POSCTL; the vehicle cannot go below
    ``deck_z_fn(t)`` − gear_height_m (NED z of the deck, minus the gear); ``landed_state`` 1 when resting on it.
    OFFBOARD is accepted while armed with a setpoint younger than COM_OF_LOSS_T (PX4's offboard signal, as in
    ``sitl.vehicle``); in OFFBOARD a setpoint gap longer than COM_OF_LOSS_T takes the action PX4's failsafe chain
    resolves (:func:`companion.safety.predict_failsafes` with ``rc_present``: COM_OBL_RC_ACT, falling through to
    NAV_RCL_ACT without RC; "stale" keeps OFFBOARD on the last setpoint).  :meth:`pilot_takeover` switches to POSCTL.
    """

    t_s: float = 0.0
    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    armed: bool = False
    mode: str = "POSCTL"
    tau_s: float = 0.25
    battery_fraction: float = 1.0
    battery_drain_per_s: float = 0.0
    params: FakeParams = field(default_factory=FakeParams)
    deck_z_fn: Callable[[float], float] = lambda t: 0.0
    rates_hz: dict = field(default_factory=lambda: {"position": 50.0, "attitude": 50.0, "landed_state": 10.0})
    refuse_arm: bool = False
    sent: list = field(default_factory=list)
    commands: list = field(default_factory=list)
    boot_ms_offset: int = 12345
    gear_height_m: float = 0.15
    rc_present: bool | None = False

    def __post_init__(self) -> None:
        self.vehicle: Mailbox[VehicleState] = Mailbox("vehicle")
        self.status: Mailbox[FlightControllerStatus] = Mailbox("fc_status")
        self.vehicle_listeners: list[Callable[[VehicleState], None]] = []
        self._sp: Setpoint | None = None
        self._offboard_lost = False
        self._lock = threading.Lock()
        self.publish()

    # ---- vehicle physics
    @property
    def landed_state(self) -> int:
        on_deck = self.position_ned_m[2] >= self.deck_z_fn(self.t_s) - self.gear_height_m - 1e-3
        if on_deck and abs(self.velocity_ned_m_s[2]) < 0.3:
            return MAV_LANDED_STATE_ON_GROUND
        return MAV_LANDED_STATE_IN_AIR if self.armed else MAV_LANDED_STATE_ON_GROUND

    def step(self, dt_s: float) -> None:
        with self._lock:
            self.t_s += dt_s
            self.battery_fraction = max(0.0, self.battery_fraction - self.battery_drain_per_s * dt_s)
            if self.mode == "OFFBOARD" and self._sp is not None and self.t_s - self._sp.t_s > self.params.COM_OF_LOSS_T \
                    and not self._offboard_lost:
                self._offboard_lost = True
                self._offboard_loss_action()
            if self.mode == "OFFBOARD" and self._sp is not None:
                target = np.asarray(self._sp.velocity_ned_m_s, dtype=float)
                yaw_rate = self._sp.yaw_rate_rad_s
            elif self.mode == "LAND":
                target, yaw_rate = np.array([0.0, 0.0, 0.7]), 0.0
            else:
                target, yaw_rate = np.zeros(3), 0.0
            if not self.armed:
                target, yaw_rate = np.array([0.0, 0.0, 2.0]), 0.0
            k = min(1.0, dt_s / self.tau_s)
            self.velocity_ned_m_s = self.velocity_ned_m_s + k * (target - self.velocity_ned_m_s)
            self.yaw_rate_rad_s += k * (yaw_rate - self.yaw_rate_rad_s)
            self.yaw_rad = math.remainder(self.yaw_rad + self.yaw_rate_rad_s * dt_s, 2 * math.pi)
            self.position_ned_m = self.position_ned_m + self.velocity_ned_m_s * dt_s
            deck = self.deck_z_fn(self.t_s) - self.gear_height_m
            if self.position_ned_m[2] > deck:
                self.position_ned_m[2] = deck
                self.velocity_ned_m_s = np.array([0.0, 0.0, 0.0])
        self.publish()

    def _offboard_loss_action(self) -> None:
        """PX4's action on offboard loss for these parameters (caller holds the lock)."""
        from companion.safety import predict_failsafes

        p = {k: float(v) for k, v in vars(self.params).items()}
        action = next(f.action for f in predict_failsafes(p, bool(self.rc_present)) if f.trigger == "offboard")
        if action == "stale":
            return                                   # no failsafe: OFFBOARD on the last setpoint
        mode = FAILSAFE_ACTION_MODE.get(action, "HOLD")
        if mode is None:
            self.armed = False
        else:
            self.mode = mode

    def publish(self) -> None:
        q = (math.cos(self.yaw_rad / 2), 0.0, 0.0, math.sin(self.yaw_rad / 2))
        boot = int(self.t_s * 1000) + self.boot_ms_offset
        state = VehicleState(self.t_s, tuple(float(c) for c in self.position_ned_m),
                             tuple(float(c) for c in self.velocity_ned_m_s), (0.0, 0.0, 0.0), q,
                             self.yaw_rate_rad_s, boot)
        self.vehicle.put(state, self.t_s)
        for listener in self.vehicle_listeners:
            listener(state)
        self.status.put(FlightControllerStatus(self.t_s, self.armed, self.mode, self.landed_state,
                                               self.battery_fraction, True, float("nan"), boot), self.t_s)

    def pilot_takeover(self, mode: str = "POSCTL") -> None:
        with self._lock:
            self.mode = mode
        self.publish()

    # ---- the vehicle port (companion.vehicle_port), synchronous
    def snapshot(self) -> VehicleSnapshot:
        v, s = self.vehicle.get(), self.status.get()
        return VehicleSnapshot(v.value if v else None, s.value if s else None)

    def apply_setpoint(self, sp: Setpoint) -> None:
        if not sp.is_finite():
            raise ValueError("non-finite setpoint reached the autopilot")
        with self._lock:
            self._sp = replace(sp, t_s=self.t_s)
            self._offboard_lost = False
            self.sent.append(self._sp)

    def perform(self, action: Action, force: bool = False) -> ActionResult:
        action = Action(action)
        with self._lock:
            self.commands.append((self.t_s, action))
            detail = ""
            if action is Action.ARM:
                ok = not self.refuse_arm
                if ok:
                    self.armed = True
                else:
                    detail = "arming refused"
            elif action is Action.DISARM:
                ok = bool(force or self.landed_state == 1)
                if ok:
                    self.armed = False
                else:
                    detail = "disarm refused: in air"
            elif action is Action.START_OFFBOARD:
                streamed = self._sp is not None and self.t_s - self._sp.t_s <= self.params.COM_OF_LOSS_T
                ok = bool(self.armed and streamed)
                if ok:
                    self.mode = "OFFBOARD"
                else:
                    detail = "offboard refused: " + ("not armed" if not self.armed else "no setpoint stream")
            else:  # HAND_BACK
                self.mode = "HOLD"
                ok = True
        self.publish()
        return ActionResult(action, ok, detail)

    # ---- the port, async forms (the orchestrator)
    async def connect(self) -> None:
        return None

    async def wait_healthy(self, timeout_s: float) -> None:
        return None

    async def request_rates(self) -> None:
        return None

    async def measure_rates(self, duration_s: float) -> dict[str, float]:
        return dict(self.rates_hz)

    async def read_params(self, names: tuple[str, ...] = AUDIT_PARAMS) -> dict[str, float | None]:
        return {n: getattr(self.params, n, None) for n in names}

    def send_setpoint_threadsafe(self, sp: Setpoint) -> None:
        self.apply_setpoint(sp)

    def hold_threadsafe(self) -> None:
        self.perform(Action.HAND_BACK)

    async def close(self) -> None:
        return None

    async def run_realtime(self, clock: Callable[[], float] = time.monotonic, dt_s: float = 0.01) -> None:
        """Advance in real time (for orchestrator tests); ``t_s`` follows ``clock``."""
        with self._lock:
            self.t_s = clock()
        while True:
            await asyncio.sleep(dt_s)
            self.step(clock() - self.t_s)
