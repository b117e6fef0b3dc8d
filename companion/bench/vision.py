"""`companion bench vision`: tag detectors on rendered 1080p frames — accuracy, false positives, time per frame.

Scenes (seeded): the default pad (config ``vision.pad_tags``) on a deck tilted up to 0.5 rad in a random
direction, random deck heading, seen from 1–10 m (log-uniform) by a 1920×1080 camera (fx = fy = 1100 px, mild
barrel distortion) on a vehicle rolling/pitching up to ±0.1 rad and offset so that the pad stays in view, with
the renderer's random degradations (motion blur, noise, JPEG, glare, shadow, partial occlusion).

Per scene two frames are rendered: A, then B 1/30 s later (vehicle moving at ~1 m/s, deck turning at
~0.3 rad/s).  A is searched on the full frame (``full_frame_ms``), B by tracking from A's pose (``tracking_ms``;
falls back to the full frame when the crops find nothing).  Times cover detection + pose on one core
(``cv2.setNumThreads(1)``, pupil-apriltags ``nthreads`` 1).  Accuracy: ``tilt_err_deg`` is the angle between the
estimated and the true pad normal in NED (what roll/pitch errors do to the landing), over every frame with a
pose; roll/pitch errors are printed too.  ``detection_rate`` = frames with a pose / frames.
``false_positives`` = detections of pad ids on tag-free frames plus, in pad frames, tags used in the pose whose
id is not in view or whose corners are more than 3 px from the truth (tags the joint fit dropped as outliers are
not passed on and not counted).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import cv2
import numpy as np

from companion.config import CompanionConfig
from companion.pipeline.detect import DetectorSettings, cached_backend, detect_full
from companion.pipeline.geometry import Extrinsics, VehiclePose, deck_pose_world, level_pad_normal_cam, rpy_to_matrix
from companion.pipeline.pose import PadLayout, PadTracker
from sitl.render import Tag, camera_from_pad, project_tag_corners, random_degradations, render_pad

WIDTH, HEIGHT = 1920, 1080
K = np.array([[1100.0, 0.0, 959.5], [0.0, 1100.0, 539.5], [0.0, 0.0, 1.0]])
DIST = np.array([-0.04, 0.01, 0.0, 0.0, 0.0])
DETECTORS = ("apriltag3", "aruco")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--frames", type=int, default=100, help="scenes (two frames each) per detector")
    parser.add_argument("--empty-frames", type=int, default=30, help="tag-free frames for false positives")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--detectors", default=",".join(DETECTORS), help="comma-separated: apriltag3,aruco")


def _scene(rng: np.random.Generator, extr: Extrinsics):
    """One random scene: truth poses of frame A and B, degradations."""
    h = float(np.exp(rng.uniform(np.log(1.0), np.log(10.0))))
    tilt = float(rng.uniform(0.0, 0.5))
    az = float(rng.uniform(-np.pi, np.pi))
    deck_roll, deck_pitch = tilt * math.cos(az), tilt * math.sin(az)
    deck_yaw = float(rng.uniform(-np.pi, np.pi))
    veh = rng.uniform(-0.1, 0.1, 2)
    off = rng.uniform(-0.25, 0.25, 2) * h * np.array([0.45, 0.8])
    vel = rng.normal(0.0, 0.7, 3)
    rate = rng.normal(0.0, 0.2, 3)
    out = []
    for dt in (0.0, 1.0 / 30.0):
        R_wp = rpy_to_matrix(deck_roll + rate[0] * dt, deck_pitch + rate[1] * dt, deck_yaw + rate[2] * dt)
        R_wb = rpy_to_matrix(veh[0], veh[1], float(rng.uniform(-0.01, 0.01)))
        p_wb = np.array([off[0], off[1], -h]) + vel * dt
        R_cp, t_cp = camera_from_pad(R_wp, np.zeros(3), R_wb @ extr.R_body_cam, p_wb + R_wb @ extr.t_body_cam_m)
        out.append((R_wp, R_wb, p_wb, R_cp, t_cp))
    return h, out, random_degradations(rng, 1.0)


def _pct(a, q):
    return float(np.percentile(a, q)) if len(a) else float("nan")


def run(n_scenes: int, n_empty: int, seed: int, detectors, log=None, vision_overrides: dict | None = None) -> dict:
    cv2.setNumThreads(1)
    cfg = CompanionConfig()
    extr = Extrinsics.from_config(cfg.camera.extrinsic_translation_m, cfg.camera.extrinsic_rpy_deg)
    layout = PadLayout.from_specs(cfg.vision.pad_tags)
    tags = [Tag(t.id, t.size_m, t.x_m, t.y_m) for t in cfg.vision.pad_tags]
    rng = np.random.default_rng(seed)
    scenes = []
    render_ms = []
    for i in range(n_scenes):
        h, poses, degr = _scene(rng, extr)
        frames = []
        for j, (R_wp, R_wb, p_wb, R_cp, t_cp) in enumerate(poses):
            img = render_pad(K, DIST, (WIDTH, HEIGHT), tags, R_cp, t_cp, quality="accurate", degradations=degr,
                             seed=seed * 100003 + 2 * i + j)
            truth = project_tag_corners(K, DIST, tags, R_cp, t_cp)
            visible = {k: c for k, c in truth.items()
                       if np.all((c[:, 0] > 2) & (c[:, 0] < WIDTH - 3) & (c[:, 1] > 2) & (c[:, 1] < HEIGHT - 3))}
            frames.append((img, R_wp, R_wb, p_wb, visible))
        scenes.append((h, frames))
        # SITL-camera fast path, warm (its pad atlas for this scale already built, as in a running stream).
        render_pad(K, None, (WIDTH, HEIGHT), tags, poses[0][3], poses[0][4], quality="fast")
        c0 = time.thread_time()
        render_pad(K, None, (WIDTH, HEIGHT), tags, poses[1][3], poses[1][4], quality="fast")
        render_ms.append((time.thread_time() - c0) * 1e3)
        if log:
            log(f"\rrendering {i + 1}/{n_scenes}")
    empty = []
    for i in range(n_empty):
        _, poses, degr = _scene(rng, extr)
        empty.append(render_pad(K, DIST, (WIDTH, HEIGHT), [], poses[0][3], poses[0][4], quality="fast",
                                degradations=degr, seed=seed + 7 * i))
    if log:
        log("\n")
    result = {"detectors": {}, "render_fast_ms": {"median": _pct(render_ms, 50), "p95": _pct(render_ms, 95)},
              "frames": 2 * n_scenes, "empty_frames": n_empty}
    for name in detectors:
        vcfg = cfg.vision.__class__(**{**cfg.vision.__dict__, **(vision_overrides or {}), "detector": name})
        settings = DetectorSettings.from_config(vcfg)
        backend = cached_backend(settings, "bench")  # one detector per settings for the process's life
        tracker = PadTracker.from_config(vcfg, K, DIST)
        tilt_err, roll_err, pitch_err, full_ms, track_ms, full_wall, track_wall = [], [], [], [], [], [], []
        found = 0
        fp = 0
        track_used = 0
        by_height: dict[str, list[int]] = {}
        for k, (h, frames) in enumerate(scenes):
            tracker.reset()
            for j, (img, R_wp, R_wb, p_wb, visible) in enumerate(frames):
                prior = level_pad_normal_cam(extr, R_wb)
                t0, c0 = time.perf_counter(), time.thread_time()
                res = tracker.process(backend, img, prior_normal_cam=prior, force_full=(j == 0))
                c_ms, dt_ms = (time.thread_time() - c0) * 1e3, (time.perf_counter() - t0) * 1e3
                (full_ms if j == 0 else track_ms).append(c_ms)
                (full_wall if j == 0 else track_wall).append(dt_ms)
                if j == 1 and res.mode == "track":
                    track_used += 1
                used = set(res.pose.tag_ids) if res.pose is not None else set()
                for d in res.detections:
                    if d.tag_id not in used:
                        continue  # not passed on: no pose, or dropped from the fit as an outlier
                    if d.tag_id not in visible or np.max(np.linalg.norm(d.corners_px - visible[d.tag_id], axis=1)) > 3.0:
                        fp += 1
                band = f"{int(min(h, 9.999))}-{int(min(h, 9.999)) + 1}m"
                by_height.setdefault(band, [0, 0])[1] += 1
                if res.pose is None:
                    continue
                found += 1
                by_height[band][0] += 1
                deck = deck_pose_world(0.0, res.pose.R_cam_pad, res.pose.t_cam_pad, extr,
                                       VehiclePose(0.0, p_wb, R_wb))
                R_est = rpy_to_matrix(deck.roll_rad, deck.pitch_rad, deck.yaw_rad)
                tilt_err.append(math.degrees(math.acos(float(np.clip(R_est[:, 2] @ R_wp[:, 2], -1.0, 1.0)))))
                true_roll = math.atan2(R_wp[2, 1], R_wp[2, 2])
                true_pitch = -math.asin(float(np.clip(R_wp[2, 0], -1, 1)))
                roll_err.append(abs(math.degrees(deck.roll_rad - true_roll)))
                pitch_err.append(abs(math.degrees(deck.pitch_rad - true_pitch)))
            if log:
                log(f"\r{name}: {k + 1}/{len(scenes)}")
        empty_fp = 0
        for img in empty:
            empty_fp += len(detect_full(backend, img, settings, layout.ids))
        if log:
            log("\n")
        n = 2 * len(scenes)
        result["detectors"][name] = {
            "detection_rate": found / n if n else float("nan"),
            "tilt_err_deg": {"median": _pct(tilt_err, 50), "p95": _pct(tilt_err, 95)},
            "roll_err_deg": {"median": _pct(roll_err, 50), "p95": _pct(roll_err, 95)},
            "pitch_err_deg": {"median": _pct(pitch_err, 50), "p95": _pct(pitch_err, 95)},
            "false_positives": fp + empty_fp,
            "false_positives_tag_free": empty_fp,
            "full_frame_ms": {"median": _pct(full_ms, 50), "p95": _pct(full_ms, 95)},
            "tracking_ms": {"median": _pct(track_ms, 50), "p95": _pct(track_ms, 95)},
            "full_frame_wall_ms": {"median": _pct(full_wall, 50), "p95": _pct(full_wall, 95)},
            "tracking_wall_ms": {"median": _pct(track_wall, 50), "p95": _pct(track_wall, 95)},
            "tracking_share": track_used / max(len(scenes), 1),
            "detection_rate_by_height": {b: v[0] / v[1] for b, v in sorted(by_height.items(), key=lambda kv: int(kv[0].split("-")[0]))},
        }
    return result


def main(args: argparse.Namespace) -> int:
    detectors = [d.strip() for d in args.detectors.split(",") if d.strip()]
    bad = [d for d in detectors if d not in DETECTORS]
    if bad or args.frames < 1 or args.empty_frames < 0:
        print(f"bench vision: bad arguments (detectors {bad or detectors}, frames {args.frames})", file=sys.stderr)
        return 2
    log = (lambda s: print(s, end="", file=sys.stderr, flush=True)) if sys.stderr.isatty() else None
    res = run(args.frames, args.empty_frames, args.seed, detectors, log)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"vision bench: {res['frames']} rendered 1920x1080 frames (heights 1-10 m, tilt <= 0.5 rad, degradations), "
          f"{res['empty_frames']} tag-free frames; one core, CPU time per frame")
    print(f"render_pad fast path (warm, no degradations, no distortion, CPU time): median {res['render_fast_ms']['median']:.2f} ms, "
          f"p95 {res['render_fast_ms']['p95']:.2f} ms")
    for name, d in res["detectors"].items():
        print(f"\n{name}:")
        print(f"  detection rate      {d['detection_rate']:.3f}   by height: "
              + ", ".join(f"{b} {v:.2f}" for b, v in d["detection_rate_by_height"].items()))
        print(f"  tilt error          median {d['tilt_err_deg']['median']:.3f} deg, p95 {d['tilt_err_deg']['p95']:.3f} deg")
        print(f"  roll / pitch error  median {d['roll_err_deg']['median']:.3f} / {d['pitch_err_deg']['median']:.3f} deg, "
              f"p95 {d['roll_err_deg']['p95']:.3f} / {d['pitch_err_deg']['p95']:.3f} deg")
        print(f"  false positives     {d['false_positives']} ({d['false_positives_tag_free']} on tag-free frames)")
        print(f"  full frame          median {d['full_frame_ms']['median']:.1f} ms, p95 {d['full_frame_ms']['p95']:.1f} ms")
        print(f"  tracking            median {d['tracking_ms']['median']:.1f} ms, p95 {d['tracking_ms']['p95']:.1f} ms "
              f"(crops used in {100 * d['tracking_share']:.0f}% of frames)")
        print(f"  wall clock          full frame median {d['full_frame_wall_ms']['median']:.1f} ms, tracking median "
              f"{d['tracking_wall_ms']['median']:.1f} ms")
    return 0
