"""The mission in wind, in lockstep: the real Core (forecaster, MPC) against sitl.world.World in the
paper-harsh-wind10 scenario (10 m/s mean wind, 2 m/s gusts), with a camera modelled by its field of view only.

``FootprintCamera``: the deck pose (true pose + Gaussian noise) is delivered at the camera rate only while the pad
centre projects into the image of the scenario's camera (pinhole intrinsics, extrinsics, the vehicle's true
attitude — a vehicle leaning into the wind looks downwind), so the search, the tag losses and the re-acquisition
depend on where the vehicle flies exactly as with the rendered camera, at a fraction of the cost.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from companion.config import CompanionConfig
from companion.core import Core, CoreInputs
from companion.messages import DeckPose, FlightControllerStatus, VehicleState
from companion.pipeline.geometry import quat_to_matrix, rpy_to_matrix
from sitl.scenario import load_scenario
from sitl.world import World

SCENARIO = "paper-harsh-wind10"


class FootprintCamera:
    """Pad visibility from the camera geometry; ``hidden``: (t0, t1) intervals with no detection at all."""

    def __init__(self, world: World, seed: int, edge_margin_px: float = 20.0, noise_rad: float = 0.005):
        c = world.scenario.camera
        self.c = c
        self.R_body_cam = rpy_to_matrix(*(math.radians(a) for a in c.extrinsic_rpy_deg))
        self.t_body_cam = np.asarray(c.extrinsic_translation_m, float)
        self.margin = edge_margin_px
        self.noise = noise_rad
        self.rng = np.random.default_rng(seed)
        self.hidden: list[tuple[float, float]] = []
        self.next_t = 0.0

    def sees(self, world: World) -> bool:
        v, d = world.vehicle_state, world.deck_state
        R_wb = quat_to_matrix(v.quaternion)
        p_b = R_wb.T @ (np.asarray(d.centre_ned_m, float) - np.asarray(v.position_ned_m, float))
        x, y, z = self.R_body_cam.T @ (p_b - self.t_body_cam)
        c = self.c
        return z > 0.3 and abs(x / z) * c.fx_px < c.cx_px - self.margin and abs(y / z) * c.fy_px < c.cy_px - self.margin

    def frames(self, world: World) -> list[DeckPose]:
        out = []
        t = world.t_s
        while self.next_t <= t:
            self.next_t += 1.0 / self.c.fps
            if any(a <= t < b for a, b in self.hidden) or not self.sees(world):
                continue
            d = world.deck_state
            r = d.roll_rad + self.rng.normal(0.0, self.noise)
            p = d.pitch_rad + self.rng.normal(0.0, self.noise)
            out.append(DeckPose(t, tuple(float(x) for x in d.centre_ned_m), r, p, 0.0,
                                math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p))))))
        return out


class WindRun:
    """Core + World in lockstep; the daemon's camera config is the scenario camera's (its calibration file written
    into ``calib_dir``, as ``companion sim`` does)."""

    def __init__(self, seed: int, calib_dir, scenario=SCENARIO):
        self.world = World(scenario, seed=seed)
        sc = self.world.scenario
        calib = str(calib_dir / "camera.yaml")
        self.world.camera().write_calibration(calib)
        base = CompanionConfig()
        cfg = dataclasses.replace(base, camera=dataclasses.replace(
            base.camera, width_px=sc.camera.width_px, height_px=sc.camera.height_px, fps=sc.camera.fps,
            calibration_file=calib,
            extrinsic_translation_m=tuple(sc.camera.extrinsic_translation_m),
            extrinsic_rpy_deg=tuple(sc.camera.extrinsic_rpy_deg)))
        self.cfg = cfg
        self.core = Core.from_config(cfg, autostart=True)
        self.camera = FootprintCamera(self.world, seed)
        self.rows: list[dict] = []
        self.events: list[tuple[float, str]] = []
        self.start_xy = tuple(self.world.vehicle_state.position_ned_m[:2])

    def run(self, duration_s: float, until=None) -> None:
        period = 1.0 / self.cfg.mission.control_rate_hz
        t_end = self.world.t_s + duration_s
        while self.world.t_s < t_end:
            self.world.step(period)
            w, t = self.world, self.world.t_s
            v = w.vehicle_state
            vs = VehicleState(t, v.position_ned_m, v.velocity_ned_m_s, v.acceleration_ned_m_s2, v.quaternion,
                              v.body_rates_rad_s[2], int(t * 1000))
            fc = FlightControllerStatus(t, v.armed, v.mode, v.landed_state, v.battery_remaining, True,
                                        float(v.thrust_ratio), int(t * 1000))
            out = self.core.step(CoreInputs(vs, fc, tuple(self.camera.frames(w))), t)
            if out.setpoint is not None:
                w.send_velocity_ned(out.setpoint.velocity_ned_m_s, out.setpoint.yaw_rate_rad_s)
            for a in out.actions:
                {"arm": w.arm, "start_offboard": lambda: w.set_mode("OFFBOARD"),
                 "disarm": lambda: w.disarm(force=self.cfg.autopilot.force_disarm_on_touchdown),
                 "hand_back": w.hold}[a]()
            self.rows.append(out.record)
            self.events.extend((t, e) for e in out.events)
            if self.core.phase.value in ("DONE", "HANDED_BACK", "FAILED", "STAND_DOWN"):
                return
            if until is not None and until(self):
                return

    def phase_rows(self, phase: str) -> list[dict]:
        return [r for r in self.rows if r["phase"] == phase]


def _dist_xy(r: dict, xy) -> float:
    return math.hypot(r["x_m"] - xy[0], r["y_m"] - xy[1])


def test_search_holds_against_a_10_m_s_crosswind_and_finds_the_pad(tmp_path):
    """paper-harsh-wind10: 10 m/s from 250 deg with 2 m/s gusts, a crosswind for the vehicle heading north; the
    vehicle leans about 20 deg into it, so its camera looks downwind of the point below it."""
    run = WindRun(101, tmp_path)
    run.run(70.0, until=lambda r: r.core.phase.value == "ALIGN")
    assert run.core.phase.value == "ALIGN", [e for _, e in run.events if "phase" in e]
    search = run.phase_rows("SEARCH")
    assert search and max(_dist_xy(r, run.start_xy) for r in search) < 4.0, \
        "the vehicle was blown away from the take-off point during the search"


def test_a_tag_lost_in_the_wind_is_reacquired_over_the_pad_and_the_landing_completes(tmp_path):
    run = WindRun(102, tmp_path, "paper-harsh")
    run.run(90.0, until=lambda r: r.core.phase.value == "WAIT")
    assert run.core.phase.value == "WAIT", [e for _, e in run.events if "phase" in e]
    t0 = run.world.t_s
    run.camera.hidden.append((t0, t0 + 6.0))  # 6 s without any detection
    run.run(30.0, until=lambda r: r.world.t_s > t0 + 6.0 and r.core.phase.value in ("WAIT", "LAND", "ALIGN"))
    phases = [e for t, e in run.events if t >= t0 and "phase" in e]
    assert any("-> REACQUIRE: tag lost" in e for e in phases), phases
    assert any("tag re-acquired" in e for e in phases), phases
    pad = tuple(run.world.deck_state.centre_ned_m[:2])
    reacq = [r for r in run.rows if r["phase"] == "REACQUIRE" and r["t_s"] >= t0]
    assert reacq and max(_dist_xy(r, pad) for r in reacq) < 3.0, "REACQUIRE did not hold near the pad"
    run.run(150.0)
    assert run.core.phase.value == "DONE", [e for _, e in run.events if "phase" in e]
    assert run.world.touchdowns and run.world.touchdowns[0].success


def test_wind_beyond_the_airframe_envelope_hands_back_with_that_reason_not_a_lost_pad(tmp_path):
    """paper-harsh-wind10 flown by the SIH airframe (linear drag 1 1/s, tilt limit 45 deg): it needs about 45 deg
    of tilt to stand still in 10 m/s and is blown off any point it holds."""
    sc = load_scenario(SCENARIO)
    run = WindRun(103, tmp_path, dataclasses.replace(sc, vehicle=dataclasses.replace(sc.vehicle, drag_lin_1_s=1.0)))
    run.run(120.0)
    assert run.core.phase.value == "HANDED_BACK"
    reasons = [e for _, e in run.events if "-> HANDBACK" in e]
    assert reasons and "wind beyond the vehicle's envelope" in reasons[0], reasons
