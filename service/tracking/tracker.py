"""Grasp tracking for ``DetectStream``: stable ids, smoothed poses and a sticky top-1 across frames.

A camera process streams frames of a (mostly) static scene. Detected on its own, each frame's top grasp
jumps between objects, its pose jitters with sensor noise, and a controller cannot tell whether the next
frame's grasp is the one it planned for. With ``DetectOptions.track`` set, the stream's
:class:`GraspTracker` turns the per-frame detections into tracks:

* **Matching.** Each frame's grasps are matched to the live tracks by pose distance, the metric of the
  detector's NMS (``model.postprocess.grasp_nms``): translation distance, and the geodesic rotation angle,
  flip-aware (R and R·diag(1, −1, −1) are the same two-finger grasp). A pair is admissible only inside
  both gates (default 2 cm and 30°); its cost is ``d / gate_d + angle / gate_angle``, and
  ``scipy.optimize.linear_sum_assignment`` picks the assignment of least total cost (the Hungarian
  method, as SORT, Bewley et al. 2016, arXiv:1602.00763, matches boxes). Distances are taken to each track's
  filtered pose (the constant-pose model below), so a track follows an object that is moved by up to
  about ``huber_m · min_gain`` per frame (0.5 mm at the defaults); a faster move leaves the gate, ends
  the track and starts a new one with a new id.
* **Life cycle.** A detection no track claims starts a *tentative* track; it is *confirmed* after
  ``confirm_hits`` matched frames. A tentative track dies at its first miss, a confirmed one after
  ``max_misses`` consecutive misses. Only confirmed tracks report their id; ``track_id`` is 0 before.
* **Filter: a constant-pose filter on SE(3), position EMA plus rotation slerp.** Every matched frame moves
  the track's pose towards the observation by the gain ``max(1 / hits, min_gain)``: the position by linear
  interpolation, the rotation by slerp (the geodesic on SO(3), computed with Rodrigues' formula on the
  relative rotation, which is the same curve as quaternion slerp). Width, height, depth and score follow
  the same gain. For the first ``1 / min_gain`` frames this is the running mean of the observations (the
  best estimate of a fixed pose under independent noise, and what a Kalman filter with a constant-pose
  model and no process noise computes); afterwards it is an EMA whose time constant is ``1 / min_gain``
  frames, so a slowly moving object, or a drift in the extrinsics, is followed. The position update is
  made robust in Huber's way: an observation more than ``huber_m`` (5 mm) from the track pulls it as if
  it were 5 mm away, because the detector's error across views is heavy-tailed (the detected grasp point
  slides along an edge from one view to the next; on the rendered test sequence this cut the largest
  base-frame drift of a confirmed track from 19 to 8.6 mm). We chose it over a
  Kalman filter because the detector's noise is neither Gaussian nor stationary (it depends on the view,
  the depth and the object; it has outliers that the gates cut), so a Kalman filter's covariances would be
  knobs we cannot measure, while this filter has one knob (``min_gain``), needs no per-track covariance
  and costs a few vector operations per frame. A constant-velocity model buys nothing on a static scene,
  and with extrinsics the camera's own motion is removed before tracking (see below).
* **Score hysteresis.** Tracks are ranked by their filtered score, except that the grasp that was first
  in the previous frame stays first until another grasp's filtered score beats it by ``top_margin``.
  The returned order is therefore "by descending (filtered) score, top-1 sticky".
* **Moving cameras.** When a frame carries extrinsics (camera → base), tracking happens on the base-frame
  grasps, and the camera-frame grasps are the filtered base-frame ones mapped back through the inverse
  extrinsics: a wrist camera that moves still sees one id per physical grasp. Without extrinsics the
  tracks live in the camera frame, which is right for a fixed camera only.

**Memory.** A tracker holds at most ``max_tracks`` tracks in ten numpy arrays, :data:`TRACK_BYTES`
(160) bytes per track: :meth:`GraspTracker.max_nbytes` is 42,240 bytes at the defaults (256 tracks plus
array headers). A :class:`TrackerRegistry` hands out at most ``max_streams`` trackers (default 1024), so
the track arrays never exceed ``max_streams × GraspTracker.max_nbytes()`` (43 MB at the defaults, 8.4 MB
for 200 streams) whatever the clients send; the Python objects around them add under 1 KB per stream.
The servicer releases a stream's tracker when the stream ends, fails or is cancelled.

Everything here is numpy + scipy (no torch), so the registry and tracker are testable on their own.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from e3grasp_client.grasps import Grasps
from scipy.optimize import linear_sum_assignment

__all__ = ["TRACK_BYTES", "GraspTracker", "TrackerConfig", "pose_distances"]

# Per track: id, hits, misses, object id (4 × int64); filtered position (3), rotation (9), width, height,
# depth and score (4) as float64: 160 bytes.
TRACK_BYTES = 4 * 8 + (3 + 9 + 4) * 8
# numpy's per-array header, counted once per array so the bound covers the arrays themselves.
_ARRAY_OVERHEAD_BYTES = 128
_NUM_ARRAYS = 10
_FLIP = np.array([1.0, -1.0, -1.0])
_OUTSIDE_GATE = 1e6


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters; the defaults are the ones ``DetectStream`` uses.

    Attributes:
        gate_distance_m: a detection farther than this from a track (m) cannot continue it.
        gate_angle_deg: nor one whose flip-aware rotation differs by more than this (degrees).
        confirm_hits: matched frames after which a track is confirmed and reports its id.
        max_misses: consecutive unmatched frames after which a confirmed track dies.
        max_tracks: live tracks per stream at most (births beyond it are returned untracked).
        min_gain: the filter's gain floor: the running mean for ``1 / min_gain`` frames, then an EMA.
        huber_m: position observations farther than this from the track count as this far (Huber).
        top_margin: filtered-score margin a challenger needs to replace the previous top-1 grasp.
    """

    gate_distance_m: float = 0.02
    gate_angle_deg: float = 30.0
    confirm_hits: int = 2
    max_misses: int = 3
    max_tracks: int = 256
    min_gain: float = 0.1
    huber_m: float = 0.005
    top_margin: float = 0.05

    def __post_init__(self) -> None:
        if self.gate_distance_m <= 0 or not 0 < self.gate_angle_deg < 90:
            raise ValueError("gates must be > 0 m and in (0°, 90°)")
        if self.confirm_hits < 1 or self.max_misses < 1 or self.max_tracks < 1:
            raise ValueError("confirm_hits, max_misses and max_tracks must be >= 1")
        if not 0 < self.min_gain <= 1:
            raise ValueError("min_gain must be in (0, 1]")
        if self.huber_m <= 0:
            raise ValueError("huber_m must be > 0")
        if self.top_margin < 0:
            raise ValueError("top_margin must be >= 0")


