"""Parse ``POST /v1/grasps`` bodies into a :class:`RawFrame`: multipart, raw octet-stream, or JSON+base64.

* ``multipart/form-data``: parts ``rgb`` (PNG/JPEG/raw), ``depth`` (16-bit PNG/raw), ``meta`` (JSON,
  :class:`FrameMeta`), optional ``workspace_mask`` / ``object_mask``.
* ``application/octet-stream`` (Triton-style binary framing): the header ``X-Header-Length: N`` says the
  first N bytes are the JSON meta; rgb, depth and the optional masks follow in that order, with lengths
  from ``rgb_bytes`` / ``depth_bytes`` / ``*_mask_bytes`` in the meta (defaults: raw RGB is
  height*width*3 bytes, depth is what remains).
* ``application/json``: :class:`FrameJSON`, payloads base64-encoded.

The body is read with a cap (``max_request_bytes``) before any parsing.
"""

from __future__ import annotations

import binascii
import json
import math
from typing import Any

import pybase64
from fastapi import Request
from pydantic import BaseModel, ValidationError

from service.errors import InvalidInput, PayloadTooLarge
from service.frames import MASK_FIELDS, RawFrame
from service.rest.multipart import parse_multipart
from service.rest.schemas import FrameJSON, FrameMeta, SharedMemoryRefIn
from service.shared_memory import SharedMemoryRef

HEADER_LENGTH = "x-header-length"
TIMEOUT_HEADER = "x-request-timeout-ms"
MULTIPART_PARTS = ("rgb", "depth", "meta", *MASK_FIELDS)
# Past the cap we still read (and drop) up to this many bytes so the client sees the 413 instead of a
# connection reset in the middle of its upload.
DRAIN_FACTOR = 4


async def read_capped_body(request: Request, limit: int) -> bytes:
    """The request body, refusing more than ``limit`` bytes with ``PayloadTooLarge``."""
    declared = request.headers.get("content-length")
    too_large = PayloadTooLarge(f"request body exceeds the limit of {limit} bytes (max_request_bytes)")
    if declared is not None:
        if not declared.isdigit():
            raise InvalidInput("content-length", "must be a non-negative integer")
        if int(declared) > limit:
            if int(declared) <= DRAIN_FACTOR * limit:
                async for _ in request.stream():
                    pass
            raise too_large
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise too_large
        chunks.append(chunk)
    return b"".join(chunks)


def _validation_error(err: ValidationError, prefix: str = "") -> InvalidInput:
    first = err.errors()[0]
    loc = ".".join(str(x) for x in first.get("loc", ())) or "body"
    return InvalidInput(prefix + loc, first.get("msg", "invalid"))


def _parse_model(model: type[BaseModel], data: bytes | str, field: str) -> Any:
    try:
        values = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InvalidInput(field, f"is not valid JSON: {err}") from None
    if not isinstance(values, dict):
        raise InvalidInput(field, "must be a JSON object")
    try:
        return model.model_validate(values)
    except ValidationError as err:
        raise _validation_error(err) from None


def _frame(meta: FrameMeta, rgb: bytes | memoryview, depth: bytes | memoryview, masks: dict) -> RawFrame:
    return RawFrame(
        rgb=rgb,
        depth=depth,
        intrinsics=meta.intrinsics,
        rgb_encoding=meta.rgb_encoding,
        depth_encoding=meta.depth_encoding,
        depth_dtype=meta.depth_dtype,
        height=meta.height,
        width=meta.width,
        depth_scale=meta.depth_scale,
        options=meta.options,
        masks={k: (v, getattr(meta, f"{k}_encoding")) for k, v in masks.items() if v},
        request_id=meta.request_id,
        frame_id=meta.frame_id,
        stamp=meta.stamp,
        timeout_s=None if meta.timeout_ms is None else meta.timeout_ms / 1000.0,
    )


def _multipart(request: Request, body: bytes) -> RawFrame:
    metas: dict[str, FrameMeta] = {}

    def meta_of(parts: dict[str, memoryview]) -> FrameMeta:
        if "meta" not in metas:
            metas["meta"] = _parse_model(FrameMeta, bytes(parts["meta"]), "meta")
        return metas["meta"]

    def size_hint(name: str, parts_so_far: dict[str, memoryview]) -> int | None:
        # A meta part sent first may declare the pixel parts' lengths (rgb_bytes, ...); the splitter
        # checks each against the delimiter, which saves scanning megabytes of pixels.
        if name == "meta" or "meta" not in parts_so_far:
            return None
        try:
            declared = meta_of(parts_so_far)
        except InvalidInput:
            return None  # raised again, with its field, once the body is split
        return getattr(declared, f"{name}_bytes", None) or None

    parts = parse_multipart(body, request.headers.get("content-type", ""), MULTIPART_PARTS, size_hint)
    if "meta" not in parts:
        raise InvalidInput("meta", "required multipart part (JSON with intrinsics, depth_scale, options)")
    for name in ("rgb", "depth"):
        if not parts.get(name):
            raise InvalidInput(name, "required multipart part")
    return _frame(meta_of(parts), parts["rgb"], parts["depth"], {k: parts[k] for k in MASK_FIELDS if k in parts})


