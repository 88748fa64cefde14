"""Antipodal labels on a box of known size, and collision labels with the table and a neighbour."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from training.labels.antipodal import WIDTH_MARGIN, ObjectGrasps, antipodal_grasps
from training.labels.collision import scene_collision_labels, table_collisions

BOX = (0.03, 0.05, 0.12)  # the 0.12 side is wider than the gripper opens


@pytest.fixture(scope="module")
def box_labels() -> ObjectGrasps:
    return antipodal_grasps(trimesh.creation.box(BOX), num_points=200, seed=3)


def test_box_grasps_are_antipodal_across_faces(box_labels: ObjectGrasps) -> None:
    lab = box_labels
    assert len(lab) > 50
    contact = lab.widths - WIDTH_MARGIN
    # Pairs from the exact inward normal are perfectly antipodal (μ = 0); jittered rays tilt up to 15°.
    exact = lab.friction < 1e-6
    assert exact.sum() > 0.3 * len(lab)
    assert np.all(lab.friction <= np.tan(np.deg2rad(15.0)) + 1e-6)
    axis = np.abs(lab.closing_axes[exact]).argmax(axis=1)
    assert set(axis.tolist()) <= {0, 1}  # never across the 12 cm side
    assert np.allclose(np.abs(lab.closing_axes[exact]).max(axis=1), 1.0, atol=1e-6)
    assert np.allclose(contact[exact], np.array(BOX)[axis], atol=1e-5)  # width = the box's size (+ margin)
    # Grasp points lie midway between the faces, approaches are unit and ⊥ to the closing axis.
    assert np.allclose(lab.points[exact][np.arange(exact.sum()), axis], 0, atol=1e-5)
    assert np.allclose(np.einsum("pad,pd->pa", lab.approaches, lab.closing_axes), 0, atol=1e-5)
    rot = lab.rotations()
    assert np.allclose(rot.transpose(0, 1, 3, 2) @ rot, np.eye(3), atol=1e-5)
    assert np.allclose(np.linalg.det(rot), 1.0, atol=1e-5)


def test_self_collision_palm(box_labels: ObjectGrasps) -> None:
    # Approaching along the box's long side from a grasp point deep inside puts the palm into the box.
    lab = box_labels
    rot = lab.rotations()
    along_long = np.abs(rot[..., 2, 0]) > 0.99  # approach ∥ box z (12 cm)
    centre = np.abs(lab.points[:, 2]) < 0.01
    deep = along_long & centre[:, None]
    assert deep.any()
    assert lab.self_collision[deep].all()
    assert not lab.self_collision.all()


def test_save_load_round_trip(box_labels: ObjectGrasps, tmp_path) -> None:
    path = tmp_path / "grasp_label" / "007_labels.npz"
    box_labels.save(path)
    back = ObjectGrasps.load(path)
    for name in ObjectGrasps.__dataclass_fields__:
        assert np.array_equal(getattr(back, name), getattr(box_labels, name)), name
    path.write_bytes(b"not a zip")
    with pytest.raises(Exception, match="007_labels.npz"):
        ObjectGrasps.load(path)


def test_table_collision_analytic() -> None:
    down = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])  # columns: approach −z, closing +x
    assert np.allclose(down[:, 0], [0, 0, -1]) and np.allclose(down[:, 1], [1, 0, 0])
    assert np.isclose(np.linalg.det(down), 1.0)
    centers = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.05], [0.0, 0.0, 0.005]])
    rot = np.stack([down, down, down])
    widths = np.full(3, 0.05)
    depths = np.array([0.01, 0.04, 0.06])
    hit = table_collisions(centers, rot, widths, depths)
    # Fingertips at z = 0.05 − depth: only depth 0.06 reaches below the table for the first two.
    assert hit[0].tolist() == [False, False, True]
    # A grasp point 5 mm above the table: even 1 cm deep fingertips go through it.
    assert hit[2].all()
    up = down @ np.diag([-1.0, 1.0, -1.0])  # approach +z from under the table: the palm is below z = 0
    assert table_collisions(np.array([[0.0, 0.0, 0.01]]), up[None], widths[:1], depths).all()


def test_scene_collision_labels_table_and_neighbour(box_labels: ObjectGrasps) -> None:
    lab = box_labels
    mesh = trimesh.creation.box(BOX)
    cloud = np.asarray(trimesh.sample.sample_surface(mesh, 3000, seed=1)[0])
    resting = np.eye(4)
    resting[2, 3] = BOX[2] / 2  # standing on the table
    alone = scene_collision_labels([lab], resting[None], [cloud])[0]
    assert alone.shape == lab.grid_shape
    assert np.all(alone >= lab.self_collision)  # the scene only adds collisions
    rot = lab.rotations()
    centre_z = lab.points[:, 2] + resting[2, 3]
    # Approach pointing up (palm below the grasp point) near the table top: through the table.
    upward = (rot[..., 2, 0] > 0.7) & (centre_z[:, None] < 0.03)
    assert upward.any() and alone[upward].all()
    free_alone = ~alone
    assert free_alone.any()
    # A second box right beside the first blocks more grasps.
    beside = resting.copy()
    beside[0, 3] = BOX[0] + 0.004
    both = scene_collision_labels([lab, lab], np.stack([resting, beside]), [cloud, cloud])
    assert np.all(both[0] >= alone)
    assert both[0].sum() > alone.sum()
