"""PNG/JPEG image codec of the client: cv2 when it is installed, else the standard library's zlib.

``encode_png`` writes 8-bit RGB PNGs, ``encode_png16`` 16-bit grey PNGs (depth frames) and ``decode_image``
reads PNG/JPEG files; without OpenCV a small pure-Python reader handles 8-bit non-interlaced PNGs
(RFC 2083), so a robot controller can write and read overlays with numpy alone.
:mod:`e3grasp_client.overlay` re-exports ``encode_png`` and ``decode_image``.

The zlib writer applies the Sub row filter to every row, vectorised in numpy (a PNG encoder filters the
original bytes, so no row waits for the one before it), then deflates the whole image in one call.
Measured on a 1280x720 mosaic of four real camera frames (../shared/data/real, 2-core VM): RGB
Sub + level 1 gives 49 % of raw in about 50 ms (cv2 level 1: 52 % in 80 ms; no filter: 62 %); depth Sub
+ ``Z_RLE`` gives 18 % of raw in about 16 ms (cv2 level 1: 20 % in 28 ms).
"""

from __future__ import annotations

import struct
import zlib
from typing import Any

import numpy as np

__all__ = ["decode_image", "encode_png", "encode_png16"]


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    crc = zlib.crc32(data, zlib.crc32(kind))  # no kind + data copy of a megabyte IDAT
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc & 0xFFFFFFFF)


def encode_png(rgb: np.ndarray, compression: int = 1, backend: str = "auto") -> bytes:
    """Encode an (H, W, 3) uint8 RGB image as PNG bytes.

    Args:
        rgb: the image.
        compression: zlib level 0–9. The default 1 is the measured sweet spot for photos: at 640×480
            cv2 level 1 took 49 ms (482 kB) vs 230 ms (450 kB) at level 6.
        backend: ``"auto"`` (cv2 when installed, else zlib), ``"cv2"`` or ``"zlib"``.
    """
    image = np.ascontiguousarray(rgb)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"rgb: must be an (H, W, 3) uint8 array, got shape {image.shape} dtype {image.dtype}")
    if backend not in ("auto", "cv2", "zlib"):
        raise ValueError(f"backend: must be auto, cv2 or zlib, got {backend!r}")
    cv2: Any = None
    if backend != "zlib":
        try:
            import cv2
        except ImportError:
            if backend == "cv2":
                raise
    if cv2 is not None:
        ok, data = cv2.imencode(".png", image[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, compression])
        if ok:
            return data.tobytes()
    h, w = image.shape[:2]
    idat = _deflate_sub_filtered(image.reshape(h, w * 3), 3, compression, zlib.Z_DEFAULT_STRATEGY)
    return _png_file(w, h, 8, 2, idat)  # 8-bit RGB


def encode_png16(depth: np.ndarray, compression: int = 1) -> bytes:
    """Encode an (H, W) uint16 image (depth in sensor units) as a lossless 16-bit grey PNG, with zlib only.

    Args:
        depth: the image.
        compression: zlib level 0–9. Depth is deflated with the run-length strategy (``Z_RLE``), which
            on real depth frames is both smaller and faster than the default strategy at any level (runs
            of equal Sub-filtered bytes: flat surfaces and holes), so the level hardly matters.

    Raises:
        ValueError: ``depth`` is not an (H, W) uint16 array.
    """
    image = np.asarray(depth)
    if image.ndim != 2 or image.dtype != np.uint16:
        raise ValueError(f"depth: must be an (H, W) uint16 array, got shape {image.shape} dtype {image.dtype}")
    h, w = image.shape
    rows = np.ascontiguousarray(image, dtype=">u2").view(np.uint8).reshape(h, w * 2)  # PNG is big-endian
    return _png_file(w, h, 16, 0, _deflate_sub_filtered(rows, 2, compression, zlib.Z_RLE))  # 16-bit grey


