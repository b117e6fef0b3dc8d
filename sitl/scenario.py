"""SITL scenarios: YAML files describing the sea, deck, wind, airframe, camera, link and injected events.

A scenario is a tree of frozen dataclasses loaded from ``sitl/scenarios/<name>.yaml`` (or any path).  Every key
is checked: unknown keys, wrong types and out-of-range values raise :class:`ScenarioError` naming the file and
the dotted key.  Units are in the key names; angles in the YAML are in degrees (``*_deg``), everything inside
the simulator is SI and radians.

World frame: PX4 local NED (x north, y east, z down), origin = where the autopilot's estimator started, i.e. the
mean position of the pad centre unless ``deck.position_ned_m`` says otherwise.

This module is part of the SITL stub: it must never import ``companion`` (it may not share the daemon's model).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


class ScenarioError(ValueError):
    """A scenario file is missing, malformed or has a bad value (the message names file and key)."""


@dataclass(frozen=True)
class DriftConfig:
    """Slowly drifting sea spectrum: every mode frequency wanders by ±``freq_fraction`` and every amplitude by
    ±``amp_fraction`` with period ``period_s`` (each mode with its own seeded phase)."""

    period_s: float = 0.0
    freq_fraction: float = 0.0
    amp_fraction: float = 0.0


@dataclass(frozen=True)
class SeaConfig:
    """Deck roll/pitch/heave source.  ``model``: calm | paper-harsh | irregular (sitl.sea); ``max_tilt_deg``
    rescales paper-harsh (0 = the model's default); ``heave_scale`` scales the heave."""

    model: str = "paper-harsh"
    max_tilt_deg: float = 0.0
    heave_scale: float = 1.0
    drift: DriftConfig = field(default_factory=DriftConfig)


@dataclass(frozen=True)
class DeckConfig:
    """The pad on the deck.  ``position_ned_m``: mean pad centre (world NED); ``heading_deg``: boat heading (the
    deck's x axis, roll b4 is about it); ``pad_size_m``: side of the (white) tag pad; ``deck_size_m``: side of the deck
    surface drawn around it; ``pivot_depth_m``: depth of the roll/pitch pivot below the pad centre; ``freeboard_m``: height of the
    deck above the water (a vehicle that comes down off the deck ditches there); ``tags``: the
    pad's tag36h11 tags as (id, black-border size_m, x_m, y_m) in the pad frame (x forward, y right, z down)."""

    position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    pad_size_m: float = 1.4
    deck_size_m: float = 6.0
    pivot_depth_m: float = 0.0
    freeboard_m: float = 2.0
    tags: tuple[tuple[int, float, float, float], ...] = (   # the daemon's default pad (vision schema)
        (0, 0.15, 0.0, 0.0), (1, 0.45, 0.36, 0.36), (2, 0.45, 0.36, -0.36), (3, 0.45, -0.36, 0.36),
        (4, 0.45, -0.36, -0.36), (5, 0.12, 0.27, 0.0), (6, 0.12, -0.27, 0.0), (7, 0.12, 0.0, 0.27),
        (8, 0.12, 0.0, -0.27))


@dataclass(frozen=True)
class WindConfig:
    """Wind (world NED, horizontal): mean ``mean_m_s`` blowing FROM ``from_deg`` (meteorological), gusts as a
    first-order Gauss–Markov process of standard deviation ``gust_std_m_s`` and correlation time ``gust_tau_s``
    per axis (vertical at a third), total speed clipped to ``max_m_s``."""

    mean_m_s: float = 0.0
    from_deg: float = 270.0
    gust_std_m_s: float = 0.0
    gust_tau_s: float = 2.0
    max_m_s: float = 12.0


@dataclass(frozen=True)
class VehicleConfig:
    """The vehicle as PX4 flies it: PX4's multicopter velocity/attitude control with its default parameters on
    PX4's SIH quadrotor airframe (sitl.physics implements the structure; PX4 parameter names in the comments).

    Airframe (SIH defaults): 1 kg, four rotors of 5 N (``thrust_to_weight`` = 4·SIH_T_MAX / (SIH_MASS·g)), motor
    lag ``thrust_tau_s``, drag a = −c_lin·v_air − c_quad·|v_air|·v_air (SIH: linear SIH_KDV/SIH_MASS, no quadratic
    term).  Attitude: P on the angle error to a rate setpoint (``attitude_p_1_s``, limited to ``rate_max_deg_s``),
    the closed body-rate loop as a first-order lag ``rate_tau_s`` (yaw: ``yaw_rate_tau_s``).  Velocity loop: PID on
    the velocity error to an acceleration (``vel_*``), tilt limit ``tilt_max_deg``, thrust limits, vertical priority,
    anti-windup; setpoints reach it ``setpoint_latency_s`` after reception; it feeds back (and PX4 reports) the
    estimator's velocity, ``vel_estimate_delay_*_s`` behind the truth.

    Mismatch knobs (a vehicle that differs from the nominal one; all 1.0 / 0.0 = nominal): ``response_gain_scale``
    multiplies every velocity and yaw-rate setpoint the vehicle receives; ``response_time_scale`` > 1 makes the
    velocity (and yaw-rate) response that many times slower (the whole loop is time-scaled: gains, lags, filter and
    latency; in still air the drag's share is kept, so the closed-loop step response is y(t/scale));
    ``extra_dead_time_s`` is an additional transport delay of the received setpoints.

    Battery ``battery_capacity_mah`` drawing ``hover_current_a`` at hover (∝ thrust^1.5); landing gear: 4 feet at
    (±gear_half_span_m, ±gear_half_span_m, gear_height_m) in body FRD."""

    mass_kg: float = 1.0                  # SIH_MASS
    thrust_to_weight: float = 2.0394      # 4 · SIH_T_MAX (5 N) / (SIH_MASS · g)
    thrust_tau_s: float = 0.05            # SIH_T_TAU
    drag_lin_1_s: float = 1.0             # SIH_KDV (1 N/(m/s)) / SIH_MASS, all three axes
    drag_quad_1_m: float = 0.0            # SIH has no quadratic drag
    tilt_max_deg: float = 45.0            # MPC_TILTMAX_AIR
    vel_xy_p_acc_1_s: float = 1.8         # MPC_XY_VEL_P_ACC
    vel_xy_i_acc_1_s2: float = 0.4        # MPC_XY_VEL_I_ACC
    vel_xy_d_acc: float = 0.2             # MPC_XY_VEL_D_ACC (s · 1/s: acceleration per acceleration)
    vel_z_p_acc_1_s: float = 4.0          # MPC_Z_VEL_P_ACC
    vel_z_i_acc_1_s2: float = 2.0         # MPC_Z_VEL_I_ACC
    vel_z_d_acc: float = 0.0              # MPC_Z_VEL_D_ACC
    vel_deriv_lp_hz: float = 5.0          # MPC_VELD_LP: low-pass of the velocity derivative for the D term
    thr_min_frac: float = 0.12            # MPC_THR_MIN (fraction of full thrust)
    thr_max_frac: float = 1.0             # MPC_THR_MAX
    thr_xy_margin_frac: float = 0.3       # MPC_THR_XY_MARG: horizontal thrust kept under vertical priority
    attitude_p_1_s: float = 6.5           # MC_ROLL_P = MC_PITCH_P
    rate_max_deg_s: float = 220.0         # MC_ROLLRATE_MAX = MC_PITCHRATE_MAX
    rate_tau_s: float = 0.03              # closed roll/pitch rate loop (MC_ROLLRATE_P/I/D on SIH's inertia + motors)
    yaw_rate_tau_s: float = 0.30          # closed yaw-rate loop (MC_YAWRATE_P/I on SIH's yaw authority)
    yaw_torque_cutoff_hz: float = 2.0     # MC_YAW_TQ_CUTOFF: low-pass on the yaw torque command
    setpoint_latency_s: float = 0.03      # MAVLink → trajectory_setpoint → mc_pos_control (runs at the EKF rate)
    vel_estimate_delay_xy_s: float = 0.07  # EKF2 horizontal velocity estimate behind the truth (fed back, reported)
    vel_estimate_delay_z_s: float = 0.0   # EKF2 vertical velocity estimate behind the truth
    response_gain_scale: float = 1.0
    response_time_scale: float = 1.0
    extra_dead_time_s: float = 0.0
    battery_capacity_mah: float = 5000.0
    battery_cells: int = 4
    hover_current_a: float = 15.0
    initial_battery: float = 1.0
    gear_half_span_m: float = 0.18
    gear_height_m: float = 0.15


@dataclass(frozen=True)
class StartConfig:
    """Initial vehicle state: on the pad (``on_deck``) or hovering (armed, HOLD) at ``position_ned_m``."""

    on_deck: bool = True
    position_ned_m: tuple[float, float, float] = (0.0, 0.0, -5.0)
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class CameraConfig:
    """Downward camera.  Pinhole intrinsics (pixels), ``fps`` with Gaussian period jitter ``jitter_s``, delivery
    ``latency_s`` after capture, pixel noise σ ``noise_std`` (grey levels), motion blur ``blur_px``, raw mono8 or
    JPEG.  Extrinsics: camera (OpenCV) relative to body FRD, translation in body metres, body→camera roll/pitch/yaw
    (ZYX, degrees) — the default looks straight down with image-up = forward (same as the daemon's default)."""

    width_px: int = 1280
    height_px: int = 720
    fx_px: float = 900.0
    fy_px: float = 900.0
    cx_px: float = 640.0
    cy_px: float = 360.0
    fps: float = 30.0
    jitter_s: float = 0.002
    latency_s: float = 0.03
    noise_std: float = 2.0
    blur_px: float = 0.0
    jpeg: bool = False
    jpeg_quality: int = 85
    extrinsic_translation_m: tuple[float, float, float] = (0.0, 0.0, 0.1)
    extrinsic_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 90.0)


