"""Grasp NMS and the post-processing filters on crafted grasps."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry import angles_to_rotation, depth_to_points
from model.postprocess import grasp_nms, observed_cloud, postprocess
from model.types import CameraIntrinsics, DetectOptions, Grasps


def _grasps(positions, angles, scores, widths=0.05) -> Grasps:
    a = np.asarray(angles, dtype=float)
    rot = angles_to_rotation(a[:, 0], a[:, 1], a[:, 2])
    return Grasps(scores, np.broadcast_to(widths, len(scores)), positions, rot)


def test_nms_keeps_best_of_near_duplicates_and_distinct_grasps() -> None:
    g = _grasps(
        positions=[[0, 0, 0.5], [0.01, 0, 0.5], [0.2, 0, 0.5], [0, 0, 0.5]],
        angles=[[0.2, 0, 0], [0.25, 0.1, 0], [0.2, 0, 0], [0.2 + np.pi / 2, 0, 0]],
        scores=[0.9, 0.95, 0.5, 0.7],
    )
    keep = grasp_nms(g, distance=0.03, angle_deg=30)
    # 1 suppresses 0 (1 cm, ~10 deg apart); 2 is far away; 3 is rotated 90 deg -> kept.
    assert keep.tolist() == [1, 3, 2]


def test_nms_treats_finger_flip_as_duplicate() -> None:
    base = _grasps([[0, 0, 0.5]], [[0.4, 0.2, -0.1]], [0.8])
    flipped = Grasps([0.6], [0.05], [[0.005, 0, 0.5]], base.rotations * np.array([1.0, -1.0, -1.0]))
    keep = grasp_nms(Grasps.concatenate([base, flipped]), distance=0.03, angle_deg=30)
    assert keep.tolist() == [0]


def box_scene(h: int = 120, w: int = 160, k: CameraIntrinsics | None = None) -> tuple[np.ndarray, CameraIntrinsics]:
    """A depth image of a table at 0.6 m with a 4 cm wide box (top at 0.52 m) in the middle."""
    k = k or CameraIntrinsics(150.0, 150.0, (w - 1) / 2, (h - 1) / 2)
    depth = np.full((h, w), 0.6, np.float32)
    u = (np.arange(w) - k.cx) / k.fx
    v = (np.arange(h) - k.cy) / k.fy
    in_box = (np.abs(u[None, :] * 0.52) < 0.02) & (np.abs(v[:, None] * 0.52) < 0.02)
    depth[in_box] = 0.52
    return depth, k


def test_collision_and_empty_filters() -> None:
    # workspace="none": the in-the-air grasp is what the empty check (not the support surface) must drop.
    depth, k = box_scene()
    # Top-down grasps (approach +z): t is 1 cm below the box top, at the box centre.
    ok = _grasps([[0, 0, 0.53]], [[0.0, 0, 0]], [0.9], widths=0.07)  # opens wider than the box
    through = _grasps([[0, 0, 0.53]], [[0.0, 0, 0]], [0.8], widths=0.02)  # fingers inside the box
    empty = _grasps([[0.1, 0.1, 0.40]], [[0.0, 0, 0]], [0.7], widths=0.07)  # in the air
    cands = Grasps.concatenate([ok, through, empty])
    kept = postprocess(cands, depth, k, k, DetectOptions(workspace="none"))
    assert kept.scores.tolist() == [0.9]
    unchecked = postprocess(cands, depth, k, k, DetectOptions(collision_check=False, workspace="none"))
    # Without the check the empty grasp survives (the colliding one is an NMS duplicate of the first).
    assert unchecked.scores.tolist() == [0.9, 0.7]


def test_width_range_min_score_roi_and_top_k() -> None:
    depth, k = box_scene()
    g = _grasps(
        [[0, 0, 0.5], [0.05, 0, 0.5], [-0.05, 0, 0.5], [0, 0.05, 0.5]],
        [[0, 0, 0]] * 4,
        [0.9, 0.8, 0.3, 0.6],
        widths=np.array([0.05, 0.2, 0.05, 0.09]),
    )
    plain = DetectOptions(collision_check=False, workspace="none")  # only the filters under test
    kept = postprocess(g, depth, k, k, plain.with_updates(max_width=0.08, min_score=0.5))
    # 0.2 m needs more than the stroke -> dropped; 0.09 is within slack -> clipped to 0.08; 0.3 < min score.
    assert kept.scores.tolist() == [0.9, 0.6]
    assert kept.widths.max() <= 0.08
    roi = plain.with_updates(max_width=0.3, roi=(88, 0, 160, 120))  # x = 0.05 m projects to u = 94.5
    assert postprocess(g, depth, k, k, roi).scores.tolist() == [0.8]
    assert len(postprocess(g, depth, k, k, plain.with_updates(max_grasps=2, max_width=0.3))) == 2


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_observed_cloud_equals_the_masked_point_map(stride: int) -> None:
    rng = np.random.default_rng(stride)
    for _ in range(10):
        h, w = (int(v) for v in rng.integers(16, 300, 2))
        depth = (rng.uniform(0.2, 2.0, (h, w)) * (rng.random((h, w)) > 0.3)).astype(np.float32)
        k = CameraIntrinsics(*rng.uniform(100, 900, 2), *rng.uniform(-50, 400, 2))
        d = depth[::stride, ::stride]
        ks = CameraIntrinsics(k.fx / stride, k.fy / stride, k.cx / stride, k.cy / stride)
        expected = depth_to_points(d, ks.fx, ks.fy, ks.cx, ks.cy)[d > 0]
        assert np.array_equal(observed_cloud(depth, k, stride), expected)  # bit-identical, same order
