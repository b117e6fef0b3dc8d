"""The PX4-like MAVLink endpoint of the SITL stub (pymavlink, MAVLink 2, UDP).

Serves a :class:`sitl.world.World` to a companion computer (MAVSDK 4) and a ground station (MAVProxy/QGC)
the way PX4 SITL does: system 1, component 1 (MAV_COMP_ID_AUTOPILOT1), HEARTBEAT type QUADROTOR / autopilot
PX4 with PX4 custom modes, AUTOPILOT_VERSION (MAVLINK2, COMMAND_INT, PARAM_ENCODE_BYTEWISE,
SET_POSITION_TARGET_LOCAL_NED, MISSION_INT, FLIGHT_TERMINATION capabilities; attitude setpoints are not
simulated and not advertised), COMMAND_LONG / COMMAND_INT →
COMMAND_ACK, SET_MESSAGE_INTERVAL (511), REQUEST_MESSAGE (512), SET_POSITION_TARGET_LOCAL_NED, SET_MODE,
the parameter protocol (bytewise INT32 encoding like PX4), TIMESYNC, an empty mission, STATUSTEXT, and
telemetry streams at PX4-like rates (``ONBOARD_RATES_HZ`` on the companion link, ``NORMAL_RATES_HZ`` on the
GCS link).  Requests for messages the stub does not have (component metadata, protocol version, …) are
answered with MAV_RESULT_UNSUPPORTED so that MAVSDK does not wait for them.

Links: ``udpout://HOST:PORT`` sends to HOST:PORT from an OS-chosen local port (PX4's default: companion →
127.0.0.1:14540, GCS → 127.0.0.1:14550) and replies to whoever talks to it; ``udpin://HOST:PORT`` listens
(port 0 = OS-chosen, see ``local_port``) and sends to the last peer heard.  Impairments from the world (link
loss, packet loss, latency events and the scenario's link section) apply to both directions.

All scheduling is on the simulation clock of the world (seconds); ``time_boot_ms`` = simulation time.
This module is part of the SITL stub: it must never import ``companion``.
"""

from __future__ import annotations

import heapq
import math
import socket
import struct
from urllib.parse import urlparse

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl.physics import rotation_matrix
from sitl.vehicle import DEFAULT_PARAMS, INT32, MODES

SYS_ID = 1
COMP_ID = 1

# Telemetry rates (Hz) — PX4 "onboard" mode on the companion link, "normal" mode on the GCS link.
ONBOARD_RATES_HZ = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 5.0, "EXTENDED_SYS_STATE": 1.0, "ATTITUDE": 50.0, "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0, "GLOBAL_POSITION_INT": 50.0, "GPS_RAW_INT": 5.0,
    "BATTERY_STATUS": 0.5, "HOME_POSITION": 0.5, "VFR_HUD": 10.0, "ALTITUDE": 10.0,
}
# PX4 SITL's GCS link as measured (PX4 main): LOCAL_POSITION_NED and ATTITUDE at 50 Hz.
NORMAL_RATES_HZ = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0, "ATTITUDE": 50.0, "ATTITUDE_QUATERNION": 10.0,
    "LOCAL_POSITION_NED": 50.0, "GLOBAL_POSITION_INT": 5.0, "GPS_RAW_INT": 1.0, "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5, "VFR_HUD": 4.0, "ALTITUDE": 1.0,
}
MSG_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in
           list(ONBOARD_RATES_HZ) + ["AUTOPILOT_VERSION", "TIMESYNC", "STATUSTEXT"]}
ID_TO_NAME = {v: k for k, v in MSG_IDS.items()}

CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION)

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK)


def parse_udp_url(url: str) -> tuple[str, str, int]:
    """('udpin'|'udpout', host, port) from ``udpin://HOST:PORT`` / ``udpout://HOST:PORT`` (``udp://`` = udpin).
    Raises ValueError for anything else."""
    u = urlparse(url)
    scheme = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout"}.get(u.scheme)
    if scheme is None or u.port is None:
        raise ValueError(f"bad MAVLink URL {url!r}: expected udpin://HOST:PORT or udpout://HOST:PORT")
    return scheme, u.hostname or "0.0.0.0", int(u.port)


