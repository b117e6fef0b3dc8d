"""AprilTag detection on grey images: AprilTag 3 (pupil-apriltags, default) or OpenCV aruco, plus tracking crops.

Pure stage (DESIGN.md §1): arrays in, :class:`companion.messages.TagDetection` out; no clock, no I/O, no threads.

Conventions (the output is the same for both backends):

- Corners in pixels with OpenCV's convention — pixel centres at integer coordinates.  AprilTag's C library puts
  pixel centres at +0.5 (pixel i spans [i, i+1]), so pupil-apriltags corners are shifted by −0.5 px.
- Corner order = OpenCV aruco's: the tag bitmap's top-left, top-right, bottom-right, bottom-left.
  pupil-apriltags returns them in AprilTag's order, measured on rendered tags as top-right, top-left,
  bottom-left, bottom-right, hence the permutation :data:`APRILTAG_TO_OPENCV_ORDER` = (1, 0, 3, 2);
  ``tests/test_vision_detect.py`` checks it on rotated tags against the renderer's ground truth.
- Border rule: a tag with a corner within ``border_margin_px`` of the searched area's edge (image or crop) is
  rejected — its edges are clipped or unrefined and its pose is biased.
- Only ids of the pad layout are accepted, and (AprilTag 3) only with decision margin ≥ ``min_decision_margin``.

Detector objects: pupil-apriltags crashes when Detector objects are created and destroyed repeatedly, so the
caller (the vision worker thread, the benchmark) creates one backend per thread with :func:`make_backend` and
keeps it for the process's life; the functions here only use it.  Its ``quad_decimate`` is changed in place
through the C struct for each crop (no new object).

Tracking (:func:`detect_tracked`): given the predicted corners of every pad tag (projected from the previous
pose), search a crop around each at full resolution (decimated only when the tag is big enough to keep
``px_per_cell`` pixels per cell after decimation); another pad tag caught in a crop is kept only when the crop's
decimation is fine enough for that tag's own size.  The caller falls back to :func:`detect_full` when the crops
yield nothing.
"""

from __future__ import annotations

import atexit
import math
from dataclasses import dataclass
from typing import Iterable, Mapping, Protocol

import cv2
import numpy as np

from companion.messages import TagDetection

APRILTAG_TO_OPENCV_ORDER = (1, 0, 3, 2)
APRILTAG_PIXEL_OFFSET_PX = 0.5


@dataclass(frozen=True)
class DetectorSettings:
    """What the detection functions need from :class:`companion.schema.vision.VisionConfig`."""

    kind: str = "apriltag3"
    quad_decimate: float = 2.0
    quad_sigma: float = 0.0
    refine_edges: bool = True
    decode_sharpening: float = 0.25
    nthreads: int = 1
    min_decision_margin: float = 20.0
    aruco_corner_refinement: str = "subpix"
    border_margin_px: float = 3.0
    track_margin_frac: float = 0.3
    track_min_margin_px: float = 16.0
    track_px_per_cell: float = 3.0
    track_min_tag_px: float = 14.0
    track_skip_small_ratio: float = 0.4
    track_min_big_tags: int = 2
    coarse_decimate: float = 4.0

    @classmethod
    def from_config(cls, cfg) -> "DetectorSettings":
        return cls(kind=cfg.detector, quad_decimate=cfg.quad_decimate, quad_sigma=cfg.quad_sigma,
                   refine_edges=cfg.refine_edges, decode_sharpening=cfg.decode_sharpening, nthreads=cfg.nthreads,
                   min_decision_margin=cfg.min_decision_margin,
                   aruco_corner_refinement=cfg.aruco_corner_refinement, border_margin_px=cfg.border_margin_px,
                   track_margin_frac=cfg.track_margin_frac, track_min_margin_px=cfg.track_min_margin_px,
                   track_px_per_cell=cfg.track_px_per_cell, track_min_tag_px=cfg.track_min_tag_px,
                   track_skip_small_ratio=cfg.track_skip_small_ratio, track_min_big_tags=cfg.track_min_big_tags,
                   coarse_decimate=cfg.coarse_decimate)


