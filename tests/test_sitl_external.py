"""External-autopilot mode: the stub follows a vehicle pose reported over MAVLink by another autopilot (here a
scripted pymavlink stand-in for PX4 SITL/SIH), keeps the deck at that autopilot's ground level, serves the
camera and scores the touchdown."""

from __future__ import annotations

import json

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.camera_server import read_frame
from sitl.scenario import Scenario, SeaConfig
from sitl.server import SitlServer

pytestmark = pytest.mark.timeout(60)


def test_external_autopilot_pose_is_followed_and_touchdown_scored():
    sc = Scenario(name="external-test", sea=SeaConfig(model="calm"))
    srv = SitlServer(sc, external_url="udpin://127.0.0.1:0", camera_port=0).start()
    px4 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    px4.bind(("127.0.0.1", 0))
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    addr = ("127.0.0.1", srv.mavlink_port)
    cam = socket.create_connection(("127.0.0.1", srv.camera_port), timeout=5.0)
    try:
        t0 = time.monotonic()
        z = -2.0
        last = time.monotonic()
        while time.monotonic() - t0 < 6.0 and srv.world.touchdown is None:
            now = time.monotonic()
            dt, last = now - last, now
            if now - t0 > 0.5:
                z += 1.0 * dt                                     # descend at 1 m/s after 0.5 s
            tb = int((now - t0) * 1000)
            custom = (6 << 16)                                     # OFFBOARD
            for m in (mav.heartbeat_encode(2, 12, 128 | 1, custom, 4),
                      mav.attitude_encode(tb, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0),
                      mav.local_position_ned_encode(tb, 0.1, -0.05, z, 0.0, 0.0, 1.0 if now - t0 > 0.5 else 0.0)):
                px4.sendto(m.pack(mav), addr)
            time.sleep(0.02)
        td = srv.world.touchdown
        assert td is not None, "no touchdown scored"
        assert td.sink_speed_m_s == pytest.approx(1.0, abs=0.15)   # relative to a gently heaving deck
        assert td.offset_m == pytest.approx(0.112, abs=0.02)
        assert td.success
        v = srv.world.vehicle_state
        assert v.mode == "OFFBOARD" and v.armed
        assert v.yaw_rad == pytest.approx(0.3)
        # the deck at the external autopilot's ground level: one gear height below its landed body origin (z = 0)
        assert abs(srv.world.deck_state.centre_ned_m[2] - sc.vehicle.gear_height_m) < 0.1
        seq, t_cap, img = read_frame(cam)
        assert img.shape == (sc.camera.height_px, sc.camera.width_px)
        hb_seen = False
        px4.settimeout(0.5)
        parser = mavlink.MAVLink(None)
        for _ in range(20):                                        # the follower announces itself (1 Hz)
            try:
                data, _ = px4.recvfrom(65535)
            except socket.timeout:
                continue
            if any(m.get_type() == "HEARTBEAT" for m in parser.parse_buffer(data) or []):
                hb_seen = True
                break
        assert hb_seen
    finally:
        cam.close()
        px4.close()
        srv.stop()
    assert srv.error is None


def _hb_sources(sock: socket.socket, n: int = 3) -> list[tuple[int, int, int, int]]:
    """(system, component, type, autopilot) of the next ``n`` HEARTBEATs arriving on ``sock``."""
    parser = mavlink.MAVLink(None)
    out = []
    sock.settimeout(3.0)
    while len(out) < n:
        data, _ = sock.recvfrom(65535)
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "HEARTBEAT":
                out.append((m.get_srcSystem(), m.get_srcComponent(), m.type, m.autopilot))
    return out


