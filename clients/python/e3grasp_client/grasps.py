"""Array-backed grasp results: one type from the network to the robot.

Conventions (GraspNet-1Billion, see the project's DESIGN.md §3):

* Poses are expressed in ``frame_id`` (the camera's optical frame unless transformed): OpenCV axes,
  x right, y down, z forward, metres.
* Gripper frame: x = approach direction, y = closing direction, z = x × y (finger height).
  ``translations`` is the grasp point ``t``; the fingertips reach ``depths`` past ``t`` along x.
* Quaternions are (x, y, z, w), scalar last, as ROS and scipy's ``Rotation`` use them.
* ``as_graspnet_array`` writes graspnetAPI's 17-float rows:
  ``[score, width, height, depth, R (row-major, 9), t (3), object_id]``.

The design follows graspnetAPI's ``GraspGroup`` (named columns over one array) and scipy's
``Rotation`` (``from_*`` / ``as_*`` conversions); every transform returns a new object.
Depends on numpy only, so a robot controller can install it without torch.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

GRASPNET_ROW_LEN = 17

# Rotation that maps the GraspNet gripper frame (approach = x) onto a tool frame whose approach axis
# is z and closing axis is y, as most robot TCPs (Franka, UR + Robotiq) are set up:
# tool z = gripper x, tool y = gripper y, tool x = gripper y × gripper x = -gripper z; the columns of this
# matrix are the tool axes in gripper coordinates, so R_tool = R_gripper @ GRIPPER_TO_TOOL_Z.
GRIPPER_TO_TOOL_Z = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def matrix_to_quaternion(matrices: np.ndarray) -> np.ndarray:
    """Convert rotation matrices (N, 3, 3) to unit quaternions (N, 4) in (x, y, z, w) order, w >= 0."""
    m = np.asarray(matrices, dtype=np.float64).reshape(-1, 3, 3)
    n = m.shape[0]
    trace = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Pick, per matrix, the numerically largest of w, x, y, z to divide by (Shepperd's method).
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], trace], axis=1)
    choice = diag.argmax(axis=1)
    r = {(i, j): m[:, i, j] for i in range(3) for j in range(3)}
    # All four of Shepperd's cases for every matrix (the same float operations as one case at a time),
    # then each row takes its own: no Python loop over the grasps.
    cases = []
    s = 2.0 * np.sqrt(np.maximum(1.0 + trace, 1e-12))
    cases.append([(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s])
    s = 2.0 * np.sqrt(np.maximum(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 1e-12))
    cases.append([0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s])
    s = 2.0 * np.sqrt(np.maximum(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 1e-12))
    cases.append([(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s])
    s = 2.0 * np.sqrt(np.maximum(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 1e-12))
    cases.append([(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s])
    stacked = np.stack([np.stack(case, axis=1) for case in cases])  # (4 cases: w, x, y, z largest; N; 4)
    q = stacked[np.select([choice == 3, choice == 0, choice == 1], [0, 1, 2], 3), np.arange(n)]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q


def quaternion_to_matrix(quaternions: np.ndarray) -> np.ndarray:
    """Convert quaternions (N, 4) in (x, y, z, w) order to rotation matrices (N, 3, 3); normalises first."""
    q = np.asarray(quaternions, dtype=np.float64).reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if np.any(norm < 1e-9):
        raise ValueError("quaternion of zero length")
    x, y, z, w = (q / norm).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def _column(values: Any, n: int, dtype: type) -> np.ndarray:
    """(n,) own copy of ``values`` (one per grasp, or one for all); np.broadcast_to only where it must broadcast."""
    array: np.ndarray = np.asarray(values, dtype=dtype)
    if array.ndim == 0:
        return np.full(n, array, dtype=dtype)
    if array.shape == (n,):
        return array.copy()
    return np.broadcast_to(array, (n,)).copy()


class Grasps:
    """A set of N parallel-jaw grasps stored column-wise.

    Attributes:
        scores: (N,) confidence in [0, 1], higher is better.
        widths: (N,) jaw opening in metres.
        heights: (N,) finger height in metres.
        depths: (N,) how far the fingertips reach past the grasp point along the approach axis (m).
        translations: (N, 3) grasp points in ``frame_id``.
        rotations: (N, 3, 3) gripper orientations (columns: approach, closing, height axes).
        object_ids: (N,) integer object ids, -1 when unknown (predictions).
        frame_id: name of the frame the poses are expressed in.
        track_ids: (N,) int64 track ids from a tracked ``DetectStream`` (``options.track``), stable across
            frames for one physical grasp; 0 = untracked (tracking off, or the track not yet confirmed).
        ages: (N,) int64 frames in which the grasp's track was seen, this one included; 0 = untracked.

    Example:
        >>> g = Grasps.empty()
        >>> len(g), g.as_graspnet_array().shape
        (0, (0, 17))
    """

    __slots__ = (
        "scores", "widths", "heights", "depths", "translations", "rotations", "object_ids", "frame_id", "track_ids",
        "ages",
    )  # fmt: skip

    def __init__(
        self,
        scores: Sequence[float] | np.ndarray,
        widths: Sequence[float] | np.ndarray,
        translations: Sequence[Sequence[float]] | np.ndarray,
        rotations: Sequence[Any] | np.ndarray,
        heights: Sequence[float] | np.ndarray | float = 0.02,
        depths: Sequence[float] | np.ndarray | float = 0.02,
        object_ids: Sequence[int] | np.ndarray | int = -1,
        frame_id: str = "camera",
        track_ids: Sequence[int] | np.ndarray | int = 0,
        ages: Sequence[int] | np.ndarray | int = 0,
    ) -> None:
        self.scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        n = self.scores.shape[0]
        self.widths = _column(widths, n, np.float64)
        self.heights = _column(heights, n, np.float64)
        self.depths = _column(depths, n, np.float64)
        self.translations = np.asarray(translations, dtype=np.float64).reshape(n, 3)
        self.rotations = np.asarray(rotations, dtype=np.float64).reshape(n, 3, 3)
        self.object_ids = _column(object_ids, n, np.int64)
        self.frame_id = str(frame_id)
        self.track_ids = _column(track_ids, n, np.int64)
        self.ages = _column(ages, n, np.int64)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def empty(cls, frame_id: str = "camera") -> Grasps:
        """An empty set in ``frame_id``."""
        return cls(np.zeros(0), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 3)), frame_id=frame_id)

    @classmethod
    def from_graspnet_array(cls, rows: np.ndarray, frame_id: str = "camera") -> Grasps:
        """Build from graspnetAPI's (N, 17) rows ``[score, width, height, depth, R(9), t(3), object_id]``."""
        a = np.asarray(rows, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != GRASPNET_ROW_LEN:
            raise ValueError(f"graspnet array must have shape (N, 17), got {a.shape}")
        return cls(
            scores=a[:, 0],
            widths=a[:, 1],
            heights=a[:, 2],
            depths=a[:, 3],
            rotations=a[:, 4:13].reshape(-1, 3, 3),
            translations=a[:, 13:16],
            object_ids=a[:, 16].astype(np.int64),
            frame_id=frame_id,
        )

    @classmethod
    def from_quaternions(
        cls,
        scores: Sequence[float] | np.ndarray,
        widths: Sequence[float] | np.ndarray,
        translations: Sequence[Sequence[float]] | np.ndarray,
        quaternions: Sequence[Sequence[float]] | np.ndarray,
        **kwargs: Any,
    ) -> Grasps:
        """Build from (x, y, z, w) quaternions instead of matrices."""
        return cls(scores, widths, translations, quaternion_to_matrix(np.asarray(quaternions)), **kwargs)

    @classmethod
    def from_dicts(cls, items: Iterable[Mapping[str, Any]], frame_id: str | None = None) -> Grasps:
        """Build from wire-format dicts (``score``, ``width``, ``position``, ``quaternion``, ...)."""
        items = list(items)
        if not items:
            return cls.empty(frame_id or "camera")
        frame = frame_id or str(items[0].get("frame_id", "camera"))
        if "rotation_matrix" in items[0]:
            rotations = np.array([it["rotation_matrix"] for it in items], dtype=np.float64)
        else:
            rotations = quaternion_to_matrix(np.array([it["quaternion"] for it in items], dtype=np.float64))
        return cls(
            scores=[it["score"] for it in items],
            widths=[it["width"] for it in items],
            heights=[it.get("height", 0.02) for it in items],
            depths=[it.get("depth", 0.02) for it in items],
            translations=[it["position"] for it in items],
            rotations=rotations,
            object_ids=[it.get("object_id", -1) for it in items],
            frame_id=frame,
            track_ids=[it.get("track_id", 0) for it in items],
            ages=[it.get("age", 0) for it in items],
        )

    @classmethod
    def concatenate(cls, parts: Sequence[Grasps]) -> Grasps:
        """Join several sets that share one frame."""
        if not parts:
            return cls.empty()
        frames = {p.frame_id for p in parts}
        if len(frames) > 1:
            raise ValueError(f"cannot concatenate grasps in different frames: {sorted(frames)}")
        return cls(
            np.concatenate([p.scores for p in parts]),
            np.concatenate([p.widths for p in parts]),
            np.concatenate([p.translations for p in parts]),
            np.concatenate([p.rotations for p in parts]),
            heights=np.concatenate([p.heights for p in parts]),
            depths=np.concatenate([p.depths for p in parts]),
            object_ids=np.concatenate([p.object_ids for p in parts]),
            frame_id=parts[0].frame_id,
            track_ids=np.concatenate([p.track_ids for p in parts]),
            ages=np.concatenate([p.ages for p in parts]),
        )

    # ----------------------------------------------------------------- container protocol
    def __len__(self) -> int:
        return int(self.scores.shape[0])

    def __getitem__(self, index: int | slice | np.ndarray | Sequence[int]) -> Grasps:
        """Select grasps by integer, slice, index array or boolean mask; always returns ``Grasps``."""
        idx: Any = np.array([index]) if isinstance(index, (int, np.integer)) else index
        scores = self.scores[idx]
        if scores.ndim == 1:
            # The fields are already arrays of the right dtype and length: index each one, skip the
            # constructor's conversions (the detector selects grasps several times per frame). A slice gives
            # views, so copy them: the result never shares memory with this set, as with the constructor.
            fresh = isinstance(idx, slice)
            out = Grasps.__new__(Grasps)
            out.scores = scores.copy() if fresh else scores
            for name in ("widths", "heights", "depths", "translations", "rotations", "object_ids", "track_ids", "ages"):
                value = getattr(self, name)[idx]
                setattr(out, name, value.copy() if fresh else value)
            out.frame_id = self.frame_id
            return out
        return Grasps(
            scores,
            self.widths[idx],
            self.translations[idx],
            self.rotations[idx],
            heights=self.heights[idx],
            depths=self.depths[idx],
            object_ids=self.object_ids[idx],
            frame_id=self.frame_id,
            track_ids=self.track_ids[idx],
            ages=self.ages[idx],
        )

    def __repr__(self) -> str:
        best = f", best score {self.scores.max():.3f}" if len(self) else ""
        return f"Grasps(n={len(self)}, frame_id={self.frame_id!r}{best})"

    # ----------------------------------------------------------------- views and conversions
    @property
    def approaches(self) -> np.ndarray:
        """(N, 3) approach directions (gripper x axis)."""
        return self.rotations[:, :, 0]

    @property
    def closing_axes(self) -> np.ndarray:
        """(N, 3) closing directions (gripper y axis)."""
        return self.rotations[:, :, 1]

    def as_quaternions(self) -> np.ndarray:
        """(N, 4) unit quaternions (x, y, z, w), w >= 0."""
        if len(self) == 0:
            return np.zeros((0, 4))
        return matrix_to_quaternion(self.rotations)

    def as_matrices(self) -> np.ndarray:
        """(N, 4, 4) homogeneous poses of the gripper frame in ``frame_id``."""
        poses = np.tile(np.eye(4), (len(self), 1, 1))
        poses[:, :3, :3] = self.rotations
        poses[:, :3, 3] = self.translations
        return poses

    def as_tool_matrices(self, tcp_offset: float = 0.0) -> np.ndarray:
        """(N, 4, 4) poses in a tool-frame convention: approach along z, closing along y.

        Args:
            tcp_offset: distance (m) from the grasp point back along the approach axis to the robot's
                TCP, for TCPs defined at the flange or palm rather than between the fingertips.
        """
        poses = self.as_matrices()
        poses[:, :3, :3] = self.rotations @ GRIPPER_TO_TOOL_Z  # columns: tool x, y, z in gripper coordinates
        poses[:, :3, 3] = self.translations - tcp_offset * self.approaches
        return poses

    def as_graspnet_array(self) -> np.ndarray:
        """(N, 17) float64 rows in graspnetAPI's layout."""
        out = np.zeros((len(self), GRASPNET_ROW_LEN))
        out[:, 0] = self.scores
        out[:, 1] = self.widths
        out[:, 2] = self.heights
        out[:, 3] = self.depths
        out[:, 4:13] = self.rotations.reshape(-1, 9)
        out[:, 13:16] = self.translations
        out[:, 16] = self.object_ids
        return out

    def to_dicts(self) -> list[dict[str, Any]]:
        """Wire-format dicts, one per grasp, the field names the REST API uses.

        ``track_id`` and ``age`` are added only when some grasp is tracked, so untracked results (every
        REST result) keep their exact shape.
        """
        # Whole columns to Python lists at once (one C call each), then one dict per grasp.
        columns = zip(
            self.scores.tolist(),
            self.widths.tolist(),
            self.heights.tolist(),
            self.depths.tolist(),
            self.translations.tolist(),
            self.as_quaternions().tolist(),
            self.rotations.tolist(),
            self.object_ids.tolist(),
            strict=True,
        )
        frame_id = self.frame_id
        items = [
            {
                "score": score,
                "width": width,
                "height": height,
                "depth": depth,
                "position": position,
                "quaternion": quaternion,
                "rotation_matrix": rotation,
                "object_id": object_id,
                "frame_id": frame_id,
            }
            for score, width, height, depth, position, quaternion, rotation, object_id in columns
        ]
        if self.track_ids.any() or self.ages.any():
            for item, track_id, age in zip(items, self.track_ids.tolist(), self.ages.tolist(), strict=True):
                item.update(track_id=track_id, age=age)
        return items

    # ----------------------------------------------------------------- operations (all return new objects)
    def transformed(self, transform: np.ndarray, frame_id: str) -> Grasps:
        """Express the grasps in another frame.

        Args:
            transform: (4, 4) rigid transform mapping points of the current frame into ``frame_id``
                (e.g. the camera-to-base extrinsics ``T_base_camera``).
            frame_id: name of the target frame.
        """
        t = np.asarray(transform, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise ValueError("transform must be a finite 4x4 matrix")
        rot = t[:3, :3]
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-4) or np.linalg.det(rot) < 0:
            raise ValueError("transform's 3x3 block must be a rotation")
        return Grasps(
            self.scores,
            self.widths,
            self.translations @ rot.T + t[:3, 3],
            rot[None] @ self.rotations,
            heights=self.heights,
            depths=self.depths,
            object_ids=self.object_ids,
            frame_id=frame_id,
            track_ids=self.track_ids,
            ages=self.ages,
        )

    def flipped(self) -> Grasps:
        """The same physical grasps with the fingers swapped (R · diag(1, -1, -1))."""
        return Grasps(
            self.scores,
            self.widths,
            self.translations,
            self.rotations * np.array([1.0, -1.0, -1.0]),
            heights=self.heights,
            depths=self.depths,
            object_ids=self.object_ids,
            frame_id=self.frame_id,
            track_ids=self.track_ids,
            ages=self.ages,
        )

    def sorted_by_score(self) -> Grasps:
        """Grasps ordered by descending score (stable)."""
        return self[np.argsort(-self.scores, kind="stable")]

    def top(self, k: int) -> Grasps:
        """The ``k`` best-scoring grasps (re-ranked by score).

        A tracked stream's result is already ranked with a sticky top-1 (the previous frame's first grasp
        stays first until beaten by a margin): take ``grasps[:k]`` to keep that order.
        """
        return self.sorted_by_score()[: max(int(k), 0)]
