"""Asyncio REST client: ``await AsyncGraspClient(url).detect(rgb, depth, intrinsics, **options)``.

The twin of :class:`~e3grasp_client.GraspClient` on ``httpx.AsyncClient``, as httpx pairs ``Client``
with ``AsyncClient``: the same constructor, methods, options, results and errors. Everything but the
I/O comes from ``_rest.py`` and ``_base.py`` (the ``detect`` signature and checks, the request body,
the response and error mapping, the retry policy), so the two cannot drift.
"""

from __future__ import annotations

from typing import Any

import httpx

from e3grasp_client._base import AsyncBaseGraspClient
from e3grasp_client._errors import E3GraspError
from e3grasp_client._http_status import raise_for_response
from e3grasp_client._rest import (
    DETECT_PATH,
    LIVE_PATH,
    MODEL_PATH,
    READY_PATH,
    SHM_PATH,
    RequestBody,
    RestClientCommon,
    model_info_from_response,
    result_from_response,
    transport_errors,
)
from e3grasp_client._result import DetectResult


class AsyncGraspClient(RestClientCommon[httpx.AsyncClient], AsyncBaseGraspClient):
    """Asyncio REST client of the e3grasp service, the twin of ``GraspClient``: the same arguments (``url``,
    ``transport``, ``timeout_s``, ``retry``, ``headers``, ``max_connections``), methods, results and errors.

    Example:
        >>> async with AsyncGraspClient("http://localhost:8000") as client:  # doctest: +SKIP
        ...     left, right = await asyncio.gather(client.detect(*left_frame), client.detect(*right_frame))
    """

    _http_class = httpx.AsyncClient

    # ----------------------------------------------------------------- lifecycle
    async def close(self) -> None:
        """Close the connection pool (and unregister and unlink the shared-memory region, if any)."""
        await self._close_shared_memory()
        await self._http.aclose()

    async def _aregister_region(self, name: str, byte_size: int) -> None:
        path = SHM_PATH.format(name=name, action="register")
        with transport_errors(f"POST {path}", self.url):
            raise_for_response(await self._http.post(path, params={"byte_size": byte_size}))

    async def _aunregister_region(self, name: str) -> None:
        path = SHM_PATH.format(name=name, action="unregister")
        with transport_errors(f"POST {path}", self.url):
            raise_for_response(await self._http.post(path))

    # ----------------------------------------------------------------- health and info
    async def _get(self, path: str, timeout_s: float | None) -> httpx.Response:
        with transport_errors(f"GET {path}", self.url):
            return await self._http.get(path, timeout=self._timeout(timeout_s))

    async def _answers_ok(self, path: str, timeout_s: float | None) -> bool:
        try:
            response = await self._get(path, timeout_s)
        except E3GraspError:
            return False
        return response.status_code == 200

    async def is_live(self, timeout_s: float | None = None) -> bool:
        """``GET /livez`` answers 200 (False when unreachable); see ``GraspClient.is_live``."""
        return await self._answers_ok(LIVE_PATH, timeout_s)

    async def is_ready(self, timeout_s: float | None = None) -> bool:
        """``GET /readyz`` answers 200; see ``GraspClient.is_ready``."""
        return await self._answers_ok(READY_PATH, timeout_s)

    async def model_info(self, timeout_s: float | None = None) -> dict[str, Any]:
        """``GET /v1/model`` as a dict; see ``GraspClient.model_info``."""
        return model_info_from_response(await self._get(MODEL_PATH, timeout_s))

    # ----------------------------------------------------------------- detect
    async def _send(self, body: RequestBody, remaining_s: float | None) -> DetectResult:
        content: Any = body.achunks()  # memoryview slices, as the sync client sends them
        with transport_errors(f"POST {DETECT_PATH}", self.url):
            response = await self._http.post(DETECT_PATH, content=content, **self._post_options(body, remaining_s))
        return result_from_response(response)
