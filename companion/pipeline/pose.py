"""Pad pose in the camera frame from tag corners: IPPE, joint bundle fit, ambiguity, uncertainty.

Pure stage (DESIGN.md §1).  Frames: camera = OpenCV (x right, y down, z out of the lens); pad = x forward,
y right, z down into the deck, origin at the pad centre, tags in the plane z = 0.  The pose maps pad points
into the camera: X_cam = R_cam_pad · X_pad + t_cam_pad (metres).

Method
------
- One tag: ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)`` on its four corners in the tag's own frame
  (x right, y up of the bitmap; corner order TL, TR, BR, BL = (−s/2, s/2), (s/2, s/2), (s/2, −s/2),
  (−s/2, −s/2)), moved to the pad frame.  Several tags: all their corners are coplanar in the pad frame, so
  ``SOLVEPNP_IPPE`` gives the two candidate poses of the whole bundle.  Each bundle candidate is refined by
  Levenberg–Marquardt on all corners (``solvePnPRefineLM``: the joint fit); a lone tag keeps IPPE_SQUARE's
  two solutions as they are (LM from four corners can pull both into the same basin).
- Ambiguity (IPPE's two-fold flip of a plane seen nearly face-on — it flips the sign of small tilts): when
  the worse candidate's RMS reprojection error exceeds ``ambiguity_ratio`` × the better one's, the better one
  wins; otherwise the candidate whose pad normal is closest to ``prior_normal_cam`` (the previous pose's
  normal — continuity — or the level-deck normal predicted from the vehicle attitude) is taken, and the pose
  is flagged ``ambiguous``.
- Outliers: in a bundle, a tag whose RMS error exceeds ``tag_outlier_px`` and 3× the median of the tags is
  dropped (``rejected_ids``) and the fit repeated — e.g. a tag half hidden whose quad snapped to the occluder.
  A pose whose RMS error exceeds ``max_reprojection_error_px`` is refused.
- Uncertainty: Σ = σ² (JᵀJ)⁻¹ over (rvec, tvec) with J the projection Jacobian (``cv2.projectPoints``) and
  σ² = max(RSS / (2N − 6), corner_sigma_px²).  The rotation covariance is mapped to a small-angle rotation
  vector in the camera frame; ``sigma_tilt_rad`` is the RMS 1-σ of the two rotation components perpendicular to
  the pad normal (what moves roll and pitch), ``sigma_position_m`` = sqrt(trace Σ_t).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import cv2
import numpy as np

from companion.messages import TagDetection

# Tag frame (bitmap x right, y up, z = x × y) expressed in the pad frame: x_tag = +y_pad, y_tag = +x_pad.
R_PAD_TAG = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class PadLayout:
    """Tag bundle: id → (size_m, x_m, y_m) in the pad frame."""

    tags: Mapping[int, tuple[float, float, float]]

    @classmethod
    def from_specs(cls, specs: Iterable) -> "PadLayout":
        return cls({int(s.id): (float(s.size_m), float(s.x_m), float(s.y_m)) for s in specs})

    def corners_pad(self, tag_id: int) -> np.ndarray:
        """Black-border corners in pad metres (4×3), OpenCV order TL, TR, BR, BL (see sitl/render.py)."""
        s, x, y = self.tags[tag_id]
        h = s / 2.0
        return np.array([[x + h, y - h, 0.0], [x + h, y + h, 0.0], [x - h, y + h, 0.0], [x - h, y - h, 0.0]])

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(sorted(self.tags))


@dataclass(frozen=True)
class PadPose:
    """Pad pose in the camera frame (X_cam = R X_pad + t), with fit quality and uncertainty."""

    R_cam_pad: np.ndarray
    t_cam_pad: np.ndarray
    reprojection_error_px: float
    tag_ids: tuple[int, ...]
    cov_rvec_tvec: np.ndarray
    sigma_tilt_rad: float
    sigma_position_m: float
    ambiguous: bool = False
    alternative_error_px: float = float("nan")
    rejected_ids: tuple[int, ...] = field(default_factory=tuple)

    @property
    def normal_cam(self) -> np.ndarray:
        """Pad z axis (into the deck) in camera coordinates."""
        return self.R_cam_pad[:, 2].copy()


def _rms(obj: np.ndarray, img: np.ndarray, rvec, tvec, K, dist) -> float:
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))


def _per_tag_rms(obj, img, rvec, tvec, K, dist) -> np.ndarray:
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    d2 = np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1).reshape(-1, 4)
    return np.sqrt(d2.mean(axis=1))


def _candidates(obj: np.ndarray, img: np.ndarray, K, dist, single: tuple[float, float, float] | None):
    """The two IPPE candidates (R_cam_pad, t_cam_pad), each refined jointly over all points."""
    out = []
    if single is not None:
        s, cx, cy = single
        h = s / 2.0
        obj_tag = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], np.float64)
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj_tag, img, K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        c = np.array([cx, cy, 0.0])
        for rv, tv in zip(rvecs[:n], tvecs[:n]):
            R_ct, _ = cv2.Rodrigues(rv)
            R = R_ct @ R_PAD_TAG.T
            t = tv.reshape(3) - R @ c
            out.append((R, t))
    else:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
        for rv, tv in zip(rvecs[:n], tvecs[:n]):
            R, _ = cv2.Rodrigues(rv)
            out.append((R, tv.reshape(3)))
    refined = []
    for R, t in out:
        rv, _ = cv2.Rodrigues(R)
        tv = t.reshape(3, 1).copy()
        if t[2] <= 0:  # behind the camera: not a physical solution
            continue
        if single is None:
            # Joint LM fit of the bundle.  Not for a lone tag: from 4 corners LM can slide one IPPE candidate into
            # the other's basin, and IPPE_SQUARE is already the accurate estimate there.
            rv, tv = cv2.solvePnPRefineLM(obj, img, K, dist, rv, tv)
        R2, _ = cv2.Rodrigues(rv)
        refined.append((R2, tv.reshape(3), rv.reshape(3)))
    return refined


def _rotation_jacobian(rvec: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3) at ``rvec``: R(rvec + δ) ≈ exp([J δ]×) R(rvec), i.e. d(small rotation vector in the
    camera frame)/d(rvec) = I + (1 − cos θ)/θ² [r]× + (θ − sin θ)/θ³ [r]×²."""
    r = np.asarray(rvec, float).reshape(3)
    th = float(np.linalg.norm(r))
    S = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
    if th < 1e-8:
        return np.eye(3) + 0.5 * S
    return np.eye(3) + (1 - np.cos(th)) / th ** 2 * S + (th - np.sin(th)) / th ** 3 * (S @ S)


