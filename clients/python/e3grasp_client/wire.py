"""The wire contract's Python face: proto ↔ ``Grasps`` both ways, the service name, zero-copy requests.

The service and the client both convert here (``grasps_to_proto`` / ``grasps_from_proto``), so the two
ends cannot drift; ``pb`` / ``pb_grpc`` are the generated modules and ``SERVICE_NAME`` is read from the
proto's descriptor, not written out. The rest of this module keeps a ``DetectRequest``'s two pixel
fields as views, not copies:

A 1280x720 RGB-D frame is 4.6 MB, and protobuf's Python API copies ``bytes`` fields at every step:
``tobytes()``, assignment into the message, ``SerializeToString()`` on the client; parsing and each
field access on the server (about 0.5 ms per copy here, more when the copy lands in fresh pages).
Protobuf's encoding lets us avoid that without changing the contract: a message is a sequence of
``(tag, value)`` records in any order, so

* the client serialises everything except ``rgb`` / ``depth`` with protobuf and appends the two
  length-delimited records itself, straight from the numpy buffers (one copy, into the join);
* the server walks the top-level records, keeps ``rgb`` / ``depth`` as ``memoryview`` slices of the
  received buffer, and lets protobuf parse the rest.

Both ends produce and accept ordinary ``e3grasp.v1.DetectRequest`` bytes, so other clients (grpcurl,
other languages, the generated stubs) are unaffected. The server reuses this module as it reuses the
generated code.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from google.protobuf.message import DecodeError

from e3grasp_client._proto import grasp_pb2 as pb
from e3grasp_client._proto import grasp_pb2_grpc as pb_grpc
from e3grasp_client.grasps import Grasps

__all__ = [
    "SERVICE_NAME",
    "Buffer",
    "DetectPayload",
    "decode_request",
    "encode_request",
    "grasps_from_proto",
    "grasps_to_proto",
    "pb",
    "pb_grpc",
]

Buffer = bytes | bytearray | memoryview
# "e3grasp.v1.GraspDetection": the gRPC service, also the readiness name of grpc.health.v1.
SERVICE_NAME: str = pb.DESCRIPTOR.services_by_name["GraspDetection"].full_name

RGB_FIELD = pb.DetectRequest.DESCRIPTOR.fields_by_name["rgb"].number
DEPTH_FIELD = pb.DetectRequest.DESCRIPTOR.fields_by_name["depth"].number
_LENGTH_DELIMITED = 2
_MAX_VARINT_BYTES = 10
# Fixed-size wire types: 1 = 64-bit, 5 = 32-bit. Groups (3, 4) are not used by this schema.
_FIXED_SIZES = {1: 8, 5: 4}
# A DetectRequest has 13 top-level fields. A message with many more records (unknown fields, repeats)
# is handed to protobuf's C parser instead, so the Python walk below stays a few dozen steps whatever
# a client sends (this runs on the server's event loop).
MAX_WALKED_RECORDS = 64


@dataclass
class DetectPayload:
    """A DetectRequest split into its small fields (``header``) and the two pixel payloads.

    Attributes:
        header: every field except ``rgb`` and ``depth``.
        rgb: the ``rgb`` field's bytes (a view: the buffer it points into must stay unchanged until sent).
        depth: the ``depth`` field's bytes (likewise).
    """

    header: pb.DetectRequest
    rgb: Buffer = b""
    depth: Buffer = b""

    @property
    def request_id(self) -> str:
        return self.header.request_id

    def to_message(self) -> pb.DetectRequest:
        """The equivalent full message (copies the pixels)."""
        message = pb.DetectRequest()
        message.CopyFrom(self.header)
        message.rgb = bytes(self.rgb)
        message.depth = bytes(self.depth)
        return message


def _varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _read_varint(data: memoryview, pos: int) -> tuple[int, int]:
    value = shift = 0
    for i in range(pos, min(pos + _MAX_VARINT_BYTES, len(data))):
        byte = data[i]
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, i + 1
        shift += 7
    raise DecodeError("truncated or over-long varint")


def _record(field: int, payload: Buffer) -> list[Buffer]:
    return [_varint(field << 3 | _LENGTH_DELIMITED), _varint(memoryview(payload).nbytes), payload]


def encode_request(request: DetectPayload | pb.DetectRequest) -> bytes:
    """Serialise a request (gRPC ``request_serializer``); a full message is serialised by protobuf."""
    if isinstance(request, pb.DetectRequest):
        return request.SerializeToString()
    parts: list[Buffer] = [request.header.SerializeToString()]
    for field, payload in ((RGB_FIELD, request.rgb), (DEPTH_FIELD, request.depth)):
        if memoryview(payload).nbytes:  # proto3: an empty bytes field is simply absent
            parts += _record(field, payload)
    return b"".join(parts)


def decode_request(data: bytes) -> DetectPayload:
    """Parse DetectRequest bytes (gRPC ``request_deserializer``) with ``rgb`` / ``depth`` as views.

    Raises:
        DecodeError: the bytes are not a valid DetectRequest (as protobuf's own parser would).
    """
    view = memoryview(data)
    payloads: dict[int, memoryview] = {}
    rest: list[memoryview] = []
    pos, end = 0, len(view)
    while pos < end:
        if len(rest) + len(payloads) >= MAX_WALKED_RECORDS:
            return _parse_whole(data)
        key, value_at = _read_varint(view, pos)
        field, wire_type = key >> 3, key & 7
        if wire_type == _LENGTH_DELIMITED:
            length, start = _read_varint(view, value_at)
            stop = start + length
        elif wire_type == 0:
            stop = _read_varint(view, value_at)[1]
        elif wire_type in _FIXED_SIZES:
            stop = value_at + _FIXED_SIZES[wire_type]
        else:
            raise DecodeError(f"unsupported wire type {wire_type} (field {field})")
        if stop > end:
            raise DecodeError(f"field {field} runs past the end of the message")
        if wire_type == _LENGTH_DELIMITED and field in (RGB_FIELD, DEPTH_FIELD):
            payloads[field] = view[start:stop]  # a repeated occurrence replaces it, as in protobuf
        else:
            rest.append(view[pos:stop])
        pos = stop
    header = pb.DetectRequest.FromString(b"".join(rest))
    return DetectPayload(header, payloads.get(RGB_FIELD, b""), payloads.get(DEPTH_FIELD, b""))


def _parse_whole(data: bytes) -> DetectPayload:
    """Fallback: protobuf parses everything (the pixels are copied once more)."""
    message = pb.DetectRequest.FromString(data)
    rgb, depth = message.rgb, message.depth
    message.ClearField("rgb")
    message.ClearField("depth")
    return DetectPayload(message, rgb, depth)


def grasps_to_proto(grasps: Grasps) -> list[pb.Grasp]:
    """One ``Grasp`` message per grasp (quaternion x, y, z, w; ``track_id``/``age`` 0 = untracked, not sent)."""
    quats = grasps.as_quaternions()
    track_ids, ages = grasps.track_ids.tolist(), grasps.ages.tolist()
    return [
        pb.Grasp(
            score=float(grasps.scores[i]),
            width=float(grasps.widths[i]),
            height=float(grasps.heights[i]),
            depth=float(grasps.depths[i]),
            position=pb.Vec3(x=t[0], y=t[1], z=t[2]),
            orientation=pb.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
            object_id=int(grasps.object_ids[i]),
            track_id=track_ids[i],
            age=ages[i],
        )
        for i, (t, q) in enumerate(zip(grasps.translations.tolist(), quats.tolist(), strict=True))
    ]


def grasps_from_proto(items: Iterable[pb.Grasp], frame_id: str) -> Grasps:
    """``Grasps`` from ``Grasp`` messages, with ``track_ids``/``ages`` (0 when the stream is untracked)."""
    items = list(items)
    if not items:
        return Grasps.empty(frame_id)
    return Grasps.from_quaternions(
        [g.score for g in items],
        [g.width for g in items],
        [(g.position.x, g.position.y, g.position.z) for g in items],
        [(g.orientation.x, g.orientation.y, g.orientation.z, g.orientation.w) for g in items],
        heights=[g.height for g in items],
        depths=[g.depth for g in items],
        object_ids=[g.object_id for g in items],
        frame_id=frame_id,
        track_ids=[g.track_id for g in items],
        ages=[g.age for g in items],
    )
