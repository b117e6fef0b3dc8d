"""The SITL stub over real MAVLink (loopback UDP, OS-chosen ports) with MAVSDK 4 as the client, plus a raw
pymavlink ground station.  The stub listens on udpin://127.0.0.1:0 and MAVSDK connects with udpout:// to the
port the OS chose, so no port is guessed."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink

from sitl.mavlink_px4 import CAPABILITIES, decode_param_value, mode_name
from sitl.scenario import Scenario, SeaConfig, WindConfig
from sitl.server import SitlServer
from sitl.vehicle import DEFAULT_PARAMS

pytestmark = pytest.mark.timeout(120)

SCENARIO = Scenario(name="mavlink-test", sea=SeaConfig(model="calm"), wind=WindConfig(mean_m_s=1.0, gust_std_m_s=0.3))


def server(**kw) -> SitlServer:
    kw.setdefault("mavlink_url", "udpin://127.0.0.1:0")
    kw.setdefault("gcs_url", None)
    kw.setdefault("camera_port", None)
    return SitlServer(SCENARIO, seed=1, **kw).start()


async def connect(srv: SitlServer):
    mav = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    await mav.add_any_connection(f"udpout://127.0.0.1:{srv.mavlink_port}")
    system = await mav.first_autopilot(timeout_s=10.0)
    assert system is not None, "MAVSDK did not discover the stub"
    return mav, system


async def until(agen_factory, pred, timeout_s: float):
    async def run():
        async for x in agen_factory():
            if pred(x):
                return x

    return await asyncio.wait_for(run(), timeout_s)


async def until_true(pred, timeout_s: float, what: str):
    """Wait for a condition on the stub's own state (polled every 10 ms), not for a fixed time."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        await asyncio.sleep(0.01)


async def sample(agen_factory, seconds: float) -> list[tuple[float, object]]:
    out = []

    async def run():
        async for x in agen_factory():
            out.append((time.monotonic(), x))

    try:
        await asyncio.wait_for(run(), seconds)
    except asyncio.TimeoutError:
        pass
    return out


