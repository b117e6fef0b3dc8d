"""`companion bench hover`: how well the daemon holds its hover over the pad in wind (offset-free hold, issue 12).

    companion bench hover [--scenario paper-harsh] [--wind-m-s 6] [--gust-m-s 1.5] [--gust-tau-s S]
                          [--wind-max-m-s 12] [--wind-from-deg D] [--height-m 3] [--seconds 60] [--settle-s 5]
                          [--seeds 1 | --seed S] [--no-camera] [--sea calm] [--vehicle KEY=VALUE ...] [--margin]
                          [--json]

The daemon's own tick (:class:`companion.runner.TickRunner`: mission, MPC-NE with its response model and
disturbance observer, safety filter) flies the lockstep SITL world (:class:`sitl.world.World`, the scenario's
vehicle, sea and camera, its wind replaced by the options) from the deck: climb, search, ALIGN and WAIT at
``--height-m`` above the pad.  The forecaster is wrapped so that it never reports ready: the mission holds in WAIT
(its hover over the pad before a landing) instead of landing; ``forecast_timeout_s`` and ``align_timeout_s`` are
raised to cover the run.  Deck poses come from the rendered camera through the vision pipeline (``--no-camera``:
the true deck plus noise, as ``companion sim --lockstep --no-camera``).

Measured from ``--settle-s`` after WAIT first begins, for ``--seconds`` of simulation time, at every 20 Hz tick
(world truth, NED):

- ``ref``: the hold error against the mission's reference (the point over the pad the MPC is told to hold; with
  the viewing shift it sits a little upwind of the pad): horizontal RMS and max, vertical RMS, 3-D RMS (m);
- ``pad``: the horizontal distance from the true pad centre: RMS, max (m), and the mean distance of the reference
  from the pad centre (``reference_shift_mean_m``: the mission's upwind viewing shift, by design);
- ``tag_in_view``: the share of camera frames in which the pad was detected (``--no-camera``: not measured);
- ``phases``: the share of the measured ticks per mission phase (a tag lost in a gust shows as REACQUIRE);
- the wind the world blew (mean speed, gust std measured).

``ref`` also carries the RMS of the first and the second half of the measured hover (``xy_rms_first_half_m``,
``xy_rms_second_half_m``): a loop that rings more and more shows a second half above the first.

``--vehicle KEY=VALUE`` (repeatable) replaces scenario vehicle keys (a vehicle unlike the controller's model, e.g.
``response_time_scale=2``).  ``--margin`` flies the margin variants of issue 12, item 3 (:data:`MARGIN_VARIANTS`:
the nominal vehicle, time constant ×0.5 and ×2 — the stub's knob time-scales the whole closed loop, its dead time
with it — dead time +100 ms, gain ×0.7 and ×1.3) on top of ``--vehicle`` and prints one row per variant and seed
(JSON: ``{"config", "margin": {variant: {"runs", "median"}}}``).

Seeds: ``--seeds N`` runs seeds 0..N-1 (``--seed S``: one seed) and prints one row each plus the median.  JSON:
``{"config": {...}, "runs": [{"seed", "ref": {...}, "pad": {...}, "tag_in_view", "phases", "wind", ...}],
"median": {...}}``.  Exit 1 when a run never reached WAIT (no hover to measure), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


MARGIN_VARIANTS: dict[str, dict[str, float]] = {
    "nominal": {},
    "time_x0.5": {"response_time_scale": 0.5},
    "time_x2": {"response_time_scale": 2.0},
    "dead_plus_100ms": {"extra_dead_time_s": 0.1},
    "gain_x0.7": {"response_gain_scale": 0.7},
    "gain_x1.3": {"response_gain_scale": 1.3},
}


class _NeverReady:
    """A forecaster view that computes forecasts as usual but never reports ready and never a measured landing mode
    (``window`` and ``tilt_agnostic`` let WAIT enter LAND without readiness): the mission stays in WAIT."""

    def __init__(self, inner):
        self._inner = inner

    def update(self, obs) -> None:
        self._inner.update(obs)

    def forecast(self, t_s: float):
        fc = self._inner.forecast(t_s)
        return dataclasses.replace(fc, ready=False, landing_mode="", landing_mode_reason="", window_now=False,
                                   quality_measured=False, trusted_horizon_s=0.0)

    def stop(self) -> None:
        return self._inner.stop()

    @property
    def ready(self) -> bool:
        return False

    @property
    def model_name(self) -> str:
        return self._inner.model_name


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper-harsh", help="bundled scenario name or YAML path (default paper-harsh)")
    parser.add_argument("--config", default=None, help="daemon config (default: the bundled config/companion.yaml)")
    parser.add_argument("--wind-m-s", type=float, default=6.0, help="mean wind speed, m/s (default 6)")
    parser.add_argument("--gust-m-s", type=float, default=1.5, help="gust standard deviation per axis, m/s (default 1.5)")
    parser.add_argument("--gust-tau-s", type=float, default=None, help="gust correlation time, s (default: scenario's)")
    parser.add_argument("--wind-max-m-s", type=float, default=None, help="wind speed clip, m/s (default: scenario's)")
    parser.add_argument("--wind-from-deg", type=float, default=None, help="wind direction FROM, deg (default: scenario's)")
    parser.add_argument("--sea", default=None, help="replace the scenario's sea model (e.g. calm)")
    parser.add_argument("--height-m", type=float, default=3.0, help="hover height above the pad, m (default 3)")
    parser.add_argument("--seconds", type=float, default=60.0, help="measured hover, s of simulation (default 60)")
    parser.add_argument("--settle-s", type=float, default=5.0, help="not measured after WAIT begins, s (default 5)")
    parser.add_argument("--max-approach-s", type=float, default=180.0,
                        help="give up when WAIT has not begun by then, s of simulation (default 180)")
    parser.add_argument("--seeds", type=int, default=1, help="run seeds 0..N-1 (default 1)")
    parser.add_argument("--seed", type=int, default=None, help="run this one seed")
    parser.add_argument("--no-camera", action="store_true", help="true deck + noise instead of camera + vision")
    parser.add_argument("--vehicle", action="append", default=[], metavar="KEY=VALUE",
                        help="replace a scenario vehicle key (e.g. response_time_scale=2); repeatable")
    parser.add_argument("--margin", action="store_true",
                        help="fly the margin variants (time constant x0.5/x2, dead time +100 ms, gain x0.7/x1.3)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _scenario(args, vehicle: dict):
    from sitl.scenario import load_scenario, with_vehicle

    sc = load_scenario(args.scenario)
    w = sc.wind
    wind = dataclasses.replace(
        w, mean_m_s=float(args.wind_m_s), gust_std_m_s=float(args.gust_m_s),
        gust_tau_s=w.gust_tau_s if args.gust_tau_s is None else float(args.gust_tau_s),
        max_m_s=w.max_m_s if args.wind_max_m_s is None else float(args.wind_max_m_s),
        from_deg=w.from_deg if args.wind_from_deg is None else float(args.wind_from_deg))
    sc = dataclasses.replace(sc, wind=wind)
    if args.sea:
        sc = dataclasses.replace(sc, sea=dataclasses.replace(sc.sea, model=str(args.sea)))
    return with_vehicle(sc, vehicle)


def _num(v) -> float:
    """A flight-record field as a float: a tick without a reference records it blank (or None): NaN."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def hover_run(base_cfg, scenario, seed: int, *, height_m: float, seconds: float, settle_s: float,
              camera: bool = True, max_approach_s: float = 180.0, noise_rad: float = 0.005) -> dict:
    """One lockstep hover (see the module docstring); returns its figures (``reached_wait`` False: no hover)."""
    from companion.adapters.calibration import Calibration, write_opencv_calibration
    from companion.adapters.sitl_world import WorldPort
    from companion.commands.sim import NoisyTruthDeck, _intrinsic_matrix, camera_poses, sitl_config
    from companion.core import Core
    from companion.forecast_driver import InlineForecaster
    from companion.pipeline.forecaster import make_forecaster
    from companion.runner import TickInputs, TickRunner
    from sitl.world import World

    world = World(scenario, seed=seed)
    intr = world.camera().intrinsics()
    scratch = tempfile.TemporaryDirectory(prefix="bench-hover-")
    calibration_file = str(Path(scratch.name) / "camera.yaml")
    write_opencv_calibration(calibration_file, _intrinsic_matrix(intr), np.zeros(5), intr["width_px"], intr["height_px"])
    cfg = sitl_config(base_cfg, intr, calibration_file=calibration_file)
    horizon_s = max_approach_s + settle_s + seconds + 60.0
    cfg = dataclasses.replace(cfg, mission=dataclasses.replace(
        cfg.mission, align_height_m=float(height_m), forecast_timeout_s=horizon_s, align_timeout_s=horizon_s))
    core = Core.from_config(cfg, autostart=True, clock_for_solve=time.perf_counter,
                            forecaster=_NeverReady(InlineForecaster(make_forecaster, cfg.forecast)))
    port = WorldPort(world)
    runner = TickRunner(cfg, core, port, None, record_telemetry=False, max_duration_s=None)
    truth = NoisyTruthDeck(np.random.default_rng(seed), noise_rad, intr["fps"])
    frame_count = [0]

    def on_frame(t_cap, seq, img):
        frame_count[0] += 1

    vision = None
    if camera:
        from companion.deck_frames import FrameAnalyser

        vision = FrameAnalyser(cfg, Calibration(_intrinsic_matrix(intr), np.zeros(5), intr["width_px"],
                                                intr["height_px"], "sitl"))
        world.enable_camera(True)
    period = 1.0 / cfg.mission.control_rate_hz
    wait_t0 = None
    t_end = None
    err_ref, err_pad, phases, winds, shift = [], [], {}, [], []
    frames = detected = 0
    k = 0
    while True:
        k += 1
        world.step(k * period - world.t_s)
        t = round(k * period, 6)
        measuring = t_end is not None and t >= wait_t0 + settle_s
        if vision is not None:
            n_before = frame_count[0]
            poses = camera_poses(vision, port, world, on_frame)
            if measuring:
                frames += frame_count[0] - n_before
                detected += len(poses)
        else:
            poses = truth(world, t)
        res = runner.tick(TickInputs(t, tuple(poses)))
        phase = res.output.phase
        if wait_t0 is None:
            if phase == "WAIT":
                wait_t0 = t
                t_end = t + settle_s + seconds
            elif t > max_approach_s or runner.exit_reason(t, stand_down_final=True) is not None:
                break
        if measuring:
            v = world.vehicle_state
            pos = np.asarray(v.position_ned_m, dtype=float)
            rec = res.output.record
            ref = np.array([_num(rec.get(k)) for k in ("ref_x_m", "ref_y_m", "ref_z_m")], dtype=float)
            pad = np.asarray(world.deck_state.centre_ned_m, dtype=float)
            if np.all(np.isfinite(ref)):
                err_ref.append(pos - ref)
                shift.append(float(np.hypot(ref[0] - pad[0], ref[1] - pad[1])))
            err_pad.append(pos[:2] - pad[:2])
            phases[phase] = phases.get(phase, 0) + 1
            winds.append(world.wind_ned_m_s)
            if t >= t_end or runner.exit_reason(t, stand_down_final=True) is not None:
                break
    scratch.cleanup()
    out = {"seed": seed, "reached_wait": wait_t0 is not None, "wait_start_s": wait_t0,
           "measured_s": round(len(err_pad) * period, 2)}
    if not err_pad:
        return out
    er = np.array(err_ref) if err_ref else np.zeros((0, 3))
    ep = np.array(err_pad)
    h_ref = np.hypot(er[:, 0], er[:, 1]) if len(er) else np.array([math.nan])
    h_pad = np.hypot(ep[:, 0], ep[:, 1])
    half = len(h_ref) // 2
    wv = np.array(winds)
    speed = np.hypot(wv[:, 0], wv[:, 1])
    n = sum(phases.values())
    out.update({
        "ref": {"xy_rms_m": float(np.sqrt(np.mean(h_ref ** 2))), "xy_max_m": float(np.max(h_ref)),
                "z_rms_m": float(np.sqrt(np.mean(er[:, 2] ** 2))) if len(er) else math.nan,
                "rms_3d_m": float(np.sqrt(np.mean(np.sum(er ** 2, axis=1)))) if len(er) else math.nan,
                "xy_mean_offset_m": [float(x) for x in er[:, :2].mean(axis=0)] if len(er) else [math.nan] * 2,
                "xy_rms_first_half_m": float(np.sqrt(np.mean(h_ref[:half] ** 2))) if half else math.nan,
                "xy_rms_second_half_m": float(np.sqrt(np.mean(h_ref[half:] ** 2))) if half else math.nan},
        "pad": {"xy_rms_m": float(np.sqrt(np.mean(h_pad ** 2))), "xy_max_m": float(np.max(h_pad)),
                "reference_shift_mean_m": float(np.mean(shift)) if shift else math.nan},
        "tag_in_view": (detected / frames) if frames else None,
        "phases": {p: c / n for p, c in sorted(phases.items())},
        "wind": {"mean_speed_m_s": float(np.mean(speed)), "speed_std_m_s": float(np.std(speed)),
                 "max_speed_m_s": float(np.max(speed))},
    })
    return out


