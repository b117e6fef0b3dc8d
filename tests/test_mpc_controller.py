"""MPC-NE controller: quadratic axes vs an independent least-squares oracle, analytic gradients, the landing
behaviour (wait above h_d under high tilt, descend into a zero-tilt window), limits under random inputs,
fallbacks, determinism, the deck-forecast adapter and the standard baseline."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from companion.bench.landing_reference import solve_landing_reference
from companion.messages import DeckForecast
from companion.pipeline import landing_cost, uav_model
from companion.pipeline.mpc import (
    DeckTilt,
    MpcNe,
    MpcReference,
    StandardMpc,
    landing_objective,
    make_controller,
)
from companion.schema.mpc import MpcConfig

CFG = MpcConfig()
MP, MC = CFG.prediction_steps, CFG.control_steps


def _state(x=0.0, y=0.0, z=-2.0, vx=0.0, vy=0.0, vz=0.0, heading=0.0):
    s = np.zeros(12)
    s[[0, 1, 3, 4, 6, 7, 9]] = [x, vx, y, vy, z, vz, heading]
    return s


def _deck(roll, pitch=None, step=0.01):
    roll = np.broadcast_to(np.asarray(roll, float), (MP + 1,)).copy()
    pitch = np.zeros(MP + 1) if pitch is None else np.broadcast_to(np.asarray(pitch, float), (MP + 1,)).copy()
    return DeckTilt(step, roll, pitch)


def _impulse_matrix(mp, mc, row):
    """Response of state component ``row`` (0 p, 1 v, 2 a) at steps 1..Mp to each of the Mc inputs, built
    from the plain recursion (independent of the lifted matrices under test)."""
    g = np.zeros((mp, mc))
    for j in range(mc):
        u = np.zeros((mc, 4))
        u[j, 0] = 1.0
        g[:, j] = uav_model.simulate(np.zeros(12), u, CFG.step_s, mp)[1:, row]
    return g


@pytest.fixture(scope="module")
def stacked():
    """Independent stacked model of one axis: response to x0 and to the inputs, rows [p; v; a]."""
    gs = [_impulse_matrix(MP, MC, r) for r in range(3)]
    fs = []
    for r in range(3):
        f = np.zeros((MP, 3))
        for k in range(3):
            x0 = np.zeros(12)
            x0[k] = 1.0
            f[:, k] = uav_model.simulate(x0, np.zeros((MC, 4)), CFG.step_s, MP)[1:, r]
        fs.append(f)
    return np.vstack(fs), np.vstack(gs)


def _oracle(stacked, x0, p_ref, u0, w, t):
    """Unconstrained J1 minimiser by numpy.linalg.lstsq on the stacked least-squares problem."""
    f, g = stacked
    sw = np.sqrt(np.concatenate([np.full(MP, w[0]), np.full(MP, w[1]), np.full(MP, w[2])]))
    r = np.concatenate([np.full(MP, p_ref), np.zeros(2 * MP)])
    d = np.eye(MC) - np.eye(MC, k=-1)
    a = np.vstack([sw[:, None] * g, math.sqrt(t) * d])
    rhs = np.concatenate([-sw * (f @ x0 - r), math.sqrt(t) * u0 * np.eye(MC)[0]])
    return np.linalg.lstsq(a, rhs, rcond=None)[0]


def test_quadratic_axes_match_the_least_squares_oracle(stacked):
    rng = np.random.default_rng(3)
    cfg = CFG
    for _ in range(5):
        ctrl = MpcNe(cfg)
        state = _state(x=rng.uniform(-0.3, 0.3), y=rng.uniform(-0.3, 0.3), z=-2.0 + rng.uniform(-0.2, 0.2),
                       vx=rng.uniform(-0.1, 0.1), heading=rng.uniform(-0.2, 0.2))
        ref = MpcReference(np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), -2.0]), rng.uniform(-0.2, 0.2), 0.0)
        sol = ctrl.solve(state, ref, None, False)
        assert sol.ok and sol.status == "off"
        w_xy = (cfg.xy_position_weight, cfg.xy_velocity_weight, cfg.xy_acceleration_weight)
        w_z = (cfg.z_position_weight, cfg.z_velocity_weight, cfg.z_acceleration_weight)
        w_h = (cfg.heading_position_weight, cfg.heading_velocity_weight, cfg.heading_acceleration_weight)
        cases = [(0, ref.position_ned_m[0], w_xy, cfg.xy_input_rate_weight),
                 (1, ref.position_ned_m[1], w_xy, cfg.xy_input_rate_weight),
                 (2, ref.position_ned_m[2], w_z, cfg.z_input_rate_weight),
                 (3, ref.heading_rad, w_h, cfg.heading_input_rate_weight)]
        for axis, p_ref, w, t in cases:
            expected = _oracle(stacked, state[3 * axis: 3 * axis + 3], p_ref, 0.0, w, t)
            np.testing.assert_allclose(sol.inputs[:, axis], expected, rtol=1e-6, atol=1e-6 * (1 + np.abs(expected).max()))


def _axis_objective(ctrl, axis, x0, p_ref, u0, u):
    ax = ctrl.axes[axis]
    _, jq, js = ax.cost(x0, p_ref, u0, u)
    return jq + js


def test_binding_limits_give_the_exact_constrained_optimum():
    """A 3 m step makes the soft v/a limits and the jerk bounds bind; the projected-Newton result must match a
    tight independent L-BFGS-B solve of the same convex piecewise-quadratic problem."""
    ctrl = MpcNe(CFG)
    x0 = np.array([-3.0, 0.0, 0.0])
    u, iterations, status = ctrl.axes[2].solve(x0, 0.0, 0.0)
    assert status.startswith("projected_newton") and iterations > 0
    um = ctrl.axes[2].u_max
    assert np.all(np.abs(u) <= um + 1e-12)
    res = minimize(lambda v: _axis_objective(ctrl, 2, x0, 0.0, 0.0, v), np.clip(u + 0.5, -um, um), method="L-BFGS-B",
                   bounds=[(-um, um)] * MC, options={"maxiter": 20000, "maxfun": 200000, "ftol": 1e-15, "gtol": 1e-10})
    ours = _axis_objective(ctrl, 2, x0, 0.0, 0.0, u)
    assert ours <= res.fun * (1 + 1e-6)
    x = ctrl.axes[2].F @ x0 + ctrl.axes[2].G @ u
    assert np.abs(x[MP: 2 * MP]).max() > CFG.vertical_velocity_max_m_s  # the limit is soft and binds


def _landing_problem(height=1.4, vz=0.0, tilt=0.2, cfg=CFG):
    ctrl = MpcNe(cfg)
    sol = ctrl.solve(_state(z=-height, vz=vz), MpcReference(np.zeros(3), 0.0, 0.0), _deck(tilt, 0.5 * tilt), True)
    assert sol.landing_active
    return ctrl, ctrl.last_landing_problem


@pytest.mark.parametrize("contact_weight", [0.0, 3.0])
@pytest.mark.parametrize("height, scale", [(1.4, 0.5), (1.2, 5.0), (0.3, 30.0)])
def test_landing_objective_gradient_matches_finite_differences(height, scale, contact_weight):
    cfg = dataclasses.replace(CFG, landing_contact_speed_weight=contact_weight)
    ctrl, problem = _landing_problem(height, cfg=cfg)
    solver = ctrl.landing_solver
    solver.setup(problem.x0, problem.z_ref_m, problem.u0, problem.deck_z_m, problem.tilt_weight)
    rng = np.random.default_rng(int(height * 10))
    for _ in range(3):
        y = rng.normal(size=MC) * scale
        grad = np.zeros(MC)
        value = solver._objective(y, grad)
        # The solver's objective equals the independent evaluation of J1_z + J2 (+ J3).
        assert value == pytest.approx(landing_objective(cfg, problem, solver.M @ y), rel=1e-10)
        eps = 1e-6 * max(1.0, scale)
        num = np.array([(solver._objective(y + eps * e, np.zeros(0)) - solver._objective(y - eps * e, np.zeros(0)))
                        / (2 * eps) for e in np.eye(MC)])
        np.testing.assert_allclose(grad, num, rtol=1e-5, atol=1e-5 * (1 + np.abs(grad).max()))


def _close_loop(ctrl, state, deck_fn, seconds, landing=True):
    """Ideal-model closed loop at 20 Hz (the vehicle flies the predicted trajectory); returns states."""
    out = [state.copy()]
    t = 0.0
    while t < seconds - 1e-9:
        sol = ctrl.solve(state, MpcReference(np.zeros(3), 0.0, 0.0), deck_fn(t), landing, t_s=t)
        assert sol.ok
        state = sol.predicted_states[5].copy()
        out.append(state.copy())
        t += 0.05
    return np.array(out)


def test_high_tilt_over_the_whole_horizon_keeps_the_vehicle_above_the_waiting_height():
    ctrl = MpcNe(CFG)
    deck = _deck(0.3, 0.1)
    states = _close_loop(ctrl, _state(z=-2.0), lambda t: deck, 4.0)
    heights = -states[:, 6]
    assert heights.min() > CFG.wait_height_m
    sol = ctrl.solve(states[-1], MpcReference(np.zeros(3), 0.0, 0.0), deck, True)
    assert sol.landing_active and (-sol.predicted_states[:, 6]).min() > CFG.wait_height_m


def test_zero_tilt_window_within_reach_makes_it_descend():
    ctrl = MpcNe(CFG)
    high = _deck(0.3, 0.1)
    states = _close_loop(ctrl, _state(z=-2.0), lambda t: high, 3.0)
    assert -states[-1, 6] > CFG.wait_height_m
    calm = _deck(0.0)
    sol = ctrl.solve(states[-1], MpcReference(np.zeros(3), 0.0, 0.0), calm, True)
    assert sol.velocity_ned_m_s[2] > 0.3  # descending (NED z down)
    assert (-sol.predicted_states[:, 6]).min() < CFG.wait_height_m - 0.1  # into the barrier region
    # In closed loop it reaches the deck while the window lasts.
    more = _close_loop(ctrl, states[-1], lambda t: calm, 3.0)
    assert (-more[:, 6]).min() < 0.05


def test_window_later_in_the_horizon_is_waited_for():
    """Tilt high now and zero from 0.6 s on: the plan stays high first and descends afterwards."""
    roll = np.where(np.arange(MP + 1) * 0.01 < 0.6, 0.35, 0.0)
    ctrl = MpcNe(CFG)
    states = _close_loop(ctrl, _state(z=-2.0), lambda t: _deck(0.35), 3.0)
    sol = ctrl.solve(states[-1], MpcReference(np.zeros(3), 0.0, 0.0), DeckTilt(0.01, roll, np.zeros(MP + 1)), True)
    h = -sol.predicted_states[:, 6]
    assert h[:40].min() > 0.9
    assert h[-1] < h[0] - 0.3


def test_reference_solve_does_not_beat_the_controller_by_more_than_the_target():
    ctrl, problem = _landing_problem(1.3, vz=0.5, tilt=0.05)
    _, f_ref = solve_landing_reference(CFG, problem, random_starts=2)
    f_ctl = landing_objective(CFG, problem, problem.inputs)
    assert f_ctl <= f_ref * (1 + 1e-3)


@settings(max_examples=25, deadline=None)
@given(
    pos=st.tuples(*[st.floats(-20, 20)] * 3),
    vel=st.tuples(*[st.floats(-4, 4)] * 3),
    acc=st.tuples(*[st.floats(-6, 6)] * 3),
    heading=st.floats(-10, 10),
    ref=st.tuples(*[st.floats(-20, 20)] * 3),
    ref_heading=st.floats(-4, 4),
    tilt=st.floats(0.0, 0.6),
    landing=st.booleans(),
)
def test_setpoints_are_finite_and_within_limits_for_random_inputs(pos, vel, acc, heading, ref, ref_heading, tilt, landing):
    ctrl = MpcNe(CFG)
    state = np.zeros(12)
    state[[0, 3, 6]] = pos
    state[[1, 4, 7]] = vel
    state[[2, 5, 8]] = acc
    state[9] = heading
    reference = MpcReference(np.array(ref), ref_heading, pos[2] + 1.5)
    for _ in range(2):
        sol = ctrl.solve(state, reference, _deck(tilt, -tilt / 2), landing)
        assert sol.ok
        v = sol.velocity_ned_m_s
        assert np.all(np.isfinite(v)) and math.isfinite(sol.yaw_rate_rad_s)
        assert math.hypot(v[0], v[1]) <= CFG.setpoint_horizontal_speed_max_m_s + 1e-9
        assert abs(v[2]) <= CFG.setpoint_vertical_speed_max_m_s + 1e-9
        assert abs(sol.yaw_rate_rad_s) <= CFG.setpoint_yaw_rate_max_rad_s + 1e-9
        assert np.all(np.abs(sol.inputs[:, :3]) <= CFG.jerk_max_m_s3 + 1e-9)
        assert np.all(np.abs(sol.inputs[:, 3]) <= CFG.heading_jerk_max_rad_s3 + 1e-9)
        assert np.all(np.isfinite(sol.predicted_states)) and sol.predicted_states.shape == (MP + 1, 12)
        assert math.isfinite(sol.j1) and math.isfinite(sol.j2)


@pytest.mark.parametrize("where", ["state", "reference", "deck_z", "shape"])
def test_bad_input_gives_the_hold_fallback_with_a_reason(where):
    ctrl = MpcNe(CFG)
    state = _state()
    ref = MpcReference(np.zeros(3), 0.0, 0.0)
    if where == "state":
        state[4] = np.nan
    elif where == "reference":
        ref = MpcReference(np.array([0.0, np.inf, 0.0]), 0.0, 0.0)
    elif where == "deck_z":
        ref = MpcReference(np.zeros(3), 0.0, float("nan"))
    else:
        state = np.zeros(9)
    sol = ctrl.solve(state, ref, _deck(0.1), True)
    assert not sol.ok and sol.status == "fallback" and sol.fallback_reason
    assert np.all(sol.velocity_ned_m_s == 0.0) and sol.yaw_rate_rad_s == 0.0
    assert np.all(np.isfinite(sol.predicted_states))


def test_unusable_forecast_blocks_j2_but_keeps_flying():
    ctrl = MpcNe(CFG)
    ref = MpcReference(np.array([0.0, 0.0, 0.0]), 0.0, 0.0)  # caller asks for the deck itself
    bad = DeckTilt(0.01, np.full(MP + 1, np.nan), np.zeros(MP + 1))
    for deck in (bad, None, dataclasses.replace(_deck(0.0), ready=False)):
        sol = ctrl.solve(_state(z=-1.3), ref, deck, True)
        assert sol.ok and not sol.landing_active and sol.status.startswith("hold")
        # Never below the waiting height + margin without J2.
        assert (-sol.predicted_states[-1, 6]) > CFG.wait_height_m


def test_landing_gate_needs_small_xy_error_and_speed():
    ctrl = MpcNe(CFG)
    ref = MpcReference(np.zeros(3), 0.0, 0.0)
    assert not ctrl.solve(_state(x=1.0, z=-2.0), ref, _deck(0.0), True).landing_active
    assert not ctrl.solve(_state(vy=1.0, z=-2.0), ref, _deck(0.0), True).landing_active
    assert ctrl.solve(_state(x=0.1, z=-2.0), ref, _deck(0.0), True).landing_active
    # Hysteresis: once open, a slightly larger error keeps it open.
    assert ctrl.solve(_state(x=1.5 * CFG.landing_xy_error_max_m, z=-2.0), ref, _deck(0.0), True).landing_active
    assert not ctrl.solve(_state(z=-2.0), ref, _deck(0.0), False).landing_active


def test_a_committed_descent_holds_the_landing_gate_open():
    """0.3 m above the deck, 0.8 m off the pad centre and drifting at 0.8 m/s (the gate's thresholds are 0.3 m and
    0.3 m/s): a descent the mission has committed keeps J2 on and keeps descending (through the vehicle-response
    wrapper the core uses, and the standard baseline alike); the same state uncommitted is held, a climb toward
    the waiting region."""
    from companion.pipeline.mpc import make_controller

    state = _state(x=0.8, vx=0.8, z=-0.3)
    for controller in ("mpc_ne", "standard"):
        cfg = dataclasses.replace(CFG, controller=controller)
        for committed in (False, True):
            ctrl = make_controller(cfg)
            ref = MpcReference(np.zeros(3), 0.0, 0.0, committed=committed)
            sol = ctrl.solve(state, ref, _deck(0.0), True, t_s=0.0, state_t_s=0.0)
            assert sol.ok
            landing = sol.landing_active if controller == "mpc_ne" else sol.status.startswith("descend")
            if committed:
                assert landing and sol.velocity_ned_m_s[2] > 0.0, (controller, sol.status)
            else:
                assert sol.status.startswith("hold") and sol.velocity_ned_m_s[2] < 0.0, (controller, sol.status)


def test_same_inputs_same_outputs():
    seq = [(_state(z=-2.0 + 0.01 * k, vz=0.1), _deck(0.2 - 0.01 * k, 0.05), 0.05 * k) for k in range(6)]
    runs = []
    for _ in range(2):
        ctrl = MpcNe(CFG)
        runs.append([ctrl.solve(s, MpcReference(np.zeros(3), 0.0, 0.0), d, True, t_s=t) for s, d, t in seq])
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a.inputs, b.inputs)
        np.testing.assert_array_equal(a.velocity_ned_m_s, b.velocity_ned_m_s)
        assert a.j1 == b.j1 and a.j2 == b.j2 and a.iterations == b.iterations and a.status == b.status
    # reset() forgets the history: the first solve repeats exactly.
    ctrl = MpcNe(CFG)
    first = ctrl.solve(*seq[0][:1], MpcReference(np.zeros(3), 0.0, 0.0), seq[0][1], True, t_s=0.0)
    ctrl.solve(*seq[1][:1], MpcReference(np.zeros(3), 0.0, 0.0), seq[1][1], True, t_s=0.05)
    ctrl.reset()
    again = ctrl.solve(*seq[0][:1], MpcReference(np.zeros(3), 0.0, 0.0), seq[0][1], True, t_s=0.0)
    np.testing.assert_array_equal(first.inputs, again.inputs)


def test_heading_takes_the_short_way_round():
    ctrl = MpcNe(CFG)
    sol = ctrl.solve(_state(heading=3.0), MpcReference(np.array([0.0, 0.0, -2.0]), -3.0, 0.0), None, False)
    assert sol.yaw_rate_rad_s > 0.0  # 3.0 → −3.0 rad is +0.28 rad, not −6 rad


def _forecast(t0, step, roll, pitch=None, ready=True):
    roll = np.asarray(roll, float)
    pitch = np.zeros_like(roll) if pitch is None else np.asarray(pitch, float)
    return DeckForecast(t0, step, roll, pitch, np.zeros_like(roll), np.zeros_like(roll), ready)


def test_deck_tilt_from_forecast_interpolates_other_grids_and_start_times():
    # Forecast on a 0.02 s grid starting 0.03 s before the solve time: roll = t (linear, so interpolation is exact).
    t0, step = 9.97, 0.02
    grid = t0 + step * np.arange(60)
    deck = DeckTilt.from_forecast(_forecast(t0, step, grid - 10.0, 2 * (grid - 10.0)), t_s=10.0)
    assert deck.step_s == 0.01 and deck.roll_rad.shape == (MP + 1,)
    expected = 0.01 * np.arange(MP + 1)
    np.testing.assert_allclose(deck.roll_rad, expected, atol=1e-12)
    np.testing.assert_allclose(deck.pitch_rad, 2 * expected, atol=1e-12)
    assert deck.ready


def test_deck_tilt_from_a_short_forecast_holds_the_last_value():
    deck = DeckTilt.from_forecast(_forecast(5.0, 0.01, np.linspace(0.0, 0.3, 31)), t_s=5.0)
    np.testing.assert_allclose(deck.roll_rad[:31], np.linspace(0.0, 0.3, 31), atol=1e-12)
    np.testing.assert_allclose(deck.roll_rad[31:], 0.3)
    assert not DeckTilt.from_forecast(_forecast(5.0, 0.01, [0.1], ready=False)).ready
    # The controller reads a forecast on another grid the same way as the resampled one.
    coarse = DeckTilt(0.05, np.linspace(0.0, 0.3, 7), np.zeros(7))
    fine = DeckTilt(0.01, np.interp(0.01 * np.arange(MP + 1), 0.05 * np.arange(7), np.linspace(0.0, 0.3, 7)),
                    np.zeros(MP + 1))
    a, b = MpcNe(CFG), MpcNe(CFG)
    ref = MpcReference(np.zeros(3), 0.0, 0.0)
    np.testing.assert_allclose(a.solve(_state(z=-1.5), ref, coarse, True).inputs, b.solve(_state(z=-1.5), ref, fine, True).inputs)


def test_make_controller_and_the_standard_baseline_delay():
    assert isinstance(make_controller(CFG).inner, MpcNe)
    cfg = dataclasses.replace(CFG, controller="standard", standard_seed=7)
    ctrl = make_controller(cfg).inner
    assert isinstance(ctrl, StandardMpc)
    expected = float(np.random.default_rng(7).uniform(0.0, 100.0))
    ref = MpcReference(np.array([0.0, 0.0, -3.0]), 0.0, 0.0)
    state = _state(z=-3.0)
    t = 0.0
    descending_at = None
    while t < expected + 2.0:
        sol = ctrl.solve(state, ref, _deck(0.4), True, t_s=t)  # high tilt: the baseline ignores it
        assert sol.ok and not sol.landing_active
        if sol.velocity_ned_m_s[2] > 0.2 and descending_at is None:
            descending_at = t
        t += 0.5
    assert ctrl.delay_s == pytest.approx(expected)
    assert descending_at is not None and expected <= descending_at <= expected + 0.6
    # Without t_s the delay is counted in control periods.
    ctrl2 = StandardMpc(dataclasses.replace(cfg, standard_delay_min_s=0.2, standard_delay_max_s=0.2))
    vz = [ctrl2.solve(state, ref, None, True).velocity_ned_m_s[2] for _ in range(8)]
    assert max(vz[:4]) < 0.05 and vz[-1] > 0.2


def test_config_validation_names_the_fields():
    bad = dataclasses.replace(CFG, jerk_max_m_s3=0.0, landing_gate_hysteresis=0.5, standard_delay_max_s=-1.0,
                              setpoint_lookahead_steps=0)
    keys = {k for k, _ in bad.validate()}
    assert {"jerk_max_m_s3", "landing_gate_hysteresis", "standard_delay_max_s", "setpoint_lookahead_steps"} <= keys
    with pytest.raises(ValueError, match="jerk_max_m_s3"):
        MpcNe(bad)


def test_evaluations_per_tick_stay_within_the_tick_budget():
    """All z runs of a tick (warm start, screened probes, continuations) share solver_tick_max_evals."""
    cfg = dataclasses.replace(CFG, solver_tick_max_evals=12, solver_probe_evals=4)
    ctrl = MpcNe(cfg)
    roll = lambda t: _deck(0.3 * math.cos(1.3 * t), 0.1)  # noqa: E731 - a deck rolling through calm windows
    state = _state(z=-1.6)
    t = 0.0
    for _ in range(30):
        sol = ctrl.solve(state, MpcReference(np.zeros(3), 0.0, 0.0), roll(t), True, t_s=t)
        assert sol.ok and sol.landing_active
        if "+bounded" not in sol.status:
            assert sol.iterations <= cfg.solver_tick_max_evals
        state = sol.predicted_states[5].copy()
        t += 0.05


def test_negligible_tilt_is_solved_as_the_quadratic_problem_within_the_bound():
    ctrl = MpcNe(CFG)
    sol = ctrl.solve(_state(z=-1.4, vz=0.2), MpcReference(np.zeros(3), 0.0, 0.0), _deck(1e-7, 1e-7), True)
    assert sol.landing_active and "z:quadratic" in sol.status
    problem = ctrl.last_landing_problem
    _, f_ref = solve_landing_reference(CFG, problem, random_starts=1)
    assert landing_objective(CFG, problem, problem.inputs) <= f_ref * (1 + CFG.j2_negligible_rel) + 1e-12
    # A noticeable tilt goes to the non-convex solver.
    assert "nlopt" in ctrl.solve(_state(z=-1.4), MpcReference(np.zeros(3), 0.0, 0.0), _deck(0.05), True).status


def _independent_costs(ctrl, sol, state, reference, deck, u0):
    """J1 of all four axes (quadratic + soft limits, via each axis' own cost()) and J2 (eq. 16–18 via
    landing_cost) of the solution's plan, evaluated from scratch."""
    x0 = np.asarray(state, float)
    refs = [reference.position_ned_m[0], reference.position_ned_m[1], None, reference.heading_rad]
    problem = ctrl.last_landing_problem
    refs[2] = problem.z_ref_m if problem is not None else reference.position_ned_m[2]
    j1 = 0.0
    for i, ax in enumerate(ctrl.axes):
        _, jq, js = ax.cost(x0[3 * i: 3 * i + 3], refs[i], u0[i], sol.inputs[:, i])
        j1 += jq + js
    j2 = 0.0
    if sol.landing_active:
        roll, pitch = deck.sample(CFG.step_s * np.arange(1, MP + 1))
        heights = reference.deck_z_ned_m - sol.predicted_states[1:, 6]
        j2 = landing_cost.landing_cost_j2(heights, roll, pitch, CFG.alpha_landing, CFG.wait_height_m)
    return j1, j2