def test_mavsdk_connects_arms_takes_off_offboard_step_loss_and_lands():
    srv = server()

    async def scenario():
        mav, system = await connect(srv)
        try:
            tel, action, off, param, info = (TelemetryAsync(system), ActionAsync(system), OffboardAsync(system),
                                             ParamAsync(system), InfoAsync(system))
            assert int(await system.autopilot_type()) == 1            # PX4
            version = await info.get_version()
            assert version.flight_sw_major == 1
            health = await until(tel.subscribe_health, lambda h: h.is_armable and h.is_local_position_ok
                                 and h.is_global_position_ok and h.is_home_position_ok, 10.0)
            assert health.is_gyrometer_calibration_ok
            assert await param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
            await param.set_param_int("COM_OBL_RC_ACT", 5)              # Hold on offboard loss
            assert await param.get_param_int("COM_OBL_RC_ACT") == 5
            await param.set_param_float("COM_FAIL_ACT_T", 0.0)
            await tel.set_rate_landed_state(10.0)                      # MAV_CMD_SET_MESSAGE_INTERVAL accepted
            landed: list[LandedState] = []

            async def watch_landed():
                async for s in tel.subscribe_landed_state():
                    if not landed or landed[-1] != s:
                        landed.append(s)

            watcher = asyncio.ensure_future(watch_landed())
            assert await tel.landed_state() == LandedState.ON_GROUND
            await action.set_takeoff_altitude(3.0)
            await action.arm()
            await action.takeoff()
            await until(tel.subscribe_flight_mode, lambda m: m == FlightMode.HOLD and landed[-1:] == [LandedState.IN_AIR], 15.0)
            pos = await tel.position_velocity_ned()
            assert pos.position.down_m == pytest.approx(-3.0 + srv.world.autopilot.home_ned_m[2], abs=0.3)

            # MAVSDK's own pattern — set a setpoint, start at once — switches PX4 into OFFBOARD (PX4's entry rule:
            # an offboard setpoint younger than COM_OF_LOSS_T), every time; stop hands back into Hold.
            for _ in range(3):
                await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
                await off.start()
                await until(tel.subscribe_flight_mode, lambda m: m == FlightMode.OFFBOARD, 3.0)
                await off.stop()
                await until(tel.subscribe_flight_mode, lambda m: m == FlightMode.HOLD, 3.0)
            await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await off.start()
            await until(tel.subscribe_flight_mode, lambda m: m == FlightMode.OFFBOARD, 3.0)

            # A 1 m/s east step: first-order-like rise, no wild overshoot, settles.
            t_step = time.monotonic()
            await off.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 0.0))
            samples = await sample(tel.subscribe_velocity_ned, 3.5)
            ve = [(t - t_step, v.east_m_s) for t, v in samples]
            t63 = next(t for t, v in ve if v >= 0.63)
            assert 0.2 <= t63 <= 1.6, t63
            assert max(v for _, v in ve) < 1.3
            assert 0.75 < ve[-1][1] < 1.05          # PX4 on SIH: a plateau below the command, then a slow creep
            await off.set_velocity_ned(VelocityNedYaw(0.0, -1.0, 0.0, 0.0))   # back over the deck
            await until(tel.subscribe_position_velocity_ned, lambda pv: pv.position.east_m <= 0.3, 10.0)
            await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await until(tel.subscribe_velocity_ned, lambda v: abs(v.east_m_s) < 0.3, 5.0)
            # over the deck again (the return leg starts at +0.8 m/s and creeps, so it does not cancel exactly)
            assert abs(srv.world.vehicle_state.position_ned_m[1]) < 2.0

            # The link drops for 2.5 s: COM_OF_LOSS_T (1 s) later the vehicle holds (COM_OBL_RC_ACT 5).
            srv.inject("link_loss", duration_s=2.5)
            await until(tel.subscribe_flight_mode, lambda m: m == FlightMode.HOLD, 6.0)
            assert srv.world.autopilot.failsafe == "offboard_loss"
            await off.stop()

            await action.land()
            await until(tel.subscribe_armed, lambda a: not a, 25.0)   # lands, land detector, COM_DISARM_LAND
            watcher.cancel()
            assert landed[-1] == LandedState.ON_GROUND
            core = [s for s in landed]
            for want in (LandedState.TAKING_OFF, LandedState.IN_AIR, LandedState.LANDING):
                assert want in core
            assert core.index(LandedState.TAKING_OFF) < core.index(LandedState.IN_AIR) < core.index(LandedState.LANDING)
            assert srv.world.touchdown is not None and srv.world.touchdown.success
        finally:
            mav.destroy()

    try:
        asyncio.run(scenario())
    finally:
        srv.stop()
    assert srv.error is None
    assert srv.endpoint.unhandled_messages == {} or set(srv.endpoint.unhandled_messages) <= {"SET_ATTITUDE_TARGET"}


def _setpoint_json(vx: float, vy: float, vz: float, yaw_rate: float) -> str:
    return json.dumps({"time_boot_ms": 0, "target_system": 1, "target_component": 1, "coordinate_frame": 1,
                       "type_mask": 0x05C7, "x": 0.0, "y": 0.0, "z": 0.0, "vx": vx, "vy": vy, "vz": vz,
                       "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": yaw_rate})


