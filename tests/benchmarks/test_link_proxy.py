"""benchmarks/link_proxy.py: the rate limit really slows a transfer, bytes are counted, loopback only.

Timing bounds are loose on purpose (a loaded 2-core box only ever makes transfers slower): a transfer
of N bytes must take at least 0.7 x the ideal N * 8 / rate, and the ceiling only catches a hang.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator

import pytest

from benchmarks.link_proxy import LinkProxy, TokenBucket

RATE_MBIT = 40.0
N_BYTES = 1_000_000  # 0.2 s at 40 Mbit/s, 16 x the default burst


class SinkServer:
    """Loopback TCP server: per connection, reads until EOF, answers with the byte count and then sends
    ``reply_bytes`` bytes of its own."""

    def __init__(self, reply_bytes: int = 0) -> None:
        self.reply_bytes = reply_bytes
        self._sock = socket.create_server(("127.0.0.1", 0))
        self.port = self._sock.getsockname()[1]
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            with conn:
                received = 0
                while data := conn.recv(1 << 16):
                    received += len(data)
                conn.sendall(f"{received}\n".encode() + b"x" * self.reply_bytes)

    def close(self) -> None:
        self._sock.close()


def _transfer(port: int, payload: bytes) -> tuple[bytes, float]:
    """Send ``payload``, half-close, read the answer to EOF; (answer, seconds)."""
    started = time.perf_counter()
    with socket.create_connection(("127.0.0.1", port), timeout=30) as conn:
        conn.sendall(payload)
        conn.shutdown(socket.SHUT_WR)
        chunks = []
        while data := conn.recv(1 << 16):
            chunks.append(data)
    return b"".join(chunks), time.perf_counter() - started


@pytest.fixture()
def sink() -> Iterator[SinkServer]:
    server = SinkServer()
    yield server
    server.close()


def test_upload_takes_at_least_the_link_time(sink: SinkServer):
    ideal_s = N_BYTES * 8 / (RATE_MBIT * 1e6)
    with LinkProxy(sink.port, RATE_MBIT) as link:
        answer, elapsed = _transfer(link.port, b"\0" * N_BYTES)
        assert answer == f"{N_BYTES}\n".encode()
        assert link.bytes_up == N_BYTES
        assert link.bytes_down == len(answer)
    assert elapsed >= 0.7 * ideal_s, f"{elapsed:.3f} s for {N_BYTES} B at {RATE_MBIT} Mbit/s (ideal {ideal_s:.3f})"
    assert elapsed < 30 * ideal_s + 10.0  # only catches a stall


def test_download_is_limited_too():
    server = SinkServer(reply_bytes=N_BYTES)
    try:
        with LinkProxy(server.port, RATE_MBIT) as link:
            answer, elapsed = _transfer(link.port, b"ping")
            assert len(answer) == len(b"4\n") + N_BYTES
            assert link.bytes_down == len(answer)
    finally:
        server.close()
    assert elapsed >= 0.7 * N_BYTES * 8 / (RATE_MBIT * 1e6)


def test_unthrottled_proxy_only_counts(sink: SinkServer):
    with LinkProxy(sink.port, None) as link:
        for _ in range(3):  # one connection after another
            answer, _ = _transfer(link.port, b"a" * 1000)
            assert answer == b"1000\n"
        assert (link.bytes_up, link.bytes_down) == (3000, 15)


def test_token_bucket_pays_back_its_debt():
    import asyncio

    async def run() -> float:
        bucket = TokenBucket(rate_bytes_s=1e6, burst_bytes=1000)
        started = time.monotonic()
        for _ in range(5):
            await bucket.take(50_000)  # 250 kB at 1 MB/s: >= 0.249 s in all
        return time.monotonic() - started

    assert asyncio.run(run()) >= 0.7 * 0.249


def test_refuses_non_loopback_and_bad_rates():
    with pytest.raises(ValueError, match="loopback"):
        LinkProxy(80, 100.0, upstream_host="192.0.2.1")
    with pytest.raises(ValueError, match="positive"):
        LinkProxy(80, 0.0)
