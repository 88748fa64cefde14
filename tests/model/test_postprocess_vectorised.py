"""The batched collision check, voxel grid and vectorised NMS give exactly the per-candidate results.

``tests/model/fixtures/postprocess_candidates.npz`` holds the decoded candidates of the shipped network
(``model/weights/e3gnet-s0.safetensors`` at 320×180, the state of 2026-12-15) on the bundled sample frames
and on the benchmark's synthetic 1280×720 tabletop, recorded once with
``python -m tests.model.test_postprocess_vectorised --record``. The clouds are rebuilt from the frames, so
the test does not depend on the weights that ship later. The references below are the implementations
the vectorised code replaced: ``benchmarks.reference_postprocess.grasp_collisions_loop`` and, here,
the loop NMS and the ``np.unique`` voxel grid.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from e3grasp_client.grasps import Grasps

from benchmarks.reference_postprocess import grasp_collisions_loop, grasp_nms_loop
from model import native
from model import postprocess as pp
from model.config import E3GNetConfig
from model.gripper import (
    GRASPNET_EVAL_GRIPPER,
    GripperGeometry,
    grasp_collisions,
    ranked_collisions_nms,
    voxel_downsample,
)
from model.preprocess import PreparedFrame, prepare_frame
from model.types import DetectOptions, FrameRequest

ROOT = Path(__file__).resolve().parents[2]
RECORDED = ROOT / "tests" / "model" / "fixtures" / "postprocess_candidates.npz"
FRAMES = ("samples/scene_0000", "samples/scene_0001", "tabletop")
INPUT_SIZE = (320, 180)
FIELDS = ("colliding", "empty", "points_between", "points_colliding")
SERVICE_GRIPPER = GripperGeometry(height=E3GNetConfig().gripper.finger_height)


def _frame(name: str) -> FrameRequest:
    if name == "tabletop":
        from benchmarks.frames import tabletop_frame

        rgb, depth, k = tabletop_frame(1280, 720)
        return FrameRequest(rgb, depth, k, 0.001)
    folder = ROOT / name
    rgb = cv2.cvtColor(cv2.imread(str(folder / "rgb.png")), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(folder / "depth.png"), cv2.IMREAD_UNCHANGED)
    k = json.loads((folder / "intrinsics.json").read_text())
    return FrameRequest(rgb, depth, k, float(k.get("depth_scale", 0.001)))


def _prepared(name: str) -> PreparedFrame:
    config = E3GNetConfig().with_input_size(*INPUT_SIZE)
    return prepare_frame(_frame(name), config.input)


def _cloud(prep: PreparedFrame) -> np.ndarray:
    assert prep.cloud_depth_m is not None and prep.cloud_intrinsics is not None
    return pp.observed_cloud(prep.cloud_depth_m, prep.cloud_intrinsics)


def _recorded(name: str) -> Grasps:
    data = np.load(RECORDED)
    key = name.replace("/", "_")
    return Grasps(
        data[f"{key}_scores"],
        data[f"{key}_widths"],
        data[f"{key}_translations"],
        data[f"{key}_rotations"],
        depths=data[f"{key}_depths"],
    )


def _top(grasps: Grasps, n: int) -> Grasps:
    return grasps[np.argsort(-grasps.scores, kind="stable")[:n]]


def _voxel_reference(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """The np.unique voxel grid that ``voxel_downsample`` replaced."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    cells = np.floor((pts - pts.min(axis=0)) / voxel_size).astype(np.int64)
    dims = cells.max(axis=0) + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=pts[:, k], minlength=len(counts)) for k in range(3)], axis=1)
    return sums / counts[:, None]


def _assert_same(points: np.ndarray, grasps: Grasps, geometry: GripperGeometry, **kwargs: object) -> None:
    """The numpy passes and the compiled loop (``model.native``) both give the per-candidate verdicts."""
    expected = grasp_collisions_loop(points, grasps, geometry, **kwargs)  # type: ignore[arg-type]
    for use_native in (False, True):
        got = grasp_collisions(points, grasps, geometry, **kwargs, use_native=use_native)  # type: ignore[arg-type]
        for field in FIELDS:
            np.testing.assert_array_equal(
                getattr(got, field), getattr(expected, field), err_msg=f"{field}, use_native={use_native}"
            )


