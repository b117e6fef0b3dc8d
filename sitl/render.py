"""Renderer of the landing pad (tag36h11 AprilTags on a tilted deck) seen by a pinhole camera.

Used by the SITL camera (fast path, ~30 fps at 1080p), by the vision tests and by ``companion bench vision``.
Plain numpy + OpenCV; this module imports nothing from ``companion`` (DESIGN.md §1: the SITL never shares the
daemon's code).

Frames and conventions
----------------------
- Camera: OpenCV (x right, y down, z out of the lens); pixel centres at integer coordinates (the convention
  of ``cv2.projectPoints``: a point projecting to (10.0, 20.0) lies at the centre of pixel column 10, row 20).
- Pad frame: origin at the pad centre, x forward, y right, z down into the deck (FRD-like; equals NED when
  the deck is level and heads north).  Tags lie in the plane z = 0.
- A tag at centre (x_m, y_m) with black-border edge ``size_m`` is laid so that its canonical bitmap
  (``cv2.aruco.generateImageMarker`` of ``DICT_APRILTAG_36h11``: row 0 at the top) has its top edge towards
  pad +x and its left edge towards pad -y: seen from above with forward up, it reads like its bitmap.
  OpenCV corner order (top-left, top-right, bottom-right, bottom-left) is then, in pad metres,
  (x+h, y-h), (x+h, y+h), (x-h, y+h), (x-h, y-h) with h = size_m / 2 — see :func:`tag_corners_pad`.
- Pose: ``R_cam_pad`` (3×3) and ``t_cam_pad`` (metres) map pad points into the camera:
  X_cam = R_cam_pad · X_pad + t_cam_pad.  :func:`camera_from_pad` builds them from world poses and
  :func:`rpy_matrix` gives R = Rz(yaw)·Ry(pitch)·Rx(roll).

Interface (what the SITL camera calls)
--------------------------------------
``render_pad(K, dist, image_size, tags, R_cam_pad, t_cam_pad, *, quality="fast", degradations=None,
seed=0, pad_size_m=None, pad_gray=235, deck_gray=90) -> np.ndarray``

- ``K``: 3×3 intrinsics; ``dist``: OpenCV distortion coefficients (k1, k2, p1, p2[, k3]) or None;
  ``image_size``: (width_px, height_px).
- ``tags``: sequence of :class:`Tag` (id, size_m, x_m, y_m), of objects with those attributes (e.g. the
  config's ``TagSpec``) or of 4-tuples in that order.
- ``quality="fast"``: one perspective warp of a cached pad atlas (white board + tags, area-averaged, at the
  power-of-two texels per metre matching the on-screen scale, so edges are area-sampled and corner positions
  unbiased) into the pad's bounding box and, when ``dist`` is non-zero, one ``cv2.remap`` (cached maps) of that
  box for the lens distortion.  ``quality="accurate"`` renders at 2×
  supersampling then area-downsamples (slower; sharper anti-aliasing).
- ``degradations``: a :class:`Degradations` (motion blur, Gaussian noise, JPEG, glare, shadow, partial
  occlusion) applied in that physical order (shadow/glare on the scene, occlusion, blur, noise, JPEG); its
  random parts draw from ``numpy.random.default_rng(seed)``.  :func:`random_degradations` draws a set.
- Returns a (height, width) uint8 grayscale image.

Cost: ``python -m sitl.render`` prints the CPU time of the fast path at 1920×1080 over heights 1–10 m.  On the
(shared, loaded) development machine: no distortion 0.8 ms median / 3.7 ms p95; with distortion 1.5 / 5.6 ms
(only the pad's bounding box is remapped; the deck texture around it is left undistorted); with noise
1.7 / 3.0 ms (a cached noise field at a random offset).  The background is a cached copy and only the pad's
bounding box is warped, so far-away pads cost least; the first frame at a new atlas level builds it (≤ ~50 ms).
``quality="accurate"`` (2× supersampling) costs ~4× more.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import cv2
import numpy as np

TAG_CELLS = 8  # black border + 6×6 data + black border (tag36h11), the part `size_m` measures
TAG_FULL_CELLS = 10  # including the one-cell white quiet zone


@dataclass(frozen=True)
class Tag:
    """One tag of the pad: tag36h11 id, black-border edge length (m), centre on the pad (pad frame, m)."""

    id: int
    size_m: float
    x_m: float = 0.0
    y_m: float = 0.0


@dataclass(frozen=True)
class Degradations:
    """Image degradations.  Zero / None disables each one.

    motion_blur_px: length of a linear blur kernel (pixels) at angle ``motion_blur_angle_rad`` (image x axis).
    noise_sigma: standard deviation of additive Gaussian noise (grey levels).
    jpeg_quality: 1..100 to JPEG-compress and decode, 0 = off.
    glare: peak added brightness (grey levels) of a Gaussian specular blob at ``glare_center_frac`` (fractions
        of width/height) with ``glare_radius_frac`` (fraction of the image width).
    shadow: darkening factor 0..1 applied on one side of a straight line through ``shadow_point_frac`` with
        direction ``shadow_angle_rad`` (e.g. the airframe's shadow edge).
    occlusion_rect_frac: (x0, y0, x1, y1) in fractions of the image; filled with ``occlusion_gray``.
    """

    motion_blur_px: float = 0.0
    motion_blur_angle_rad: float = 0.0
    noise_sigma: float = 0.0
    jpeg_quality: int = 0
    glare: float = 0.0
    glare_center_frac: tuple[float, float] = (0.5, 0.5)
    glare_radius_frac: float = 0.1
    shadow: float = 0.0
    shadow_point_frac: tuple[float, float] = (0.5, 0.5)
    shadow_angle_rad: float = 0.0
    occlusion_rect_frac: tuple[float, float, float, float] | None = None
    occlusion_gray: int = 30


def random_degradations(rng: np.random.Generator, severity: float = 1.0) -> Degradations:
    """Draw a plausible mix of degradations from ``rng`` (``severity`` 0 = clean … 1 = harsh).

    Each degradation is switched on with probability ~0.5·severity (noise always, σ ≤ 4·severity)."""
    s = float(np.clip(severity, 0.0, 1.0))
    on = lambda p: bool(rng.random() < p * s)  # noqa: E731
    blur = float(rng.uniform(1.0, 4.0)) if on(0.5) else 0.0
    occl = None
    if on(0.25):
        x0, y0 = rng.uniform(0.0, 0.8, 2)
        w, h = rng.uniform(0.05, 0.2, 2)
        occl = (float(x0), float(y0), float(x0 + w), float(y0 + h))
    return Degradations(
        motion_blur_px=blur,
        motion_blur_angle_rad=float(rng.uniform(0, np.pi)),
        noise_sigma=float(rng.uniform(0.5, 4.0) * s),
        jpeg_quality=int(rng.integers(60, 95)) if on(0.5) else 0,
        glare=float(rng.uniform(40, 120)) if on(0.4) else 0.0,
        glare_center_frac=(float(rng.uniform(0.2, 0.8)), float(rng.uniform(0.2, 0.8))),
        glare_radius_frac=float(rng.uniform(0.03, 0.15)),
        shadow=float(rng.uniform(0.2, 0.6)) if on(0.4) else 0.0,
        shadow_point_frac=(float(rng.uniform(0.2, 0.8)), float(rng.uniform(0.2, 0.8))),
        shadow_angle_rad=float(rng.uniform(0, np.pi)),
        occlusion_rect_frac=occl,
    )


def rpy_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll) (ZYX Euler; maps the rotated frame's vectors into the parent frame)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


# Camera looking straight down with image-up = forward: camera axes in the body/pad FRD frame.
R_DOWN_CAM = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # columns: x_cam, y_cam, z_cam


def camera_from_pad(R_world_pad: np.ndarray, p_world_pad_m: np.ndarray,
                    R_world_cam: np.ndarray, p_world_cam_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_cam_pad, t_cam_pad) from world poses of pad and camera (any common world frame, e.g. NED)."""
    R_cam_world = np.asarray(R_world_cam).T
    R = R_cam_world @ np.asarray(R_world_pad)
    t = R_cam_world @ (np.asarray(p_world_pad_m, float) - np.asarray(p_world_cam_m, float))
    return R, t


def look_down_pose(height_m: float, deck_roll_rad: float = 0.0, deck_pitch_rad: float = 0.0,
                   deck_yaw_rad: float = 0.0, cam_offset_ne_m: tuple[float, float] = (0.0, 0.0),
                   cam_roll_rad: float = 0.0, cam_pitch_rad: float = 0.0,
                   cam_yaw_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Camera ``height_m`` above the pad centre (plus a north/east offset), looking down with image-up
    forward (body FRD rotated by cam roll/pitch/yaw), deck rotated by roll/pitch/yaw, both in NED."""
    R_world_pad = rpy_matrix(deck_roll_rad, deck_pitch_rad, deck_yaw_rad)
    R_world_cam = rpy_matrix(cam_roll_rad, cam_pitch_rad, cam_yaw_rad) @ R_DOWN_CAM
    p_cam = np.array([cam_offset_ne_m[0], cam_offset_ne_m[1], -float(height_m)])
    return camera_from_pad(R_world_pad, np.zeros(3), R_world_cam, p_cam)


def tag_corners_pad(tag: Tag) -> np.ndarray:
    """The tag's four black-border corners in pad metres (z = 0), OpenCV order TL, TR, BR, BL (4×3)."""
    h = tag.size_m / 2.0
    x, y = tag.x_m, tag.y_m
    return np.array([[x + h, y - h, 0.0], [x + h, y + h, 0.0], [x - h, y + h, 0.0], [x - h, y - h, 0.0]])


def _as_tags(tags: Iterable) -> list[Tag]:
    out = []
    for t in tags:
        if isinstance(t, Tag):
            out.append(t)
        elif hasattr(t, "size_m") and hasattr(t, "id"):
            out.append(Tag(int(t.id), float(t.size_m), float(getattr(t, "x_m", 0.0)), float(getattr(t, "y_m", 0.0))))
        else:
            i, s, x, y = t
            out.append(Tag(int(i), float(s), float(x), float(y)))
    return out


@functools.lru_cache(maxsize=1)
def _dictionary():
    return cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)


@functools.lru_cache(maxsize=1024)
def tag_bitmap(tag_id: int) -> np.ndarray:
    """10×10 uint8 cells (0 black, 255 white) of tag36h11 ``tag_id`` including the white quiet zone."""
    cells = cv2.aruco.generateImageMarker(_dictionary(), int(tag_id), TAG_CELLS, borderBits=1)
    return cv2.copyMakeBorder(cells, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=255)


def _project_plane_homography(K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Homography from pad-plane (x, y, 1) metres to undistorted pixels: H = K [r1 r2 t]."""
    return K @ np.column_stack([R[:, 0], R[:, 1], t])


@functools.lru_cache(maxsize=8)
def _distortion_map(K_key: tuple, dist_key: tuple, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """For every distorted output pixel, the undistorted pinhole pixel it sees (maps for cv2.remap)."""
    w, h = size
    K = np.array(K_key, dtype=np.float64).reshape(3, 3)
    dist = np.array(dist_key, dtype=np.float64)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
    und = cv2.undistortPoints(pts, K, dist, None, None, K,
                              (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-6))
    und = und.reshape(h, w, 2)
    return cv2.convertMaps(und[..., 0].astype(np.float32), und[..., 1].astype(np.float32), cv2.CV_16SC2)


@functools.lru_cache(maxsize=8)
def _background(size: tuple[int, int], deck_gray: int) -> np.ndarray:
    """A static, slightly textured deck background (seeded, cached): the fast path only copies it."""
    w, h = size
    rng = np.random.default_rng(12345)
    small = rng.normal(0.0, 12.0, (max(h // 16, 2), max(w // 16, 2))).astype(np.float32)
    tex = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(deck_gray + tex, 0, 255).astype(np.uint8)


def _clip_quad_bbox(pts: np.ndarray, w: int, h: int, pad: int = 2) -> tuple[int, int, int, int] | None:
    x0 = int(math.floor(pts[:, 0].min())) - pad
    y0 = int(math.floor(pts[:, 1].min())) - pad
    x1 = int(math.ceil(pts[:, 0].max())) + pad + 1
    y1 = int(math.ceil(pts[:, 1].max())) + pad + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def _plane_to_px(H: np.ndarray, xy: np.ndarray) -> np.ndarray | None:
    p = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    if np.any(p[:, 2] <= 1e-6):
        return None
    return p[:, :2] / p[:, 2:3]


ATLAS_MAX_LEVEL = 11  # at most 2048 texels per metre (a 1.3 m pad: 2.7k × 2.7k texels)


@functools.lru_cache(maxsize=24)
def _pad_atlas(tags_key: tuple, level: int, hp: float, pad_gray: int) -> np.ndarray:
    """The whole pad (white board + tags) as one texture at 2**level texels per metre.

    Atlas texel (u, v) centre ↔ pad point x = hp − (v + ½)/τ, y = −hp + (u + ½)/τ (τ texels per metre: rows run
    aft, columns to the right, as a tag's bitmap does).  Each tag is area-averaged from a 64-texel-per-cell master
    and placed with its exact sub-texel offset and scale (``cv2.warpAffine``), so its edges stay unbiased.
    """
    tpm = float(2 ** level)
    n = int(math.ceil(2 * hp * tpm))
    atlas = np.full((n, n), int(pad_gray), np.uint8)
    for tid, size_m, x_m, y_m in tags_key:
        full = size_m * TAG_FULL_CELLS / TAG_CELLS
        hf = full / 2.0
        n_tex = max(int(math.ceil(full * tpm)), TAG_FULL_CELLS)
        cells = tag_bitmap(int(tid)).astype(np.float32) * (pad_gray / 255.0)
        master = cv2.resize(cells, None, fx=64, fy=64, interpolation=cv2.INTER_NEAREST)
        interp = cv2.INTER_AREA if n_tex < master.shape[0] else cv2.INTER_NEAREST
        tex = np.clip(cv2.resize(master, (n_tex, n_tex), interpolation=interp) + 0.5, 0, 255).astype(np.uint8)
        s = full / n_tex * tpm  # atlas texels per tag texel (≤ 1: never magnified by more than a rounding)
        u0 = (y_m - hf + hp) * tpm + 0.5 * s - 0.5
        v0 = (hp - x_m - hf) * tpm + 0.5 * s - 0.5
        a0, b0 = max(int(math.floor(u0)) - 1, 0), max(int(math.floor(v0)) - 1, 0)
        a1, b1 = min(int(math.ceil(u0 + n_tex * s)) + 2, n), min(int(math.ceil(v0 + n_tex * s)) + 2, n)
        M = np.array([[s, 0.0, u0 - a0], [0.0, s, v0 - b0]])
        roi = np.ascontiguousarray(atlas[b0:b1, a0:a1])
        cv2.warpAffine(tex, M, (a1 - a0, b1 - b0), dst=roi, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
        atlas[b0:b1, a0:a1] = roi
    return atlas


def _render_scene(K: np.ndarray, size: tuple[int, int], tags: list[Tag], R: np.ndarray, t: np.ndarray,
                  pad_size_m: float | None, pad_gray: int, deck_gray: int) -> np.ndarray:
    """Undistorted pinhole rendering: the cached deck background, then the pad atlas warped once into the pad's
    bounding box (each pixel computed once, however many tags)."""
    w, h = size
    img = _background(size, deck_gray).copy()
    if not tags and pad_size_m is None:
        return img
    H = _project_plane_homography(K, R, t)
    hp = _pad_half_size(tags, pad_size_m)
    board = _plane_to_px(H, np.array([[hp, -hp], [hp, hp], [-hp, hp], [-hp, -hp]]))
    if board is None:  # part of the pad behind the camera: not a view the camera can have of a deck below it
        return img
    bbox = _clip_quad_bbox(board, w, h)
    if bbox is None:
        return img
    # Atlas level: texel no larger than the smallest on-screen pixel footprint along the board's edges.
    edges = np.linalg.norm(np.roll(board, -1, axis=0) - board, axis=1)
    px_per_m = max(float(edges.min()) / (2 * hp), 1e-3)
    level = int(min(ATLAS_MAX_LEVEL, max(3, math.ceil(math.log2(px_per_m)))))
    key = tuple((tg.id, tg.size_m, tg.x_m, tg.y_m) for tg in tags)
    atlas = _pad_atlas(key, level, round(hp, 9), int(pad_gray))
    tau = float(2 ** level)
    T = np.array([[0.0, -1.0 / tau, hp - 0.5 / tau], [1.0 / tau, 0.0, -hp + 0.5 / tau], [0.0, 0.0, 1.0]])
    x0, y0, x1, y1 = bbox
    M = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ H @ T
    # BORDER_TRANSPARENT leaves pixels that map outside the atlas (the deck around the board) untouched.
    roi = np.ascontiguousarray(img[y0:y1, x0:x1])
    cv2.warpPerspective(atlas, M, (x1 - x0, y1 - y0), dst=roi, flags=cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_TRANSPARENT)
    img[y0:y1, x0:x1] = roi
    return img


def _apply_lighting(img: np.ndarray, d: Degradations) -> np.ndarray:
    h, w = img.shape
    out = img
    if d.shadow > 0:
        px, py = d.shadow_point_frac[0] * w, d.shadow_point_frac[1] * h
        nx, ny = -math.sin(d.shadow_angle_rad), math.cos(d.shadow_angle_rad)
        # Half-plane n·(p - p0) > 0 darkened; fill the polygon of that half-plane clipped to the image.
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
        s = (corners[:, 0] - px) * nx + (corners[:, 1] - py) * ny
        poly = []
        for i in range(4):
            a, b = corners[i], corners[(i + 1) % 4]
            sa, sb = s[i], s[(i + 1) % 4]
            if sa > 0:
                poly.append(a)
            if (sa > 0) != (sb > 0):
                poly.append(a + (b - a) * (sa / (sa - sb)))
        if len(poly) >= 3:
            mask = np.zeros_like(img)
            cv2.fillPoly(mask, [np.round(np.array(poly)).astype(np.int32)], 255, cv2.LINE_AA)
            mask = cv2.GaussianBlur(mask, (0, 0), 3.0)
            out = (out.astype(np.float32) * (1.0 - d.shadow * mask.astype(np.float32) / 255.0))
            out = np.clip(out, 0, 255).astype(np.uint8)
    if d.glare > 0:
        cx, cy = d.glare_center_frac[0] * w, d.glare_center_frac[1] * h
        r = max(d.glare_radius_frac * w, 1.0)
        x0, x1 = int(max(cx - 3 * r, 0)), int(min(cx + 3 * r, w))
        y0, y1 = int(max(cy - 3 * r, 0)), int(min(cy + 3 * r, h))
        if x1 > x0 and y1 > y0:
            xs = (np.arange(x0, x1) - cx) ** 2
            ys = (np.arange(y0, y1) - cy) ** 2
            blob = d.glare * np.exp(-(ys[:, None] + xs[None, :]) / (2 * r * r))
            out = out.copy() if out is img else out
            roi = out[y0:y1, x0:x1].astype(np.float32) + blob
            out[y0:y1, x0:x1] = np.clip(roi, 0, 255).astype(np.uint8)
    return out


def _apply_sensor(img: np.ndarray, d: Degradations, rng: np.random.Generator) -> np.ndarray:
    h, w = img.shape
    out = img
    if d.occlusion_rect_frac is not None:
        x0, y0, x1, y1 = d.occlusion_rect_frac
        out = out.copy() if out is img else out
        cv2.rectangle(out, (int(x0 * w), int(y0 * h)), (int(x1 * w), int(y1 * h)), int(d.occlusion_gray), -1)
    if d.motion_blur_px >= 1.0:
        n = int(math.ceil(d.motion_blur_px)) | 1
        k = np.zeros((n, n), np.float32)
        c = n // 2
        dx, dy = math.cos(d.motion_blur_angle_rad), math.sin(d.motion_blur_angle_rad)
        half = d.motion_blur_px / 2.0
        cv2.line(k, (int(round(c - dx * half)), int(round(c - dy * half))),
                 (int(round(c + dx * half)), int(round(c + dy * half))), 1.0, 1, cv2.LINE_AA)
        k /= max(float(k.sum()), 1e-6)
        out = cv2.filter2D(out, -1, k, borderType=cv2.BORDER_REPLICATE)
    if d.noise_sigma > 0:
        pos, neg = _noise_field(max(round(float(d.noise_sigma) * 4) / 4, 0.25), h, w)  # σ in 0.25 steps
        oy, ox = int(rng.integers(0, NOISE_PAD)), int(rng.integers(0, NOISE_PAD))
        # Saturating uint8 add of the positive part and subtract of the negative part = clip(img + n, 0, 255).
        out = cv2.subtract(cv2.add(out, pos[oy:oy + h, ox:ox + w]), neg[oy:oy + h, ox:ox + w])
    if d.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(d.jpeg_quality)])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out


NOISE_PAD = 256


@functools.lru_cache(maxsize=4)
def _noise_field(sigma: float, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded Gaussian noise of σ grey levels, (h + NOISE_PAD) × (w + NOISE_PAD), split into its positive and
    negative parts (uint8).  A frame uses a window at a random offset drawn from the frame's rng."""
    rng = np.random.default_rng(int(sigma * 1000) + 7)
    n = np.round(rng.normal(0.0, sigma, (h + NOISE_PAD, w + NOISE_PAD))).astype(np.int16)
    return np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)


def _pad_half_size(tags: list[Tag], pad_size_m: float | None) -> float:
    if pad_size_m is not None:
        return pad_size_m / 2.0
    ext = max(max(abs(tg.x_m), abs(tg.y_m)) + tg.size_m * TAG_FULL_CELLS / TAG_CELLS / 2 for tg in tags)
    return ext + 0.025


def _distorted_pad_bbox(K, dist, R, t, tags, pad_size_m, w, h) -> tuple[int, int, int, int] | None:
    """Bounding box (x0, y0, x1, y1) of the distorted image of the pad board, None if it is not all in front."""
    hp = _pad_half_size(tags, pad_size_m)
    s = np.linspace(-hp, hp, 9)
    edge = np.concatenate([np.column_stack([s, np.full(9, v)]) for v in (-hp, hp)]
                          + [np.column_stack([np.full(9, v), s]) for v in (-hp, hp)])
    obj = np.column_stack([edge, np.zeros(len(edge))])
    if np.any((obj @ R.T + t)[:, 2] <= 1e-3):
        return None
    rvec, _ = cv2.Rodrigues(R)
    px, _ = cv2.projectPoints(obj, rvec, t.reshape(3, 1), K, dist)
    px = px.reshape(-1, 2)
    if not np.all(np.isfinite(px)):
        return None
    return _clip_quad_bbox(px, w, h, pad=4) or (0, 0, 1, 1)


def render_pad(K: np.ndarray, dist: Sequence[float] | np.ndarray | None, image_size: tuple[int, int],
               tags: Iterable, R_cam_pad: np.ndarray, t_cam_pad: np.ndarray, *, quality: str = "fast",
               degradations: Degradations | None = None, seed: int = 0, pad_size_m: float | None = None,
               pad_gray: int = 235, deck_gray: int = 90) -> np.ndarray:
    """Render the pad seen by the camera; see the module docstring for frames, arguments and cost.

    Projection: u = K · distort(X_cam / Z_cam) with X_cam = R_cam_pad · X_pad + t_cam_pad (pinhole with
    OpenCV's distortion model).  Returns a (height, width) uint8 grey image.
    """
    K = np.asarray(K, dtype=np.float64)
    R = np.asarray(R_cam_pad, dtype=np.float64)
    t = np.asarray(t_cam_pad, dtype=np.float64).reshape(3)
    w, h = int(image_size[0]), int(image_size[1])
    tag_list = _as_tags(tags)
    if quality not in ("fast", "accurate"):
        raise ValueError(f"quality must be 'fast' or 'accurate', got {quality!r}")
    if quality == "accurate":
        ss = 2
        S = np.array([[ss, 0, (ss - 1) / 2.0], [0, ss, (ss - 1) / 2.0], [0, 0, 1.0]])
        big = _render_scene(S @ K, (w * ss, h * ss), tag_list, R, t, pad_size_m, pad_gray, deck_gray)
        img = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
    else:
        img = _render_scene(K, (w, h), tag_list, R, t, pad_size_m, pad_gray, deck_gray)
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64).ravel()
    if np.any(d != 0) and tag_list:
        m1, m2 = _distortion_map(tuple(K.ravel()), tuple(d), (w, h))
        # Only the pad needs the lens model (the deck texture around it is featureless noise): remap the
        # distorted bounding box of the pad board, the whole frame when the board reaches behind the camera.
        roi = _distorted_pad_bbox(K, d, R, t, tag_list, pad_size_m, w, h)
        if roi is None:
            img = cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        else:
            x0, y0, x1, y1 = roi
            out = img.copy()
            out[y0:y1, x0:x1] = cv2.remap(img, m1[y0:y1, x0:x1], m2[y0:y1, x0:x1], cv2.INTER_LINEAR,
                                          borderMode=cv2.BORDER_REPLICATE)
            img = out
    if degradations is not None:
        rng = np.random.default_rng(seed)
        img = _apply_lighting(img, degradations)
        img = _apply_sensor(img, degradations, rng)
    return img


def project_tag_corners(K: np.ndarray, dist, tags: Iterable, R_cam_pad: np.ndarray,
                        t_cam_pad: np.ndarray) -> dict[int, np.ndarray]:
    """Ground-truth corners (OpenCV convention and order) of every tag in front of the camera: id → 4×2 px."""
    rvec, _ = cv2.Rodrigues(np.asarray(R_cam_pad, np.float64))
    out = {}
    for tg in _as_tags(tags):
        obj = tag_corners_pad(tg)
        cam = obj @ np.asarray(R_cam_pad).T + np.asarray(t_cam_pad).reshape(3)
        if np.any(cam[:, 2] <= 1e-6):
            continue
        px, _ = cv2.projectPoints(obj, rvec, np.asarray(t_cam_pad, np.float64).reshape(3, 1),
                                  np.asarray(K, np.float64), None if dist is None else np.asarray(dist, np.float64))
        out[tg.id] = px.reshape(4, 2)
    return out


def _timing_main() -> None:
    """``python -m sitl.render``: CPU time of the fast path at 1080p over heights 1–10 m (ms median/p95)."""
    import time

    K = np.array([[1100.0, 0, 959.5], [0, 1100.0, 539.5], [0, 0, 1]])
    tags = [Tag(0, 0.15, 0, 0), Tag(1, 0.45, 0.33, 0.33), Tag(2, 0.45, 0.33, -0.33), Tag(3, 0.45, -0.33, 0.33),
            Tag(4, 0.45, -0.33, -0.33)]
    rng = np.random.default_rng(0)
    for label, dist, degr in (("fast, no distortion", None, None),
                              ("fast, distortion", (-0.05, 0.01, 0, 0, 0), None),
                              ("fast, noise", None, Degradations(noise_sigma=2.0))):
        times = []
        for i in range(60):
            R, t = look_down_pose(rng.uniform(1, 10), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3))
            t0 = time.thread_time()
            render_pad(K, dist, (1920, 1080), tags, R, t, degradations=degr, seed=i)
            if i >= 5:
                times.append((time.thread_time() - t0) * 1e3)
        print(f"render_pad 1920x1080 {label}: median {np.median(times):.2f} ms, p95 {np.percentile(times, 95):.2f} ms")


if __name__ == "__main__":
    _timing_main()
