"""Image payload decoding with size caps: raw little-endian pixels, PNG (8/16-bit) and JPEG.

Image sizes are read from the PNG/JPEG header *before* decoding, so a small compressed file that
would expand to gigabytes (a decompression bomb) is refused with ``PayloadTooLarge``. Raw payloads
are wrapped zero-copy with ``np.frombuffer``. Every failure names the request field.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np
from e3grasp_client.wire import Buffer

from service.errors import InvalidInput, PayloadTooLarge

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8\xff"
ENCODINGS = ("auto", "raw", "png", "jpeg")
DEPTH_DTYPES: dict[str, np.dtype] = {"uint16": np.dtype("<u2"), "float32": np.dtype("<f4")}


def sniff(data: Buffer) -> str:
    """``"png"``, ``"jpeg"`` or ``"raw"`` from the payload's signature."""
    if data[:8] == PNG_SIGNATURE:
        return "png"
    if data[:3] == JPEG_SIGNATURE:
        return "jpeg"
    return "raw"


def encoded_size(data: Buffer, encoding: str, field: str) -> tuple[int, int]:
    """(height, width) from a PNG IHDR or JPEG SOF header, without decoding pixels."""
    if encoding == "png":
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise InvalidInput(field, "broken PNG: no IHDR header")
        width, height = struct.unpack(">II", data[16:24])
        return height, width
    # JPEG: walk the marker segments up to the first start-of-frame (SOF0..SOF15 minus DHT/JPG/DAC).
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            raise InvalidInput(field, "broken JPEG: bad marker")
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return height, width
        i += 2 + length
    raise InvalidInput(field, "broken JPEG: no frame header")


def _check_shape(field: str, height: int, width: int, max_pixels: int) -> None:
    if height <= 0 or width <= 0:
        raise InvalidInput(field, f"image size must be positive, got {height}x{width} (height x width)")
    if height * width > max_pixels:
        raise PayloadTooLarge(
            f"{field}: {width}x{height} = {height * width} pixels exceeds the limit of {max_pixels}", field
        )


def _decode_encoded(data: Buffer, encoding: str, field: str, flags: int, max_pixels: int) -> np.ndarray:
    h, w = encoded_size(data, encoding, field)
    _check_shape(field, h, w, max_pixels)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        raise InvalidInput(field, f"could not decode {encoding.upper()} data (corrupt or truncated)")
    return image


def _resolve(data: Buffer, encoding: str, field: str) -> str:
    if not data:
        raise InvalidInput(field, "required (empty payload)")
    encoding = (encoding or "auto").lower()
    if encoding not in ENCODINGS:
        raise InvalidInput(f"{field}_encoding", f"must be one of {ENCODINGS}, got {encoding!r}")
    return sniff(data) if encoding == "auto" else encoding


def _raw_shape(field: str, height: int | None, width: int | None, max_pixels: int) -> tuple[int, int]:
    if not height or not width:
        raise InvalidInput("height" if not height else "width", f"required for raw {field}")
    _check_shape(field, int(height), int(width), max_pixels)
    return int(height), int(width)


def decode_rgb(
    data: Buffer, encoding: str, height: int | None, width: int | None, *, max_pixels: int, field: str = "rgb"
) -> np.ndarray:
    """Decode an RGB image to (H, W, 3) uint8 RGB.

    Args:
        data: raw (H*W*3 bytes, RGB order), PNG or JPEG payload.
        encoding: ``auto``/``raw``/``png``/``jpeg``; ``auto`` sniffs the signature.
        height, width: required for raw; for PNG/JPEG ``None``/0 skips the check.
        max_pixels: decoded size cap.
        field: name used in error messages.
    """
    kind = _resolve(data, encoding, field)
    if kind == "raw":
        h, w = _raw_shape(field, height, width, max_pixels)
        if len(data) != h * w * 3:
            raise InvalidInput(field, f"raw RGB must be {h}x{w}x3 = {h * w * 3} bytes, got {len(data)}")
        return np.frombuffer(data, np.uint8).reshape(h, w, 3)
    bgr = _decode_encoded(data, kind, field, cv2.IMREAD_COLOR, max_pixels)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def decode_depth(
    data: Buffer,
    encoding: str,
    dtype: str,
    height: int | None,
    width: int | None,
    *,
    max_pixels: int,
    field: str = "depth",
) -> np.ndarray:
    """Decode a depth image to (H, W) uint16 or float32 sensor units.

    Args:
        data: raw little-endian pixels or a 16-bit single-channel PNG (JPEG is refused: lossy).
        encoding: ``auto``/``raw``/``png``.
        dtype: ``uint16`` or ``float32`` for raw payloads.
        height, width: required for raw.
        max_pixels: decoded size cap.
        field: name used in error messages.
    """
    kind = _resolve(data, encoding, field)
    if kind == "jpeg":
        raise InvalidInput(field, "JPEG is lossy and not accepted for depth; send 16-bit PNG or raw")
    if kind == "raw":
        if dtype not in DEPTH_DTYPES:
            raise InvalidInput("depth_dtype", f"must be one of {sorted(DEPTH_DTYPES)}, got {dtype!r}")
        h, w = _raw_shape(field, height, width, max_pixels)
        item = DEPTH_DTYPES[dtype]
        if len(data) != h * w * item.itemsize:
            raise InvalidInput(
                field,
                f"raw {dtype} depth must be {h}x{w}x{item.itemsize} = {h * w * item.itemsize} bytes, "
                f"got {len(data)} (wrong depth_dtype or size?)",
            )
        return np.frombuffer(data, item).reshape(h, w)
    depth = _decode_encoded(data, kind, field, cv2.IMREAD_UNCHANGED, max_pixels)
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise InvalidInput(
            field, f"depth PNG must be 16-bit single-channel, got {depth.dtype} with shape {depth.shape}"
        )
    return depth


def decode_mask(data: Buffer, encoding: str, height: int, width: int, *, max_pixels: int, field: str) -> np.ndarray:
    """Decode a mask (PNG or raw uint8, non-zero = True) to an (H, W) bool array of the frame's size."""
    kind = _resolve(data, encoding, field)
    if kind == "raw":
        if len(data) != height * width:
            raise InvalidInput(field, f"raw mask must be {height}x{width} = {height * width} bytes, got {len(data)}")
        return np.frombuffer(data, np.uint8).reshape(height, width) != 0
    mask = _decode_encoded(data, kind, field, cv2.IMREAD_GRAYSCALE, max_pixels)
    if mask.shape != (height, width):
        raise InvalidInput(field, f"mask is {mask.shape[1]}x{mask.shape[0]}, the frame is {width}x{height}")
    return mask != 0