def _median(runs: list[dict]) -> dict:
    ok = [r for r in runs if "ref" in r]
    if not ok:
        return {}
    med = lambda xs: float(np.median([x for x in xs if x is not None and np.isfinite(x)])) if xs else math.nan
    return {"ref_xy_rms_m": med([r["ref"]["xy_rms_m"] for r in ok]), "ref_xy_max_m": med([r["ref"]["xy_max_m"] for r in ok]),
            "ref_xy_rms_first_half_m": med([r["ref"]["xy_rms_first_half_m"] for r in ok]),
            "ref_xy_rms_second_half_m": med([r["ref"]["xy_rms_second_half_m"] for r in ok]),
            "ref_z_rms_m": med([r["ref"]["z_rms_m"] for r in ok]), "ref_rms_3d_m": med([r["ref"]["rms_3d_m"] for r in ok]),
            "pad_xy_rms_m": med([r["pad"]["xy_rms_m"] for r in ok]), "pad_xy_max_m": med([r["pad"]["xy_max_m"] for r in ok]),
            "tag_in_view": med([r["tag_in_view"] for r in ok if r["tag_in_view"] is not None])
            if any(r["tag_in_view"] is not None for r in ok) else None}


def _heading(args: argparse.Namespace, conf: dict) -> str:
    vehicle = ", ".join(f"{k}={v:g}" for k, v in conf["vehicle"].items())
    return (f"hover {args.height_m:g} m above the pad, {conf['scenario']} (sea {conf['sea']}), wind "
            f"{conf['wind_m_s']:g} m/s from {conf['wind_from_deg']:g}° gusts σ {conf['gust_m_s']:g} m/s "
            f"(τ {conf['gust_tau_s']:g} s, clip {conf['wind_max_m_s']:g}), {args.seconds:g} s after "
            f"{args.settle_s:g} s settling, camera {'on' if conf['camera'] else 'off'}"
            + (f", vehicle {vehicle}" if vehicle else ""))


