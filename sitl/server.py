"""The real-time SITL server: a :class:`sitl.world.World` stepped against the wall clock, served over MAVLink
(:mod:`sitl.mavlink_px4`), with the camera stream (:mod:`sitl.camera_server`) and a small JSON control channel.

One thread, one ``select`` loop: the world is stepped up to ``(monotonic() − t0) · speed`` on every wake-up;
wake-ups come from incoming datagrams, due telemetry (≤ 20 ms apart), camera capture/delivery times and
the control socket.  Frames are rendered only at capture times and only while a client is connected, so the
camera costs exactly one fast-path render per frame.

In-process use (tests, the daemon's e2e harness)::

    srv = SitlServer(load_scenario("calm"), mavlink_url="udpin://127.0.0.1:0", gcs_url=None, camera_port=0)
    srv.start()                      # background thread; srv.mavlink_port / srv.camera_port are bound
    ... MAVSDK: udpout://127.0.0.1:<srv.mavlink_port> ...
    srv.inject("pilot_takeover")     # thread-safe event injection
    srv.stop()

Control channel (``control_port``; UDP JSON datagrams to 127.0.0.1, one reply each):
``{"event": "link_loss", "duration_s": 5}`` (any scenario event type and its fields),
``{"param": "COM_OF_LOSS_T", "value": 2.0}``, ``{"query": "state"}`` → vehicle, deck, touchdown records,
``{"query": "evidence"}`` → what the vehicle received and did (setpoint figures and gaps, mode changes, events,
touchdowns, link fault counters: :meth:`SitlServer.evidence`, for scoring fault runs).

External-autopilot mode (``external_url``): no PX4 emulation; the vehicle pose is followed from an external
autopilot's LOCAL_POSITION_NED + ATTITUDE (e.g. PX4 SITL with SIH), the deck at its ground level, the camera
and touchdown scoring as usual.

This module is part of the SITL stub: it must never import ``companion``.
"""

from __future__ import annotations

import json
import math
import queue
import select
import socket
import threading
import time

import numpy as np

from sitl.camera_server import FORMAT_JPEG, FORMAT_MONO8, CameraStreamServer, pack_frame
from sitl.mavlink_px4 import Px4Endpoint, UdpLink, mode_name
from sitl.scenario import Scenario
from sitl.world import World


# The stub's own component id on an external autopilot's network: a companion (MAV_COMP_ID_ONBOARD_COMPUTER4) of the
# vehicle's system, never the autopilot's ids (1/1), so that no one takes its HEARTBEAT for the vehicle's.
EXTERNAL_COMP_ID = 196
VEHICLE_MAV_TYPES = frozenset({1, 2, 3, 4, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 19, 20, 21, 22, 23, 24, 25, 28, 29,
                               35, 43, 45, 46, 47})