def _covariance(obj, img, rvec, tvec, K, dist, corner_sigma_px: float):
    proj, jac = cv2.projectPoints(obj, rvec, tvec, K, dist)
    r = proj.reshape(-1, 2) - img
    J = jac[:, :6]
    dof = max(2 * len(obj) - 6, 1)
    s2 = max(float(np.sum(r ** 2)) / dof, corner_sigma_px ** 2)
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    return cov


def estimate_pad_pose(detections: Sequence[TagDetection], layout: PadLayout, K: np.ndarray,
                      dist: np.ndarray | None, prior_normal_cam: np.ndarray | None = None, *,
                      ambiguity_ratio: float = 1.5, max_reprojection_error_px: float = 4.0,
                      corner_sigma_px: float = 0.1, tag_outlier_px: float = 1.5) -> PadPose | None:
    """Pose of the pad from the detected tags of ``layout`` (None if no known tag, or the fit fails).

    ``K`` 3×3 and ``dist`` (OpenCV model) describe the camera that produced the corners; corners are in the
    OpenCV pixel convention (see :mod:`companion.pipeline.detect`).
    """
    K = np.asarray(K, np.float64)
    dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
    dets = [d for d in detections if d.tag_id in layout.tags]
    rejected: list[int] = []
    while dets:
        obj = np.concatenate([layout.corners_pad(d.tag_id) for d in dets]).astype(np.float64)
        img = np.concatenate([np.asarray(d.corners_px, np.float64).reshape(4, 2) for d in dets])
        single = layout.tags[dets[0].tag_id] if len(dets) == 1 else None
        try:
            cands = _candidates(obj, img, K, dist, single)
        except cv2.error:
            return None
        if not cands:
            return None
        if len(cands) == 2 and float(np.dot(cands[0][0][:, 2], cands[1][0][:, 2])) > np.cos(np.radians(0.5)):
            cands = cands[:1]  # both IPPE candidates refined into the same minimum: no ambiguity left
        errs = [_rms(obj, img, rv, t, K, dist) for _, t, rv in cands]
        order = np.argsort(errs)
        best = int(order[0])
        ambiguous = False
        if len(cands) > 1 and not errs[int(order[1])] > ambiguity_ratio * max(errs[best], 1e-9):
            ambiguous = True
            if prior_normal_cam is not None:
                n = np.asarray(prior_normal_cam, float)
                n = n / max(np.linalg.norm(n), 1e-12)
                best = int(np.argmax([float(np.dot(R[:, 2], n)) for R, _, _ in cands]))
        R, t, rv = cands[best]
        if len(dets) > 1:
            per_tag = _per_tag_rms(obj, img, rv, t, K, dist)
            worst = int(np.argmax(per_tag))
            if per_tag[worst] > tag_outlier_px and per_tag[worst] > 3.0 * float(np.median(per_tag)):
                rejected.append(dets[worst].tag_id)
                dets = dets[:worst] + dets[worst + 1:]
                continue
        err = float(errs[best])
        if not np.isfinite(err) or err > max_reprojection_error_px:
            return None
        cov = _covariance(obj, img, rv, t, K, dist, corner_sigma_px)
        Jr = _rotation_jacobian(rv)
        cov_rot = Jr @ cov[:3, :3] @ Jr.T
        n = R[:, 2]
        P = np.eye(3) - np.outer(n, n)
        sigma_tilt = float(np.sqrt(max(np.trace(P @ cov_rot @ P), 0.0) / 2.0))
        sigma_pos = float(np.sqrt(max(np.trace(cov[3:, 3:]), 0.0)))
        others = [float(e) for i, e in enumerate(errs) if i != best]
        return PadPose(R, t, err, tuple(d.tag_id for d in dets), cov, sigma_tilt, sigma_pos, ambiguous,
                       others[0] if others else float("nan"), tuple(rejected))
    return None


