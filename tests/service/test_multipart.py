"""In-memory multipart parsing (our find-based splitter), without a server."""

from __future__ import annotations

import httpx
import pytest

from service.errors import InvalidInput
from service.rest.multipart import parse_multipart

ALLOWED = ("rgb", "depth", "meta")


def encode(files: dict, data: dict | None = None) -> tuple[bytes, str]:
    request = httpx.Request("POST", "http://test/", files=files, data=data)
    return request.read(), request.headers["content-type"]


def test_parts_come_back_byte_exact():
    rgb, depth = bytes(range(256)) * 5000, b"\r\n--boundary-like\r\n" * 100
    body, content_type = encode({"rgb": ("rgb", rgb), "depth": ("depth", depth)}, {"meta": '{"a": 1}'})
    parts = parse_multipart(body, content_type, ALLOWED)
    assert set(parts) == {"rgb", "depth", "meta"}
    assert bytes(parts["rgb"]) == rgb and bytes(parts["depth"]) == depth and bytes(parts["meta"]) == b'{"a": 1}'


@pytest.mark.parametrize(
    ("body", "content_type", "field"),
    [
        (b"", "multipart/form-data", "content-type"),
        (*encode({"extra": ("x", b"1")}), "extra"),
        (b"--b\r\nContent-Type: text/plain\r\n\r\nzz\r\n--b--\r\n", "multipart/form-data; boundary=b", "body"),
    ],
    ids=["no boundary", "unknown part", "part without a name"],
)
def test_malformed_bodies_name_the_field(body, content_type, field):
    with pytest.raises(InvalidInput) as info:
        parse_multipart(body, content_type, ALLOWED)
    assert info.value.field == field


def test_repeated_part_is_refused():
    body = (
        b'--b\r\nContent-Disposition: form-data; name="rgb"\r\n\r\n1\r\n'
        b'--b\r\nContent-Disposition: form-data; name="rgb"\r\n\r\n2\r\n--b--\r\n'
    )
    with pytest.raises(InvalidInput, match="given twice"):
        parse_multipart(body, "multipart/form-data; boundary=b", ALLOWED)


def test_preamble_epilogue_and_padding_are_tolerated():
    body = (
        b"ignored preamble\r\n--b  \r\n"
        b'Content-Disposition: form-data; name="meta"\r\nContent-Type: application/json\r\n\r\n{}\r\n'
        b'--b\r\nContent-Disposition: form-data; name="rgb"; filename="rgb"\r\n\r\n\r\n\r\nx--b\r\n--b--\r\nepilogue'
    )
    parts = parse_multipart(body, "multipart/form-data; boundary=b", ALLOWED)
    assert bytes(parts["meta"]) == b"{}"
    assert bytes(parts["rgb"]) == b"\r\n\r\nx--b"  # CRLFs and "--b" not at a line start stay data


def test_parts_are_views_of_the_body():
    body, content_type = encode({"rgb": ("rgb", b"x" * 1000)}, {"meta": "{}"})
    parts = parse_multipart(body, content_type, ALLOWED)
    assert parts["rgb"].obj is body


@pytest.mark.parametrize(
    "body",
    [
        b'--b\r\nContent-Disposition: form-data; name="rgb"\r\n\r\nno closing boundary',
        b'--b\r\nContent-Disposition: form-data; name="rgb"\r\n\r\n1\r\n--b',  # no close delimiter
        b"--bX\r\n",  # the boundary runs on
        b"no boundary anywhere",
        b"--b\r\nno-colon-header\r\n\r\n1\r\n--b--",
    ],
)
def test_truncated_or_garbled_bodies_are_invalid(body):
    with pytest.raises(InvalidInput) as info:
        parse_multipart(body, "multipart/form-data; boundary=b", ALLOWED)
    assert info.value.field == "body"


def _hinted_body(rgb: bytes) -> bytes:
    return (
        b'--b\r\nContent-Disposition: form-data; name="meta"\r\n\r\n{}\r\n'
        b'--b\r\nContent-Disposition: form-data; name="rgb"\r\n\r\n' + rgb + b"\r\n--b--\r\n"
    )


@pytest.mark.parametrize("hint", [None, 10, 3, 11, 10_000])
def test_size_hints_never_change_a_valid_split(hint):
    body = _hinted_body(b"0123456789")
    seen: list[tuple[str, list[str]]] = []

    def size_hint(name, parts):
        seen.append((name, sorted(parts)))
        return hint if name == "rgb" else None

    parts = parse_multipart(body, "multipart/form-data; boundary=b", ALLOWED, size_hint)
    assert bytes(parts["rgb"]) == b"0123456789" and bytes(parts["meta"]) == b"{}"
    assert seen == [("meta", []), ("rgb", ["meta"])]  # asked per part, in order, with what came before


def test_a_confirmed_hint_skips_the_scan():
    # Pixels that contain the delimiter break RFC 2046; a scan would cut the part there. A hint that the
    # delimiter confirms is taken as is, which shows the data was not scanned.
    rgb = b"01\r\n--b34"
    parts = parse_multipart(
        _hinted_body(rgb),
        "multipart/form-data; boundary=b",
        ALLOWED,
        lambda name, _: len(rgb) if name == "rgb" else None,
    )
    assert bytes(parts["rgb"]) == rgb
    with pytest.raises(InvalidInput):  # scanned, the part ends at "01" and "34" breaks the next boundary
        parse_multipart(_hinted_body(rgb), "multipart/form-data; boundary=b", ALLOWED)
