"""External-autopilot mode: the stub follows a vehicle pose reported over MAVLink by another autopilot (here a
scripted pymavlink stand-in for PX4 SITL/SIH), keeps the deck at that autopilot's ground level, serves the
camera and scores the touchdown."""

from __future__ import annotations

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
        assert abs(srv.world.deck_state.centre_ned_m[2]) < 0.1     # deck at the external autopilot's ground level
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
