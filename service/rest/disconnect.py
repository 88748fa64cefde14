"""Cancel a REST handler when its client disconnects, so an abandoned frame is never computed.

uvicorn/Starlette keep running an endpoint after the client has gone: a robot that times out and
retries would have its frame computed twice. This pure-ASGI middleware waits, once the request body
has been read, for the server's ``http.disconnect`` message and then cancels the handler task; the
batcher sees the cancellation and drops the queued frame before compute (gRPC gets this from
grpc.aio, which cancels the servicer task itself). The request is recorded with status 499
("client closed request", nginx's convention) by the metrics middleware outside this one.
"""

from __future__ import annotations

import asyncio
import contextlib

from starlette.types import ASGIApp, Message, Receive, Scope, Send

CLIENT_CLOSED_REQUEST = 499


class CancelOnDisconnectMiddleware:
    """Run the app in a task and cancel it if the client disconnects before the response starts."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        loop = asyncio.get_running_loop()
        body_read = asyncio.Event()
        after_body: asyncio.Future[Message] = loop.create_future()
        started = False

        async def app_receive() -> Message:
            if body_read.is_set():  # the watcher owns receive() now; hand the app what it got
                return await asyncio.shield(after_body)
            message = await receive()
            if message["type"] == "http.disconnect" or not message.get("more_body", False):
                body_read.set()
            return message

        async def app_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        async def watch() -> Message:
            await body_read.wait()
            message = await receive()  # blocks until the client disconnects (or the response is done)
            if not after_body.done():
                after_body.set_result(message)
            return message

        app_task = asyncio.ensure_future(self.app(scope, app_receive, app_send))
        watcher = asyncio.ensure_future(watch())
        try:
            await asyncio.wait({app_task, watcher}, return_when=asyncio.FIRST_COMPLETED)
            if not app_task.done() and watcher.done() and watcher.result()["type"] == "http.disconnect":
                app_task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await app_task
                if not started:
                    # Nobody reads this (the client is gone); it labels the request for metrics and logs.
                    await send({"type": "http.response.start", "status": CLIENT_CLOSED_REQUEST, "headers": []})
                    await send({"type": "http.response.body", "body": b""})
                return
            await app_task
        finally:
            for task in (watcher, app_task):
                if not task.done():
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await task
