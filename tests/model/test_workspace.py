"""Workspace options: ``workspace="auto"`` (the support surface) and the metric ROI box, on analytic scenes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from e3grasp_client.grasps import Grasps

from model.detector import GraspDetector
from model.postprocess import postprocess
from model.types import CameraIntrinsics, DetectOptions, InputError
from model.workspace import (
    MIN_AUTO_GRASPS,
    AutoWorkspace,
    _inside_convex,
    auto_workspace,
    base_up_in_camera,
    fit_support_plane,
)
from tests.box_scene import look_down_pose, render_boxes, world_to_camera

K = CameraIntrinsics(300.0, 300.0, 159.5, 119.5)
SIZE = (320, 240)
POSE = look_down_pose(0.6)  # the table top (world z = 0) is 0.6 m below the camera
TABLE = (-0.5, -0.5, -0.4, 0.12, 0.5, 0.0)  # its edge at x = 0.12 m
FLOOR = (-2.0, -2.0, -0.45, 2.0, 2.0, -0.4)
ON_TABLE = (-0.08, -0.03, 0.0, -0.02, 0.03, 0.06)
BEYOND_EDGE = (0.20, -0.03, -0.4, 0.26, 0.03, 0.03)  # stands on the floor, its top 3 cm above the table
AT_BORDER = (-0.40, -0.03, 0.0, -0.25, 0.03, 0.05)  # on the table but leaves the image (u < 0)


def top_down(x: float, y: float, z: float, score: float, width: float = 0.08) -> Grasps:
    """A grasp approaching along world −z at world (x, y, z), closing along world x (camera frame)."""
    world = np.stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], axis=1)
    rotation = POSE[:3, :3].T @ world
    t = world_to_camera(np.array([[x, y, z]]), POSE)
    return Grasps([score], [width], t, rotation[None], depths=[0.02])


@pytest.fixture(scope="module")
def scene() -> np.ndarray:
    depth, _ = render_boxes([FLOOR, TABLE, ON_TABLE, BEYOND_EDGE, AT_BORDER], POSE, K, SIZE)
    return depth.astype(np.float32)


def candidates() -> Grasps:
    # Each 1 cm below its box's top, jaws 8 cm apart around a 6 cm box: free of collisions, not empty.
    return Grasps.concatenate(
        [top_down(-0.05, 0.0, 0.05, 0.9), top_down(0.23, 0.0, 0.02, 0.8), top_down(-0.31, 0.0, 0.04, 0.7, 0.18)]
    )


def test_the_support_plane_is_the_table_and_ends_at_its_edge(scene: np.ndarray) -> None:
    plane = fit_support_plane(scene, K)
    assert plane is not None
    up = POSE[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert float(plane.normal @ up) > 0.999 and plane.offset == pytest.approx(0.6, abs=2e-3)
    edge_points = world_to_camera(np.array([[0.10, 0.0, 0.0], [0.14, 0.0, 0.0], [0.20, 0.0, 0.0]]), POSE)
    assert plane.inside_extent(edge_points).tolist() == [True, True, False]  # 3 cm margin past the edge


def test_auto_keeps_grasps_on_the_table_and_drops_those_beyond_its_edge(scene: np.ndarray) -> None:
    options = DetectOptions(max_width=0.2, workspace="none")
    everything = postprocess(candidates(), scene, K, K, options)
    assert everything.scores.tolist() == pytest.approx([0.9, 0.8, 0.7])  # all three are valid grasps
    warnings: list[str] = []
    kept = postprocess(candidates(), scene, K, K, options.with_updates(workspace="auto"), warnings=warnings)
    # The box beyond the table's edge and the one leaving the image are not on the support surface.
    assert kept.scores.tolist() == pytest.approx([0.9]) and warnings == []


def test_auto_keeps_everything_and_warns_without_a_support_plane() -> None:
    rng = np.random.default_rng(0)
    clutter = rng.uniform(0.4, 1.0, size=(SIZE[1], SIZE[0])).astype(np.float32)  # no plane holds 15 %
    assert auto_workspace(clutter, K) is None
    warnings: list[str] = []
    options = DetectOptions(collision_check=False, max_width=0.2, workspace="auto")
    kept = postprocess(candidates(), clutter, K, K, options, warnings=warnings)
    assert len(kept) == 3 and len(warnings) == 1 and "workspace auto" in warnings[0]


def test_the_detector_reports_the_auto_warning() -> None:
    detector = GraspDetector.random_init("tiny", input_size=(160, 96))
    rgb = np.zeros((96, 160, 3), np.uint8)
    depth = (np.random.default_rng(1).uniform(0.4, 1.0, (96, 160)) * 1000).astype(np.uint16)
    k = {"fx": 150, "fy": 150, "cx": 80, "cy": 48}
    plain = detector.detect(rgb, depth, k, 0.001, DetectOptions(workspace="none"))
    auto = detector.detect(rgb, depth, k, 0.001, DetectOptions(workspace="auto"))
    assert not any("workspace" in w for w in plain.warnings)
    assert any("workspace auto" in w for w in auto.warnings)
    assert auto.options.summary()["workspace"] == "auto"


def test_auto_is_the_default_and_none_turns_it_off() -> None:
    assert DetectOptions().workspace == "auto"
    assert DetectOptions.from_mapping({}).workspace == "auto"  # a request that omits the field
    assert DetectOptions.from_mapping({"workspace": "none"}).workspace == "none"


def test_a_pile_reaching_the_image_border_still_yields_grasps() -> None:
    # A cluttered pile on the table runs off the image's left edge, so auto counts it as leaving the view;
    # with nothing else on the table auto would leave no grasp, and must not: the pile's grasps come back.
    # A slab with two blocks on it; their sides, seen at the image's edge, join them to the slab.
    pile = [
        (-0.60, -0.10, 0.0, -0.20, 0.10, 0.03),
        (-0.30, -0.03, 0.03, -0.24, 0.03, 0.09),
        (-0.45, -0.03, 0.03, -0.39, 0.03, 0.08),
    ]
    depth, _ = render_boxes([FLOOR, TABLE, *pile], POSE, K, SIZE)
    assert np.count_nonzero(depth[:, :2] < 0.59) > 0  # the pile touches the left image border
    on_pile = Grasps.concatenate([top_down(-0.27, 0.0, 0.08, 0.9), top_down(-0.42, 0.0, 0.07, 0.6)])
    workspace = auto_workspace(depth, K)
    assert workspace is not None  # the table is found: this is not the no-plane case ...
    assert not workspace.keep(on_pile).any()  # ... and the filter alone would keep nothing
    options = DetectOptions(max_width=0.2)
    plain = postprocess(on_pile, depth, K, K, options.with_updates(workspace="none"))
    assert len(plain) >= 1
    warnings: list[str] = []
    kept = postprocess(on_pile, depth, K, K, options, warnings=warnings)  # the default: auto
    assert kept.scores.tolist() == pytest.approx(plain.scores.tolist())
    assert len(warnings) == 1 and "workspace auto" in warnings[0] and "image border" in warnings[0]


def test_auto_ranks_what_stands_on_the_surface_first_and_never_empties_the_answer(scene: np.ndarray) -> None:
    options = DetectOptions(max_width=0.2, max_grasps=3)
    warnings: list[str] = []
    # Only off-surface candidates (beyond the edge, leaving the image): all come back, with a warning.
    off = candidates()[np.array([1, 2])]
    assert postprocess(off, scene, K, K, options, warnings=warnings).scores.tolist() == pytest.approx([0.8, 0.7])
    assert len(warnings) == 1
    # One grasp on the surface is enough (MIN_AUTO_GRASPS = 1): the others are dropped, no warning.
    assert MIN_AUTO_GRASPS == 1
    warnings.clear()
    assert postprocess(candidates(), scene, K, K, options, warnings=warnings).scores.tolist() == pytest.approx([0.9])
    assert warnings == []


@pytest.mark.parametrize("use_native", [True, False])
def test_the_extent_test_matches_opencv_point_polygon_test(use_native: bool) -> None:
    rng = np.random.default_rng(3)
    hull = cv2.convexHull(rng.normal(size=(40, 2)).astype(np.float32)).reshape(-1, 2)
    points = rng.uniform(-3.0, 3.0, size=(2000, 2))
    contour = hull.reshape(-1, 1, 2)
    for margin in (0.0, 0.3):
        expected = [cv2.pointPolygonTest(contour, (float(x), float(y)), True) >= -margin for x, y in points]
        # Points within float32 rounding of the boundary may go either way.
        got = _inside_convex(points, hull.astype(np.float64), margin, use_native=use_native)
        distance = np.array([cv2.pointPolygonTest(contour, (float(x), float(y)), True) for x, y in points])
        decided = np.abs(distance + margin) > 1e-5
        assert np.array_equal(got[decided], np.array(expected)[decided])


def test_the_compiled_extent_test_decides_as_the_numpy_reference() -> None:
    from model import native

    if not native.available():
        pytest.skip("this install has no compiled kernels")
    rng = np.random.default_rng(11)
    cases = 0
    for n_vertices in (0, 1, 2, 3, 5, 40, 200):
        for clockwise in (False, True):
            hull = rng.normal(size=(max(n_vertices, 1), 2))
            if n_vertices >= 3:
                hull = cv2.convexHull(hull.astype(np.float32), clockwise=clockwise).reshape(-1, 2).astype(np.float64)
            hull = hull[:n_vertices]
            # Points on the vertices and on the edges' midpoints sit exactly on the boundary.
            boundary = np.concatenate([hull, (hull + np.roll(hull, -1, axis=0)) / 2]) if len(hull) else hull
            points = np.concatenate([rng.uniform(-3.0, 3.0, size=(500, 2)), boundary])
            for margin in (0.0, 0.05, 0.5):
                got = _inside_convex(points, hull, margin)
                assert np.array_equal(got, _inside_convex(points, hull, margin, use_native=False))
                cases += int(got.any()) + int((~got).any())
    assert cases > 40  # both verdicts occur in most cases


def test_auto_at_a_higher_resolution_decides_as_at_320_px() -> None:
    # The service passes a ~320-px-wide cloud; the baseline passes the caller's full frame: auto works on
    # every s-th pixel (at most 320 px wide), so a 4x frame gives the same plane and the same grasps.
    k4 = CameraIntrinsics(4 * K.fx, 4 * K.fy, 4 * K.cx + 1.5, 4 * K.cy + 1.5)
    depth4, _ = render_boxes([FLOOR, TABLE, ON_TABLE, BEYOND_EDGE, AT_BORDER], POSE, k4, (4 * SIZE[0], 4 * SIZE[1]))
    workspace = auto_workspace(depth4.astype(np.float32), k4)
    assert workspace is not None and workspace.things.shape[1] <= 320
    assert workspace.plane.offset == pytest.approx(0.6, abs=2e-3)
    assert workspace.keep(candidates()).tolist() == [True, False, False]


def test_workspace_box_in_the_camera_and_the_base_frame(scene: np.ndarray) -> None:
    options = DetectOptions(max_width=0.2, workspace="none")
    # Camera frame: x right; the first grasp is at x = -0.05 m, the second at 0.23 m, the third at -0.31 m.
    box = (-0.1, -0.2, 0.0, 0.3, 0.2, 1.0)
    kept = postprocess(candidates(), scene, K, K, options.with_updates(workspace_box=box))
    assert kept.scores.tolist() == pytest.approx([0.9, 0.8])
    # Base frame = the world of the scene (extrinsics are camera-to-base): only what is above the table top.
    base_box = (-0.5, -0.5, 0.035, 0.5, 0.5, 0.5)
    in_base = options.with_updates(workspace_box=base_box, workspace_box_frame="base", extrinsics=POSE)
    assert postprocess(candidates(), scene, K, K, in_base).scores.tolist() == pytest.approx([0.9, 0.7])


def test_workspace_options_are_validated() -> None:
    with pytest.raises(InputError, match="options.workspace"):
        DetectOptions(workspace="table")
    with pytest.raises(InputError, match="options.rank"):
        DetectOptions(rank="best")
    with pytest.raises(InputError, match="options.workspace_box"):
        DetectOptions(workspace_box=(0.0, 0.0, 0.0, 1.0, 1.0))
    with pytest.raises(InputError, match="options.workspace_box"):
        DetectOptions(workspace_box=(0.0, 0.0, 1.0, 1.0, 1.0, 0.5))
    with pytest.raises(InputError, match="options.workspace_box_frame"):
        DetectOptions(workspace_box=(0.0, 0.0, 0.0, 1.0, 1.0, 1.0), workspace_box_frame="base")
    assert DetectOptions.from_mapping({"workspace_box": [0, 0, 0, 1, 1, 1]}).workspace_box == (0, 0, 0, 1, 1, 1)


def test_with_extrinsics_the_support_plane_faces_up_even_when_a_wall_is_bigger() -> None:
    pose = look_down_pose(0.5, tilt_deg=60.0)  # 30° below the horizon, looking towards world +y
    wall = (-2.0, 0.8, -0.5, 2.0, 0.85, 2.0)
    table = (-0.25, 0.2, -0.5, 0.25, 0.75, 0.0)
    depth, ids = render_boxes([wall, table], pose, K, SIZE)
    assert np.count_nonzero(ids == 0) > np.count_nonzero(ids == 1)  # the wall fills more of the image
    up_in_camera = pose[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    without = fit_support_plane(depth, K)
    with_up = fit_support_plane(depth, K, up=base_up_in_camera(pose))
    assert without is not None and abs(float(without.normal @ up_in_camera)) < 0.1  # the wall
    assert with_up is not None and float(with_up.normal @ up_in_camera) > 0.999  # the table
    assert with_up.offset == pytest.approx(0.5, abs=2e-3)


def _noisy_scenes() -> list[tuple[np.ndarray, np.ndarray | None]]:
    """Depth maps with noise, holes, NaN/inf and tilted or missing tables, each with an up direction or None."""
    rng = np.random.default_rng(7)
    maps: list[tuple[np.ndarray, np.ndarray | None]] = []
    for trial in range(6):
        pose = look_down_pose(0.5 + 0.1 * trial)
        boxes = [FLOOR, TABLE, ON_TABLE, BEYOND_EDGE, AT_BORDER][: 2 + trial % 4]
        depth, _ = render_boxes(boxes, pose, K, SIZE)
        depth = depth.astype(np.float32) + rng.normal(0, 0.002 * (trial % 3), SIZE[::-1]).astype(np.float32)
        holes = rng.random(SIZE[::-1]) < 0.05 * trial
        depth[holes] = (0.0, np.nan, np.inf, -1.0)[trial % 4]
        up = None if trial % 2 else -pose[2, :3]
        maps.append((depth, up))
    maps.append((rng.uniform(0.3, 1.5, SIZE[::-1]).astype(np.float32), None))  # no plane at all
    return maps


def test_the_compiled_workspace_decides_exactly_as_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    """The kernels of model.native compute the numpy steps' float32 expressions in order: the same plane and maps."""
    from model import native

    if not native.available():
        pytest.skip("this install has no compiled kernels")
    library = native._library
    planes = kept = 0
    rng = np.random.default_rng(5)
    for depth, up in _noisy_scenes():
        for width in (SIZE[0], SIZE[0] * 2):  # the 320-px work map, and one subsampled from a 640-px map
            image = cv2.resize(depth, (width, width * SIZE[1] // SIZE[0]), interpolation=cv2.INTER_NEAREST)
            f = width / SIZE[0]
            k = CameraIntrinsics(K.fx * f, K.fy * f, K.cx * f, K.cy * f)
            compiled = auto_workspace(image, k, up=up)
            monkeypatch.setattr(native, "_library", lambda: None)
            reference = auto_workspace(image, k, up=up)
            monkeypatch.setattr(native, "_library", library)
            assert (compiled is None) == (reference is None)
            if compiled is None or reference is None:
                continue
            planes += 1
            np.testing.assert_array_equal(compiled.plane.normal, reference.plane.normal)
            assert compiled.plane.offset == reference.plane.offset
            np.testing.assert_array_equal(compiled.plane.origin, reference.plane.origin)
            np.testing.assert_array_equal(compiled.plane.hull, reference.plane.hull)
            np.testing.assert_array_equal(compiled.things, reference.things)
            kept += _compare_keep(compiled, image, k, rng)
    assert planes >= 8  # most scenes have a table: the comparison covered the whole fit
    assert kept > 0  # and some grasps stood on it


def _compare_keep(workspace: AutoWorkspace, depth: np.ndarray, k: CameraIntrinsics, rng: np.random.Generator) -> int:
    """The compiled keep equals the numpy one on grasp centres near the surface, off it, off the image and behind."""
    v, u = np.nonzero(depth > 0)
    pick = rng.choice(len(u), size=min(len(u), 400), replace=False)
    z = depth[v[pick], u[pick]].astype(np.float64) - rng.uniform(-0.01, 0.06, size=len(pick))  # into and above
    with np.errstate(invalid="ignore"):  # the noisy scenes hold infinite depths: NaN centres, never kept
        centres = np.stack([(u[pick] - k.cx) / k.fx * z, (v[pick] - k.cy) / k.fy * z, z], axis=1)
    strays = rng.normal(0.0, 1.0, size=(100, 3))  # off the image, behind the camera
    t = np.concatenate([centres, strays, [[0.0, 0.0, 0.0]]])
    grasps = Grasps(np.ones(len(t)), np.full(len(t), 0.05), t, np.tile(np.eye(3), (len(t), 1, 1)))
    got = workspace.keep(grasps)
    np.testing.assert_array_equal(got, workspace.keep(grasps, use_native=False))
    return int(got.sum())


def test_the_workspace_kernels_refuse_inconsistent_arrays() -> None:
    from model import native

    if not native.available():
        pytest.skip("this install has no compiled kernels")
    depth = np.full((20, 30), 0.5, np.float32)
    rays = np.zeros(30, np.float32), np.zeros(20, np.float32)
    with pytest.raises(ValueError, match="ray_x"):
        native.plane_band(depth, rays[1], rays[1], np.array([0, 0, 1.0]), -0.5, 0.01)
    with pytest.raises(ValueError, match="triplets"):
        native.plane_ransac(depth, *rays, 100, np.zeros((5, 2), np.int64), None, 0.8, 0.01, 1, 8)
    with pytest.raises(ValueError, match="bad argument"):  # more sample points than valid pixels
        native.plane_ransac(depth, *rays, 700, np.zeros((5, 3), np.int64), None, 0.8, 0.01, 1, 8)
    with pytest.raises(ValueError, match="bad argument"):  # a triplet index past the sample
        native.plane_ransac(depth, *rays, 100, np.full((5, 3), 100, np.int64), None, 0.8, 0.01, 1, 8)
    labels = np.zeros((20, 30), np.int32)
    labels[3, 3] = 5
    with pytest.raises(ValueError, match="bad argument"):  # a label past the count
        native.standing_labels(labels, depth, 2, 1.0, 1e-4, 2)
    with pytest.raises(ValueError, match="bad argument"):  # the label covers 1 pixel, not 10
        native.region_moments(labels, 5, depth, *rays, 10, 1)
    with pytest.raises(ValueError, match="hull"):
        native.inside_convex(np.zeros((4, 2)), np.zeros((5, 3)), 1.0, 0.01)
    with pytest.raises(ValueError, match="basis"):
        plane = (np.zeros(3), 0.0, np.zeros(3), np.zeros((3, 3)), np.zeros((4, 2)))
        native.workspace_keep(np.zeros((2, 3)), (1.0, 1.0, 0.0, 0.0), np.zeros((4, 4), bool), plane, 0.01, 1.0, 0.03)