def test_the_compiled_kernels_are_built() -> None:
    """``make setup`` compiles model/native/kernels.c: the equivalence tests above must exercise it."""
    assert native.available(), f"model/native/_kernels*.so missing or not loadable (found: {native.library_path()})"
    # It is no Python module: it lies in a folder that is no package, where importing every module skips it.
    path = native.library_path()
    assert path is not None and not (path.parent / "__init__.py").exists()


@pytest.mark.parametrize("name", FRAMES)
def test_voxel_grid_equals_the_unique_based_grid(name: str) -> None:
    cloud = _cloud(_prepared(name))
    np.testing.assert_array_equal(
        voxel_downsample(cloud, pp.COLLISION_VOXEL), _voxel_reference(cloud, pp.COLLISION_VOXEL)
    )


@pytest.mark.parametrize("name", FRAMES)
def test_batched_collisions_equal_per_candidate_on_recorded_candidates(name: str) -> None:
    cloud = _cloud(_prepared(name))
    candidates = _recorded(name)
    assert len(candidates) >= 200
    # The service's call (200 best, 5 mm voxels, no tolerance) and every recorded candidate.
    for grasps in (_top(candidates, pp.MIN_CANDIDATES), candidates):
        _assert_same(
            cloud,
            grasps,
            SERVICE_GRIPPER,
            empty_threshold=pp.EMPTY_THRESHOLD,
            voxel_size=pp.COLLISION_VOXEL,
            collision_tolerance=pp.COLLISION_TOLERANCE,
        )
    # The evaluator's gripper on the raw cloud (no voxels, no approach corridor), and a tolerance.
    _assert_same(cloud, _top(candidates, 100), GRASPNET_EVAL_GRIPPER, empty_threshold=10)
    _assert_same(cloud, _top(candidates, 100), SERVICE_GRIPPER, voxel_size=0.008, collision_tolerance=3)


def test_recorded_verdicts_are_mixed() -> None:
    """The recorded case is a real test: some candidates collide, some are empty, some pass."""
    cloud = _cloud(_prepared(FRAMES[0]))
    grasps = _top(_recorded(FRAMES[0]), pp.MIN_CANDIDATES)
    result = grasp_collisions(cloud, grasps, SERVICE_GRIPPER, pp.EMPTY_THRESHOLD, pp.COLLISION_VOXEL)
    assert 0 < result.colliding.sum() < len(grasps)
    assert result.valid.sum() > 0
    assert result.points_between.max() > pp.EMPTY_THRESHOLD


@pytest.mark.parametrize("seed", range(6))
def test_batched_collisions_equal_per_candidate_on_random_scenes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # A tilted table patch with boxes on it, a few invalid points, and grasps at and around its surface.
    uv = rng.uniform(-0.3, 0.3, (6000, 2))
    table = np.column_stack([uv, 0.6 + 0.2 * uv[:, 1]])
    boxes = [
        rng.uniform(-0.2, 0.2, 3) * [1, 1, 0.1] + [0, 0, 0.55] + rng.uniform(-0.03, 0.03, (800, 3)) for _ in range(4)
    ]
    cloud = np.concatenate([table, *boxes])
    cloud[rng.integers(0, len(cloud), 20)] = np.nan
    n = 150
    anchor = cloud[rng.integers(0, len(cloud), n)]
    anchor = np.where(np.isfinite(anchor), anchor, 0.6)
    grasps = Grasps.from_quaternions(
        np.ones(n),
        rng.uniform(0.0, 0.1, n),
        anchor + rng.normal(0, 0.02, (n, 3)),
        rng.normal(size=(n, 4)),
        depths=rng.uniform(0.0, 0.04, n),
    )
    _assert_same(cloud, grasps, SERVICE_GRIPPER, empty_threshold=6, voxel_size=0.005)
    _assert_same(cloud, grasps, GRASPNET_EVAL_GRIPPER, empty_threshold=10)
    _assert_same(cloud, grasps, GripperGeometry(approach_distance=0.1), voxel_size=0.01, collision_tolerance=2)


