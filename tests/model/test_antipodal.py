"""Antipodal contact scores on analytic surfaces, and ``rank="geometry"`` in post-processing."""

from __future__ import annotations

import numpy as np
import pytest
from e3grasp_client.grasps import Grasps

from model.antipodal import combine_scores, contact_scores
from model.postprocess import postprocess
from model.types import CameraIntrinsics, DetectOptions

K = CameraIntrinsics(300.0, 300.0, 159.5, 119.5)
H, W = 240, 320
RADIUS = 0.03


def cylinder_depth(centre_x: float, axis_z: float, inside: bool) -> np.ndarray:
    """Depth of a horizontal cylinder along the camera's y axis, seen from above (camera z forward).

    ``inside=False``: the convex outer top (a can lying down); ``True``: the concave inner bottom of the
    same cylinder, a half-pipe groove open towards the camera. Elsewhere a flat floor at 0.7 m.
    """
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    dx, dz = (u - K.cx) / K.fx, np.ones_like(u)
    # Ray (t·dx, t·dy, t) meets (x − cx)² + (z − az)² = r²: a quadratic in t (t is the depth).
    a = dx**2 + dz**2
    b = -2 * (dx * centre_x + dz * axis_z)
    c = centre_x**2 + axis_z**2 - RADIUS**2
    disc = b**2 - 4 * a * c
    depth = np.full((H, W), 0.7)
    hit = disc > 0
    sign = 1.0 if inside else -1.0  # the far root is the inner bottom, the near one the outer top
    root = (-b + sign * np.sqrt(np.where(hit, disc, 0))) / (2 * a)
    depth[hit] = np.minimum(root[hit], 0.7)
    return depth


def across(x: float, z: float, score: float, width: float = 0.07) -> Grasps:
    """A grasp approaching along camera +z at (x, 0, z), closing along camera x."""
    rotation = np.stack([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], axis=1)
    return Grasps([score], [width], [[x, 0.0, z]], rotation[None], depths=[0.03])


def test_convex_flanks_score_high_flat_neutral_concave_low() -> None:
    can = cylinder_depth(0.0, 0.55, inside=False)
    groove = cylinder_depth(0.0, 0.55, inside=True)
    flat = np.full((H, W), 0.55)
    on_can = contact_scores(across(0.0, 0.53, 1.0), can, K)[0]
    on_flat = contact_scores(across(0.0, 0.54, 1.0), flat, K)[0]
    in_groove = contact_scores(across(0.0, 0.57, 1.0), groove, K)[0]
    assert on_can > 0.8  # the jaws meet the can's flanks, whose normals face out along the closing axis
    assert on_flat == pytest.approx(0.5, abs=0.02)  # seen edge-on: neutral
    assert in_groove < 0.3  # the groove's walls face the other jaw
    assert contact_scores(across(0.0, 0.2, 1.0), can, K)[0] == 0.0  # nothing between the jaws


def test_combined_score_is_a_geometric_mean() -> None:
    assert combine_scores(np.array([0.64]), np.array([1.0]))[0] == pytest.approx(0.8)
    assert combine_scores(np.array([0.5, 0.9]), np.array([0.0, 0.5]), weight=0.0).tolist() == [0.5, 0.9]


def test_geometry_ranking_reorders_candidates_but_keeps_the_networks_set() -> None:
    # A can at x = −0.1 m and a groove at x = +0.1 m; the network prefers the groove.
    depth = np.minimum(cylinder_depth(-0.1, 0.55, inside=False), cylinder_depth(0.1, 0.55, inside=True))
    grasps = Grasps.concatenate([across(-0.1, 0.53, 0.6), across(0.1, 0.57, 0.7)])
    options = DetectOptions(collision_check=False)
    by_model = postprocess(grasps, depth, K, K, options)
    by_geometry = postprocess(grasps, depth, K, K, options.with_updates(rank="geometry"))
    assert by_model.translations[:, 0].tolist() == pytest.approx([0.1, -0.1])
    assert by_geometry.translations[:, 0].tolist() == pytest.approx([-0.1, 0.1])
    assert len(by_geometry) == len(by_model)  # re-ranked, nothing added or removed
