"""Lockstep SITL world: scenarios, determinism, airframe response, PX4 offboard rules, failsafes, land detector,
deck contact and touchdown scoring, events.  All on the simulation clock (fast, no sockets)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.contact import Deck, GearContact
from sitl.physics import rotation_matrix
from sitl.scenario import (DeckConfig, Scenario, ScenarioError, SeaConfig, StartConfig, VehicleConfig, WindConfig,
                           available_scenarios, load_scenario, scenario_from_dict)
from sitl.sea import DriftingSea, paper_harsh, scenario_sea
from sitl.vehicle import IN_AIR, LANDING, ON_GROUND, TAKEOFF
from sitl.world import World

CALM = Scenario(name="test-calm", sea=SeaConfig(model="calm"), wind=WindConfig(mean_m_s=0.0))


def flying(scenario: Scenario = CALM, seed: int = 0, alt_m: float = 5.0) -> World:
    w = World(scenario, seed=seed)
    assert w.arm() == 0
    assert w.takeoff(alt_m) == 0
    w.run_until(alt_m / 1.5 + 4.0)
    assert w.vehicle_state.mode == "HOLD"
    return w


def stream(w: World, seconds: float, vel=(0.0, 0.0, 0.0), yaw_rate: float = 0.0, dt: float = 0.05) -> None:
    t_end = w.t_s + seconds
    while w.t_s < t_end - 1e-9:
        assert w.send_velocity_ned(vel, yaw_rate)
        w.step(dt)


def test_bundled_scenarios_load():
    names = available_scenarios()
    for required in ("calm", "paper-harsh", "extreme", "pilot-takeover", "link-loss", "battery-low", "tag-occlusion"):
        assert required in names
    for n in names:
        sc = load_scenario(n)
        assert sc.name == n
        World(sc).step(0.1)


@pytest.mark.parametrize("data, needle", [
    ({"name": "x", "wind": {"mean_m_s": 30.0}}, "wind.mean_m_s"),
    ({"name": "x", "sea": {"model": "tsunami"}}, "sea.model"),
    ({"name": "x", "vehicle": {"mass": 1.0}}, "vehicle.mass"),
    ({"name": "x", "events": [{"t_s": 1.0, "type": "meteor"}]}, "events[0].type"),
    ({"name": "x", "events": [{"t_s": 1.0, "type": "link_loss"}]}, "events[0].duration_s"),
    ({"name": "x", "params": {"NOPE": 1}}, "params.NOPE"),
    ({"name": "x", "camera": {"fps": "fast"}}, "camera.fps"),
    ({"description": "no name"}, "name"),
])
def test_scenario_errors_name_the_key(data, needle):
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data, "file.yaml")
    assert "file.yaml" in str(exc.value) and needle in str(exc.value)


def test_cli_bad_scenario_exit_code_2(capsys):
    from sitl.cli import main

    assert main(["run", "--scenario", "no-such-scenario"]) == 2
    assert "no-such-scenario" in capsys.readouterr().err


def test_same_seed_same_trajectory_and_different_seed_differs():
    sc = load_scenario("paper-harsh")

    def run(seed):
        w = World(sc, seed=seed)
        w.arm()
        w.takeoff(4.0)
        w.run_until(6.0)
        stream(w, 1.2)
        assert w.set_mode("OFFBOARD") == 0
        traj = []
        for k in range(60):
            w.send_velocity_ned((math.sin(0.1 * k), 0.5, 0.0), 0.2)
            w.step(0.05)
            v = w.vehicle_state
            traj.append(v.position_ned_m + (v.roll_rad, w.deck_state.roll_rad))
        return np.array(traj)

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-3


def test_velocity_step_response_is_realistic():
    w = flying()
    stream(w, 1.2)
    assert w.set_mode("OFFBOARD") == 0
    t0 = w.t_s
    ts, vy, roll = [], [], []
    for _ in range(200):
        w.send_velocity_ned((0.0, 2.0, 0.0), 0.0)
        w.step(0.05)
        v = w.vehicle_state
        ts.append(w.t_s - t0)
        vy.append(v.velocity_ned_m_s[1])
        roll.append(v.roll_rad)
    ts, vy, roll = map(np.array, (ts, vy, roll))
    t63 = ts[np.argmax(vy >= 0.63 * 2.0)]
    assert 0.25 <= t63 <= 1.5, t63            # a multirotor, not a point mass and not a slug
    assert vy.max() < 2.0 * 1.3                # bounded overshoot
    # As PX4 on SIH (its linear drag against MPC_XY_VEL_P_ACC): a fast rise to a plateau below the command, then
    # the integrator's slow creep towards it (PX4 recording: 0.87 of the step after 6 s).
    assert 0.85 * 2.0 < vy[-20:].mean() < 2.0 and vy[-1] > vy[-20]
    assert roll.max() > math.radians(3.0)      # it tilts right (positive roll) to accelerate east
    assert np.all(np.abs(roll) <= math.radians(w.scenario.vehicle.tilt_max_deg) + 1e-6)


def test_body_frame_velocity_is_rotated_by_yaw():
    sc = dataclasses.replace(CALM, start=StartConfig(on_deck=True, yaw_deg=90.0))
    w = flying(sc)
    for _ in range(30):
        w.send_velocity_body((1.0, 0.0, 0.0), 0.0)
        w.step(0.05)
    assert w.set_mode("OFFBOARD") == 0
    for _ in range(80):
        w.send_velocity_body((1.0, 0.0, 0.0), 0.0)
        w.step(0.05)
    v = w.vehicle_state.velocity_ned_m_s
    # forward at yaw 90° = east (at 0.8–1 of the command after 4 s: PX4 on SIH creeps up to it, see the step test)
    assert 0.8 < v[1] < 1.05 and abs(v[0]) < 0.1


def test_yaw_rate_setpoint_is_tracked():
    w = flying()
    stream(w, 1.2)
    w.set_mode("OFFBOARD")
    y0 = w.vehicle_state.yaw_rad
    stream(w, 2.0, yaw_rate=0.5)
    assert abs(w.vehicle_state.body_rates_rad_s[2] - 0.5) < 0.05
    assert math.remainder(w.vehicle_state.yaw_rad - y0, 2 * math.pi) > 0.7


def test_offboard_entry_needs_an_offboard_signal_younger_than_com_of_loss_t():
    """PX4's rule (commander offboardCheck): OFFBOARD can run while the last offboard setpoint is younger than
    COM_OF_LOSS_T — one setpoint right before the request is enough (MAVSDK's own pattern)."""
    w = flying()
    assert w.set_mode("OFFBOARD") == 2                 # nothing received: DENIED, "no offboard signal"
    w.send_velocity_ned((0, 0, 0), 0)
    w.step(1.2)                                        # older than COM_OF_LOSS_T (1 s)
    assert w.set_mode("OFFBOARD") == 2
    w.send_velocity_ned((0, 0, 0), 0)
    assert w.set_mode("OFFBOARD") == 0                 # a fresh setpoint: accepted at once
    assert w.vehicle_state.mode == "OFFBOARD"


def test_nan_setpoint_is_rejected():
    w = flying()
    assert not w.send_velocity_ned((float("nan"), 0, 0), 0.0)
    assert w.autopilot.setpoints_rejected == 1


@pytest.mark.parametrize("action, rc, expected", [(5, False, "HOLD"), (4, False, "LAND"), (3, False, "RTL"),
                                                 (0, False, "RTL"), (1, False, "RTL"), (0, True, "POSCTL"),
                                                 (1, True, "ALTCTL")])
def test_offboard_loss_resolves_like_px4(action, rc, expected):
    """Offboard loss is PX4's mode fallback: COM_OBL_RC_ACT at once (no COM_FAIL_ACT_T hold); the manual modes need
    RC, without it NAV_RCL_ACT (default 2, Return) decides."""
    w = flying()
    w.set_param("COM_OBL_RC_ACT", action)
    w.autopilot.rc_available = rc
    stream(w, 0.3)
    assert w.set_mode("OFFBOARD") == 0
    stream(w, 1.0, vel=(0.5, 0, 0))
    t_stop = w.t_s
    w.run_until(t_stop + 0.9)
    assert w.vehicle_state.mode == "OFFBOARD"          # within COM_OF_LOSS_T = 1 s: still offboard
    w.run_until(t_stop + 1.1)
    assert w.vehicle_state.mode == expected            # at once: a mode fallback is not delayed
    assert w.autopilot.failsafe == "offboard_loss"


def test_offboard_loss_without_rc_and_nav_rcl_act_disabled_stays_in_offboard():
    w = flying()
    w.set_param("NAV_RCL_ACT", 0)
    stream(w, 0.3)
    assert w.set_mode("OFFBOARD") == 0
    stream(w, 0.5, vel=(0.5, 0, 0))
    w.run_until(w.t_s + 2.0)
    assert w.vehicle_state.mode == "OFFBOARD" and w.autopilot.failsafe == "offboard_loss"
    # still flying the last setpoint (PX4's velocity loop plateaus at ~0.75-0.85 of it; stopped would be ~0)
    assert w.vehicle_state.velocity_ned_m_s[0] > 0.3


@pytest.mark.parametrize("rcl, except_bits, rc_at_arming, expected", [
    (2, 0, True, "RTL"), (3, 0, True, "LAND"), (1, 0, True, "HOLD"), (2, 4, True, "OFFBOARD"),
    (0, 0, True, "OFFBOARD"), (2, 0, False, "OFFBOARD")])
def test_rc_loss_resolves_like_px4(rcl, except_bits, rc_at_arming, expected):
    """RC loss: NAV_RCL_ACT after Hold for COM_FAIL_ACT_T; ignored in OFFBOARD with COM_RCL_EXCEPT bit 2, and no
    failsafe at all when there was no RC at arming."""
    w = World(CALM, seed=1)
    w.set_param("NAV_RCL_ACT", rcl)
    w.set_param("COM_RCL_EXCEPT", except_bits)
    w.set_param("COM_FAIL_ACT_T", 0.5)
    if rc_at_arming:
        w.autopilot.set_rc(0.0, True)
    assert w.arm() == 0 and w.takeoff(3.0) == 0
    w.run_until(8.0)
    stream(w, 0.3)
    assert w.set_mode("OFFBOARD") == 0
    w.inject("rc_loss")
    t0 = w.t_s
    t_end = t0 + 0.4
    while w.t_s < t_end:
        stream(w, 0.05)
    assert w.vehicle_state.mode in ("HOLD", "OFFBOARD")  # during COM_FAIL_ACT_T: Hold (or nothing)
    while w.t_s < t0 + 1.0:
        stream(w, 0.05)
    assert w.vehicle_state.mode == expected


def test_datalink_loss_acts_only_with_nav_dll_act_and_a_ground_station_seen():
    w = flying()
    w.set_param("NAV_DLL_ACT", 2)
    w.set_param("COM_DL_LOSS_T", 2.0)
    w.set_param("COM_FAIL_ACT_T", 0.0)
    stream(w, 0.3)
    assert w.set_mode("OFFBOARD") == 0
    stream(w, 3.0)
    assert w.vehicle_state.mode == "OFFBOARD"          # no GCS ever seen: nothing to lose
    w.autopilot.on_gcs_heartbeat(w.t_s)
    stream(w, 1.5)
    assert w.vehicle_state.mode == "OFFBOARD"
    stream(w, 1.0)
    assert w.vehicle_state.mode == "RTL" and w.autopilot.failsafe == "datalink_loss"


def test_takeoff_land_landed_states_and_auto_disarm():
    w = World(CALM, seed=1)
    seen = []

    def note():
        s = w.vehicle_state.landed_state
        if not seen or seen[-1] != s:
            seen.append(s)

    note()
    w.arm()
    w.takeoff(3.0)
    for _ in range(120):
        w.step(0.05)
        note()
    w.land()
    for _ in range(300):
        w.step(0.05)
        note()
        if not w.vehicle_state.armed:
            break
    assert seen == [ON_GROUND, TAKEOFF, IN_AIR, LANDING, ON_GROUND]
    assert not w.vehicle_state.armed                   # COM_DISARM_LAND
    td = w.touchdown
    assert td is not None and td.success
    assert 0.3 < td.sink_speed_m_s < 1.2               # MPC_LAND_SPEED 0.7 m/s relative to a gently heaving deck
    assert td.offset_m < 0.3


def test_vehicle_rests_on_the_deck_and_moves_with_it():
    w = World(load_scenario("paper-harsh"), seed=2)
    for _ in range(100):
        w.step(0.05)
        v, d = w.vehicle_state, w.deck_state
        feet = np.asarray(v.position_ned_m) + w.contact.feet_body @ rotation_matrix(v.roll_rad, v.pitch_rad, v.yaw_rad).T
        heights = [d.height_above(f) for f in feet]
        assert max(abs(h) for h in heights) < 1e-6     # all four feet on the tilted deck plane
    assert w.vehicle_state.on_deck and w.vehicle_state.landed_state == ON_GROUND


def test_touchdown_record_on_a_steep_deck_is_a_failure():
    sea = DriftingSea(paper_harsh(0, max_tilt_rad=0.5))
    deck = Deck(DeckConfig(), sea)
    ts = np.arange(0, 300, 0.05)
    tilts = np.array([deck.state(t).tilt_rad for t in ts])
    t_steep = float(ts[np.argmax(tilts > math.radians(24))])
    contact = GearContact(VehicleConfig(), deck)
    d = deck.state(t_steep)
    R = np.eye(3)
    above = d.centre_ned_m + np.array([0.0, 0.0, -2.0])
    assert contact.check(t_steep - 0.01, d, above, (0, 0, 1.0), R) is None
    rec = None
    for k in range(400):
        p = d.centre_ned_m + np.array([0.0, 0.0, -2.0 + 0.01 * k])
        rec = contact.check(t_steep + 0.01 * k * 0.0, d, p, (0, 0, 1.0), R)
        if rec:
            break
    assert rec is not None
    assert rec.deck_tilt_rad > math.radians(20) and not rec.success
    assert rec.vehicle_deck_angle_rad == pytest.approx(rec.deck_tilt_rad, abs=1e-6)


def test_world_marks_a_steep_touchdown_as_crash():
    sc = dataclasses.replace(load_scenario("extreme"), wind=WindConfig())
    w = flying(sc, seed=4, alt_m=3.0)
    stream(w, 1.1)
    w.set_mode("OFFBOARD")
    # hover in OFFBOARD until the deck will be steep when a 1.5 m/s drop from 3 m arrives (~2 s: the true sea
    # model as a test oracle), then drop
    for _ in range(4000):
        if w.deck.state(w.t_s + 2.0).tilt_rad > math.radians(26):
            break
        stream(w, 0.02, dt=0.02)
    for _ in range(200):
        w.send_velocity_ned((0, 0, 1.5), 0.0)
        w.step(0.02)
        if w.touchdown:
            break
    td = w.touchdown
    assert td is not None
    assert td.deck_tilt_rad > math.radians(20) and not td.success
    assert w.crashed and not w.vehicle_state.armed
    assert td.sink_speed_m_s > 0.5


def test_wind_is_bounded_and_seeded():
    sc = dataclasses.replace(CALM, wind=WindConfig(mean_m_s=10.0, gust_std_m_s=4.0, gust_tau_s=1.0, max_m_s=12.0))
    w = World(sc, seed=3)
    speeds = []
    for _ in range(500):
        w.step(0.1)
        speeds.append(math.sqrt(sum(c * c for c in w.wind_ned_m_s)))
    assert max(speeds) <= 12.0 + 1e-9
    assert np.std(speeds) > 0.5


def test_hover_in_strong_wind_holds_position_and_drains_battery():
    # 8 m/s: inside the SIH airframe's envelope (its drag 1 /s needs atan(8/g) = 39° of tilt; MPC_TILTMAX_AIR 45°
    # holds at most g·tan 45° / 1 /s ≈ 9.8 m/s of steady wind)
    sc = dataclasses.replace(CALM, wind=WindConfig(mean_m_s=8.0, from_deg=270.0, gust_std_m_s=1.0))
    w = flying(sc)
    b0 = w.battery.remaining
    w.run_until(w.t_s + 5.0)
    p0 = w.vehicle_state.position_ned_m
    track = []
    for _ in range(200):
        w.step(0.1)
        track.append(w.vehicle_state.position_ned_m)
    v = w.vehicle_state
    # PX4-like position hold against the wind: no drift (the mean stays put); SIH's drag turns each 1 m/s gust into
    # 1 m/s² of push, so the instantaneous excursions reach about a metre
    assert math.dist(np.mean(track, axis=0), p0) < 0.5 and max(math.dist(p, p0) for p in track) < 2.0
    assert v.roll_rad < -math.radians(5)                  # leaning west into a wind from the west
    assert w.battery.remaining < b0


def test_drifting_sea_reduces_to_the_base_sea_and_rates_match():
    base = paper_harsh(5)
    ds = DriftingSea(base)
    t = np.linspace(0, 100, 37)
    m = base.sample(t)
    got = np.array([ds.state(x)[:3] for x in t])
    assert np.allclose(got[:, 0], m.roll_rad) and np.allclose(got[:, 1], m.pitch_rad) and np.allclose(got[:, 2], m.heave_m)
    drift = scenario_sea("paper-harsh", 5, 28.6, 1.0, 120.0, 0.05, 0.2)
    for x in (3.0, 50.0, 333.3):
        h = 1e-4
        num = (np.array(drift.state(x + h)[:3]) - np.array(drift.state(x - h)[:3])) / (2 * h)
        assert np.allclose(num, drift.state(x)[3:], atol=1e-5)
        assert np.allclose(drift._state_scalar(x), drift._state_vector(x))
    assert np.max(np.abs(np.array([drift.state(x)[0] for x in t]) - m.roll_rad)) > 0.01


@settings(max_examples=25, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-2, 2), st.floats(-1, 1), st.integers(0, 2**16))
def test_setpoints_never_exceed_limits(vx, vy, vz, r, seed):
    w = World(CALM, seed=seed)
    w.autopilot.landed = False
    w.contact.detach()
    w.autopilot.armed = True
    stream(w, 1.1, vel=(vx * 5, vy * 5, vz * 2), yaw_rate=r * 10)
    w.set_mode("OFFBOARD")
    stream(w, 0.5, vel=(vx * 5, vy * 5, vz * 2), yaw_rate=r * 10)
    v = w.vehicle_state
    assert all(math.isfinite(c) for c in v.position_ned_m + v.velocity_ned_m_s)
    assert math.degrees(math.acos(math.cos(v.roll_rad) * math.cos(v.pitch_rad))) <= w.params["MPC_TILTMAX_AIR"] + 1e-6


