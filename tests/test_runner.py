"""The tick runner: one action dispatch in the code base, hand-back commands zero velocity first, the exit rule,
one landing-report shape, the precise deck tilt, and the two forecaster drivers computing the same forecast."""

from __future__ import annotations

import math
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from companion.adapters.autopilot import FakeAutopilot
from companion.config import CompanionConfig
from companion.core import Core
from companion.messages import DeckObservation, deck_tilt_rad
from companion.mission import Phase
from companion.runner import TickInputs, TickRunner, format_report, landing_report
from companion.vehicle_port import Action
from test_mission_harness import OracleForecaster, PController
from sitl.sea import paper_harsh

ROOT = Path(__file__).resolve().parent.parent


def test_actions_reach_a_vehicle_in_exactly_one_place():
    calls = []  # calls of a port's perform outside the ports themselves (companion/adapters)
    for path in sorted((ROOT / "companion").rglob("*.py")):
        if path.parent.name == "adapters":
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if re.search(r"\.perform\(", line) and "def perform" not in line:
                calls.append((str(path.relative_to(ROOT)), line.strip()))
    dispatch = [c for c in calls if "port.perform(" in c[1]]
    assert [f for f, _ in dispatch] == ["companion/runner.py"], calls
    # Everyone else goes through TickRunner.perform.
    assert all("runner.perform" in line or f == "companion/runner.py" for f, line in calls), calls


def _runner(**kw):
    cfg = CompanionConfig()
    fc = FakeAutopilot()
    core = Core(cfg, OracleForecaster(paper_harsh(0), ready_after_n=5), PController(), autostart=True)
    events = []
    return TickRunner(cfg, core, fc, on_event=lambda t, e: events.append((t, e)), **kw), fc, events


def test_hand_back_commands_zero_velocity_then_hold():
    runner, fc, events = _runner()
    fc.perform(Action.ARM)
    fc.mode = "OFFBOARD"
    res = runner.perform(Action.HAND_BACK, 1.0)
    assert res.accepted and fc.mode == "HOLD"
    assert fc.sent[-1].velocity_ned_m_s == (0.0, 0.0, 0.0) and fc.commands[-1][1] is Action.HAND_BACK
    assert [e for _, e in events] == ["action: hand_back", "action hand_back: accepted"]


def test_refused_action_result_is_typed_and_logged():
    runner, fc, events = _runner()
    res = runner.perform("start_offboard", 0.5)  # the str enum: the mission's strings still work
    assert res.action is Action.START_OFFBOARD and not res.accepted and "not armed" in res.detail
    assert events[-1][1].startswith("action start_offboard: NOT accepted")


def test_exit_rule_lingers_in_a_terminal_phase_and_honours_max_duration():
    runner, _, _ = _runner(linger_s=1.0, max_duration_s=100.0)
    runner.tick(TickInputs(0.0))
    runner.core.mission.phase = Phase.DONE
    assert runner.exit_reason(10.0, stand_down_final=False) is None
    ex = runner.exit_reason(11.0, stand_down_final=False)
    assert ex is not None and ex.mission_over and "DONE" in ex.reason
    runner.core.mission.phase = Phase.STAND_DOWN  # a pilot took over: the operator may restart
    assert runner.exit_reason(20.0, stand_down_final=False) is None
    assert runner.exit_reason(22.0, stand_down_final=True) is None  # lingering
    assert runner.exit_reason(23.5, stand_down_final=True).mission_over
    runner.core.mission.phase = Phase.ALIGN
    ex = runner.exit_reason(100.0, stand_down_final=False)
    assert ex is not None and not ex.mission_over and "max duration" in ex.reason


def test_the_tick_never_sends_after_the_deadman_acted():
    runner, fc, _ = _runner()
    fc.perform(Action.ARM)
    for k in range(30):
        fc.step(0.05)
        res = runner.tick(TickInputs(fc.t_s, deadman_tripped=k >= 20))
    assert res.output.setpoint is not None or res.output.phase == "STAND_DOWN"
    assert not res.sent and all(sp.t_s < 20 * 0.05 + 1e-9 for sp in fc.sent)


