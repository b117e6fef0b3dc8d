"""The vehicle-interface contract: every implementation of companion.vehicle_port.VehiclePort goes through the same
sequence and shows the same observable behaviour.

Implementations: FakeAutopilot (unit tests), WorldPort (the SITL World in lockstep), ReplayPort (the dry-run) and
MavsdkAutopilot (PX4 over MAVLink; here the real-time SITL stub on loopback).  The sequence, at 20 Hz of the
port's own time (simulated, replayed or real): snapshot; arm; OFFBOARD before any setpoint stream (PX4 refuses);
a NaN setpoint (refused by the port, never reaches the vehicle); 1.2 s of zero-velocity setpoints; OFFBOARD
(accepted); hand-back into Hold; forced disarm.  State changes are awaited as events (the snapshot showing them),
bounded by 3 s of the port's time.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time

import pytest

from companion.messages import Setpoint
from companion.vehicle_port import Action, ActionResult

PERIOD_S = 0.05
EXPECTED = [("arm", True), ("start_offboard", False), ("start_offboard", True), ("hand_back", True),
            ("disarm", True)]


def run_sequence(port, advance, now) -> list[tuple[str, bool]]:
    """The contract sequence (see the module docstring); returns the (action, accepted) answers."""
    answers: list[tuple[str, bool]] = []

    def settle(pred, what: str):
        for _ in range(int(3.0 / PERIOD_S)):
            s = port.snapshot()
            if s.fc is not None and pred(s):
                return s
            advance(PERIOD_S)
        raise AssertionError(f"{type(port).__name__}: never saw {what}; last {port.snapshot()}")

    def act(action: Action, force: bool = False) -> ActionResult:
        r = port.perform(action, force)
        assert isinstance(r, ActionResult) and r.action is action and isinstance(r.detail, str)
        answers.append((r.action.value, r.accepted))
        return r

    def stream(seconds: float, v=(0.0, 0.0, 0.0)):
        for _ in range(int(round(seconds / PERIOD_S))):
            port.apply_setpoint(Setpoint(now(), v, 0.0))
            advance(PERIOD_S)

    snap = settle(lambda s: s.vehicle is not None, "a first vehicle state")
    assert all(math.isfinite(c) for c in snap.vehicle.position_ned_m)
    t_first = snap.vehicle.t_s
    act(Action.ARM)
    settle(lambda s: s.fc.armed, "armed")
    act(Action.START_OFFBOARD)                       # no setpoint stream yet: refused
    assert port.snapshot().fc.flight_mode != "OFFBOARD"
    with pytest.raises(ValueError):
        port.apply_setpoint(Setpoint(now(), (float("nan"), 0.0, 0.0), 0.0))
    stream(1.2)
    act(Action.START_OFFBOARD)
    stream(0.2)
    settle(lambda s: s.fc.flight_mode == "OFFBOARD", "OFFBOARD")
    stream(0.5, (0.0, 0.0, -0.3))
    act(Action.HAND_BACK)
    settle(lambda s: s.fc.flight_mode == "HOLD", "HOLD")
    act(Action.DISARM, force=True)
    snap = settle(lambda s: not s.fc.armed, "disarmed")
    assert snap.vehicle.t_s > t_first
    return answers


def test_fake_autopilot():
    from companion.adapters.autopilot import FakeAutopilot

    fc = FakeAutopilot()
    answers = run_sequence(fc, fc.step, lambda: fc.t_s)
    assert answers == EXPECTED
    assert all(math.isfinite(c) for sp in fc.sent for c in sp.velocity_ned_m_s)  # the NaN never reached it


def test_sitl_world_port():
    from companion.adapters.sitl_world import WorldPort
    from sitl.world import World

    world = World("paper-harsh", seed=0)
    port = WorldPort(world)
    assert run_sequence(port, world.step, lambda: world.t_s) == EXPECTED


def test_replay_port():
    from companion.adapters.replay import ReplayPort
    from companion.messages import VehicleState

    states = [VehicleState(0.01 * k, (0.0, 0.0, -3.0), (0.0, 0.0, 0.0)) for k in range(1000)]
    port = ReplayPort(states)
    answers = run_sequence(port, lambda dt: port.advance_to(port.t_s + dt), lambda: port.t_s)
    assert answers == EXPECTED
    assert port.setpoints and all(sp.is_finite() for sp in port.setpoints)  # recorded, the NaN refused
    assert [r.action.value for _, r in port.actions] == [a for a, _ in EXPECTED]


@pytest.fixture()
def sitl_server():
    from sitl.scenario import load_scenario
    from sitl.server import SitlServer

    srv = SitlServer(load_scenario("calm"), mavlink_url="udpin://127.0.0.1:0", gcs_url=None, camera_port=None)
    srv.start()
    yield srv
    srv.stop()


def test_mavsdk_autopilot_against_the_sitl_stub(sitl_server):
    from companion.adapters.autopilot import MavsdkAutopilot
    from companion.config import CompanionConfig

    cfg = dataclasses.replace(CompanionConfig().autopilot, connection_url=f"udpout://127.0.0.1:{sitl_server.mavlink_port}")

    async def main():
        ap = MavsdkAutopilot(cfg)
        await ap.connect()
        await ap.wait_healthy(10.0)
        await ap.request_rates()
        try:
            # The synchronous port is used from a worker thread, as the daemon does; real time paces the stream.
            return await asyncio.to_thread(run_sequence, ap, time.sleep, time.monotonic)
        finally:
            await ap.close()

    assert asyncio.run(main()) == EXPECTED
