"""The ``pose-noise`` camera of the landing campaign: deck poses drawn from a noise model of the detector's errors
instead of rendering the camera and running the detector (``companion sim --lockstep --camera pose-noise``).

The model (:class:`PoseNoiseModel`), per camera frame:

- capture instants every 1/fps s of the scenario's camera (no period jitter), each pose delivered ``latency_s``
  (the scenario camera's) after its capture and stamped with the capture time, like a detected frame;
- the pad is seen only when at least one of its tags lies wholly inside the image (true pad pose in the camera
  frame from :meth:`sitl.camera_server.CameraModel.pad_in_camera`, corners by
  :func:`sitl.render.project_tag_corners`; the vehicle pose of the tick is used for the capture instant, ≤ one
  tick earlier), and then detected with the probability ``detection_rate_by_height`` of the band of the
  vehicle's height above the pad (metre bands, as ``companion bench vision`` reports them; nearest band outside);
- deck roll and pitch (world NED, ZYX, rad) = the true deck's at the capture instant + independent errors drawn
  from a Student-t distribution per axis (scale ``*_scale_rad``, ``*_dof`` degrees of freedom; ``inf`` = Gaussian);
  pad centre and yaw exact (the bench does not measure their errors).

Fit (:meth:`PoseNoiseModel.from_bench`) to ``companion bench vision --json`` output: the bench reports the median
and the 95th percentile of the absolute roll / pitch errors over its frames.  A zero-mean Student-t error e = s·T_ν
has |e| quantiles s·t_ν(0.75) (median) and s·t_ν(0.975) (p95), so the two figures fix the two parameters: ν from
the ratio p95 / median = t_ν(0.975) / t_ν(0.75) (monotone in ν: 12.7 for ν = 1, 2.906 for the Gaussian limit;
``scipy.optimize.brentq``; a ratio at or below the Gaussian one gives ν = ∞), then s = median / t_ν(0.75).  Errors
scale with the pixel footprint: the bench camera has fx = 1100 px, so s is multiplied by ``1100 / fx_px`` of the
scenario camera (an angle error from a fixed pixel error grows as 1/f).

Randomness: one ``numpy.random.default_rng`` per run seeded from the run's seed (deterministic per seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BENCH_FX_PX = 1100.0                      # the camera of companion bench vision
MAX_DOF = 1e3                             # above this the fitted t is treated as Gaussian


def t_quantile_ratio(dof: float) -> float:
    """p95 / median of |T_ν| (ν = ``dof``; ``inf``: Gaussian)."""
    from scipy.stats import norm, t

    if math.isinf(dof):
        return float(norm.ppf(0.975) / norm.ppf(0.75))
    return float(t.ppf(0.975, dof) / t.ppf(0.75, dof))


def fit_abs_quantiles(median: float, p95: float) -> tuple[float, float]:
    """(scale, dof) of a zero-mean Student-t whose absolute value has this median and 95th percentile."""
    from scipy.optimize import brentq
    from scipy.stats import norm, t

    if not (median > 0 and p95 > 0):
        raise ValueError(f"median and p95 must be > 0 (got {median}, {p95})")
    ratio = p95 / median
    if ratio <= t_quantile_ratio(MAX_DOF):
        return median / float(norm.ppf(0.75)), math.inf
    ratio = min(ratio, t_quantile_ratio(0.5))
    dof = brentq(lambda v: t_quantile_ratio(v) - ratio, 0.5, MAX_DOF, xtol=1e-6)
    return median / float(t.ppf(0.75, dof)), float(dof)


# ``companion bench vision --frames 60 --empty-frames 0 --detectors apriltag3 --seed 0 --json`` (120 frames),
# the figures the default model is fitted to (see the module docstring).
BUNDLED_BENCH = {
    "frames": 120,
    "detectors": {"apriltag3": {
        "roll_err_deg": {"median": 0.019591492952775878, "p95": 0.09709426640768815},
        "pitch_err_deg": {"median": 0.017220509819229266, "p95": 0.08117651830780324},
        "detection_rate_by_height": {f"{h}-{h + 1}m": 1.0 for h in range(1, 10)}}},
}


@dataclass(frozen=True)
class PoseNoiseModel:
    """See the module docstring.  Angles in rad; ``detection_rate_by_height``: ((band low m, band high m), rate)."""

    roll_scale_rad: float
    roll_dof: float
    pitch_scale_rad: float
    pitch_dof: float
    detection_rate_by_height: tuple[tuple[tuple[float, float], float], ...] = ()
    source: str = ""

    @classmethod
    def from_bench(cls, bench: dict, detector: str = "apriltag3", fx_px: float = BENCH_FX_PX) -> "PoseNoiseModel":
        """Fit to ``companion bench vision --json`` output (see the module docstring) for a camera of ``fx_px``."""
        try:
            d = bench["detectors"][detector]
            scale = BENCH_FX_PX / float(fx_px)
            fit = {}
            for axis in ("roll", "pitch"):
                s, dof = fit_abs_quantiles(math.radians(float(d[f"{axis}_err_deg"]["median"])),
                                           math.radians(float(d[f"{axis}_err_deg"]["p95"])))
                fit[axis] = (s * scale, dof)
            bands = []
            for band, rate in d.get("detection_rate_by_height", {}).items():
                lo, hi = band.rstrip("m").split("-")
                bands.append(((float(lo), float(hi)), float(rate)))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValueError(f"not companion bench vision output for detector {detector!r}: {exc!r}") from None
        bands.sort()
        return cls(fit["roll"][0], fit["roll"][1], fit["pitch"][0], fit["pitch"][1], tuple(bands),
                   source=f"companion bench vision ({bench.get('frames')} frames, {detector}), fx {fx_px:g} px")

    def describe(self) -> str:
        def one(s, dof):
            return f"{math.degrees(s):.4f}° scale, " + ("Gaussian" if math.isinf(dof) else f"t ν={dof:.2f}")

        return (f"roll {one(self.roll_scale_rad, self.roll_dof)}; pitch {one(self.pitch_scale_rad, self.pitch_dof)}"
                f" ({self.source})")

    def draw(self, rng: np.random.Generator) -> tuple[float, float]:
        """(roll error, pitch error) in rad."""
        dof = self.roll_dof
        e_roll = self.roll_scale_rad * (rng.standard_normal() if math.isinf(dof) else rng.standard_t(dof))
        dof = self.pitch_dof
        e_pitch = self.pitch_scale_rad * (rng.standard_normal() if math.isinf(dof) else rng.standard_t(dof))
        return float(e_roll), float(e_pitch)

    def detection_rate(self, height_m: float) -> float:
        """Probability that a frame with the pad in view gives a pose, at ``height_m`` above the pad."""
        if not self.detection_rate_by_height:
            return 1.0
        for (lo, hi), rate in self.detection_rate_by_height:
            if lo <= height_m < hi:
                return rate
        first, last = self.detection_rate_by_height[0], self.detection_rate_by_height[-1]
        return first[1] if height_m < first[0][0] else last[1]


def model_for(scenario, bench_json: str | None = None, detector: str = "apriltag3") -> PoseNoiseModel:
    """The model for ``scenario``'s camera, fitted to ``bench_json`` (a file of ``companion bench vision --json``
    output) or to the bundled figures."""
    import json
    from pathlib import Path

    bench = BUNDLED_BENCH
    if bench_json:
        try:
            bench = json.loads(Path(bench_json).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{bench_json}: {exc}") from None
    return PoseNoiseModel.from_bench(bench, detector, fx_px=scenario.camera.fx_px)


class PoseNoiseSource:
    """Deck poses for :func:`companion.commands.sim.run_lockstep` (``deck_source``): call with the world and the
    tick time; returns the poses delivered since the previous call (oldest first)."""

    def __init__(self, model: PoseNoiseModel, seed: int):
        self.model = model
        self.rng = np.random.default_rng([int(seed), 0x505E])
        self.pending: list = []
        self.frames = 0
        self.seen = 0
        self._corners_pad: np.ndarray | None = None

    def _any_tag_in_view(self, cam, R_cam_pad: np.ndarray, t_cam_pad: np.ndarray) -> bool:
        """Whether some tag has all four corners in front of the camera and inside the image (pinhole ``K``, no
        distortion: the same test as projecting with :func:`sitl.render.project_tag_corners`), for all tags at
        once: (n_tags·4) pad-frame corners → camera frame → pixels."""
        if self._corners_pad is None:
            from sitl.render import _as_tags, tag_corners_pad

            self._corners_pad = np.concatenate([tag_corners_pad(tg) for tg in _as_tags(cam.tags)], axis=0)
        p_cam = self._corners_pad @ np.asarray(R_cam_pad, float).T + np.asarray(t_cam_pad, float).reshape(3)
        z = p_cam[:, 2]
        w, h = cam.size
        front = z > 1e-6
        px = p_cam @ np.asarray(cam.K, float).T
        # pixel coordinates of the corners in front of the camera (the others are not looked at)
        uv = np.divide(px[:, :2], z[:, None], out=np.zeros((len(z), 2)), where=front[:, None])
        u, v = uv[:, 0], uv[:, 1]
        ok = front & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
        return bool(ok.reshape(-1, 4).all(axis=1).any())

    def __call__(self, world, t_s: float) -> list:
        from companion.messages import DeckPose, deck_tilt_rad

        cam = world.camera()
        cc = world.scenario.camera
        veh = world.vehicle_state
        while self.frames / cc.fps <= t_s + 1e-9:
            t_cap = self.frames / cc.fps
            self.frames += 1
            deck = world.deck.state(t_cap)
            R, t = cam.pad_in_camera(veh, deck)
            in_view = self._any_tag_in_view(cam, R, t)
            height_m = float(deck.centre_ned_m[2] - veh.position_ned_m[2])
            # the draws happen for every frame (in view or not) so that one frame's fate does not shift the next's
            u = self.rng.random()
            e_roll, e_pitch = self.model.draw(self.rng)
            if not in_view or u >= self.model.detection_rate(height_m):
                continue
            self.seen += 1
            r = deck.roll_rad + e_roll
            p = deck.pitch_rad + e_pitch
            yaw = math.atan2(deck.rotation[1, 0], deck.rotation[0, 0])
            self.pending.append((t_cap + cc.latency_s,
                                 DeckPose(t_cap, tuple(float(x) for x in deck.centre_ned_m), r, p, yaw,
                                          deck_tilt_rad(r, p))))
        out = [p for due, p in self.pending if due <= t_s + 1e-9]
        self.pending = [(due, p) for due, p in self.pending if due > t_s + 1e-9]
        return out