def test_batched_collisions_handle_axis_aligned_and_degenerate_input() -> None:
    """Grasps whose axes are parallel to the cloud's axes (zero direction cosines) and flat clouds."""
    xs, ys = np.meshgrid(np.linspace(-0.1, 0.1, 60), np.linspace(-0.1, 0.1, 60))
    plane = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.5)])  # zero spread along z
    top_down = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]).T
    rotations = np.stack([np.eye(3), top_down, np.eye(3)[[1, 2, 0]]])
    translations = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.48], [0.05, 0.0, 0.5]])
    grasps = Grasps(np.ones(3), [0.04, 0.06, 0.02], translations, rotations, depths=[0.02, 0.03, 0.0])
    for voxel in (None, 0.005):
        _assert_same(plane, grasps, SERVICE_GRIPPER, voxel_size=voxel)
    _assert_same(plane[:1], grasps, SERVICE_GRIPPER, voxel_size=0.005)
    _assert_same(np.full((5, 3), np.nan), grasps, SERVICE_GRIPPER)


@pytest.fixture(params=["compiled", "numpy"])
def nms_path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """grasp_nms with the compiled greedy loop (where this install has it), then with its numpy twin."""
    if request.param == "numpy":
        monkeypatch.setattr(native, "_library", lambda: None)
    elif not native.available():
        pytest.skip("this install has no compiled kernels")
    return str(request.param)


@pytest.mark.usefixtures("nms_path")
@pytest.mark.parametrize("name", FRAMES)
def test_vectorised_nms_equals_the_loop_on_recorded_candidates(name: str) -> None:
    candidates = _recorded(name)
    for distance, angle in ((0.03, 30.0), (0.01, 10.0), (0.1, 60.0)):
        np.testing.assert_array_equal(
            pp.grasp_nms(candidates, distance, angle), grasp_nms_loop(candidates, distance, angle)
        )


@pytest.mark.usefixtures("nms_path")
def test_vectorised_nms_equals_the_loop_on_chains() -> None:
    """Long suppression chains (each grasp suppresses the next) need several fixed-point rounds."""
    rng = np.random.default_rng(3)
    n = 60
    t = np.column_stack([np.arange(n) * 0.02, np.zeros(n), np.full(n, 0.5)])
    grasps = Grasps(np.linspace(1, 0.1, n), np.full(n, 0.05), t, np.tile(np.eye(3), (n, 1, 1)))
    np.testing.assert_array_equal(pp.grasp_nms(grasps, 0.03, 30.0), grasp_nms_loop(grasps, 0.03, 30.0))
    assert pp.grasp_nms(grasps, 0.03, 30.0).tolist() == list(range(0, n, 2))
    shuffled = grasps[rng.permutation(n)]
    np.testing.assert_array_equal(pp.grasp_nms(shuffled, 0.03, 30.0), grasp_nms_loop(shuffled, 0.03, 30.0))


def _check_then_nms(points: np.ndarray, grasps: Grasps, geometry: GripperGeometry, distance: float, angle: float,
                    **kwargs: Any) -> np.ndarray:  # fmt: skip
    """The two steps collision_checked_nms joins, as the per-candidate loops compute them."""
    valid = np.flatnonzero(grasp_collisions_loop(points, grasps, geometry, **kwargs).valid)
    return valid[grasp_nms_loop(grasps[valid], distance, angle)]


def _box_faces(rng: np.random.Generator, half: float, n: int) -> np.ndarray:
    """n points on the top (z = -half) and the -x and -y faces of a cube of side 2 * half at the origin."""
    points = rng.uniform(-half, half, (n, 3))
    face = rng.integers(0, 3, n)
    points[np.arange(n), np.array([2, 0, 1])[face]] = -half
    return points


def _assert_checked_nms(
    points: np.ndarray,
    grasps: Grasps,
    geometry: GripperGeometry,
    distance: float,
    angle: float,
    empty_threshold: int = 10,
    voxel_size: float | None = None,
    collision_tolerance: int = 0,
) -> np.ndarray:
    """The one pass keeps what the check followed by the NMS keeps, in the same order; returns it."""
    verdict = {"empty_threshold": empty_threshold, "voxel_size": voxel_size, "collision_tolerance": collision_tolerance}
    expected = _check_then_nms(points, grasps, geometry, distance, angle, **verdict)
    order = np.argsort(-grasps.scores, kind="stable")
    cos_angle = float(np.cos(np.deg2rad(angle)))
    keep = ranked_collisions_nms(points, grasps[order], geometry, distance, cos_angle, **verdict)
    assert keep is not None, "the compiled pass did not run"
    np.testing.assert_array_equal(order[keep], expected)
    got = pp.collision_checked_nms(points, grasps, geometry, distance, angle, **verdict)
    np.testing.assert_array_equal(got, expected)
    return expected


