"""The vehicle response model used by the controller (companion.pipeline.vehicle_response): exact propagation,
dead-time prediction with the setpoints already sent, the lag inversion (R2), and the disturbance observer
(a constant bias is learnt and removed; NaN / old inputs do not corrupt it; bounded)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.bench.landing_numeric import VehicleModel, simulate_hover
from companion.pipeline.vehicle_response import ResponseCompensator, SetpointHistory, axis_responses, propagate
from companion.schema.mpc import MpcConfig

CFG = MpcConfig()
VEL = (1, 4, 7, 10)


def _euler(p, v, w, tau, h, n=20000):
    dt = h / n
    for _ in range(n):
        p += v * dt
        v += (w - v) / tau * dt
    return p, v


def test_propagate_is_the_exact_first_order_solution():
    p, v = propagate(1.0, -0.5, 2.0, 0.6, 0.7)
    pe, ve = _euler(1.0, -0.5, 2.0, 0.6, 0.7)
    assert p == pytest.approx(pe, abs=1e-4) and v == pytest.approx(ve, abs=1e-4)
    assert propagate(1.0, 0.3, 2.0, 0.0, 0.5) == (2.0, 2.0)  # no lag: velocity jumps to the input


class _Truth:
    """(R1) per axis with the config's response, fine time step, a constant disturbance d (4,)."""

    def __init__(self, cfg, d=(0.0, 0.0, 0.0, 0.0)):
        self.resp = axis_responses(cfg)
        self.d = np.asarray(d, float)
        self.x = np.zeros(12)
        self.sent: list[tuple[float, np.ndarray]] = []

    def applied(self, i, t):
        u = 0.0
        for ts, sp in self.sent[-20:]:
            if ts + self.resp[i].dead_time_s <= t + 1e-9:
                u = sp[i]
        return u

    def run(self, t0, t1, dt=0.005):
        t = t0
        while t < t1 - 1e-12:
            for i, r in enumerate(self.resp):
                w = r.gain * self.applied(i, t) + self.d[i]
                p, v = self.x[3 * i], self.x[3 * i + 1]
                self.x[3 * i], self.x[3 * i + 1] = propagate(p, v, w, r.time_constant_s, dt)
                self.x[3 * i + 2] = (w - self.x[3 * i + 1]) / r.time_constant_s
            t += dt


def test_prediction_over_the_dead_time_matches_the_vehicle():
    truth = _Truth(CFG)
    comp = ResponseCompensator(CFG)
    rng = np.random.default_rng(3)
    t = 0.0
    for _ in range(40):
        u = rng.uniform(-1.0, 1.0, 4)
        truth.sent.append((t, u))
        comp.record(t, u[:3], float(u[3]))
        truth.run(t, t + 0.05)
        t = round(t + 0.05, 9)
    # Predict, from the state now, where each axis is when a setpoint sent now reaches it.
    pred = comp.predict(truth.x.copy(), t, t)
    for i, r in enumerate(axis_responses(CFG)):
        ahead = _Truth(CFG)
        ahead.x, ahead.sent = truth.x.copy(), truth.sent
        ahead.run(t, t + r.dead_time_s)
        assert pred[3 * i] == pytest.approx(ahead.x[3 * i], abs=2e-3)
        assert pred[3 * i + 1] == pytest.approx(ahead.x[3 * i + 1], abs=2e-3)


def test_inversion_reaches_the_planned_velocity_after_one_hold():
    comp = ResponseCompensator(CFG)
    k = comp.hold_steps()
    plan = np.zeros((k + 1, 12))
    plan[0, list(VEL)] = [0.2, -0.1, 0.0, 0.05]
    plan[k, list(VEL)] = [0.35, -0.3, 0.1, 0.0]
    vel, yaw_rate = comp.setpoint(plan)
    u = [*vel, yaw_rate]
    for i, r in enumerate(axis_responses(CFG)):
        _, v = propagate(0.0, plan[0, VEL[i]], r.gain * u[i], r.time_constant_s, k * CFG.step_s)
        assert v == pytest.approx(plan[k, VEL[i]], abs=1e-9)


def _observe_run(cfg, d, seconds=20.0, nan_at=(), old_at=()):
    truth = _Truth(cfg, d)
    comp = ResponseCompensator(cfg)
    rng = np.random.default_rng(5)
    t = 0.0
    n = 0
    while t < seconds:
        measured = truth.x.copy()
        if n in nan_at:
            measured[1] = math.nan
        comp.observe(measured, t)
        if n in old_at:
            comp.observe(truth.x.copy() * 0.0 + 5.0, t - 0.3)  # an old, wrong measurement
        u = rng.uniform(-0.5, 0.5, 4)
        truth.sent.append((t, u))
        comp.record(t, u[:3], float(u[3]))
        truth.run(t, t + 0.05)
        t = round(t + 0.05, 9)
        n += 1
    return comp


def test_observer_learns_a_constant_disturbance_on_every_axis():
    d = (0.4, -0.3, 0.2, 0.1)
    comp = _observe_run(CFG, d)
    assert comp.disturbance == pytest.approx(np.array(d), abs=0.02)


def test_observer_ignores_nan_and_old_measurements():
    d = (0.4, -0.3, 0.2, 0.1)
    clean = _observe_run(CFG, d)
    dirty = _observe_run(CFG, d, nan_at=set(range(50, 400, 7)), old_at=set(range(60, 400, 11)))
    assert np.all(np.isfinite(dirty.disturbance))
    assert dirty.disturbance == pytest.approx(clean.disturbance, abs=0.02)