def _octet_stream(request: Request, body: bytes) -> RawFrame:
    header = request.headers.get(HEADER_LENGTH)
    if header is None or not header.isdigit():
        raise InvalidInput(HEADER_LENGTH, "required: byte length of the JSON meta at the start of the body")
    n = int(header)
    if n > len(body):
        raise InvalidInput(HEADER_LENGTH, f"is {n} but the body has only {len(body)} bytes")
    meta = _parse_model(FrameMeta, body[:n], "meta")
    offset = n
    rgb_len = meta.rgb_bytes
    if rgb_len is None:
        if not (meta.height and meta.width):
            raise InvalidInput("rgb_bytes", "required unless height and width give the raw RGB size")
        rgb_len = meta.height * meta.width * 3
    mask_total = meta.workspace_mask_bytes + meta.object_mask_bytes
    depth_len = meta.depth_bytes if meta.depth_bytes is not None else len(body) - offset - rgb_len - mask_total
    if depth_len < 0 or offset + rgb_len + depth_len + mask_total != len(body):
        raise InvalidInput(
            "body",
            f"part lengths (meta {n} + rgb {rgb_len} + depth {depth_len} + masks {mask_total}) "
            f"do not add up to the body's {len(body)} bytes",
        )
    view = memoryview(body)  # zero-copy parts: a 1280x720 frame is 4.6 MB
    rgb = view[offset : offset + rgb_len]
    offset += rgb_len
    depth = view[offset : offset + depth_len]
    offset += depth_len
    masks = {}
    for name in MASK_FIELDS:
        size = getattr(meta, f"{name}_bytes")
        masks[name] = view[offset : offset + size]
        offset += size
    return _frame(meta, rgb, depth, masks)


def _b64(field: str, text: str | None) -> bytes:
    if not text:
        return b""
    try:
        return pybase64.b64decode(text, validate=True)  # SIMD: ~10x the stdlib's speed on 6 MB of base64
    except (binascii.Error, ValueError):
        raise InvalidInput(field, "is not valid base64") from None


def _json(body: bytes) -> RawFrame:
    # pydantic-core parses and validates in one pass (10x faster than json.loads + model_validate here).
    try:
        frame = FrameJSON.model_validate_json(body)
    except ValidationError as err:
        first = err.errors()[0]
        if first.get("type") == "json_invalid":
            raise InvalidInput("body", f"is not valid JSON: {first.get('msg')}") from None
        if first.get("type") == "model_type":
            raise InvalidInput("body", "must be a JSON object") from None
        raise _validation_error(err) from None
    for name in ("rgb", "depth"):
        if not getattr(frame, name) and getattr(frame, f"{name}_shm") is None:
            raise InvalidInput(name, f"required: base64 {name}, or {name}_shm (same-host shared memory)")
    masks = {name: _b64(name, getattr(frame, name)) for name in MASK_FIELDS}
    raw = _frame(frame, _b64("rgb", frame.rgb), _b64("depth", frame.depth), masks)
    raw.rgb_shm = _shm_ref(frame.rgb_shm)
    raw.depth_shm = _shm_ref(frame.depth_shm)
    return raw


def _shm_ref(ref: SharedMemoryRefIn | None) -> SharedMemoryRef | None:
    return None if ref is None else SharedMemoryRef(ref.region, ref.offset, ref.byte_size)


async def parse_detect_request(request: Request, limit: int) -> RawFrame:
    """Read and parse a detect request of any of the three content types.

    Raises:
        InvalidInput: malformed body, unknown content type (field ``content-type``), missing parts.
        PayloadTooLarge: body over ``limit``.
    """
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if content_type not in ("multipart/form-data", "application/octet-stream", "application/json"):
        raise InvalidInput(
            "content-type",
            f"unsupported {content_type or 'missing'!r}; use multipart/form-data, application/octet-stream "
            "or application/json",
        )
    body = await read_capped_body(request, limit)
    if not body:
        raise InvalidInput("body", "empty request body")
    if content_type == "multipart/form-data":
        raw = _multipart(request, body)
    elif content_type == "application/octet-stream":
        raw = _octet_stream(request, body)
    else:
        raw = _json(body)
    header_timeout = request.headers.get(TIMEOUT_HEADER)
    if header_timeout is not None:
        try:
            value = float(header_timeout)
        except ValueError:
            value = float("nan")
        if not (value > 0 and math.isfinite(value)):
            raise InvalidInput(TIMEOUT_HEADER, f"must be a positive number of milliseconds, got {header_timeout!r}")
        raw.timeout_s = value / 1000.0
    return raw
