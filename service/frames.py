"""Transport-neutral frames: what REST and gRPC both parse into (``RawFrame``) and decode from.

Both transports fill a :class:`RawFrame` (payload bytes + metadata), then :func:`decode_frame` turns it
into the detector's ``FrameRequest``, so the two cannot drift in what they accept. The detector's
``validate`` then checks it once and returns the ``CheckedFrame`` the batcher carries.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from e3grasp_client.wire import Buffer

from model.types import CameraIntrinsics, DetectOptions, FrameRequest, InputError
from service.codecs import decode_depth, decode_mask, decode_rgb, sniff
from service.errors import InvalidInput
from service.shared_memory import SharedMemoryRef

MASK_FIELDS = ("workspace_mask", "object_mask")
MAX_ID_CHARS = 256


@dataclass
class RawFrame:
    """One request as received, before decoding.

    Attributes:
        rgb, depth: payload bytes (raw pixels, PNG or JPEG).
        intrinsics: anything ``CameraIntrinsics.from_any`` takes; ``None`` = missing.
        rgb_encoding, depth_encoding: ``auto``/``raw``/``png``/``jpeg``.
        depth_dtype: ``uint16``/``float32`` for raw depth.
        height, width: image size (required for raw payloads).
        depth_scale: metres per depth unit.
        options: option mapping (``DetectOptions`` field names).
        masks: optional ``workspace_mask`` / ``object_mask`` payloads with their encodings.
        request_id, frame_id, stamp: echoed in the response.
        timeout_s: the request's own deadline, if it gave one.
        rgb_shm, depth_shm: same-host shared-memory references instead of ``rgb`` / ``depth`` bytes
            (``service.shared_memory.resolve_frame`` swaps in views of the region before decoding).
    """

    rgb: Buffer
    depth: Buffer
    intrinsics: Any
    rgb_encoding: str = "auto"
    depth_encoding: str = "auto"
    depth_dtype: str = "uint16"
    height: int | None = None
    width: int | None = None
    depth_scale: float | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    masks: dict[str, tuple[Buffer, str]] = field(default_factory=dict)
    request_id: str = ""
    frame_id: str = ""
    stamp: float = 0.0
    timeout_s: float | None = None
    rgb_shm: SharedMemoryRef | None = None
    depth_shm: SharedMemoryRef | None = None

    @property
    def needs_codec(self) -> bool:
        """True when some payload is PNG/JPEG (worth decoding off the event loop)."""
        blobs = [self.rgb, self.depth, *(m for m, _ in self.masks.values())]
        return any(sniff(b[:8]) != "raw" for b in blobs if b)


@dataclass
class DecodedFrame:
    """A decoded request: the detector's input plus what the response echoes."""

    request: FrameRequest
    request_id: str
    frame_id: str
    stamp: float
    decode_ms: float


def _short_text(name: str, value: str) -> str:
    if len(value) > MAX_ID_CHARS:
        raise InvalidInput(name, f"must be at most {MAX_ID_CHARS} characters")
    return value


def decode_frame(raw: RawFrame, *, max_pixels: int) -> DecodedFrame:
    """Decode payloads and build the detector's request: intrinsics and options parsed, masks decoded.

    The frame's own checks (RGB/depth sizes, dtypes, depth scale, mask sizes) are the detector's
    ``validate``, run next by :meth:`service.core.GraspService.detect`, which also turns the model's
    ``InputError`` into ``InvalidInput`` (the one place that does).

    Raises:
        InvalidInput: a payload or envelope field is malformed (``rgb``, ``depth``, ``height``, masks ...).
        InputError: the model's types refused a value (``intrinsics.fx``, ``options.max_grasps`` ...).
        PayloadTooLarge: an image is over ``max_pixels``.
    """
    started = time.perf_counter()
    try:
        intrinsics = CameraIntrinsics.from_any(raw.intrinsics)
        option_values = dict(raw.options or {})
        for name in MASK_FIELDS:
            if name in option_values:
                raise InvalidInput(f"options.{name}", f"send the mask as its own '{name}' part, not in options")
        request_id = _short_text("request_id", raw.request_id) or uuid.uuid4().hex[:16]
        frame_id = _short_text("frame_id", raw.frame_id) or str(option_values.get("frame_id", "camera"))
        option_values["frame_id"] = frame_id
        rgb = decode_rgb(raw.rgb, raw.rgb_encoding, raw.height, raw.width, max_pixels=max_pixels)
        depth = decode_depth(
            raw.depth, raw.depth_encoding, raw.depth_dtype, raw.height, raw.width, max_pixels=max_pixels
        )
        if raw.height and raw.width and (raw.height, raw.width) != rgb.shape[:2]:
            raise InvalidInput(
                "height", f"says {raw.width}x{raw.height} but the images are {rgb.shape[1]}x{rgb.shape[0]}"
            )
        h, w = rgb.shape[:2]
        for name, (data, encoding) in raw.masks.items():
            if name not in MASK_FIELDS:
                raise InvalidInput(name, f"unknown mask; use one of {MASK_FIELDS}")
            if data:
                option_values[name] = decode_mask(data, encoding, h, w, max_pixels=max_pixels, field=name)
        options = DetectOptions.from_mapping(option_values)
    except TypeError as err:  # e.g. an option of the wrong type that the dataclass could not check
        raise InputError("options", str(err)) from None
    scale = 0.001 if raw.depth_scale is None else raw.depth_scale  # checked with the frame, by the detector
    frame = FrameRequest(rgb=rgb, depth=depth, intrinsics=intrinsics, depth_scale=scale, options=options)
    return DecodedFrame(frame, request_id, frame_id, float(raw.stamp or 0.0), (time.perf_counter() - started) * 1e3)