@pytest.mark.parametrize("case", ["j2", "j2_low", "off_binding", "hold"])
def test_reported_cost_terms_match_an_independent_evaluation(case):
    """sol.j1 / sol.j2 (closed-form dᵀQd for the quadratic axes, J2 tracked by the solver) equal J1 and J2
    evaluated from the plan itself."""
    ctrl = MpcNe(CFG)
    reference = MpcReference(np.array([0.1, -0.05, -2.0]), 0.1, 0.0)
    deck = _deck(0.2, 0.05)
    landing = case != "off_binding"
    state = {"j2": _state(z=-1.5, vz=0.3, x=0.05), "j2_low": _state(z=-0.2, vz=0.6),
             "off_binding": _state(z=-5.0, x=2.5, heading=1.0), "hold": _state(z=-1.5, x=0.8)}[case]
    sol = ctrl.solve(state, reference, deck, landing)
    assert sol.ok
    assert sol.landing_active == (case in ("j2", "j2_low"))
    if case == "off_binding":
        assert "projected_newton" in sol.status  # limits bind on x, z and ψ: the exact solves run
    j1, j2 = _independent_costs(ctrl, sol, state, reference, deck, np.zeros(4))
    assert sol.j1 == pytest.approx(j1, rel=1e-9)
    assert sol.j2 == pytest.approx(j2, rel=1e-9, abs=1e-12)
    # A second tick (warm start, non-zero previous jerk) as well.
    u0 = sol.inputs[4].copy()
    state2 = sol.predicted_states[5].copy()
    sol2 = ctrl.solve(state2, reference, deck, landing)
    j1, j2 = _independent_costs(ctrl, sol2, state2, reference, deck, u0)
    assert sol2.j1 == pytest.approx(j1, rel=1e-9)
    assert sol2.j2 == pytest.approx(j2, rel=1e-9, abs=1e-12)


