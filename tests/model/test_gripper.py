"""Box-gripper collision / empty checks against point clouds (model/gripper.py)."""

from __future__ import annotations

import numpy as np
import pytest
from e3grasp_client.grasps import Grasps

from model.gripper import (
    GRASPNET_EVAL_GRIPPER,
    GripperGeometry,
    grasp_collisions,
    voxel_downsample,
)
from training.eval.primitives import box_surface, table_block

BOX = (0.04, 0.06, 0.10)  # standing on the table (z = 0), top face at z = 0.10
# Top-down gripper: approach -z, closing along world x (across the 0.04 m side), z_g = x_g × y_g.
TOP_DOWN = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def _scene(with_table: bool = True) -> np.ndarray:
    points, _ = box_surface(BOX, spacing=0.002)
    points = points + [0.0, 0.0, BOX[2] / 2]
    if with_table:
        points = np.concatenate([points, table_block()])
    return points


def _top_grasps(widths: list[float], depths: list[float], z: float = 0.10) -> Grasps:
    n = len(widths)
    return Grasps(np.ones(n), widths, np.tile([0.0, 0.0, z], (n, 1)), np.tile(TOP_DOWN, (n, 1, 1)), depths=depths)


def _reference(points: np.ndarray, grasps: Grasps, geometry: GripperGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Dense, crop-free transcription of the region table in the module docstring."""
    local = (
        np.einsum("pk,nkj->npj", points, grasps.rotations)
        - np.einsum("nk,nkj->nj", grasps.translations, grasps.rotations)[:, None]
    )
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    w = grasps.widths[:, None] / 2
    d = grasps.depths[:, None]
    fw, h = geometry.finger_width, geometry.height / 2
    slab = np.abs(z) < h
    left = slab & (x > -geometry.palm_depth) & (x < d) & (y > -w - fw) & (y < -w)
    right = slab & (x > -geometry.palm_depth) & (x < d) & (y < w + fw) & (y > w)
    tail = -geometry.palm_depth - geometry.palm_thickness - geometry.approach_distance
    back = slab & (x > tail) & (x < -geometry.palm_depth) & (np.abs(y) < w + fw)
    inner = slab & (x > -geometry.palm_depth) & (x < d) & (np.abs(y) <= w)
    return (left | right | back).sum(axis=1), inner.sum(axis=1)


def test_grasp_around_box_is_free_and_not_empty() -> None:
    result = grasp_collisions(_scene(), _top_grasps([0.06], [0.03]), GRASPNET_EVAL_GRIPPER)
    assert not result.colliding[0]
    assert not result.empty[0]
    assert result.points_between[0] > 100
    assert result.valid[0]


def test_grasp_through_box_collides() -> None:
    # Jaws narrower than the 4 cm box: the fingers sit inside it.
    result = grasp_collisions(_scene(), _top_grasps([0.035, 0.039], [0.03, 0.03]), GRASPNET_EVAL_GRIPPER)
    assert result.colliding.all()


def test_grasp_in_free_space_is_empty() -> None:
    grasps = Grasps([1.0], [0.06], [[0.3, 0.3, 0.3]], [TOP_DOWN], depths=[0.03])
    result = grasp_collisions(_scene(), grasps, GRASPNET_EVAL_GRIPPER)
    assert result.empty[0] and not result.colliding[0]
    assert result.points_between[0] == 0


def test_fingertips_into_table_collide() -> None:
    # Fingertips 5 mm above the table are fine, 5 mm into the table block collide (eval-anchors §9).
    result = grasp_collisions(_scene(), _top_grasps([0.06, 0.06], [0.095, 0.105]), GRASPNET_EVAL_GRIPPER)
    assert result.colliding.tolist() == [False, True]
    without_table = grasp_collisions(_scene(with_table=False), _top_grasps([0.06], [0.105]), GRASPNET_EVAL_GRIPPER)
    assert not without_table.colliding[0]


def test_grasp_point_above_top_face() -> None:
    # 1 cm above the top with depth 3 cm still closes on the box; 2.5 cm above with depth 2 cm is empty.
    near = grasp_collisions(_scene(), _top_grasps([0.06], [0.03], z=0.11), GRASPNET_EVAL_GRIPPER)
    far = grasp_collisions(_scene(), _top_grasps([0.06], [0.02], z=0.125), GRASPNET_EVAL_GRIPPER)
    assert not near.empty[0]
    assert far.empty[0]


def test_approach_corridor_only_in_default_geometry() -> None:
    # One obstacle point 5 cm behind the grasp point (behind the palm), between the fingers' planes.
    obstacle = np.array([[0.0, 0.0, 0.15]])
    grasps = _top_grasps([0.06], [0.03])
    assert grasp_collisions(obstacle, grasps).colliding[0]
    assert not grasp_collisions(obstacle, grasps, GRASPNET_EVAL_GRIPPER).colliding[0]


def test_collision_tolerance_absorbs_outliers() -> None:
    outliers = np.array([[0.035, 0.0, 0.09], [0.035, 0.001, 0.09]])  # inside the +x finger
    grasps = _top_grasps([0.06], [0.03])
    assert grasp_collisions(outliers, grasps).points_colliding[0] == 2
    assert grasp_collisions(outliers, grasps, collision_tolerance=1).colliding[0]
    assert not grasp_collisions(outliers, grasps, collision_tolerance=2).colliding[0]


@pytest.mark.parametrize("geometry", [GripperGeometry(), GRASPNET_EVAL_GRIPPER])
def test_matches_dense_reference_on_random_grasps(geometry: GripperGeometry) -> None:
    rng = np.random.default_rng(0)
    points = _scene()[::7]
    n = 200
    q = rng.normal(size=(n, 4))
    grasps = Grasps.from_quaternions(
        np.ones(n),
        rng.uniform(0.0, 0.1, n),
        rng.uniform([-0.06, -0.06, 0.0], [0.06, 0.06, 0.14], (n, 3)),
        q,
        depths=rng.uniform(0.0, 0.05, n),
    )
    result = grasp_collisions(points, grasps, geometry)
    colliding, between = _reference(points, grasps, geometry)
    np.testing.assert_array_equal(result.points_colliding, colliding)
    np.testing.assert_array_equal(result.points_between, between)
    assert 0 < result.colliding.sum() < n  # the random set exercises both verdicts


def test_voxel_downsample_averages_per_voxel() -> None:
    points = np.array([[0.001, 0.001, 0.001], [0.003, 0.003, 0.003], [0.5, 0.5, 0.5]])
    down = voxel_downsample(points, 0.008)
    assert len(down) == 2
    assert np.allclose(sorted(down[:, 0]), [0.002, 0.5])
    result = grasp_collisions(_scene(), _top_grasps([0.06], [0.03]), GRASPNET_EVAL_GRIPPER, voxel_size=0.008)
    assert 10 <= result.points_between[0] < 200


def test_empty_inputs() -> None:
    result = grasp_collisions(_scene(), Grasps.empty())
    assert result.colliding.shape == (0,) and result.empty.shape == (0,)
    nothing = grasp_collisions(np.zeros((0, 3)), _top_grasps([0.06], [0.03]))
    assert nothing.empty.tolist() == [True] and nothing.colliding.tolist() == [False]


def test_bad_inputs_name_the_field() -> None:
    with pytest.raises(ValueError, match="points"):
        grasp_collisions(np.zeros((5, 2)), _top_grasps([0.06], [0.03]))
    with pytest.raises(ValueError, match="grasps.widths"):
        grasp_collisions(_scene(), _top_grasps([-0.01], [0.03]))
    with pytest.raises(ValueError, match="grasps.depths"):
        grasp_collisions(_scene(), _top_grasps([0.05], [float("nan")]))
    with pytest.raises(ValueError, match="finger_width"):
        GripperGeometry(finger_width=0.0)
