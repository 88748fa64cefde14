"""GraspNet AP of one view on analytic toy scenes (training/eval/view_eval.py)."""

from __future__ import annotations

import numpy as np
import pytest
from e3grasp_client.grasps import Grasps

from training.eval.primitives import table_block
from training.eval.toy_scene import ToyLayout, ToyView
from training.eval.view_eval import (
    EvalConfig,
    SceneObject,
    evaluate_view,
    grasp_nms,
    precision_at_k,
    select_top_grasps,
)


@pytest.fixture(scope="module")
def layout() -> ToyLayout:
    return ToyLayout(n_scenes=1, n_objects=5, n_views=1, seed=3)


@pytest.fixture(scope="module")
def view(layout: ToyLayout) -> ToyView:
    return layout.load_view(0, 0)


@pytest.fixture(scope="module")
def objects(layout: ToyLayout, view: ToyView) -> list[SceneObject]:
    return [
        SceneObject.from_model(i, *layout.object_model(i), pose)
        for i, pose in zip(view.object_ids, view.object_poses, strict=True)
    ]


@pytest.fixture(scope="module")
def table(view: ToyView) -> np.ndarray:
    return table_block() @ view.table_pose[:3, :3].T + view.table_pose[:3, 3]


def _ceiling(n_evaluated: int, top_k: int = 50) -> float:
    """AP when every evaluated grasp succeeds: mean over k of min(k, n) / k."""
    k = np.arange(1, top_k + 1)
    return float(np.mean(np.minimum(k, n_evaluated) / k))


def _random_grasps(rng: np.random.Generator, near: np.ndarray, n: int) -> Grasps:
    return Grasps.from_quaternions(
        rng.uniform(0, 1, n),
        rng.uniform(0.0, 0.1, n),
        near[rng.integers(0, len(near), n)] + rng.normal(0, 0.02, (n, 3)),
        rng.normal(size=(n, 4)),
        depths=rng.choice([0.01, 0.02, 0.03, 0.04], n),
    )


def test_ground_truth_grasps_reach_the_ceiling(
    layout: ToyLayout, objects: list[SceneObject], table: np.ndarray
) -> None:
    result = evaluate_view(layout.load_grasps(0, 0), objects, table)
    n = result.counts["evaluated"]
    assert n >= 30
    assert np.all(result.qualities == 0.2)
    assert result.precision.mean() == pytest.approx(_ceiling(n), abs=1e-9)
    assert result.precision.mean() > 0.9


def test_random_grasps_score_near_zero(objects: list[SceneObject], table: np.ndarray) -> None:
    rng = np.random.default_rng(0)
    surface = np.concatenate([o.voxel_points for o in objects])
    result = evaluate_view(_random_grasps(rng, surface, 2000), objects, table)
    assert result.counts["evaluated"] >= 40
    assert result.precision.mean() < 0.1
    # Friction matters: the harder μ = 0.2 column is no better than the μ = 1.2 column.
    assert result.precision[:, 0].mean() <= result.precision[:, -1].mean()


def test_table_and_empty_grasps_fail(view: ToyView, objects: list[SceneObject], table: np.ndarray) -> None:
    # Straight down onto the table between objects, fingertips 2 cm into it, and one in mid-air.
    table_to_cam = view.table_pose
    down = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    spots = np.array([[0.06, 0.06, 0.0], [0.06, 0.06, 0.3]])
    grasps = Grasps(
        [0.9, 0.8], [0.05, 0.05], spots, np.stack([down, down]), depths=[0.02, 0.02], frame_id="table"
    ).transformed(table_to_cam, "camera")
    result = evaluate_view(grasps, objects, table)
    assert result.counts["evaluated"] == 2
    assert result.qualities.tolist() == [-1.0, -1.0]
    by_score = dict(zip(result.grasps.scores.tolist(), range(2), strict=True))
    assert result.colliding[by_score[0.9]] and not result.empty[by_score[0.9]]
    assert result.empty[by_score[0.8]] and not result.colliding[by_score[0.8]]
    assert not result.precision.any()
    # Without the table block the table grasp is no longer a collision (but still no success).
    assert not evaluate_view(grasps, objects, None).colliding[by_score[0.9]]