class ExternalFollower:
    """Follows an external autopilot's pose over MAVLink (LOCAL_POSITION_NED, ATTITUDE, HEARTBEAT).

    The autopilot is the first source whose HEARTBEAT has a vehicle ``type`` and a real ``autopilot`` field; pose and
    mode are taken only from its (system, component) — PX4 forwards other components' traffic (the daemon's
    HEARTBEAT, cameras, ground stations) on the same link.  The follower announces itself with its own HEARTBEAT at
    1 Hz as MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID from (system, ``EXTERNAL_COMP_ID``): the first packet
    reaching PX4's GCS port (18570) decides where PX4 sends its GCS stream."""

    def __init__(self, world: World, url: str, system_id: int = 1):
        self.world = world
        self.link = UdpLink(url, "external", {"HEARTBEAT": 1.0}, world.link_rng(), src_system=system_id,
                            src_component=EXTERNAL_COMP_ID)
        self.attitude = (0.0, 0.0, 0.0)
        self.armed = False
        self.mode = "EXTERNAL"
        self.poses = 0
        self.source: tuple[int, int] | None = None
        self.ignored = 0
        self._hb_due = 0.0

    @property
    def links(self) -> list[UdpLink]:
        return [self.link]

    def poll(self) -> float:
        w = self.world
        for msg in self.link.receive(w.t_s):
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if self.source is None and kind == "HEARTBEAT" and msg.type in VEHICLE_MAV_TYPES and msg.autopilot != 8:
                self.source = src
            if src != self.source:
                self.ignored += 1
                continue
            if kind == "HEARTBEAT":
                if msg.type not in VEHICLE_MAV_TYPES or msg.autopilot == 8:
                    self.ignored += 1      # someone else with the autopilot's ids
                    continue
                self.armed = bool(msg.base_mode & 128)
                self.mode = mode_name(msg.custom_mode)
            elif kind == "ATTITUDE":
                self.attitude = (msg.roll, msg.pitch, msg.yaw)
            elif kind == "LOCAL_POSITION_NED":
                self.poses += 1
                w.set_external_pose((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), *self.attitude,
                                    armed=self.armed, mode=self.mode)
        if w.t_s >= self._hb_due:  # a heartbeat so that a udpin external autopilot link learns about us
            self.link.send(self.link.mav.heartbeat_encode(18, 8, 0, 0, 4), w.t_s)  # ONBOARD_CONTROLLER, INVALID
            self._hb_due = w.t_s + 1.0
        return w.t_s + 0.02

    def close(self) -> None:
        self.link.close()


