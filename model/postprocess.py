"""CPU post-processing of candidate grasps: masks, workspace, width range, collision/empty check, ranking,
NMS, top-k.

Defaults follow HGGD / GraspNet practice (NMS 3 cm / 30°, flip-aware; box-gripper collision against the
observed cloud with a 5 cm approach corridor; width clipped to the gripper's stroke). Options add a metric
workspace box and ``workspace="auto"`` (:mod:`model.workspace`) and ``rank="geometry"`` (network score
combined with an antipodal contact score, :mod:`model.antipodal`). Pure numpy.
"""

from __future__ import annotations

import numpy as np
from e3grasp_client.grasps import Grasps

from model import native
from model.antipodal import combine_scores, contact_scores
from model.geometry import project_points
from model.gripper import GripperGeometry, grasp_collisions, ranked_collisions_nms
from model.sensor_check import SensorDepth, recheck_leading
from model.types import CameraIntrinsics, DetectOptions, InputError
from model.workspace import MIN_AUTO_GRASPS, auto_workspace, base_up_in_camera, box_keep

# Observed clouds are voxelised at this size before the collision check: 5 mm keeps thin objects and
# makes the empty check independent of the camera's resolution.
COLLISION_VOXEL = 0.005
# Any observed point inside a finger, the palm or the approach corridor vetoes a grasp: measured on
# synthetic test scenes, tolerating 2 points let twice as many grasps collide with the objects' unseen
# parts (AP 24.2 -> 27.3 at 0 points, 6-point empty threshold; see the commit that set these).
COLLISION_TOLERANCE = 0
EMPTY_THRESHOLD = 6
CANDIDATES_PER_RESULT = 4
MIN_CANDIDATES = 200
# Predicted widths may overshoot the stroke slightly and still be graspable after clipping.
WIDTH_SLACK = 0.01


def grasp_nms(grasps: Grasps, distance: float, angle_deg: float) -> np.ndarray:
    """Greedy grasp NMS: keep the best, drop neighbours closer than both thresholds.

    Rotation distance is flip-aware (R and R·diag(1, −1, −1) are the same two-finger grasp): the rotation
    traces are sums of the columns' dot products, each written out over the rows (not a matrix product, whose
    summation order the BLAS picks). The compiled loop of :mod:`model.native` walks the greedy pass grasp by
    grasp with the same float64 expressions; this numpy twin runs it as a fixed-point iteration (grasp i is
    kept iff no kept better grasp suppresses it) that needs as many matrix-vector rounds as the longest
    suppression chain. Both keep the same grasps.

    Args:
        grasps: candidates, any order.
        distance: translation threshold (m).
        angle_deg: rotation threshold (degrees).

    Returns:
        Indices of kept grasps, best first.
    """
    n = len(grasps)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(-grasps.scores, kind="stable")
    t = grasps.translations[order]
    r = np.asarray(grasps.rotations, dtype=np.float64)[order]
    cos_angle = float(np.cos(np.deg2rad(angle_deg)))
    keep = native.grasp_nms_keep(t, r, distance, cos_angle)
    if keep is not None:
        return order[keep]
    # The pairwise distances as np.linalg.norm(t[:, None] − t[None], axis=−1) computes them (squares summed
    # left to right, then the root), without its (N, N, 3) intermediates.
    dx, dy, dz = (t[:, k, None] - t[None, :, k] for k in range(3))
    close = np.sqrt(dx * dx + dy * dy + dz * dz) < distance

    # trace(Raᵀ Rb) = Σ_j col_j(Ra) · col_j(Rb); the finger flip negates columns 1 and 2.
    def dots(j: int) -> np.ndarray:  # [a, b]: column j of Ra · column j of Rb, rows summed in order
        return (
            r[None, :, 0, j] * r[:, None, 0, j]
            + r[None, :, 1, j] * r[:, None, 1, j]
            + r[None, :, 2, j] * r[:, None, 2, j]
        )

    first, rest = dots(0), dots(1) + dots(2)
    # angle < θ  ⇔  (trace − 1) / 2 > cos θ, with the flip taking the larger trace.
    similar = (np.maximum(first + rest, first - rest) - 1.0) / 2.0 > cos_angle
    suppress = np.triu(close & similar, k=1).astype(np.float32)  # [j, i]: better j suppresses i
    keep = np.ones(n, dtype=bool)
    for _ in range(n):
        updated = (keep.astype(np.float32) @ suppress) == 0
        if np.array_equal(updated, keep):
            break
        keep = updated
    return order[keep]


