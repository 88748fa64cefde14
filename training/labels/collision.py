"""Per-scene collision labels: every object's antipodal grasps against the other objects and the table.

A pose is colliding in a scene if it collides with its own object (cached per object), with the table
(the half-space z < table_z of the world frame) or with any other object's surface cloud, all with the
GraspNet box gripper of ``model.gripper`` (palm 2 cm behind t, fingers 1 cm wide, 2 cm high).

The table test is exact and analytic: every corner of the box gripper's bounding box is a corner of one
of its boxes (palm or finger), so the gripper reaches below the table top iff one of those 8 corners
does. Point clouds of other objects are cropped to the reach of the object's grasps first.
"""

from __future__ import annotations

import numpy as np

from model.gripper import GRASPNET_EVAL_GRIPPER, GripperGeometry
from training.labels.antipodal import ObjectGrasps, collisions_by_depth


def table_collisions(
    centers: np.ndarray,
    rotations: np.ndarray,
    widths: np.ndarray,
    depths: np.ndarray,
    table_z: float = 0.0,
    geometry: GripperGeometry = GRASPNET_EVAL_GRIPPER,
) -> np.ndarray:
    """(N, D) bool: the gripper at each of N world poses and D depths reaches below z = ``table_z``."""
    back = -(geometry.palm_depth + geometry.palm_thickness + geometry.approach_distance)
    half_y = widths / 2 + geometry.finger_width  # (N,)
    half_z = geometry.height / 2
    # z of the grasp frame's axes in the world: the bounding box's lowest corner is t_z + Σ min(±extent · axis_z).
    ax, ay, az = rotations[:, 2, 0], rotations[:, 2, 1], rotations[:, 2, 2]
    low_yz = centers[:, 2] - half_y * np.abs(ay) - half_z * np.abs(az)  # (N,)
    low_x = np.minimum(back * ax[:, None], depths[None, :] * ax[:, None])  # (N, D)
    return (low_yz[:, None] + low_x) < table_z


def scene_collision_labels(
    labels: list[ObjectGrasps],
    poses: np.ndarray,
    clouds: list[np.ndarray],
    table_z: float = 0.0,
    geometry: GripperGeometry = GRASPNET_EVAL_GRIPPER,
    obstacles: list[np.ndarray] | None = None,
) -> list[np.ndarray]:
    """Collision labels of all objects' grasps in one scene.

    Args:
        labels: per object of the scene, its :class:`ObjectGrasps` (object frame).
        poses: (K, 4, 4) object→world poses.
        clouds: per object, its surface cloud (Q_k, 3) in its object frame.
        table_z: height of the table top in the world frame.
        geometry: the gripper.
        obstacles: world-frame surface clouds of unlabelled environment (bin walls, shelves, boxes).

    Returns:
        Per object, a (P, A, D) bool array: True = colliding (with itself, the table or another object).
    """
    world_clouds = [c @ p[:3, :3].T + p[:3, 3] for c, p in zip(clouds, poses, strict=True)]
    out = []
    for k, (lab, pose) in enumerate(zip(labels, poses, strict=True)):
        p, a, d = lab.grid_shape
        coll = lab.self_collision.reshape(p * a, d).copy()
        if p == 0:
            out.append(coll.reshape(p, a, d))
            continue
        rot = pose[:3, :3] @ lab.rotations().reshape(-1, 3, 3)
        centers = np.repeat(lab.points.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3], a, axis=0)
        widths = np.repeat(lab.widths.astype(np.float64), a)
        coll |= table_collisions(centers, rot, widths, lab.depths.astype(np.float64), table_z, geometry)
        others = [c for j, c in enumerate(world_clouds) if j != k] + list(obstacles or [])
        free = np.flatnonzero(~coll.all(axis=1))
        if others and len(free):
            cloud = np.concatenate(others)
            reach = np.linalg.norm(lab.points, axis=1).max() + MAX_GRIPPER_REACH
            near = np.linalg.norm(cloud - pose[:3, 3], axis=1) < reach
            if near.any():
                hit = collisions_by_depth(cloud[near], centers[free], rot[free], widths[free], lab.depths, geometry)
                coll[free] |= hit
        out.append(coll.reshape(p, a, d))
    return out


# Farthest a gripper part gets from its grasp point: palm back (0.03) and finger tip (0.04) along x,
# half the widest opening plus a finger (0.06) along y, half the height along z.
MAX_GRIPPER_REACH = float(np.sqrt(0.04**2 + 0.06**2 + 0.01**2)) + 0.01