def test_ap_does_not_depend_on_grasp_order(layout: ToyLayout, objects: list[SceneObject], table: np.ndarray) -> None:
    rng = np.random.default_rng(1)
    surface = np.concatenate([o.voxel_points for o in objects])
    good = layout.load_grasps(0, 0)
    mixed = Grasps.concatenate([good, _random_grasps(rng, surface, 300)])
    mixed.scores = np.round(mixed.scores, 1)  # many ties in score
    reference = evaluate_view(mixed, objects, table)
    for seed in range(3):
        shuffled = mixed[np.random.default_rng(seed).permutation(len(mixed))]
        result = evaluate_view(shuffled, objects, table)
        np.testing.assert_array_equal(result.precision, reference.precision)
        np.testing.assert_array_equal(result.qualities, reference.qualities)
    assert 0.0 < reference.precision.mean() < 1.0


def test_top_k_caps_per_object_and_total() -> None:
    scores = np.linspace(1.0, 0.0, 100)
    owners = np.repeat(np.arange(10), 10)[np.random.default_rng(0).permutation(100)]
    chosen = select_top_grasps(scores, owners, top_k=50, max_per_object=10)
    assert len(chosen) == 50
    assert np.bincount(owners[chosen]).max() <= 10
    one_object = select_top_grasps(scores, np.zeros(100, dtype=np.int64))
    assert one_object.tolist() == list(range(10))


def test_nms_merges_close_and_flipped_grasps() -> None:
    def rot_z(deg: float) -> np.ndarray:
        a = np.radians(deg)
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])

    base = np.eye(3)
    flipped = base * np.array([1.0, -1.0, -1.0])
    rotations = np.stack([base, flipped, rot_z(25), rot_z(40), base, base])
    translations = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0.02, 0, 0], [0.031, 0, 0]])
    grasps = Grasps([0.9, 0.8, 0.7, 0.6, 0.5, 0.4], 0.05, translations, rotations)
    kept = grasp_nms(grasps)
    assert sorted(grasps.scores[kept].tolist(), reverse=True) == [0.9, 0.6, 0.4]
    # graspnetAPI's grasp_nms is not flip-aware: the twin survives there.
    assert 0.8 in grasps.scores[grasp_nms(grasps, flip_aware=False)].tolist()


def test_precision_denominator_is_k() -> None:
    q = np.array([0.2, -1.0, 0.6, 1.2])
    p = precision_at_k(q, (0.2, 0.6, 1.2), top_k=5)
    np.testing.assert_allclose(p[:, 0], [1, 1 / 2, 1 / 3, 1 / 4, 1 / 5])
    np.testing.assert_allclose(p[:, 1], [1, 1 / 2, 2 / 3, 2 / 4, 2 / 5])
    np.testing.assert_allclose(p[:, 2], [1, 1 / 2, 2 / 3, 3 / 4, 3 / 5])


def test_width_clip_and_bad_input(objects: list[SceneObject], table: np.ndarray) -> None:
    with pytest.raises(ValueError, match="grasps.scores"):
        evaluate_view(Grasps([np.nan], 0.05, [[0, 0, 0.5]], [np.eye(3)]), objects, table)
    result = evaluate_view(Grasps([0.5], 0.3, [[0, 0, 0.5]], [np.eye(3)]), objects, table, EvalConfig())
    assert result.grasps.widths.tolist() == [0.10]


def test_contact_radius_grows_with_sparse_models() -> None:
    from training.eval.primitives import box_surface
    from training.eval.view_eval import contact_radius_for

    dense, _ = box_surface((0.04, 0.06, 0.1), spacing=0.001)
    grid_2mm, _ = box_surface((0.04, 0.06, 0.1), spacing=0.002)
    assert contact_radius_for(dense) == 0.0015
    # 6 points per disc on a 2 mm grid: r = sqrt(6 / pi) * 2 mm.
    assert contact_radius_for(grid_2mm) == pytest.approx(np.sqrt(6 / np.pi) * 0.002, rel=0.1)
    # Random samples as the dataset reader draws them: r keeps a jaw line from slipping through.
    rng = np.random.default_rng(0)
    random_pts = rng.uniform([-0.05, -0.05, 0.0], [0.05, 0.05, 0.0], (5000, 3))  # 0.01 m^2 plane
    radius = contact_radius_for(random_pts)
    assert radius == pytest.approx(np.sqrt(6 / (np.pi * 5000 / 0.01)), rel=0.15)