class Backend(Protocol):
    name: str

    def detect(self, gray: np.ndarray, decimate: float) -> list[TagDetection]:
        """All tag36h11 tags in ``gray`` (uint8, C-contiguous), corners in OpenCV convention and order."""


class AprilTag3Backend:
    """pupil-apriltags (AprilTag 3) detector.  Create once per thread; never recreate per frame."""

    name = "apriltag3"

    def __init__(self, settings: DetectorSettings):
        from pupil_apriltags import Detector

        self._det = Detector(families="tag36h11", nthreads=int(settings.nthreads),
                             quad_decimate=float(settings.quad_decimate), quad_sigma=float(settings.quad_sigma),
                             refine_edges=int(bool(settings.refine_edges)),
                             decode_sharpening=float(settings.decode_sharpening))
        # pupil-apriltags 1.0.4 stores decode_sharpening through int(): restore the real value.
        self._det.tag_detector_ptr.contents.decode_sharpening = float(settings.decode_sharpening)
        self._decimate = float(settings.quad_decimate)

    def detect(self, gray: np.ndarray, decimate: float) -> list[TagDetection]:
        if decimate != self._decimate:
            self._det.tag_detector_ptr.contents.quad_decimate = float(decimate)
            self._decimate = float(decimate)
        out = []
        for r in self._det.detect(np.ascontiguousarray(gray)):
            corners = np.asarray(r.corners, dtype=np.float64)[list(APRILTAG_TO_OPENCV_ORDER)]
            out.append(TagDetection(int(r.tag_id), corners - APRILTAG_PIXEL_OFFSET_PX, float(r.decision_margin)))
        return out