def test_one_landing_report_shape_for_lockstep_and_realtime():
    summary = {"final_phase": "DONE", "attempts": 1, "phase_durations_s": {"LAND": 3.0}, "ticks": 10,
               "touchdown": {"reason": "landed state", "time_since_ready_s": 4.0, "time_since_first_ready_s": 9.5}}
    td = [{"deck_tilt_deg": 3.0, "sink_m_s": 0.4, "sink_speed_m_s": 0.4, "offset_m": 0.1, "success": True,
           "vehicle_deck_angle_deg": 2.0}]
    a = landing_report(summary, td, "calm", "lockstep", None)
    b = landing_report({**summary, "overruns": 2, "deadman_trips": 0}, td, "calm", "realtime", "/x")
    assert a.keys() == b.keys() and a["touchdown"].keys() == b["touchdown"].keys() and a["loop"].keys() == b["loop"].keys()
    assert a["landed"] and a["touchdown"]["time_since_ready_s"] == 4.0
    assert a["touchdown"]["time_since_first_ready_s"] == 9.5
    assert "9.5 s after the forecast was first ready (4.0 s into the ready streak it landed in)" in format_report(a)
    assert not landing_report(summary, [], "calm", "lockstep", None)["landed"]  # no touchdown seen by the simulator
    assert a["touchdown"]["contacts"] == 1 and a["touchdown"]["worst_tilt_deg"] == 3.0
    # a lift-off after an unconfirmed first contact and a second contact at 24 deg: the report says so
    two = landing_report(summary, td + [dict(td[0], deck_tilt_deg=24.0, success=False)], "calm", "lockstep", None)
    assert two["touchdown"]["tilt_deg"] == 3.0 and two["touchdown"]["contacts"] == 2
    assert two["touchdown"]["worst_tilt_deg"] == 24.0
    assert "WARNING: 2 contacts" in format_report(two)


def test_deck_tilt_is_precise_near_zero_and_agrees_with_the_rotation():
    from companion.pipeline.geometry import rpy_to_matrix

    for r, p in ((1e-9, 0.0), (0.0, 3e-9), (0.1, -0.2), (0.3, 0.25)):
        R = rpy_to_matrix(r, p, 0.7)
        ref = math.atan2(math.hypot(R[0, 2], R[1, 2]), R[2, 2])
        assert deck_tilt_rad(r, p) == pytest.approx(ref, rel=1e-12, abs=1e-15)
    assert deck_tilt_rad(1e-9, 0.0) == pytest.approx(1e-9, rel=1e-9)  # arccos(cos r cos p) gives 0 here
    assert math.acos(math.cos(1e-9)) == 0.0
    arr = deck_tilt_rad(np.array([0.1, 0.2]), np.array([0.0, 0.1]))
    assert arr.shape == (2,) and arr[0] == pytest.approx(0.1)


def test_threaded_and_inline_forecaster_drivers_compute_the_same_forecast():
    """Same update rule: fed the same observations, the threaded driver (once its thread caught up) and the inline
    one hand the core the same forecast."""
    from companion.forecast_driver import InlineForecaster, ThreadedForecaster
    from companion.pipeline.forecaster import make_forecaster

    cfg = CompanionConfig().forecast
    sea = paper_harsh(2)
    t = np.arange(0.0, 20.0, 1 / 30)
    m = sea.sample(t)
    obs = [DeckObservation(float(ti), float(r), float(p), float(h))
           for ti, r, p, h in zip(t, m.roll_rad, m.pitch_rad, m.heave_m)]
    inline = InlineForecaster(make_forecaster, cfg)
    clock_now = [0.0]
    threaded = ThreadedForecaster(make_forecaster, cfg, clock=lambda: clock_now[0], refresh_s=1e9)
    try:
        for o in obs:
            inline.update(o)
            threaded.update(o)
        f_inline = inline.forecast(obs[-1].t_s)
        done = threading.Event()
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end and not done.is_set():
            try:
                f_thr = threaded.forecast(obs[-1].t_s)
                if f_thr.t0_s == obs[-1].t_s:
                    done.set()
                    break
            except LookupError:
                pass
            time.sleep(0.01)
        assert done.is_set(), "the forecaster thread never caught up"
    finally:
        threaded.stop()
    assert f_thr.t0_s == f_inline.t0_s and f_thr.ready == f_inline.ready and inline.ready == threaded.ready
    # The thread may have fed its batches in several parts: the estimators are sequential, so the result is the same.
    assert np.allclose(f_thr.roll_rad, f_inline.roll_rad, atol=1e-9)
    assert np.allclose(f_thr.pitch_rad, f_inline.pitch_rad, atol=1e-9)
