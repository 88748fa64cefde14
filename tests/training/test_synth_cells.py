"""Robot-cell scenes (generator v2): every scene part renders, is environment (label 0, heatmap 0) and
counts for collisions; each sensor family changes depth the way that family does."""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import trimesh

from model.config import E3GNetConfig
from training.dataset import GraspNetLayout
from training.synth.camera import look_at
from training.synth.environment import CellMix
from training.synth.generate import SceneGenerator, SynthConfig
from training.synth.objects import ObjectLibrary
from training.synth.scene import TabletopScene
from training.synth.sensors import SENSORS, apply_sensor, sensor_by_name
from training.targets import build_targets

SIZES = {0: (0.04, 0.05, 0.06), 1: (0.03, 0.07, 0.05), 2: (0.05, 0.05, 0.03), 3: (0.06, 0.03, 0.04)}


@pytest.fixture(scope="module")
def object_list(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cells")
    entries = []
    for object_id, size in SIZES.items():
        trimesh.creation.box(size).export(root / f"box{object_id}.stl")
        entries.append(
            {"id": object_id, "name": f"b{object_id}", "source": "file", "file": f"box{object_id}.stl", "scale": 1.0}
            | {"split": "seen"}
        )
    (root / "objects.json").write_text(json.dumps({"objects": entries}))
    return root / "objects.json"


def _only(part: str) -> str:
    """A --mix with just ``part`` switched on (the others off)."""
    return ",".join(f"{f.name}={1.0 if f.name == part else 0.0}" for f in fields(CellMix))


PARTS = {
    "bin": ("bin",),
    "tray": ("tray",),
    "back_wall": ("back_wall",),
    "shelf": ("back_wall", "shelf"),
    "boxes": ("box",),
}


@pytest.mark.parametrize("part", [*PARTS, "finite_table", "robot"])
def test_scene_part_renders_as_unlabelled_environment(part: str, object_list: Path, tmp_path: Path) -> None:
    mix = _only(part) if part != "shelf" else _only("back_wall").replace("shelf=0.0", "shelf=1.0")
    config = SynthConfig(
        out=str(tmp_path), views=3, width=128, height=72, seed=3, mix=mix, objects_per_scene=(2, 3),
        object_list=str(object_list), label_points=60, sensors="realsense_d435_720p",
    )  # fmt: skip
    gen = SceneGenerator(config)
    gen.generate(0)
    info = json.loads((tmp_path / "scenes" / "scene_0000" / "e3grasp_scene.json").read_text())
    for name in PARTS.get(part, ()):
        assert name in info["cell"]["parts"], info["cell"]
    assert info["cell"]["robot"] is (part == "robot")
    ds = GraspNetLayout(tmp_path)
    net = E3GNetConfig().with_input_size(128, 72)
    env_pixels = 0
    for view_id in ds.view_ids(0):
        view = ds.load_view(0, view_id)
        labels = set(np.unique(view.segmentation)) - {0}
        assert labels <= {i + 1 for i in view.object_ids}
        grasps = ds.load_grasps(0, view_id)
        depth = view.depth.astype(np.float32) * view.depth_scale
        targets = build_targets(grasps, depth, view.intrinsics, net, np.random.default_rng(0))
        heat = targets["dense_heat"]
        heat = heat.reshape(heat.shape[-2:])
        # Environment: pixels that have depth, no object label, and are not the table plane.
        h, w = depth.shape
        vv, uu = np.mgrid[0:h, 0:w]
        pts = np.stack([(uu - view.intrinsics.cx) / view.intrinsics.fx, (vv - view.intrinsics.cy) / view.intrinsics.fy,
                        np.ones_like(depth)], -1) * depth[..., None]  # fmt: skip
        plane = view.table_plane
        height_above = np.abs(pts @ plane[:3] + plane[3])
        env = (depth > 0) & (view.segmentation == 0) & (height_above > 0.01)
        env_pixels += int(env.sum())
        # No heatmap on environment cells far from any object (stride-8 cells, a 4-cell margin for the Gaussians).
        stride = net.head.head_stride
        obj = np.zeros(heat.shape, bool)
        ys, xs = np.nonzero(view.segmentation > 0)
        obj[np.clip(ys // stride, 0, heat.shape[0] - 1), np.clip(xs // stride, 0, heat.shape[1] - 1)] = True
        near_obj = np.zeros_like(obj)
        for dy in range(-4, 5):
            for dx in range(-4, 5):
                near_obj |= np.roll(np.roll(obj, dy, 0), dx, 1)
        env_cells = np.zeros(heat.shape, bool)
        ys, xs = np.nonzero(env)
        env_cells[np.clip(ys // stride, 0, heat.shape[0] - 1), np.clip(xs // stride, 0, heat.shape[1] - 1)] = True
        assert heat[env_cells & ~near_obj].max(initial=0.0) < 0.05
        # Labelled grasps are on objects: jaw lines inside some object's bounding sphere.
        if len(grasps):
            jaw = grasps.translations + grasps.depths[:, None] * grasps.approaches
            centres = view.object_poses[:, :3, 3]
            radius = max(np.linalg.norm(s) / 2 for s in SIZES.values())
            assert (np.linalg.norm(jaw[:, None] - centres[None], axis=-1).min(1) <= radius + 1e-6).all()
    if part not in ("finite_table",):
        assert env_pixels > 0, f"{part}: no environment in view"


def test_environment_counts_for_collisions(object_list: Path, tmp_path: Path) -> None:
    """A bin wall beside an object makes its grasps that reach through the wall collide (and no others)."""
    from training.labels.collision import scene_collision_labels
    from training.synth.scene import box_surface_points

    gen = SceneGenerator(SynthConfig(out=str(tmp_path), object_list=str(object_list), label_points=60))
    labels, cloud = gen.labels(0), gen.cloud(0)
    pose = np.eye(4)
    pose[2, 3] = SIZES[0][2] / 2  # standing on the table
    free = scene_collision_labels([labels], pose[None], [cloud])[0]
    # A 1 cm wall 1.2 cm beside the object's +x face.
    wall = box_surface_points(np.array([0.005, 0.2, 0.1])) + [SIZES[0][0] / 2 + 0.017, 0.0, 0.1]
    walled = scene_collision_labels([labels], pose[None], [cloud], obstacles=[wall])[0]
    assert (walled | free).sum() == walled.sum()  # the wall only adds collisions
    assert walled.sum() > free.sum() + 10
    # The new collisions put the gripper on the wall's side: fingers or palm reach past the +x face.
    new = walled & ~free
    points = np.broadcast_to(labels.points[:, None, None, :], (*new.shape, 3))
    closing = np.broadcast_to(labels.closing_axes[:, None, None, :], (*new.shape, 3))
    reach_x = points[..., 0] + np.abs(closing[..., 0]) * labels.widths[:, None, None] / 2
    assert np.median(reach_x[new]) > np.median(reach_x[~walled])


# ---------------------------------------------------------------------------------------------- sensors


@pytest.fixture(scope="module")
def plane_and_box(tmp_path_factory: pytest.TempPathFactory) -> tuple[np.ndarray, object]:
    """An exact render, camera 0.8 m straight above a table with a 10 cm box on it."""
    root = tmp_path_factory.mktemp("sensor")
    (root / "objects.json").write_text(json.dumps({"objects": []}))
    library = ObjectLibrary(root / "cache", root / "objects.json")
    k, height = sensor_by_name("realsense_d435_720p").intrinsics(320)
    with TabletopScene(library, table_rgb=(0.5, 0.5, 0.5)) as scene:
        scene.add_box([0.05, 0.05, 0.05], [0.0, 0.0, 0.05], (0.8, 0.2, 0.2))
        view = scene.render(look_at([0.0, 0.0, 0.8], [0.0, 0.0, 0.0], roll=0.0), k, 320, height)
    return view.depth_m, k


def _box_mask(depth: np.ndarray) -> np.ndarray:
    return (depth > 0) & (depth < 0.78)


def test_active_stereo_noise_grows_with_z_squared_and_shadows_one_side(plane_and_box) -> None:
    depth, k = plane_and_box
    sensor = sensor_by_name("realsense_d435_720p")
    rng = np.random.default_rng(0)
    near = np.full((90, 160), 0.5)
    far = np.full((90, 160), 1.0)

    def spread(z: np.ndarray) -> float:  # σ over frames of one pixel, holes (0) left out
        samples = np.array([apply_sensor(z, k, sensor, np.random.default_rng(s), 0.0)[40, 80] for s in range(300)])
        return float(np.std(samples[samples > 0]))

    std_near, std_far = spread(near), spread(far)
    assert 2.5 < std_far / std_near < 6.0  # (1.0 / 0.5)² = 4
    out = apply_sensor(depth, k, sensor, rng, fill_probability=0.0)
    box = _box_mask(depth)
    rows = np.nonzero(box.any(1))[0][3:-3]
    cols = np.nonzero(box.any(0))[0]
    left = (out[rows, cols[0] - 4 : cols[0]] == 0).sum()
    right = (out[rows, cols[-1] + 1 : cols[-1] + 5] == 0).sum()
    # The imager's shadow falls on one side of the box only: fx·b·(1/0.7 − 1/0.8) ≈ 2 px per row here (less
    # the half-pixel tolerance: 1–2 px),
    # beside random edge dropout on both sides.
    assert max(left, right) > 1.5 * min(left, right)
    assert 0.9 * len(rows) <= max(left, right) <= 4 * len(rows)


def test_structured_light_quantises_depth_and_leaves_projector_holes(plane_and_box) -> None:
    depth, k = plane_and_box
    sensor = sensor_by_name("primesense_carmine")
    tilted = 0.6 + np.linspace(0.0, 0.4, 320)[None, :].repeat(180, 0)
    out = apply_sensor(tilted, k, sensor, np.random.default_rng(1), fill_probability=0.0)
    values = out[out > 0]
    # Disparity steps: a smooth 0.6–1.0 m ramp of 57,600 pixels comes out as a few hundred depth levels
    # (k·(1/0.6 − 1/1.0) with k = f·b / sub-pixel step ≤ 525·0.075/0.05), the steps growing with z.
    levels = np.unique(np.round(values, 7))
    assert len(levels) < 600
    steps = np.diff(levels)
    assert steps[levels[1:] > 0.9].mean() > 1.5 * steps[levels[1:] < 0.7].mean()
    box = _box_mask(depth)
    rows = np.nonzero(box.any(1))[0][3:-3]
    cols = np.nonzero(box.any(0))[0]

    def edge_holes(name: str) -> float:  # invalid pixels in 6-px bands beside the box, over 3 frames
        total = 0
        for seed in range(3):
            out = apply_sensor(depth, k, sensor_by_name(name), np.random.default_rng(seed), fill_probability=0.0)
            total += (out[rows, cols[0] - 6 : cols[0]] == 0).sum() + (out[rows, cols[-1] + 1 : cols[-1] + 7] == 0).sum()
        return total / 3

    # A 75 mm projector casts a wider shadow (≈ 3 px here) than a 50 mm stereo pair (≈ 2 px).
    assert edge_holes("primesense_carmine") > edge_holes("realsense_d435_720p")


def test_time_of_flight_flying_pixels_between_foreground_and_background(plane_and_box) -> None:
    depth, k = plane_and_box
    out = apply_sensor(depth, k, sensor_by_name("azure_kinect_720p"), np.random.default_rng(3), 0.0)
    top, table = depth[_box_mask(depth)].mean(), depth[(depth > 0.79)].mean()
    between = (out > top + 0.01) & (out < table - 0.01)
    assert between.sum() >= 10  # flying pixels
    # They sit at the box outline only, not in the middle of the table or the box top.
    box = _box_mask(depth)
    from scipy.ndimage import binary_dilation, binary_erosion

    outline = binary_dilation(box, iterations=3) & ~binary_erosion(box, iterations=3)
    assert between[~outline].sum() == 0
    # And the noise is small and nearly constant with depth (unlike stereo).
    flat = np.full((60, 80), 1.2)
    noisy = apply_sensor(flat, k, sensor_by_name("azure_kinect_720p"), np.random.default_rng(4), 0.0)
    assert np.median(np.abs(noisy[noisy > 0] - 1.2)) < 0.003


def test_fill_holes_leaves_no_invalid_pixel_where_something_was_hit(plane_and_box) -> None:
    depth, k = plane_and_box
    out = apply_sensor(depth, k, sensor_by_name("phoxi_m"), np.random.default_rng(5), fill_probability=1.0)
    assert (out[depth > 0] > 0).all()
    assert np.abs(out[depth > 0] - depth[depth > 0]).max() < 0.15


def test_every_sensor_profile_gives_valid_intrinsics() -> None:
    for sensor in SENSORS:
        k, h = sensor.intrinsics(320, np.random.default_rng(0))
        assert h % 2 == 0 and 150 <= h <= 260, sensor.name
        assert 0.3 * 320 < k.cx < 0.7 * 320 and 0.3 * h < k.cy < 0.7 * h
        assert k.fx > 100 and k.fy > 100


def test_mix_parsing_names_the_bad_part() -> None:
    assert CellMix.parse("bin=0.5").bin == 0.5
    assert CellMix.parse("none").robot == 0.0
    with pytest.raises(ValueError, match="unknown part 'bins'"):
        CellMix.parse("bins=1")
    with pytest.raises(ValueError, match="robot must be in"):
        CellMix.parse("robot=2")
