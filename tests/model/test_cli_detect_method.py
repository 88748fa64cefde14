"""``e3grasp detect --method baseline``: the analytic baseline through the detect CLI, same JSON document."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from model.cli_detect import main as detect_main
from model.types import CameraIntrinsics
from tests.box_scene import look_down_pose, render_boxes, render_upright_cylinder

K = CameraIntrinsics(300.0, 300.0, 159.5, 119.5)
CAN_XY = (0.0, 0.6 * math.tan(math.radians(25.0)))


@pytest.fixture()
def frame_files(tmp_path: Path) -> list[str]:
    pose = look_down_pose(0.6, tilt_deg=25.0)
    table, _ = render_boxes([(-0.5, -0.5, -0.05, 0.5, 0.5, 0.0)], pose, K, (320, 240))
    can = render_upright_cylinder(CAN_XY, 0.03, 0.1, pose, K, (320, 240))  # where the optical axis meets the table
    depth = np.where(can > 0, can, table)
    cv2.imwrite(str(tmp_path / "depth.png"), np.round(depth * 1000).astype(np.uint16))
    cv2.imwrite(str(tmp_path / "color.png"), np.full((240, 320, 3), 128, np.uint8))
    (tmp_path / "k.json").write_text(json.dumps({"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "depth_scale": 0.001}))
    return [
        "--rgb",
        str(tmp_path / "color.png"),
        "--depth",
        str(tmp_path / "depth.png"),
        "--intrinsics",
        str(tmp_path / "k.json"),
    ]


def run(args: list[str], tmp_path: Path) -> dict:
    out = tmp_path / "grasps.json"
    assert detect_main([*args, "--output", str(out)]) == 0
    return json.loads(out.read_text())


def test_baseline_method_writes_the_models_document(frame_files: list[str], tmp_path: Path) -> None:
    baseline = run([*frame_files, "--method", "baseline", "--top-k", "5", "--workspace", "auto"], tmp_path)
    model = run([*frame_files, "--random-init", "--variant", "tiny", "--input-size", "160x96"], tmp_path)
    assert baseline["model_id"] == "antipodal-baseline"
    assert set(baseline) == set(model) and set(baseline["options"]) == set(model["options"])
    assert baseline["options"]["workspace"] == "auto"
    assert 1 <= len(baseline["grasps"]) <= 5
    assert model["grasps"] and set(baseline["grasps"][0]) == set(model["grasps"][0])
    # The can is the only thing on the table: every baseline grasp closes on it.
    pose = look_down_pose(0.6, tilt_deg=25.0)
    for grasp in baseline["grasps"]:
        world = pose[:3, :3] @ np.asarray(grasp["position"]) + pose[:3, 3]
        assert np.hypot(world[0] - CAN_XY[0], world[1] - CAN_XY[1]) < 0.04 and 0.0 < world[2] < 0.11
