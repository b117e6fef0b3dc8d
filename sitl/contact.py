"""The rolling deck and the landing-gear contact: touchdown detection and scoring (DESIGN.md §7).

Deck kinematics (world NED): the pad frame (x forward along the boat heading, y right, z down) has rotation
R_deck(t) = Rz(heading) · Ry(b5(t)) · Rx(b4(t)) (roll b4, pitch b5 from the sea) about a pivot
``pivot_depth_m`` below the pad centre; the pivot heaves: p_pivot(t) = p_mean + (0, 0, heave(t) + d).
Pad centre c(t) = p_pivot(t) + R_deck(t) · (0, 0, −d).  Tilt = angle between the pad normal and the vertical,
atan2(‖(sin b5 cos b4, sin b4)‖, cos b5 cos b4) (= arccos(cos b4 · cos b5), precise near zero).

Landing gear: four feet at body FRD (±s, ±s, h); only feet over the deck surface (a ``deck_size_m`` square
around the pad centre, in the pad frame) can touch it.  A foot's height above the deck plane is
h_i = −n · (p_i − c), n = R_deck e_z (deck normal, pointing down).  Touchdown = the first instant (linearly
interpolated within the physics step) at which min_i h_i ≤ 0 after the vehicle has been airborne (all feet
higher than ``ARM_HEIGHT_M``).  The record holds the deck tilt at that instant, the sink speed of the vehicle
relative to the deck point beneath it along the deck normal (positive = approaching), the horizontal (world
N/E) offset of the vehicle from the pad centre, the time, and success = tilt < 20°.
After touchdown the vehicle rests on the deck: its pose is frozen in the pad frame (gear flat on the deck, yaw
relative to the deck kept) and moves with the deck until it lifts off.

This module is part of the SITL stub: it must never import ``companion``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.physics import euler_from_matrix, rotation_matrix
from sitl.scenario import DeckConfig, VehicleConfig
from sitl.sea import DriftingSea

SUCCESS_TILT_RAD = math.radians(20.0)
ARM_HEIGHT_M = 0.3


@dataclass(frozen=True)
class DeckState:
    """Deck at time ``t_s``: roll b4, pitch b5 (rad), heave (m, NED down), their rates, the pad centre (world
    NED, m), R_world_pad (3×3), and the tilt (rad)."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    heave_m: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    heave_rate_m_s: float
    centre_ned_m: np.ndarray
    rotation: np.ndarray

    @property
    def tilt_rad(self) -> float:
        # Pad normal vs vertical, atan2 form (acos(cos b4 cos b5) loses precision near zero tilt); same formula as
        # companion.messages.deck_tilt_rad (sitl does not import companion).
        cr = math.cos(self.roll_rad)
        return math.atan2(math.hypot(math.sin(self.pitch_rad) * cr, math.sin(self.roll_rad)), math.cos(self.pitch_rad) * cr)

    @property
    def normal_down(self) -> np.ndarray:
        return self.rotation[:, 2]

    def height_above(self, p_ned_m) -> float:
        """Signed height (m) of a world point above the deck plane (positive = above, i.e. on the −n side)."""
        return -float(self.normal_down @ (np.asarray(p_ned_m, float) - self.centre_ned_m))


