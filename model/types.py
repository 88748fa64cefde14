"""Request and result types of the in-process detector (the API ``service/`` builds on).

Everything here is plain Python / numpy so that the service can validate and build requests without
touching torch. Validation raises :class:`InputError`, whose ``field`` names the offending input. ``CameraIntrinsics``
and ``InputError`` are the client package's (:mod:`e3grasp_client.camera`), re-exported here: one
intrinsics parser for the model, the service and the client.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from e3grasp_client.camera import CameraIntrinsics, InputError
from e3grasp_client.grasps import Grasps

__all__ = [
    "CameraIntrinsics",
    "CheckedFrame",
    "DetectOptions",
    "DetectionResult",
    "FrameRequest",
    "Grasps",
    "InputError",
]

# Values of DetectOptions.workspace, .workspace_box_frame and .rank.
WORKSPACE_MODES = ("none", "auto")
BOX_FRAMES = ("camera", "base")
RANK_MODES = ("model", "geometry")

# Depth scales outside this range (metres per unit) are not a real sensor's.
MIN_DEPTH_SCALE = 1e-6
MAX_DEPTH_SCALE = 1.0


def _finite_positive(name: str, value: Any) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(name, f"must be a number, got {value!r}") from None
    if not math.isfinite(number) or number <= 0:
        raise InputError(name, f"must be finite and > 0, got {number}")
    return number


def _finite(name: str, value: Any) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(name, f"must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise InputError(name, f"must be finite, got {number}")
    return number


@dataclass(frozen=True)
class DetectOptions:
    """Per-request options; every field has a safe default. Units: metres, degrees, pixels.

    Attributes:
        max_grasps: at most this many grasps are returned (top-k by score).
        min_score: grasps scoring below this are dropped.
        nms_distance: grasp NMS translation threshold (m).
        nms_angle_deg: grasp NMS rotation threshold (degrees), flip-aware.
        min_width / max_width: the gripper's stroke; predicted widths are clipped into it and grasps
            that need more than ``max_width`` are dropped.
        collision_check: test each grasp against the observed point cloud (and drop empty grasps).
        roi: optional (u_min, v_min, u_max, v_max) box in input-image pixels; grasp centres outside drop.
        workspace_mask: optional (H, W) bool array of the input image; False pixels are ignored.
        object_mask: optional (H, W) bool array; grasp centres must land on True pixels.
        workspace: ``"auto"`` (default) finds the dominant support surface (a table or a bin floor) by
            RANSAC on the observed cloud and keeps grasps on things standing on it within its extent
            (:mod:`model.workspace`); with no such plane a warning is added and every grasp is kept, and when
            no grasp is left on the surface the rest of the view follows (warning), so it never empties an
            answer. ``"none"`` keeps grasps anywhere. On the real frames (``e3grasp bench real``) auto lifts
            top-1 good from 2 to 9 of 10 on the gqcnn robot-cell frames and keeps 10 of 10 on nvlabs.
        workspace_box: optional (x_min, y_min, z_min, x_max, y_max, z_max) box in metres; grasp centres
            outside it drop.
        workspace_box_frame: ``"camera"`` or ``"base"`` (needs ``extrinsics``): the frame of ``workspace_box``.
        rank: ``"model"`` ranks by the network's score; ``"geometry"`` by the geometric mean of the network's
            score and an antipodal contact score on the observed cloud (:mod:`model.antipodal`).
        extrinsics: optional 4×4 camera-to-base transform; results are also returned in ``base_frame_id``.
        frame_id: name of the camera frame echoed in the results.
        base_frame_id: name of the base frame used with ``extrinsics``.
        return_heatmap: also return the predicted location heatmap (for overlays).
    """

    max_grasps: int = 50
    min_score: float = 0.0
    nms_distance: float = 0.03
    nms_angle_deg: float = 30.0
    min_width: float = 0.0
    max_width: float = 0.10
    collision_check: bool = True
    roi: tuple[float, float, float, float] | None = None
    workspace_mask: np.ndarray | None = field(default=None, repr=False, compare=False)
    object_mask: np.ndarray | None = field(default=None, repr=False, compare=False)
    workspace: str = "auto"
    workspace_box: tuple[float, float, float, float, float, float] | None = None
    workspace_box_frame: str = "camera"
    rank: str = "model"
    extrinsics: np.ndarray | None = field(default=None, repr=False, compare=False)
    frame_id: str = "camera"
    base_frame_id: str = "base"
    return_heatmap: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.max_grasps, (int, np.integer)) or isinstance(self.max_grasps, bool):
            raise InputError("options.max_grasps", f"must be an integer, got {self.max_grasps!r}")
        if not 1 <= int(self.max_grasps) <= 1000:
            raise InputError("options.max_grasps", f"must be in [1, 1000], got {self.max_grasps}")
        min_score = _finite("options.min_score", self.min_score)
        if not 0.0 <= min_score <= 1.0:
            raise InputError("options.min_score", f"must be in [0, 1], got {min_score}")
        _finite_positive("options.nms_distance", self.nms_distance)
        angle = _finite_positive("options.nms_angle_deg", self.nms_angle_deg)
        if angle > 180:
            raise InputError("options.nms_angle_deg", f"must be <= 180, got {angle}")
        lo = _finite("options.min_width", self.min_width)
        hi = _finite_positive("options.max_width", self.max_width)
        if lo < 0 or lo >= hi or hi > 0.5:
            raise InputError("options.min_width", f"need 0 <= min_width < max_width <= 0.5, got {lo}, {hi}")
        if self.roi is not None:
            if len(self.roi) != 4:
                raise InputError("options.roi", "must be (u_min, v_min, u_max, v_max)")
            u0, v0, u1, v1 = (_finite("options.roi", x) for x in self.roi)
            if u1 <= u0 or v1 <= v0:
                raise InputError("options.roi", f"must have u_max > u_min and v_max > v_min, got {self.roi}")
            object.__setattr__(self, "roi", (u0, v0, u1, v1))
        if self.extrinsics is not None:
            t = np.asarray(self.extrinsics, dtype=np.float64)
            if t.shape != (4, 4) or not np.all(np.isfinite(t)):
                raise InputError("options.extrinsics", "must be a finite 4x4 matrix")
            rot = t[:3, :3]
            if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-3) or np.linalg.det(rot) < 0:
                raise InputError("options.extrinsics", "rotation block must be orthonormal with det +1")
            object.__setattr__(self, "extrinsics", t)
        choices = {"workspace": WORKSPACE_MODES, "workspace_box_frame": BOX_FRAMES, "rank": RANK_MODES}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise InputError(f"options.{name}", f"must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if self.workspace_box is not None:
            box = self.workspace_box
            if isinstance(box, (str, bytes)) or len(box) != 6:
                raise InputError("options.workspace_box", "must be (x_min, y_min, z_min, x_max, y_max, z_max) in m")
            values = tuple(_finite("options.workspace_box", x) for x in box)
            if any(values[i + 3] <= values[i] for i in range(3)):
                raise InputError("options.workspace_box", f"needs each max > its min, got {values}")
            object.__setattr__(self, "workspace_box", values)
        if self.workspace_box_frame == "base" and self.workspace_box is not None and self.extrinsics is None:
            raise InputError("options.workspace_box_frame", "'base' needs options.extrinsics (camera-to-base)")
        for name in ("workspace_mask", "object_mask"):
            mask = getattr(self, name)
            if mask is not None:
                m = np.asarray(mask)
                if m.ndim != 2:
                    raise InputError(f"options.{name}", f"must be a 2-D (H, W) array, got shape {m.shape}")
                object.__setattr__(self, name, m.astype(bool))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None) -> DetectOptions:
        """Build from a mapping, rejecting unknown keys by name."""
        if not values:
            return cls()
        known = {f.name for f in fields(cls)}
        for key in values:
            if key not in known:
                raise InputError(f"options.{key}", "unknown option")
        return cls(**dict(values))

    def with_updates(self, **changes: Any) -> DetectOptions:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def summary(self) -> dict[str, Any]:
        """JSON-friendly view of the applied options (arrays reduced to a flag)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                out[f.name] = value.tolist() if f.name == "extrinsics" else True
            elif isinstance(value, tuple):
                out[f.name] = list(value)
            else:
                out[f.name] = value
        return out


