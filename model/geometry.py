"""Grasp rotation parameterisation (θ, γ, β) and pinhole camera geometry.

E3GNet (and HGGD before it) factor a grasp rotation in the camera frame as

    R = R0(θ) · Rz(γ) · Ry(β)

where R0(θ) is the "top-down" grasp whose approach axis (gripper x) is the camera's +z and whose
closing axis (gripper y) lies in the image plane at angle θ from the image's u axis; γ then tilts the
approach inside the approach–closing plane (rotation about gripper z) and β tilts it inside the
approach–height plane (rotation about gripper y). GraspNet gripper axes: x approach, y closing,
z = x × y. A two-finger gripper is symmetric: (θ, γ, β) and (θ + π, −γ, −β) are the same grasp
(R · diag(1, −1, −1)), so θ is canonicalised to [0, π).

All functions are vectorised over a leading batch dimension and work for numpy arrays and torch
tensors where noted.
"""

from __future__ import annotations

import numpy as np
import torch

TWO_PI = 2.0 * np.pi


def base_rotation(theta: np.ndarray) -> np.ndarray:
    """R0(θ): approach along camera +z, closing axis (cos θ, sin θ, 0).

    Args:
        theta: (N,) in-plane angles (rad).

    Returns:
        (N, 3, 3) rotation matrices (columns: approach, closing, height).
    """
    theta = np.asarray(theta, dtype=np.float64).reshape(-1)
    c, s = np.cos(theta), np.sin(theta)
    zeros, ones = np.zeros_like(c), np.ones_like(c)
    # columns x = (0, 0, 1), y = (c, s, 0), z = x × y = (−s, c, 0)
    return np.stack(
        [np.stack([zeros, c, -s], -1), np.stack([zeros, s, c], -1), np.stack([ones, zeros, zeros], -1)], axis=1
    )


def rot_z(angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about z by ``angle`` (rad)."""
    a = np.asarray(angle, dtype=np.float64).reshape(-1)
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], axis=1)


def rot_y(angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about y by ``angle`` (rad)."""
    a = np.asarray(angle, dtype=np.float64).reshape(-1)
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], axis=1)


