"""The touchdown terms of the landing MPC: the flare bound (soft glide slope on the planned sink speed relative to
the deck, :mod:`companion.pipeline.mpc.landing_solver`), the contact plane kept when the plan is made relative to a
heaving deck (:mod:`companion.pipeline.mpc.response`), and the deck heave track (:mod:`companion.pipeline.heave`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.pipeline.heave import HeaveTrack
from companion.pipeline.mpc import DeckTilt, MpcNe, MpcReference, landing_objective, make_controller
from companion.pipeline.mpc.landing_solver import flare_excess
from companion.schema.mpc import MpcConfig

CFG = MpcConfig()
MP, MC = CFG.prediction_steps, CFG.control_steps
FLARE = dataclasses.replace(CFG, landing_flare_weight=1000.0, landing_touchdown_speed_m_s=0.3,
                            landing_flare_rate_1_s=2.0)


def _state(z, vz):
    s = np.zeros(12)
    s[6], s[7] = z, vz
    return s


def _flat_deck(heave=None, roll=0.0):
    return DeckTilt(0.01, np.full(MP + 1, roll), np.zeros(MP + 1), True, heave)


@pytest.mark.parametrize("height, vz, scale", [(0.6, 1.5, 3.0), (0.3, 1.0, 30.0), (1.2, 0.5, 40.0)])
def test_flare_objective_and_gradient_match_the_independent_evaluation(height, vz, scale):
    ctrl = MpcNe(FLARE)
    tilt = np.full(MP + 1, 0.1)
    sol = ctrl.solve(_state(-height, vz), MpcReference(np.zeros(3), 0.0, 0.0), DeckTilt(0.01, tilt, tilt), True)
    assert sol.landing_active
    problem = ctrl.last_landing_problem
    solver = ctrl.landing_solver
    solver.setup(problem.x0, problem.z_ref_m, problem.u0, problem.deck_z_m, problem.tilt_weight)
    rng = np.random.default_rng(int(height * 100))
    active = 0
    for _ in range(3):
        y = rng.normal(size=MC) * scale
        grad = np.zeros(MC)
        value = solver._objective(y, grad)
        assert value == pytest.approx(landing_objective(FLARE, problem, solver.M @ y), rel=1e-10)
        x = ctrl.axes[2].F @ problem.x0 + ctrl.axes[2].G @ (solver.M @ y)
        active += int(flare_excess(FLARE, problem.deck_z_m - x[:MP], x[MP: 2 * MP]).max() > 0.0)
        eps = 1e-6 * max(1.0, scale)
        num = np.array([(solver._objective(y + eps * e, np.zeros(0)) - solver._objective(y - eps * e, np.zeros(0)))
                        / (2 * eps) for e in np.eye(MC)])
        np.testing.assert_allclose(grad, num, rtol=1e-5, atol=1e-5 * (1 + np.abs(grad).max()))
    assert active > 0, "the bound binds for some of the sampled plans"


def _contact_speed(cfg, height=0.6, vz=1.5, roll=0.1):
    """Planned sink speed where the ideal closed loop (the vehicle flies the plan) meets a still deck rolled by
    ``roll`` (rad) over the whole horizon (J2 presses for a quick passage through the barrier)."""
    ctrl = MpcNe(cfg)
    state = _state(-height, vz)
    t = 0.0
    for _ in range(60):
        sol = ctrl.solve(state, MpcReference(np.zeros(3), 0.0, 0.0), _flat_deck(roll=roll), True, t_s=t)
        assert sol.ok and sol.landing_active
        nxt = sol.predicted_states[5]
        if nxt[6] >= 0.0:  # crossed the deck (z = 0) within this tick: interpolate the speed at contact
            seg = sol.predicted_states[:6]
            k = int(np.argmax(seg[:, 6] >= 0.0))
            a, b = seg[k - 1], seg[k]
            f = -a[6] / (b[6] - a[6])
            return float(a[7] + f * (b[7] - a[7]))
        state = nxt.copy()
        t += 0.05
    raise AssertionError("no contact within 3 s")


def test_flare_bound_brings_a_fast_dive_down_to_the_touchdown_speed():
    """A dive at 1.5 m/s from 0.6 m with J2 pressing (the deck at 0.1 rad): without the bound the plan meets the
    deck fast (0.8 m/s here); with it, at about the touchdown speed landing_touchdown_speed_m_s (0.31 m/s)."""
    base = dataclasses.replace(CFG, landing_flare_weight=0.0, landing_contact_speed_weight=0.0)
    fast = _contact_speed(base)
    soft = _contact_speed(dataclasses.replace(FLARE, landing_contact_speed_weight=0.0))
    assert fast > 0.7
    assert soft < FLARE.landing_touchdown_speed_m_s + 0.15
    assert soft > 0.05  # it lands, it does not hover


def test_plan_relative_to_a_heaving_deck_keeps_the_contact_plane_of_the_reference():
    """The mission's deck height is the gear-contact plane (pad minus gear height); with a heave forecast (pad
    centre z) the MPC's deck must stay that plane moved on with the deck, not jump to the pad centre."""
    ctrl = make_controller(FLARE)
    gear = 0.15
    rate = -0.2  # deck rising at 0.2 m/s
    heave = rate * 0.01 * np.arange(MP + 1)
    state = _state(-1.0, 0.0)
    ctrl.solve(state, MpcReference(np.zeros(3), 0.0, -gear), _flat_deck(heave), True, t_s=0.0)
    problem = ctrl.last_landing_problem
    assert problem is not None
    expected = -gear + rate * CFG.z_response_dead_time_s
    assert problem.deck_z_m == pytest.approx(expected, abs=1e-3)


