"""Force-closure verdicts on analytic shapes (training/eval/force_closure.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from e3grasp_client.grasps import Grasps

from training.eval.force_closure import MU_GRID, find_contacts, force_closure_quality, quality_from_angles
from training.eval.primitives import box_surface, cylinder_surface

# Top-down gripper over a box standing on z = 0: approach -z, closing +x, z_g = x_g × y_g = -y.
TOP_DOWN = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def _about_approach(angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])
    return TOP_DOWN @ rx


@pytest.fixture(scope="module")
def box() -> tuple[np.ndarray, np.ndarray]:
    points, normals = box_surface((0.04, 0.06, 0.10), spacing=0.001)
    return points + [0.0, 0.0, 0.05], normals


def _top_grasp(angles_deg: list[float], width: float = 0.08, depth: float = 0.03) -> Grasps:
    n = len(angles_deg)
    rotations = np.stack([_about_approach(a) for a in angles_deg])
    return Grasps(np.ones(n), np.full(n, width), np.tile([0.0, 0.0, 0.10], (n, 1)), rotations, depths=depth)


def test_box_quality_follows_the_friction_cone(box: tuple[np.ndarray, np.ndarray]) -> None:
    # graspnetAPI 1.2.11 on the same box (eval-anchors §9): smallest grid μ >= tan(angle).
    angles = [0, 10, 20, 25, 30, 35, 40, 44, 46, 50, 52]
    expected = [0.2, 0.2, 0.4, 0.6, 0.6, 0.8, 1.0, 1.0, 1.2, 1.2, -1.0]
    quality = force_closure_quality(*box, _top_grasp(angles), contact_radius=0.0015)
    assert quality.tolist() == expected


def test_box_contacts_lie_on_the_faces(box: tuple[np.ndarray, np.ndarray]) -> None:
    contacts = find_contacts(*box, _top_grasp([0.0]), contact_radius=0.0015)
    assert contacts.found[0]
    # Jaw line at z = 0.10 - 0.03; contacts on the x = ±0.02 faces, normals ±x.
    np.testing.assert_allclose(contacts.points[0], [[-0.02, 0.0, 0.07], [0.02, 0.0, 0.07]], atol=1e-9)
    np.testing.assert_allclose(np.abs(contacts.normals[0]), [[1, 0, 0], [1, 0, 0]], atol=1e-9)
    assert contacts.angles[0] == pytest.approx(0.0, abs=1e-9)


def test_jaws_that_miss_or_are_too_narrow_fail(box: tuple[np.ndarray, np.ndarray]) -> None:
    # Depth 0.11: the jaw line passes 1 cm below the box (no contact); a grasp beside the box
    # closes on nothing; an off-centre grasp only reaches the box with one jaw.
    beside = Grasps([1.0], [0.06], [[0.2, 0.0, 0.1]], [TOP_DOWN], depths=[0.03])
    below = _top_grasp([0.0], depth=0.11)
    one_side = Grasps([1.0], [0.06], [[0.045, 0.0, 0.1]], [TOP_DOWN], depths=[0.03])
    for grasp in (beside, below, one_side):
        assert force_closure_quality(*box, grasp, contact_radius=0.0015).tolist() == [-1.0]


def test_cylinder_chords_match_the_contact_angle() -> None:
    radius = 0.03
    points, normals = cylinder_surface(radius, 0.10, spacing=0.001)
    # Side grasps: approach +y, closing +x; the jaw line at y = e is a chord whose contacts see the
    # surface normal at asin(e / R) from the line.
    rotation = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # x_g = +y, y_g = +x
    offsets = np.array([0.0, 0.003, 0.0134, 0.0172, 0.0201])  # tan(angle) mid-way in the μ bins
    n = len(offsets)
    grasps = Grasps(
        np.ones(n),
        np.full(n, 0.08),
        np.stack([np.zeros(n), offsets - 0.02, np.zeros(n)], axis=1),  # grasp point 2 cm before the chord
        np.tile(rotation, (n, 1, 1)),
        depths=0.02,
    )
    contacts = find_contacts(points, normals, grasps, contact_radius=0.0015)
    np.testing.assert_allclose(contacts.angles, np.arcsin(offsets / radius), atol=0.01)
    expected = quality_from_angles(np.arcsin(offsets / radius))
    assert force_closure_quality(points, normals, grasps, contact_radius=0.0015).tolist() == expected.tolist()
    assert expected.tolist() == [0.2, 0.2, 0.6, 0.8, 1.0]


def test_quality_from_angles_grid_edges() -> None:
    assert MU_GRID == (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
    angles = np.arctan([0.0, 0.2, 0.2001, 1.0, 1.2, 1.21])
    assert quality_from_angles(angles).tolist() == [0.2, 0.2, 0.4, 1.0, 1.2, -1.0]
    assert quality_from_angles(np.array([np.nan])).tolist() == [-1.0]
    # The paper's text grid (0.2 … 1.0) is a parameter away.
    assert quality_from_angles(np.arctan([1.1]), mu_grid=(0.2, 0.4, 0.6, 0.8, 1.0)).tolist() == [-1.0]


def test_bad_model_inputs_name_the_field(box: tuple[np.ndarray, np.ndarray]) -> None:
    points, normals = box
    with pytest.raises(ValueError, match="normals"):
        force_closure_quality(points, normals[:10], _top_grasp([0.0]))
    with pytest.raises(ValueError, match="points"):
        force_closure_quality(points[:, :2], normals[:, :2], _top_grasp([0.0]))
    with pytest.raises(ValueError, match="contact_radius"):
        force_closure_quality(points, normals, _top_grasp([0.0]), contact_radius=0.0)
