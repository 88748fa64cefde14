"""The DESIGN §6.1 judge on an analytic scene: a table, a box (the object), a thin plate, a distractor."""

from __future__ import annotations

import numpy as np
import pytest
from e3grasp_client.grasps import Grasps

from benchmarks.real_judge import JudgeConfig, build_scene, judge_grasps, mask_from_object_points
from model.geometry import depth_to_points
from model.types import CameraIntrinsics
from tests.box_scene import look_down_pose, render_boxes, world_to_camera

K = CameraIntrinsics(300.0, 300.0, 159.5, 119.5)
SIZE = (320, 240)
POSE = look_down_pose(0.6, tilt_deg=10.0)
TABLE = (-0.3, -0.3, -0.05, 0.3, 0.3, 0.0)
OBJECT = (-0.03, -0.03, 0.0, 0.03, 0.03, 0.06)
PLATE = (0.10, -0.02, 0.0, 0.14, 0.02, 0.008)  # 8 mm thin: within 1 cm of the table
DISTRACTOR = (-0.15, -0.03, 0.0, -0.09, 0.03, 0.05)


@pytest.fixture(scope="module")
def scene_parts() -> tuple[np.ndarray, np.ndarray]:
    return render_boxes([TABLE, OBJECT, PLATE, DISTRACTOR], POSE, K, SIZE)


def top_down(x: float, y: float, z: float, width: float, depth: float) -> Grasps:
    """A grasp approaching along world −z at world (x, y, z), closing along world x, in the camera frame."""
    world = np.stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], axis=1)  # columns: x, y, z axes
    rotation = POSE[:3, :3].T @ world
    t = world_to_camera(np.array([[x, y, z]]), POSE)
    return Grasps([1.0], [width], t, rotation[None], depths=[depth])


def grasps_for_every_verdict() -> tuple[Grasps, list[str]]:
    cases = [
        (top_down(0.0, 0.0, 0.05, 0.08, 0.02), "good"),  # jaws straddle the 6 cm box, 1 cm below its top
        (top_down(0.0, 0.0, 0.05, 0.04, 0.02), "collision"),  # 4 cm jaws land on the 6 cm box's top
        (top_down(0.0, 0.0, 0.30, 0.08, 0.02), "empty"),  # 24 cm above the box: nothing between the jaws
        (top_down(0.12, 0.0, 0.012, 0.05, 0.01), "table"),  # pinching an 8 mm plate just above the table
        (top_down(-0.12, 0.0, 0.04, 0.08, 0.02), "off_object"),  # the distractor is not in the object mask
    ]
    return Grasps.concatenate([g for g, _ in cases]), [v for _, v in cases]


def test_every_verdict_fires_with_an_object_mask(scene_parts: tuple[np.ndarray, np.ndarray]) -> None:
    depth, ids = scene_parts
    scene = build_scene(depth, K, object_mask=(ids == 1))
    assert scene.plane is not None and scene.object_source == "object_mask"
    grasps, expected = grasps_for_every_verdict()
    assert judge_grasps(scene, grasps) == expected


def test_the_dominant_plane_is_the_table(scene_parts: tuple[np.ndarray, np.ndarray]) -> None:
    depth, _ = scene_parts
    plane = build_scene(depth, K).plane
    assert plane is not None
    up_in_camera = POSE[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert float(plane.normal @ up_in_camera) > 0.999
    assert plane.offset == pytest.approx(0.6, abs=1e-3)  # the camera is 0.6 m above the table


def test_fallback_objects_stand_on_the_plane_inside_the_workspace(scene_parts: tuple[np.ndarray, np.ndarray]) -> None:
    depth, ids = scene_parts
    grasps, _ = grasps_for_every_verdict()
    # Without an object mask the distractor stands > 1.5 cm on the table inside its hull: an object.
    fallback = build_scene(depth, K)
    assert fallback.object_source == "above_plane"
    assert judge_grasps(fallback, grasps)[4] == "good"
    # A workspace mask that leaves the distractor out makes it off-object again.
    workspace = ids != 3
    assert judge_grasps(build_scene(depth, K, workspace_mask=workspace), grasps)[4] == "off_object"


def test_voxelised_judging_keeps_the_verdicts(scene_parts: tuple[np.ndarray, np.ndarray]) -> None:
    depth, ids = scene_parts
    config = JudgeConfig(voxel_size=0.004)
    grasps, expected = grasps_for_every_verdict()
    assert judge_grasps(build_scene(depth, K, ids == 1, config=config), grasps, config) == expected


def test_object_points_rasterise_to_the_object_and_not_the_table(scene_parts: tuple[np.ndarray, np.ndarray]) -> None:
    depth, ids = scene_parts
    points = depth_to_points(depth, K.fx, K.fy, K.cx, K.cy)[ids == 1]
    sparse = points[np.random.default_rng(0).random(len(points)) < 0.3]  # a thinned, gappy object cloud
    mask = mask_from_object_points(sparse, depth, K)
    truth = ids == 1
    iou = np.count_nonzero(mask & truth) / np.count_nonzero(mask | truth)
    assert iou > 0.95
    assert not np.any(mask & (ids == 0))  # the dilation does not spill onto the table