def test_heave_track_extrapolates_a_sea_heave_better_than_holding_the_last_pose():
    t = np.arange(0.0, 20.0, 1.0 / 30.0)
    heave = 0.28 * np.sin(2 * np.pi * 0.095 * t + 0.3) + 0.08 * np.sin(2 * np.pi * 0.15 * t + 1.1)
    rng = np.random.default_rng(0)
    track = HeaveTrack(window_s=1.5, max_extrapolation_s=1.5)
    err_fit, err_hold = [], []
    for k, (tk, zk) in enumerate(zip(t, heave + rng.normal(0.0, 0.005, t.size))):
        track.update(tk, zk)
        if tk > 5.0 and k % 15 == 0 and tk + 0.6 < t[-1]:
            j = k + 18  # 0.6 s ahead
            err_fit.append(track.at(t[j]) - heave[j])
            err_hold.append(zk - heave[j])
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    assert rms(err_fit) < 0.03
    assert rms(err_fit) < 0.3 * rms(err_hold)


def test_heave_track_needs_a_span_holds_beyond_the_extrapolation_limit_and_ignores_bad_poses():
    track = HeaveTrack(window_s=1.0, max_extrapolation_s=0.5)
    assert track.at(0.0) is None
    for k in range(10):
        track.update(0.01 * k, 0.0)  # 10 poses over 0.09 s: too short a span
    assert track.at(0.1) is None
    track.reset()
    for k in range(31):
        track.update(k / 30.0, 0.1 * (k / 30.0))  # deck sinking at 0.1 m/s over 1 s
    track.update(0.5, 5.0)  # out of order: ignored
    track.update(1.1, float("nan"))  # non-finite: ignored
    assert track.at(1.0) == pytest.approx(0.1, abs=1e-9)
    assert track.at(1.4) == pytest.approx(0.14, abs=1e-9)
    assert track.at(1.5) == pytest.approx(0.15, abs=1e-9)
    assert track.at(3.0) == pytest.approx(0.15, abs=1e-9)  # held at the limit
    with pytest.raises(ValueError):
        HeaveTrack(window_s=0.0, max_extrapolation_s=1.0)


def _heave(t):
    return 0.25 * np.sin(0.6 * t + 0.4)


