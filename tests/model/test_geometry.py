"""Rotation parameterisation, two-finger symmetry and intrinsics scaling."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry import angles_to_rotation, rotation_angle_between, rotation_to_angles
from model.types import CameraIntrinsics, InputError


def test_theta_gamma_beta_round_trip() -> None:
    rng = np.random.default_rng(0)
    theta = rng.uniform(0, np.pi, 500)
    gamma = rng.uniform(-1.4, 1.4, 500)
    beta = rng.uniform(-1.4, 1.4, 500)
    rot = angles_to_rotation(theta, gamma, beta)
    assert np.allclose(rot @ np.transpose(rot, (0, 2, 1)), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(rot), 1.0)
    t2, g2, b2 = rotation_to_angles(rot)
    assert np.allclose(t2, theta) and np.allclose(g2, gamma) and np.allclose(b2, beta)


def test_two_finger_flip_is_the_same_grasp() -> None:
    theta, gamma, beta = np.array([0.3]), np.array([0.4]), np.array([-0.2])
    rot = angles_to_rotation(theta, gamma, beta)
    flipped = angles_to_rotation(theta + np.pi, -gamma, -beta)
    # (θ + π, −γ, −β) is R · diag(1, −1, −1): same approach axis, fingers swapped.
    assert np.allclose(flipped, rot * np.array([1.0, -1.0, -1.0]))
    assert np.allclose(flipped[0][:, 0], rot[0][:, 0])
    # Decoding the flipped matrix gives back the canonical angles.
    t2, g2, b2 = rotation_to_angles(flipped)
    assert np.allclose([t2[0], g2[0], b2[0]], [0.3, 0.4, -0.2])
    assert rotation_angle_between(rot, flipped)[0, 0] == pytest.approx(0.0, abs=1e-6)
    assert rotation_angle_between(rot, flipped, symmetric=False)[0, 0] == pytest.approx(np.pi, abs=1e-6)


def test_top_down_grasp_approaches_along_camera_z() -> None:
    rot = angles_to_rotation(np.array([0.0]), np.array([0.0]), np.array([0.0]))[0]
    assert np.allclose(rot[:, 0], [0, 0, 1])  # approach
    assert np.allclose(rot[:, 1], [1, 0, 0])  # closing along image u


def test_intrinsics_scale_with_resize() -> None:
    k = CameraIntrinsics(600.0, 610.0, 639.5, 359.5)
    half = k.scaled(0.5, 0.5)
    # The image centre stays the image centre: pixel-centre convention.
    assert (half.fx, half.fy) == (300.0, 305.0)
    assert half.cx == pytest.approx(319.5) and half.cy == pytest.approx(179.5)
    # A 3-D point projects to the same relative image position before and after.
    p = np.array([0.1, -0.05, 0.8])
    u = k.fx * p[0] / p[2] + k.cx
    u_half = half.fx * p[0] / p[2] + half.cx
    assert (u_half + 0.5) == pytest.approx((u + 0.5) * 0.5)


@pytest.mark.parametrize(
    ("value", "field"),
    [
        ({"fx": 0, "fy": 1, "cx": 1, "cy": 1}, "intrinsics.fx"),
        ({"fx": 1, "fy": float("nan"), "cx": 1, "cy": 1}, "intrinsics.fy"),
        ({"fx": 1, "fy": 1, "cx": 1}, "intrinsics.cy"),
        ([[1, 0], [0, 1]], "intrinsics"),
        (None, "intrinsics"),
    ],
)
def test_bad_intrinsics_name_the_field(value, field) -> None:
    with pytest.raises(InputError) as err:
        CameraIntrinsics.from_any(value)
    assert err.value.field == field