def predict_corners(layout: PadLayout, K: np.ndarray, dist: np.ndarray | None, R_cam_pad: np.ndarray,
                    t_cam_pad: np.ndarray) -> dict[int, np.ndarray]:
    """Projected corners (OpenCV px, order TL TR BR BL) of every layout tag in front of the camera."""
    rvec, _ = cv2.Rodrigues(np.asarray(R_cam_pad, np.float64))
    tvec = np.asarray(t_cam_pad, np.float64).reshape(3, 1)
    dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
    out = {}
    for tid in layout.ids:
        obj = layout.corners_pad(tid)
        z = (obj @ np.asarray(R_cam_pad).T)[:, 2] + tvec[2, 0]
        if np.any(z <= 0.05):
            continue
        px, _ = cv2.projectPoints(obj, rvec, tvec, np.asarray(K, np.float64), dist)
        out[tid] = px.reshape(4, 2)
    return out


@dataclass(frozen=True)
class TrackResult:
    """One frame through the tracker: the accepted detections, the pad pose (or None), how it was searched."""

    detections: tuple[TagDetection, ...]
    pose: PadPose | None
    mode: str  # "track" (crops around the predicted tags) or "full" (whole frame)


class PadTracker:
    """Detect → pose with tracking and continuity, for one camera and one thread (pure: state only).

    After a pose, the next frame is searched in crops around every pad tag projected with that pose
    (:func:`companion.pipeline.detect.detect_tracked`); if the crops give no pose, the full frame is searched.
    When the crops give a pose but miss some of the tags they were placed for — the pad moved further than the
    crop margins since the last pose (fast motion, or frames dropped in between) and only a few tags were caught,
    or those tags are hidden — every pad tag is predicted again from this frame's pose, the crops of those not
    found yet are searched (as in the completion step of the coarse-to-fine search) and the pose is refit on every
    tag found: a pose from the few tags still caught in misplaced crops does not stand in for the whole bundle.
    The continuity prior for the IPPE ambiguity is the previous pad normal while the track lasts, else the
    caller's ``prior_normal_cam`` (the level-deck normal from the vehicle attitude).
    """

    def __init__(self, layout: PadLayout, K: np.ndarray, dist: np.ndarray | None, settings, *,
                 tracking: bool = True, ambiguity_ratio: float = 1.5, max_reprojection_error_px: float = 4.0,
                 corner_sigma_px: float = 0.1, tag_outlier_px: float = 1.5, max_track_misses: int = 3):
        from companion.pipeline import detect as _detect

        self._detect = _detect
        self.layout = layout
        self.K = np.asarray(K, np.float64)
        self.dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
        self.settings = settings
        self.tracking = tracking
        self.ambiguity_ratio = ambiguity_ratio
        self.max_reprojection_error_px = max_reprojection_error_px
        self.corner_sigma_px = corner_sigma_px
        self.tag_outlier_px = tag_outlier_px
        self.max_track_misses = max_track_misses
        self.last_pose: PadPose | None = None
        self.misses = 0

    @classmethod
    def from_config(cls, vision_cfg, K, dist) -> "PadTracker":
        from companion.pipeline.detect import DetectorSettings

        return cls(PadLayout.from_specs(vision_cfg.pad_tags), K, dist, DetectorSettings.from_config(vision_cfg),
                   tracking=vision_cfg.tracking, ambiguity_ratio=vision_cfg.ambiguity_ratio,
                   max_reprojection_error_px=vision_cfg.max_reprojection_error_px,
                   corner_sigma_px=vision_cfg.corner_sigma_px, tag_outlier_px=vision_cfg.tag_outlier_px)

    def reset(self) -> None:
        self.last_pose = None
        self.misses = 0

    def _pose(self, dets, prior) -> PadPose | None:
        return estimate_pad_pose(dets, self.layout, self.K, self.dist, prior, ambiguity_ratio=self.ambiguity_ratio,
                                 max_reprojection_error_px=self.max_reprojection_error_px,
                                 corner_sigma_px=self.corner_sigma_px, tag_outlier_px=self.tag_outlier_px)

    def _search_full(self, backend, gray, ids, prior):
        """Full-frame search.  Coarse to fine when ``coarse_decimate`` > ``quad_decimate``: a cheap, heavily
        decimated pass first; if it yields a pose, crops around every predicted tag at full resolution complete
        it in the same frame (the small tags the coarse pass cannot see); else the configured decimation."""
        st = self.settings
        if self.tracking and st.coarse_decimate > st.quad_decimate:
            coarse = self._detect.detect_full(backend, gray, st, ids, decimate=st.coarse_decimate)
            pose = self._pose(coarse, prior) if coarse else None
            if pose is not None:
                pred = predict_corners(self.layout, self.K, self.dist, pose.R_cam_pad, pose.t_cam_pad)
                fine = self._detect.detect_tracked(backend, gray, pred, st, ids)
                fine_pose = self._pose(fine, pose.normal_cam) if fine else None
                if fine_pose is not None:
                    return fine, fine_pose
                return coarse, pose
        dets = self._detect.detect_full(backend, gray, st, ids)
        return dets, (self._pose(dets, prior) if dets else None)

    def _complete(self, backend, gray, pred, dets, pose, prior):
        """When the crops placed from ``pred`` (the previous pose) missed some of their tags: search the crops,
        placed from ``pose`` (this frame's), of the tags not found yet; refit on everything found."""
        h, w = gray.shape[:2]
        found = {d.tag_id for d in dets}
        if {c[5] for c in self._detect.tracking_crops(pred, w, h, self.settings)} <= found:
            return dets, pose
        now = predict_corners(self.layout, self.K, self.dist, pose.R_cam_pad, pose.t_cam_pad)
        wanted = {c[5] for c in self._detect.tracking_crops(now, w, h, self.settings)} - found
        if not wanted:
            return dets, pose
        more = self._detect.detect_tracked(backend, gray, {k: now[k] for k in wanted}, self.settings,
                                           self.layout.ids)
        more = [d for d in more if d.tag_id not in found]
        if not more:
            return dets, pose
        all_dets = sorted([*dets, *more], key=lambda d: d.tag_id)
        refit = self._pose(all_dets, prior)
        return (all_dets, refit) if refit is not None else (dets, pose)

    def process(self, backend, gray: np.ndarray, prior_normal_cam: np.ndarray | None = None,
                force_full: bool = False) -> TrackResult:
        ids = self.layout.ids
        prior = self.last_pose.normal_cam if self.last_pose is not None else prior_normal_cam
        if self.tracking and self.last_pose is not None and not force_full:
            pred = predict_corners(self.layout, self.K, self.dist, self.last_pose.R_cam_pad, self.last_pose.t_cam_pad)
            dets = self._detect.detect_tracked(backend, gray, pred, self.settings, ids)
            pose = self._pose(dets, prior) if dets else None
            if pose is not None:
                dets, pose = self._complete(backend, gray, pred, dets, pose, prior)
                self.last_pose, self.misses = pose, 0
                return TrackResult(tuple(dets), pose, "track")
        dets, pose = self._search_full(backend, gray, ids, prior)
        if pose is not None:
            self.last_pose, self.misses = pose, 0
        else:
            self.misses += 1
            if self.misses >= self.max_track_misses:
                self.last_pose = None
        return TrackResult(tuple(dets), pose, "full")