def _deflate_sub_filtered(rows: np.ndarray, bytes_per_pixel: int, level: int, strategy: int) -> bytes:
    """The IDAT stream of (H, stride) uint8 scanlines, each with the Sub filter (type 1, RFC 2083 §6.3)."""
    h, stride = rows.shape
    lines = np.empty((h, stride + 1), np.uint8)
    lines[:, 0] = 1
    lines[:, 1 : 1 + bytes_per_pixel] = rows[:, :bytes_per_pixel]
    np.subtract(rows[:, bytes_per_pixel:], rows[:, :-bytes_per_pixel], out=lines[:, 1 + bytes_per_pixel :])
    deflate = zlib.compressobj(level, strategy=strategy)
    return deflate.compress(lines.data) + deflate.flush()


def _png_file(width: int, height: int, bit_depth: int, color_type: int, idat: bytes) -> bytes:
    header = struct.pack(">IIBBBBB", width, height, bit_depth, color_type, 0, 0, 0)  # no interlace
    return b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", header) + _png_chunk(b"IDAT", idat) + _png_chunk(b"IEND", b"")


def _unfilter_row(kind: int, row: bytearray, prior: bytes | bytearray, bpp: int) -> None:
    """Undo one PNG scanline filter in place (RFC 2083 §6); Average and Paeth need the left neighbour."""
    n = len(row)
    if kind == 1:
        for x in range(bpp, n):
            row[x] = (row[x] + row[x - bpp]) & 0xFF
    elif kind == 2:
        for x in range(n):
            row[x] = (row[x] + prior[x]) & 0xFF
    elif kind == 3:
        for x in range(n):
            left = row[x - bpp] if x >= bpp else 0
            row[x] = (row[x] + ((left + prior[x]) >> 1)) & 0xFF
    elif kind == 4:
        for x in range(n):
            a = row[x - bpp] if x >= bpp else 0
            b = prior[x]
            c = prior[x - bpp] if x >= bpp else 0
            p = a + b - c
            pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
            row[x] = (row[x] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 0xFF
    elif kind != 0:
        raise ValueError(f"rgb: PNG row filter {kind} is not valid")


def _decode_png_8bit(data: bytes) -> np.ndarray:
    """Minimal decoder for 8-bit, non-interlaced grey/RGB/RGBA PNGs (the fallback when cv2 is absent)."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("rgb: not a PNG file")
    pos, header, idat = 8, b"", []
    while pos + 8 <= len(data):
        (length,), kind = struct.unpack(">I", data[pos : pos + 4]), data[pos + 4 : pos + 8]
        chunk = data[pos + 8 : pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = chunk
        elif kind == b"IDAT":
            idat.append(chunk)
        elif kind == b"IEND":
            break
    if len(header) != 13:
        raise ValueError("rgb: PNG without a valid IHDR chunk")
    width, height, bit_depth, color_type, _, _, interlace = struct.unpack(">IIBBBBB", header)
    channels = {0: 1, 2: 3, 4: 2, 6: 4}.get(color_type)
    if bit_depth != 8 or channels is None or interlace:
        raise ValueError(
            "rgb: without OpenCV only 8-bit non-interlaced PNGs can be read; install opencv-python-headless"
        )
    stride = width * channels
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error as err:
        raise ValueError(f"rgb: corrupt PNG data: {err}") from None
    if len(raw) != height * (stride + 1):
        raise ValueError("rgb: PNG data does not match its header")
    pixels = bytearray(height * stride)
    prior: bytes | bytearray = bytes(stride)
    for y in range(height):
        start = y * (stride + 1)
        row = bytearray(raw[start + 1 : start + 1 + stride])
        _unfilter_row(raw[start], row, prior, channels)
        pixels[y * stride : (y + 1) * stride] = row
        prior = row
    image = np.frombuffer(bytes(pixels), np.uint8).reshape(height, width, channels)
    if channels in (1, 2):
        return np.repeat(image[..., :1], 3, axis=2)
    return image[..., :3].copy()


def decode_image(data: bytes) -> np.ndarray:
    """PNG/JPEG bytes → (H, W, 3) uint8 RGB.

    Uses cv2 when installed, else a pure-Python reader for 8-bit PNGs (slow, seconds at 640×480, but it
    keeps the client free of compiled image libraries).
    """
    try:
        import cv2
    except ImportError:
        if data[:3] == b"\xff\xd8\xff":
            raise ValueError("rgb: reading JPEG needs opencv-python-headless") from None
        return _decode_png_8bit(data)
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("rgb: not a readable PNG/JPEG image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
