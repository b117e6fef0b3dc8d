"""The lockstep SITL world: vehicle (PX4-like autopilot + airframe), wind, sea/deck, gear contact and events.

``World(scenario, seed)`` advances everything by ``step(dt_s)`` on the simulation clock (internal physics step
``PHYSICS_DT_S`` = 4 ms), deterministically for a given seed.  The fast campaign drives it directly:

    w = World(load_scenario("paper-harsh"), seed=3)
    w.arm(); w.takeoff(5.0)
    while w.t_s < 20: w.step(0.05)
    for _ in range(40): w.send_velocity_ned((0, 0, 0), 0.0); w.step(0.05)   # stream ≥ 1 s
    w.set_mode("OFFBOARD")
    ...  w.vehicle_state, w.deck_state, w.touchdown, w.render_camera()
    w.enable_camera(); w.step(0.05); w.camera_frames()   # [(capture_time_s, seq, image)] at fps, jitter, latency

The real-time server (:mod:`sitl.server`) steps the same World against the wall clock and feeds it from MAVLink.
``World(..., external=True)`` is the external-autopilot mode: no vehicle physics, the pose comes from
:meth:`World.set_external_pose` (e.g. PX4 SITL's own SIH over MAVLink), the deck surface is at the external
autopilot's ground level (one gear height below z = 0 of its local frame, where a landed PX4 reports its body
origin) and only touchdown is scored.

Frames: world = PX4 local NED (m), body FRD, ZYX Euler (rad).  This module never imports ``companion``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sitl.contact import ARM_HEIGHT_M, Deck, DeckState, GearContact, TouchdownRecord
from sitl.physics import (Airframe, AttitudeThrustCommand, Battery, VelocityController, Wind, euler_from_matrix,
                          euler_to_quaternion, rotation_matrix)
from sitl.scenario import EventConfig, Scenario, load_scenario
from sitl.sea import scenario_sea
from sitl.vehicle import DEFAULT_PARAMS, KinematicState, SimulatedPx4

PHYSICS_DT_S = 0.004
#: A bound on the vehicle's acceleration (m/s²) for the deck-clearance test of World._clear_through_step (well
#: above what the airframe can do: thrust-to-weight ~2 plus gravity).
ACCEL_BOUND_M_S2 = 40.0

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_SET_HOME = 179
MAV_CMD_DO_FLIGHTTERMINATION = 185
MAV_CMD_COMPONENT_ARM_DISARM = 400
FORCE_MAGIC = 21196


@dataclass(frozen=True)
class VehicleTruth:
    """True vehicle state at ``t_s``: world NED position (m), velocity (m/s), acceleration (m/s²), ZYX Euler
    angles (rad), body rates p, q, r (rad/s), quaternion (w, x, y, z), autopilot status."""

    t_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    acceleration_ned_m_s2: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    body_rates_rad_s: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    armed: bool
    mode: str
    landed_state: int
    on_deck: bool
    battery_remaining: float
    battery_voltage_v: float
    battery_current_a: float
    thrust_ratio: float


class World:
    """Vehicle + sea + deck + contact + events on one simulation clock (see the module docstring)."""

    def __init__(self, scenario: Scenario | str, seed: int | None = None, external: bool = False):
        if isinstance(scenario, str):
            scenario = load_scenario(scenario)
        if seed is not None:
            scenario = scenario.with_seed(seed)
        self.scenario = sc = scenario
        self.seed = sc.seed
        self.external = external
        ss = np.random.SeedSequence(sc.seed)
        wind_ss, self._link_ss, self._cam_ss = ss.spawn(3)
        self.t_s = 0.0
        s = sc.sea
        self.sea = scenario_sea(s.model, sc.seed, s.max_tilt_deg, s.heave_scale, s.drift.period_s,
                                s.drift.freq_fraction, s.drift.amp_fraction)
        deck_cfg = sc.deck
        if external:
            # An external autopilot reports its body origin at z ≈ 0 of its local frame when landed (PX4's EKF origin
            # is where it booted on the ground): the ground its gear stands on, where the deck goes, is one gear
            # height below that.
            p = deck_cfg.position_ned_m
            deck_cfg = replace(deck_cfg, position_ned_m=(p[0], p[1], p[2] + sc.vehicle.gear_height_m))
        self.deck = Deck(deck_cfg, self.sea)
        self.wind = Wind(sc.wind, np.random.default_rng(wind_ss))
        self.params = {k: v for k, (v, _) in DEFAULT_PARAMS.items()}
        self.params["MPC_TILTMAX_AIR"] = sc.vehicle.tilt_max_deg
        self.params.update(sc.params)
        self.contact = GearContact(sc.vehicle, self.deck)
        self.battery = Battery(sc.vehicle)
        self.controller = VelocityController(sc.vehicle, math.radians(self.params["MPC_TILTMAX_AIR"]))
        st = sc.start
        d0 = self.deck.state(0.0)
        self.airframe = Airframe(sc.vehicle, st.position_ned_m, math.radians(st.yaw_deg))
        self.autopilot = SimulatedPx4(params=self.params)
        self.autopilot.battery_remaining = self.battery.remaining
        self.crashed = False
        self.ditched = False
        self._deck_now = d0
        self._deck_bound = None
        self._water_z = None  # NED z (m) of the water surface beside the deck: deck mean + freeboard
        self._rate_bound = None
        self._clear_ref: tuple[float, float, float, float] | None = None
        if st.on_deck and not external:
            self.contact.attach(d0, (st.position_ned_m[0], st.position_ned_m[1], float(d0.centre_ned_m[2])),
                                math.radians(st.yaw_deg))
            self._apply_attached(d0, 0.0)
            self.autopilot.landed = True
        elif not external:
            self.autopilot.landed = False
            self.autopilot.armed = True
            self.autopilot._airborne_since_arm = True
            self.airframe.thrust = 9.80665
        home = self.airframe.pos if st.on_deck else (st.position_ned_m[0], st.position_ned_m[1], float(d0.centre_ned_m[2]))
        self.autopilot.home_ned_m = tuple(home)
        self._cam_on = False
        self._cam_rng = np.random.default_rng(np.random.SeedSequence(sc.seed).spawn(4)[3])
        self._cam_next = 0.0
        self._cam_seq = 0
        self._cam_queue: list[tuple[float, float, int, np.ndarray]] = []
        self._events = sorted(sc.events, key=lambda e: e.t_s)
        self._next_event = 0
        self._windows: list[tuple[float, float, EventConfig]] = []
        self.event_log: list[tuple[float, str]] = []
        self._last_guidance = None
        # Fault evidence (what the vehicle received and did, on the simulation clock): every velocity setpoint
        # received (t, frame, vx, vy, vz, yaw_rate; m/s, rad/s), every change of (mode, armed), the peak wind.
        self.setpoint_log: list[tuple[float, int, float, float, float, float]] = []
        self.mode_log: list[tuple[float, str, bool]] = []
        self.wind_peak_m_s = 0.0
        self._last_image: np.ndarray | None = None

    # ------------------------------------------------------------------------------------------------ stepping
    def step(self, dt_s: float) -> None:
        """Advance the world by ``dt_s`` seconds of simulation time (substeps of at most PHYSICS_DT_S)."""
        if not dt_s > 0:
            return
        n = max(1, int(math.ceil(dt_s / PHYSICS_DT_S - 1e-9)))
        h = dt_s / n
        for _ in range(n):
            self._substep(h)

    def run_until(self, t_s: float, dt_s: float = 0.05) -> None:
        while self.t_s < t_s - 1e-9:
            self.step(min(dt_s, t_s - self.t_s))

    def _substep(self, h: float) -> None:
        if self._next_event < len(self._events):
            self._fire_events()
        ap = self.autopilot
        ap_mode = getattr(self, "_external_mode", ap.mode) if self.external else ap.mode
        ml = self.mode_log
        if not ml or ml[-1][1] != ap_mode or ml[-1][2] != ap.armed:
            ml.append((self.t_s, ap_mode, bool(ap.armed)))
        if self._cam_on and self.t_s >= self._cam_next:
            self._capture()
        t = self.t_s
        if self.external:
            self.t_s = t + h
            self._deck_now = self.deck.state(self.t_s)
            return
        af = self.airframe
        contact = self.contact
        r0, r1, r2 = af.body_rates()
        kin = KinematicState(t, tuple(af.pos), tuple(af.vel), af.yaw, math.sqrt(r0 * r0 + r1 * r1 + r2 * r2),
                             contact.attached)
        g = ap.update(h, kin)
        self._last_guidance = g
        wind = self.wind.step(h)
        gust = math.hypot(wind[0], wind[1])
        if gust > self.wind_peak_m_s:
            self.wind_peak_m_s = gust
        t1 = t + h
        far = not contact.attached and self._far_from_deck()
        d1 = None if far else self.deck.state(t1)
        if contact.attached and not (g.want_liftoff and g.motors_on):
            self._apply_attached(d1, h)
            self.controller.reset()
            af.thrust = 0.0 if not g.motors_on else 0.3 * 9.80665
        else:
            if contact.attached:
                contact.detach()
                self.controller.reset()
            if g.motors_on:
                cmd = self.controller.update(h, g.velocity_ned_m_s, af.vel, af.acc, af.yaw, g.yaw_rate_rad_s,
                                             g.accel_ff_m_s2)
            else:
                cmd = AttitudeThrustCommand(af.roll, af.pitch, 0.0, 0.0)
            af.step(h, cmd, wind)
            water = self._water_z
            if water is None:
                water = self._water_z = self.deck.mean_ned_m[2] + self.scenario.deck.freeboard_m
            if not self.ditched and af.pos[2] > water:
                self._ditch(t1)
            if self.ditched:
                af.pos[2] = water
                af.vel = [0.0, 0.0, 0.0]
            if far:
                self.contact.armed_for_touchdown = True
            else:
                R = rotation_matrix(af.roll, af.pitch, af.yaw)
                rec = self.contact.check(t1, d1, af.pos, af.vel, R)
                if rec is not None:
                    self._on_touchdown(rec, d1)
                elif not self.contact.armed_for_touchdown and not self.crashed:
                    self._recontact(d1, R)
        self.battery.step(h, af.thrust / 9.80665, ap.armed)
        ap.battery_remaining = self.battery.remaining
        self.t_s = t1
        self._deck_now = d1

    def _recontact(self, d: DeckState, R) -> None:
        """Back on the deck before the gear has been ARM_HEIGHT_M above it (a hop or a bounce after touchdown): the
        same contact goes on — rest on the deck again, no new touchdown record — instead of falling through it.  Only
        while moving into the deck, so that a lift-off is not caught back."""
        af = self.airframe
        if self.contact.min_foot_height(d, af.pos, R) > 0.0:
            return
        v_deck = self.deck.point_velocity(d.t_s, af.pos)
        if float(d.normal_down @ (np.asarray(af.vel, float) - v_deck)) <= 0.0:
            return
        self.contact.attach(d, af.pos, af.yaw)
        self._apply_attached(d, 0.0)

    def _ditch(self, t: float) -> None:
        """The vehicle came down beside the deck, into the water: a crash (disarmed, floating)."""
        self.ditched = True
        self.crashed = True
        self.event_log.append((t, "ditched in the water beside the deck"))
        self.autopilot.say("Vehicle ditched in the water", 0)
        self.autopilot.landed = True
        self.autopilot.disarm(t, force=True, reason="ditched")

    def _far_from_deck(self) -> bool:
        """True when no part of the vehicle can reach the deck in this step, whatever the sea does: the vehicle
        is not above the deck surface, or the highest possible deck surface under it (mean − max heave −
        horizontal distance (≤ the deck's half diagonal) · tan(max tilt)) is more than a margin below the
        lowest possible point of the gear.  Saves the sea evaluation in
        flight; the contact check then runs at every substep near the deck."""
        b = self._deck_bound
        if b is None:
            sea = self.sea
            n1 = sea._counts[0] + sea._counts[1]
            grow = 1.0 + sea._da
            tilt = min(1.2, float(np.abs(sea._a[:n1]).sum()) * grow + abs(sea._off[0]) + abs(sea._off[1]))
            heave = float(np.abs(sea._a[n1:]).sum()) * grow + abs(sea._off[2])
            reach = self.contact.gear_height_m + 2.0 * float(np.abs(self.contact.feet_body[0, :2]).sum())
            d = self.scenario.deck.pivot_depth_m
            m = self.deck.mean_ned_m
            b = self._deck_bound = (math.tan(tilt), heave + d * (1.0 - math.cos(tilt)), reach, d * math.sin(tilt),
                                    self.scenario.deck.deck_size_m / math.sqrt(2.0), float(m[0]), float(m[1]),
                                    float(m[2]))
        tan_t, heave, reach, pivot_shift, half_diag, m0, m1, m2 = b
        p = self.airframe.pos
        horiz = math.hypot(p[0] - m0, p[1] - m1)
        if horiz > half_diag + reach + pivot_shift + 0.5:
            return True                                   # not above the deck at all
        horiz = min(horiz + reach + pivot_shift, half_diag + pivot_shift)
        z_deck_top = m2 - heave - horiz * tan_t
        if z_deck_top - (p[2] + reach) > 1.0:
            return True
        return self._clear_through_step()

    def _clear_through_step(self) -> bool:
        """True when the vehicle cannot reach the deck plane before the end of the next substep, from the exact
        deck at a reference time and bounds on how fast the gap can close since: the distance D = n·(x − c) of
        the CoM to the plane changes at most at ω·|x − c| + |ċ| (ω ≤ |roll rate| + |pitch rate|, ċ ≤ heave rate +
        pivot depth·ω, all bounded by the sea's mode amplitudes, frequencies and drift) plus the vehicle's speed,
        which grows at most at ACCEL_BOUND_M_S2.  The reference is re-taken (one sea evaluation) only when the
        bound no longer clears ARM_HEIGHT_M + 0.05 m, so the contact check runs at every substep near the deck and
        the result of the step is unchanged."""
        rb = self._rate_bound
        if rb is None:
            sea = self.sea
            w2 = 2.0 * math.pi * np.asarray(sea._f, float)
            per_mode = np.abs(sea._a) * (abs(sea._da) * abs(sea._omega) + (1.0 + abs(sea._da)) * w2 * (1.0 + abs(sea._df)))
            r = np.bincount(sea._seg, per_mode, minlength=3)
            omega = float(r[0] + r[1])
            rb = self._rate_bound = (omega, float(r[2]) + self.scenario.deck.pivot_depth_m * omega)
        omega, c_dot = rb
        t_end = self.t_s + PHYSICS_DT_S
        need = ARM_HEIGHT_M + 0.05
        for fresh in (False, True):
            ref = self._clear_ref
            if fresh or ref is None:
                d = self.deck.state(self.t_s)
                x = np.asarray(self.airframe.pos, float)
                reach = self.contact.gear_height_m + 2.0 * float(np.abs(self.contact.feet_body[0, :2]).sum())
                lever = float(np.linalg.norm(x - d.centre_ned_m)) + reach
                ref = self._clear_ref = (self.t_s, d.height_above(x) - reach, lever,
                                         math.sqrt(sum(v * v for v in self.airframe.vel)))
            t_ref, gap, lever, speed = ref
            dt = t_end - t_ref
            travel = speed * dt + 0.5 * ACCEL_BOUND_M_S2 * dt * dt            # the vehicle's, at most
            closing = (omega * (lever + travel) + c_dot) * dt + travel       # the gap's, at most
            if gap - closing > need:
                return True
        return False

    def _apply_attached(self, d: DeckState, h: float) -> None:
        af = self.airframe
        pos, R = self.contact.attached_pose(d)
        roll, pitch, yaw = euler_from_matrix(R)
        if h > 0:
            af.vel = [(pos[i] - af.pos[i]) / h for i in range(3)]
            af.roll_rate = (roll - af.roll) / h
            af.pitch_rate = (pitch - af.pitch) / h
            af.yaw_rate = math.remainder(yaw - af.yaw, 2 * math.pi) / h
        else:
            af.vel = list(map(float, self.deck.point_velocity(d.t_s, pos)))
        af.acc = [0.0, 0.0, 0.0]
        af.pos = [float(v) for v in pos]
        af.roll, af.pitch, af.yaw = roll, pitch, yaw

    def _on_touchdown(self, rec: TouchdownRecord, d: DeckState) -> None:
        self.event_log.append((rec.t_s, f"touchdown tilt {rec.deck_tilt_deg:.1f} deg sink {rec.sink_speed_m_s:.2f} m/s "
                                        f"offset {rec.offset_m:.2f} m {'ok' if rec.success else 'FAILED'}"))
        if self.external:
            # No attachment in external mode (the external autopilot owns the pose): one record per contact, the
            # next one only after the gear has been above ARM_HEIGHT_M again.
            self.contact.armed_for_touchdown = False
            return
        self.contact.attach(d, self.airframe.pos, self.airframe.yaw)
        self._apply_attached(d, 0.0)
        if not rec.success:
            self.crashed = True
            self.autopilot.say("Touchdown on a deck tilted %.1f deg: vehicle tipped over" % rec.deck_tilt_deg, 0)
            self.autopilot.landed = True
            self.autopilot.disarm(rec.t_s, force=True, reason="tipped over")

    # ------------------------------------------------------------------------------------------------ events
    def _fire_events(self) -> None:
        while self._next_event < len(self._events) and self._events[self._next_event].t_s <= self.t_s + 1e-9:
            self._apply_event(self._events[self._next_event])
            self._next_event += 1

    def inject(self, type: str, **kwargs) -> None:
        """Inject an event now (same fields as a scenario event: mode, remaining, duration_s, fraction, latency_s)."""
        ev = EventConfig(t_s=self.t_s, type=type, **kwargs)
        from sitl.scenario import scenario_from_dict  # validate through the same checks as a file

        scenario_from_dict({"name": "inject", "events": [dict(ev.__dict__)]}, "<inject>")
        self._apply_event(ev)

    def _apply_event(self, ev: EventConfig) -> None:
        t = self.t_s
        self.event_log.append((t, f"event {ev.type}"))
        if ev.type == "pilot_takeover":
            self.autopilot.request_mode(t, ev.mode, source="rc")
            self.autopilot.say("Pilot took over (mode switch)", 4)
        elif ev.type == "rc_loss":
            self.autopilot.set_rc(t, False)
        elif ev.type == "battery_low":
            self.battery.set_remaining(ev.remaining)
            self.autopilot.battery_remaining = self.battery.remaining
        else:
            self._windows.append((t, t + ev.duration_s, ev))

    def _active(self, type: str) -> list[EventConfig]:
        t = self.t_s
        return [ev for a, b, ev in self._windows if ev.type == type and a <= t < b]

    def link_impairment(self) -> tuple[bool, float, float]:
        """(link down, packet-loss fraction, one-way latency s) for the MAVLink links right now."""
        down = bool(self._active("link_loss"))
        loss = max([self.scenario.link.packet_loss] + [e.fraction for e in self._active("packet_loss")])
        lat = self.scenario.link.latency_s + sum(e.latency_s for e in self._active("latency"))
        return down, loss, lat

    def camera_fault(self) -> str | None:
        """The camera fault active now: ``"unplug"`` (no frames), ``"freeze"`` (the last image repeated) or None."""
        if self._active("camera_unplug"):
            return "unplug"
        if self._active("camera_freeze"):
            return "freeze"
        return None

    def link_faults(self) -> dict[str, float]:
        """The MAVLink faults active now (fractions 0..1; 0 = off): duplicate, reorder, fuzz, foreign_system."""
        return {k: max([0.0] + [e.fraction for e in self._active(k)])
                for k in ("duplicate", "reorder", "fuzz", "foreign_system")}

    def occlusion_fraction(self) -> float:
        """Fraction of the pad covered in the camera image right now (tag_occlusion events)."""
        return max([0.0] + [e.fraction for e in self._active("tag_occlusion")])

    # ------------------------------------------------------------------------------------------------ inputs
    def command(self, command: int, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, p4: float = 0.0,
                p5: float = 0.0, p6: float = 0.0, p7: float = 0.0) -> int:
        """A MAV_CMD as in COMMAND_LONG; returns the MAV_RESULT.  (Message-protocol commands such as
        SET_MESSAGE_INTERVAL are the endpoint's business, not the vehicle's.)"""
        ap, t = self.autopilot, self.t_s
        p1, p2, p3, p4, p5, p6 = (v if math.isfinite(v) else 0.0 for v in (p1, p2, p3, p4, p5, p6))  # NaN = unused
        if command == MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(round(p2)) == FORCE_MAGIC
            if p1 < 0.5:
                return ap.disarm(t, force)
            was_armed = ap.armed
            result = ap.arm(t, force)
            if result == 0 and not was_armed and ap.landed:
                ap.home_ned_m = tuple(self.airframe.pos)      # PX4 sets home where it arms
            return result
        if command == MAV_CMD_NAV_TAKEOFF:
            alt = p7 - self.home_alt_amsl_m if math.isfinite(p7) else None
            return ap.takeoff(t, alt)
        if command == MAV_CMD_NAV_LAND:
            return ap.land(t)
        if command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ap.request_mode(t, "RTL")
        if command == MAV_CMD_DO_SET_MODE:
            return self.set_mode_custom(int(p1), int(p2), int(p3))
        if command == MAV_CMD_DO_CHANGE_SPEED:
            if p2 > 0:
                ap.params["MPC_XY_CRUISE"] = min(p2, ap.params["MPC_XY_VEL_MAX"])
            return 0
        if command == MAV_CMD_DO_SET_HOME:
            if p1 >= 0.5:
                ap.home_ned_m = tuple(self.airframe.pos)
                return 0
            return 3
        if command == MAV_CMD_DO_FLIGHTTERMINATION:
            if p1 >= 0.5:
                return ap.disarm(t, force=True, reason="flight termination")
            return 0
        return 3

    def set_mode_custom(self, base_mode: int, main: int, sub: int) -> int:
        """DO_SET_MODE / SET_MODE with PX4 custom main/sub mode."""
        from sitl.vehicle import MODES

        if not base_mode & 1:
            return 3
        if main == 4 and sub in (0, 1):
            sub = 3
        for name, (m, s_) in MODES.items():
            if m == main and (s_ == sub or main != 4):
                return self.autopilot.request_mode(self.t_s, name)
        return 3

    def set_mode(self, name: str) -> int:
        return self.autopilot.request_mode(self.t_s, name)

    def arm(self) -> int:
        return self.command(MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def disarm(self, force: bool = False) -> int:
        return self.command(MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_MAGIC if force else 0)

    def takeoff(self, altitude_m: float | None = None) -> int:
        return self.autopilot.takeoff(self.t_s, altitude_m)

    def land(self) -> int:
        return self.autopilot.land(self.t_s)

    def hold(self) -> int:
        return self.set_mode("HOLD")

    def set_param(self, name: str, value: float) -> None:
        if name not in DEFAULT_PARAMS:
            raise KeyError(f"unknown parameter {name}")
        self.autopilot.params[name] = value

    def send_setpoint(self, frame: int, type_mask: int, position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
                      accel=(0.0, 0.0, 0.0), yaw: float = 0.0, yaw_rate: float = 0.0) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED, received now (logged in ``setpoint_log``)."""
        self.setpoint_log.append((self.t_s, int(frame), float(velocity[0]), float(velocity[1]), float(velocity[2]),
                                  float(yaw_rate)))
        return self.autopilot.on_setpoint(self.t_s, frame, type_mask, position, velocity, accel, yaw, yaw_rate)

    def send_velocity_ned(self, velocity_ned_m_s, yaw_rate_rad_s: float) -> bool:
        """Velocity (world NED) + yaw rate setpoint: frame LOCAL_NED, type_mask 0x05C7 (DESIGN.md §6)."""
        return self.send_setpoint(1, 0x05C7, velocity=tuple(velocity_ned_m_s), yaw_rate=yaw_rate_rad_s)

    def send_velocity_body(self, velocity_frd_m_s, yaw_rate_rad_s: float) -> bool:
        """Velocity (body forward/right/down, yaw-rotated) + yaw rate: frame BODY_NED (8), type_mask 0x05C7."""
        return self.send_setpoint(8, 0x05C7, velocity=tuple(velocity_frd_m_s), yaw_rate=yaw_rate_rad_s)

    def set_external_pose(self, position_ned_m, velocity_ned_m_s, roll_rad: float, pitch_rad: float,
                          yaw_rad: float, armed: bool = True, mode: str = "EXTERNAL") -> TouchdownRecord | None:
        """External-autopilot mode: the vehicle pose reported by the external autopilot, now (its local NED,
        deck at its ground level); checks touchdown and returns a new record if the gear just met the deck."""
        af = self.airframe
        approach_vel = list(af.vel)   # the velocity reported before this pose: the approach, for the sink speed
        af.pos = [float(v) for v in position_ned_m]
        af.vel = [float(v) for v in velocity_ned_m_s]
        af.roll, af.pitch, af.yaw = float(roll_rad), float(pitch_rad), float(yaw_rad)
        self.autopilot.armed = armed
        self._external_mode = mode
        d = self.deck.state(self.t_s)
        # The first pose at or below the deck plane comes after the external vehicle met its own ground, whose contact
        # has already stopped it: the sink speed is that of the last pose above the deck.
        rec = self.contact.check(self.t_s, d, af.pos, approach_vel, rotation_matrix(af.roll, af.pitch, af.yaw))
        if rec is not None:
            self._on_touchdown(rec, d)
        return rec

    # ------------------------------------------------------------------------------------------------ outputs
    home_alt_amsl_m = 0.0
    home_lat_deg = 47.397742
    home_lon_deg = 8.545594

    @property
    def vehicle_state(self) -> VehicleTruth:
        af, ap, b = self.airframe, self.autopilot, self.battery
        return VehicleTruth(self.t_s, tuple(af.pos), tuple(af.vel), tuple(af.acc), af.roll, af.pitch, af.yaw,
                            af.body_rates(), euler_to_quaternion(af.roll, af.pitch, af.yaw), ap.armed,
                            getattr(self, "_external_mode", ap.mode) if self.external else ap.mode,
                            ap.landed_state, self.contact.attached, b.remaining, b.voltage_v, b.current_a,
                            af.thrust / (af.thrust_max or 1.0))

    @property
    def deck_state(self) -> DeckState:
        if self._deck_now is None or self._deck_now.t_s != self.t_s:
            self._deck_now = self.deck.state(self.t_s)
        return self._deck_now

    @property
    def touchdown(self) -> TouchdownRecord | None:
        """The latest touchdown record (None before the first); all of them are in ``touchdowns``."""
        return self.contact.touchdown

    @property
    def touchdowns(self) -> list[TouchdownRecord]:
        return list(self.contact.touchdowns)

    @property
    def wind_ned_m_s(self) -> tuple[float, float, float]:
        return self.wind.velocity_m_s

    def ned_to_geodetic(self, pos) -> tuple[float, float, float]:
        """Flat-earth conversion of local NED to (lat deg, lon deg, alt AMSL m) around the home reference."""
        r = 6378137.0
        lat = self.home_lat_deg + math.degrees(pos[0] / r)
        lon = self.home_lon_deg + math.degrees(pos[1] / (r * math.cos(math.radians(self.home_lat_deg))))
        return lat, lon, self.home_alt_amsl_m - pos[2]

    def camera(self):
        """The scenario's camera model (lazy: importing the renderer costs nothing until frames are wanted)."""
        if getattr(self, "_camera", None) is None:
            from sitl.camera_server import CameraModel

            self._camera = CameraModel(self.scenario.camera, self.scenario.deck,
                                       np.random.default_rng(self._cam_ss))
        return self._camera

    def render_camera(self) -> np.ndarray:
        """Render the downward camera at the current pose (uint8 grey image); during a ``camera_freeze`` event the
        last image rendered before it, unchanged."""
        if self._last_image is not None and self.camera_fault() == "freeze":
            return self._last_image
        self._last_image = self.camera().render(self.vehicle_state, self.deck_state, self.occlusion_fraction())
        return self._last_image

    def enable_camera(self, on: bool = True) -> None:
        """Lockstep camera: while on, frames are rendered at the scenario's capture instants (fps with Gaussian
        period jitter, at the physics substep where each capture falls) and become available ``latency_s``
        later through :meth:`camera_frames`."""
        self._cam_on = bool(on)
        self._cam_next = max(self._cam_next, self.t_s)

    def _capture(self) -> None:
        cam = self.scenario.camera
        t_cap = self.t_s
        period = 1.0 / cam.fps
        jitter = float(self._cam_rng.normal(0.0, cam.jitter_s)) if cam.jitter_s > 0 else 0.0
        self._cam_next = t_cap + max(0.25 * period, period + jitter)
        if self.camera_fault() == "unplug":
            return  # no frame while the camera is unplugged
        self._cam_seq += 1
        self._cam_queue.append((t_cap + cam.latency_s, t_cap, self._cam_seq, self.render_camera()))

    def camera_frames(self) -> list[tuple[float, int, np.ndarray]]:
        """Frames delivered since the last call (capture + latency ≤ now): (capture_time_s, seq, image), with the
        capture time on the simulation clock."""
        out = [(t_cap, seq, img) for due, t_cap, seq, img in self._cam_queue if due <= self.t_s + 1e-9]
        self._cam_queue = [f for f in self._cam_queue if f[0] > self.t_s + 1e-9]
        return out

    def evidence(self, gap_s: float = 0.2, last_n: int = 60) -> dict:
        """What the vehicle received and did, for scoring a fault run (simulation clock, s; SI units): the setpoint
        stream's figures (count, non-finite count, the largest horizontal speed, |vz| and |yaw rate| received), the
        gaps longer than ``gap_s`` between setpoints received in OFFBOARD (start, length, and how long after the
        gap's start the vehicle left OFFBOARD, None if it did not during the gap), the (mode, armed) changes, the
        event log (the last ``last_n`` of each), the touchdowns, crash/ditch flags, the final pose against the deck
        centre and the peak horizontal wind.  ``left_offboard_after_s``: from the gap's start to the first change out
        of armed OFFBOARD (a mode change or a disarm) within the gap.  Bounded in size (fits a control-channel datagram)."""
        sps = self.setpoint_log
        finite = [s for s in sps if all(math.isfinite(x) for x in s[2:])]
        modes = self.mode_log

        def flying_offboard_at(t: float) -> bool:
            state = (modes[0][1], modes[0][2]) if modes else (self.autopilot.mode, self.autopilot.armed)
            for tm, name, armed in modes:
                if tm > t:
                    break
                state = (name, armed)
            return state == ("OFFBOARD", True)

        def handed_back_after(t: float) -> float | None:
            """The first change after ``t`` out of armed OFFBOARD (a mode change or a disarm)."""
            for tm, name, armed in modes:
                if tm > t and (name != "OFFBOARD" or not armed):
                    return tm
            return None

        gaps = []
        # a gap: from a setpoint received while armed in OFFBOARD to the next one (or to now, if none came)
        ends = [s[0] for s in sps[1:]] + [self.t_s]
        for s, t_next in zip(sps, ends):
            if t_next - s[0] > gap_s and flying_offboard_at(s[0]):
                left = handed_back_after(s[0])
                gaps.append({"t_s": round(s[0], 3), "length_s": round(t_next - s[0], 3),
                             "left_offboard_after_s": None if left is None or left > t_next
                             else round(left - s[0], 3)})
        v, d = self.vehicle_state, self.deck_state
        return {
            "t_s": round(self.t_s, 3),
            "setpoints": {"count": len(sps), "non_finite": len(sps) - len(finite),
                          "max_horizontal_m_s": round(max([math.hypot(s[2], s[3]) for s in finite], default=0.0), 4),
                          "max_vertical_m_s": round(max([abs(s[4]) for s in finite], default=0.0), 4),
                          "max_yaw_rate_rad_s": round(max([abs(s[5]) for s in finite], default=0.0), 4),
                          "last_t_s": round(sps[-1][0], 3) if sps else None},
            "gaps": gaps[-last_n:], "gaps_total": len(gaps),
            "modes": [[round(t, 3), m, a] for t, m, a in modes[-last_n:]],
            "modes_ever": sorted({m for _, m, _ in modes}),
            "events": [[round(t, 3), e] for t, e in self.event_log[-last_n:]],
            "touchdowns": [r.as_dict() for r in self.contact.touchdowns[:4]],
            "touchdowns_total": len(self.contact.touchdowns),
            "crashed": bool(self.crashed), "ditched": bool(self.ditched),
            "final": {"mode": v.mode, "armed": bool(v.armed), "landed_state": v.landed_state,
                      "offset_from_deck_m": round(math.hypot(v.position_ned_m[0] - float(d.centre_ned_m[0]),
                                                             v.position_ned_m[1] - float(d.centre_ned_m[1])), 3),
                      "height_above_deck_m": round(float(d.centre_ned_m[2]) - v.position_ned_m[2], 3)},
            "wind_peak_m_s": round(self.wind_peak_m_s, 2),
        }

    def link_rng(self) -> np.random.Generator:
        return np.random.default_rng(self._link_ss)

    def with_scenario(self, **changes) -> Scenario:
        return replace(self.scenario, **changes)
