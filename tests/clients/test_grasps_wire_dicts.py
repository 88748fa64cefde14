"""``Grasps`` to quaternions and REST dicts, vectorised: the same numbers as the per-grasp code it replaced."""

from __future__ import annotations

import numpy as np
from e3grasp_client.grasps import Grasps, matrix_to_quaternion, quaternion_to_matrix


def _quaternion_loop(matrices: np.ndarray) -> np.ndarray:
    """Shepperd's method one matrix at a time (the implementation before vectorising)."""
    m = np.asarray(matrices, dtype=np.float64).reshape(-1, 3, 3)
    q = np.empty((len(m), 4))
    trace = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    choice = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], trace], axis=1).argmax(axis=1)
    for i, r in enumerate(m):
        if choice[i] == 3:
            s = 2.0 * np.sqrt(max(1.0 + trace[i], 1e-12))
            q[i] = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
        elif choice[i] == 0:
            s = 2.0 * np.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 1e-12))
            q[i] = [0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
        elif choice[i] == 1:
            s = 2.0 * np.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 1e-12))
            q[i] = [(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 1e-12))
            q[i] = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q


def _rotations(n: int) -> np.ndarray:
    rng = np.random.default_rng(5)
    # Random rotations plus the four axis-aligned cases each branch of Shepperd's method handles.
    special = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])])
    return np.concatenate([quaternion_to_matrix(rng.normal(size=(n, 4))), special])


def test_quaternions_are_bitwise_those_of_the_per_matrix_loop() -> None:
    rotations = _rotations(500)
    got = matrix_to_quaternion(rotations)
    expected = _quaternion_loop(rotations)
    assert np.array_equal(got, expected)
    np.testing.assert_allclose(quaternion_to_matrix(got), rotations, atol=1e-12)


def test_wire_dicts_hold_each_grasps_own_values() -> None:
    rotations = _rotations(20)
    n = len(rotations)
    grasps = Grasps(np.linspace(1, 0, n), 0.05, np.arange(3 * n).reshape(n, 3) / 100, rotations, object_ids=7)
    dicts = grasps.to_dicts()
    quats = _quaternion_loop(rotations)
    for i, item in enumerate(dicts):
        assert item["score"] == float(grasps.scores[i]) and item["position"] == grasps.translations[i].tolist()
        assert item["quaternion"] == quats[i].tolist() and item["rotation_matrix"] == rotations[i].tolist()
        assert item["object_id"] == 7 and item["frame_id"] == "camera" and "track_id" not in item
        assert all(type(item[k]) is float for k in ("score", "width", "height", "depth"))
    assert Grasps.from_dicts(dicts).scores.tolist() == grasps.scores.tolist()


def test_indexing_selects_every_field_and_never_aliases() -> None:
    rng = np.random.default_rng(0)
    n = 12
    g = Grasps(
        rng.random(n), rng.random(n), rng.random((n, 3)), np.tile(np.eye(3), (n, 1, 1)),
        heights=rng.random(n), depths=rng.random(n), object_ids=np.arange(n), frame_id="base",
        track_ids=np.arange(n) + 100, ages=np.arange(n) + 1,
    )  # fmt: skip
    fields = ("scores", "widths", "heights", "depths", "translations", "rotations", "object_ids", "track_ids", "ages")
    for index in (np.array([5, 1, 7]), g.scores > 0.5, slice(2, 9, 3), 4, [0, 11]):
        picked = g[index]
        rows = np.arange(n)[np.array([index]) if isinstance(index, int) else index]
        assert picked.frame_id == "base" and len(picked) == len(rows)
        for name in fields:
            value = getattr(picked, name)
            np.testing.assert_array_equal(value, getattr(g, name)[rows], err_msg=name)
            assert value.dtype == getattr(g, name).dtype and not np.shares_memory(value, getattr(g, name)), name
    empty = g[np.zeros(0, dtype=np.int64)]
    assert len(empty) == 0 and empty.rotations.shape == (0, 3, 3) and empty.translations.shape == (0, 3)
