"""A rate-limited TCP proxy on loopback: a robot's 100 Mbit/s or 1 Gbit/s link, on one machine.

``e3grasp bench serve --link 100,1000`` puts one of these between the clients and ``e3grasp serve``. Each
direction has one token bucket shared by all connections (a link is one pipe), refilled at the link
rate and holding at most ``burst_bytes``; a chunk is forwarded once the bucket has paid for it, so
N bytes take about ``N * 8 / rate`` seconds after the first burst. It models bandwidth only: no
propagation delay, loss or reordering (loopback adds ~0.05 ms round trip).

Bounded: it listens and connects on loopback addresses only, reads at most ``chunk_bytes`` per
connection before that chunk is written and drained (so memory is about ``chunk_bytes`` times the open
connections), and refuses connections beyond ``max_connections``. Plain asyncio, standard library.

Example:
    >>> with LinkProxy(upstream_port=8000, rate_mbit=100) as link:  # doctest: +SKIP
    ...     GraspClient(f"http://127.0.0.1:{link.port}").detect(rgb, depth, k)
    ...     print(link.bytes_up, link.bytes_down)
"""

from __future__ import annotations

import asyncio
import ipaddress
import threading
import time
from concurrent.futures import Future

LOOPBACK_HOST = "127.0.0.1"
CHUNK_BYTES = 64 * 1024


class TokenBucket:
    """Bytes a direction may forward: refilled at ``rate_bytes_s``, at most ``burst_bytes`` saved up.

    A caller takes what it forwards, even more than the bucket holds: the bucket goes into debt and the
    caller sleeps until it is paid back, so a long transfer runs at the rate whatever the chunk size.
    Callers queue on one lock, first come first served, as packets share a link.
    """

    def __init__(self, rate_bytes_s: float, burst_bytes: int) -> None:
        if rate_bytes_s <= 0 or burst_bytes <= 0:
            raise ValueError(f"rate and burst must be positive, got {rate_bytes_s} B/s, {burst_bytes} B")
        self.rate_bytes_s = rate_bytes_s
        self.burst_bytes = burst_bytes
        self._tokens = float(burst_bytes)
        self._stamp = time.monotonic()
        self._lock = asyncio.Lock()

    async def take(self, n: int) -> None:
        """Wait until ``n`` bytes may pass."""
        async with self._lock:
            now = time.monotonic()
            self._tokens = min(self.burst_bytes, self._tokens + (now - self._stamp) * self.rate_bytes_s)
            self._stamp = now
            self._tokens -= n
            if self._tokens < 0:
                await asyncio.sleep(-self._tokens / self.rate_bytes_s)


def _check_loopback(host: str) -> None:
    if host != "localhost" and not ipaddress.ip_address(host).is_loopback:
        raise ValueError(f"the link proxy runs on loopback only, got host {host!r}")


class LinkProxy:
    """A rate-limited proxy to ``upstream_host:upstream_port``, served from its own thread and event loop.

    Args:
        upstream_port: the server's port on loopback.
        rate_mbit: link rate in Mbit/s (10^6 bit/s) per direction; ``None`` forwards unthrottled (to
            count bytes only).
        upstream_host: a loopback address.
        burst_bytes: bucket size per direction (default: one chunk).
        chunk_bytes: most bytes read from a connection before they are forwarded.
        max_connections: connections open at once; more are closed at once.

    Attributes:
        port: the proxy's own port on 127.0.0.1 (after ``start()`` / entering the ``with``).
        bytes_up, bytes_down: bytes forwarded client → server and server → client so far.
    """

    def __init__(
        self,
        upstream_port: int,
        rate_mbit: float | None,
        *,
        upstream_host: str = LOOPBACK_HOST,
        burst_bytes: int = CHUNK_BYTES,
        chunk_bytes: int = CHUNK_BYTES,
        max_connections: int = 64,
    ) -> None:
        _check_loopback(upstream_host)
        self.upstream = (upstream_host, upstream_port)
        self.rate_mbit = rate_mbit
        self.burst_bytes, self.chunk_bytes, self.max_connections = burst_bytes, chunk_bytes, max_connections
        self.port = 0
        self.bytes_up = self.bytes_down = 0
        self._open = 0
        rate = None if rate_mbit is None else rate_mbit * 1e6 / 8
        self._buckets = (
            (TokenBucket(rate, burst_bytes), TokenBucket(rate, burst_bytes)) if rate is not None else (None, None)
        )
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="link-proxy", daemon=True)
        self._server: asyncio.Server | None = None

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> LinkProxy:
        """Start listening on a free loopback port (``self.port``)."""
        self._thread.start()
        self.port = asyncio.run_coroutine_threadsafe(self._listen(), self._loop).result(timeout=10)
        return self

    def close(self) -> None:
        """Stop listening, drop open connections and end the thread."""
        if self._thread.is_alive():
            done: Future[None] = asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop)
            done.result(timeout=10)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=10)
        self._loop.close()

    def __enter__(self) -> LinkProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- event loop side
    async def _listen(self) -> int:
        self._server = await asyncio.start_server(self._handle, LOOPBACK_HOST, 0)
        return int(self._server.sockets[0].getsockname()[1])

    async def _shutdown(self) -> None:
        if self._server is not None:
            self._server.close()
            if hasattr(self._server, "close_clients"):  # Python >= 3.13; else open pipes end with the loop
                self._server.close_clients()
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    async def _handle(self, client_r: asyncio.StreamReader, client_w: asyncio.StreamWriter) -> None:
        if self._open >= self.max_connections:
            client_w.close()
            return
        self._open += 1
        try:
            server_r, server_w = await asyncio.open_connection(*self.upstream)
        except OSError:
            self._open -= 1
            client_w.close()
            return
        up, down = self._buckets
        try:
            await asyncio.gather(self._pipe(client_r, server_w, up, True), self._pipe(server_r, client_w, down, False))
        except asyncio.CancelledError:
            pass  # close() while a connection was open; a cancelled handler task would log a traceback
        finally:
            self._open -= 1
            for writer in (client_w, server_w):
                writer.close()

    async def _pipe(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, bucket: TokenBucket | None, upward: bool
    ) -> None:
        """Forward one direction until EOF: read a chunk, pay for it, count it, write it, wait for the drain."""
        try:
            while chunk := await reader.read(self.chunk_bytes):
                if bucket is not None:
                    await bucket.take(len(chunk))
                if upward:  # counted before the peer can see the bytes, so a caller's delta is complete
                    self.bytes_up += len(chunk)
                else:
                    self.bytes_down += len(chunk)
                writer.write(chunk)
                await writer.drain()
            if writer.can_write_eof():
                writer.write_eof()
        except (ConnectionError, OSError):
            writer.close()
