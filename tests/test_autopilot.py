"""The MAVSDK 4 adapter against the PX4-like SITL stub over loopback UDP (OS-chosen ports), and small pure helpers.

Checks what the daemon relies on: connect and health, requested stream rates, the parameter audit values, arming,
OFFBOARD entry after the setpoint pre-stream, NED velocity + yaw-rate tracking through SET_POSITION_TARGET_LOCAL_NED
(type_mask 0x05C7) and through the body-frame alternative, mode decoding (a pilot takeover is seen), Hold."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time

import pytest

from companion.adapters.autopilot import (
    AUDIT_PARAMS, FcClock, MavsdkAutopilot, ned_to_body_yaw, px4_custom_mode, px4_mode_name, TYPE_MASK_VELOCITY_YAW_RATE,
)
from companion.config import CompanionConfig
from companion.messages import Setpoint


def test_type_mask_is_velocity_and_yaw_rate_only():
    assert TYPE_MASK_VELOCITY_YAW_RATE == 1479
    ignored = {i for i in range(12) if TYPE_MASK_VELOCITY_YAW_RATE >> i & 1}
    # bits 0-2 position, 6-8 acceleration, 10 yaw ignored; 3-5 velocity and 11 yaw rate used.
    assert ignored == {0, 1, 2, 6, 7, 8, 10}


def test_px4_mode_round_trip():
    for name in ("OFFBOARD", "POSCTL", "ALTCTL", "HOLD", "LAND", "RTL", "MANUAL"):
        main, sub = px4_custom_mode(name)
        assert px4_mode_name((main << 16) | (sub << 24)) == name
    assert px4_mode_name(6 << 16) == "OFFBOARD"


def test_ned_to_body_rotation():
    f, r, d = ned_to_body_yaw((1.0, 0.0, 0.2), math.pi / 2)  # facing east, moving north = to the left
    assert math.isclose(f, 0.0, abs_tol=1e-12) and math.isclose(r, -1.0) and d == 0.2


def test_fc_clock_uses_the_least_delayed_message():
    c = FcClock()
    assert c.update(1000, 50.020) == pytest.approx(50.020)
    assert c.update(1100, 50.105) == pytest.approx(50.105)  # offset 49.005 < 49.020: new minimum
    assert c.update(1200, 50.300) == pytest.approx(50.205)  # a late message is placed at its FC time


@pytest.fixture()
def sitl():
    from sitl.scenario import load_scenario
    from sitl.server import SitlServer

    srv = SitlServer(load_scenario("calm"), mavlink_url="udpin://127.0.0.1:0", gcs_url=None, camera_port=None)
    srv.start()
    yield srv
    srv.stop()


@pytest.mark.parametrize("method", ["local_ned", "body_ned"])
def test_mavsdk_adapter_flies_the_sitl(sitl, method):
    cfg = dataclasses.replace(CompanionConfig().autopilot, connection_url=f"udpout://127.0.0.1:{sitl.mavlink_port}",
                              setpoint_method=method, rate_measure_s=1.0)

    async def main():
        ap = MavsdkAutopilot(cfg)
        await ap.connect()
        await ap.wait_healthy(10.0)
        await ap.request_rates()
        rates = await ap.measure_rates(1.0)
        params = await ap.read_params()
        assert await ap.arm()
        for _ in range(25):
            await ap.send_setpoint(Setpoint(0.0, (0.0, 0.0, -1.0), 0.0))
            await asyncio.sleep(0.05)
        assert await ap.start_offboard()
        start = ap.vehicle.get().value
        for _ in range(60):
            await ap.send_setpoint(Setpoint(0.0, (0.0, 1.0, -0.5), 0.5))
            await asyncio.sleep(0.05)
        end = ap.vehicle.get().value
        mode_offboard = ap.status.get().value.flight_mode
        thrust = ap.status.get().value.thrust_fraction
        sitl.inject("pilot_takeover", mode="POSCTL")
        for _ in range(40):
            await asyncio.sleep(0.05)
            if ap.status.get().value.flight_mode == "POSCTL":
                break
        mode_pilot = ap.status.get().value.flight_mode
        assert await ap.hold()
        await ap.close()
        return rates, params, start, end, mode_offboard, mode_pilot, thrust

    rates, params, start, end, mode_offboard, mode_pilot, thrust = asyncio.run(main())
    assert 0.05 < thrust < 1.0, thrust  # VFR_HUD throttle while flying
    assert rates["position"] >= 30 and rates["attitude"] >= 30 and rates["landed_state"] >= 5  # asked: 50, 50, 10
    assert 0.5 <= rates["heartbeat"] <= 2.0, rates        # PX4's fixed 1 Hz: not asked for more
    assert set(params) == set(AUDIT_PARAMS) and params["COM_OF_LOSS_T"] == 1.0
    assert all(v is not None for v in params.values()), params
    assert mode_offboard == "OFFBOARD" and mode_pilot == "POSCTL"
    # Tracked ~1 m/s east, climbing, turning at 0.5 rad/s, for 3 s.
    assert end.position_ned_m[1] - start.position_ned_m[1] > 2.0
    # NED, not body frame: a body-frame reading while yawing 1.4 rad would carry the vehicle ~1.5 m north; the
    # PX4-like loop's transient (lagging tilt, slow velocity integral) leaves up to ~0.7 m
    assert abs(end.position_ned_m[0] - start.position_ned_m[0]) < 1.0
    assert end.position_ned_m[2] < start.position_ned_m[2] - 0.8
    turned_rad = math.remainder(end.yaw_rad - start.yaw_rad, 2 * math.pi)
    assert turned_rad > 1.0 and turned_rad < 1.8, turned_rad
    assert end.fc_time_boot_ms is not None and end.fc_time_boot_ms > 0


def test_adapter_sends_our_own_heartbeat_as_an_onboard_controller():
    """A bare pymavlink 'autopilot' on loopback: the adapter connects and heartbeats as MAV_TYPE_ONBOARD_CONTROLLER."""
    import socket
    import threading

    from pymavlink import mavutil

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    seen: list[tuple[int, int, int]] = []
    stop = threading.Event()

    def vehicle():
        m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        while not stop.is_set():
            m.mav.heartbeat_send(2, 12, 0, 3 << 16, 3)
            m.mav.local_position_ned_send(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if msg is not None:
                seen.append((msg.get_srcSystem(), msg.get_srcComponent(), msg.type))
    th = threading.Thread(target=vehicle, daemon=True)
    th.start()
    cfg = dataclasses.replace(CompanionConfig().autopilot, connection_url=f"udpin://127.0.0.1:{port}", connect_timeout_s=10)

    async def main():
        ap = MavsdkAutopilot(cfg)
        await ap.connect()
        await ap.wait_healthy(5.0)
        deadline = time.monotonic() + 20.0                  # wait for both facts, not for a fixed time
        while not (ap.status.get().value.flight_mode == "POSCTL" and any(t == 18 for _, _, t in seen)):
            assert time.monotonic() < deadline, (ap.status.get().value.flight_mode, seen[-3:])
            await asyncio.sleep(0.02)
        mode = ap.status.get().value.flight_mode
        await ap.close()
        return mode

    mode = asyncio.run(main())
    stop.set()
    th.join(2)
    assert mode == "POSCTL"
    assert any(t == 18 for _, _, t in seen), seen  # MAV_TYPE_ONBOARD_CONTROLLER
