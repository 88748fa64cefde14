"""RealSense-like pinhole cameras: intrinsics at any render size, look-at poses, OpenGL matrices.

The D435-like intrinsics are GraspNet-1Billion's RealSense values at 1280×720 (fx 927.17, fy 927.37,
cx 651.32, cy 349.62). Poses are camera→world 4×4 matrices in the OpenCV convention (x right, y down,
z forward); the world is the table frame (table top at z = 0, z up).
"""

from __future__ import annotations

import numpy as np

from model.types import CameraIntrinsics

REALSENSE_1280x720 = (927.17, 927.37, 651.32, 349.62)
NATIVE_SIZE = (1280, 720)
# pybullet TinyRenderer's measured pixel offset for OpenCV intrinsics (data-feasibility.md §3):
# only (0, 1) makes its depth match the analytic depth; the GL-textbook (0.5, 0.5) is off by up to 1 mm.
TINY_RENDERER_OFFSET = (0.0, 1.0)


def realsense_intrinsics(width: int, height: int) -> CameraIntrinsics:
    """GraspNet's RealSense intrinsics rescaled to ``width × height`` (pixel centres at integers)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"size must be positive, got {width}x{height}")
    fx, fy, cx, cy = REALSENSE_1280x720
    sx, sy = width / NATIVE_SIZE[0], height / NATIVE_SIZE[1]
    return CameraIntrinsics(fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5)


def intrinsic_matrix(k: CameraIntrinsics) -> np.ndarray:
    """3×3 K."""
    return np.array([[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """Camera→world pose (OpenCV axes) at ``eye`` looking at ``target``, image 'up' ≈ world +z."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    down = np.array([0.0, 0.0, -1.0])
    y = down - (down @ z) * z
    if np.linalg.norm(y) < 1e-9:  # looking straight down: pick any image 'down'
        y = np.array([0.0, 1.0, 0.0]) - z[1] * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose


def sample_camera_poses(
    rng: np.random.Generator,
    count: int,
    target: np.ndarray,
    elevation_deg: tuple[float, float] = (35.0, 70.0),
    radius_m: tuple[float, float] = (0.45, 0.65),
    roll_deg: float = 10.0,
    target_jitter_m: float = 0.03,
) -> np.ndarray:
    """``count`` camera→world poses on a hemisphere cap around ``target``, azimuths spread evenly."""
    start = rng.uniform(0, 2 * np.pi)
    poses = []
    for i in range(count):
        azimuth = start + 2 * np.pi * i / count + rng.uniform(-0.3, 0.3) * np.pi / max(count, 1)
        elevation = np.deg2rad(rng.uniform(*elevation_deg))
        radius = rng.uniform(*radius_m)
        aim = np.asarray(target, float) + rng.uniform(-target_jitter_m, target_jitter_m, 3) * [1, 1, 0.3]
        eye = aim + radius * np.array(
            [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
        )
        poses.append(look_at(eye, aim, np.deg2rad(rng.uniform(-roll_deg, roll_deg))))
    return np.stack(poses)


def sample_cell_cameras(
    rng: np.random.Generator,
    count: int,
    target: np.ndarray,
    distance_m: tuple[float, float] = (0.3, 1.3),
    tilt_deg: tuple[float, float] = (0.0, 60.0),
    facing_azimuth: float | None = None,
    azimuth_spread_deg: float = 70.0,
    roll_deg: float = 15.0,
    target_jitter_m: float = 0.05,
) -> np.ndarray:
    """Robot-cell cameras: 0.3–1.3 m from the target, tilted 0–60° from looking straight down.

    With ``facing_azimuth`` (the direction from the workspace to a back wall) every camera stands on the
    opposite side, within ±``azimuth_spread_deg``, and so looks towards the wall, as a cell camera does.
    """
    poses = []
    start = rng.uniform(0, 2 * np.pi)
    for i in range(count):
        if facing_azimuth is None:
            azimuth = start + 2 * np.pi * i / count + rng.uniform(-0.5, 0.5) * 2 * np.pi / max(count, 1)
        else:
            azimuth = facing_azimuth + np.pi + np.deg2rad(rng.uniform(-azimuth_spread_deg, azimuth_spread_deg))
        tilt = np.deg2rad(rng.uniform(*tilt_deg))
        distance = rng.uniform(*distance_m)
        aim = np.asarray(target, float) + rng.uniform(-target_jitter_m, target_jitter_m, 3) * [1, 1, 0.3]
        eye = aim + distance * np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
        roll = np.deg2rad(rng.uniform(-roll_deg, roll_deg))
        if tilt < np.deg2rad(10):  # looking down: any image orientation is as likely
            roll = rng.uniform(-np.pi, np.pi)
        poses.append(look_at(eye, aim, roll))
    return np.stack(poses)


def gl_projection(
    k: CameraIntrinsics, width: int, height: int, near: float, far: float, offset=TINY_RENDERER_OFFSET
) -> np.ndarray:
    """OpenGL projection matrix (row-major 4×4) for pinhole intrinsics, with the renderer's pixel offset."""
    ox, oy = offset
    p = np.zeros((4, 4))
    p[0, 0] = 2 * k.fx / width
    p[0, 2] = 1 - 2 * (k.cx + ox) / width
    p[1, 1] = 2 * k.fy / height
    p[1, 2] = 2 * (k.cy + oy) / height - 1
    p[2, 2] = -(far + near) / (far - near)
    p[2, 3] = -2 * far * near / (far - near)
    p[3, 2] = -1.0
    return p


def gl_view(camera_pose: np.ndarray) -> np.ndarray:
    """OpenGL view matrix (row-major) from an OpenCV camera→world pose."""
    return np.linalg.inv(camera_pose @ np.diag([1.0, -1.0, -1.0, 1.0]))