def test_cheap_limit_bound_is_sound_and_closed_form_cost_is_exact():
    """Where limits_hold_bound() says nothing binds, the unconstrained optimum really respects the jerk bounds
    and the soft v/a limits, and optimal_cost() equals the axis' J1 there."""
    ctrl = MpcNe(CFG)
    rng = np.random.default_rng(11)
    proved = 0
    for ax in (ctrl.axes[0], ctrl.axes[2], ctrl.axes[3]):
        for _ in range(300):
            p_ref = rng.uniform(-50.0, 50.0)
            x0 = np.array([p_ref + rng.normal(0.0, 0.4), rng.normal(0.0, 0.4), rng.normal(0.0, 1.0)])
            u0 = rng.normal(0.0, 20.0)
            u = ax.unconstrained(x0, p_ref, u0)
            x, jq, js = ax.cost(x0, p_ref, u0, u)
            if ax.limits_hold_bound(x0[0], x0[1], x0[2], p_ref, u0):
                proved += 1
                assert np.all(np.abs(u) <= ax.u_max) and np.all(np.abs(x[MP:]) <= ax.lim)
                assert js == 0.0
            assert ax.optimal_cost(x0[0], x0[1], x0[2], p_ref, u0) == pytest.approx(jq, rel=1e-9, abs=1e-9)
    assert proved > 100  # the bound is useful, not only sound