def test_events_pilot_takeover_and_battery_low():
    sc = dataclasses.replace(CALM, params={"COM_LOW_BAT_ACT": 3}, events=())
    w = flying(sc)
    stream(w, 1.2)
    w.set_mode("OFFBOARD")
    w.inject("pilot_takeover", mode="POSCTL")
    assert w.vehicle_state.mode == "POSCTL" and w.autopilot.rc_available
    w.set_mode("HOLD")
    w.inject("battery_low", remaining=0.06)
    w.step(0.1)
    assert w.vehicle_state.mode == "RTL"
    assert any("Critical battery" in m for _, m in w.autopilot.messages)


def test_event_windows_from_scenario():
    sc = scenario_from_dict({"name": "ev", "sea": {"model": "calm"}, "link": {"latency_s": 0.02}, "events": [
        {"t_s": 1.0, "type": "link_loss", "duration_s": 1.0},
        {"t_s": 3.0, "type": "packet_loss", "duration_s": 1.0, "fraction": 0.3},
        {"t_s": 3.5, "type": "latency", "duration_s": 1.0, "latency_s": 0.2},
        {"t_s": 1.5, "type": "tag_occlusion", "duration_s": 1.0, "fraction": 0.6}]}, "inline")
    w = World(sc)
    w.run_until(0.9)
    assert w.link_impairment() == (False, 0.0, 0.02) and w.occlusion_fraction() == 0.0
    w.run_until(1.6)
    assert w.link_impairment()[0] is True and w.occlusion_fraction() == 0.6
    w.run_until(3.2)
    assert w.link_impairment() == (False, 0.3, 0.02)
    w.run_until(3.7)
    assert w.link_impairment() == (False, 0.3, pytest.approx(0.22))
    w.run_until(5.0)
    assert w.link_impairment() == (False, 0.0, 0.02) and w.occlusion_fraction() == 0.0
    assert load_scenario("link-loss").events[0].type == "link_loss"


