"""The evaluator driver, ``e3grasp eval`` and the analytic baseline on toy scenes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from e3grasp.cli import main as e3grasp_main
from model.baseline import AntipodalBaseline, estimate_normals, remove_dominant_plane
from model.geometry import depth_to_points
from model.gripper import grasp_collisions
from model.types import DetectOptions, InputError
from training.eval.primitives import table_block
from training.eval.toy_scene import ToyLayout
from training.evaluate import evaluate_method, view_table_points


@pytest.fixture(scope="module")
def layout() -> ToyLayout:
    return ToyLayout(n_scenes=1, n_objects=5, n_views=2, seed=0)


def test_baseline_grasps_are_valid_on_the_observed_cloud(layout: ToyLayout) -> None:
    view = layout.load_view(0, 0)
    result = AntipodalBaseline().detect(view.rgb, view.depth, view.intrinsics, view.depth_scale)
    grasps = result.grasps
    assert len(grasps) >= 10
    assert np.all(np.diff(grasps.scores) <= 0)
    assert np.all((grasps.widths > 0) & (grasps.widths <= 0.10))
    np.testing.assert_allclose(np.linalg.det(grasps.rotations), 1.0, atol=1e-9)
    cloud = depth_to_points(
        view.depth * view.depth_scale, *(getattr(view.intrinsics, k) for k in "fx fy cx cy".split())
    )
    cloud = cloud[view.depth > 0]
    # The baseline already dropped colliding grasps (5 mm voxels, 2 stray points allowed).
    check = grasp_collisions(cloud, grasps, voxel_size=0.005, collision_tolerance=2, empty_threshold=3)
    assert check.valid.all()
    # Grasp points lie on objects, not on the table (segmentation id > 0 under the projection).
    k = view.intrinsics
    t = grasps.translations + grasps.depths[:, None] * grasps.approaches
    u = np.round(t[:, 0] / t[:, 2] * k.fx + k.cx).astype(int)
    v = np.round(t[:, 1] / t[:, 2] * k.fy + k.cy).astype(int)
    assert np.mean(view.segmentation[v, u] > 0) > 0.8


def test_baseline_beats_random_and_stays_below_ground_truth(layout: ToyLayout) -> None:
    summary = evaluate_method(layout, AntipodalBaseline(), layout.scene_ids())
    ap = summary.ap_per_mu()
    assert summary.to_dict()["views"] == 2
    assert 0.15 < ap.mean() < 0.9
    # Precision grows with the friction allowed.
    assert np.all(np.diff(ap) >= 0)


def test_baseline_rejects_bad_input_by_name(layout: ToyLayout) -> None:
    view = layout.load_view(0, 0)
    baseline = AntipodalBaseline()
    with pytest.raises(InputError, match="depth"):
        baseline.detect(view.rgb, view.depth[..., None].repeat(2, -1), view.intrinsics)
    with pytest.raises(InputError, match="depth_scale"):
        baseline.detect(view.rgb, view.depth, view.intrinsics, depth_scale=-1.0)
    with pytest.raises(InputError, match="intrinsics.fx"):
        baseline.detect(view.rgb, view.depth, {"fx": 0, "fy": 1, "cx": 0, "cy": 0})
    empty = baseline.detect(view.rgb, np.zeros_like(view.depth), view.intrinsics, options=DetectOptions())
    assert len(empty.grasps) == 0


def test_normals_and_plane_removal_on_the_table(layout: ToyLayout) -> None:
    view = layout.load_view(0, 1)
    k = view.intrinsics
    points = depth_to_points(view.depth * 0.001, k.fx, k.fy, k.cx, k.cy)
    normals = estimate_normals(points, view.depth > 0)
    table_up = view.table_pose[:3, 2]  # table +z in the camera frame
    on_table = (view.segmentation == 0) & np.all(np.isfinite(normals), axis=-1)
    cosines = normals[on_table] @ table_up
    assert np.median(cosines) > 0.99
    flat = points[view.depth > 0]
    keep = remove_dominant_plane(flat, 0.008, 0.2, 100, np.random.default_rng(0))
    labels = view.segmentation[view.depth > 0]
    assert np.mean(keep[labels == 0]) < 0.02  # table gone
    assert np.mean(keep[labels > 0]) > 0.7  # objects stay (their bottom 1 cm goes with the table)


def test_table_points_from_plane_or_pose(layout: ToyLayout) -> None:
    view = layout.load_view(0, 0)
    block = table_block()
    from_pose = view_table_points(view, block)
    normal = view.table_pose[:3, 2]
    plane = np.append(normal, -normal @ view.table_pose[:3, 3])

    class PlaneOnly:
        table_plane = plane

    from_plane = view_table_points(PlaneOnly(), block)
    heights = lambda pts: pts @ normal + plane[3]  # noqa: E731 - signed distance to the table top
    np.testing.assert_allclose(np.sort(heights(from_pose)), np.sort(heights(from_plane)), atol=1e-9)
    assert heights(from_pose).max() == pytest.approx(0.0, abs=1e-9)


def test_cli_prints_one_json_object(capsys: pytest.CaptureFixture[str]) -> None:
    code = e3grasp_main(["eval", "--toy", "1", "--views", "1", "--method", "baseline", "--json", "--quiet"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["per_mu_AP"]) == {"0.2", "0.4", "0.6", "0.8", "1", "1.2"}
    assert report["AP"] == pytest.approx(np.mean(list(report["per_mu_AP"].values())), abs=1e-2)
    assert report["AP0.8"] == report["per_mu_AP"]["0.8"] and report["AP0.4"] == report["per_mu_AP"]["0.4"]
    assert report["views"] == 1 and report["counts"]["input"] > 0
    assert e3grasp_main(["eval", "--toy", "1", "--views", "0", "--json"]) == 2
    assert e3grasp_main(["eval", "--toy", "1", "--regions", "0", "--json"]) == 2


def test_cli_label_oracle_reaches_the_ceiling(capsys: pytest.CaptureFixture[str]) -> None:
    assert e3grasp_main(["eval", "--toy", "1", "--views", "1", "--method", "labels", "--json", "--quiet"]) == 0
    report = json.loads(capsys.readouterr().out)
    evaluated = report["counts"]["evaluated"]
    assert report["counts"]["force_closure_1.2"] == evaluated
    ceiling = 100 * np.mean(np.minimum(np.arange(1, 51), evaluated) / np.arange(1, 51))
    assert report["AP"] == pytest.approx(ceiling, abs=0.01)


def test_cli_names_missing_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "missing.safetensors"
    assert e3grasp_main(["eval", "--toy", "1", "--method", "model", "--weights", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err
    assert e3grasp_main(["eval", "--data", str(tmp_path), "--split", "seen"]) == 2
    assert str(tmp_path) in capsys.readouterr().err


@pytest.mark.slow
def test_untrained_detector_runs_through_the_evaluator(layout: ToyLayout) -> None:
    from model.detector import GraspDetector

    detector = GraspDetector.random_init("s0", input_size=(320, 180))
    summary = evaluate_method(layout, detector, [0], max_views=1)
    assert summary.to_dict()["views"] == 1
    assert summary.counts["input"] >= 0 and 0.0 <= summary.ap_per_mu().mean() <= 1.0


REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real" / "nvlabs_6dof_graspnet"


@pytest.mark.real_data
@pytest.mark.parametrize("name", ["cheezit", "mustard", "sugar"])
def test_baseline_on_real_frames_grasps_the_object(name: str) -> None:
    import cv2

    frame = REAL / name
    if not frame.is_dir():
        pytest.skip(f"real sample frames not found at {frame}")
    k = json.loads((frame / "intrinsics.json").read_text())
    depth = cv2.imread(str(frame / "depth.png"), cv2.IMREAD_UNCHANGED)
    rgb = cv2.imread(str(frame / "color.png"))[..., ::-1]
    object_points = np.load(frame / "object_points.npy")  # segmented object cloud (camera frame)
    grasps = AntipodalBaseline().detect(rgb, depth, k, k["depth_scale"]).grasps[:10]
    assert len(grasps) == 10
    jaw_centres = grasps.translations + grasps.depths[:, None] * grasps.approaches
    distance = np.sqrt(((jaw_centres[:, None] - object_points[None]) ** 2).sum(-1)).min(axis=1)
    assert np.count_nonzero(distance < 0.03) >= 8


def test_cli_evaluates_the_model_at_the_precision_it_is_given(capsys: pytest.CaptureFixture[str]) -> None:
    from model.precision import bf16_supported

    code = e3grasp_main(["eval", "--toy", "1", "--views", "1", "--precision", "bf16", "--json", "--quiet"])
    if bf16_supported():
        assert code == 0
        assert json.loads(capsys.readouterr().out)["model_id"].endswith("+bf16")
    else:  # a CPU without bf16 kernels: a clear refusal, not a silent fp32 run
        assert code == 2 and "bf16" in capsys.readouterr().err
