"""Safety pieces: limits and NaN guard (property tests), the box, battery, OFFBOARD latch, parameter audit, deadman."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
from hypothesis import given, settings, strategies as st

from companion.adapters.autopilot import FakeAutopilot
from companion.messages import Setpoint
from companion.safety import (
    Deadman, OffboardWatch, audit_parameters, battery_level, box_excess_m, box_filter, limit_setpoint,
)
from companion.schema.safety import SafetyConfig

CFG = SafetyConfig()
anyfloat = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.floats(-50, 50))


@settings(max_examples=200, deadline=None)
@given(vx=anyfloat, vy=anyfloat, vz=anyfloat, r=anyfloat)
def test_limited_setpoint_is_finite_and_within_limits(vx, vy, vz, r):
    out = limit_setpoint(Setpoint(1.0, (vx, vy, vz), r), CFG).setpoint
    assert out.is_finite()
    assert math.hypot(*out.velocity_ned_m_s[:2]) <= CFG.horizontal_speed_max_m_s + 1e-9
    assert abs(out.velocity_ned_m_s[2]) <= CFG.vertical_speed_max_m_s + 1e-12
    assert abs(out.yaw_rate_rad_s) <= CFG.yaw_rate_max_rad_s + 1e-12
    if not all(math.isfinite(c) for c in (vx, vy, vz, r)):
        assert out.velocity_ned_m_s == (0.0, 0.0, 0.0) and out.yaw_rate_rad_s == 0.0


def test_limit_keeps_horizontal_direction():
    out = limit_setpoint(Setpoint(0.0, (6.0, 8.0, 0.2), 0.1), CFG)
    vx, vy, _ = out.setpoint.velocity_ned_m_s
    assert math.isclose(math.hypot(vx, vy), 3.0) and math.isclose(vy / vx, 8.0 / 6.0)
    assert out.flags == ("h_speed",)


def test_box_removes_outward_components_only():
    pad = (0.0, 0.0, 0.0)
    pos = (CFG.box_half_width_m + 1.0, 0.0, -3.0)
    out = box_filter(Setpoint(0.0, (1.0, 0.5, 0.0), 0.0), pos, pad, CFG)
    assert out.setpoint.velocity_ned_m_s == (0.0, 0.5, 0.0) and "box_xy" in out.flags
    back = box_filter(Setpoint(0.0, (-1.0, 0.5, 0.0), 0.0), pos, pad, CFG)
    assert back.setpoint.velocity_ned_m_s == (-1.0, 0.5, 0.0)
    high = (0.0, 0.0, -(CFG.box_height_m + 1.0))
    assert box_filter(Setpoint(0.0, (0.0, 0.0, -1.0), 0.0), high, pad, CFG).setpoint.velocity_ned_m_s[2] == 0.0
    assert box_excess_m(pos, pad, CFG) == 1.0 and box_excess_m((1.0, 1.0, -2.0), pad, CFG) == 0.0


def test_battery_levels():
    assert battery_level(0.9, CFG) == "ok"
    assert battery_level(0.2, CFG) == "reserve"
    assert battery_level(0.05, CFG) == "critical"
    assert battery_level(float("nan"), CFG) == "unknown"


def test_offboard_watch_latches_until_new_command():
    w = OffboardWatch()
    assert not w.update("POSCTL", True)  # not engaged yet: no trip
    w.expect_offboard()
    assert not w.update("OFFBOARD", True)
    assert w.update("POSCTL", True) and w.tripped
    w.expect_offboard()  # ignored while tripped
    assert not w.update("OFFBOARD", True) and w.tripped
    w.new_command()
    w.expect_offboard()
    assert not w.update("OFFBOARD", True) and w.engaged
    w.release()  # we leave on purpose: no trip
    assert not w.update("HOLD", True) and not w.tripped


def test_param_audit_refuses_return_at_sea_and_slow_streams():
    good = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5, "COM_RC_OVERRIDE": 3}
    rates = {"position": 50.0, "attitude": 50.0, "landed_state": 10.0}
    assert audit_parameters(good, rates, CFG).ok and not audit_parameters(good, rates, CFG).refusals
    rtl = audit_parameters({**good, "COM_OBL_RC_ACT": 3}, rates, CFG)
    assert not rtl.ok and any("boat" in f.message for f in rtl.refusals)
    slow = audit_parameters(good, {**rates, "position": 4.0}, CFG)
    assert [f.name for f in slow.refusals] == ["rate.position"]
    long_loss = audit_parameters({**good, "COM_OF_LOSS_T": 5.0}, rates, CFG)
    assert [f.name for f in long_loss.refusals] == ["COM_OF_LOSS_T"]
    no_override = audit_parameters({**good, "COM_RC_OVERRIDE": 1}, rates, CFG)
    assert no_override.ok and [f.name for f in no_override.warnings] == ["COM_RC_OVERRIDE"]
    land = audit_parameters({**good, "COM_OBL_RC_ACT": 4}, rates, CFG)
    assert land.ok and land.warnings
    missing = audit_parameters({}, rates, CFG)
    assert {f.name for f in missing.refusals} == {"COM_OF_LOSS_T", "COM_OBL_RC_ACT"}
    warn_policy = audit_parameters({**good, "COM_OBL_RC_ACT": 3}, rates, SafetyConfig(param_audit="warn"))
    assert warn_policy.ok and warn_policy.refusals


def test_deadman_zeroes_then_hands_back_with_an_injected_clock():
    now = [0.0]
    calls: list[str] = []
    d = Deadman(CFG, lambda: calls.append("zero"), lambda: calls.append("hold"), clock=lambda: now[0])
    assert d.check() == "idle"
    d.kick()
    now[0] = CFG.deadman_s * 0.9
    assert d.check() == "armed" and calls == []
    d.kick()
    now[0] += CFG.deadman_s + 0.01
    assert d.check() == "zeroing" and calls == ["zero"]
    d.kick()  # a late setpoint does not un-trip it
    assert d.tripped
    now[0] += CFG.deadman_handback_s
    assert d.check() == "handed_back" and calls[-1] == "hold"
    n = len(calls)
    now[0] += 10
    d.check()
    assert len(calls) == n, "acted again after handing back"
    d.reset()  # a new operator command
    assert not d.tripped and d.check() == "idle"
    d.kick()
    now[0] += CFG.deadman_s + 0.01
    assert d.check() == "zeroing" and d.trips == 2


def test_deadman_thread_acts_on_the_fake_autopilot_when_the_loop_stalls():
    fc = FakeAutopilot()
    fc.armed = True
    fc.mode = "OFFBOARD"
    fc.apply_setpoint(Setpoint(0.0, (2.0, 0.0, 0.0), 0.0))
    cfg = SafetyConfig(deadman_s=0.05, deadman_handback_s=0.2)
    d = Deadman(cfg, lambda: fc.send_setpoint_threadsafe(Setpoint(0.0, (0.0, 0.0, 0.0), 0.0)), fc.hold_threadsafe)
    d.start()
    try:
        d.kick()
        done = threading.Event()
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and d.state != "handed_back":
            done.wait(0.01)
    finally:
        d.stop()
    assert d.state == "handed_back"
    assert fc.sent[-1].velocity_ned_m_s == (0.0, 0.0, 0.0)
    assert fc.mode == "HOLD"
    assert np.allclose(fc._sp.velocity_ned_m_s, 0.0)
