"""Draw grasps on an RGB image: gripper outlines coloured by score, rank labels, optional heatmap.

The one drawing implementation of the project: ``model.overlay``, the REST overlay route, the demo page
and both CLIs call it. It depends on numpy only (:mod:`e3grasp_client.png` encodes with cv2 when it is
installed, else with the standard library's zlib), so a robot controller can render overlays without
torch or OpenCV.

Geometry follows the GraspNet box gripper (DESIGN.md §3): in the gripper frame x = approach,
y = closing, z = height; the two fingers run from the palm, ``PALM_BACK`` = 2 cm behind the grasp point
``t``, to the fingertips ``depth`` past ``t`` along x, at ±width/2 along y. The stem drawn behind the
palm shows the approach direction (the gripper comes from there). Everything is projected with the
pinhole model u = fx·x/z + cx, v = fy·y/z + cy (OpenCV camera frame, pixel centres at integers).

Example:
    >>> import numpy as np
    >>> from e3grasp_client.grasps import Grasps
    >>> g = Grasps([0.9], [0.08], [[0.0, 0.0, 0.5]], [np.eye(3)[:, [2, 0, 1]]])  # approach = camera z
    >>> draw_grasps(np.zeros((480, 640, 3), np.uint8), g, {"fx": 500, "fy": 500, "cx": 320, "cy": 240}).shape
    (480, 640, 3)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from e3grasp_client.camera import CameraIntrinsics
from e3grasp_client.grasps import Grasps
from e3grasp_client.png import decode_image, encode_png

__all__ = [
    "PALM_BACK",
    "STEM_LENGTH",
    "SEGMENT_NAMES",
    "colorize",
    "decode_image",
    "draw_grasps",
    "encode_png",
    "gripper_segments",
    "project_points",
    "score_colors",
    "write_overlay",
]

PALM_BACK = 0.02  # m: the palm sits this far behind the grasp point (GraspNet's box gripper)
STEM_LENGTH = 0.04  # m: length of the approach stem drawn behind the palm
SEGMENT_NAMES = ("finger_left", "finger_right", "palm", "stem")
MIN_Z = 1e-3  # m: points closer to the camera plane than this cannot be projected

# Colour maps as (position, RGB) control points, interpolated linearly.
# Scores: red (poor) → yellow → green (good), the traffic-light reading robot engineers expect.
SCORE_MAP = np.array([[0.0, 220, 40, 40], [0.5, 250, 220, 40], [1.0, 40, 200, 70]], dtype=np.float64)
# Heatmap: a perceptually ordered dark-blue → magenta → orange → yellow ramp (inferno-like).
HEAT_MAP = np.array(
    [[0.0, 0, 0, 4], [0.25, 87, 16, 110], [0.5, 188, 55, 84], [0.75, 249, 142, 9], [1.0, 252, 255, 164]],
    dtype=np.float64,
)

# 3×5 bitmap digits for rank labels (rows top to bottom, 3 bits per row, MSB = left column).
_DIGITS = {
    "0": (7, 5, 5, 5, 7),
    "1": (2, 6, 2, 2, 7),
    "2": (7, 1, 7, 4, 7),
    "3": (7, 1, 7, 1, 7),
    "4": (5, 5, 7, 1, 1),
    "5": (7, 4, 7, 1, 7),
    "6": (7, 4, 7, 5, 7),
    "7": (7, 1, 2, 2, 2),
    "8": (7, 5, 7, 5, 7),
    "9": (7, 5, 7, 1, 7),
}


def gripper_segments(grasps: Grasps, palm_back: float = PALM_BACK, stem_length: float = STEM_LENGTH) -> np.ndarray:
    """3-D line segments of each gripper outline, in the grasps' frame.

    Args:
        grasps: N grasps.
        palm_back: distance of the palm behind the grasp point (m).
        stem_length: length of the approach stem behind the palm (m).

    Returns:
        (N, 4, 2, 3) segment end points, segments ordered as ``SEGMENT_NAMES``: left finger
        (closing −y side, palm → fingertip), right finger (+y side), palm (−y → +y), stem (palm → back).
    """
    n = len(grasps)
    # End points in gripper coordinates (x = approach, y = closing); z = 0, the fingers' mid-plane.
    half = grasps.widths / 2.0
    back = np.full(n, -palm_back)
    tip = grasps.depths
    zeros = np.zeros(n)
    local = np.stack(
        [
            np.stack([np.stack([back, -half, zeros], -1), np.stack([tip, -half, zeros], -1)], 1),
            np.stack([np.stack([back, half, zeros], -1), np.stack([tip, half, zeros], -1)], 1),
            np.stack([np.stack([back, -half, zeros], -1), np.stack([back, half, zeros], -1)], 1),
            np.stack([np.stack([back, zeros, zeros], -1), np.stack([back - stem_length, zeros, zeros], -1)], 1),
        ],
        axis=1,
    )  # (N, 4, 2, 3)
    return np.einsum("nij,nsej->nsei", grasps.rotations, local) + grasps.translations[:, None, None, :]


def project_points(points: np.ndarray, intrinsics: Any) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of camera-frame points.

    Args:
        points: (..., 3) points in the camera frame (m).
        intrinsics: a mapping or object with fx, fy, cx, cy, or a 3×3 matrix K.

    Returns:
        (..., 2) pixel coordinates (u, v) and a (...) bool mask of points in front of the camera.
    """
    k = CameraIntrinsics.from_any(intrinsics)
    fx, fy, cx, cy = k.fx, k.fy, k.cx, k.cy
    p = np.asarray(points, dtype=np.float64)
    z = p[..., 2]
    valid = z > MIN_Z
    safe_z = np.where(valid, z, 1.0)
    uv = np.stack([fx * p[..., 0] / safe_z + cx, fy * p[..., 1] / safe_z + cy], axis=-1)
    return uv, valid