class Deck:
    """The deck of a station-keeping boat whose roll, pitch and heave come from the sea (see module docstring)."""

    def __init__(self, cfg: DeckConfig, sea: DriftingSea):
        self.cfg = cfg
        self.sea = sea
        self.mean_ned_m = np.asarray(cfg.position_ned_m, float)
        self.heading_rad = math.radians(cfg.heading_deg)
        self._mean = [float(v) for v in self.mean_ned_m]
        # The last few states by time: the world asks for the deck at the same instant several times (the end of
        # one substep is the start of the next; the contact's point velocity), a state is a pure function of t.
        self._memo: dict[float, DeckState] = {}

    def state(self, t_s: float) -> DeckState:
        t = float(t_s)
        memo = self._memo
        hit = memo.get(t)
        if hit is not None:
            return hit
        r, p, hv, rr, pr, hr = self.sea.state(t)
        R = rotation_matrix(r, p, self.heading_rad)
        d = self.cfg.pivot_depth_m
        # c = p_mean + (0, 0, heave + d) + R (0, 0, −d), component by component (the same sums as the 3-vector
        # form: the zero terms add nothing)
        m, nd = self._mean, -d
        c = np.array([(m[0] + 0.0) + R[0, 2] * nd, (m[1] + 0.0) + R[1, 2] * nd, (m[2] + (hv + d)) + R[2, 2] * nd])
        s = DeckState(t, r, p, hv, rr, pr, hr, c, R)
        if len(memo) >= 4:
            memo.clear()
        memo[t] = s
        return s

    def point_velocity(self, t_s: float, p_ned_m, h_s: float = 1e-3) -> np.ndarray:
        """World velocity (m/s) of the deck's material point that is at ``p_ned_m`` at ``t_s`` (central difference)."""
        s0 = self.state(t_s)
        q = s0.rotation.T @ (np.asarray(p_ned_m, float) - s0.centre_ned_m)
        a, b = self.state(t_s - h_s), self.state(t_s + h_s)
        return ((b.centre_ned_m + b.rotation @ q) - (a.centre_ned_m + a.rotation @ q)) / (2.0 * h_s)


@dataclass(frozen=True)
class TouchdownRecord:
    """First contact of the landing gear with the deck (DESIGN.md §7).

    t_s: simulation time of contact; deck_tilt_rad / deck_roll_rad / deck_pitch_rad at that instant;
    sink_speed_m_s: vehicle velocity relative to the deck point beneath it, along the deck normal (positive =
    moving into the deck); offset_m: horizontal distance of the vehicle from the pad centre, offset_ne_m the
    (north, east) components; vehicle_deck_angle_rad: angle between the vehicle's z axis and the deck normal;
    success: deck tilt < 20°.  ``time_since_ready_s`` is left to the caller (the stub does not know when the
    daemon's forecast became ready).
    """

    t_s: float
    deck_tilt_rad: float
    deck_roll_rad: float
    deck_pitch_rad: float
    sink_speed_m_s: float
    offset_m: float
    offset_ne_m: tuple[float, float]
    vehicle_deck_angle_rad: float
    success: bool

    @property
    def deck_tilt_deg(self) -> float:
        return math.degrees(self.deck_tilt_rad)

    def as_dict(self) -> dict:
        return {"t_s": self.t_s, "deck_tilt_deg": self.deck_tilt_deg, "deck_roll_rad": self.deck_roll_rad,
                "deck_pitch_rad": self.deck_pitch_rad, "sink_speed_m_s": self.sink_speed_m_s,
                "offset_m": self.offset_m, "offset_ne_m": list(self.offset_ne_m),
                "vehicle_deck_angle_deg": math.degrees(self.vehicle_deck_angle_rad), "success": self.success}


