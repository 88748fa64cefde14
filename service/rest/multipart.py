"""In-memory multipart/form-data parsing for ``POST /v1/grasps``.

Starlette's ``request.form()`` spools every file part over 1 MiB to a temporary file, so a 1280x720
frame (4.6 MB) went through the disk and cost ~15 ms more than the raw path on this machine. The body
is already in memory (read with a size cap), so we run python-multipart's streaming parser over it
and keep each part as a zero-copy ``memoryview`` of the body.
"""

from __future__ import annotations

from python_multipart.multipart import MultipartParseError, MultipartParser, parse_options_header

from service.errors import InvalidInput


def parse_multipart(body: bytes, content_type: str, allowed: tuple[str, ...]) -> dict[str, memoryview]:
    """Split a multipart body into ``{part name: data}``.

    Args:
        body: the whole request body.
        content_type: the request's Content-Type header (must carry a boundary).
        allowed: accepted part names; anything else is refused by name.

    Raises:
        InvalidInput: no boundary, malformed body, a part without a name, an unknown or repeated part.
    """
    _, params = parse_options_header(content_type)
    boundary = params.get(b"boundary")
    if not boundary:
        raise InvalidInput("content-type", "multipart/form-data needs a boundary parameter")
    view = memoryview(body)
    parts: dict[str, memoryview] = {}
    chunks: list[memoryview] = []
    header: dict[str, bytearray] = {"field": bytearray(), "value": bytearray()}
    headers: dict[bytes, bytes] = {}
    state: dict[str, str | None] = {"name": None}

    def on_part_begin() -> None:
        chunks.clear()
        headers.clear()
        state["name"] = None

    def on_header_field(data: bytes, start: int, end: int) -> None:
        header["field"] += data[start:end]

    def on_header_value(data: bytes, start: int, end: int) -> None:
        header["value"] += data[start:end]

    def on_header_end() -> None:
        headers[bytes(header["field"]).lower()] = bytes(header["value"])
        header["field"].clear()
        header["value"].clear()

    def on_headers_finished() -> None:
        _, disposition = parse_options_header(headers.get(b"content-disposition", b""))
        raw_name = disposition.get(b"name")
        if not raw_name:
            raise InvalidInput("body", "multipart part without a name in Content-Disposition")
        name = raw_name.decode("utf-8", "replace")
        if name not in allowed:
            raise InvalidInput(name, f"unknown multipart part; expected some of {allowed}")
        if name in parts:
            raise InvalidInput(name, "given twice")
        state["name"] = name

    def on_part_data(data: bytes, start: int, end: int) -> None:
        # ``data`` is the body we wrote, so offsets index our memoryview: no copy.
        chunks.append(view[start:end] if data is body else memoryview(data[start:end]))

    def on_part_end() -> None:
        name = state["name"]
        if name is not None:
            parts[name] = chunks[0] if len(chunks) == 1 else memoryview(b"".join(chunks))

    callbacks = {
        "on_part_begin": on_part_begin,
        "on_header_field": on_header_field,
        "on_header_value": on_header_value,
        "on_header_end": on_header_end,
        "on_headers_finished": on_headers_finished,
        "on_part_data": on_part_data,
        "on_part_end": on_part_end,
    }
    parser = MultipartParser(boundary, callbacks)  # type: ignore[arg-type]
    try:
        parser.write(body)
        parser.finalize()
    except MultipartParseError as err:
        raise InvalidInput("body", f"malformed multipart body: {err}") from None
    return parts