def angles_to_rotation(theta: np.ndarray, gamma: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """Compose R = R0(θ) · Rz(γ) · Ry(β); all inputs (N,), output (N, 3, 3)."""
    t = np.asarray(theta, dtype=np.float64).reshape(-1)
    g = np.asarray(gamma, dtype=np.float64).reshape(-1)
    b = np.asarray(beta, dtype=np.float64).reshape(-1)
    return rotation_from_trig(np.cos(t), np.sin(t), np.cos(g), np.sin(g), np.cos(b), np.sin(b))


def rotation_from_trig(cos_theta: np.ndarray, sin_theta: np.ndarray, cos_gamma: np.ndarray, sin_gamma: np.ndarray,
                       cos_beta: np.ndarray, sin_beta: np.ndarray) -> np.ndarray:  # fmt: skip
    """:func:`angles_to_rotation` from the angles' cosines and sines (each (N,) float64).

    The product written out entry by entry (R0 has rows (0, c, −s), (0, s, c), (1, 0, 0)): a few whole-array
    operations instead of two stacks of 3×3 matrix products, ~10× cheaper for the decoder's 512 grasps.
    """
    ct, st, cg, sg, cb, sb = cos_theta, sin_theta, cos_gamma, sin_gamma, cos_beta, sin_beta
    sg_cb, sg_sb = sg * cb, sg * sb
    out = np.empty((len(ct), 3, 3))
    out[:, 0, 0] = ct * sg_cb + st * sb
    out[:, 0, 1] = ct * cg
    out[:, 0, 2] = ct * sg_sb - st * cb
    out[:, 1, 0] = st * sg_cb - ct * sb
    out[:, 1, 1] = st * cg
    out[:, 1, 2] = st * sg_sb + ct * cb
    out[:, 2, 0] = cg * cb
    out[:, 2, 1] = -sg
    out[:, 2, 2] = cg * sb
    return out


def rotation_to_angles(rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Invert :func:`angles_to_rotation` with θ canonicalised to [0, π).

    The closing axis c = R[:, 1] has camera components (cos γ cos θ, cos γ sin θ, −sin γ), and
    M = R0(θ)ᵀ R = Rz(γ) Ry(β) gives β from its third row. A grasp whose approach points away from the
    camera (a_z < 0) has |β| > 90°; such grasps are returned as they are and callers can reject them.

    Args:
        rotations: (N, 3, 3) gripper rotations in the camera frame.

    Returns:
        theta in [0, π), gamma in [−π/2, π/2], beta in (−π, π]; each (N,).
    """
    r = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    closing = r[:, :, 1]
    theta = np.arctan2(closing[:, 1], closing[:, 0])
    # Flip to the canonical half-turn; the flip maps R -> R·diag(1, −1, −1).
    flip = (theta < 0) | (theta >= np.pi)
    theta = np.where(flip, theta + np.pi, theta) % np.pi
    r = np.where(flip[:, None, None], r * np.array([1.0, -1.0, -1.0]), r)
    m = np.transpose(base_rotation(theta), (0, 2, 1)) @ r
    gamma = np.arctan2(-m[:, 0, 1], m[:, 1, 1])
    beta = np.arctan2(-m[:, 2, 0], m[:, 2, 2])
    return theta, gamma, beta


def rotation_angle_between(r1: np.ndarray, r2: np.ndarray, symmetric: bool = True) -> np.ndarray:
    """Geodesic angle (rad) between rotations, optionally the smaller of R2 and its finger flip.

    Args:
        r1: (N, 3, 3) or (3, 3); r2: (M, 3, 3) or (3, 3).

    Returns:
        (N, M) angles.
    """
    a = np.asarray(r1, dtype=np.float64).reshape(-1, 3, 3)
    b = np.asarray(r2, dtype=np.float64).reshape(-1, 3, 3)
    trace = np.einsum("nij,mij->nm", a, b)  # trace(aᵀ b)
    angle = np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))
    if symmetric:
        trace_flip = np.einsum("nij,mij->nm", a, b * np.array([1.0, -1.0, -1.0]))
        angle = np.minimum(angle, np.arccos(np.clip((trace_flip - 1.0) / 2.0, -1.0, 1.0)))
    return angle


def anchor_angles(num: int, limit_deg: float = 90.0) -> np.ndarray:
    """Centres of ``num`` equal bins over [−limit, limit) in radians."""
    limit = np.deg2rad(limit_deg)
    step = 2.0 * limit / num
    return -limit + step * (np.arange(num) + 0.5)


def ray_grid(
    height: int, width: int, fx: torch.Tensor, fy: torch.Tensor, cx: torch.Tensor, cy: torch.Tensor
) -> torch.Tensor:
    """The 2-channel ray grid ((u − cx)/fx, (v − cy)/fy) for a batch of intrinsics.

    Args:
        height, width: image size in pixels.
        fx, fy, cx, cy: (B,) tensors.

    Returns:
        (B, 2, H, W) tensor.
    """
    device, dtype = fx.device, fx.dtype
    u = torch.arange(width, device=device, dtype=dtype).view(1, 1, width)
    v = torch.arange(height, device=device, dtype=dtype).view(1, height, 1)
    x = (u - cx.view(-1, 1, 1)) / fx.view(-1, 1, 1)
    y = (v - cy.view(-1, 1, 1)) / fy.view(-1, 1, 1)
    return torch.stack([x.expand(-1, height, width), y.expand(-1, height, width)], dim=1)


def project_points(points: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Project (N, 3) camera-frame points to (N, 2) pixel coordinates (u, v)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    z = np.where(np.abs(p[:, 2]) < 1e-9, 1e-9, p[:, 2])
    return np.stack([p[:, 0] / z * fx + cx, p[:, 1] / z * fy + cy], axis=1)


def depth_to_points(depth_m: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Back-project a metric depth image (H, W) to an (H, W, 3) point map (invalid pixels give z = 0)."""
    h, w = depth_m.shape
    u = np.arange(w, dtype=np.float64)[None, :]
    v = np.arange(h, dtype=np.float64)[:, None]
    z = depth_m.astype(np.float64)
    return np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1)
