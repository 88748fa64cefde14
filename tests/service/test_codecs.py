"""Payload decoding: raw/PNG/JPEG, header-checked pixel caps, and errors naming the field."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

from service.codecs import decode_depth, decode_mask, decode_rgb, encoded_size
from service.errors import InvalidInput, PayloadTooLarge

CAP = 4096 * 4096


def png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    assert ok
    return data.tobytes()


def test_png_jpeg_and_raw_rgb_decode_to_rgb_order():
    rgb = np.zeros((20, 30, 3), np.uint8)
    rgb[..., 0] = 200  # red
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    assert np.array_equal(decode_rgb(png(bgr), "auto", None, None, max_pixels=CAP), rgb)
    ok, jpeg = cv2.imencode(".jpg", bgr)
    decoded = decode_rgb(jpeg.tobytes(), "auto", 20, 30, max_pixels=CAP)
    assert decoded.shape == (20, 30, 3) and abs(int(decoded[..., 0].mean()) - 200) < 5
    assert np.array_equal(decode_rgb(rgb.tobytes(), "raw", 20, 30, max_pixels=CAP), rgb)
    assert encoded_size(jpeg.tobytes(), "jpeg", "rgb") == (20, 30)


def test_depth_png16_and_raw_float32():
    depth = (np.arange(600, dtype=np.uint16).reshape(20, 30) * 7).astype(np.uint16)
    assert np.array_equal(decode_depth(png(depth), "png", "uint16", None, None, max_pixels=CAP), depth)
    metres = depth.astype(np.float32) / 1000
    out = decode_depth(metres.astype("<f4").tobytes(), "raw", "float32", 20, 30, max_pixels=CAP)
    assert out.dtype == np.float32 and np.array_equal(out, metres)


def test_decompression_bomb_is_refused_from_the_header():
    # A valid-looking PNG header claiming 20000 x 20000 pixels; nothing is decoded.
    ihdr = struct.pack(">IIBBBBB", 20000, 20000, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    data = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk))
    with pytest.raises(PayloadTooLarge) as info:
        decode_rgb(data, "auto", None, None, max_pixels=CAP)
    assert info.value.field == "rgb"


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: decode_depth(png(np.zeros((4, 4), np.uint8)), "auto", "uint16", None, None, max_pixels=CAP), "depth"),
        (lambda: decode_depth(b"\xff\xd8\xff\xe0" + bytes(20), "auto", "uint16", 4, 4, max_pixels=CAP), "depth"),
        (lambda: decode_depth(bytes(31), "raw", "uint16", 4, 4, max_pixels=CAP), "depth"),
        (lambda: decode_depth(bytes(32), "raw", "int8", 4, 4, max_pixels=CAP), "depth_dtype"),
        (lambda: decode_rgb(bytes(47), "raw", 4, 4, max_pixels=CAP), "rgb"),
        (lambda: decode_rgb(bytes(48), "raw", None, 4, max_pixels=CAP), "height"),
        (lambda: decode_rgb(b"", "auto", 4, 4, max_pixels=CAP), "rgb"),
        (lambda: decode_rgb(bytes(48), "webp", 4, 4, max_pixels=CAP), "rgb_encoding"),
        (lambda: decode_rgb(b"\x89PNG\r\n\x1a\n" + bytes(40), "auto", 4, 4, max_pixels=CAP), "rgb"),
        (lambda: decode_mask(png(np.ones((3, 4), np.uint8)), "auto", 4, 4, max_pixels=CAP, field="object_mask"),
         "object_mask"),
    ],
    ids=["8-bit depth png", "jpeg depth", "short raw depth", "bad dtype", "short raw rgb", "raw without height",
         "empty", "unknown encoding", "broken png", "mask size"],
)  # fmt: skip
def test_bad_payloads_name_the_field(call, field):
    with pytest.raises(InvalidInput) as info:
        call()
    assert info.value.field == field
