"""The zero-copy DetectRequest codec (``e3grasp_client.wire``) against protobuf's own encoder and parser."""

from __future__ import annotations

import numpy as np
import pytest
from e3grasp_client._grpc import build_payload
from e3grasp_client._proto import grasp_pb2 as pb
from e3grasp_client._rest import CHUNK_BYTES, RequestBody
from e3grasp_client.wire import MAX_WALKED_RECORDS, DetectPayload, decode_request, encode_request
from google.protobuf.message import DecodeError

K = {"fx": 300.0, "fy": 301.0, "cx": 80.0, "cy": 60.0}


@pytest.fixture()
def frame() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    return rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), rng.integers(0, 2000, (120, 160), dtype=np.uint16)


def test_encoded_payload_parses_as_the_same_message(frame) -> None:
    rgb, depth = frame
    payload = build_payload(rgb, depth, K, request_id="r1", frame_id="cam", stamp=2.5, top_k=7, min_score=0.1)
    parsed = pb.DetectRequest.FromString(encode_request(payload))
    assert parsed == payload.to_message()
    assert parsed.rgb == rgb.tobytes() and parsed.depth == depth.tobytes()
    assert (parsed.request_id, parsed.options.max_grasps, parsed.intrinsics.fy) == ("r1", 7, 301.0)


def test_payload_views_the_arrays_instead_of_copying_them(frame) -> None:
    rgb, depth = frame
    payload = build_payload(rgb, depth, K)
    assert isinstance(payload.rgb, memoryview) and np.shares_memory(np.asarray(payload.rgb), rgb)
    assert isinstance(payload.depth, memoryview) and np.shares_memory(np.asarray(payload.depth), depth)


def test_decode_matches_protobuf_and_keeps_pixels_as_views(frame) -> None:
    rgb, depth = frame
    wire = build_payload(rgb, depth, K, request_id="x", top_k=3).to_message().SerializeToString()
    decoded = decode_request(wire)
    assert isinstance(decoded.rgb, memoryview) and isinstance(decoded.depth, memoryview)
    assert bytes(decoded.rgb) == rgb.tobytes() and bytes(decoded.depth) == depth.tobytes()
    assert decoded.to_message() == pb.DetectRequest.FromString(wire)
    assert decoded.header.rgb == b"" and decoded.request_id == "x"


def test_field_order_does_not_matter(frame) -> None:
    rgb, depth = frame
    full = build_payload(rgb, depth, K, request_id="o").to_message()
    # Our encoder writes the pixels last; protobuf writes them in field order. Both must decode alike.
    assert decode_request(encode_request(full)).to_message() == full
    assert decode_request(encode_request(DetectPayload(full, full.rgb, full.depth))).to_message() == full


def test_repeated_pixel_field_keeps_the_last_occurrence_like_protobuf() -> None:
    first, second = pb.DetectRequest(rgb=b"old"), pb.DetectRequest(rgb=b"new", request_id="r")
    wire = first.SerializeToString() + second.SerializeToString()  # concatenation = merge in protobuf
    assert pb.DetectRequest.FromString(wire).rgb == b"new"
    assert bytes(decode_request(wire).rgb) == b"new"


def test_empty_message_and_empty_payloads() -> None:
    decoded = decode_request(b"")
    assert decoded.rgb == b"" and decoded.depth == b"" and decoded.header == pb.DetectRequest()
    assert (
        encode_request(DetectPayload(pb.DetectRequest(request_id="e")))
        == pb.DetectRequest(request_id="e").SerializeToString()
    )


@pytest.mark.parametrize("junk_records", [MAX_WALKED_RECORDS - 3, MAX_WALKED_RECORDS, 200_000])
def test_many_records_decode_like_protobuf(frame, junk_records: int) -> None:
    # Past MAX_WALKED_RECORDS the message goes to protobuf's C parser: same result, bounded Python work.
    rgb, depth = frame
    full = build_payload(rgb, depth, K, request_id="many").to_message()
    wire = b"\xf8\x07\x01" * junk_records + full.SerializeToString()  # unknown varint field 127
    decoded = decode_request(wire)
    assert bytes(decoded.rgb) == rgb.tobytes() and bytes(decoded.depth) == depth.tobytes()
    assert decoded.header.request_id == "many" and decoded.header.rgb == b"" and decoded.header.depth == b""
    assert decoded.to_message() == pb.DetectRequest.FromString(wire)


@pytest.mark.parametrize(
    "wire",
    [
        b"\x12\xff\xff\xff\xff\x0f" + b"x" * 10,  # rgb claims 4 GB but 10 bytes follow
        b"\x12",  # tag without its length
        b"\x08" + b"\xff" * 11,  # an over-long varint
        b"\x1b",  # wire type 3 (start group) is not in this schema
    ],
)
def test_malformed_bytes_raise_decode_error(wire: bytes) -> None:
    with pytest.raises(DecodeError):
        decode_request(wire)


def test_request_body_sends_every_byte_in_bounded_slices() -> None:
    big = np.arange(3 * CHUNK_BYTES + 5, dtype=np.uint8) % 251
    body = RequestBody([b"head", memoryview(big), b"", b"tail"], {"Content-Type": "x"})
    chunks = list(body.chunks())
    assert max(c.nbytes for c in chunks) <= CHUNK_BYTES
    assert b"".join(chunks) == b"head" + big.tobytes() + b"tail"
    assert body.length == len(b"".join(chunks))
    assert b"".join(body.chunks()) == b"".join(chunks)  # a retry gets the whole body again
