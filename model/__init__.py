"""E3GNet: network, pre/post-processing and weights I/O for 6-DoF grasp detection."""

from model.types import CameraIntrinsics, DetectionResult, DetectOptions, FrameRequest, Grasps, InputError

__all__ = ["CameraIntrinsics", "DetectOptions", "DetectionResult", "FrameRequest", "Grasps", "InputError"]