@dataclass(frozen=True)
class LinkConfig:
    """MAVLink link impairments for the whole run: packet loss fraction (each direction) and one-way latency."""

    packet_loss: float = 0.0
    latency_s: float = 0.0


EVENT_TYPES = ("pilot_takeover", "battery_low", "link_loss", "packet_loss", "latency", "tag_occlusion", "rc_loss",
               "camera_freeze", "camera_unplug", "duplicate", "reorder", "fuzz", "foreign_system")
# Events that last ``duration_s`` (> 0) from their start.
WINDOW_EVENT_TYPES = ("link_loss", "packet_loss", "latency", "tag_occlusion", "camera_freeze", "camera_unplug",
                      "duplicate", "reorder", "fuzz", "foreign_system")


@dataclass(frozen=True)
class EventConfig:
    """An injected event at simulation time ``t_s``.

    - ``pilot_takeover``: the pilot flips the mode switch to ``mode`` (default POSCTL); RC becomes available.
    - ``battery_low``: the battery jumps to ``remaining`` (fraction).
    - ``rc_loss``: the RC link is lost (PX4's manual-control loss: NAV_RCL_ACT, see sitl.vehicle).
    - ``link_loss``: no MAVLink traffic either way for ``duration_s``.
    - ``packet_loss``: drop ``fraction`` of the packets for ``duration_s``.
    - ``latency``: add ``latency_s`` one-way for ``duration_s``.
    - ``tag_occlusion``: cover ``fraction`` of the pad in the camera image for ``duration_s``.
    - ``camera_freeze``: the camera repeats its last image (same pixels, new capture times) for ``duration_s``.
    - ``camera_unplug``: the camera delivers no frame for ``duration_s`` (then comes back).
    - ``duplicate``: every MAVLink packet the stub sends is sent twice with probability ``fraction``.
    - ``reorder``: with probability ``fraction`` a packet the stub sends is held back and sent after the next one.
    - ``fuzz``: with probability ``fraction`` per link poll (~50 Hz) a malformed datagram (random bytes, a frame with
      a flipped byte, a truncated frame) is sent, and the same share of real packets has one byte flipped.
    - ``foreign_system``: another vehicle (system id 2) speaks on the companion link at 10 Hz: HEARTBEAT armed in
      OFFBOARD, a LOCAL_POSITION_NED 100 m away, SYS_STATUS with 3 % battery.
    """

    t_s: float
    type: str
    duration_s: float = 0.0
    mode: str = "POSCTL"
    remaining: float = 0.1
    fraction: float = 1.0
    latency_s: float = 0.0


