"""Safety pieces: limits and NaN guard (property tests), the box, battery, OFFBOARD latch, parameter audit, deadman."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from companion.adapters.autopilot import AUDIT_PARAMS, FakeAutopilot
from companion.messages import Setpoint
from companion.safety import (
    Deadman, OffboardWatch, audit_parameters, battery_level, box_excess_m, box_filter, limit_setpoint, predict_failsafes,
)
from companion.schema.safety import SafetyConfig
from sitl.scenario import available_scenarios, load_scenario
from sitl.vehicle import DEFAULT_PARAMS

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


# PX4's parameters as measured on PX4 SITL (main, 1.17-dev; COM_RC_IN_MODE 1 from its SITL start script).
PX4_SITL = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 2, "COM_RCL_EXCEPT": 0, "NAV_DLL_ACT": 0,
            "COM_DL_LOSS_T": 10.0, "COM_RC_LOSS_T": 0.5, "COM_RC_IN_MODE": 1, "COM_FAIL_ACT_T": 5.0,
            "COM_RC_OVERRIDE": 1, "COM_DLL_EXCEPT": 0}
SEA = {**PX4_SITL, "COM_OBL_RC_ACT": 5, "COM_RC_OVERRIDE": 3}
RATES = {"position": 50.0, "attitude": 50.0, "landed_state": 10.0}


def by_name(result):
    return {f.name: f for f in result.findings}


def test_px4_defaults_without_rc_refuse_the_return_that_offboard_loss_falls_through_to():
    r = audit_parameters(PX4_SITL, RATES, CFG, rc_present=False)
    assert not r.ok
    f = by_name(r)["failsafe.offboard without RC"]
    assert f.severity == "refuse"
    assert "Position is impossible without RC" in f.message and "NAV_RCL_ACT 2 (Return)" in f.message
    assert "launch point" in f.message and "water" in f.message and "COM_OBL_RC_ACT 5" in f.message
    assert by_name(r)["failsafe.rc without RC"].severity == "ok"          # RC optional when absent at arming
    assert by_name(r)["failsafe.datalink without RC"].severity == "ok"    # NAV_DLL_ACT 0
    assert by_name(r)["failsafe.rc with RC (not the case now)"].severity == "warn"


def test_px4_defaults_with_rc_refuse_the_rc_loss_return():
    r = audit_parameters(PX4_SITL, RATES, CFG, rc_present=True)
    assert not r.ok
    assert by_name(r)["failsafe.offboard with RC"].severity == "ok"       # Position: the pilot has it
    f = by_name(r)["failsafe.rc with RC"]
    assert f.severity == "refuse" and "after Hold for 5 s" in f.message and "Return" in f.message
    assert [x.name for x in r.refusals] == ["failsafe.rc with RC"]


def test_sea_setup_passes_with_and_without_rc():
    for rc in (False, True, None):
        r = audit_parameters({**SEA, "NAV_RCL_ACT": 1}, RATES, CFG, rc_present=rc)
        assert r.ok and not r.refusals, [str(f) for f in r.refusals]
    r = audit_parameters(SEA, RATES, CFG, rc_present=False)                # RC-loss Return only hypothetical
    assert r.ok and any("with RC (not the case now)" in f.name for f in r.warnings)


@pytest.mark.parametrize("changes, rc, trigger, action, delay_s", [
    ({"COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 2}, False, "offboard", "Return", 0.0),
    ({"COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 3}, False, "offboard", "Land", 0.0),
    ({"COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 1}, False, "offboard", "Hold", 0.0),
    ({"COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 0}, False, "offboard", "stale", 0.0),
    ({"COM_OBL_RC_ACT": 1, "NAV_RCL_ACT": 2}, True, "offboard", "Altitude", 0.0),
    ({"COM_OBL_RC_ACT": 2, "NAV_RCL_ACT": 2}, True, "offboard", "Stabilized", 0.0),
    ({"COM_OBL_RC_ACT": 3}, True, "offboard", "Return", 0.0),
    ({"COM_OBL_RC_ACT": 4}, False, "offboard", "Land", 0.0),
    ({"COM_OBL_RC_ACT": 5}, False, "offboard", "Hold", 0.0),
    ({"COM_OBL_RC_ACT": 6}, False, "offboard", "Terminate", 0.0),
    ({"COM_OBL_RC_ACT": 7}, True, "offboard", "Disarm", 0.0),
    ({"NAV_RCL_ACT": 2}, True, "rc", "Return", 5.0),
    ({"NAV_RCL_ACT": 3, "COM_FAIL_ACT_T": 0.0}, True, "rc", "Land", 0.0),
    ({"NAV_RCL_ACT": 2, "COM_RCL_EXCEPT": 4}, True, "rc", "none", 0.0),
    ({"NAV_RCL_ACT": 2, "COM_RC_IN_MODE": 4}, True, "rc", "none", 0.0),
    ({"NAV_RCL_ACT": 6}, True, "rc", "Disarm", 0.0),
    ({"NAV_DLL_ACT": 2}, False, "datalink", "Return", 5.0),
    ({"NAV_DLL_ACT": 1}, True, "datalink", "Hold", 0.0),
    ({"NAV_DLL_ACT": 2, "COM_DLL_EXCEPT": 4}, False, "datalink", "none", 0.0),
])
def test_failsafe_chain_cases(changes, rc, trigger, action, delay_s):
    p = next(x for x in predict_failsafes({**PX4_SITL, **changes}, rc) if x.trigger == trigger)
    assert (p.action, p.delay_s) == (action, delay_s), p.words()


def test_param_audit_rates_timeout_override_missing_and_policy():
    good = {**SEA, "NAV_RCL_ACT": 1}
    slow = audit_parameters(good, {**RATES, "position": 4.0}, CFG, rc_present=False)
    assert [f.name for f in slow.refusals] == ["rate.position"]
    long_loss = audit_parameters({**good, "COM_OF_LOSS_T": 5.0}, RATES, CFG, rc_present=False)
    assert [f.name for f in long_loss.refusals] == ["COM_OF_LOSS_T"]
    no_override = audit_parameters({**good, "COM_RC_OVERRIDE": 1}, RATES, CFG, rc_present=False)
    assert no_override.ok and [f.name for f in no_override.warnings] == ["COM_RC_OVERRIDE"]
    land = audit_parameters({**good, "COM_OBL_RC_ACT": 4}, RATES, CFG, rc_present=False)
    assert land.ok and any("into the water" in f.message for f in land.warnings)
    missing = audit_parameters({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5}, RATES, CFG, rc_present=False)
    assert not missing.ok and any("NAV_RCL_ACT could not be read" in f.message for f in missing.refusals)
    rtl = audit_parameters({**good, "COM_OBL_RC_ACT": 3}, RATES, CFG, rc_present=False)
    assert not rtl.ok and any("boat" in f.message for f in rtl.refusals)
    warn_policy = audit_parameters({**good, "COM_OBL_RC_ACT": 3}, RATES, SafetyConfig(param_audit="warn"))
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


@pytest.mark.parametrize("name", available_scenarios())
def test_every_bundled_scenario_passes_the_audit_without_rc(name):
    """The stub plays PX4 with its default parameters plus the scenario's: a bundled scenario that forgot the sea
    set-up (COM_OBL_RC_ACT 5) would be refused by the daemon before take-off (exit 3)."""
    params = {k: v for k, (v, _) in DEFAULT_PARAMS.items()}
    params.update(load_scenario(name).params)
    r = audit_parameters({k: params.get(k) for k in AUDIT_PARAMS}, RATES, CFG, rc_present=False)
    assert not r.refusals, [f.message for f in r.refusals]


@pytest.mark.parametrize("obl, rc, mode", [(5, False, "HOLD"), (4, False, "LAND"), (0, True, "POSCTL"),
                                           (0, False, "RTL"), (3, True, "RTL")])
def test_fake_autopilot_takes_the_failsafe_chains_action_on_offboard_loss(obl, rc, mode):
    """The test double resolves offboard loss like the stub and PX4 (predict_failsafes): COM_OBL_RC_ACT, and
    without RC Position falls through to NAV_RCL_ACT (2: Return).  One fresh setpoint is enough to enter OFFBOARD."""
    from companion.adapters.autopilot import FakeAutopilot, FakeParams
    from companion.messages import Setpoint
    from companion.vehicle_port import Action

    fa = FakeAutopilot(params=FakeParams(COM_OBL_RC_ACT=float(obl)), rc_present=rc)
    assert fa.perform(Action.START_OFFBOARD).accepted is False          # not armed, no setpoint
    assert fa.perform(Action.ARM).accepted
    assert fa.perform(Action.START_OFFBOARD).accepted is False          # no offboard signal
    fa.apply_setpoint(Setpoint(fa.t_s, (0.0, 0.0, -1.0), 0.0))
    assert fa.perform(Action.START_OFFBOARD).accepted and fa.mode == "OFFBOARD"
    for _ in range(9):
        fa.step(0.1)
    assert fa.mode == "OFFBOARD"                                  # 0.9 s < COM_OF_LOSS_T
    for _ in range(3):
        fa.step(0.1)
    assert fa.mode == mode
