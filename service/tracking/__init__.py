"""Grasp tracking across a DetectStream's frames (docs/tracking.md): the tracker and its per-stream bookkeeping."""

from service.tracking.streams import StreamTracking, TrackerRegistry
from service.tracking.tracker import TRACK_BYTES, GraspTracker, TrackerConfig, pose_distances

__all__ = ["TRACK_BYTES", "GraspTracker", "StreamTracking", "TrackerConfig", "TrackerRegistry", "pose_distances"]
