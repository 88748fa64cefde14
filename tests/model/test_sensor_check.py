"""The sensor-resolution re-check of the leading grasps (``model.sensor_check``).

It must apply DESIGN §6.1's collision rule exactly at full resolution (the real-frame judge's verdicts),
stay as strict when it strides a large window, keep the result's order, and catch what the voxelised
main check cannot see: a wire one pixel wide that the ~320-px collision cloud skips.
"""

from __future__ import annotations

import numpy as np
import pytest
from e3grasp_client.grasps import Grasps

from benchmarks.real_judge import build_scene, judge_grasps
from model import sensor_check as sc
from model.geometry import angles_to_rotation
from model.postprocess import postprocess
from model.types import CameraIntrinsics, DetectOptions
from tests.model.test_postprocess import box_scene
from tests.model.test_postprocess_vectorised import FRAMES, SERVICE_GRIPPER, _frame, _recorded, _top


def _sensor(depth: np.ndarray, k: CameraIntrinsics, scale: float = 1.0) -> sc.SensorDepth:
    return sc.SensorDepth(depth, scale, k, np.finfo(np.float32).tiny, np.inf)


def _top_down(positions: list[list[float]], widths: list[float], scores: list[float] | None = None) -> Grasps:
    """Grasps approaching along the camera's +z, closing along x, 2 cm deep."""
    n = len(positions)
    rotations = angles_to_rotation(np.zeros(n), np.zeros(n), np.zeros(n))
    return Grasps(scores or list(np.linspace(0.9, 0.5, n)), widths, positions, rotations, depths=[0.02] * n)


def _wire_scene() -> tuple[np.ndarray, CameraIntrinsics]:
    """640×480 metric depth: a table at 0.6 m, a 4 cm box (top at 0.52 m), a 1-px wire at 0.53 m beside it."""
    depth, k = box_scene(480, 640, CameraIntrinsics(600.0, 600.0, 319.5, 239.5))
    # A wire 1 pixel wide at an odd column (every 2nd-pixel cloud skips it), 3 cm right of the centre, where
    # the right finger of a 5 cm wide grasp on the box closes.
    column = int(round(k.cx + 0.03 / 0.53 * k.fx)) | 1
    depth[int(k.cy) - 60 : int(k.cy) + 60, column] = 0.53
    return depth, k


@pytest.mark.parametrize("use_native", [False, True])
@pytest.mark.parametrize("name", FRAMES)
def test_verdicts_equal_the_judges_collision_rule_at_full_resolution(name: str, use_native: bool, monkeypatch) -> None:
    monkeypatch.setattr(sc, "MAX_WINDOW_SIDE_PX", 10**6)  # never stride: every pixel, as the judge counts
    frame = _frame(name)
    k = CameraIntrinsics.from_any(frame.intrinsics)
    grasps = _top(_recorded(name), 60)
    depth_m = frame.depth.astype(np.float64) * frame.depth_scale
    expected = [verdict == "collision" for verdict in judge_grasps(build_scene(depth_m, k), grasps)]
    got = sc.sensor_collisions(_sensor(frame.depth, k, frame.depth_scale), grasps, SERVICE_GRIPPER, use_native)
    assert got.tolist() == expected
    assert 0 < sum(expected) < len(expected)  # the frames test both verdicts


@pytest.mark.parametrize("side", [8, 40, sc.MAX_WINDOW_SIDE_PX])
@pytest.mark.parametrize("name", FRAMES)
def test_the_compiled_loop_gives_the_numpy_verdicts_on_strided_windows(name: str, side: int, monkeypatch) -> None:
    monkeypatch.setattr(sc, "MAX_WINDOW_SIDE_PX", side)
    frame = _frame(name)
    k = CameraIntrinsics.from_any(frame.intrinsics)
    grasps = _top(_recorded(name), 120)
    for depth, scale in ((frame.depth, frame.depth_scale), (frame.depth * np.float32(frame.depth_scale), 1.0)):
        sensor = _sensor(depth, k, scale)
        expected = sc.sensor_collisions(sensor, grasps, SERVICE_GRIPPER, use_native=False)
        assert sc.sensor_collisions(sensor, grasps, SERVICE_GRIPPER, use_native=True).tolist() == expected.tolist()
        assert 0 < expected.sum() < len(expected)


def test_a_strided_window_is_as_strict_as_full_resolution(monkeypatch) -> None:
    depth, k = _wire_scene()
    through = _top_down([[0.0, 0.0, 0.53]], [0.02])  # fingers inside the box
    around = _top_down([[0.0, 0.0, 0.53]], [0.07])  # opens around the box and the wire
    full = sc.sensor_collisions(_sensor(depth, k), Grasps.concatenate([through, around]))
    monkeypatch.setattr(sc, "MAX_WINDOW_SIDE_PX", 6)
    strided = sc.sensor_collisions(_sensor(depth, k), Grasps.concatenate([through, around]))
    assert full.tolist() == [True, False]
    assert strided.tolist() == [True, False]


def test_first_clear_drops_leading_collisions_in_order_and_leaves_the_rest_unchecked() -> None:
    depth, k = _wire_scene()
    hit = clear = [0.0, 0.0, 0.53]  # the width decides: 2 cm closes inside the box, 7 cm around it all
    grasps = _top_down([hit, clear, hit, clear, hit], [0.02, 0.07, 0.02, 0.07, 0.02])
    assert sc.sensor_collisions(_sensor(depth, k), grasps).tolist() == [True, False, True, False, True]
    assert sc.first_clear(_sensor(depth, k), grasps, 1, SERVICE_GRIPPER).tolist() == [1, 2, 3, 4]
    assert sc.first_clear(_sensor(depth, k), grasps, 2, SERVICE_GRIPPER).tolist() == [1, 3, 4]
    assert sc.first_clear(_sensor(depth, k), grasps, 5, SERVICE_GRIPPER).tolist() == [1, 3]


def test_postprocess_drops_a_grasp_on_a_wire_only_the_sensor_resolution_shows() -> None:
    depth, k = _wire_scene()
    # The detector's collision cloud: every 2nd pixel of the caller's frame (model.preprocess).
    cloud_depth = np.ascontiguousarray(depth[::2, ::2])
    cloud_k = CameraIntrinsics(k.fx / 2, k.fy / 2, k.cx / 2, k.cy / 2)
    wide = _top_down([[0.0, 0.0, 0.53]], [0.05], [0.9])
    options = DetectOptions(workspace="none")
    coarse = postprocess(wide, cloud_depth, cloud_k, k, options, SERVICE_GRIPPER)
    assert len(coarse) == 1  # the wire falls between the cloud's columns
    checked = postprocess(wide, cloud_depth, cloud_k, k, options, SERVICE_GRIPPER, sensor=_sensor(depth, k))
    assert len(checked) == 0
    off = postprocess(
        wide,
        cloud_depth,
        cloud_k,
        k,
        options.with_updates(collision_check=False),
        SERVICE_GRIPPER,
        sensor=_sensor(depth, k),
    )
    assert len(off) == 1  # collision_check=False switches the re-check off too