class SitlServer:
    """Real-time SITL: world + MAVLink endpoint (or external follower) + camera + control channel."""

    def __init__(self, scenario: Scenario, *, seed: int | None = None,
                 mavlink_url: str = "udpout://127.0.0.1:14540", gcs_url: str | None = "udpout://127.0.0.1:14550",
                 camera_port: int | None = 5600, speed: float = 1.0, external_url: str | None = None,
                 control_port: int | None = None, duration_s: float | None = None):
        if not speed > 0:
            raise ValueError("speed must be > 0")
        self.world = World(scenario, seed=seed, external=external_url is not None)
        self.speed = float(speed)
        self.duration_s = duration_s
        if external_url is not None:
            self.endpoint = ExternalFollower(self.world, external_url)
        else:
            self.endpoint = Px4Endpoint(self.world, mavlink_url, gcs_url)
        frame_bytes = scenario.camera.width_px * scenario.camera.height_px
        self.camera_server = CameraStreamServer(camera_port, sndbuf_bytes=max(65536, frame_bytes)) \
            if camera_port is not None else None
        self.control = None
        if control_port is not None:
            self.control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.control.bind(("127.0.0.1", control_port))
            self.control.setblocking(False)
        cam = scenario.camera
        self._cam_period = 1.0 / cam.fps
        self._cam_rng = np.random.default_rng(self.world.seed + 101)
        self._next_capture = 0.0
        self._frames_due: list[tuple[float, bytes]] = []
        self._seq = 0
        self.frames_rendered = 0
        self.render_time_s = 0.0
        self._inbox: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0_mono: float | None = None
        self.error: BaseException | None = None

    def request_stop(self) -> None:
        """Stop the serving loop (safe from a signal handler or another thread); :meth:`run` returns."""
        self._stop.set()

    # ------------------------------------------------------------------------------------------------ ports
    @property
    def mavlink_port(self) -> int:
        """Local UDP port of the companion link (the one to point MAVSDK's udpout:// at in udpin mode)."""
        return self.endpoint.links[0].local_port

    @property
    def camera_port(self) -> int | None:
        return self.camera_server.port if self.camera_server else None

    @property
    def control_port(self) -> int | None:
        return self.control.getsockname()[1] if self.control else None

    def info(self) -> dict:
        return {"scenario": self.world.scenario.name, "seed": self.world.seed, "speed": self.speed,
                "mavlink": [l.url for l in self.endpoint.links], "mavlink_local_ports": [l.local_port for l in self.endpoint.links],
                "camera_port": self.camera_port, "control_port": self.control_port,
                "external": self.world.external, "camera": self.world.camera().intrinsics()}

    # ------------------------------------------------------------------------------------------------ control
    def inject(self, type: str, **kwargs) -> None:
        """Thread-safe: inject a scenario event now (applied by the server loop)."""
        self._inbox.put(("event", type, kwargs))

    def set_param(self, name: str, value: float) -> None:
        self._inbox.put(("param", name, value))

    def call(self, fn) -> None:
        """Thread-safe: run ``fn(world)`` inside the server loop."""
        self._inbox.put(("call", fn, None))

    def start(self) -> "SitlServer":
        self._thread = threading.Thread(target=self._run_guarded, name="sitl-server", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self.close()

    def close(self) -> None:
        for obj in (self.endpoint, self.camera_server):
            if obj is not None:
                try:
                    obj.close()
                except OSError:
                    pass
        if self.control is not None:
            self.control.close()

    def _run_guarded(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # surfaced to the test/harness through .error
            self.error = exc
            raise

    def _drain_inbox(self) -> None:
        while True:
            try:
                kind, a, b = self._inbox.get_nowait()
            except queue.Empty:
                return
            if kind == "event":
                self.world.inject(a, **b)
            elif kind == "param":
                self.world.set_param(a, b)
            else:
                a(self.world)

    def _handle_control(self) -> None:
        while True:
            try:
                data, addr = self.control.recvfrom(65535)
            except (BlockingIOError, InterruptedError, OSError):
                return
            try:
                req = json.loads(data.decode())
                if "event" in req:
                    kw = {k: v for k, v in req.items() if k != "event"}
                    self.world.inject(req["event"], **kw)
                    reply = {"ok": True}
                elif "param" in req:
                    self.world.set_param(req["param"], float(req["value"]))
                    reply = {"ok": True}
                elif req.get("query") == "state":
                    reply = {"ok": True, "state": self.state_dict()}
                elif req.get("query") == "evidence":
                    reply = {"ok": True, "evidence": self.evidence()}
                else:
                    reply = {"ok": False, "error": "expected event, param or query"}
            except (ValueError, TypeError, KeyError) as exc:
                reply = {"ok": False, "error": str(exc)}
            try:
                self.control.sendto(self._reply_bytes(reply), addr)
            except OSError:
                pass  # the asker went away; the server keeps serving

    # A control reply must fit one UDP datagram (65507 bytes on loopback); touchdown records beyond these are counted.
    STATE_TOUCHDOWNS_FIRST = 1
    STATE_TOUCHDOWNS_LAST = 8
    REPLY_MAX_BYTES = 60000

    def state_dict(self) -> dict:
        """Vehicle, deck and touchdown state.  ``touchdowns``: the first and the last few records (one record per
        contact; a bounded summary, ``touchdowns_total`` counts them all)."""
        w = self.world
        v, d = w.vehicle_state, w.deck_state
        tds = w.touchdowns
        if len(tds) > self.STATE_TOUCHDOWNS_FIRST + self.STATE_TOUCHDOWNS_LAST:
            tds = tds[:self.STATE_TOUCHDOWNS_FIRST] + tds[-self.STATE_TOUCHDOWNS_LAST:]
        return {"t_s": w.t_s, "position_ned_m": list(v.position_ned_m), "velocity_ned_m_s": list(v.velocity_ned_m_s),
                "roll_rad": v.roll_rad, "pitch_rad": v.pitch_rad, "yaw_rad": v.yaw_rad, "mode": v.mode,
                "armed": v.armed, "landed_state": v.landed_state, "battery": v.battery_remaining,
                "deck": {"roll_rad": d.roll_rad, "pitch_rad": d.pitch_rad, "heave_m": d.heave_m,
                         "centre_ned_m": list(map(float, d.centre_ned_m)), "tilt_rad": d.tilt_rad},
                "touchdowns": [r.as_dict() for r in tds], "touchdowns_total": len(w.touchdowns),
                "crashed": w.crashed, "ditched": w.ditched}

    def evidence(self) -> dict:
        """:meth:`sitl.world.World.evidence` plus the MAVLink fault counters of the companion link (for scoring a
        fault run: what the vehicle received and did)."""
        ev = self.world.evidence()
        ep = self.endpoint
        if isinstance(ep, Px4Endpoint):
            c = ep.companion
            ev["link"] = {"sent": c.sent, "received": c.received, "dropped": c.dropped, "duplicated": c.duplicated,
                          "reordered": c.reordered, "corrupted": c.corrupted, "junk_sent": ep.junk_sent,
                          "foreign_sent": ep.foreign_sent}
        return ev

    def _reply_bytes(self, reply: dict) -> bytes:
        data = json.dumps(reply).encode()
        if len(data) > self.REPLY_MAX_BYTES:  # never crash the server on a reply: say it did not fit
            data = json.dumps({"ok": False, "error": f"reply of {len(data)} bytes does not fit a datagram"}).encode()
        return data

    # ------------------------------------------------------------------------------------------------ loop
    def sim_to_mono(self, t_sim_s: float) -> float:
        return self.t0_mono + t_sim_s / self.speed

    def _camera_tick(self) -> float:
        """Render a frame at each capture time and publish it after the latency; returns the next due sim time."""
        cs = self.camera_server
        w = self.world
        cam = w.scenario.camera
        if cs is None:
            return math.inf
        while w.t_s >= self._next_capture:
            t_cap = self._next_capture
            jitter = float(self._cam_rng.normal(0.0, cam.jitter_s)) if cam.jitter_s > 0 else 0.0
            self._next_capture = t_cap + max(0.25 * self._cam_period, self._cam_period + jitter)
            if not cs.has_clients or w.t_s - t_cap > self._cam_period:
                continue  # nobody watching, or we are late: skip the frame like a real camera would
            if w.camera_fault() == "unplug":
                continue  # the camera is unplugged: no frame until it is back
            r0 = time.perf_counter()
            img = w.render_camera()
            fmt = FORMAT_JPEG if cam.jpeg else FORMAT_MONO8
            self._seq += 1
            frame = pack_frame(self._seq, self.sim_to_mono(t_cap), img, fmt, cam.jpeg_quality)
            self.render_time_s += time.perf_counter() - r0
            self.frames_rendered += 1
            self._frames_due.append((t_cap + cam.latency_s, frame))
        while self._frames_due and self._frames_due[0][0] <= w.t_s:
            cs.publish(self._frames_due.pop(0)[1])
        nxt = self._next_capture
        if self._frames_due:
            nxt = min(nxt, self._frames_due[0][0])
        return nxt

    def run(self) -> None:
        """Serve until :meth:`stop` (or ``duration_s`` of simulation time)."""
        w = self.world
        self.t0_mono = time.monotonic()
        links = self.endpoint.links
        while not self._stop.is_set():
            target = (time.monotonic() - self.t0_mono) * self.speed
            if target - w.t_s > 1.0:  # far behind (machine stalled): jump the clock rather than spiral
                self.t0_mono += (target - w.t_s - 0.1) / self.speed
                target = w.t_s + 0.1
            self._drain_inbox()
            if target > w.t_s:
                w.step(target - w.t_s)
            nxt = self.endpoint.poll()
            nxt = min(nxt, self._camera_tick())
            if self.duration_s is not None and w.t_s >= self.duration_s:
                break
            rlist = list(links)
            wlist = []
            if self.camera_server is not None:
                rlist.append(self.camera_server)
                rlist.extend(self.camera_server.clients)
                wlist = self.camera_server.pending()
            if self.control is not None:
                rlist.append(self.control)
            timeout = max(0.0, min(0.02, (nxt - w.t_s) / self.speed))
            r, wr, _ = select.select(rlist, wlist, [], timeout)
            if self.camera_server is not None:
                if self.camera_server in r:
                    self.camera_server.accept()
                self.camera_server.service_reads([s for s in r if isinstance(s, socket.socket) and s is not self.control])
                if wr:
                    self.camera_server.flush()
            if self.control is not None and self.control in r:
                self._handle_control()
