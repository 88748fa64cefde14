"""GraspNet-1Billion AP for one view: NMS, top-k, collision / empty checks, force closure, Precision@k.

The recipe of graspnetAPI 1.2.11's ``eval_scene`` / ``eval_grasp`` (read for facts only; constants and
steps in ../shared/research/eval-anchors.md §1, §8), on our object models (surface points + normals):

1. widths clipped to [0, 0.10];
2. grasp NMS 3 cm / 30° over the view (ours is flip-aware: a grasp and its two-finger twin are one
   grasp; graspnetAPI's grasp_nms keeps both);
3. each grasp assigned to the object owning the nearest 8 mm-voxelised model point (no distance limit);
4. per object the best 10, then all with a score ≥ the 50th best of those pooled;
5. box-gripper collision and empty checks against all objects' 8 mm points + the table block, cropped
   to the target object's bounding box grown by 5 cm; failures get quality −1;
6. force closure on the target object's dense surface (quality = smallest μ of the grid, or −1);
7. all evaluated grasps ranked by predicted score: Precision@k(μ) = #{top min(k, N): 0 < q ≤ μ} / k.

Ties in score are broken by the grasps' pose, not by their input order, so the result does not
depend on the order in which the grasps arrive.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from e3grasp_client.grasps import Grasps

from model.gripper import GRASPNET_EVAL_GRIPPER, GripperGeometry, grasp_collisions, voxel_downsample
from training.eval.force_closure import MU_GRID, force_closure_quality

__all__ = [
    "EvalConfig",
    "SceneObject",
    "ViewResult",
    "contact_radius_for",
    "evaluate_view",
    "grasp_nms",
    "select_top_grasps",
]


@dataclass(frozen=True)
class EvalConfig:
    """Constants of the GraspNet AP recipe (graspnetAPI defaults).

    Attributes:
        top_k: Precision@k is computed for k = 1 … top_k.
        max_per_object: at most this many grasps per object are evaluated.
        max_width: predicted widths are clipped into [0, max_width] (m).
        nms_translation: NMS translation threshold (m), strict <.
        nms_rotation_deg: NMS rotation threshold (degrees), strict <.
        nms_flip_aware: treat a grasp and its 180°-about-approach twin as the same grasp in NMS.
        mu_grid: friction coefficients (graspnetAPI's code: 0.2 … 1.2).
        model_voxel: voxel size (m) of the model points used for assignment, collision and emptiness.
        crop_margin: the collision scene is cropped to the object's box grown by this (m).
        empty_threshold: fewer points than this between the fingers is an empty grasp.
        contact_radius: force-closure contact tube radius (m), see ``find_contacts``.
        gripper: gripper box model for the collision check.
    """

    top_k: int = 50
    max_per_object: int = 10
    max_width: float = 0.10
    nms_translation: float = 0.03
    nms_rotation_deg: float = 30.0
    nms_flip_aware: bool = True
    mu_grid: tuple[float, ...] = MU_GRID
    model_voxel: float = 0.008
    crop_margin: float = 0.05
    empty_threshold: int = 10
    contact_radius: float = 0.0015
    gripper: GripperGeometry = GRASPNET_EVAL_GRIPPER


@dataclass
class SceneObject:
    """One object of a view, posed in the camera frame.

    Attributes:
        object_id: the dataset's object id.
        points: (P, 3) dense surface points in the camera frame (force closure).
        normals: (P, 3) outward unit normals in the camera frame.
        voxel_points: (V, 3) the same surface voxelised at ``EvalConfig.model_voxel`` (assignment,
            collision, emptiness); computed from ``points`` when not given.
        contact_radius: force-closure contact radius for this model (m); ``EvalConfig.contact_radius``
            when None. Sparse models need a larger one (see :func:`contact_radius_for`).
    """

    object_id: int
    points: np.ndarray
    normals: np.ndarray
    voxel_points: np.ndarray | None = None
    contact_radius: float | None = None

    @classmethod
    def from_model(
        cls,
        object_id: int,
        model_points: np.ndarray,
        model_normals: np.ndarray,
        pose: np.ndarray,
        voxel_size: float = 0.008,
    ) -> SceneObject:
        """Pose an object model (object frame) into the camera with a 4×4 object → camera ``pose``.

        As graspnetAPI, the model is voxelised in its own frame, then posed.
        """
        t = np.asarray(pose, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise ValueError(f"object {object_id}: pose must be a finite 4x4 matrix")
        pts = np.asarray(model_points, dtype=np.float64)
        voxel = voxel_downsample(pts, voxel_size)
        return cls(
            object_id=int(object_id),
            points=pts @ t[:3, :3].T + t[:3, 3],
            normals=np.asarray(model_normals, dtype=np.float64) @ t[:3, :3].T,
            voxel_points=voxel @ t[:3, :3].T + t[:3, 3],
        )


@dataclass
class ViewResult:
    """Scores of one view.

    Attributes:
        precision: (top_k, len(mu_grid)) Precision@k for k = 1 … top_k (rows) and each μ (columns).
        grasps: the evaluated grasps (after clipping, NMS and top-k), ranked by predicted score.
        object_ids: (M,) the object each evaluated grasp was assigned to.
        qualities: (M,) force-closure quality (smallest μ), −1 for failures.
        colliding: (M,) bool collision verdicts.
        empty: (M,) bool empty-grasp verdicts.
        counts: number of grasps after each stage (``input``, ``after_nms``, ``evaluated``, ...).
    """

    precision: np.ndarray
    grasps: Grasps
    object_ids: np.ndarray
    qualities: np.ndarray
    colliding: np.ndarray
    empty: np.ndarray
    counts: dict[str, int] = field(default_factory=dict)


def contact_radius_for(
    points: np.ndarray, minimum: float = 0.0015, expected_points: float = 6.0, sample: int = 2000
) -> float:
    """A contact radius that a jaw line does not slip through between the model's points.

    The surface density ρ (points per m²) is estimated from neighbour counts within 4 mm of up to
    ``sample`` points; the radius is then max(minimum, √(expected_points / (π ρ))), so a disc of that
    radius holds ``expected_points`` points on average (a randomly sampled surface leaves it empty with
    probability e^−6 ≈ 0.25 %). The 1.5 mm minimum matches dex-net's surface threshold (r·√2/2 for its
    2 mm SDF cells): a wider tube picks contacts on edges the jaw line passes by.
    """
    from scipy.spatial import cKDTree  # training extra

    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return minimum
    rng = np.random.default_rng(0)
    subset = pts[rng.choice(len(pts), size=min(sample, len(pts)), replace=False)]
    probe = 0.004
    counts = np.asarray([len(n) for n in cKDTree(pts).query_ball_point(subset, probe)], dtype=np.float64)
    # Each count includes the point itself; the median is robust to edges and thin parts.
    density = max(float(np.median(counts)) - 1.0, 0.5) / (math.pi * probe**2)
    return max(minimum, math.sqrt(expected_points / (math.pi * density)))


def _canonical_order(grasps: Grasps) -> np.ndarray:
    """Indices sorting by descending score, ties broken by the pose (input order plays no part)."""
    rows = grasps.as_graspnet_array()
    keys = [rows[:, k] for k in range(rows.shape[1] - 1, 0, -1)] + [-rows[:, 0]]
    return np.lexsort(keys)


def grasp_nms(
    grasps: Grasps, translation_thresh: float = 0.03, rotation_thresh_deg: float = 30.0, flip_aware: bool = True
) -> np.ndarray:
    """Greedy grasp NMS: indices of the survivors, best first.

    A later grasp is suppressed when it is within ``translation_thresh`` (strict) *and* its rotation
    differs by less than ``rotation_thresh_deg`` (geodesic angle, strict) from a kept one; with
    ``flip_aware`` the angle to the kept grasp's finger-swapped twin counts as well.
    """
    order = _canonical_order(grasps)
    t = grasps.translations[order]
    r = grasps.rotations[order]
    cos_thresh = math.cos(math.radians(rotation_thresh_deg))
    # Geodesic angle θ < thr  ⇔  trace(R1 R2ᵀ) > 1 + 2 cos(thr).
    trace_thresh = 1.0 + 2.0 * cos_thresh
    flip = np.array([1.0, -1.0, -1.0])
    alive = np.ones(len(order), dtype=bool)
    keep: list[int] = []
    for i in range(len(order)):
        if not alive[i]:
            continue
        keep.append(i)
        rest = np.flatnonzero(alive[i + 1 :]) + i + 1
        if len(rest) == 0:
            break
        close = np.linalg.norm(t[rest] - t[i], axis=1) < translation_thresh
        candidates = rest[close]
        trace = np.einsum("njk,jk->n", r[candidates], r[i])
        similar = trace > trace_thresh
        if flip_aware:
            similar |= np.einsum("njk,jk->n", r[candidates], r[i] * flip) > trace_thresh
        alive[candidates[similar]] = False
    return order[np.asarray(keep, dtype=np.int64)]


def select_top_grasps(
    scores: np.ndarray, object_index: np.ndarray, top_k: int = 50, max_per_object: int = 10
) -> np.ndarray:
    """graspnetAPI's selection: per object the best ``max_per_object``, then score ≥ the top_k-th best.

    Args:
        scores: (N,) predicted scores, already in canonical (score-descending) order.
        object_index: (N,) object each grasp is assigned to.

    Returns:
        Indices (into ``scores``) of the selected grasps, in the input order.
    """
    pooled: list[np.ndarray] = []
    for obj in np.unique(object_index):
        members = np.flatnonzero(object_index == obj)
        # Stable: members are already ranked, so ties keep the canonical order.
        ranked = members[np.argsort(-scores[members], kind="stable")]
        pooled.append(ranked[:max_per_object])
    if not pooled:
        return np.zeros(0, dtype=np.int64)
    chosen = np.sort(np.concatenate(pooled))
    pooled_scores = np.sort(scores[chosen])[::-1]
    threshold = pooled_scores[min(top_k, len(pooled_scores)) - 1]
    return chosen[scores[chosen] >= threshold]


def precision_at_k(qualities_ranked: np.ndarray, mu_grid: Sequence[float], top_k: int) -> np.ndarray:
    """(top_k, len(mu_grid)) Precision@k from qualities ranked by predicted score; denominator k."""
    out = np.zeros((top_k, len(mu_grid)))
    q = np.asarray(qualities_ranked, dtype=np.float64)[:top_k]
    if len(q) == 0:
        return out
    ks = np.arange(1, top_k + 1)
    for j, mu in enumerate(mu_grid):
        success = np.cumsum((q > 0) & (q <= mu + 1e-9))
        hits = np.concatenate([success, np.full(top_k - len(q), success[-1])])
        out[:, j] = hits / ks
    return out


def _nearest_object(
    translations: np.ndarray, voxel_points: np.ndarray, owner: np.ndarray, chunk: int = 256
) -> np.ndarray:
    result = np.zeros(len(translations), dtype=np.int64)
    for start in range(0, len(translations), chunk):
        part = translations[start : start + chunk]
        d2 = ((part[:, None, :] - voxel_points[None, :, :]) ** 2).sum(axis=-1)
        result[start : start + chunk] = owner[np.argmin(d2, axis=1)]
    return result


def _validated_grasps(grasps: Grasps) -> None:
    if not isinstance(grasps, Grasps):
        raise TypeError(f"grasps must be e3grasp_client.grasps.Grasps, got {type(grasps).__name__}")
    for name in ("scores", "widths", "depths", "translations", "rotations"):
        if not np.all(np.isfinite(getattr(grasps, name))):
            raise ValueError(f"grasps.{name} must be finite")


def evaluate_view(
    grasps: Grasps,
    objects: Sequence[SceneObject],
    table_points: np.ndarray | None,
    config: EvalConfig = EvalConfig(),
) -> ViewResult:
    """Score one view's predicted grasps with the GraspNet AP recipe.

    Args:
        grasps: predictions in the camera frame (any order; ``object_ids`` are ignored).
        objects: the view's objects, posed in the camera frame.
        table_points: (T, 3) table block in the camera frame, or None (no table).
        config: recipe constants.

    Returns:
        A :class:`ViewResult`; ``precision`` is all zero when nothing survives.
    """
    _validated_grasps(grasps)
    mu_grid = tuple(config.mu_grid)
    empty_result = ViewResult(
        precision=np.zeros((config.top_k, len(mu_grid))),
        grasps=Grasps.empty(grasps.frame_id),
        object_ids=np.zeros(0, dtype=np.int64),
        qualities=np.zeros(0),
        colliding=np.zeros(0, dtype=bool),
        empty=np.zeros(0, dtype=bool),
        counts={"input": len(grasps), "after_nms": 0, "evaluated": 0},
    )
    if len(grasps) == 0 or not objects:
        return empty_result

    clipped = grasps[np.arange(len(grasps))]
    clipped.widths = np.clip(clipped.widths, 0.0, config.max_width)
    survivors = clipped[grasp_nms(clipped, config.nms_translation, config.nms_rotation_deg, config.nms_flip_aware)]

    voxel_sets = [
        o.voxel_points if o.voxel_points is not None else voxel_downsample(o.points, config.model_voxel)
        for o in objects
    ]
    owner = np.concatenate([np.full(len(v), k) for k, v in enumerate(voxel_sets)])
    all_voxels = np.concatenate(voxel_sets)
    assigned = _nearest_object(survivors.translations, all_voxels, owner)
    chosen = select_top_grasps(survivors.scores, assigned, config.top_k, config.max_per_object)
    selected, selected_obj = survivors[chosen], assigned[chosen]

    scene_points = all_voxels if table_points is None else np.concatenate([all_voxels, table_points])
    qualities = np.full(len(selected), -1.0)
    colliding = np.zeros(len(selected), dtype=bool)
    empty = np.zeros(len(selected), dtype=bool)
    for k in np.unique(selected_obj):
        members = np.flatnonzero(selected_obj == k)
        lo = voxel_sets[k].min(axis=0) - config.crop_margin
        hi = voxel_sets[k].max(axis=0) + config.crop_margin
        crop = scene_points[np.all((scene_points > lo) & (scene_points < hi), axis=1)]
        check = grasp_collisions(crop, selected[members], config.gripper, config.empty_threshold)
        colliding[members] = check.colliding
        empty[members] = check.empty
        ok = members[check.valid]
        if len(ok):
            radius = objects[k].contact_radius or config.contact_radius
            qualities[ok] = force_closure_quality(objects[k].points, objects[k].normals, selected[ok], mu_grid, radius)

    # ``selected`` is still in canonical (score-descending, tie-broken) order: that is the ranking.
    return ViewResult(
        precision=precision_at_k(qualities, mu_grid, config.top_k),
        grasps=selected,
        object_ids=np.array([objects[k].object_id for k in selected_obj], dtype=np.int64),
        qualities=qualities,
        colliding=colliding,
        empty=empty,
        counts={"input": len(grasps), "after_nms": len(survivors), "evaluated": len(selected)},
    )