def test_mavlink_direct_stream_local_ned_and_fallback_after_com_of_loss_t():
    """DESIGN.md §6: SET_POSITION_TARGET_LOCAL_NED (frame 1, mask 0x05C7) via MavlinkDirect at 20 Hz, then
    DO_SET_MODE (1, 6); the stream stops → after COM_OF_LOSS_T the COM_OBL_RC_ACT action (here: Hold).  Without
    any setpoint the mode request is DENIED (no offboard signal)."""
    srv = server()

    async def scenario():
        mav, system = await connect(srv)
        try:
            tel, action, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
            direct = MavlinkDirectAsync(system)
            await until(tel.subscribe_health, lambda h: h.is_armable, 10.0)
            await param.set_param_int("COM_OBL_RC_ACT", 5)
            await action.set_takeoff_altitude(2.5)
            await action.arm()
            await action.takeoff()
            await until(tel.subscribe_landed_state, lambda s: s == LandedState.IN_AIR, 10.0)
            await until(tel.subscribe_flight_mode, lambda m: m == FlightMode.HOLD, 10.0)
            sysid = 245

            async def send_set_mode_offboard():
                await direct.send_message(MavlinkMessage("COMMAND_LONG", sysid, 191, 1, 1, json.dumps({
                    "target_system": 1, "target_component": 1, "command": 176, "confirmation": 0,
                    "param1": 1, "param2": 6, "param3": 0, "param4": 0, "param5": 0, "param6": 0, "param7": 0})))

            n_commands = len(srv.endpoint.commands_seen)
            await send_set_mode_offboard()                             # no stream yet: refused
            await until_true(lambda: len(srv.endpoint.commands_seen) > n_commands, 5.0, "the DO_SET_MODE answer")
            assert srv.world.vehicle_state.mode == "HOLD"
            assert srv.endpoint.commands_seen[-1][1:] == (176, 2)
            for _ in range(25):                                        # 1.25 s at 20 Hz
                await direct.send_message(MavlinkMessage("SET_POSITION_TARGET_LOCAL_NED", sysid, 191, 1, 1,
                                                         _setpoint_json(0.0, 0.0, 0.0, 0.0)))
                await asyncio.sleep(0.05)
            await send_set_mode_offboard()
            for _ in range(60):                                        # 3 s east + yaw rate
                await direct.send_message(MavlinkMessage("SET_POSITION_TARGET_LOCAL_NED", sysid, 191, 1, 1,
                                                         _setpoint_json(0.0, 1.0, 0.0, 0.5)))
                await asyncio.sleep(0.05)
            assert srv.world.vehicle_state.mode == "OFFBOARD"
            v = await tel.velocity_ned()
            assert abs(v.east_m_s - 1.0) < 0.15
            assert abs(srv.world.vehicle_state.body_rates_rad_s[2] - 0.5) < 0.1
            t_stop = srv.world.t_s
            # still OFFBOARD for COM_OF_LOSS_T after the last setpoint: measured on the simulation clock below
            await until(tel.subscribe_flight_mode, lambda m: m == FlightMode.HOLD, 4.0)
            t_hold = next(t for t, m in srv.world.autopilot.mode_history if t > t_stop - 0.2 and m == "HOLD")
            t_last = srv.world.autopilot.last_setpoint_s                    # simulation clock, exact
            assert t_hold - t_last >= 1.0 and t_hold - t_last <= 1.0 + 0.03  # COM_OF_LOSS_T
        finally:
            mav.destroy()

    try:
        asyncio.run(scenario())
    finally:
        srv.stop()
    assert srv.error is None


def test_pilot_takeover_is_seen_by_mavsdk():
    srv = server()

    async def scenario():
        mav, system = await connect(srv)
        try:
            tel, action, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            await until(tel.subscribe_health, lambda h: h.is_armable, 10.0)
            await action.arm()
            await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.0, 0.0))
            await until_true(lambda: srv.world.autopilot.last_setpoint_s is not None, 5.0, "a setpoint at the stub")
            await off.start()                                          # offboard from the deck: climbs
            await until(tel.subscribe_landed_state, lambda s: s == LandedState.IN_AIR, 6.0)
            srv.inject("pilot_takeover", mode="POSCTL")
            await until(tel.subscribe_flight_mode, lambda m: m == FlightMode.POSCTL, 3.0)
            t_takeover_s = srv.world.t_s
            n_setpoints = srv.world.autopilot.setpoints_received
            await until_true(lambda: srv.world.t_s > t_takeover_s + 1.0, 10.0, "1 s of simulation after the takeover")
            assert srv.world.autopilot.setpoints_received > n_setpoints    # MAVSDK kept streaming ...
            assert srv.world.vehicle_state.mode == "POSCTL"            # ... and that does not take it back
            assert await tel.rc_status() is not None
        finally:
            mav.destroy()

    try:
        asyncio.run(scenario())
    finally:
        srv.stop()
    assert srv.error is None


def _gcs(sock: socket.socket, mav, wanted: str, timeout_s: float = 3.0, pred=lambda m: True):
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    end = time.monotonic() + timeout_s
    sock.settimeout(0.2)
    while time.monotonic() < end:
        try:
            data, addr = sock.recvfrom(65535)
        except socket.timeout:
            continue
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == wanted and pred(m):
                return m, addr
    raise AssertionError(f"no {wanted} within {timeout_s} s")


