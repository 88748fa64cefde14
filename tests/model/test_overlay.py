"""Overlay rendering: crafted grasps with known poses land on the expected pixels; bad input names its field."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from e3grasp_client import overlay as core
from e3grasp_client import png
from e3grasp_client.grasps import Grasps

from model.cli_detect import main as detect_main
from model.overlay import draw_grasps, encode_png
from model.types import CameraIntrinsics, InputError

K = CameraIntrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0)
REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real" / "nvlabs_6dof_graspnet"

# Approach along camera +x, closing along camera +y, height along camera +z: a gripper seen from the side.
SIDE_VIEW = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def _grey() -> np.ndarray:
    return np.full((480, 640, 3), 128, np.uint8)


def _changed(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    return np.any(before != after, axis=-1)


def test_side_view_fingers_palm_and_stem_land_on_expected_pixels() -> None:
    # t at 0.5 m: 1 cm = 10 px. Fingers run from the palm (2 cm behind t) to depth 3 cm past t, ±4 cm.
    g = Grasps([0.9], [0.08], [[0.0, 0.0, 0.5]], [SIDE_VIEW], depths=0.03)
    before = _grey()
    changed = _changed(before, draw_grasps(before, g, K, labels=False))
    # Fingers: rows v = 240 ∓ 40, columns u = 300 (palm) … 350 (fingertips).
    assert changed[200, 305:346].all() and changed[280, 305:346].all()
    # Palm: column u = 300 between the fingers; stem: row v = 240 from the palm back to u = 260.
    assert changed[205:276, 300].all()
    assert changed[240, 262:299].all()
    # Between the fingers, where the object sits, and beyond the fingertips nothing is drawn.
    assert not changed[215:266, 310:350].any()
    assert not changed[:, 356:].any() and not changed[:190].any() and not changed[291:].any()


def test_rotated_grasp_fingertips_match_an_independent_projection() -> None:
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))
    t = np.array([0.03, -0.02, 0.45])
    width, depth = 0.07, 0.025
    g = Grasps([0.8], [width], [t], [rot], depths=depth)
    expected = []
    for side in (-1.0, 1.0):
        tip = t + depth * rot[:, 0] + side * width / 2 * rot[:, 1]
        expected.append((K.fx * tip[0] / tip[2] + K.cx, K.fy * tip[1] / tip[2] + K.cy))
    segments = core.gripper_segments(g)
    uv, valid = core.project_points(segments, K)
    assert valid.all()
    np.testing.assert_allclose(uv[0, 0, 1], expected[0], atol=1e-9)  # left fingertip
    np.testing.assert_allclose(uv[0, 1, 1], expected[1], atol=1e-9)  # right fingertip
    before = _grey()
    changed = _changed(before, draw_grasps(before, g, K, labels=False))
    for u, v in expected:
        assert changed[int(round(v)), int(round(u))], (u, v)


def test_top_k_draws_only_the_best_and_colours_follow_score() -> None:
    left = Grasps([0.2], [0.06], [[-0.15, 0.0, 0.5]], [SIDE_VIEW])
    right = Grasps([0.95], [0.06], [[0.15, 0.0, 0.5]], [SIDE_VIEW])
    both = Grasps.concatenate([left, right])
    before = _grey()
    changed = _changed(before, draw_grasps(before, both, K, top_k=1))
    assert changed[:, 320:].any() and not changed[:, :300].any()
    all_drawn = draw_grasps(before, both, K, top_k=None, labels=False)
    # Left finger rows v = 240 - 30 = 210; the low score is red-dominant, the high score green-dominant.
    low, high = all_drawn[210, 175].astype(int), all_drawn[210, 475].astype(int)
    assert low[0] > low[1] and high[1] > high[0]


def test_heatmap_tints_only_where_it_is_hot() -> None:
    heat = np.zeros((480, 640), np.float32)
    heat[100:150, 100:150] = 1.0
    before = _grey()
    changed = _changed(before, draw_grasps(before, Grasps.empty(), K, heatmap=heat))
    assert changed[100:150, 100:150].all() and not changed[200:].any()
    with pytest.raises(InputError) as err:
        draw_grasps(before, Grasps.empty(), K, heatmap=np.zeros((10, 10)))
    assert err.value.field == "heatmap"


def test_bad_input_names_the_field() -> None:
    g = Grasps([0.9], [0.08], [[0.0, 0.0, 0.5]], [SIDE_VIEW])
    with pytest.raises(InputError) as err:
        draw_grasps(np.zeros((480, 640), np.uint8), g, K)
    assert err.value.field == "rgb"
    with pytest.raises(InputError) as err:
        draw_grasps(_grey(), g, {"fx": 0, "fy": 500, "cx": 1, "cy": 1})
    assert err.value.field == "intrinsics.fx"
    with pytest.raises(InputError) as err:
        draw_grasps(_grey(), g, K, top_k=-1)
    assert err.value.field == "top_k"


def test_grasp_behind_the_camera_or_off_image_is_skipped_cleanly() -> None:
    behind = Grasps([0.9], [0.08], [[0.0, 0.0, -0.5]], [SIDE_VIEW])
    far_off = Grasps([0.9], [0.08], [[50.0, 0.0, 0.5]], [SIDE_VIEW])
    before = _grey()
    assert not _changed(before, draw_grasps(before, Grasps.concatenate([behind, far_off]), K)).any()


def test_png_encoders_round_trip() -> None:
    g = Grasps([0.9], [0.08], [[0.0, 0.0, 0.5]], [SIDE_VIEW])
    image = draw_grasps(_grey(), g, K, heatmap=np.linspace(0, 1, 480 * 640).reshape(480, 640))
    for backend in ("cv2", "zlib"):
        data = encode_png(image, backend=backend)
        decoded = cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(decoded, image)


@pytest.mark.real_data
def test_detect_cli_writes_an_overlay_for_a_real_frame(tmp_path: Path) -> None:
    frame = REAL / "mustard"
    if not frame.is_dir():
        pytest.skip(f"real sample frames not found at {frame}")
    out_png, out_json = tmp_path / "overlay.png", tmp_path / "grasps.json"
    argv = ["--rgb", str(frame / "color.png"), "--depth", str(frame / "depth.png")]
    argv += ["--intrinsics", str(frame / "intrinsics.json"), "--random-init", "--input-size", "160x120"]
    argv += ["--output", str(out_json), "--overlay", str(out_png), "--top-k", "5"]
    assert detect_main(argv) == 0
    image = cv2.imread(str(out_png), cv2.IMREAD_COLOR)
    assert image is not None and image.shape == (480, 640, 3)
    source = cv2.imread(str(frame / "color.png"), cv2.IMREAD_COLOR)
    assert np.any(image != source)  # the heatmap is always blended in with --overlay
    assert len(json.loads(out_json.read_text())["grasps"]) <= 5


@pytest.mark.parametrize("png_filter", ["NONE", "SUB", "UP", "AVG", "PAETH"])
def test_numpy_png_reader_matches_opencv_for_every_row_filter(png_filter: str) -> None:
    rng = np.random.default_rng(5)
    rgb = np.clip(rng.normal(128, 40, (37, 53, 3)), 0, 255).astype(np.uint8)
    flag = getattr(cv2, f"IMWRITE_PNG_FILTER_{png_filter}")
    for image, expected in ((rgb[..., ::-1], rgb), (rgb[..., 0], np.repeat(rgb[..., :1], 3, axis=2))):
        ok, data = cv2.imencode(".png", np.ascontiguousarray(image), [cv2.IMWRITE_PNG_FILTER, flag])
        assert ok
        np.testing.assert_array_equal(png._decode_png_8bit(data.tobytes()), expected)
    with pytest.raises(ValueError, match="^rgb"):
        png._decode_png_8bit(b"\x89PNG\r\n\x1a\n broken")


def test_write_overlay_from_png_bytes(tmp_path: Path) -> None:
    ok, data = cv2.imencode(".png", _grey())
    g = Grasps([0.9], [0.08], [[0.0, 0.0, 0.5]], [SIDE_VIEW], depths=0.03)
    drawn = core.write_overlay(tmp_path / "o.png", data.tobytes(), g, {"fx": 500, "fy": 500, "cx": 320, "cy": 240})
    on_disk = cv2.cvtColor(cv2.imread(str(tmp_path / "o.png")), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(on_disk, drawn)
    assert _changed(_grey(), drawn)[200, 305:346].all()


def test_client_overlay_works_without_torch_or_opencv(tmp_path: Path) -> None:
    script = """
import sys
sys.modules["cv2"] = None  # import cv2 now raises ImportError
sys.modules["torch"] = None
import numpy as np
from e3grasp_client.grasps import Grasps
from e3grasp_client import overlay
g = Grasps([0.9], [0.08], [[0.0, 0.0, 0.5]], [np.eye(3)], depths=0.03)
png = overlay.encode_png(np.full((480, 640, 3), 128, np.uint8))
drawn = overlay.write_overlay(sys.argv[1], png, g, {"fx": 500, "fy": 500, "cx": 320, "cy": 240})
assert "torch" not in [m for m in sys.modules if sys.modules[m] is not None]
print(int((drawn != 128).any(axis=-1)[200, 305:346].all()))
"""
    out = tmp_path / "o.png"
    done = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "1"
    on_disk = cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2RGB)
    assert _changed(_grey(), on_disk)[200, 305:346].all()