@pytest.mark.parametrize("name", FRAMES)
def test_checked_nms_keeps_what_the_check_then_nms_keeps_on_recorded_candidates(name: str) -> None:
    cloud = _cloud(_prepared(name))
    candidates = _recorded(name)
    service = {"empty_threshold": pp.EMPTY_THRESHOLD, "voxel_size": pp.COLLISION_VOXEL, "collision_tolerance": 0}
    best = _top(candidates, pp.MIN_CANDIDATES)
    kept = _assert_checked_nms(cloud, best, SERVICE_GRIPPER, 0.03, 30.0, **service)
    # A real case: the check drops some candidates, and the NMS some of the valid ones.
    valid = grasp_collisions(cloud, best, SERVICE_GRIPPER, pp.EMPTY_THRESHOLD, pp.COLLISION_VOXEL).valid
    assert 0 < len(kept) < valid.sum() < len(best)
    for distance, angle in ((0.01, 10.0), (0.1, 60.0)):
        _assert_checked_nms(cloud, candidates, SERVICE_GRIPPER, distance, angle, **service)
    _assert_checked_nms(cloud, _top(candidates, 100), GRASPNET_EVAL_GRIPPER, 0.03, 30.0)
    _assert_checked_nms(cloud, best, SERVICE_GRIPPER, 0.03, 30.0, voxel_size=0.008, collision_tolerance=3,
                        empty_threshold=0)  # fmt: skip


@pytest.mark.parametrize("seed", range(6))
def test_checked_nms_keeps_what_the_check_then_nms_keeps_on_random_scenes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # Boxes on a table, grasps clustered on them (so that many suppress each other), tied scores among them.
    uv = rng.uniform(-0.3, 0.3, (6000, 2))
    table = np.column_stack([uv, 0.6 + 0.1 * uv[:, 0]])
    centres = rng.uniform(-0.2, 0.2, (4, 3)) * [1, 1, 0.1] + [0, 0, 0.56]
    # Their faces towards the camera, as a depth image sees them: a top and two sides each.
    boxes = [centre + _box_faces(rng, 0.03, 800) for centre in centres]
    cloud = np.concatenate([table, *boxes])
    n = 160
    # Top-down grasps (approach +z, into the scene) over the boxes' tops, closing along a random yaw.
    yaw = rng.uniform(0, np.pi, n)
    closing = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(n)])
    approach = np.tile([0.0, 0.0, 1.0], (n, 1))
    rotations = np.stack([approach, closing, np.cross(approach, closing)], axis=2)
    centres_of = centres[rng.integers(0, 4, n)] - [0, 0, 0.03]
    scores = rng.choice([0.2, 0.5, 0.9], n) if seed % 2 else rng.uniform(0, 1, n)  # ties among the odd seeds
    translations = centres_of + rng.normal(0, [0.01, 0.01, 0.005], (n, 3)) - [0, 0, 0.01]
    grasps = Grasps(scores, rng.uniform(0.05, 0.1, n), translations, rotations, depths=rng.uniform(0.01, 0.04, n))
    kept = _assert_checked_nms(cloud, grasps, SERVICE_GRIPPER, 0.03, 30.0, empty_threshold=6, voxel_size=0.005)
    valid = grasp_collisions(cloud, grasps, SERVICE_GRIPPER, 6, 0.005).valid
    assert 0 < len(kept) < valid.sum() < n  # the check drops some, the NMS some of the valid ones
    _assert_checked_nms(cloud, grasps, GripperGeometry(approach_distance=0.1), 0.05, 45.0, voxel_size=0.01,
                        collision_tolerance=2, empty_threshold=1)  # fmt: skip


def test_checked_nms_without_points_or_grasps_falls_back_to_the_two_steps() -> None:
    grasps = Grasps(np.ones(2), [0.04, 0.06], [[0.0, 0.0, 0.5], [0.1, 0.0, 0.5]], np.tile(np.eye(3), (2, 1, 1)))
    for points in (np.zeros((0, 3)), np.full((4, 3), np.nan)):
        assert ranked_collisions_nms(points, grasps, SERVICE_GRIPPER, 0.03, 0.8) is None
        assert len(pp.collision_checked_nms(points, grasps, SERVICE_GRIPPER, 0.03, 30.0)) == 0  # all empty
        kept = pp.collision_checked_nms(points, grasps, SERVICE_GRIPPER, 0.03, 30.0, empty_threshold=0)
        assert kept.tolist() == [0, 1]
    assert len(pp.collision_checked_nms(np.zeros((5, 3)), grasps[:0], SERVICE_GRIPPER, 0.03, 30.0)) == 0
    with pytest.raises(ValueError, match="finite"):
        bad = Grasps(np.ones(1), [np.nan], [[0.0, 0.0, 0.5]], np.eye(3)[None])
        pp.collision_checked_nms(np.zeros((5, 3)), bad, SERVICE_GRIPPER, 0.03, 30.0)


