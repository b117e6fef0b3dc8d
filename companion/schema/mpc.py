"""MPC-NE settings (paper §III-B..D; DESIGN.md §4).

Every number of the controller lives here: model step and horizons (Δ, Mp, Mc), the J1 weights (diagonal S
per axis over [position, velocity, acceleration] and the input-rate weight T), the soft limits on velocity and
acceleration with their penalty weights, the jerk bounds, J2 (α_L, h_d), the landing gate, the NLopt solver
budget, the contact term J3, how the plan becomes the setpoint (the vehicle's response model — identified, see
``companion identify`` — with its dead-time prediction, lag inversion and disturbance observer, or the paper's
look-ahead), the output clip and the "standard MPC" baseline.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class MpcConfig:
    """Prediction model, horizons, objective weights and limits of the landing controller."""

    controller: Literal["mpc_ne", "standard"] = "mpc_ne"
    step_s: float = 0.01
    prediction_steps: int = 100
    control_steps: int = 40
    alpha_landing: float = 1200.0
    wait_height_m: float = 1.1

    # J1 weights: S = diag(position, velocity, acceleration) per axis, T = input-rate (jerk change) weight.
    xy_position_weight: float = 3.0
    xy_velocity_weight: float = 1.0
    xy_acceleration_weight: float = 0.1
    xy_input_rate_weight: float = 1.0e-3
    z_position_weight: float = 10.0
    z_velocity_weight: float = 3.0
    z_acceleration_weight: float = 0.1
    z_input_rate_weight: float = 1.0e-3
    heading_position_weight: float = 3.0
    heading_velocity_weight: float = 1.0
    heading_acceleration_weight: float = 0.1
    heading_input_rate_weight: float = 1.0e-3

    # Soft limits (quadratic penalty on the excess beyond the limit, paper §III-C) per predicted step.
    velocity_max_m_s: float = 2.0
    acceleration_max_m_s2: float = 3.0
    vertical_velocity_max_m_s: float = 1.5
    vertical_acceleration_max_m_s2: float = 4.0
    heading_rate_max_rad_s: float = 1.0
    heading_acceleration_max_rad_s2: float = 3.0
    soft_velocity_weight: float = 1000.0
    soft_acceleration_weight: float = 100.0

    # Input (jerk) bounds, symmetric: |u| <= bound.
    jerk_max_m_s3: float = 100.0
    heading_jerk_max_rad_s3: float = 100.0

    # Landing: J1 z reference while J2 is on (metres below the deck: a target inside the deck gives a finite
    # sink speed at contact), the gate that switches J2 on (x/y error and horizontal speed, with hysteresis)
    # and the minimum height held above the deck while landing is requested but the gate is closed.
    # landing_reference_max_step_m: the J1 z reference is at most this far below the vehicle (a moving
    # "carrot" reference, paper §III-C allows trajectory references; 0 = off), so that far above the deck
    # J1's pull does not overwhelm J2's barrier.
    landing_reference_below_deck_m: float = 0.3
    # Contact term J3 = w Σ φ(z̃) v² while J2 is on (s²/m² per step; companion.pipeline.mpc.landing_solver):
    # prices the vertical speed relative to the deck at and after contact (0 = the paper's J1 + J2 only).  A
    # heavier weight slows the last centimetres and so moves the contact away from the window J2 chose:
    # `companion sim --lockstep --seeds N --config ...` with a few weights shows that trade-off.
    landing_contact_speed_weight: float = 1.0
    # Flare bound while J2 is on (companion.pipeline.mpc.landing_solver): the planned vertical speed relative to
    # the deck is softly bounded by landing_touchdown_speed_m_s + landing_flare_rate_1_s × (height above the
    # deck), penalty landing_flare_weight × excess² per step (s²/m²; 0 = off): the dive brakes in time and meets
    # the deck at about landing_touchdown_speed_m_s at the instant J2 chose.  `companion sim --lockstep --seeds 10
    # --config ...` with a few (speed, rate, tilt lead) settings shows the trade-off against the touchdown tilt.
    landing_touchdown_speed_m_s: float = 0.4
    landing_flare_rate_1_s: float = 3.0
    landing_flare_weight: float = 1000.0
    # While landing the MPC's J2 reads the tilt forecast this much later than the plan's instants (on top of the z
    # dead time; companion.pipeline.mpc.response): J2 centres the passage through its barrier on the low-tilt
    # instant, the lead moves the contact at the passage's end back onto it (0 = the paper's J2).
    landing_tilt_lead_s: float = 0.5
    landing_reference_max_step_m: float = 1.2
    landing_xy_error_max_m: float = 0.3
    landing_horizontal_speed_max_m_s: float = 0.3
    landing_gate_hysteresis: float = 2.0
    hold_height_margin_m: float = 0.3

    # NLopt solver of the z axis (J2 on): algorithm, relative f tolerance, evaluation caps per start and per
    # tick (solver_tick_max_evals bounds all runs of one tick together: warm start, probes and continuations;
    # the rare bounded re-solve gets what is left, at least 2 * solver_probe_evals), and the probe screen: a
    # basin probe is run only if its start's objective is at most (1 + solver_probe_screen) times the best
    # plan so far.  `companion bench mpc` prints the objective gap against the oracle and the solve times that
    # these budgets trade off.
    solver_algorithm: Literal["LD_LBFGS", "LD_SLSQP", "LD_MMA", "LD_CCSAQ"] = "LD_LBFGS"
    solver_ftol_rel: float = 1.0e-4
    solver_max_evals: int = 40
    solver_probe_evals: int = 6
    solver_tick_max_evals: int = 36
    solver_probe_screen: float = 0.6
    # J2 is skipped (z solved as the quadratic problem) when α_L Σ(b4² + b5²) over the horizon, an upper bound
    # of J2 for any plan, is at most this fraction of the quadratic optimum's J1 (it bounds the objective gap).
    j2_negligible_rel: float = 1.0e-5
    newton_max_iterations: int = 30

    # Output: with response_compensation (companion.pipeline.vehicle_response) the MPC plans from the state
    # predicted one dead time ahead and the setpoint inverts the vehicle's lag over one control period (the
    # instant follows from the response model below); without it (the paper's §III scheme) the setpoint is the
    # predicted velocity setpoint_lookahead_steps steps ahead (1 = Δ ahead as in the paper).  Then the control
    # period (the setpoint hold; also shifts the warm start when solve() gets no time) and the output clip.
    response_compensation: bool = True
    setpoint_lookahead_steps: int = 20
    control_period_s: float = 0.05
    setpoint_horizontal_speed_max_m_s: float = 2.0
    setpoint_vertical_speed_max_m_s: float = 1.5
    setpoint_yaw_rate_max_rad_s: float = 1.0

    # The vehicle's closed-loop answer to a velocity (or heading-rate) setpoint, per axis, as a first-order lag
    # with dead time: v(t) follows K·v_sp(t − θ) with time constant τ, i.e. τ·v̇ + v = K·v_sp(t − θ).  Identified
    # from a flight record with `companion identify` (defaults: PX4 SITL SIH quadrotor, default parameters).
    xy_response_gain: float = 0.83
    xy_response_time_constant_s: float = 0.63
    xy_response_dead_time_s: float = 0.17
    z_response_gain: float = 0.84
    z_response_time_constant_s: float = 0.32
    z_response_dead_time_s: float = 0.03
    heading_response_gain: float = 0.95
    heading_response_time_constant_s: float = 0.31
    heading_response_dead_time_s: float = 0.12

    # Disturbance observer on the residual of that response model (offset-free hold): first-order time
    # constant of the estimate, its bounds per axis (anti-windup) and the longest interval between two
    # measurements it learns from (a longer gap restarts it).
    disturbance_time_constant_s: float = 0.5
    disturbance_xy_max_m_s: float = 1.5
    disturbance_z_max_m_s: float = 0.8
    disturbance_heading_max_rad_s: float = 0.3
    disturbance_max_gap_s: float = 0.5
    # While landing on a heaving deck the z axis is planned in the frame moving with the deck; its motion is
    # fitted (quadratic) over this first part of the heave forecast (companion.pipeline.mpc.response).
    deck_motion_fit_s: float = 0.5

    # "Standard MPC" baseline (paper §IV): J2 off, descends after a uniform random delay (seeded).
    standard_delay_min_s: float = 0.0
    standard_delay_max_s: float = 100.0
    standard_seed: int = 0

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        if self.step_s <= 0:
            problems.append(("step_s", "must be > 0"))
        if self.prediction_steps < 1:
            problems.append(("prediction_steps", "must be >= 1"))
        if not 1 <= self.control_steps <= self.prediction_steps:
            problems.append(("control_steps", "must be in [1, prediction_steps]"))
        positive = (
            "wait_height_m", "velocity_max_m_s", "acceleration_max_m_s2", "vertical_velocity_max_m_s",
            "vertical_acceleration_max_m_s2", "heading_rate_max_rad_s", "heading_acceleration_max_rad_s2",
            "jerk_max_m_s3", "heading_jerk_max_rad_s3", "landing_xy_error_max_m",
            "landing_horizontal_speed_max_m_s", "solver_ftol_rel", "control_period_s",
            "setpoint_horizontal_speed_max_m_s", "setpoint_vertical_speed_max_m_s", "setpoint_yaw_rate_max_rad_s",
            "xy_input_rate_weight", "z_input_rate_weight", "heading_input_rate_weight",
            "xy_response_gain", "z_response_gain", "heading_response_gain", "disturbance_time_constant_s",
            "disturbance_max_gap_s", "deck_motion_fit_s",
        )
        problems += [(k, "must be > 0") for k in positive if getattr(self, k) <= 0]
        non_negative = (
            "alpha_landing", "xy_position_weight", "xy_velocity_weight", "xy_acceleration_weight",
            "z_position_weight", "z_velocity_weight", "z_acceleration_weight", "heading_position_weight",
            "heading_velocity_weight", "heading_acceleration_weight", "soft_velocity_weight",
            "soft_acceleration_weight", "landing_reference_below_deck_m", "hold_height_margin_m",
            "landing_contact_speed_weight", "landing_touchdown_speed_m_s", "landing_flare_rate_1_s",
            "landing_flare_weight", "landing_tilt_lead_s",
            "standard_delay_min_s", "xy_response_time_constant_s", "xy_response_dead_time_s",
            "z_response_time_constant_s", "z_response_dead_time_s", "heading_response_time_constant_s",
            "heading_response_dead_time_s", "disturbance_xy_max_m_s", "disturbance_z_max_m_s",
            "disturbance_heading_max_rad_s",
        )
        problems += [(k, "must be >= 0") for k in non_negative if getattr(self, k) < 0]
        if self.landing_gate_hysteresis < 1:
            problems.append(("landing_gate_hysteresis", "must be >= 1"))
        if self.solver_probe_screen < 0:
            problems.append(("solver_probe_screen", "must be >= 0"))
        if self.j2_negligible_rel < 0:
            problems.append(("j2_negligible_rel", "must be >= 0"))
        if self.solver_tick_max_evals < self.solver_probe_evals + 1:
            problems.append(("solver_tick_max_evals", "must be > solver_probe_evals"))
        for k in ("solver_max_evals", "solver_probe_evals", "newton_max_iterations"):
            if getattr(self, k) < 1:
                problems.append((k, "must be >= 1"))
        if self.setpoint_lookahead_steps < 1:
            problems.append(("setpoint_lookahead_steps", "must be >= 1 (values beyond prediction_steps are clamped)"))
        if self.standard_delay_max_s < self.standard_delay_min_s:
            problems.append(("standard_delay_max_s", "must be >= standard_delay_min_s"))
        return problems