def test_basin_guard_finds_the_landing_basin_where_the_dive_start_does_not():
    """Harsh sea seed 4, about 1 m above the deck at ~1 m/s down (t ≈ 15 s of the closed-loop landing): the
    warm plan hovers just above the deck and the dive start falls into the same basin; the smooth "land"
    start (J1 optimum towards a point inside the deck) reaches the touchdown basin (5 % lower objective).
    Every tick around that moment stays within the 0.1 % target of the multi-start reference."""
    from companion.bench.landing_numeric import simulate_landing

    problems = []

    def on_tick(ctrl, state, reference, deck, t_s, sol):
        if 14.8 <= t_s <= 15.1 and ctrl.last_landing_problem is not None:
            problems.append(ctrl.last_landing_problem)

    from companion.bench.landing_numeric import VehicleModel

    # The paper's set-up: first-order vehicle (τ = 0.2 s), the MPC's own look-ahead setpoint.
    simulate_landing(dataclasses.replace(CFG, response_compensation=False), 4, vehicle=VehicleModel("first-order"),
                     time_cap_s=15.15, on_tick=on_tick)
    assert len(problems) >= 5
    for problem in problems:
        _, f_ref = solve_landing_reference(CFG, problem, random_starts=0)
        assert landing_objective(CFG, problem, problem.inputs) <= f_ref * (1 + 1e-3)
