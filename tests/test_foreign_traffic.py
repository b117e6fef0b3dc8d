"""The daemon's MAVLink receive side on a real autopilot's network: besides the autopilot, the companion link carries
other components' traffic (PX4 forwards it).  A second stub — a raw pymavlink sender on loopback UDP — plays them
against the MAVSDK adapter while the SITL stub plays the autopilot: a ground station, a camera, another companion on
the vehicle's system id, a component impersonating the autopilot's ids, a vehicle of another system, malformed and
truncated frames, duplicated and reordered packets.

Every kind sends what would change the daemon's picture if it were believed (armed, OFFBOARD, a position 100 m away,
an empty battery).  The adapter's vehicle state and FC status must stay the autopilot's, each kind must be counted, and
each must be reported once in the event log.  Synchronisation is on events: a test waits until the adapter has
counted the foreign messages (or, for frames MAVSDK itself drops, until a sentinel sent after them was counted)."""

from __future__ import annotations

import asyncio
import dataclasses
import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.adapters.autopilot import MavsdkAutopilot, SourceFilter, is_autopilot_heartbeat
from companion.config import CompanionConfig
from udp_ports import free_udp_port

pytestmark = pytest.mark.timeout(120)

ARMED_OFFBOARD = (mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16)



class Link:
    """The SITL stub (the autopilot) sending to the adapter's udpin port, the adapter, and its event log."""

    def __init__(self):
        from sitl.scenario import Scenario, SeaConfig
        from sitl.server import SitlServer

        self.port = free_udp_port()
        self.srv = SitlServer(Scenario(name="foreign", sea=SeaConfig(model="calm")),
                              mavlink_url=f"udpout://127.0.0.1:{self.port}", gcs_url=None, camera_port=None).start()
        self.events: list[str] = []
        cfg = dataclasses.replace(CompanionConfig().autopilot, connection_url=f"udpin://127.0.0.1:{self.port}",
                                  connect_timeout_s=15.0)
        self.ap = MavsdkAutopilot(cfg, on_event=self.events.append)

        async def up():
            await self.ap.connect()
            await self.ap.wait_healthy(10.0)
        asyncio.run(up())
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.tx.bind(("127.0.0.1", 0))

    def send(self, sysid: int, compid: int, *msgs, raw: bytes | None = None) -> None:
        mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        for m in msgs:
            self.tx.sendto(m.pack(mav), ("127.0.0.1", self.port))
        if raw is not None:
            self.tx.sendto(raw, ("127.0.0.1", self.port))

    def wait(self, pred, what: str, timeout_s: float = 10.0) -> None:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if pred():
                return
            time.sleep(0.01)
        raise AssertionError(f"timed out waiting for {what}; ignored={self.ap.source_filter.ignored}")

    def ignored(self, reason: str) -> int:
        return self.ap.source_filter.ignored.get(reason, 0)

    def assert_unchanged(self) -> None:
        """The adapter's picture is the autopilot's: disarmed on the deck in Hold, where the stub says it is."""
        truth = self.srv.world.vehicle_state
        st = self.ap.status.get().value
        v = self.ap.vehicle.get().value
        assert not st.armed and st.flight_mode == "HOLD", st
        assert st.battery_fraction > 0.5, st
        assert all(abs(a - b) < 0.5 for a, b in zip(v.position_ned_m, truth.position_ned_m)), (v, truth)
        assert self.ap.source_filter.component_id == 1 and self.ap.target_component == 1

    def notices(self, text: str) -> int:
        return sum(text in e for e in self.events)

    def close(self) -> None:
        asyncio.run(self.ap.close())
        self.tx.close()
        self.srv.stop()


@pytest.fixture(scope="module")
def link():
    ln = Link()
    yield ln
    ln.close()
    assert ln.srv.error is None


