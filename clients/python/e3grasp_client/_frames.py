"""Client-side frame checks and encoding: numpy arrays (or already-encoded PNG/JPEG bytes) → wire parts.

Checks run before anything is sent, so a wrong shape or dtype fails fast with ``InvalidRequest``. Arrays
go out raw by default; ``rgb_encoding`` / ``depth_encoding`` / ``jpeg_quality`` among ``detect``'s
keyword arguments compress them first (:mod:`e3grasp_client.codecs`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from e3grasp_client._errors import InvalidRequest
from e3grasp_client.camera import CameraIntrinsics, InputError
from e3grasp_client.codecs import FrameEncoding, encode_depth_png, encode_jpeg, encode_rgb_png

ImageLike = Any  # np.ndarray, or bytes holding a PNG / JPEG file
OPTION_ALIASES = {"top_k": "max_grasps"}
MASK_NAMES = ("workspace_mask", "object_mask")


@dataclass
class Frame:
    """One RGB-D frame for ``stream()`` (``detect()`` takes the same fields as arguments).

    Attributes:
        rgb: (H, W, 3) uint8 RGB array, or PNG/JPEG bytes.
        depth: (H, W) uint16 (sensor units) or float32 array, or 16-bit PNG bytes.
        intrinsics: mapping with fx, fy, cx, cy, or a 3×3 matrix K.
        depth_scale: metres per depth unit (RealSense D4xx: 0.001).
        request_id: echoed in the result (the stream client numbers frames when empty).
        frame_id: camera frame name echoed in the grasps.
        stamp: capture time (s), echoed.
        options: detection options (``max_grasps``/``top_k``, ``min_score``, ``extrinsics`` ...), and the
            client-side encodings ``rgb_encoding``, ``jpeg_quality``, ``depth_encoding`` (as ``detect``).
    """

    rgb: ImageLike
    depth: ImageLike
    intrinsics: Any
    depth_scale: float = 0.001
    request_id: str = ""
    frame_id: str = ""
    stamp: float = 0.0
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class Part:
    """One payload: bytes plus how the server should read it.

    ``data`` of a raw array is a flat byte view of the (contiguous) array, not a copy: a 1280x720 frame
    is 4.6 MB and every copy costs about half a millisecond. Keep the array unchanged until the call
    returns.
    """

    data: bytes | memoryview
    encoding: str  # "raw", "png", "jpeg"
    height: int | None = None  # known when the client encoded an array (None for bytes the caller encoded)
    width: int | None = None
    dtype: str | None = None  # depth only: "uint16" or "float32"


def _sniff(data: bytes) -> str:
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    raise InvalidRequest("bytes payloads must be PNG or JPEG files; pass raw pixels as numpy arrays", "rgb")


RAW = FrameEncoding()


def encode_rgb(rgb: ImageLike, encoding: FrameEncoding = RAW) -> Part:
    """RGB arrays as raw bytes, PNG or JPEG (``encoding.rgb``), or the given PNG/JPEG bytes as they are."""
    if isinstance(rgb, (bytes, bytearray, memoryview)):
        data = bytes(rgb)
        kind = _sniff(data)
        if encoding.rgb not in ("raw", kind):
            raise InvalidRequest(
                f"rgb_encoding: the rgb bytes are already {kind.upper()}; the client does not re-encode files",
                "rgb_encoding",
            )
        return Part(data, kind)
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InvalidRequest(f"rgb must have shape (H, W, 3), got {a.shape}", "rgb")
    if a.dtype != np.uint8:
        raise InvalidRequest(f"rgb must be uint8, got {a.dtype}", "rgb")
    h, w = a.shape[:2]
    if encoding.rgb == "png":
        return Part(encode_rgb_png(a), "png", h, w)
    if encoding.rgb == "jpeg":
        return Part(encode_jpeg(a, encoding.jpeg_quality), "jpeg", h, w)
    return Part(_byte_view(a), "raw", h, w)


def _byte_view(a: np.ndarray) -> memoryview:
    """A flat ``B``-format view of the array's bytes (copies only when it is not C-contiguous)."""
    return np.ascontiguousarray(a).data.cast("B")


def encode_depth(depth: ImageLike, encoding: FrameEncoding = RAW) -> Part:
    """Depth arrays as raw little-endian uint16/float32 or a 16-bit PNG (``encoding.depth``, uint16 only),
    or the given 16-bit PNG bytes as they are."""
    if isinstance(depth, (bytes, bytearray, memoryview)):
        data = bytes(depth)
        kind = _sniff(data)
        if kind != "png":
            raise InvalidRequest("depth bytes must be a 16-bit PNG (JPEG is lossy)", "depth")
        return Part(data, kind)
    a = np.asarray(depth)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim != 2:
        raise InvalidRequest(f"depth must have shape (H, W), got {a.shape}", "depth")
    if encoding.depth == "png" and a.dtype in (np.uint16, np.float32, np.float64):
        return Part(encode_depth_png(a), "png", a.shape[0], a.shape[1])  # refuses float: PNG holds integers
    if a.dtype == np.uint16:
        return Part(_byte_view(a.astype("<u2", copy=False)), "raw", a.shape[0], a.shape[1], "uint16")
    if a.dtype in (np.float32, np.float64):
        return Part(_byte_view(a.astype("<f4", copy=False)), "raw", a.shape[0], a.shape[1], "float32")
    raise InvalidRequest(f"depth must be uint16 (sensor units) or float32, got {a.dtype}", "depth")