class GearContact:
    """Landing-gear contact with the deck plane, the touchdown record and the resting (attached) state."""

    def __init__(self, vehicle: VehicleConfig, deck: Deck, gear_height_m: float | None = None):
        s = vehicle.gear_half_span_m
        h = vehicle.gear_height_m if gear_height_m is None else gear_height_m
        self.gear_height_m = h
        self.feet_body = np.array([[s, s, h], [s, -s, h], [-s, s, h], [-s, -s, h]])
        self.deck = deck
        self.deck_half_m = deck.cfg.deck_size_m / 2.0
        self.attached = False
        self.armed_for_touchdown = False
        self.touchdowns: list[TouchdownRecord] = []
        self._prev_min_h: float | None = None
        self._prev_t: float | None = None
        self._rel_pos = np.zeros(3)
        self._rel_yaw = 0.0

    @property
    def touchdown(self) -> TouchdownRecord | None:
        return self.touchdowns[-1] if self.touchdowns else None

    def min_foot_height(self, deck: DeckState, pos, R_body: np.ndarray) -> float:
        """Lowest foot height above the deck plane (m); feet outside the deck surface (a square of
        ``deck_size_m`` around the pad centre, in the pad frame) do not count (+inf: over the water)."""
        feet = np.asarray(pos, float) + self.feet_body @ R_body.T
        q = (feet - deck.centre_ned_m) @ deck.rotation          # feet in the pad frame
        inside = (np.abs(q[:, :2]) <= self.deck_half_m).all(axis=1)
        if not inside.any():
            return math.inf
        return float((-q[inside, 2]).min())

    def attach(self, deck: DeckState, pos, yaw_rad: float) -> None:
        """Rest the vehicle on the deck: CoM at the deck point beneath ``pos``, gear height above the plane."""
        q = deck.rotation.T @ (np.asarray(pos, float) - deck.centre_ned_m)
        q[2] = -self.gear_height_m
        self._rel_pos = q
        hdg = math.atan2(deck.rotation[1, 0], deck.rotation[0, 0])
        self._rel_yaw = yaw_rad - hdg
        self.attached = True
        self.armed_for_touchdown = False
        self._prev_min_h = None

    def attached_pose(self, deck: DeckState) -> tuple[np.ndarray, np.ndarray]:
        """(position NED m, R_world_body) of the vehicle resting on the deck."""
        c, s = math.cos(self._rel_yaw), math.sin(self._rel_yaw)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return deck.centre_ned_m + deck.rotation @ self._rel_pos, deck.rotation @ Rz

    def detach(self) -> None:
        self.attached = False
        self._prev_min_h = None

    def check(self, t_s: float, deck: DeckState, pos, vel, R_body: np.ndarray) -> TouchdownRecord | None:
        """Test the flying vehicle (position/velocity NED, R_world_body) against the deck at ``t_s``; returns a
        new touchdown record at first contact (and then attaches), else None."""
        n = deck.normal_down
        c = deck.centre_ned_m
        h_com = -(n[0] * (pos[0] - c[0]) + n[1] * (pos[1] - c[1]) + n[2] * (pos[2] - c[2]))
        reach = self.gear_height_m + 2.0 * float(np.abs(self.feet_body[0, :2]).sum()) + 0.5
        h = h_com - reach if h_com > reach + ARM_HEIGHT_M else self.min_foot_height(deck, pos, R_body)
        if h > ARM_HEIGHT_M and math.isfinite(h):
            self.armed_for_touchdown = True
        rec = None
        if h <= 0.0 and self.armed_for_touchdown:
            t_td = t_s
            if self._prev_min_h is not None and math.isfinite(self._prev_min_h) and self._prev_min_h > 0.0 \
                    and self._prev_t is not None:
                t_td = self._prev_t + (t_s - self._prev_t) * self._prev_min_h / (self._prev_min_h - h)
            rec = self._record(t_td, pos, vel, R_body)
            self.touchdowns.append(rec)
        self._prev_min_h, self._prev_t = h, t_s
        return rec

    def _record(self, t_s: float, pos, vel, R_body: np.ndarray) -> TouchdownRecord:
        d = self.deck.state(t_s)
        pos = np.asarray(pos, float)
        n = d.normal_down
        v_deck = self.deck.point_velocity(t_s, pos)
        sink = float(n @ (np.asarray(vel, float) - v_deck))
        off = pos[:2] - d.centre_ned_m[:2]
        ang = math.acos(max(-1.0, min(1.0, float(R_body[:, 2] @ n))))
        tilt = d.tilt_rad
        return TouchdownRecord(float(t_s), tilt, d.roll_rad, d.pitch_rad, sink, float(np.hypot(*off)),
                               (float(off[0]), float(off[1])), ang, tilt < SUCCESS_TILT_RAD)


def attitude_of(R_body: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles of R_world_body (re-exported for the world)."""
    return euler_from_matrix(R_body)