def collision_checked_nms(
    points: np.ndarray,
    grasps: Grasps,
    gripper: GripperGeometry,
    distance: float,
    angle_deg: float,
    empty_threshold: int = EMPTY_THRESHOLD,
    voxel_size: float | None = COLLISION_VOXEL,
    collision_tolerance: int = COLLISION_TOLERANCE,
) -> np.ndarray:
    """The collision/empty check (:func:`model.gripper.grasp_collisions`), then :func:`grasp_nms` of the valid
    grasps: indices of the kept grasps, best first.

    A grasp that a kept better grasp suppresses is dropped whatever its verdict, so the compiled pass of
    :mod:`model.native` walks the grasps best first and checks only the others (about half of them on the
    sample frames). The two steps stay the reference and the fallback: both keep the same grasps.
    """
    order = np.argsort(-grasps.scores, kind="stable")
    cos_angle = float(np.cos(np.deg2rad(angle_deg)))
    keep = ranked_collisions_nms(
        points, grasps[order], gripper, distance, cos_angle, empty_threshold, voxel_size, collision_tolerance
    )
    if keep is not None:
        return order[keep]
    check = grasp_collisions(points, grasps, gripper, empty_threshold, voxel_size, collision_tolerance)
    valid = np.flatnonzero(check.valid)
    return valid[grasp_nms(grasps[valid], distance, angle_deg)]


def observed_cloud(depth_m: np.ndarray, intrinsics: CameraIntrinsics, stride: int = 1) -> np.ndarray:
    """(P, 3) valid points of a metric depth image, taking every ``stride``-th pixel in u and v.

    Row-major pixel order, float64, the same values as :func:`model.geometry.depth_to_points` masked by
    ``depth > 0``: x = ((u − cx) / fx) · z is that function's left-to-right ``(u − cx) / fx * z``, with the
    per-column factor computed once. Returned as the transpose of a (3, P) array, so
    :func:`model.gripper.grasp_collisions` reads its coordinate rows without a copy (about 3x cheaper
    than back-projecting every pixel and masking the (H, W, 3) map). A float32 image goes through the
    compiled loop of :mod:`model.native` where this install has it (the same values, one pass).
    """
    k = intrinsics
    if stride > 1:
        depth_m = depth_m[::stride, ::stride]
        # Pixel (i, j) of the subsampled image is pixel (stride·i, stride·j) of the original.
        k = CameraIntrinsics(k.fx / stride, k.fy / stride, k.cx / stride, k.cy / stride)
    rows = native.depth_cloud(depth_m, (k.fx, k.fy, k.cx, k.cy))
    if rows is not None:
        return rows.T
    h, w = depth_m.shape
    valid = depth_m > 0
    z = depth_m.astype(np.float64)
    ray_u = (np.arange(w, dtype=np.float64) - k.cx) / k.fx
    ray_v = (np.arange(h, dtype=np.float64) - k.cy) / k.fy
    columns = np.empty((3, int(np.count_nonzero(valid))))
    if columns.shape[1] == h * w:  # every pixel valid: the same products, straight into the rows
        np.multiply(ray_u[None, :], z, out=columns[0].reshape(h, w))
        np.multiply(ray_v[:, None], z, out=columns[1].reshape(h, w))
        columns[2] = z.ravel()
        return columns.T
    columns[0] = (ray_u[None, :] * z)[valid]
    columns[1] = (ray_v[:, None] * z)[valid]
    columns[2] = z[valid]
    return columns.T


