"""Targets of known grasps land in the right cell, θ bin, (γ, β) anchor and refinement values."""

from __future__ import annotations

import numpy as np
import pytest
from e3grasp_client.grasps import Grasps

from model.config import E3GNetConfig
from model.geometry import angles_to_rotation
from model.types import CameraIntrinsics
from training.targets import TargetConfig, build_targets, dense_targets, project_grasps, region_targets

CONFIG = E3GNetConfig().with_variant("tiny").with_input_size(160, 96)
K = CameraIntrinsics(200.0, 200.0, 79.5, 47.5)
TCFG = TargetConfig()


def one_grasp(theta_deg: float, gamma_deg: float, beta_deg: float, t=(0.05, -0.02, 0.5), width=0.06) -> Grasps:
    """A grasp whose jaw line (t + depth·approach, what the targets locate) is at ``t``: depth 0."""
    rot = angles_to_rotation(*(np.deg2rad([a]) for a in (theta_deg, gamma_deg, beta_deg)))
    return Grasps([0.9], [width], np.array([t]), rot, depths=0.0)


def plane(z: float = 0.49) -> np.ndarray:
    return np.full((96, 160), z, dtype=np.float32)


def test_dense_targets_of_one_grasp_hit_its_cell_bin_and_offsets():
    labels = project_grasps(one_grasp(50, 20, -40), K, (96, 160), CONFIG)
    # t projects to (u, v) = (99.5, 39.5) → cell column floor(100 / 8) = 12, row floor(40 / 8) = 5.
    np.testing.assert_allclose(labels.uv, [[99.5, 39.5]])
    d = dense_targets(labels, plane(), CONFIG, TCFG)
    assert d["heat"].shape == (12, 20)
    assert d["heat"][5, 12] == 1.0 and (d["heat"] == 1.0).sum() == 1
    assert np.unravel_index(d["heat"].argmax(), d["heat"].shape) == (5, 12)
    assert 0 < d["heat"][5, 13] < 1 and d["heat"][0, 0] < 1e-6
    assert d["theta_dist"][:, 5, 12].argmax() == 1  # 50° is in bin [30°, 60°)
    assert d["theta_dist"][:, 5, 12].sum() == pytest.approx(1.0)
    assert d["theta_mask"].sum() == 1 and d["theta_mask"][1, 5, 12]
    assert d["theta_offset"][1, 5, 12] == pytest.approx(50 / 30 - 1 - 0.5, abs=1e-5)
    assert d["width"][5, 12] == pytest.approx(0.06)
    assert d["depth_offset"][5, 12] == pytest.approx(0.01, abs=1e-6)  # t_z − surface
    assert d["reg_mask"].sum() == 1


def test_unusable_grasps_are_dropped():
    away = one_grasp(50, 0, 120)  # approach pointing back at the camera
    outside = one_grasp(50, 0, 0, t=(2.0, 0.0, 0.5))
    too_wide = one_grasp(50, 0, 0, width=0.2)
    for g in (away, outside, too_wide):
        assert len(project_grasps(g, K, (96, 160), CONFIG)) == 0


def region_at_cell(theta_deg: float, row: int = 5, col: int = 12, z: float = 0.5) -> dict[str, np.ndarray]:
    uv = np.array([[(col + 0.5) * 8 - 0.5, (row + 0.5) * 8 - 0.5]], dtype=np.float32)
    return {"uv": uv, "z": np.array([z], np.float32), "theta": np.deg2rad([theta_deg]).astype(np.float32)}


def test_region_targets_peak_at_the_grasps_anchor_with_refinements():
    labels = project_grasps(one_grasp(50, 20, -40), K, (96, 160), CONFIG)
    r = region_targets(labels, region_at_cell(45), K, CONFIG, TCFG)
    # anchors −80, −60, …, 80 for both γ and β: γ = 20° → 5, β = −40° → 2, flat 5 · 9 + 2 = 47.
    assert r["rotation"].shape == (1, 81)
    assert r["rotation"][0].argmax() == 47 and r["rotation"][0, 47] == pytest.approx(1.0)
    assert r["refine_mask"][0, 47] and r["refine_mask"].sum() == 1
    width, dtheta, dx, dy, dz = r["refine"][0, 47]
    assert width == pytest.approx(0.06)
    assert np.rad2deg(dtheta) == pytest.approx(5.0, abs=1e-3)
    # region centre back-projects to (0.05, −0.01, 0.5); the grasp point is (0.05, −0.02, 0.5).
    np.testing.assert_allclose([dx, dy, dz], [0.0, -0.01, 0.0], atol=1e-6)