def lies(mav_type: int, autopilot: int):
    """Messages that would make the daemon believe in an armed vehicle in OFFBOARD, 100 m away, battery empty."""
    m = mavlink.MAVLink(None)
    return (m.heartbeat_encode(mav_type, autopilot, *ARMED_OFFBOARD, mavlink.MAV_STATE_ACTIVE),
            m.local_position_ned_encode(10 ** 8, 100.0, 100.0, -50.0, 5.0, 5.0, 0.0),
            m.sys_status_encode(0, 0, 0, 0, 10000, 0, 3, 0, 0, 0, 0, 0, 0),
            m.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR))


def flood(link: Link, sysid: int, compid: int, mav_type: int, autopilot: int, reason: str, n: int = 20) -> None:
    """Send ``n`` rounds of lies; wait until they were counted (a component of the vehicle's system: every message;
    another system: MAVSDK keeps its traffic apart, the adapter notes the system) and check nothing changed."""
    before = link.ignored(reason)
    for _ in range(n):
        link.send(sysid, compid, *lies(mav_type, autopilot))
    if reason == "other_system":
        link.wait(lambda: sysid in link.ap.source_filter.other_systems, f"system {sysid} noted")
        n_pos = link.ap.rates.snapshot().get("LOCAL_POSITION_NED", 0)   # and the lies had their chance to land:
        link.wait(lambda: link.ap.rates.snapshot().get("LOCAL_POSITION_NED", 0) > n_pos + 5, "autopilot telemetry")
    else:
        link.wait(lambda: link.ignored(reason) >= before + 4 * n, f"{4 * n} {reason} messages counted")
    link.assert_unchanged()


def test_the_autopilot_is_chosen_from_its_vehicle_heartbeat(link):
    link.assert_unchanged()
    assert link.notices("system 1 component 1 chosen") == 1


def test_ground_station_traffic_is_ignored_and_reported_once(link):
    flood(link, 255, 190, mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, "other_system")
    assert link.notices("ignoring system 255") == 1


def test_camera_on_the_vehicle_is_ignored_and_reported_once(link):
    flood(link, 1, mavlink.MAV_COMP_ID_CAMERA, mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID,
          "other_component")
    assert link.notices(f"ignoring component {mavlink.MAV_COMP_ID_CAMERA} of system 1") == 1


def test_another_companion_on_the_same_system_id_is_ignored(link):
    flood(link, 1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER2, mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
          mavlink.MAV_AUTOPILOT_INVALID, "other_component")
    assert link.notices(f"ignoring component {mavlink.MAV_COMP_ID_ONBOARD_COMPUTER2} of system 1") == 1


def test_a_companion_impersonating_the_autopilots_ids_is_not_believed(link):
    """The bug seen on PX4 SITL: the stub's follower heartbeated as 1/1, ONBOARD_CONTROLLER, autopilot INVALID, and
    the daemon took it for the autopilot (fc_armed flickering, OFFBOARD 'left')."""
    before = link.ignored("impersonating_heartbeat")
    m = mavlink.MAVLink(None)
    for _ in range(20):
        link.send(1, 1, m.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4))
    link.wait(lambda: link.ignored("impersonating_heartbeat") >= before + 20, "20 impersonating heartbeats")
    link.assert_unchanged()
    assert link.notices("with the autopilot's ids 1/1") == 1


def test_a_vehicle_of_another_system_is_ignored(link):
    flood(link, 2, 1, mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, "other_system")
    assert link.notices("ignoring system 2 ") == 1


