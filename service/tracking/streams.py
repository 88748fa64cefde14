"""Per-stream tracker bookkeeping: ``TrackerRegistry`` bounds the trackers held at once, ``StreamTracking``
gives one DetectStream call its tracker (docs/tracking.md); the tracker itself is :mod:`service.tracking.tracker`.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from typing import TYPE_CHECKING

from service.tracking.tracker import GraspTracker, TrackerConfig, rigid_inverse

if TYPE_CHECKING:
    from prometheus_client import CollectorRegistry

    from service.core import DetectOutcome

__all__ = ["StreamTracking", "TrackerRegistry"]


class TrackerRegistry:
    """Hands out at most ``max_streams`` trackers at once and reports them as Prometheus gauges.

    Args:
        max_streams: concurrent tracked streams; a stream asking beyond that is served untracked.
        config: tracker parameters for every stream.
        registry: Prometheus registry for ``e3grasp_tracked_streams`` and ``e3grasp_tracker_bytes``
            (none: no metrics).
    """

    def __init__(
        self, max_streams: int = 1024, config: TrackerConfig | None = None, registry: CollectorRegistry | None = None
    ) -> None:
        if max_streams < 1:
            raise ValueError("max_streams must be >= 1")
        self.max_streams = max_streams
        self.config = config or TrackerConfig()
        self._open: set[int] = set()
        self._trackers: dict[int, GraspTracker] = {}
        self._lock = threading.Lock()
        if registry is not None:
            from prometheus_client import Gauge

            streams = Gauge("e3grasp_tracked_streams", "DetectStream calls holding tracker state", registry=registry)
            streams.set_function(lambda: len(self))
            held = Gauge("e3grasp_tracker_bytes", "Bytes of grasp-track arrays held by open streams", registry=registry)
            held.set_function(lambda: self.nbytes)

    def __len__(self) -> int:
        """Trackers handed out and not yet released."""
        return len(self._trackers)

    @property
    def max_bytes(self) -> int:
        """The memory bound: ``max_streams`` full trackers."""
        return self.max_streams * GraspTracker.max_nbytes(self.config)

    @property
    def nbytes(self) -> int:
        """Bytes held by the open trackers now."""
        with self._lock:
            trackers = list(self._trackers.values())
        return sum(t.nbytes for t in trackers)

    def acquire(self) -> GraspTracker | None:
        """A fresh tracker, or ``None`` when ``max_streams`` are already open."""
        with self._lock:
            if len(self._trackers) >= self.max_streams:
                return None
            tracker = GraspTracker(self.config)
            self._trackers[id(tracker)] = tracker
            return tracker

    def release(self, tracker: GraspTracker) -> None:
        """Free a tracker's state (idempotent)."""
        with self._lock:
            self._trackers.pop(id(tracker), None)
        tracker.reset()


class StreamTracking:
    """The tracking side of one ``DetectStream`` call: a tracker taken lazily, released by :meth:`close`.

    Args:
        registry: where the tracker comes from.
    """

    def __init__(self, registry: TrackerRegistry) -> None:
        self.registry = registry
        self.tracker: GraspTracker | None = None
        self._frame_id: str | None = None
        self._refused = False

    def acquire(self) -> bool:
        """Take the stream's tracker on its first tracked frame (idempotent); False when none was free.

        The servicer calls it as a tracked frame arrives, before detection, so a stream holds its state
        from its first ``track`` request to its end, whatever happens to the frames in between.
        """
        if self.tracker is None and not self._refused:
            self.tracker = self.registry.acquire()
            self._refused = self.tracker is None
        return self.tracker is not None

    def apply(self, outcome: DetectOutcome) -> None:
        """Replace ``outcome.result``'s grasps by tracked ones (base frame when extrinsics were given).

        Adds ``timings_ms["track"]`` and, when the stream could not get a tracker or its tracking frame
        changed, a warning.
        """
        started = time.perf_counter()
        result = outcome.result
        warnings = list(result.warnings)
        if not self.acquire() or self.tracker is None:
            warnings.append(
                f"tracking unavailable: the server already tracks {self.registry.max_streams} streams; "
                "grasps are untracked (track_id 0)"
            )
            outcome.result = replace(result, warnings=warnings)
            return
        base = result.grasps_base
        source = base if base is not None else result.grasps
        if self._frame_id is not None and source.frame_id != self._frame_id:
            warnings.append(f"tracking reset: frame changed from {self._frame_id!r} to {source.frame_id!r}")
            self.tracker.reset()
        self._frame_id = source.frame_id
        tracked = self.tracker.update(source)
        if base is not None:
            camera = tracked.transformed(rigid_inverse(result.options.extrinsics), result.grasps.frame_id)
            outcome.result = replace(result, grasps=camera, grasps_base=tracked, warnings=warnings)
        else:
            outcome.result = replace(result, grasps=tracked, warnings=warnings)
        outcome.timings_ms["track"] = (time.perf_counter() - started) * 1000.0

    def close(self) -> None:
        """Release the tracker (idempotent); the stream's handler calls it in its ``finally``."""
        if self.tracker is not None:
            self.registry.release(self.tracker)
            self.tracker = None