def main(args: argparse.Namespace) -> int:
    from companion.config import ConfigError, default_config_path, load_config
    from sitl.scenario import ScenarioError, parse_vehicle_overrides

    for key in ("seconds", "height_m"):
        if not getattr(args, key) > 0:
            print(f"companion bench hover: --{key.replace('_', '-')} must be > 0", file=sys.stderr)
            return 2
    if args.wind_m_s < 0 or args.gust_m_s < 0 or args.settle_s < 0 or args.seeds < 1:
        print("companion bench hover: --wind-m-s, --gust-m-s, --settle-s must be >= 0 and --seeds >= 1", file=sys.stderr)
        return 2
    path = args.config or str(default_config_path())
    try:
        base = load_config(path)
    except ConfigError as exc:
        print(exc.report(path), file=sys.stderr)
        return 2
    try:
        vehicle = parse_vehicle_overrides(args.vehicle)
        sc = _scenario(args, vehicle)
        from sitl.sea import SEAS

        if sc.sea.model not in SEAS:
            raise ValueError(f"--sea {sc.sea.model!r} unknown; known: {', '.join(SEAS)}")
        if not (sc.wind.gust_tau_s > 0 and 0 <= sc.wind.mean_m_s <= sc.wind.max_m_s):
            raise ValueError("wind: need --gust-tau-s > 0 and 0 <= --wind-m-s <= the clip (--wind-max-m-s)")
    except (ScenarioError, ValueError) as exc:
        print(f"companion bench hover: {exc}", file=sys.stderr)
        return 2
    seeds = [args.seed] if args.seed is not None else list(range(args.seeds))
    conf = {"scenario": args.scenario, "sea": sc.sea.model, "wind_m_s": sc.wind.mean_m_s, "gust_m_s": sc.wind.gust_std_m_s,
            "gust_tau_s": sc.wind.gust_tau_s, "wind_max_m_s": sc.wind.max_m_s, "wind_from_deg": sc.wind.from_deg,
            "height_m": args.height_m, "seconds": args.seconds, "settle_s": args.settle_s, "camera": not args.no_camera,
            "vehicle": vehicle}

    def fly(scenario) -> list[dict]:
        return [hover_run(base, scenario, s, height_m=args.height_m, seconds=args.seconds, settle_s=args.settle_s,
                          camera=not args.no_camera, max_approach_s=args.max_approach_s) for s in seeds]

    if args.margin:
        from sitl.scenario import with_vehicle

        margin = {}
        for name, knobs in MARGIN_VARIANTS.items():
            runs = fly(with_vehicle(sc, knobs, f"margin variant {name}"))
            margin[name] = {"vehicle": knobs, "runs": runs, "median": _median(runs)}
        if args.json:
            print(json.dumps({"config": conf, "margin": margin}))
        else:
            print(_heading(args, conf) + "; margin variants")
            print("variant | seed | ref xy RMS m (1st / 2nd half) | ref xy max m | pad xy RMS m | tag in view | phases")
            for name, m in margin.items():
                for r in m["runs"]:
                    if "ref" not in r:
                        print(f"{name} | {r['seed']} | no hover measured (WAIT reached: {r['reached_wait']})")
                        continue
                    f = r["ref"]
                    tag = "-" if r["tag_in_view"] is None else f"{100 * r['tag_in_view']:5.1f} %"
                    ph = ", ".join(f"{k} {100 * v:.0f} %" for k, v in r["phases"].items())
                    print(f"{name} | {r['seed']} | {f['xy_rms_m']:.3f} ({f['xy_rms_first_half_m']:.3f} / "
                          f"{f['xy_rms_second_half_m']:.3f}) | {f['xy_max_m']:.3f} | {r['pad']['xy_rms_m']:.3f} | "
                          f"{tag} | {ph}")
        return 0 if all("ref" in r for m in margin.values() for r in m["runs"]) else 1
    runs = fly(sc)
    result = {"config": conf, "runs": runs, "median": _median(runs)}
    if args.json:
        print(json.dumps(result))
    else:
        print(_heading(args, conf))
        print("seed | ref xy RMS / max m | ref z RMS m | 3-D RMS m | pad xy RMS / max m (ref shift) | tag in view | "
              "wind mean/max m/s | phases")
        for r in runs:
            if "ref" not in r:
                print(f"{r['seed']:4d} | no hover measured (WAIT reached: {r['reached_wait']})")
                continue
            f, p = r["ref"], r["pad"]
            tag = "-" if r["tag_in_view"] is None else f"{100 * r['tag_in_view']:5.1f} %"
            ph = ", ".join(f"{k} {100 * v:.0f} %" for k, v in r["phases"].items())
            print(f"{r['seed']:4d} | {f['xy_rms_m']:.3f} / {f['xy_max_m']:.3f} | {f['z_rms_m']:.3f} | {f['rms_3d_m']:.3f} | "
                  f"{p['xy_rms_m']:.3f} / {p['xy_max_m']:.3f} ({p['reference_shift_mean_m']:.2f}) | {tag} | "
                  f"{r['wind']['mean_speed_m_s']:.1f} / "
                  f"{r['wind']['max_speed_m_s']:.1f} | {ph}")
        m = result["median"]
        if m:
            tag = "-" if m["tag_in_view"] is None else f"{100 * m['tag_in_view']:5.1f} %"
            print(f"median | {m['ref_xy_rms_m']:.3f} / {m['ref_xy_max_m']:.3f} | {m['ref_z_rms_m']:.3f} | "
                  f"{m['ref_rms_3d_m']:.3f} | {m['pad_xy_rms_m']:.3f} / {m['pad_xy_max_m']:.3f} | {tag}")
    return 0 if all("ref" in r for r in runs) else 1