def encode_param_value(value: float, ptype: int) -> float:
    """PX4's bytewise encoding: an INT32 parameter travels as the float with the same four bytes."""
    if ptype == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_value(wire: float, ptype: int) -> float:
    if ptype == INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class UdpLink:
    """One MAVLink UDP link with its own sequence numbers, parser, stream intervals and impairments."""

    def __init__(self, url: str, name: str, rates_hz: dict[str, float], rng, src_system: int = None,
                 src_component: int = None):
        self.url = url
        self.name = name
        self.mode, host, port = parse_udp_url(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if self.mode == "udpin":
            self.sock.bind((host, port))
            self.remote: tuple[str, int] | None = None
        else:
            self.sock.bind(("127.0.0.1" if host in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
            self.remote = (host, port)
        self.sock.setblocking(False)
        self.local_port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=SYS_ID if src_system is None else src_system,
                                   srcComponent=COMP_ID if src_component is None else src_component)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.default_rates = dict(rates_hz)
        self.intervals_s = {k: 1.0 / v for k, v in rates_hz.items() if v > 0}
        self.next_due: dict[str, float] = {}
        self.rng = rng
        self.down = False
        self.loss = 0.0
        self.latency_s = 0.0
        # Fault injection (world events ``duplicate`` / ``reorder`` / ``fuzz``, set by Px4Endpoint.poll): the
        # probability that a packet sent is sent twice, held back behind the next one, or has one byte flipped.
        self.duplicate = self.reorder = self.corrupt = 0.0
        self._held: bytes | None = None
        self.duplicated = self.reordered = self.corrupted = 0
        self._delayed: list[tuple[float, int, str, bytes, tuple | None]] = []
        self._seq = 0
        self.sent = self.received = self.dropped = 0
        self.peer_heartbeat_t: float | None = None

    def fileno(self) -> int:
        return self.sock.fileno()

    def set_interval(self, name: str, interval_us: float) -> None:
        if interval_us < 0:
            self.intervals_s.pop(name, None)
        elif interval_us == 0:
            r = self.default_rates.get(name, ONBOARD_RATES_HZ.get(name, 0.0))
            if r > 0:
                self.intervals_s[name] = 1.0 / r
            else:
                self.intervals_s.pop(name, None)
        else:
            self.intervals_s[name] = max(interval_us * 1e-6, 0.002)
        self.next_due.pop(name, None)

    def _drop(self) -> bool:
        if self.down:
            return True
        return self.loss > 0 and float(self.rng.random()) < self.loss

    def send(self, msg, t_s: float) -> None:
        buf = msg.pack(self.mav)
        if self._drop():
            self.dropped += 1
            return
        if self.latency_s > 0:
            self._seq += 1
            heapq.heappush(self._delayed, (t_s + self.latency_s, self._seq, "tx", buf, None))
        else:
            self._sendto(buf)

    def send_raw(self, buf: bytes, t_s: float) -> None:
        """Send an already packed frame (forwarding another component's message), impairments applied."""
        if self._drop():
            self.dropped += 1
            return
        if self.latency_s > 0:
            self._seq += 1
            heapq.heappush(self._delayed, (t_s + self.latency_s, self._seq, "tx", bytes(buf), None))
        else:
            self._sendto(bytes(buf))

    def _sendto(self, buf: bytes) -> None:
        if self.remote is None:
            return
        if self.corrupt > 0 and float(self.rng.random()) < self.corrupt and len(buf) > 1:
            i = int(self.rng.integers(0, len(buf)))
            buf = buf[:i] + bytes([buf[i] ^ 0xFF]) + buf[i + 1:]
            self.corrupted += 1
        if self._held is None and self.reorder > 0 and float(self.rng.random()) < self.reorder:
            self._held = buf      # sent right after the next packet
            self.reordered += 1
            return
        self._wire(buf)
        if self.duplicate > 0 and float(self.rng.random()) < self.duplicate:
            self._wire(buf)
            self.duplicated += 1
        if self._held is not None:
            held, self._held = self._held, None
            self._wire(held)

    def send_junk(self, buf: bytes) -> None:
        """A datagram as is (fuzzing: malformed bytes), no impairment."""
        self._wire(buf)

    def _wire(self, buf: bytes) -> None:
        if self.remote is None:
            return
        try:
            self.sock.sendto(buf, self.remote)
            self.sent += 1
        except OSError:
            self.dropped += 1

    def receive(self, t_s: float) -> list:
        """Read every waiting datagram; returns the messages due now (latency applied)."""
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if self._drop():
                self.dropped += 1
                continue
            if self.mode == "udpin" or self.remote is None:
                self.remote = addr
            if self.latency_s > 0:
                self._seq += 1
                heapq.heappush(self._delayed, (t_s + self.latency_s, self._seq, "rx", data, addr))
            else:
                out.extend(self._parse(data))
        while self._delayed and self._delayed[0][0] <= t_s:
            _, _, kind, data, _addr = heapq.heappop(self._delayed)
            if kind == "tx":
                self._sendto(data)
            else:
                out.extend(self._parse(data))
        return out

    def _parse(self, data: bytes) -> list:
        try:
            msgs = self.parser.parse_buffer(data) or []
        except mavlink.MAVError:
            return []
        self.received += len(msgs)
        return msgs

    def next_wakeup(self) -> float | None:
        return self._delayed[0][0] if self._delayed else None

    def close(self) -> None:
        self.sock.close()


class Px4Endpoint:
    """PX4-like MAVLink server of a world over one or more UDP links (see the module docstring)."""

    def __init__(self, world, companion_url: str = "udpout://127.0.0.1:14540",
                 gcs_url: str | None = "udpout://127.0.0.1:14550", forward: bool = True):
        self.world = world
        self.forward = forward
        self.forwarded = 0
        rng = world.link_rng()
        self.links = [UdpLink(companion_url, "companion", ONBOARD_RATES_HZ, rng)]
        if gcs_url:
            self.links.append(UdpLink(gcs_url, "gcs", NORMAL_RATES_HZ, rng))
        self.param_names = sorted(DEFAULT_PARAMS)
        self.unsupported_requests: set[int] = set()
        self.unhandled_messages: dict[str, int] = {}
        self.commands_seen: list[tuple[float, int, int]] = []   # (t, command, result)
        # Fault injection: another vehicle on the companion link (system 2), malformed datagrams.
        self.foreign_mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        self._foreign_due = 0.0
        self.foreign_sent = self.junk_sent = 0

    @property
    def companion(self) -> UdpLink:
        return self.links[0]

    def close(self) -> None:
        for link in self.links:
            link.close()

    # --------------------------------------------------------------------------------------------- main poll
    def poll(self) -> float:
        """Receive and handle messages, send due telemetry and status texts.  Returns the next simulation time
        at which something is due (for the caller's select timeout)."""
        w = self.world
        t = w.t_s
        down, loss, lat = w.link_impairment()
        faults = w.link_faults()
        for link in self.links:
            link.down, link.loss, link.latency_s = down, loss, lat
            link.duplicate, link.reorder, link.corrupt = faults["duplicate"], faults["reorder"], faults["fuzz"]
            for msg in link.receive(t):
                self.handle(link, msg)
        if faults["fuzz"] > 0 and not down:
            self._fuzz(faults["fuzz"])
        if faults["foreign_system"] > 0 and not down and t >= self._foreign_due:
            self._foreign(t)
            self._foreign_due = t + 0.1
        msgs = w.autopilot.messages
        if msgs:
            for sev, text in msgs:
                for link in self.links:
                    link.send(link.mav.statustext_encode(sev, text.encode()[:50]), t)
            msgs.clear()
        nxt = t + 0.05
        for link in self.links:
            for name, interval in list(link.intervals_s.items()):
                due = link.next_due.get(name)
                if due is None or t >= due - 1e-6:
                    msg = self.build(link, name)
                    if msg is not None:
                        link.send(msg, t)
                    due = (due + interval) if due is not None and t - due < interval else t + interval
                    link.next_due[name] = due
                nxt = min(nxt, due)
            wake = link.next_wakeup()
            if wake is not None:
                nxt = min(nxt, wake)
        return nxt

    # --------------------------------------------------------------------------------------------- telemetry
    def build(self, link: UdpLink, name: str):
        w = self.world
        m = link.mav
        v = w.vehicle_state
        ap = w.autopilot
        tb = int(w.t_s * 1000) & 0xFFFFFFFF
        tu = int(w.t_s * 1e6)
        if name == "HEARTBEAT":
            return m.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, ap.base_mode(),
                                      ap.custom_mode(), ap.system_status())
        if name == "SYS_STATUS":
            sensors = SENSORS | (mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER if ap.rc_available else 0)
            health = sensors if v.battery_remaining >= ap.p("BAT_CRIT_THR") else sensors & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
            return m.sys_status_encode(sensors, sensors, health, 150, int(v.battery_voltage_v * 1000),
                                       int(v.battery_current_a * 100), int(round(v.battery_remaining * 100)),
                                       0, 0, 0, 0, 0, 0)
        if name == "EXTENDED_SYS_STATE":
            return m.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, ap.landed_state)
        if name == "ATTITUDE":
            p, q, r = v.body_rates_rad_s
            return m.attitude_encode(tb, v.roll_rad, v.pitch_rad, v.yaw_rad, p, q, r)
        if name == "ATTITUDE_QUATERNION":
            p, q, r = v.body_rates_rad_s
            return m.attitude_quaternion_encode(tb, *v.quaternion, p, q, r)
        if name == "LOCAL_POSITION_NED":
            return m.local_position_ned_encode(tb, *v.position_ned_m, *v.velocity_ned_m_s)
        if name == "ODOMETRY":
            R = rotation_matrix(v.roll_rad, v.pitch_rad, v.yaw_rad)
            vb = R.T @ v.velocity_ned_m_s
            nan21 = [float("nan")] + [0.0] * 20
            return m.odometry_encode(tu, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                     *v.position_ned_m, list(v.quaternion), float(vb[0]), float(vb[1]), float(vb[2]),
                                     *v.body_rates_rad_s, nan21, nan21, 0, mavlink.MAV_ESTIMATOR_TYPE_NAIVE, 100)
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = w.ned_to_geodetic(v.position_ned_m)
            rel = ap.home_ned_m[2] - v.position_ned_m[2]
            hdg = int(math.degrees(v.yaw_rad) % 360.0 * 100)
            vx, vy, vz = (int(round(c * 100)) for c in v.velocity_ned_m_s)
            return m.global_position_int_encode(tb, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                                int(rel * 1000), vx, vy, vz, hdg)
        if name == "GPS_RAW_INT":
            lat, lon, alt = w.ned_to_geodetic(v.position_ned_m)
            gs = math.hypot(v.velocity_ned_m_s[0], v.velocity_ned_m_s[1])
            cog = int(math.degrees(math.atan2(v.velocity_ned_m_s[1], v.velocity_ned_m_s[0])) % 360 * 100)
            return m.gps_raw_int_encode(tu, 3, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 80, 120,
                                        int(gs * 100), cog, 14)
        if name == "BATTERY_STATUS":
            cells = w.scenario.vehicle.battery_cells
            cell_mv = int(v.battery_voltage_v * 1000 / cells)
            volts = [cell_mv] * cells + [65535] * (10 - cells)
            return m.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                           32767, volts[:10], int(v.battery_current_a * 100),
                                           int(w.battery.consumed_mah), -1, int(round(v.battery_remaining * 100)))
        if name == "HOME_POSITION":
            h = ap.home_ned_m
            lat, lon, alt = w.ned_to_geodetic(h)
            return m.home_position_encode(int(lat * 1e7), int(lon * 1e7), int(alt * 1000), *h, [1.0, 0.0, 0.0, 0.0],
                                          0.0, 0.0, 0.0, tu)
        if name == "VFR_HUD":
            gs = math.hypot(v.velocity_ned_m_s[0], v.velocity_ned_m_s[1])
            wind = w.wind_ned_m_s
            air = math.hypot(v.velocity_ned_m_s[0] - wind[0], v.velocity_ned_m_s[1] - wind[1])
            return m.vfr_hud_encode(air, gs, int(math.degrees(v.yaw_rad) % 360), int(v.thrust_ratio * 100),
                                    w.home_alt_amsl_m - v.position_ned_m[2], -v.velocity_ned_m_s[2])
        if name == "ALTITUDE":
            amsl = w.home_alt_amsl_m - v.position_ned_m[2]
            rel = ap.home_ned_m[2] - v.position_ned_m[2]
            clearance = w.deck_state.height_above(v.position_ned_m)
            return m.altitude_encode(tu, amsl, amsl, -v.position_ned_m[2], rel, float("nan"), clearance)
        if name == "AUTOPILOT_VERSION":
            return m.autopilot_version_encode(CAPABILITIES, (1 << 24) | (15 << 16) | (0 << 8) | 255, 0, 0, 0,
                                              [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011, 0x5354_4C00_0000_0001)
        return None

    # --------------------------------------------------------------------------------------------- faults
    def _fuzz(self, fraction: float) -> None:
        """With probability ``fraction``, one malformed datagram to the companion: random bytes (half of them
        starting with the MAVLink 2 magic byte), a valid frame with one byte flipped, or a truncated frame."""
        link = self.companion
        rng = link.rng
        if float(rng.random()) >= fraction:
            return
        kind = int(rng.integers(0, 3))
        if kind == 0:
            junk = bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8))
            if rng.random() < 0.5:
                junk = b"\xfd" + junk
        else:
            frame = link.mav.local_position_ned_encode(int(self.world.t_s * 1000) & 0xFFFFFFFF, 100.0, 100.0,
                                                       -50.0, 9.0, 9.0, 9.0).pack(link.mav)
            if kind == 1:
                i = int(rng.integers(10, len(frame)))
                junk = frame[:i] + bytes([frame[i] ^ 0x5A]) + frame[i + 1:]
            else:
                junk = frame[:int(rng.integers(1, len(frame) - 1))]
        link.send_junk(junk)
        self.junk_sent += 1

    def _foreign(self, t: float) -> None:
        """Another vehicle (system 2, component 1) on the companion link: HEARTBEAT armed in OFFBOARD, a position
        100 m away, 3 % battery — what a daemon that believed it would act on."""
        m = self.foreign_mav
        base, main, sub = 128 | 1 | 4 | 8 | 16, MODES["OFFBOARD"][0], MODES["OFFBOARD"][1]
        ms = int(t * 1000) & 0xFFFFFFFF
        for msg in (m.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                       (main << 16) | (sub << 24), mavlink.MAV_STATE_ACTIVE),
                    m.local_position_ned_encode(ms, 100.0, -100.0, -30.0, 5.0, 5.0, 1.0),
                    m.sys_status_encode(SENSORS, SENSORS, SENSORS, 500, 10000, 100, 3, 0, 0, 0, 0, 0, 0)):
            self.companion.send_junk(msg.pack(m))
            self.foreign_sent += 1

    # --------------------------------------------------------------------------------------------- handling
    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, SYS_ID) and tc in (0, COMP_ID)

    def _forward(self, link: UdpLink, msg) -> None:
        """PX4's MAVLink forwarding (its SITL links run with -f): what another component sends on one link and is
        not addressed to the autopilot alone goes out on the other links too — so the companion link carries the
        ground station's, the cameras' and other companions' HEARTBEATs."""
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if ts == SYS_ID and tc in (COMP_ID, None):
            return
        buf = msg.get_msgbuf()
        for other in self.links:
            if other is not link:
                other.send_raw(buf, self.world.t_s)
                self.forwarded += 1

    def handle(self, link: UdpLink, msg) -> None:
        kind = msg.get_type()
        w = self.world
        t = w.t_s
        if self.forward and kind != "BAD_DATA" and len(self.links) > 1:
            self._forward(link, msg)
        if kind == "HEARTBEAT":
            link.peer_heartbeat_t = t
            if msg.type == mavlink.MAV_TYPE_GCS:
                w.autopilot.on_gcs_heartbeat(t)   # the data link (NAV_DLL_ACT) counts ground stations only
            return
        if kind == "BAD_DATA":
            return
        if not self._for_us(msg):
            return
        if kind == "COMMAND_LONG":
            self._command(link, msg, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                                   msg.param6, msg.param7])
        elif kind == "COMMAND_INT":
            self._command(link, msg, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4,
                                                   float(msg.x), float(msg.y), msg.z], is_int=True)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            w.send_setpoint(msg.coordinate_frame, msg.type_mask, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz),
                            (msg.afx, msg.afy, msg.afz), msg.yaw, msg.yaw_rate)
        elif kind == "SET_MODE":
            w.set_mode_custom(msg.base_mode, (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
        elif kind == "PARAM_REQUEST_LIST":
            for i, name in enumerate(self.param_names):
                self._send_param(link, name, i)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if msg.param_index < 0 else (
                self.param_names[msg.param_index] if msg.param_index < len(self.param_names) else None)
            if name in DEFAULT_PARAMS:
                self._send_param(link, name)
            else:
                link.send(link.mav.param_error_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                      str(name or "").encode()[:16], msg.param_index,
                                                      mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST), t)
        elif kind == "PARAM_SET":
            name = msg.param_id
            if name not in DEFAULT_PARAMS:
                link.send(link.mav.param_error_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                      name.encode()[:16], -1,
                                                      mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST), t)
                return
            ptype = DEFAULT_PARAMS[name][1]
            value = decode_param_value(msg.param_value, ptype)
            if math.isfinite(value):
                w.autopilot.params[name] = value
            self._send_param(link, name)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                link.send(link.mav.timesync_encode(int(t * 1e9), msg.ts1), t)
        elif kind == "MISSION_REQUEST_LIST":
            link.send(link.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                    getattr(msg, "mission_type", 0)), t)
        elif kind == "MANUAL_CONTROL":
            self._manual_control(msg)
        elif kind in ("SYSTEM_TIME", "REQUEST_DATA_STREAM", "PING"):
            return
        else:
            self.unhandled_messages[kind] = self.unhandled_messages.get(kind, 0) + 1

    def _manual_control(self, msg) -> None:
        """MANUAL_CONTROL (joystick over the GCS link): RC becomes available; a stick moved by more than 30 %
        overrides OFFBOARD (COM_RC_OVERRIDE bit 1) or an auto mode (bit 0) into POSCTL, as PX4's RC override."""
        ap = self.world.autopilot
        ap.on_joystick(self.world.t_s)
        moved = max(abs(msg.x), abs(msg.y), abs(msg.r), abs(msg.z - 500) * 2) > 300
        bits = int(ap.p("COM_RC_OVERRIDE"))
        auto = ap.mode in ("TAKEOFF", "HOLD", "MISSION", "RTL", "LAND", "PRECLAND")
        if moved and ap.armed and ((ap.mode == "OFFBOARD" and bits & 2) or (auto and bits & 1)):
            ap.request_mode(self.world.t_s, "POSCTL", source="rc")
            ap.say("RC override: Position mode", 4)

    def _send_param(self, link: UdpLink, name: str, index: int | None = None) -> None:
        value = self.world.autopilot.params[name]
        ptype = DEFAULT_PARAMS[name][1]
        idx = self.param_names.index(name) if index is None else index
        link.send(link.mav.param_value_encode(name.encode(), encode_param_value(value, ptype), ptype,
                                              len(self.param_names), idx), self.world.t_s)

    def _ack(self, link: UdpLink, msg, command: int, result: int) -> None:
        link.send(link.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()),
                  self.world.t_s)

    def _command(self, link: UdpLink, msg, command: int, p: list[float], is_int: bool = False) -> None:
        w = self.world
        t = w.t_s
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = ID_TO_NAME.get(int(p[0]))
            if name == "HEARTBEAT":
                result = mavlink.MAV_RESULT_DENIED   # PX4 sends HEARTBEAT at a fixed 1 Hz
            elif name is None or name in ("AUTOPILOT_VERSION", "STATUSTEXT", "TIMESYNC"):
                result = mavlink.MAV_RESULT_UNSUPPORTED
            else:
                link.set_interval(name, p[1])
                result = mavlink.MAV_RESULT_ACCEPTED
            self._ack(link, msg, command, result)
        elif command in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                         mavlink.MAV_CMD_GET_HOME_POSITION):
            msg_id = int(p[0]) if command == mavlink.MAV_CMD_REQUEST_MESSAGE else (
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
                else mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            name = ID_TO_NAME.get(msg_id)
            out = self.build(link, name) if name else None
            if out is None:
                self.unsupported_requests.add(msg_id)
                self._ack(link, msg, command, mavlink.MAV_RESULT_UNSUPPORTED)
            else:
                self._ack(link, msg, command, mavlink.MAV_RESULT_ACCEPTED)
                link.send(out, t)
        else:
            result = w.command(command, *p)
            self.commands_seen.append((t, command, result))
            self._ack(link, msg, command, result)


def mode_name(custom_mode: int) -> str:
    """PX4 mode name from a HEARTBEAT custom_mode (for tools and tests)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    for name, (m, s) in MODES.items():
        if m == main and (s == sub or m != 4):
            return name
    return f"UNKNOWN({main},{sub})"
