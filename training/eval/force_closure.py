"""Two-contact force closure of parallel-jaw grasps on an object's surface points (dex-net's test).

Definition (graspnetAPI 1.2.11's vendored dex-net, read for facts only; see
../shared/research/eval-anchors.md §3):

* The jaws close on the line through c = t + depth · approach along the closing axis b. Each jaw
  starts at c ∓ (w/2)·b and marches to c (not beyond): the left jaw's contact is the first surface
  point met in s = (p − c)·b ∈ [−w/2, 0], the right jaw's in [0, w/2]. No contact on either side,
  or both jaws on one point, means no force closure.
* The grasp is in force closure at friction μ iff both contact normals lie within the friction cone:
  the angle α_i between the (unsigned) normal and the line p1–p2 satisfies α_i ≤ arctan μ.
* The quality is the smallest μ of the grid at which the grasp is in force closure, −1 if none;
  graspnetAPI's code uses the grid 0.2, 0.4, 0.6, 0.8, 1.0, 1.2 (the E3GNet / GraspNet papers' text
  says 0.2 … 1.0). Since the test is deterministic this equals the smallest grid μ ≥ tan(max α).

Our object models are surface points with normals, not dex-net's signed distance fields: a jaw's
contact is the extreme point, along its marching direction, of the surface points within
``contact_radius`` of the closing line (1.5 mm, dex-net's surface threshold for its 2 mm SDF cells);
its normal comes from the points near that depth that lie closest to the line (the extreme point
itself sits off the line on curved surfaces, which would bias the angle low).
Crosschecked against graspnetAPI 1.2.11 on a box (scripts/crosscheck_graspnetapi.py, 2 × 428
grasps): the same quality for 98.1–98.6 % of grasps and the same collision/empty verdict for all;
the rest are jaw lines passing within about a millimetre of an edge. Against the exact box answer
ours agrees for 99.3 %, graspnetAPI for 98.1–99.1 %.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from e3grasp_client.grasps import Grasps

__all__ = ["MU_GRID", "Contacts", "find_contacts", "force_closure_quality", "quality_from_angles"]

MU_GRID: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)

# Contacts closer than this along the closing line count as "the same point" (dex-net: identical).
_MIN_CONTACT_SEPARATION = 1e-4


@dataclass
class Contacts:
    """Jaw contacts of N grasps.

    Attributes:
        found: (N,) bool, both jaws found a distinct contact.
        points: (N, 2, 3) contact points on the closing line (left jaw, right jaw); NaN where not found.
        normals: (N, 2, 3) unit contact normals; NaN where not found.
        angles: (N,) the larger of the two friction-cone angles (rad); NaN where not found.
    """

    found: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    angles: np.ndarray


def _validated_model(points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {pts.shape}")
    if nrm.shape != pts.shape:
        raise ValueError(f"normals must have the shape of points {pts.shape}, got {nrm.shape}")
    if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(nrm))):
        raise ValueError("points and normals must be finite")
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    if np.any(length < 1e-9):
        raise ValueError("normals must be non-zero")
    return pts, nrm / length


def _jaw_contact(
    s: np.ndarray, perpendicular: np.ndarray, normals: np.ndarray, axis: np.ndarray, side: float, radius: float
) -> tuple[float, np.ndarray] | None:
    """Contact of the jaw on ``side`` (−1: starts at −w/2 moving +b; +1: starts at +w/2 moving −b).

    The contact lies at the first surface point met along the line; its normal is taken from the
    surface points near that depth (within the radius along the line) that lie closest to the line,
    which on curved surfaces avoids the bias of the extreme point itself (it sits off the line,
    where the surface bulges towards the jaw).
    """
    if len(s) == 0:
        return None
    extreme = float(s.min() if side < 0 else s.max())
    near = np.abs(s - extreme) <= radius
    # A jaw moving along −side·b meets surfaces whose outward normal points back at it (side·b).
    facing = near & (normals @ axis * side >= 0.0)
    pool = np.flatnonzero(facing if facing.any() else near)
    closest = pool[perpendicular[pool] <= perpendicular[pool].min() + 0.25 * radius]
    mean = normals[closest].mean(axis=0)
    norm = float(np.linalg.norm(mean))
    if norm < 1e-6:
        return None
    return extreme, mean / norm


def find_contacts(points: np.ndarray, normals: np.ndarray, grasps: Grasps, contact_radius: float = 0.0015) -> Contacts:
    """Find the two jaw contacts of each grasp on one object's surface.

    Args:
        points: (P, 3) surface points of the object, in the grasps' frame.
        normals: (P, 3) outward surface normals at ``points`` (normalised here).
        grasps: N grasps; uses translations, rotations, widths and depths.
        contact_radius: how close to the closing line (m) a surface point must be to be touched;
            should exceed half the point spacing of the model.

    Returns:
        :class:`Contacts` for every grasp.
    """
    pts, nrm = _validated_model(points, normals)
    if not contact_radius > 0:
        raise ValueError(f"contact_radius must be > 0, got {contact_radius}")
    n = len(grasps)
    found = np.zeros(n, dtype=bool)
    contact_points = np.full((n, 2, 3), np.nan)
    contact_normals = np.full((n, 2, 3), np.nan)
    angles = np.full(n, np.nan)
    approach = grasps.rotations[:, :, 0]
    closing = grasps.rotations[:, :, 1]
    centres = grasps.translations + grasps.depths[:, None] * approach
    for i in range(n):
        half_w = grasps.widths[i] / 2
        offsets = pts - centres[i]
        s = offsets @ closing[i]
        # Only points within reach of the jaws' sweep, within the radius of the line.
        reach = np.abs(s) <= half_w + contact_radius
        perpendicular = offsets[reach] - s[reach, None] * closing[i]
        distance = np.sqrt(np.einsum("ij,ij->i", perpendicular, perpendicular))
        on_line = distance <= contact_radius
        s_line, d_line, n_line = s[reach][on_line], distance[on_line], nrm[reach][on_line]
        left_side = (s_line >= -half_w) & (s_line <= 0.0)
        right_side = (s_line >= 0.0) & (s_line <= half_w)
        left = _jaw_contact(s_line[left_side], d_line[left_side], n_line[left_side], closing[i], -1.0, contact_radius)
        right = _jaw_contact(
            s_line[right_side], d_line[right_side], n_line[right_side], closing[i], 1.0, contact_radius
        )
        if left is None or right is None or right[0] - left[0] < _MIN_CONTACT_SEPARATION:
            continue
        found[i] = True
        contact_points[i, 0] = centres[i] + left[0] * closing[i]
        contact_points[i, 1] = centres[i] + right[0] * closing[i]
        contact_normals[i] = (left[1], right[1])
        # The line p1–p2 is the closing axis itself (both contacts lie on it); unsigned normals.
        cosines = np.abs(contact_normals[i] @ closing[i])
        angles[i] = float(np.arccos(np.clip(cosines.min(), 0.0, 1.0)))
    return Contacts(found, contact_points, contact_normals, angles)


def quality_from_angles(angles: np.ndarray, mu_grid: Sequence[float] = MU_GRID) -> np.ndarray:
    """Smallest grid μ with tan(angle) ≤ μ, −1 where none (or the angle is NaN)."""
    grid = np.sort(np.asarray(mu_grid, dtype=np.float64))
    a = np.asarray(angles, dtype=np.float64)
    needed = np.tan(np.where(np.isfinite(a), a, np.pi / 2 - 1e-9))
    # Tolerance: an exactly aligned grasp at a grid angle (e.g. 45° and μ = 1) must pass.
    index = np.searchsorted(grid, needed - 1e-9, side="left")
    quality = np.where(index < len(grid), grid[np.minimum(index, len(grid) - 1)], -1.0)
    return np.where(np.isfinite(a), quality, -1.0)


def force_closure_quality(
    points: np.ndarray,
    normals: np.ndarray,
    grasps: Grasps,
    mu_grid: Sequence[float] = MU_GRID,
    contact_radius: float = 0.0015,
) -> np.ndarray:
    """graspnetAPI-style force-closure quality of each grasp on one object.

    Args:
        points: (P, 3) object surface points in the grasps' frame.
        normals: (P, 3) outward normals at ``points``.
        grasps: N grasps.
        mu_grid: friction coefficients tried (default: graspnetAPI's 0.2 … 1.2).
        contact_radius: see :func:`find_contacts`.

    Returns:
        (N,) float: the smallest μ in ``mu_grid`` at which the grasp is in force closure, else −1.
        A grasp succeeds at friction μ iff 0 < quality ≤ μ.
    """
    contacts = find_contacts(points, normals, grasps, contact_radius)
    return quality_from_angles(contacts.angles, mu_grid)