@dataclass
class FrameRequest:
    """One RGB-D frame for :meth:`model.detector.GraspDetector.detect_batch`.

    Attributes:
        rgb: (H, W, 3) uint8 RGB image.
        depth: (H, W) depth in sensor units (uint16 or float); 0 or NaN = invalid.
        intrinsics: camera intrinsics of this image (any form ``CameraIntrinsics.from_any`` takes).
        depth_scale: metres per depth unit (RealSense D4xx uint16: 0.001).
        options: detection options.
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: Any
    depth_scale: float = 0.001
    options: DetectOptions = field(default_factory=DetectOptions)


@dataclass(frozen=True)
class CheckedFrame:
    """A frame that passed :func:`model.preprocess.validate_frame`: pre-processing trusts it as it is.

    Only ``validate_frame`` builds one (``GraspDetector.validate`` returns it), so holding a
    ``CheckedFrame`` means every check has run once; ``detect_batch`` and ``prepare_frame`` do not
    check it again.

    Attributes:
        rgb: (H, W, 3) uint8 RGB image.
        depth: (H, W) depth in sensor units, one of the accepted dtypes; 0 or NaN = invalid.
        intrinsics: parsed intrinsics of this image.
        depth_scale: metres per depth unit, within the plausible range.
        options: detection options whose masks match the image size.
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    depth_scale: float
    options: DetectOptions


@dataclass
class DetectionResult:
    """Output of one frame.

    Attributes:
        grasps: grasps in the camera frame (``options.frame_id``), sorted by descending score.
        grasps_base: the same grasps in ``options.base_frame_id`` when extrinsics were given.
        options: the options actually applied.
        model_id: which weights produced the result (e.g. ``e3gnet-s0@<sha256[:12]>`` or ``random-init``).
        timings_ms: per-stage wall times (``preprocess``, ``network``, ``postprocess``, ``total``).
        warnings: human-readable notes (e.g. implausible depth scale).
        heatmap: (H, W) float32 location heatmap at input resolution, when requested.
    """

    grasps: Grasps
    options: DetectOptions
    model_id: str
    timings_ms: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    grasps_base: Grasps | None = None
    heatmap: np.ndarray | None = field(default=None, repr=False)