@pytest.mark.parametrize("name", FRAMES)
def test_postprocess_output_unchanged(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    prep = _prepared(name)
    assert prep.cloud_depth_m is not None and prep.cloud_intrinsics is not None
    candidates = _recorded(name)
    args = (prep.cloud_depth_m, prep.cloud_intrinsics, prep.source_intrinsics, DetectOptions(), SERVICE_GRIPPER)
    got = pp.postprocess(candidates, *args, width_margin=E3GNetConfig().gripper.width_margin)
    monkeypatch.setattr(pp, "grasp_collisions", grasp_collisions_loop)
    monkeypatch.setattr(pp, "grasp_nms", grasp_nms_loop)
    monkeypatch.setattr(pp, "ranked_collisions_nms", lambda *args: None)  # the check, then the NMS
    expected = pp.postprocess(candidates, *args, width_margin=E3GNetConfig().gripper.width_margin)
    assert len(got) > 0
    for field in ("scores", "widths", "translations", "rotations"):
        np.testing.assert_array_equal(getattr(got, field), getattr(expected, field))


def _record() -> None:
    """Write the recorded candidates (run once; needs the shipped weights)."""
    import torch

    from model.decode import decode_grasps
    from model.detector import GraspDetector
    from model.preprocess import collate

    torch.manual_seed(0)
    detector = GraspDetector.from_weights(ROOT / "model/weights/e3gnet-s0.safetensors", input_size=INPUT_SIZE)
    arrays: dict[str, np.ndarray] = {}
    for name in FRAMES:
        prep = prepare_frame(_frame(name), detector.config.input)
        batch = collate([prep], detector.device)
        with torch.inference_mode():
            out = detector.model(batch["rgb"], batch["depth"], batch["intrinsics"])
            grasps = decode_grasps(out, batch["intrinsics"].cpu(), detector.config)[0]
        key = name.replace("/", "_")
        for field in ("scores", "widths", "translations", "rotations", "depths"):
            arrays[f"{key}_{field}"] = np.asarray(getattr(grasps, field), dtype=np.float64)
    RECORDED.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(RECORDED, **arrays)
    sys.stdout.write(f"wrote {RECORDED} ({', '.join(f'{n}: {len(_recorded(n))}' for n in FRAMES)})\n")


if __name__ == "__main__":
    if "--record" in sys.argv:
        _record()


@pytest.mark.parametrize("name", FRAMES)
def test_compiled_back_projection_equals_numpy(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    prep = _prepared(name)
    depth = prep.cloud_depth_m.copy()
    depth[::7, ::5] = np.nan  # holes as NaN too, not only zeros
    compiled = pp.observed_cloud(depth, prep.cloud_intrinsics)
    monkeypatch.setattr(native, "_library", lambda: None)
    reference = pp.observed_cloud(depth, prep.cloud_intrinsics)
    assert len(reference) > 1000
    np.testing.assert_array_equal(compiled, reference)


def test_a_cloud_spread_over_100_m_falls_back_to_numpy() -> None:
    """The compiled loop refuses column grids above 2^24 cells (status TOO_LARGE); the numpy passes answer."""
    plane = np.column_stack([np.linspace(-0.1, 0.1, 400), np.zeros(400), np.full(400, 0.5)])
    far = np.array([[50.0, 50.0, 0.5], [-50.0, -50.0, 3.0]])  # (100 m / 2 cm)^2 = 25 M columns
    grasps = _top(_recorded(FRAMES[0]), 20)
    cloud = np.concatenate([plane, far])
    rows = np.ascontiguousarray(cloud.T)
    low, high = rows.min(axis=1), rows.max(axis=1)
    assert native.grasp_collision_counts(
        rows, low, high - low, 0.005, grasps.rotations, grasps.translations, grasps.widths, grasps.depths,
        (0.02, 0.01, 0.02, 0.01, 0.05),
    ) is None  # fmt: skip
    _assert_same(cloud, grasps, SERVICE_GRIPPER, voxel_size=0.005)