def _pixel_mask_keep(uv: np.ndarray, mask: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    u = np.round(uv[:, 0]).astype(np.int64)
    v = np.round(uv[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    keep = np.zeros(len(uv), dtype=bool)
    keep[inside] = mask[v[inside], u[inside]]
    return keep


def postprocess(
    candidates: Grasps,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    source_intrinsics: CameraIntrinsics,
    options: DetectOptions,
    gripper: GripperGeometry = GripperGeometry(),
    width_margin: float = 0.0,
    warnings: list[str] | None = None,
    sensor: SensorDepth | None = None,
) -> Grasps:
    """Filter and rank one frame's candidates.

    Args:
        candidates: decoded grasps in the camera frame.
        depth_m: (h, w) metric depth whose points are the observed cloud for the collision check.
        intrinsics: intrinsics of ``depth_m``.
        source_intrinsics: intrinsics of the caller's image (masks and ROI are in its pixels).
        options: request options.
        gripper: the box gripper used for the collision and empty checks.
        width_margin: clearance the decoder added to each width; a grasp is dropped only when its contact
            width (width − margin) exceeds the stroke, otherwise its width is clipped into the stroke.
        warnings: notes for the response are appended here (e.g. ``workspace="auto"`` found no plane).
        sensor: the caller's depth at its own resolution; with it (and ``collision_check``) the leading
            grasps are re-checked against every pixel (:mod:`model.sensor_check`).

    Returns:
        Surviving grasps sorted by descending score, at most ``options.max_grasps``. With
        ``rank="geometry"`` the scores are the combined scores.
    """
    g = candidates[_prefilter(candidates, source_intrinsics, options, width_margin)]
    g.widths = np.clip(g.widths, options.min_width, options.max_width)
    g, on_surface = _workspace_split(g, depth_m, intrinsics, options, warnings)
    cloud = _ObservedCloud(depth_m, intrinsics)
    inside = np.arange(len(g)) if on_surface is None else np.flatnonzero(on_surface)
    elsewhere = np.zeros(0, dtype=np.int64) if on_surface is None else np.flatnonzero(~on_surface)
    kept = _check_and_rank(g, inside, cloud, depth_m, intrinsics, options, gripper, sensor)
    if len(elsewhere) and len(kept) < min(MIN_AUTO_GRASPS, options.max_grasps):
        # workspace="auto" must never leave the robot without an answer: the rest of the view follows.
        extra = _check_and_rank(g, elsewhere, cloud, depth_m, intrinsics, options, gripper, sensor)
        if len(extra):
            merged = Grasps.concatenate([kept, extra])
            priority = merged[np.arange(len(merged))]
            priority.scores = np.arange(len(merged), 0, -1, dtype=np.float64)  # kept first, each part by score
            merged = merged[np.sort(grasp_nms(priority, options.nms_distance, options.nms_angle_deg))]
            n_kept = len(kept)
            kept = merged[: options.max_grasps]
            if warnings is not None:
                warnings.append(
                    f"workspace auto: {n_kept} grasp(s) on things standing on the support surface within its "
                    f"extent (things touching the image border do not count); {len(kept) - n_kept} grasp(s) "
                    "from the rest of the view follow them"
                )
    return kept


def _prefilter(
    candidates: Grasps, source_intrinsics: CameraIntrinsics, options: DetectOptions, width_margin: float
) -> np.ndarray:
    """Indices of the candidates that pass the finite, width, score, ROI and mask filters, in order.

    One index for all of them, so the candidates are copied once; each filter sees only the rows that
    passed the ones before (a non-finite translation is never projected).
    """
    t = candidates.translations
    index = np.flatnonzero(np.isfinite(t).all(1) & np.isfinite(candidates.scores) & (t[:, 2] > 0))
    index = index[candidates.widths[index] - width_margin <= options.max_width + WIDTH_SLACK]
    if options.min_score > 0:
        index = index[candidates.scores[index] >= options.min_score]
    masks = (options.workspace_mask, options.object_mask)
    if len(index) and (options.roi is not None or any(mask is not None for mask in masks)):
        k = source_intrinsics
        uv = project_points(t[index], k.fx, k.fy, k.cx, k.cy)
        keep = np.ones(len(index), dtype=bool)
        if options.roi is not None:
            u0, v0, u1, v1 = options.roi
            keep &= (uv[:, 0] >= u0) & (uv[:, 0] <= u1) & (uv[:, 1] >= v0) & (uv[:, 1] <= v1)
        for mask in masks:
            if mask is not None:
                keep &= _pixel_mask_keep(uv, mask)
        index = index[keep]
    return index


class _ObservedCloud:
    """The frame's observed cloud, back-projected on first use and shared by both checked parts."""

    def __init__(self, depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> None:
        self._depth_m = depth_m
        self._intrinsics = intrinsics
        self._points: np.ndarray | None = None

    def points(self) -> np.ndarray:
        """(P, 3) :func:`observed_cloud` of the frame."""
        if self._points is None:
            self._points = observed_cloud(self._depth_m, self._intrinsics)
        return self._points


def _check_and_rank(
    g: Grasps,
    index: np.ndarray,
    cloud: _ObservedCloud,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    options: DetectOptions,
    gripper: GripperGeometry,
    sensor: SensorDepth | None = None,
) -> Grasps:
    """Collision/empty check of the best of ``g[index]``, optional geometric ranking, NMS and top-k."""
    # The collision check is post-processing's costliest step: check only the best candidates, enough to
    # fill max_grasps several times over after NMS.
    limit = max(CANDIDATES_PER_RESULT * options.max_grasps, MIN_CANDIDATES)
    if len(index) > limit:
        index = index[np.argsort(-g.scores[index], kind="stable")[:limit]]
    g = g[index]
    if len(g) and options.collision_check and options.rank == "model":
        # NMS ranks by the network's scores, which the check leaves alone: the two run as one pass.
        g = g[collision_checked_nms(cloud.points(), g, gripper, options.nms_distance, options.nms_angle_deg)]
    else:
        if len(g) and options.collision_check:
            result = grasp_collisions(
                cloud.points(),
                g,
                gripper,
                empty_threshold=EMPTY_THRESHOLD,
                voxel_size=COLLISION_VOXEL,
                collision_tolerance=COLLISION_TOLERANCE,
            )
            g = g[result.valid]
        if len(g) and options.rank == "geometry":
            g.scores = combine_scores(g.scores, contact_scores(g, depth_m, intrinsics, gripper)).astype(g.scores.dtype)
        g = g[grasp_nms(g, options.nms_distance, options.nms_angle_deg)]
    if len(g) and options.collision_check and sensor is not None:
        return recheck_leading(sensor, g, options.max_grasps, gripper)
    return g[: options.max_grasps]


def split_workspace(
    grasps: Grasps,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    options: DetectOptions,
    warnings: list[str] | None = None,
) -> tuple[Grasps, Grasps]:
    """The metric workspace filters: ``options.workspace_box`` and ``options.workspace == "auto"``.

    Args:
        grasps: candidates in the camera frame.
        depth_m: (h, w) metric depth of the observed cloud.
        intrinsics: intrinsics of ``depth_m``.
        options: request options (``extrinsics`` give the base frame of the box and the up direction).
        warnings: a note is appended when ``auto`` finds no support plane (then every grasp is kept).

    Returns:
        (inside, elsewhere): the grasps that pass, and those that pass the box but not ``auto`` (empty
        unless ``auto`` found a support plane). The box is a hard limit; ``auto`` is a heuristic, so its
        rejects are what the caller falls back on (:data:`model.workspace.MIN_AUTO_GRASPS`).
    """
    g, on_surface = _workspace_split(grasps, depth_m, intrinsics, options, warnings)
    if on_surface is None:
        return g, g[np.zeros(len(g), dtype=bool)]
    return g[on_surface], g[~on_surface]


def _workspace_split(
    grasps: Grasps,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    options: DetectOptions,
    warnings: list[str] | None,
) -> tuple[Grasps, np.ndarray | None]:
    """:func:`split_workspace` as (the grasps inside the box, ``auto``'s keep mask over them or None)."""
    g = grasps
    if len(g) and options.workspace_box is not None:
        to_box = options.extrinsics if options.workspace_box_frame == "base" else None
        g = g[box_keep(g, options.workspace_box, to_box)]
    if len(g) and options.workspace == "auto":
        workspace = auto_workspace(depth_m, intrinsics, up=base_up_in_camera(options.extrinsics))
        if workspace is None:
            if warnings is not None:
                warnings.append("workspace auto: no dominant support plane found; no grasp was dropped")
        else:
            return g, workspace.keep(g)
    return g, None


def apply_workspace(
    grasps: Grasps,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    options: DetectOptions,
    warnings: list[str] | None = None,
) -> Grasps:
    """:func:`split_workspace`, keeping every candidate when ``auto`` would leave fewer than
    :data:`model.workspace.MIN_AUTO_GRASPS` of them (with a warning). Used before a caller's own checks
    (the analytic baseline); :func:`postprocess` instead appends the rest after its checked survivors.
    """
    inside, elsewhere = split_workspace(grasps, depth_m, intrinsics, options, warnings)
    if len(elsewhere) and len(inside) < MIN_AUTO_GRASPS:
        if warnings is not None:
            warnings.append(
                f"workspace auto: {len(inside)} candidate(s) on things standing on the support surface within "
                "its extent (things touching the image border do not count); no candidate was dropped"
            )
        return Grasps.concatenate([inside, elsewhere])
    return inside


def check_source_mask_shapes(options: DetectOptions, source_size: tuple[int, int]) -> None:
    """Masks must match the caller's image size; raises ``InputError`` naming the mask."""
    for name in ("workspace_mask", "object_mask"):
        mask = getattr(options, name)
        if mask is not None and mask.shape != source_size:
            raise InputError(f"options.{name}", f"shape {mask.shape} != image shape {source_size}")