def encode_mask(mask: Any, name: str) -> Part:
    """A mask array (non-zero = True) as raw uint8, or given PNG bytes."""
    if isinstance(mask, (bytes, bytearray, memoryview)):
        return Part(bytes(mask), "png")
    a = np.asarray(mask)
    if a.ndim != 2:
        raise InvalidRequest(f"{name} must have shape (H, W), got {a.shape}", name)
    return Part((a != 0).astype(np.uint8).tobytes(), "raw", a.shape[0], a.shape[1])


def normalize_intrinsics(intrinsics: Any) -> dict[str, float]:
    """{fx, fy, cx, cy} as the wire carries them, read by :meth:`CameraIntrinsics.from_any`.

    Raises:
        InvalidRequest: the intrinsics are missing or malformed (``field`` names the value at fault).
    """
    try:
        return CameraIntrinsics.from_any(intrinsics).as_dict()
    except InputError as err:
        raise InvalidRequest(str(err), err.field) from None


def normalize_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """JSON-friendly options: aliases resolved (``top_k`` → ``max_grasps``), arrays → lists."""
    out: dict[str, Any] = {}
    for key, value in options.items():
        name = OPTION_ALIASES.get(key, key)
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif isinstance(value, np.generic):
            value = value.item()
        out[name] = value
    return out


@dataclass
class EncodedFrame:
    """A frame checked and encoded by the client, ready for either transport to wrap.

    Attributes:
        rgb, depth: the pixel payloads.
        masks: ``workspace_mask`` / ``object_mask`` payloads given.
        intrinsics: {fx, fy, cx, cy}, checked.
        depth_scale: metres per depth unit.
        options: JSON-friendly options, aliases resolved.
        request_id, frame_id, stamp: echoed by the server.
    """

    rgb: Part
    depth: Part
    masks: dict[str, Part]
    intrinsics: dict[str, float]
    depth_scale: float
    options: dict[str, Any]
    request_id: str = ""
    frame_id: str = ""
    stamp: float = 0.0

    @property
    def size(self) -> Part:
        """The payload that knows the image size (one the client made from an array), else the depth part."""
        return self.rgb if self.rgb.height is not None else self.depth


def encode_frame(
    rgb: ImageLike, depth: ImageLike, intrinsics: Any, depth_scale: float = 0.001, **fields: Any
) -> EncodedFrame:
    """Check and encode one frame before anything is sent (the arguments of ``detect``).

    Args:
        rgb, depth, intrinsics, depth_scale: as ``detect`` takes them.
        **fields: ``request_id``, ``frame_id``, ``stamp``, ``workspace_mask`` and ``object_mask`` when given;
            ``rgb_encoding`` (``"raw"``, ``"png"``, ``"jpeg"``), ``jpeg_quality`` (1–100, default 90) and
            ``depth_encoding`` (``"raw"``, ``"png"``) say how arrays are compressed before sending (default
            raw; :class:`~e3grasp_client.codecs.FrameEncoding`); every other name is a detection option.

    Raises:
        InvalidRequest: a shape, dtype, size, encoding or intrinsics value is wrong (``field`` names it).
        ImportError: ``rgb_encoding="jpeg"`` without OpenCV installed.
    """
    encoding = FrameEncoding.pop_from(fields)
    rgb_part, depth_part = encode_rgb(rgb, encoding), encode_depth(depth, encoding)
    check_same_size(rgb_part, depth_part)
    echo = {name: fields.pop(name, default) for name, default in (("request_id", ""), ("frame_id", ""), ("stamp", 0.0))}
    masks = {name: encode_mask(mask, name) for name in MASK_NAMES if (mask := fields.pop(name, None)) is not None}
    return EncodedFrame(
        rgb_part, depth_part, masks, normalize_intrinsics(intrinsics), float(depth_scale), normalize_options(fields),
        str(echo["request_id"]), str(echo["frame_id"]), float(echo["stamp"]),
    )  # fmt: skip


def check_same_size(rgb: Part, depth: Part) -> None:
    if rgb.height is not None and depth.height is not None and (rgb.height, rgb.width) != (depth.height, depth.width):
        raise InvalidRequest(
            f"depth is {depth.width}x{depth.height} but rgb is {rgb.width}x{rgb.height}; they must be registered",
            "depth",
        )
