"""Tag detection, tracking, pose and landing-pad layout settings (DESIGN.md §1-2).

The default pad (:data:`DEFAULT_PAD`) keeps a pose from 10 m down to the last 0.5 m with a 1080p camera of
~80° horizontal field of view (fx ≈ 1100 px):

- four large tags (ids 1-4, 0.45 m black border) in a 2×2 square around the centre: seen from 10 m
  (~50 px each) by the full-frame search with ``quad_decimate`` 2;
- a centre tag (id 0, 0.15 m) on the landing point: the only tag left in view in the last half metre;
- four small tags (ids 5-8, 0.12 m) on the axes between the large tags (0.27 m from the centre): they widen the
  baseline of the joint fit below ~1.5 m when the large tags leave the image.

Pad frame: x forward, y right, z down into the deck; a tag's bitmap top edge faces +x (see ``sitl/render.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class TagSpec:
    """One tag of the pad: id, black-border edge length, centre on the pad (pad frame x fwd, y right, metres)."""

    id: int = 0
    size_m: float = 0.5
    x_m: float = 0.0
    y_m: float = 0.0


DEFAULT_PAD: tuple[TagSpec, ...] = (
    TagSpec(0, 0.15, 0.0, 0.0),
    TagSpec(1, 0.45, 0.36, 0.36),
    TagSpec(2, 0.45, 0.36, -0.36),
    TagSpec(3, 0.45, -0.36, 0.36),
    TagSpec(4, 0.45, -0.36, -0.36),
    TagSpec(5, 0.12, 0.27, 0.0),
    TagSpec(6, 0.12, -0.27, 0.0),
    TagSpec(7, 0.12, 0.0, 0.27),
    TagSpec(8, 0.12, 0.0, -0.27),
)


@dataclass(frozen=True)
class VisionConfig:
    """Detector choice and settings, tracking, pose fit and the pad's tag bundle.

    apriltag3 (pupil-apriltags): ``quad_decimate`` for the full-frame search (edges are refined at full
    resolution when ``refine_edges``), ``decode_sharpening`` (re-applied after construction: the 1.0.4 binding
    truncates it to an int), ``nthreads`` per detector.  aruco: OpenCV's ``DICT_APRILTAG_36h11`` with
    ``aruco_corner_refinement``.
    Full-frame search (no track): when ``coarse_decimate`` > ``quad_decimate`` (and tracking is on), a pass at
    ``coarse_decimate`` first; if it gives a pose, crops around every predicted tag complete it in the same
    frame; if it finds nothing, the pass at ``quad_decimate`` (what far-away pads need).
    Border rule: a tag with a corner closer than ``border_margin_px`` to the image (or crop) edge is rejected.
    Tracking: after a pose, each pad tag's predicted quad plus ``track_margin_frac`` of its size (at least
    ``track_min_margin_px``) is searched at full resolution (decimated only for big tags, so that a tag keeps
    ≥ ``track_px_per_cell`` pixels per cell); the full frame is searched when no tag is found in the crops.
    While at least ``track_min_big_tags`` tags are in view, tags smaller than ``track_skip_small_ratio`` × the
    side of those are not searched (0 = search all).
    Pose: the IPPE two-fold ambiguity is resolved by reprojection error when the worse solution's RMS error is
    more than ``ambiguity_ratio`` times the better one's, else by continuity with the previous normal.
    ``corner_sigma_px`` is the floor on the corner noise used for the pose covariance.  In a bundle, a tag whose
    RMS reprojection error exceeds ``tag_outlier_px`` and 3× the tags' median is dropped from the fit; a pose
    whose RMS error exceeds ``max_reprojection_error_px`` is refused.
    """

    detector: Literal["apriltag3", "aruco"] = "apriltag3"
    family: str = "tag36h11"
    pad_tags: tuple[TagSpec, ...] = DEFAULT_PAD
    quad_decimate: float = 2.0
    coarse_decimate: float = 4.0
    quad_sigma: float = 0.0
    refine_edges: bool = True
    decode_sharpening: float = 0.25
    nthreads: int = 1
    min_decision_margin: float = 20.0
    aruco_corner_refinement: Literal["none", "subpix", "contour", "apriltag"] = "subpix"
    border_margin_px: float = 10.0
    tracking: bool = True
    track_margin_frac: float = 0.3
    track_min_margin_px: float = 16.0
    track_px_per_cell: float = 3.0
    track_min_tag_px: float = 14.0
    track_skip_small_ratio: float = 0.4
    track_min_big_tags: int = 2
    ambiguity_ratio: float = 2.0
    max_reprojection_error_px: float = 4.0
    tag_outlier_px: float = 1.5
    corner_sigma_px: float = 0.1
    worker_threads: int = 1

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        if not self.pad_tags:
            problems.append(("pad_tags", "at least one tag is required"))
        ids = [t.id for t in self.pad_tags]
        if len(set(ids)) != len(ids):
            problems.append(("pad_tags", f"tag ids must be unique, got {ids}"))
        for i, t in enumerate(self.pad_tags):
            if t.size_m <= 0:
                problems.append((f"pad_tags[{i}].size_m", "must be > 0"))
            if not 0 <= t.id < 587:
                problems.append((f"pad_tags[{i}].id", "tag36h11 ids are 0..586"))
        if self.family != "tag36h11":
            problems.append(("family", "only tag36h11 is supported (both detectors and the renderer)"))
        if self.quad_decimate < 1.0:
            problems.append(("quad_decimate", "must be >= 1"))
        if self.coarse_decimate != 0 and self.coarse_decimate < 1.0:
            problems.append(("coarse_decimate", "must be 0 (off) or >= 1"))
        if self.nthreads < 1:
            problems.append(("nthreads", "must be >= 1"))
        if self.worker_threads < 1:
            problems.append(("worker_threads", "must be >= 1"))
        for key in ("border_margin_px", "track_margin_frac", "track_min_margin_px", "corner_sigma_px",
                    "min_decision_margin", "quad_sigma"):
            if getattr(self, key) < 0:
                problems.append((key, "must be >= 0"))
        if self.track_skip_small_ratio < 0 or self.track_skip_small_ratio >= 1:
            problems.append(("track_skip_small_ratio", "must be in [0, 1)"))
        if self.track_min_big_tags < 1:
            problems.append(("track_min_big_tags", "must be >= 1"))
        for key in ("track_px_per_cell", "track_min_tag_px", "max_reprojection_error_px", "tag_outlier_px"):
            if getattr(self, key) <= 0:
                problems.append((key, "must be > 0"))
        if self.ambiguity_ratio < 1.0:
            problems.append(("ambiguity_ratio", "must be >= 1"))
        return problems
