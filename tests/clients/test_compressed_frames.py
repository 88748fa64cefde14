"""Client-side PNG/JPEG frames (``rgb_encoding``, ``jpeg_quality``, ``depth_encoding``) against a real server.

One ``e3grasp serve`` process (random-init S0 at 160x96, batches of one, so equal input gives equal
output) on loopback. Requests go through an unthrottled ``benchmarks.link_proxy.LinkProxy`` that counts
the bytes on the wire, which shows each transport really sent the compressed payloads.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator

import cv2
import numpy as np
import pytest
from e3grasp_client import Frame, GraspClient, GraspGrpcClient, InvalidRequest
from e3grasp_client.codecs import encode_depth_png, encode_jpeg, encode_rgb_png
from e3grasp_client.png import encode_png16

from benchmarks.link_proxy import LinkProxy
from tests.service.conftest import Served, free_port, launch, make_scene

TRANSPORTS = ("rest_raw", "rest_multipart", "rest_json", "grpc_unary", "grpc_stream")
PNG = {"rgb_encoding": "png", "depth_encoding": "png"}


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    server = launch(tmp_path_factory.mktemp("serve") / "serve.log", "--max-batch-size", "1", "--max-delay-ms", "0")
    try:
        yield server.wait_ready()
    finally:
        server.stop()


@pytest.fixture(scope="module")
def links(served: Served) -> Iterator[dict[str, LinkProxy]]:
    """Byte-counting proxies in front of the server's HTTP and gRPC ports."""
    with LinkProxy(served.http_port, None) as http, LinkProxy(served.grpc_port, None) as grpc_link:
        yield {"rest": http, "grpc": grpc_link}


@pytest.fixture(scope="module")
def frame() -> tuple[np.ndarray, np.ndarray, dict]:
    return make_scene(240, 320, seed=3)


def _detect(transport: str, links: dict[str, LinkProxy], frame: tuple, **kwargs: object) -> tuple[object, int]:
    """One detect over ``transport`` with ``kwargs``; (result, bytes the client sent)."""
    rgb, depth, k = frame
    kind, _, body = transport.partition("_")
    link = links[kind]
    before = link.bytes_up
    if kind == "rest":
        with GraspClient(f"http://127.0.0.1:{link.port}", transport=body, timeout_s=120) as client:
            result = client.detect(rgb, depth, k, top_k=20, **kwargs)
    else:
        with GraspGrpcClient(f"127.0.0.1:{link.port}", timeout_s=120) as client:
            if body == "unary":
                result = client.detect(rgb, depth, k, top_k=20, **kwargs)
            else:
                (result,) = list(client.stream([Frame(rgb, depth, k, options={"top_k": 20, **kwargs})]))
    return result, link.bytes_up - before


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_png_rgb_and_depth_give_the_raw_grasps(transport: str, links: dict[str, LinkProxy], frame: tuple):
    raw, raw_bytes = _detect(transport, links, frame)
    png, png_bytes = _detect(transport, links, frame, **PNG)
    assert raw.ok and png.ok
    reference = raw.grasps.as_graspnet_array()
    assert len(reference) > 0
    np.testing.assert_array_equal(png.grasps.as_graspnet_array(), reference)
    # The frame is 384 kB raw; its PNGs about 40 % of that, so the wire shows what was sent.
    assert png_bytes < 0.6 * raw_bytes, (png_bytes, raw_bytes)


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_jpeg_rgb_gives_a_valid_result(transport: str, links: dict[str, LinkProxy], frame: tuple):
    raw, raw_bytes = _detect(transport, links, frame)
    result, sent = _detect(transport, links, frame, rgb_encoding="jpeg", jpeg_quality=85, depth_encoding="png")
    assert result.ok and len(result.grasps) > 0
    assert np.all((result.grasps.scores >= 0) & (result.grasps.scores <= 1))
    assert np.all(np.isfinite(result.grasps.translations))
    assert result.options["max_grasps"] == 20
    assert sent < 0.3 * raw_bytes, (sent, raw_bytes)


def _dead_clients() -> list[GraspClient | GraspGrpcClient]:
    """Clients of a port nobody listens on: an InvalidRequest from them was raised before sending."""
    port = free_port()
    return [GraspClient(f"http://127.0.0.1:{port}"), GraspGrpcClient(f"127.0.0.1:{port}")]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"depth_encoding": "jpeg"}, "depth_encoding"),
        ({"depth_encoding": "zstd"}, "depth_encoding"),
        ({"rgb_encoding": "webp"}, "rgb_encoding"),
        ({"rgb_encoding": "PNG"}, "rgb_encoding"),
        ({"rgb_encoding": "jpeg", "jpeg_quality": 0}, "jpeg_quality"),
        ({"rgb_encoding": "jpeg", "jpeg_quality": 101}, "jpeg_quality"),
        ({"rgb_encoding": "jpeg", "jpeg_quality": 90.5}, "jpeg_quality"),
        ({"rgb_encoding": "jpeg", "jpeg_quality": "90"}, "jpeg_quality"),
        ({"jpeg_quality": True}, "jpeg_quality"),
    ],
)
def test_bad_encodings_are_refused_before_sending(kwargs: dict, field: str, frame: tuple):
    rgb, depth, k = frame
    for client in _dead_clients():
        with client, pytest.raises(InvalidRequest, match=field) as err:
            client.detect(rgb, depth, k, **kwargs)
        assert err.value.field == field


def test_float_depth_cannot_be_png_and_files_are_not_re_encoded(frame: tuple):
    rgb, depth, k = frame
    ok, rgb_png = cv2.imencode(".png", rgb[..., ::-1])
    assert ok
    for client in _dead_clients():
        with client:
            with pytest.raises(InvalidRequest, match="16-bit integer") as err:
                client.detect(rgb, depth.astype(np.float32) * 0.001, k, depth_scale=1.0, depth_encoding="png")
            assert err.value.field == "depth_encoding"
            with pytest.raises(InvalidRequest, match="already PNG") as err:
                client.detect(rgb_png.tobytes(), depth, k, rgb_encoding="jpeg")
            assert err.value.field == "rgb_encoding"


def test_jpeg_without_opencv_names_the_extra(monkeypatch: pytest.MonkeyPatch, frame: tuple):
    monkeypatch.setitem(sys.modules, "cv2", None)  # `import cv2` now raises ImportError
    with pytest.raises(ImportError, match=r"e3grasp-client\[codecs\]"):
        encode_jpeg(frame[0])


@pytest.mark.parametrize("shape", [(1, 1), (37, 53), (240, 320)])
def test_png_writers_are_lossless(shape: tuple[int, int]):
    rng = np.random.default_rng(sum(shape))
    rgb = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    depth = rng.integers(0, 65536, shape, dtype=np.uint16)
    depth[: shape[0] // 2] = 700  # runs, as flat surfaces give
    decoded_rgb = cv2.imdecode(np.frombuffer(encode_rgb_png(rgb), np.uint8), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(decoded_rgb[..., ::-1], rgb)
    for data in (encode_depth_png(depth), encode_png16(depth, compression=6)):
        decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert decoded.dtype == np.uint16
        np.testing.assert_array_equal(decoded, depth)


def test_jpeg_round_trip_is_close(frame: tuple):
    rgb = frame[0]
    decoded = cv2.imdecode(np.frombuffer(encode_jpeg(rgb, 95), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    assert decoded.shape == rgb.shape
    assert np.abs(decoded.astype(int) - rgb).mean() < 6
