"""What ``detect`` returns: grasps plus the server's timings, warnings and model id."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from e3grasp_client._errors import E3GraspError
from e3grasp_client.grasps import Grasps


@dataclass
class DetectResult:
    """One frame's answer.

    Attributes:
        grasps: grasps in the camera frame (``grasps.frame_id``), best first.
        grasps_base: the same grasps in the base frame when ``extrinsics`` were given, else ``None``.
        timings: server-side stage times in ms (``decode``, ``queue``, ``inference``, ``preprocess``,
            ``network``, ``postprocess``, ``total``).
        warnings: server notes about the input (e.g. an implausible depth scale).
        model_id: which weights answered.
        request_id: the request's id (echoed or assigned by the server).
        stamp: the frame's capture time, echoed.
        options: the options the server actually applied.
        dropped_request_ids: streams only: earlier frames this one replaced before they were processed.
        error: streams only: why this frame failed (the stream itself goes on); ``None`` when it succeeded.
    """

    grasps: Grasps
    grasps_base: Grasps | None = None
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    model_id: str = ""
    request_id: str = ""
    stamp: float = 0.0
    options: dict[str, Any] = field(default_factory=dict)
    dropped_request_ids: list[str] = field(default_factory=list)
    error: E3GraspError | None = None

    @property
    def ok(self) -> bool:
        """True unless this (stream) frame failed."""
        return self.error is None

    @property
    def best(self) -> Grasps:
        """The top-scoring grasp as a one-element ``Grasps`` (empty when there is none)."""
        return self.grasps.top(1)