def _landing_decks(cfg):
    """Drive the mission harness (deck heaving by _heave) into LAND; the DeckTilt and time of every landing tick."""
    from companion.messages import DeckPose
    from test_mission_harness import Harness, PController

    class Recording(PController):
        def __init__(self):
            super().__init__()
            self.decks = []

        def solve(self, state, reference, deck, landing, t_s=None, state_t_s=None):
            if landing and deck is not None:
                self.decks.append((t_s, deck, reference.deck_z_ned_m))
            return super().solve(state, reference, deck, landing, t_s, state_t_s)

    class HeaveHarness(Harness):
        def deck_pose(self, t):
            p = super().deck_pose(t)
            return DeckPose(p.t_s, (p.position_ned_m[0], p.position_ned_m[1], _heave(t)), p.roll_rad, p.pitch_rad,
                            p.yaw_rad, p.tilt_rad)

    ctrl = Recording()
    h = HeaveHarness(cfg=cfg, controller=ctrl, ready_after_n=30)
    h.run(40.0, until_phase="LAND")
    h.run(2.0)
    assert ctrl.decks, "no landing tick"
    return ctrl.decks


def test_core_gives_the_mpc_the_deck_heave_track_while_landing():
    """In LAND the deck's motion over the horizon comes from the heave track of the pad poses (the tilt forecast
    has none) and the deck height is the track's current value minus the gear height; with the track off
    (heave_fit_window_s 0) the MPC gets no heave."""
    from companion.config import CompanionConfig

    base = CompanionConfig()
    decks = _landing_decks(base)
    gear = base.mission.gear_height_m
    for t, deck, deck_z in decks[-10:]:
        assert deck.heave_m is not None
        k = np.arange(0, 60)
        np.testing.assert_allclose(deck.heave_m[k], _heave(t + 0.01 * k), atol=0.02)
        assert deck_z == pytest.approx(_heave(t) - gear, abs=0.02)
    off = dataclasses.replace(base, mission=dataclasses.replace(base.mission, heave_fit_window_s=0.0))
    assert all(deck.heave_m is None for _, deck, _ in _landing_decks(off))


def test_tilt_lead_prices_each_planned_instant_with_the_tilt_that_much_later():
    cfg = dataclasses.replace(FLARE, landing_tilt_lead_s=0.3)
    t = 0.01 * np.arange(MP + 1)
    roll = 0.2 - 0.25 * t  # crossing zero at 0.8 s
    deck = DeckTilt(0.01, roll, np.zeros(MP + 1), True)
    for lead in (0.0, 0.3):
        ctrl = make_controller(dataclasses.replace(cfg, landing_tilt_lead_s=lead))
        ctrl.solve(_state(-1.5, 0.0), MpcReference(np.zeros(3), 0.0, 0.0), deck, True, t_s=0.0)
        w = ctrl.last_landing_problem.tilt_weight
        shift = CFG.z_response_dead_time_s + lead
        expected = CFG.alpha_landing * np.interp(t[1:] + shift, t, roll) ** 2
        np.testing.assert_allclose(w, expected, rtol=1e-6, atol=1e-9)


def test_lockstep_landing_touches_down_softly_and_centred(tmp_path):
    """The daemon's tick against the SITL world (lockstep, true deck + noise, paper-harsh seed 0): the shipped
    flare bound and tilt lead land at a sink speed relative to the deck of 0.34 m/s (0.45 m/s without them, the
    landing modes on), under 10°, within 0.15 m of the pad centre."""
    from companion.commands.sim import run_lockstep
    from companion.config import CompanionConfig

    base = CompanionConfig()
    report = run_lockstep(base, "paper-harsh", seed=0, duration_s=200.0, camera=False)
    assert report["landed"] and report["attempts"] == 1, report
    td = report["touchdown"]
    assert td["sink_m_s"] <= 0.5 and td["tilt_deg"] < 10.0 and td["offset_m"] <= 0.15, td
    paper = dataclasses.replace(base, mpc=dataclasses.replace(base.mpc, landing_flare_weight=0.0,
                                                              landing_tilt_lead_s=0.0))
    report0 = run_lockstep(paper, "paper-harsh", seed=0, duration_s=200.0, camera=False)
    assert report0["landed"], report0
    assert report0["touchdown"]["sink_m_s"] > td["sink_m_s"] + 0.05
