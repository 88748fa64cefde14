"""The REST-shaped JSON of a detection, both ways: one writer for the server and both CLIs, one reader.

``detection_json`` writes the body of ``POST /v1/grasps`` (``DetectResponse`` in the OpenAPI schema);
the service's routes, ``e3grasp detect`` and ``e3grasp-client detect`` all call it, so a grasp file
written by either CLI reads like a server response. ``result_from_json`` reads it back into a
:class:`~e3grasp_client.DetectResult`. Grasps are ``Grasps.to_dicts()`` items: score, width, height,
depth, position (m), quaternion (x, y, z, w), rotation_matrix, object_id, frame_id.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from e3grasp_client._result import DetectResult
from e3grasp_client.grasps import Grasps

__all__ = ["detection_json", "result_from_json"]


def detection_json(
    grasps: Grasps,
    *,
    model_id: str,
    timings_ms: Mapping[str, float],
    warnings: Sequence[str],
    options: Mapping[str, Any],
    grasps_base: Grasps | None = None,
    request_id: str = "",
    stamp: float = 0.0,
) -> dict[str, Any]:
    """A detection as the REST API's JSON body.

    Args:
        grasps: grasps in the camera frame (``grasps.frame_id``), best first.
        model_id: which weights answered.
        timings_ms: per-stage wall times (ms).
        warnings: notes about the input.
        options: the options actually applied (JSON-friendly).
        grasps_base: the same grasps in the base frame, when extrinsics were given.
        request_id, stamp: the request's echoed id and capture time.

    Returns:
        a dict with request_id, model_id, frame_id, stamp, grasps, base_frame_id, grasps_base,
        timings_ms, warnings and options (``base_frame_id`` / ``grasps_base`` are ``None`` without
        extrinsics).
    """
    return {
        "request_id": request_id,
        "model_id": model_id,
        "frame_id": grasps.frame_id,
        "stamp": stamp,
        "grasps": grasps.to_dicts(),
        "base_frame_id": None if grasps_base is None else grasps_base.frame_id,
        "grasps_base": None if grasps_base is None else grasps_base.to_dicts(),
        "timings_ms": dict(timings_ms),
        "warnings": list(warnings),
        "options": dict(options),
    }


def result_from_json(body: Mapping[str, Any]) -> DetectResult:
    """A ``DetectResult`` from a REST response body (or a CLI's grasp file)."""
    grasps = Grasps.from_dicts(body.get("grasps") or [], frame_id=body.get("frame_id") or "camera")
    base = body.get("grasps_base")
    return DetectResult(
        grasps=grasps,
        grasps_base=None if base is None else Grasps.from_dicts(base, frame_id=body.get("base_frame_id") or "base"),
        timings=dict(body.get("timings_ms") or {}),
        warnings=list(body.get("warnings") or []),
        model_id=body.get("model_id", ""),
        request_id=body.get("request_id", ""),
        stamp=float(body.get("stamp") or 0.0),
        options=dict(body.get("options") or {}),
    )