def test_observer_estimate_is_bounded():
    cfg = dataclasses.replace(CFG, disturbance_xy_max_m_s=0.25, disturbance_z_max_m_s=0.1,
                              disturbance_heading_max_rad_s=0.05)
    comp = _observe_run(cfg, (3.0, -3.0, 3.0, 3.0), seconds=5.0)
    assert np.all(np.abs(comp.disturbance) <= np.array([0.25, 0.25, 0.1, 0.05]) + 1e-12)
    assert comp.disturbance[0] == pytest.approx(0.25)  # saturated, not wound beyond


def test_history_keeps_only_what_the_dead_time_needs_and_ignores_bad_setpoints():
    h = SetpointHistory(keep_s=0.5)
    for k in range(100):
        h.add(0.05 * k, np.full(4, k))
    h.add(1.0, np.full(4, np.nan))
    h.add(0.1, np.zeros(4))  # older than the newest: ignored
    assert len(h) <= 13 and float(h.last()[0]) == 99.0


def test_a_constant_wind_leaves_no_steady_offset():
    """Hover at 3 m with a constant velocity-space disturbance and no autopilot integral (the worst case for
    the position loop): with the observer the steady horizontal offset is removed; without the response
    compensation (no observer) it is not."""
    wind = VehicleModel(integral_time_s=0.0, wind_ned_m_s=(0.5, -0.4, 0.2), noise_m_s=0.0)
    on = simulate_hover(CFG, 0, wind, duration_s=30.0, settle_s=20.0)
    off = simulate_hover(dataclasses.replace(CFG, response_compensation=False), 0, wind, duration_s=30.0,
                         settle_s=20.0)
    assert on["rms_m"] < 0.03
    assert off["rms_m"] > 3.0 * on["rms_m"]


def test_deck_tilt_carries_the_forecast_heave_and_the_moving_deck_frame_fits_it():
    from companion.messages import DeckForecast
    from companion.pipeline.mpc import DeckTilt, make_controller

    tt = 0.01 * np.arange(201)
    heave = 0.2 + 0.3 * tt - 0.4 * tt * tt  # NED z of the pad (m): rising deck, decelerating
    z = np.zeros(201)
    f = DeckForecast(10.0, 0.01, z, z, z, z, True, "test", heave)
    deck = DeckTilt.from_forecast(f, 10.0)
    assert deck.heave_m is not None and deck.heave_m[:101] == pytest.approx(heave[:101])
    assert DeckTilt.from_forecast(dataclasses.replace(f, heave_m=np.full(201, np.nan)), 10.0).heave_m is None
    ctrl = make_controller(CFG)
    d0, d1, d2 = ctrl._deck_motion(deck, 0.06)
    assert d0 == pytest.approx(0.2 + 0.3 * 0.06 - 0.4 * 0.06**2, abs=1e-9)
    assert d1 == pytest.approx(0.3 - 0.8 * 0.06, abs=1e-9) and d2 == pytest.approx(-0.8, abs=1e-9)


def test_landing_plan_on_a_heaving_deck_is_relative_to_the_deck():
    """Landing onto a deck rising at a constant rate: the plan handed back is in NED (its first state is the
    predicted one), it comes down to the deck (within 0.1 m, where eq. 18 counts it as on the deck) and its
    vertical speed relative to the deck there is small (the contact term J3 prices it)."""
    from companion.pipeline.mpc import DeckTilt, MpcReference, make_controller

    rate = -0.4  # deck rising at 0.4 m/s (NED z decreasing)
    t = 0.01 * np.arange(CFG.prediction_steps + 1)
    deck = DeckTilt(0.01, np.zeros(t.size), np.zeros(t.size), True, 0.0 + rate * t)
    ctrl = make_controller(dataclasses.replace(CFG, landing_contact_speed_weight=10.0))  # J3 clearly on
    state = np.zeros(12)
    state[6], state[7] = -0.4, 0.5  # 0.4 m above the deck, sinking at 0.5 m/s: 0.9 m/s towards it
    sol = ctrl.solve(state, MpcReference(np.zeros(3), 0.0, 0.0), deck, True, t_s=0.0)
    assert sol.ok and sol.landing_active
    plan = sol.predicted_states
    assert plan[0, 6] == pytest.approx(ctrl.last_predicted_state[6]) and plan[0, 7] == pytest.approx(state[7])
    height = rate * (CFG.z_response_dead_time_s + t) - plan[:, 6]
    near = np.nonzero(height < 0.1)[0]
    assert near.size, "the plan comes down to the deck within the horizon"
    assert np.all(np.abs(plan[near, 7] - rate) < 0.35)  # relative sink speed where it meets the deck
    off = make_controller(dataclasses.replace(CFG, landing_contact_speed_weight=0.0, landing_flare_weight=0.0))
    plan0 = off.solve(state, MpcReference(np.zeros(3), 0.0, 0.0), deck, True, t_s=0.0).predicted_states
    near0 = np.nonzero(rate * (CFG.z_response_dead_time_s + t) - plan0[:, 6] < 0.1)[0]
    assert near0.size and float(plan0[near0[0], 7] - rate) > 0.5  # without J3 and the flare bound: fast