def _rotation_angles(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, N) flip-aware geodesic angles between rotations a (M, 3, 3) and b (N, 3, 3), and whether the
    smaller angle is the one to b's finger flip (the formula of ``model.geometry.rotation_angle_between``)."""
    a9 = a.reshape(-1, 9)
    trace = a9 @ b.reshape(-1, 9).T  # trace(aᵀ b) = Σ a_ij b_ij
    trace_flip = a9 @ (b * _FLIP).reshape(-1, 9).T
    flip = trace_flip > trace
    best = np.where(flip, trace_flip, trace)
    return np.arccos(np.clip((best - 1.0) / 2.0, -1.0, 1.0)), flip


def pose_distances(
    translations_a: np.ndarray, rotations_a: np.ndarray, translations_b: np.ndarray, rotations_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairwise grasp distances in the NMS metric.

    Args:
        translations_a: (M, 3) grasp points (m); rotations_a: (M, 3, 3).
        translations_b: (N, 3); rotations_b: (N, 3, 3).

    Returns:
        ``(distance (M, N) m, angle (M, N) rad, flip (M, N) bool)``: the angle is the smaller of the angles
        to b and to b's finger flip, and ``flip`` says when it is the flip's.
    """
    distance = np.linalg.norm(translations_a[:, None, :] - translations_b[None, :, :], axis=-1)
    angle, flip = _rotation_angles(rotations_a, rotations_b)
    return distance, angle, flip


def _slerp_rotations(r0: np.ndarray, r1: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """Rotations ``gain`` of the way from r0 to r1 along the geodesic: r0 · exp(gain · log(r0ᵀ r1)).

    Args:
        r0, r1: (K, 3, 3) rotations; gain: (K,) in [0, 1]. Relative angles must stay below π (the gate
            keeps them under ~60°).
    """
    rel = np.einsum("kji,kjl->kil", r0, r1)  # r0ᵀ r1
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], axis=1)
    norm = np.linalg.norm(axis, axis=1, keepdims=True)
    axis = np.divide(axis, norm, out=np.zeros_like(axis), where=norm > 1e-12)
    theta = (gain * angle)[:, None, None]
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    zero = np.zeros_like(x)
    skew = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], 1)
    step = np.eye(3) + np.sin(theta) * skew + (1.0 - np.cos(theta)) * (skew @ skew)
    # exp of a skew matrix is a rotation, so the product stays orthonormal to rounding (~1e-16 a step).
    return r0 @ step


def rigid_inverse(transform: object) -> np.ndarray:
    """The inverse of a 4×4 rigid transform (Rᵀ, −Rᵀ t), exact where ``np.linalg.inv`` rounds."""
    t = np.asarray(transform, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


@dataclass
class _Tracks:
    """Live tracks as parallel arrays (row k = one track)."""

    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    hits: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    misses: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    object_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rotations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    widths: np.ndarray = field(default_factory=lambda: np.zeros(0))
    heights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    depths: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def arrays(self) -> list[np.ndarray]:
        return [
            self.ids, self.hits, self.misses, self.object_ids, self.positions,
            self.rotations, self.widths, self.heights, self.depths, self.scores,
        ]  # fmt: skip

    def select(self, keep: np.ndarray) -> _Tracks:
        return _Tracks(*(a[keep] for a in self.arrays()))

    @staticmethod
    def join(a: _Tracks, b: _Tracks) -> _Tracks:
        return _Tracks(*(np.concatenate([x, y]) for x, y in zip(a.arrays(), b.arrays(), strict=True)))


class GraspTracker:
    """One stream's tracks (see the module docstring for the method).

    Not thread-safe: one stream feeds its tracker one frame at a time.

    Args:
        config: tracker parameters.

    Example:
        >>> import numpy as np
        >>> g = Grasps([0.9], [0.05], [[0.0, 0.0, 0.5]], [np.eye(3)])
        >>> tracker = GraspTracker()
        >>> [int(tracker.update(g).track_ids[0]) for _ in range(3)]  # confirmed at the 2nd hit
        [0, 1, 1]
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.tracks = _Tracks()
        self.frames = 0
        self._next_id = 1
        self._top_id = 0  # internal id of the previous frame's first grasp (0 = none)

    def __len__(self) -> int:
        """Live tracks (tentative and confirmed)."""
        return len(self.tracks)

    @property
    def nbytes(self) -> int:
        """Bytes held in track arrays now (data plus a fixed per-array header allowance)."""
        return sum(a.nbytes for a in self.tracks.arrays()) + _NUM_ARRAYS * _ARRAY_OVERHEAD_BYTES

    @staticmethod
    def max_nbytes(config: TrackerConfig | None = None) -> int:
        """Upper bound of :attr:`nbytes` (``max_tracks`` full tracks)."""
        return (config or TrackerConfig()).max_tracks * TRACK_BYTES + _NUM_ARRAYS * _ARRAY_OVERHEAD_BYTES

    def reset(self) -> None:
        """Forget every track (ids keep counting up, so an old id is never reused within the stream)."""
        self.tracks = _Tracks()
        self._top_id = 0

    def update(self, grasps: Grasps) -> Grasps:
        """Fold one frame's detections into the tracks and return them tracked.

        Args:
            grasps: this frame's detections, all in the tracking frame (any order).

        Returns:
            One grasp per detection, in the same frame: filtered pose, width, height, depth and score,
            ``track_ids`` (0 while tentative or when no slot was free), ``ages`` (matched frames of its
            track, 0 when untracked), ordered by filtered score with the previous top-1 kept first unless
            beaten by ``top_margin``.
        """
        cfg = self.config
        self.frames += 1
        n = len(grasps)
        tracks = self.tracks
        det_rot = grasps.rotations.copy()
        row_of_det = np.full(n, -1, dtype=np.int64)
        if len(tracks) and n:
            distance, angle, flip_pair = pose_distances(
                tracks.positions, tracks.rotations, grasps.translations, det_rot
            )
            gate_angle = np.deg2rad(cfg.gate_angle_deg)
            inside = (distance <= cfg.gate_distance_m) & (angle <= gate_angle)
            cost = np.where(inside, distance / cfg.gate_distance_m + angle / gate_angle, _OUTSIDE_GATE)
            rows, cols = linear_sum_assignment(cost)
            ok = inside[rows, cols]
            rows, cols = rows[ok], cols[ok]
            row_of_det[cols] = rows
            # Express each matched detection in its track's finger order before filtering.
            flip = cols[flip_pair[rows, cols]]
            det_rot[flip] = det_rot[flip] * _FLIP
            self._filter(rows, cols, grasps, det_rot)
        matched_rows = row_of_det[row_of_det >= 0]

        # Misses and deaths (matched rows are untouched; rows only shrink here, births append below).
        missed = np.ones(len(tracks), dtype=bool)
        missed[matched_rows] = False
        tracks.misses[missed] += 1
        confirmed = tracks.hits >= cfg.confirm_hits
        dead = missed & (~confirmed | (tracks.misses >= cfg.max_misses))
        alive = ~dead
        new_row = np.cumsum(alive) - 1  # matched rows are alive, so their new index is well defined
        matched = row_of_det >= 0
        row_of_det[matched] = new_row[row_of_det[matched]]
        tracks = tracks.select(alive)

        # Births, best scores first, while slots are free; the rest stay untracked this frame.
        unmatched = np.flatnonzero(row_of_det < 0)
        unmatched = unmatched[np.argsort(-grasps.scores[unmatched], kind="stable")]
        born = unmatched[: max(cfg.max_tracks - len(tracks), 0)]
        if born.size:
            k = born.size
            t = grasps.translations[born]
            r = det_rot[born]
            births = _Tracks(
                ids=np.arange(self._next_id, self._next_id + k, dtype=np.int64),
                hits=np.ones(k, np.int64),
                misses=np.zeros(k, np.int64),
                object_ids=grasps.object_ids[born].copy(),
                positions=t.copy(),
                rotations=r.copy(),
                widths=grasps.widths[born].copy(),
                heights=grasps.heights[born].copy(),
                depths=grasps.depths[born].copy(),
                scores=grasps.scores[born].copy(),
            )
            self._next_id += k
            row_of_det[born] = np.arange(len(tracks), len(tracks) + k)
            tracks = _Tracks.join(tracks, births)
        self.tracks = tracks
        return self._output(grasps, row_of_det)

    def _filter(self, rows: np.ndarray, cols: np.ndarray, grasps: Grasps, det_rot: np.ndarray) -> None:
        """Move matched tracks towards their observations by the gain max(1 / hits, min_gain)."""
        t = self.tracks
        t.hits[rows] += 1
        t.misses[rows] = 0
        gain = np.maximum(1.0 / t.hits[rows], self.config.min_gain)
        innovation = grasps.translations[cols] - t.positions[rows]
        # Huber: an observation farther than huber_m pulls the position as if it were huber_m away.
        distance = np.linalg.norm(innovation, axis=1)
        clip = np.minimum(1.0, self.config.huber_m / np.maximum(distance, 1e-12))
        t.positions[rows] += (gain * clip)[:, None] * innovation
        t.rotations[rows] = _slerp_rotations(t.rotations[rows], det_rot[cols], gain)
        for name in ("widths", "heights", "depths", "scores"):
            column = getattr(t, name)
            column[rows] += gain * (getattr(grasps, name)[cols] - column[rows])
        t.object_ids[rows] = grasps.object_ids[cols]

    def _output(self, grasps: Grasps, row_of_det: np.ndarray) -> Grasps:
        t = self.tracks
        tracked = row_of_det >= 0
        rows = row_of_det[tracked]

        def gather(filtered: np.ndarray, raw: np.ndarray) -> np.ndarray:
            out = raw.copy()
            out[tracked] = filtered[rows]
            return out

        internal = gather(t.ids, np.zeros(len(grasps), np.int64))
        ages = gather(t.hits, np.zeros(len(grasps), np.int64))
        out = Grasps(
            gather(t.scores, grasps.scores),
            gather(t.widths, grasps.widths),
            gather(t.positions, grasps.translations),
            gather(t.rotations, grasps.rotations),
            heights=gather(t.heights, grasps.heights),
            depths=gather(t.depths, grasps.depths),
            object_ids=grasps.object_ids,
            frame_id=grasps.frame_id,
            track_ids=np.where(ages >= self.config.confirm_hits, internal, 0),
            ages=ages,
        )
        order = np.argsort(-out.scores, kind="stable")
        if order.size > 1 and self._top_id:
            where = np.flatnonzero(internal[order] == self._top_id)
            if where.size and where[0] > 0:
                incumbent = order[where[0]]
                if out.scores[order[0]] < out.scores[incumbent] + self.config.top_margin:
                    order = np.concatenate([[incumbent], np.delete(order, where[0])])
        self._top_id = int(internal[order[0]]) if order.size else 0
        return out[order]