def test_coming_down_beside_the_deck_ditches():
    w = flying(CALM, alt_m=3.0)
    stream(w, 1.2, vel=(0.0, 2.0, 0.0))
    w.set_mode("OFFBOARD")
    stream(w, 4.0, vel=(0.0, 2.0, 0.0))                  # 8+ m east: beside the 6 m deck
    stream(w, 8.0, vel=(0.0, 0.0, 1.0))
    assert w.touchdown is None
    assert w.ditched and w.crashed and not w.vehicle_state.armed
    assert w.vehicle_state.position_ned_m[2] == pytest.approx(w.scenario.deck.freeboard_m)


def _land_detect_delay(name: str, seed: int) -> float:
    sc = dataclasses.replace(load_scenario(name), wind=WindConfig())
    w = World(sc, seed=seed)
    w.arm()
    w.takeoff(3.0)
    w.run_until(6 + seed * 3.3)
    w.land()
    for _ in range(3000):
        w.step(0.02)
        if w.touchdown and w.vehicle_state.landed_state == ON_GROUND:
            return w.t_s - w.touchdown.t_s
    raise AssertionError("never detected as landed")


def test_land_detector_needs_a_quiet_second_and_a_rough_deck_delays_it():
    assert _land_detect_delay("calm", 0) == pytest.approx(1.0, abs=0.05)    # LNDMC_TRIG_TIME
    assert _land_detect_delay("extreme", 3) > 2.0                           # deck motion above LNDMC_* limits