def test_follower_uses_its_own_component_id_and_believes_only_the_autopilot():
    sc = Scenario(name="external-ids", sea=SeaConfig(model="calm"))
    srv = SitlServer(sc, external_url="udpin://127.0.0.1:0", camera_port=None).start()
    px4 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    px4.bind(("127.0.0.1", 0))
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    other = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)     # an impersonator with the autopilot's ids
    cam = mavlink.MAVLink(None, srcSystem=1, srcComponent=100)
    addr = ("127.0.0.1", srv.mavlink_port)
    try:
        px4.sendto(ap.heartbeat_encode(2, 12, 128 | 1, 6 << 16, 4).pack(ap), addr)      # armed, OFFBOARD
        for hb in _hb_sources(px4, 2):                                # the follower announces itself (1 Hz)
            assert hb[:2] == (1, 196) and hb[2:] == (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID)
        assert srv.endpoint.source == (1, 1) and srv.endpoint.armed and srv.endpoint.mode == "OFFBOARD"
        ignored = srv.endpoint.ignored
        for m, mav in ((other.heartbeat_encode(18, 8, 0, 0, 4), other), (cam.heartbeat_encode(30, 8, 0, 0, 4), cam),
                       (cam.local_position_ned_encode(0, 50.0, 50.0, -9.0, 0.0, 0.0, 0.0), cam)):
            px4.sendto(m.pack(mav), addr)
        t_end = time.monotonic() + 5.0
        while srv.endpoint.ignored < ignored + 3 and time.monotonic() < t_end:
            time.sleep(0.01)
        assert srv.endpoint.ignored == ignored + 3
        assert srv.endpoint.armed and srv.endpoint.mode == "OFFBOARD" and srv.endpoint.poses == 0
    finally:
        px4.close()
        srv.stop()
    assert srv.error is None


def test_resting_after_touchdown_gives_one_record_and_state_replies_fit_a_datagram():
    """External mode after a landing: the vehicle rests on the external autopilot's ground, pose after pose — one
    touchdown record per contact, and the control channel's state reply stays one datagram."""
    sc = Scenario(name="external-rest", sea=SeaConfig(model="calm"))
    srv = SitlServer(sc, external_url="udpin://127.0.0.1:0", camera_port=None, control_port=0).start()
    px4 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    px4.bind(("127.0.0.1", 0))
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    addr = ("127.0.0.1", srv.mavlink_port)

    def pose(tb: int, z: float, vz: float) -> None:
        for m in (mav.heartbeat_encode(2, 12, 128 | 1, 6 << 16, 4), mav.attitude_encode(tb, 0.0, 0.0, 0.0, 0, 0, 0),
                  mav.local_position_ned_encode(tb, 0.0, 0.0, z, 0.0, 0.0, vz)):
            px4.sendto(m.pack(mav), addr)

    def wait(pred, what):
        t_end = time.monotonic() + 10.0
        while not pred():
            assert time.monotonic() < t_end, what
            time.sleep(0.005)

    try:
        pose(0, -2.0, 0.0)                                           # airborne, 2 m up
        wait(lambda: srv.endpoint.poses >= 1, "first pose")
        for k, contact in enumerate((1, 2)):
            pose(100 + k, 0.05, 0.5)                                 # gear below the ground plane: contact
            wait(lambda: len(srv.world.touchdowns) >= contact, "touchdown")
            for batch in range(8):                                   # resting: pose after pose on the ground
                n0 = srv.endpoint.poses
                for i in range(50):
                    pose(200 + 1000 * k + 50 * batch + i, 0.05, 0.0)
                wait(lambda: srv.endpoint.poses >= n0 + 50, "resting poses")
            assert len(srv.world.touchdowns) == contact              # one record per contact
            n0 = srv.endpoint.poses
            pose(900 + 1000 * k, -2.0, -0.5)                         # lift off above ARM_HEIGHT_M: re-armed
            wait(lambda: srv.endpoint.poses >= n0 + 1, "lift-off")
        srv.call(lambda w: [w.contact.touchdowns.append(w.contact.touchdowns[-1]) for _ in range(3000)])
        wait(lambda: len(srv.world.touchdowns) > 3000, "synthetic records")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c:
            c.settimeout(5.0)
            c.sendto(json.dumps({"query": "state"}).encode(), ("127.0.0.1", srv.control_port))
            reply = json.loads(c.recv(65535).decode())
        assert reply["ok"] and reply["state"]["touchdowns_total"] == len(srv.world.touchdowns)
        assert len(reply["state"]["touchdowns"]) == SitlServer.STATE_TOUCHDOWNS_FIRST + SitlServer.STATE_TOUCHDOWNS_LAST
    finally:
        px4.close()
        srv.stop()
    assert srv.error is None


def test_companion_sitl_prints_its_done_line_on_sigterm(tmp_path):
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    p = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", "--scenario", "calm", "--external",
                          "udpin://127.0.0.1:0", "--no-camera", "--control-port", "0"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=str(root))
    try:
        line = p.stdout.readline()
        assert line.startswith("companion-sitl ready "), line + p.stderr.read()
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    done = [ln for ln in out.splitlines() if ln.startswith("companion-sitl done ")]
    assert p.returncode == 0 and len(done) == 1, (out, err)
    assert json.loads(done[0].split(" ", 2)[2])["touchdowns"] == []