@dataclass(frozen=True)
class Scenario:
    """A complete SITL scenario (see the module docstring)."""

    name: str
    description: str = ""
    seed: int = 0
    duration_s: float = 600.0
    sea: SeaConfig = field(default_factory=SeaConfig)
    deck: DeckConfig = field(default_factory=DeckConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    start: StartConfig = field(default_factory=StartConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    params: dict[str, float] = field(default_factory=dict)
    events: tuple[EventConfig, ...] = ()

    def with_seed(self, seed: int) -> "Scenario":
        return dataclasses.replace(self, seed=int(seed))


# ---------------------------------------------------------------------------------------------------------------
# Loading and validation

_RANGES: dict[str, tuple[float, float]] = {
    "sea.max_tilt_deg": (0.0, 60.0), "sea.heave_scale": (0.0, 10.0),
    "sea.drift.period_s": (0.0, 1e6), "sea.drift.freq_fraction": (0.0, 0.5), "sea.drift.amp_fraction": (0.0, 0.9),
    "deck.pad_size_m": (0.05, 20.0), "deck.deck_size_m": (0.1, 200.0), "deck.pivot_depth_m": (0.0, 50.0), "deck.freeboard_m": (0.1, 50.0),
    "wind.mean_m_s": (0.0, 12.0), "wind.gust_std_m_s": (0.0, 12.0), "wind.gust_tau_s": (0.05, 100.0),
    "wind.max_m_s": (0.0, 12.0),
    "vehicle.mass_kg": (0.05, 100.0), "vehicle.thrust_to_weight": (1.05, 10.0), "vehicle.tilt_max_deg": (5.0, 80.0),
    "vehicle.thrust_tau_s": (0.001, 1.0), "vehicle.drag_lin_1_s": (0.0, 10.0), "vehicle.drag_quad_1_m": (0.0, 10.0),
    "vehicle.vel_xy_p_acc_1_s": (0.01, 50.0), "vehicle.vel_xy_i_acc_1_s2": (0.0, 50.0), "vehicle.vel_xy_d_acc": (0.0, 5.0),
    "vehicle.vel_z_p_acc_1_s": (0.01, 50.0), "vehicle.vel_z_i_acc_1_s2": (0.0, 50.0), "vehicle.vel_z_d_acc": (0.0, 5.0),
    "vehicle.vel_deriv_lp_hz": (0.1, 100.0), "vehicle.thr_min_frac": (0.0, 0.9), "vehicle.thr_max_frac": (0.1, 1.0),
    "vehicle.thr_xy_margin_frac": (0.0, 1.0), "vehicle.attitude_p_1_s": (0.1, 100.0),
    "vehicle.rate_max_deg_s": (1.0, 2000.0), "vehicle.rate_tau_s": (0.001, 2.0), "vehicle.yaw_rate_tau_s": (0.001, 2.0),
    "vehicle.setpoint_latency_s": (0.0, 2.0), "vehicle.yaw_torque_cutoff_hz": (0.1, 1000.0),
    "vehicle.vel_estimate_delay_xy_s": (0.0, 1.0), "vehicle.vel_estimate_delay_z_s": (0.0, 1.0), "vehicle.response_gain_scale": (0.1, 10.0),
    "vehicle.response_time_scale": (0.1, 10.0), "vehicle.extra_dead_time_s": (0.0, 5.0),
    "vehicle.battery_capacity_mah": (1.0, 1e6), "vehicle.battery_cells": (1, 24), "vehicle.hover_current_a": (0.0, 1e4),
    "vehicle.initial_battery": (0.0, 1.0), "vehicle.gear_half_span_m": (0.01, 5.0), "vehicle.gear_height_m": (0.0, 5.0),
    "camera.width_px": (16, 8192), "camera.height_px": (16, 8192), "camera.fx_px": (1.0, 1e5), "camera.fy_px": (1.0, 1e5),
    "camera.fps": (0.1, 240.0), "camera.jitter_s": (0.0, 0.1), "camera.latency_s": (0.0, 5.0),
    "camera.noise_std": (0.0, 100.0), "camera.blur_px": (0.0, 100.0), "camera.jpeg_quality": (1, 100),
    "link.packet_loss": (0.0, 1.0), "link.latency_s": (0.0, 10.0),
    "duration_s": (0.0, 1e7),
}


def _type_name(tp: typing.Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value: typing.Any, tp: typing.Any, where: str, src: str) -> typing.Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ScenarioError(f"{src}: {where}: expected a mapping, got {type(value).__name__}")
        return _build(tp, value, where, src)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ScenarioError(f"{src}: {where}: expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]", src) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(f"{src}: {where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]", src) for i, (v, a) in enumerate(zip(value, args)))
    if origin is dict:
        if not isinstance(value, dict):
            raise ScenarioError(f"{src}: {where}: expected a mapping, got {type(value).__name__}")
        kt, vt = typing.get_args(tp)
        return {_convert(k, kt, f"{where}.{k}", src): _convert(v, vt, f"{where}.{k}", src) for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{src}: {where}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{src}: {where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{src}: {where}: expected a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ScenarioError(f"{src}: {where}: must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{src}: {where}: expected a string, got {value!r}")
        return value
    raise ScenarioError(f"{src}: {where}: unsupported type {_type_name(tp)}")


def _build(cls: type, data: dict, prefix: str, src: str) -> typing.Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        where = f"{prefix}." if prefix else ""
        raise ScenarioError(f"{src}: unknown key(s) {', '.join(where + str(k) for k in unknown)}; "
                            f"known: {', '.join(sorted(names))}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}" if prefix else f.name
        if f.name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ScenarioError(f"{src}: missing required key {key}")
            continue
        value = _convert(data[f.name], hints[f.name], key, src)
        if key in _RANGES and isinstance(value, (int, float)):
            lo, hi = _RANGES[key]
            if not lo <= value <= hi:
                raise ScenarioError(f"{src}: {key} = {value} out of range [{lo}, {hi}]")
        kwargs[f.name] = value
    return cls(**kwargs)


def _check(sc: Scenario, src: str) -> None:
    from sitl.sea import SEAS  # local: the sea module is light, but keep the import graph obvious

    if sc.sea.model not in SEAS:
        raise ScenarioError(f"{src}: sea.model {sc.sea.model!r} unknown; known: {', '.join(SEAS)}")
    c = sc.camera
    if not (0 <= c.cx_px <= c.width_px and 0 <= c.cy_px <= c.height_px):
        raise ScenarioError(f"{src}: camera.cx_px/cy_px must lie inside the image")
    for i, ev in enumerate(sc.events):
        key = f"events[{i}]"
        if ev.type not in EVENT_TYPES:
            raise ScenarioError(f"{src}: {key}.type {ev.type!r} unknown; known: {', '.join(EVENT_TYPES)}")
        if ev.t_s < 0:
            raise ScenarioError(f"{src}: {key}.t_s must be >= 0")
        if ev.type in WINDOW_EVENT_TYPES and ev.duration_s <= 0:
            raise ScenarioError(f"{src}: {key}.duration_s must be > 0 for {ev.type}")
        if not 0.0 <= ev.fraction <= 1.0:
            raise ScenarioError(f"{src}: {key}.fraction must be in [0, 1]")
        if not 0.0 <= ev.remaining <= 1.0:
            raise ScenarioError(f"{src}: {key}.remaining must be in [0, 1]")
        if ev.type == "pilot_takeover" and ev.mode not in ("POSCTL", "ALTCTL", "MANUAL", "STABILIZED"):
            raise ScenarioError(f"{src}: {key}.mode must be POSCTL, ALTCTL, MANUAL or STABILIZED")
    from sitl.vehicle import DEFAULT_PARAMS  # the parameter table lives with the autopilot

    for name in sc.params:
        if name not in DEFAULT_PARAMS:
            raise ScenarioError(f"{src}: params.{name}: unknown parameter; known: {', '.join(sorted(DEFAULT_PARAMS))}")


def scenario_from_dict(data: typing.Any, source: str = "<dict>") -> Scenario:
    """Build and validate a :class:`Scenario` from a parsed YAML mapping."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: top level must be a mapping")
    sc = _build(Scenario, data, "", source)
    _check(sc, source)
    return sc


def parse_vehicle_overrides(items: typing.Iterable[str], option: str = "--vehicle") -> dict[str, float | int]:
    """``KEY=VALUE`` command-line items (numbers; an integer literal stays an int) as a mapping for
    :func:`with_vehicle`; ValueError names the item."""
    out: dict[str, float | int] = {}
    for it in items:
        if "=" not in it:
            raise ValueError(f"{option} {it!r}: expected KEY=VALUE")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = int(v) if v.strip().lstrip("+-").isdigit() else float(v)
        except ValueError:
            raise ValueError(f"{option} {it!r}: VALUE must be a number") from None
    return out


def with_vehicle(sc: Scenario, overrides: dict[str, typing.Any], source: str = "--vehicle") -> Scenario:
    """``sc`` with its vehicle keys replaced (the same validation as a scenario file: known keys, types, ranges)."""
    if not overrides:
        return sc
    data = dict(dataclasses.asdict(sc.vehicle), **overrides)
    return dataclasses.replace(sc, vehicle=_build(VehicleConfig, data, "vehicle", source))


def available_scenarios() -> list[str]:
    """Names of the bundled scenarios (``sitl/scenarios/*.yaml``)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str, seed: int | None = None) -> Scenario:
    """Load a bundled scenario by name (``paper-harsh``) or a YAML file by path; ``seed`` overrides its seed."""
    path = Path(name_or_path)
    if not (path.suffix in (".yaml", ".yml") and path.exists()):
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
        if not path.exists():
            raise ScenarioError(f"unknown scenario {name_or_path!r}; bundled: {', '.join(available_scenarios())}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from None
    sc = scenario_from_dict(data, str(path))
    return sc.with_seed(seed) if seed is not None else sc