def test_a_hop_after_touchdown_rests_on_the_deck_again_without_a_new_record():
    """After touchdown the gear must be ARM_HEIGHT_M above the deck before a new touchdown counts; coming back down
    sooner (a hop, or a disarm just after a small lift-off) continues the same contact instead of falling through the
    deck into the water."""
    w = flying()
    stream(w, 0.3)
    assert w.set_mode("OFFBOARD") == 0
    while not w.contact.attached:
        stream(w, 0.05, vel=(0.0, 0.0, 0.5))
        assert w.t_s < 60.0
    assert len(w.touchdowns) == 1
    stream(w, 0.15, vel=(0.0, 0.0, -1.0))                # a hop: lifts off a few centimetres
    assert not w.contact.attached
    assert w.deck_state.height_above(w.vehicle_state.position_ned_m) < 0.3 + 0.15
    w.disarm(force=True)                                 # motors off: it drops back
    w.run_until(w.t_s + 2.0)
    assert w.contact.attached and not w.ditched and not w.crashed
    assert len(w.touchdowns) == 1


def test_deck_clearance_shortcut_changes_no_landing(monkeypatch):
    """World._clear_through_step skips the sea evaluation while the deck provably cannot be reached within the
    substep; a whole landing is bit-identical with the shortcut disabled (the contact check then runs at every
    substep near the deck, as before)."""
    from companion.commands.sim import run_lockstep
    from companion.config import CompanionConfig
    from sitl.world import World

    def land():
        r = run_lockstep(CompanionConfig(), "paper-harsh", seed=2, duration_s=60.0, camera=False)
        return r["touchdown"], r["sim_time_s"], r["phases"]

    fast = land()
    calls = []
    monkeypatch.setattr(World, "_clear_through_step", lambda self: calls.append(1) or False)
    slow = land()
    assert calls and fast[0] is not None
    assert fast == slow
