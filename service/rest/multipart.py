"""In-memory multipart/form-data parsing for ``POST /v1/grasps``.

Starlette's ``request.form()`` spools every file part over 1 MiB to a temporary file, so a 1280x720
frame (4.6 MB) went through the disk. The body is already in memory (read with a size cap), so we
split it here and keep each part as a zero-copy ``memoryview`` of the body.

Why not python-multipart's streaming parser over the buffer: it hands part data back in pieces at
every CR/LF it meets, which for 4.6 MB of pixels took 4.2 ms per request here. A multipart body has
a known layout (RFC 2046 §5.1.1, RFC 7578): the delimiter ``CRLF--boundary`` cannot occur inside a
part, so ``bytes.find`` (a skip-search in C) locates every part: 0.4-1 ms for the 4.6 MB here,
depending on how the boundary's bytes collide with the pixels'. Header values are still parsed by
python-multipart's ``parse_options_header`` (quoting rules).
"""

from __future__ import annotations

from collections.abc import Callable

from python_multipart.multipart import parse_options_header

from service.errors import InvalidInput

CRLF = b"\r\n"
# Preamble, transport padding and per-part headers are small; refusing long ones bounds the work.
MAX_HEADER_BYTES = 16 * 1024


def _malformed(why: str) -> InvalidInput:
    return InvalidInput("body", f"malformed multipart body: {why}")


def _part_name(raw_headers: bytes, allowed: tuple[str, ...]) -> str:
    headers: dict[bytes, bytes] = {}
    for line in raw_headers.split(CRLF):
        if not line:
            continue
        key, sep, value = line.partition(b":")
        if not sep:
            raise _malformed(f"header line without ':' ({bytes(line[:40])!r})")
        headers[key.strip().lower()] = value.strip()
    _, disposition = parse_options_header(headers.get(b"content-disposition", b""))
    raw_name = disposition.get(b"name")
    if not raw_name:
        raise InvalidInput("body", "multipart part without a name in Content-Disposition")
    name = raw_name.decode("utf-8", "replace")
    if name not in allowed:
        raise InvalidInput(name, f"unknown multipart part; expected some of {allowed}")
    return name


SizeHint = Callable[[str, dict[str, memoryview]], int | None]


def parse_multipart(
    body: bytes, content_type: str, allowed: tuple[str, ...], size_hint: SizeHint | None = None
) -> dict[str, memoryview]:
    """Split a multipart body into ``{part name: data}``.

    Args:
        body: the whole request body.
        content_type: the request's Content-Type header (must carry a boundary).
        allowed: accepted part names; anything else is refused by name.
        size_hint: ``(part name, parts so far) -> expected length or None``. When the delimiter sits
            exactly there, the part ends there without scanning its data (a 1280x720 RGB part is
            2.7 MB); otherwise the part is scanned as usual, so a wrong hint costs only the check.

    Raises:
        InvalidInput: no boundary, malformed body, a part without a name, an unknown or repeated part.
    """
    _, params = parse_options_header(content_type)
    boundary = params.get(b"boundary")
    if not boundary:
        raise InvalidInput("content-type", "multipart/form-data needs a boundary parameter")
    dash_boundary = b"--" + boundary
    delimiter = CRLF + dash_boundary
    view = memoryview(body)
    # The first boundary may open the body or follow a preamble (then it starts a line).
    if body.startswith(dash_boundary):
        pos = len(dash_boundary)
    else:
        found = body.find(delimiter, 0, MAX_HEADER_BYTES)
        if found < 0:
            raise _malformed("no opening boundary")
        pos = found + len(delimiter)
    parts: dict[str, memoryview] = {}
    while True:
        if body.startswith(b"--", pos):  # the close delimiter: anything after it is an epilogue
            return parts
        line_end = body.find(CRLF, pos, pos + MAX_HEADER_BYTES)
        if line_end < 0 or body[pos:line_end].strip(b" \t"):  # only transport padding may follow a boundary
            raise _malformed("boundary not followed by a line break")
        headers_start = line_end + len(CRLF)
        if body.startswith(CRLF, headers_start):  # a part with no headers at all
            headers_end = headers_start
        else:
            headers_end = body.find(CRLF + CRLF, headers_start, headers_start + MAX_HEADER_BYTES)
            if headers_end < 0:
                raise _malformed("part headers do not end")
        name = _part_name(body[headers_start:headers_end], allowed)
        if name in parts:
            raise InvalidInput(name, "given twice")
        data_start = headers_end + 2 * len(CRLF) if headers_end > headers_start else headers_start + len(CRLF)
        expected = size_hint(name, parts) if size_hint is not None else None
        if expected is not None and body.startswith(delimiter, data_start + expected):
            data_end = data_start + expected
        else:
            data_end = body.find(delimiter, data_start)
        if data_end < 0:
            raise _malformed(f"part {name!r} is not closed by a boundary")
        parts[name] = view[data_start:data_end]
        pos = data_end + len(delimiter)