def test_gcs_link_heartbeat_params_timesync_autopilot_version():
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    srv = server(gcs_url=f"udpout://127.0.0.1:{gcs.getsockname()[1]}", control_port=0)
    try:
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        hb, addr = _gcs(gcs, mav, "HEARTBEAT")
        assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert mode_name(hb.custom_mode) == "HOLD" and hb.custom_mode == (4 << 16) | (3 << 24)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        gcs.sendto(mav.param_request_list_encode(1, 1).pack(mav), addr)
        got = {}
        end = time.monotonic() + 3.0
        while len(got) < len(DEFAULT_PARAMS) and time.monotonic() < end:
            m, _ = _gcs(gcs, mav, "PARAM_VALUE")
            got[m.param_id] = decode_param_value(m.param_value, m.param_type)
            assert m.param_count == len(DEFAULT_PARAMS)
        assert got["COM_OF_LOSS_T"] == pytest.approx(1.0) and got["COM_RC_OVERRIDE"] == 1
        assert got["SYS_AUTOSTART"] == 4001 and set(got) == set(DEFAULT_PARAMS)
        gcs.sendto(mav.timesync_encode(0, 123456789).pack(mav), addr)
        ts, _ = _gcs(gcs, mav, "TIMESYNC", pred=lambda m: m.ts1 == 123456789)
        assert ts.tc1 > 0
        gcs.sendto(mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                           mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0).pack(mav), addr)
        av, _ = _gcs(gcs, mav, "AUTOPILOT_VERSION")
        assert av.capabilities == CAPABILITIES
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        gcs.sendto(mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 397, 0, 0, 0, 0, 0, 0).pack(mav), addr)
        ack, _ = _gcs(gcs, mav, "COMMAND_ACK", pred=lambda m: m.command == mavlink.MAV_CMD_REQUEST_MESSAGE)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED                # component metadata: a clean NACK
        gcs.sendto(mav.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                           mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 50000, 0, 0, 0, 0, 0).pack(mav), addr)
        _gcs(gcs, mav, "COMMAND_ACK", pred=lambda m: m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and m.result == 0)
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < 1.0:
            _gcs(gcs, mav, "EXTENDED_SYS_STATE")
            n += 1
        assert n >= 10                                                     # 20 Hz asked, ≥ 10 seen in 1 s
        # control channel: query state and inject an event
        ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ctl.settimeout(2.0)
        ctl.sendto(json.dumps({"event": "battery_low", "remaining": 0.1}).encode(), ("127.0.0.1", srv.control_port))
        assert json.loads(ctl.recv(65535))["ok"] is True
        ctl.sendto(json.dumps({"query": "state"}).encode(), ("127.0.0.1", srv.control_port))
        state = json.loads(ctl.recv(65535))["state"]
        assert state["battery"] == pytest.approx(0.1, abs=0.01) and state["landed_state"] == 1
        ctl.sendto(json.dumps({"event": "meteor"}).encode(), ("127.0.0.1", srv.control_port))
        assert json.loads(ctl.recv(65535))["ok"] is False
        ctl.close()
        st, _ = _gcs(gcs, mav, "SYS_STATUS")
        assert st.battery_remaining == 10
    finally:
        srv.stop()
        gcs.close()
    assert srv.error is None
    assert math.isfinite(srv.world.t_s)


def test_manual_control_stick_overrides_offboard_per_com_rc_override():
    from sitl.mavlink_px4 import Px4Endpoint
    from sitl.world import World

    for bits, expected in ((2, "POSCTL"), (0, "OFFBOARD")):
        w = World(SCENARIO, seed=0)
        ep = Px4Endpoint(w, "udpin://127.0.0.1:0", None)
        try:
            w.set_param("COM_RC_OVERRIDE", bits)
            w.arm()
            w.takeoff(3.0)
            w.run_until(5.0)
            for _ in range(25):
                w.send_velocity_ned((0, 0, 0), 0)
                w.step(0.05)
            assert w.set_mode("OFFBOARD") == 0
            m = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            centred = m.manual_control_encode(1, 0, 0, 500, 0, 0)
            moved = m.manual_control_encode(1, 600, 0, 500, 0, 0)
            for msg in (centred, moved):
                ep.handle(ep.companion, mavlink.MAVLink(None).decode(bytearray(msg.pack(m))))
                if msg is centred:
                    assert w.vehicle_state.mode == "OFFBOARD" and w.autopilot.rc_available
            assert w.vehicle_state.mode == expected
        finally:
            ep.close()


def test_px4_direction_stub_sends_to_a_listening_mavsdk():
    """PX4 SITL's default direction: the vehicle sends to the port MAVSDK listens on (udpin://)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    srv = server(mavlink_url=f"udpout://127.0.0.1:{port}")

    async def scenario():
        mav = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        await mav.add_any_connection(f"udpin://127.0.0.1:{port}")
        try:
            system = await mav.first_autopilot(timeout_s=10.0)
            assert system is not None
            assert await ParamAsync(system).get_param_int("COM_OBL_RC_ACT") == 0
        finally:
            mav.destroy()

    try:
        asyncio.run(scenario())
    finally:
        srv.stop()
    assert srv.error is None