class ArucoBackend:
    """OpenCV aruco with ``DICT_APRILTAG_36h11``.  ``decimate`` > 1 searches a downscaled image and then refines
    the corners on the full-resolution image (cornerSubPix)."""

    name = "aruco"
    _REFINE = {"none": "CORNER_REFINE_NONE", "subpix": "CORNER_REFINE_SUBPIX",
               "contour": "CORNER_REFINE_CONTOUR", "apriltag": "CORNER_REFINE_APRILTAG"}

    def __init__(self, settings: DetectorSettings):
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = getattr(cv2.aruco, self._REFINE[settings.aruco_corner_refinement])
        self._refine = settings.aruco_corner_refinement
        self._det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
                                            params)

    def detect(self, gray: np.ndarray, decimate: float) -> list[TagDetection]:
        if decimate > 1.0:
            small = cv2.resize(gray, None, fx=1.0 / decimate, fy=1.0 / decimate, interpolation=cv2.INTER_AREA)
            corners, ids, _ = self._det.detectMarkers(small)
            if ids is None or len(ids) == 0:
                return []
            s = float(decimate)
            corners = [((c.reshape(4, 2) + 0.5) * s - 0.5).astype(np.float32) for c in corners]
            if self._refine != "none":
                pts = np.concatenate(corners).reshape(-1, 1, 2)
                win = max(2, int(round(s * 2)))
                cv2.cornerSubPix(gray, pts, (win, win), (-1, -1),
                                 (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
                corners = list(pts.reshape(-1, 4, 2))
        else:
            corners, ids, _ = self._det.detectMarkers(gray)
            if ids is None or len(ids) == 0:
                return []
        return [TagDetection(int(i), np.asarray(c, np.float64).reshape(4, 2), 0.0)
                for c, i in zip(corners, np.asarray(ids).ravel())]


# pupil-apriltags Detector objects are never destroyed: destroying them (``apriltag_detector_destroy`` from
# ``__del__``) after others were created is what crashes the process.  Every one made here stays referenced.
_KEEP_ALIVE: list = []
_CACHE: dict = {}


def _forget_detectors_at_exit() -> None:
    """At interpreter exit, stop pupil-apriltags' ``__del__`` from freeing the C detectors (it segfaults while
    the interpreter tears down); the process is ending, so nothing leaks."""
    for b in _KEEP_ALIVE:
        det = getattr(b, "_det", None)
        if det is not None:
            det.tag_detector_ptr = None


atexit.register(_forget_detectors_at_exit)


def make_backend(settings: DetectorSettings) -> Backend:
    """A new detector object for one thread (keep it for the thread's life; it is never freed)."""
    if settings.kind == "apriltag3":
        b = AprilTag3Backend(settings)
        _KEEP_ALIVE.append(b)
        return b
    if settings.kind == "aruco":
        return ArucoBackend(settings)
    raise ValueError(f"unknown detector {settings.kind!r} (apriltag3 or aruco)")


def cached_backend(settings: DetectorSettings, owner: object = None) -> Backend:
    """The detector object of ``owner`` (e.g. the thread's ident) for these settings, made on first use and
    reused afterwards — for callers that would otherwise create one per call (benchmarks, dry-run, tests)."""
    key = (owner, settings)
    b = _CACHE.get(key)
    if b is None:
        b = _CACHE[key] = make_backend(settings)
    return b


def touches_border(corners_px: np.ndarray, width: int, height: int, margin_px: float) -> bool:
    """True when a corner lies within ``margin_px`` of the image edge (pixel centres 0 .. width-1)."""
    c = np.asarray(corners_px)
    return bool(np.any(c[:, 0] < margin_px) or np.any(c[:, 1] < margin_px)
                or np.any(c[:, 0] > width - 1 - margin_px) or np.any(c[:, 1] > height - 1 - margin_px))


def _accept(dets: Iterable[TagDetection], known_ids: set[int] | None, settings: DetectorSettings,
            width: int, height: int, offset: tuple[int, int] = (0, 0)) -> list[TagDetection]:
    out = []
    ox, oy = offset
    for d in dets:
        if known_ids is not None and d.tag_id not in known_ids:
            continue
        if settings.kind == "apriltag3" and d.decision_margin < settings.min_decision_margin:
            continue
        if touches_border(d.corners_px, width, height, settings.border_margin_px):
            continue
        if not np.all(np.isfinite(d.corners_px)):
            continue
        if ox or oy:
            d = TagDetection(d.tag_id, d.corners_px + np.array([ox, oy], float), d.decision_margin)
        out.append(d)
    return out


def _dedupe(dets: list[TagDetection]) -> list[TagDetection]:
    """One detection per id: the one with the largest decision margin (then the largest area)."""
    best: dict[int, TagDetection] = {}
    for d in dets:
        prev = best.get(d.tag_id)
        if prev is None or (d.decision_margin, _area(d.corners_px)) > (prev.decision_margin, _area(prev.corners_px)):
            best[d.tag_id] = d
    return [best[k] for k in sorted(best)]


def _area(c: np.ndarray) -> float:
    x, y = c[:, 0], c[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def detect_full(backend: Backend, gray: np.ndarray, settings: DetectorSettings,
                known_ids: Iterable[int] | None = None, decimate: float | None = None) -> list[TagDetection]:
    """Full-frame search with the configured decimation, or ``decimate`` (edges refined at full resolution)."""
    h, w = gray.shape[:2]
    ids = None if known_ids is None else set(known_ids)
    dec = float(settings.quad_decimate if decimate is None else decimate)
    return _dedupe(_accept(backend.detect(gray, dec), ids, settings, w, h))


def _min_side_px(corners_px: np.ndarray) -> float:
    """Shortest edge (px) of a tag quad."""
    c = np.asarray(corners_px, float)
    return float(np.min(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)))


def crop_decimation(side_px: float, settings: DetectorSettings) -> float:
    """Decimation of a tracking crop around a tag of shortest side ``side_px``: the largest integer in [1, 4] that
    keeps ≥ ``track_px_per_cell`` pixels per cell of the tag's 8-cell black square."""
    return float(min(4, max(1, math.floor(side_px / 8.0 / settings.track_px_per_cell))))


def tracking_crops(predicted_corners: Mapping[int, np.ndarray], width: int, height: int,
                   settings: DetectorSettings) -> list[tuple[int, int, int, int, float, int]]:
    """Crops (x0, y0, x1, y1, decimate, tag_id), biggest first, around each predicted tag quad (OpenCV px) inside the image.

    Margin: max(track_margin_frac · tag side, track_min_margin_px).  Decimation keeps ≥ track_px_per_cell
    pixels per tag cell (a tag36h11 black square is 8 cells) and is at most 4.  Tags smaller than
    track_min_tag_px or not wholly inside the image are skipped, and so are tags smaller than
    track_skip_small_ratio × the side of the track_min_big_tags-th largest candidate.
    """
    cand = []
    for tid, c in sorted(predicted_corners.items()):
        c = np.asarray(c, float)
        if not np.all(np.isfinite(c)):
            continue
        side = _min_side_px(c)
        if side < settings.track_min_tag_px:
            continue
        # A tag predicted to cross the image edge would be rejected by the border rule: do not search it.
        if touches_border(c, width, height, settings.border_margin_px):
            continue
        cand.append((side, int(tid), c))
    # Small tags add little to the joint fit while big ones are well resolved: skip them then (their crops at
    # full resolution are what costs most).  They come back when the big tags leave the image.
    sides = sorted((k[0] for k in cand), reverse=True)
    if settings.track_skip_small_ratio > 0 and len(sides) >= settings.track_min_big_tags >= 1:
        floor = settings.track_skip_small_ratio * sides[settings.track_min_big_tags - 1]
        cand = [k for k in cand if k[0] >= floor]
    crops = []
    for side, tid, c in cand:
        m = max(settings.track_margin_frac * side, settings.track_min_margin_px)
        x0 = int(math.floor(c[:, 0].min() - m))
        y0 = int(math.floor(c[:, 1].min() - m))
        x1 = int(math.ceil(c[:, 0].max() + m)) + 1
        y1 = int(math.ceil(c[:, 1].max() + m)) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
        if x1 - x0 < 8 or y1 - y0 < 8:
            continue
        dec = crop_decimation(side, settings)
        crops.append((x0, y0, x1, y1, dec, tid))
    crops.sort(key=lambda k: -(k[2] - k[0]) * (k[3] - k[1]))
    return crops


def detect_tracked(backend: Backend, gray: np.ndarray, predicted_corners: Mapping[int, np.ndarray],
                   settings: DetectorSettings, known_ids: Iterable[int] | None = None) -> list[TagDetection]:
    """Search only the crops around the predicted tags (see :func:`tracking_crops`); [] if none is found.

    A crop keeps the tag it was made for, and any other pad tag it happens to contain only when that tag's own
    quad is at least ``track_min_tag_px`` and the crop's decimation is no coarser than the tag's own
    (:func:`crop_decimation` of its detected side).  A small tag inside a big tag's crop decimated 3× keeps under
    one pixel per cell: its corners come out pixels off, and a pose from it alone is tilted by degrees.
    """
    h, w = gray.shape[:2]
    ids = None if known_ids is None else set(known_ids)
    found: dict[int, TagDetection] = {}
    for x0, y0, x1, y1, dec, tid in tracking_crops(predicted_corners, w, h, settings):
        if tid in found:  # already seen, at a resolution good enough for it, in an earlier (bigger) crop
            continue
        crop = np.ascontiguousarray(gray[y0:y1, x0:x1])
        for d in _accept(backend.detect(crop, dec), ids, settings, x1 - x0, y1 - y0, (x0, y0)):
            if d.tag_id != tid:
                side = _min_side_px(d.corners_px)
                if side < settings.track_min_tag_px or crop_decimation(side, settings) < dec:
                    continue
            prev = found.get(d.tag_id)
            if prev is None or d.decision_margin > prev.decision_margin:
                found[d.tag_id] = d
    # A tag cut by a crop edge was rejected by the crop-edge rule above; keep the image border rule too.
    return [found[k] for k in sorted(found) if not touches_border(found[k].corners_px, w, h, settings.border_margin_px)]