def test_region_targets_are_flip_aware_across_theta_wrap():
    labels = project_grasps(one_grasp(175, 20, -40), K, (96, 160), CONFIG)
    r = region_targets(labels, region_at_cell(5), K, CONFIG, TCFG)
    # θ = 175° seen from a region at 5° is the flipped grasp at −5°: (γ, β) → (−20°, 40°) → 3 · 9 + 6.
    assert r["rotation"][0].argmax() == 33
    assert np.rad2deg(r["refine"][0, 33, 1]) == pytest.approx(-10.0, abs=1e-3)


def test_far_or_misaligned_regions_get_no_labels():
    labels = project_grasps(one_grasp(50, 20, -40), K, (96, 160), CONFIG)
    far = region_targets(labels, region_at_cell(45, row=0, col=0), K, CONFIG, TCFG)
    turned = region_targets(labels, region_at_cell(130), K, CONFIG, TCFG)
    for r in (far, turned):
        assert r["rotation"].max() == 0.0 and not r["refine_mask"].any()


def test_targets_locate_the_jaw_line_not_the_grasp_point():
    deep = Grasps([0.9], [0.06], np.array([(0.05, -0.02, 0.48)]), one_grasp(0, 0, 0).rotations, depths=0.02)
    labels = project_grasps(deep, K, (96, 160), CONFIG)
    # Top-down grasp: the jaw line is 2 cm further along the camera z than the grasp point.
    np.testing.assert_allclose(labels.t, [[0.05, -0.02, 0.50]], atol=1e-9)


def test_build_targets_samples_k_regions_mostly_on_positives():
    rng = np.random.default_rng(0)
    grasps = Grasps.from_graspnet_array(
        np.concatenate([one_grasp(50, 0, 0, t=(x, 0.0, 0.5)).as_graspnet_array() for x in np.linspace(-0.1, 0.1, 60)])
    )
    out = build_targets(grasps, plane(), K, CONFIG, rng)
    k = CONFIG.region.num_regions
    assert out["region_uv"].shape == (k, 2) and out["rot_rotation"].shape == (k, 81)
    assert out["region_valid"].all()
    assert 0.8 * 0.9 <= out["region_scale"].min() and out["region_scale"].max() <= 1.2
    labelled = (out["rot_rotation"].max(axis=1) > 0.5).sum()
    assert labelled >= int(k * TCFG.positive_fraction) - 2
    # all sampled positives sit on the grasp row's cells
    assert set(np.unique(out["region_uv"][: int(k * 0.75), 1])) <= {43.5, 35.5, 51.5}


def test_empty_view_gives_empty_targets():
    out = build_targets(Grasps.empty(), plane(), K, CONFIG, np.random.default_rng(0))
    assert out["dense_heat"].max() == 0.0 and out["rot_rotation"].max() == 0.0
    assert not out["rot_refine_mask"].any() and not out["dense_reg_mask"].any()


def test_occluded_and_floating_grasps_are_dropped_by_build_targets():
    rng = np.random.default_rng(0)
    for z in (0.60, 0.42):  # 11 cm behind the surface at 0.49 m (occluded), 7 cm in front (floating)
        out = build_targets(one_grasp(50, 0, 0, t=(0.05, -0.02, z)), plane(), K, CONFIG, rng)
        assert out["dense_heat"].max() == 0.0
    for z in (0.52, 0.46):  # just behind; 3 cm in front, as GraspNet's t on a flat object
        out = build_targets(one_grasp(50, 0, 0, t=(0.05, -0.02, z)), plane(), K, CONFIG, rng)
        assert out["dense_heat"].max() == 1.0


def test_theta_random_fraction_scrambles_positive_region_angles():
    grasps = Grasps.from_graspnet_array(
        np.concatenate([one_grasp(50, 0, 0, t=(x, 0.0, 0.5)).as_graspnet_array() for x in np.linspace(-0.1, 0.1, 60)])
    )
    k_pos = int(CONFIG.region.num_regions * TCFG.positive_fraction)
    plain = build_targets(grasps, plane(), K, CONFIG, np.random.default_rng(1))
    mixed = build_targets(grasps, plane(), K, CONFIG, np.random.default_rng(1), TargetConfig(theta_random_fraction=1.0))
    near_gt = np.abs(np.rad2deg(plain["region_theta"][:k_pos]) - 50) < 15
    assert near_gt.all()
    assert (np.abs(np.rad2deg(mixed["region_theta"][:k_pos]) - 50) >= 15).sum() > k_pos // 2
    labelled = (mixed["rot_rotation"][:k_pos].max(axis=1) > 0.5).sum()
    assert labelled < (plain["rot_rotation"][:k_pos].max(axis=1) > 0.5).sum()
