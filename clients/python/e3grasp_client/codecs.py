"""Client-side compression of numpy frames: which encodings a frame may use, and the PNG/JPEG writers.

``detect(..., rgb_encoding="jpeg", jpeg_quality=85, depth_encoding="png")`` on either client compresses
the arrays before they are sent; the wire contract (``Encoding`` in ``protos/e3grasp/v1/grasp.proto``)
carries RAW, PNG (8-bit RGB, 16-bit depth) and JPEG (RGB only), and the server decodes all three.

* PNG uses the package's own numpy + zlib writer (:mod:`e3grasp_client.png`): lossless, no extra
  dependency, and faster than OpenCV's at the same level on camera frames.
* JPEG needs OpenCV (``pip install 'e3grasp-client[codecs]'``), imported only when a frame asks for it;
  without it the call raises ``ImportError`` naming the extra.
* Depth stays lossless: JPEG is refused for depth, and PNG carries 16-bit integers only, so float32 depth
  must be sent raw (or converted to uint16 sensor units with a ``depth_scale`` by the caller).

Which to pick: docs/serving-performance.md ("Compressed frames") measures bytes, encode cost and latency
over 100 Mbit/s, 1 Gbit/s and loopback.
"""

from __future__ import annotations

from collections.abc import MutableMapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from e3grasp_client._errors import InvalidRequest
from e3grasp_client.png import encode_png, encode_png16

__all__ = ["DEPTH_ENCODINGS", "RGB_ENCODINGS", "FrameEncoding", "encode_depth_png", "encode_jpeg", "encode_rgb_png"]

RGB_ENCODINGS = ("raw", "png", "jpeg")
DEPTH_ENCODINGS = ("raw", "png")
DEFAULT_JPEG_QUALITY = 90
PNG_LEVEL = 1  # zlib level: measured sweet spot (level 3 saves ~4 % of the bytes for ~1.7x the time)


@dataclass(frozen=True)
class FrameEncoding:
    """How the client encodes a frame's numpy arrays (already-encoded bytes are sent as they are).

    Attributes:
        rgb: ``"raw"`` (default), ``"png"`` (lossless) or ``"jpeg"`` (lossy, needs OpenCV).
        depth: ``"raw"`` (default) or ``"png"`` (lossless, uint16 depth only).
        jpeg_quality: JPEG quality 1–100 (OpenCV's scale), used when ``rgb == "jpeg"``.
    """

    rgb: str = "raw"
    depth: str = "raw"
    jpeg_quality: int = DEFAULT_JPEG_QUALITY

    def __post_init__(self) -> None:
        _check_name(self.rgb, RGB_ENCODINGS, "rgb_encoding")
        if self.depth == "jpeg":
            raise InvalidRequest("depth_encoding: JPEG is lossy and never used for depth; use 'png' or 'raw'",
                                 "depth_encoding")  # fmt: skip
        _check_name(self.depth, DEPTH_ENCODINGS, "depth_encoding")
        q = self.jpeg_quality
        if isinstance(q, bool) or not isinstance(q, (int, np.integer)) or not 1 <= q <= 100:
            raise InvalidRequest(f"jpeg_quality: must be an integer from 1 to 100, got {q!r}", "jpeg_quality")

    @classmethod
    def pop_from(cls, fields: MutableMapping[str, Any]) -> FrameEncoding:
        """Take ``rgb_encoding``, ``depth_encoding`` and ``jpeg_quality`` out of ``detect``'s keyword
        arguments (what is left are detection options), checked.

        Raises:
            InvalidRequest: an unknown encoding, JPEG for depth, or a quality outside 1–100 (``field``
                names the argument).
        """
        return cls(
            fields.pop("rgb_encoding", "raw"),
            fields.pop("depth_encoding", "raw"),
            fields.pop("jpeg_quality", DEFAULT_JPEG_QUALITY),
        )


def _check_name(value: Any, allowed: tuple[str, ...], field: str) -> None:
    if not isinstance(value, str) or value not in allowed:
        raise InvalidRequest(f"{field}: must be one of {', '.join(allowed)}, got {value!r}", field)


def encode_rgb_png(rgb: np.ndarray) -> bytes:
    """(H, W, 3) uint8 RGB → lossless 8-bit PNG bytes (numpy + zlib, level :data:`PNG_LEVEL`)."""
    return encode_png(rgb, PNG_LEVEL, backend="zlib")


def encode_depth_png(depth: np.ndarray) -> bytes:
    """(H, W) uint16 depth → lossless 16-bit grey PNG bytes (numpy + zlib).

    Raises:
        InvalidRequest: ``depth`` is float (PNG holds integers; send it raw or as uint16 sensor units).
    """
    if depth.dtype != np.uint16:
        raise InvalidRequest(
            f"depth_encoding: PNG holds 16-bit integer depth, got {depth.dtype}; send uint16 sensor units "
            "(with their depth_scale) or depth_encoding='raw'",
            "depth_encoding",
        )
    return encode_png16(depth, PNG_LEVEL)


def encode_jpeg(rgb: np.ndarray, quality: int = DEFAULT_JPEG_QUALITY) -> bytes:
    """(H, W, 3) uint8 RGB → JPEG bytes (OpenCV, 4:2:0 chroma).

    Raises:
        ImportError: OpenCV is not installed (the message names the ``codecs`` extra).
    """
    try:
        import cv2
    except ImportError as err:
        raise ImportError(
            "rgb_encoding='jpeg' needs OpenCV: pip install 'e3grasp-client[codecs]' (opencv-python-headless), "
            "or send rgb_encoding='png' / 'raw'"
        ) from err
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise InvalidRequest("rgb: OpenCV could not encode this image as JPEG", "rgb")
    return data.tobytes()
