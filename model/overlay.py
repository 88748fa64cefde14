"""Overlay images for ``e3grasp detect --overlay``: the detector-side face of ``e3grasp_client.overlay``.

The drawing itself lives in the torch-free client package (one implementation for the CLI, the REST
overlay route, the demo page and robot-side code); this module only validates inputs with the
detector's own types, so a bad argument raises :class:`model.types.InputError` naming the field.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from e3grasp_client import overlay as _core

from model.types import CameraIntrinsics, Grasps, InputError

__all__ = ["draw_grasps", "encode_png"]

encode_png = _core.encode_png


def draw_grasps(
    rgb: np.ndarray,
    grasps: Grasps,
    intrinsics: CameraIntrinsics | Mapping[str, Any] | np.ndarray,
    top_k: int | None = 20,
    heatmap: np.ndarray | None = None,
    **style: Any,
) -> np.ndarray:
    """Draw the ``top_k`` best grasps (and optionally the location heatmap) on a copy of ``rgb``.

    Args:
        rgb: (H, W, 3) uint8 RGB image the grasps were detected in.
        grasps: grasps in the camera frame of ``rgb`` (e.g. ``DetectionResult.grasps``).
        intrinsics: intrinsics of ``rgb``: ``CameraIntrinsics``, a mapping with fx, fy, cx, cy (or K),
            or a 3×3 matrix.
        top_k: draw at most this many grasps (``None`` = all).
        heatmap: optional (H, W) float heatmap in [0, 1] (``DetectionResult.heatmap``).
        **style: ``heatmap_alpha``, ``thickness``, ``labels``, ``score_range`` of
            :func:`e3grasp_client.overlay.draw_grasps`.

    Returns:
        (H, W, 3) uint8 RGB image.

    Raises:
        InputError: ``field`` is ``rgb``, ``heatmap``, ``top_k`` or ``intrinsics.*``.
    """
    k = CameraIntrinsics.from_any(intrinsics)
    try:
        return _core.draw_grasps(rgb, grasps, k, top_k=top_k, heatmap=heatmap, **style)
    except ValueError as err:
        field, _, message = str(err).partition(": ")
        raise InputError(field, message or str(err)) from None