def _ramp(values: np.ndarray, table: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
    return np.stack([np.interp(x, table[:, 0], table[:, c]) for c in (1, 2, 3)], axis=-1)


def score_colors(scores: np.ndarray, score_range: tuple[float, float] = (0.0, 1.0)) -> np.ndarray:
    """(N, 3) uint8 RGB colours: red for ``score_range[0]`` and below, green for ``score_range[1]`` and above."""
    lo, hi = score_range
    span = hi - lo if hi > lo else 1.0
    return np.round(_ramp((np.asarray(scores) - lo) / span, SCORE_MAP)).astype(np.uint8)


_HEAT_LUT = np.round(_ramp(np.linspace(0.0, 1.0, 256), HEAT_MAP)).astype(np.uint8)  # 256-entry lookup: ~10× np.interp


def _heat_index(heatmap: np.ndarray) -> np.ndarray:
    heat = np.nan_to_num(np.asarray(heatmap, dtype=np.float32), nan=0.0, posinf=1.0, neginf=0.0)
    return np.round(np.clip(heat, 0.0, 1.0) * 255.0).astype(np.uint8)


def colorize(heatmap: np.ndarray) -> np.ndarray:
    """(H, W) values in [0, 1] → (H, W, 3) uint8 RGB with an inferno-like colour map (NaN → 0)."""
    return _HEAT_LUT[_heat_index(heatmap)]


def _segment_distance(uu: np.ndarray, vv: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Distance from each pixel centre (uu, vv) to the segment p0–p1."""
    d = p1 - p0
    length2 = float(d @ d)
    if length2 < 1e-12:
        return np.hypot(uu - p0[0], vv - p0[1])
    s = np.clip(((uu - p0[0]) * d[0] + (vv - p0[1]) * d[1]) / length2, 0.0, 1.0)
    return np.hypot(uu - (p0[0] + s * d[0]), vv - (p0[1] + s * d[1]))


def _draw_outline(
    image: np.ndarray, segments: list[tuple[np.ndarray, np.ndarray]], thickness: float, color: np.ndarray
) -> None:
    """One gripper: anti-aliased thick lines over a 1-px dark halo, from one distance field.

    Coverage falls from 1 to 0 over the last pixel of each half-width; drawing the whole outline from
    the minimum distance to its segments keeps the joints clean (no halo notches) and rasterises once.
    """
    h, w = image.shape[:2]
    halo_r, line_r = thickness / 2.0 + 1.0, thickness / 2.0
    points = np.array([p for segment in segments for p in segment])
    c0, c1 = (
        max(int(np.floor(points[:, 0].min() - halo_r - 1)), 0),
        min(int(np.ceil(points[:, 0].max() + halo_r + 1)) + 1, w),
    )
    r0, r1 = (
        max(int(np.floor(points[:, 1].min() - halo_r - 1)), 0),
        min(int(np.ceil(points[:, 1].max() + halo_r + 1)) + 1, h),
    )
    if c0 >= c1 or r0 >= r1:
        return
    vv, uu = np.mgrid[r0:r1, c0:c1].astype(np.float32)
    dist = np.full(uu.shape, np.inf, np.float32)
    for p0, p1 in segments:
        dist = np.minimum(dist, _segment_distance(uu, vv, p0.astype(np.float32), p1.astype(np.float32)))
    if not (dist < halo_r + 0.5).any():
        return
    patch = image[r0:r1, c0:c1].astype(np.float32)
    for radius, layer_color in ((halo_r, np.zeros(3, np.float32)), (line_r, color.astype(np.float32))):
        alpha = np.clip(radius + 0.5 - dist, 0.0, 1.0)[..., None]
        patch = (patch * (1.0 - alpha) + layer_color * alpha).astype(np.float32)
    image[r0:r1, c0:c1] = (patch + 0.5).astype(np.uint8)


def _clip_segment(
    p0: np.ndarray, p1: np.ndarray, w: int, h: int, margin: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """Liang–Barsky clip to the image plus a margin, so far-off end points do not blow up the raster box."""
    lo, hi = np.array([-margin, -margin]), np.array([w - 1 + margin, h - 1 + margin])
    d = p1 - p0
    t0, t1 = 0.0, 1.0
    for axis in (0, 1):
        for p, q in ((-d[axis], p0[axis] - lo[axis]), (d[axis], hi[axis] - p0[axis])):
            if abs(p) < 1e-12:
                if q < 0:
                    return None
                continue
            t = q / p
            if p < 0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
    if t0 > t1:
        return None
    return p0 + t0 * d, p0 + t1 * d


def _draw_label(image: np.ndarray, text: str, u: float, v: float, color: np.ndarray, scale: int = 2) -> None:
    """Digits in a dark box whose top-left corner is near (u, v); clipped at the image border."""
    h, w = image.shape[:2]
    glyph_w, glyph_h = 3 * scale, 5 * scale
    box_w, box_h = len(text) * (glyph_w + scale) + scale, glyph_h + 2 * scale
    left = int(np.clip(round(u), 0, max(w - box_w, 0)))
    top = int(np.clip(round(v), 0, max(h - box_h, 0)))
    image[top : top + box_h, left : left + box_w] = (image[top : top + box_h, left : left + box_w] * 0.3).astype(
        np.uint8
    )
    for i, char in enumerate(text):
        rows = _DIGITS.get(char)
        if rows is None:
            continue
        bits = np.array([[(row >> (2 - c)) & 1 for c in range(3)] for row in rows], dtype=bool)
        mask = np.kron(bits, np.ones((scale, scale), dtype=bool))
        y0, x0 = top + scale, left + scale + i * (glyph_w + scale)
        region = image[y0 : y0 + glyph_h, x0 : x0 + glyph_w]
        region[mask[: region.shape[0], : region.shape[1]]] = color


def draw_grasps(
    rgb: np.ndarray,
    grasps: Grasps,
    intrinsics: Any,
    top_k: int | None = 20,
    heatmap: np.ndarray | None = None,
    *,
    heatmap_alpha: float = 0.45,
    thickness: float = 2.0,
    labels: bool = True,
    score_range: tuple[float, float] = (0.0, 1.0),
) -> np.ndarray:
    """Render the best grasps as gripper outlines on a copy of ``rgb``.

    Each grasp is drawn as two fingers, the palm and an approach stem (``gripper_segments``), with a
    dark halo for contrast, coloured by score (``score_colors``), best grasp drawn last (on top). Rank
    labels (1 = best) sit next to the grasp point.

    Args:
        rgb: (H, W, 3) uint8 RGB image the grasps were detected in.
        grasps: grasps in that camera's frame (any order; they are ranked by score here).
        intrinsics: fx, fy, cx, cy of ``rgb`` (mapping, object with those attributes, or 3×3 K).
        top_k: draw at most this many grasps (``None`` = all).
        heatmap: optional (H, W) location heatmap in [0, 1] blended under the grasps.
        heatmap_alpha: opacity of the heatmap where it is 1 (it fades out towards 0).
        thickness: line width in pixels.
        labels: draw rank numbers.
        score_range: scores mapped to the ends of the colour ramp.

    Returns:
        (H, W, 3) uint8 RGB image.

    Raises:
        ValueError: naming ``rgb``, ``heatmap``, ``intrinsics`` or ``top_k`` when they are malformed.
    """
    image = np.asarray(rgb)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"rgb: must be an (H, W, 3) uint8 array, got shape {image.shape} dtype {image.dtype}")
    if top_k is not None and (isinstance(top_k, bool) or int(top_k) < 0):
        raise ValueError(f"top_k: must be a non-negative integer or None, got {top_k!r}")
    out = image.copy()
    h, w = out.shape[:2]
    if heatmap is not None:
        heat = np.asarray(heatmap)
        if heat.shape != (h, w):
            raise ValueError(f"heatmap: must have the image's shape {(h, w)}, got {heat.shape}")
        index = _heat_index(heat)
        # Opacity grows with sqrt(heat) so weak peaks stay visible; float32 keeps the blend cheap.
        alpha = (heatmap_alpha * np.sqrt(np.arange(256, dtype=np.float32) / 255.0))[index][..., None]
        blended = out.astype(np.float32) * (1.0 - alpha) + _HEAT_LUT[index].astype(np.float32) * alpha
        out = (blended + 0.5).astype(np.uint8)
    chosen = grasps.top(len(grasps) if top_k is None else int(top_k))
    if len(chosen) == 0:
        return out
    segments = gripper_segments(chosen)
    uv, valid = project_points(segments, intrinsics)
    centers, center_valid = project_points(chosen.translations, intrinsics)
    colors = score_colors(chosen.scores, score_range).astype(np.float64)
    margin = 4.0 * thickness
    for rank in range(len(chosen) - 1, -1, -1):  # worst first, so the best ends up on top
        if not valid[rank].all():
            continue  # some of the gripper is behind the camera: skip rather than draw nonsense
        clipped = [seg for a, b in uv[rank] if (seg := _clip_segment(a, b, w, h, margin)) is not None]
        if clipped:
            _draw_outline(out, clipped, thickness, colors[rank])
        if labels and center_valid[rank]:
            cu, cv = centers[rank]
            if -margin <= cu < w + margin and -margin <= cv < h + margin:
                _draw_label(out, str(rank + 1), cu + 3 * thickness, cv + 3 * thickness, colors[rank])
    return out


def write_overlay(
    path: Any, rgb: np.ndarray | bytes, grasps: Grasps, intrinsics: Any, top_k: int | None = 20, **style: Any
) -> np.ndarray:
    """Draw ``grasps`` on ``rgb`` (an array or PNG/JPEG bytes) and write the PNG to ``path``; returns the image.

    The one-liner behind ``--overlay out.png`` in the CLIs: ``write_overlay(out, rgb_bytes, result.grasps, K)``.
    """
    image = decode_image(rgb) if isinstance(rgb, (bytes, bytearray, memoryview)) else np.asarray(rgb)
    drawn = draw_grasps(image, grasps, intrinsics, top_k=top_k, **style)
    with open(path, "wb") as fh:
        fh.write(encode_png(drawn))
    return drawn