def test_malformed_and_truncated_frames_change_nothing(link):
    m = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    good = m.local_position_ned_encode(10 ** 8, 100.0, 100.0, -50.0, 5.0, 5.0, 0.0).pack(m)
    bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1] ^ 0xFF])
    hb = m.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, *ARMED_OFFBOARD, 4).pack(m)
    frames = [good[: len(good) // 2], bad_crc, hb[:-3], b"\xfd", b"\xfe\xff" + bytes(300),
              bytes(range(256)), struct.pack("<B", 0xFD) + bytes([255]) + bytes(20), b""]
    for _ in range(10):
        for f in frames:
            link.send(1, 1, raw=f)
    sentinel_before = link.ignored("other_component")
    # Sentinels after the garbage, on the same socket (a truncated frame may swallow the first bytes that follow it:
    # MAVLink parsers read a byte stream per sender: a frame claiming 255 payload bytes eats up to ~280 bytes that
    # follow it, then the parser resynchronises on a later start byte).
    for _ in range(40):
        link.send(1, 77, mavlink.MAVLink(None).heartbeat_encode(mavlink.MAV_TYPE_GIMBAL, 8, 0, 0, 4))
    link.wait(lambda: link.ignored("other_component") > sentinel_before, "the sentinel behind the garbage")
    link.assert_unchanged()
    n = link.ap.rates.snapshot().get("LOCAL_POSITION_NED", 0)
    link.wait(lambda: link.ap.rates.snapshot().get("LOCAL_POSITION_NED", 0) > n + 5, "telemetry still flowing")


def test_duplicated_and_reordered_packets_are_dropped(link):
    """Datagrams with the autopilot's own ids but an old or repeated time_boot_ms (a duplicate, or a reordered
    packet) would move the vehicle back in time: dropped and counted."""
    m = mavlink.MAVLink(None)
    before = link.ignored("stale_or_duplicate")
    for k in range(20):
        last = link.ap.source_filter._last_boot_ms["LOCAL_POSITION_NED"]   # the last position accepted
        boot = last if k % 2 == 0 else max(0, last - 400)       # duplicate of the latest stamp / 0.4 s old
        link.send(1, 1, m.local_position_ned_encode(boot, 100.0, 100.0, -50.0, 5.0, 5.0, 0.0))
    link.wait(lambda: link.ignored("stale_or_duplicate") >= before + 20, "20 stale/duplicate packets")
    link.assert_unchanged()
    assert link.notices("duplicated or reordered") == 1


def test_source_filter_rules_without_a_network():
    f = SourceFilter(1)
    assert f.check("LOCAL_POSITION_NED", 1, 1, {"time_boot_ms": 5}) == (False, None)  # before any HEARTBEAT:
    assert f.check("LOCAL_POSITION_NED", 1, 1, {"time_boot_ms": 6}) == (False, None)  # counted, not reported
    assert f.component_id is None
    assert f.check("HEARTBEAT", 1, 1, {"type": 18, "autopilot": 8})[0] is False     # not a vehicle: not chosen
    ok, note = f.check("HEARTBEAT", 1, 1, {"type": 2, "autopilot": 12})
    assert ok and "chosen" in note and f.component_id == 1
    assert f.check("LOCAL_POSITION_NED", 1, 1, {"time_boot_ms": 20000})[0]
    assert not f.check("LOCAL_POSITION_NED", 1, 1, {"time_boot_ms": 20000})[0]     # duplicate
    assert not f.check("LOCAL_POSITION_NED", 1, 1, {"time_boot_ms": 19600})[0]     # reordered
    assert f.check("LOCAL_POSITION_NED", 1, 1, {"time_boot_ms": 20020})[0]
    assert f.check("LOCAL_POSITION_NED", 1, 1, {"time_boot_ms": 50})[0]            # FC reboot: time restarts
    assert not f.check("HEARTBEAT", 1, 191, {"type": 2, "autopilot": 12})[0]       # another component
    assert not f.check("HEARTBEAT", 3, 1, {"type": 2, "autopilot": 12})[0]         # another system
    assert not f.check("HEARTBEAT", 1, 1, {"type": 6, "autopilot": 8})[0]          # a GCS with 1/1
    assert f.ignored == {"before_autopilot": 3, "stale_or_duplicate": 2, "other_component": 1, "other_system": 1,
                         "impersonating_heartbeat": 1}
    assert is_autopilot_heartbeat(2, 12) and not is_autopilot_heartbeat(30, 12) and not is_autopilot_heartbeat(2, 8)
