"""Same-host shared memory on the client side: a pool of frame slots in one POSIX region this client owns.

With ``shared_memory=True`` a client on the server's host writes each frame's raw pixels into a slot of
a region it created (``/dev/shm/e3grasp_<pid>_<random>``) and sends only a reference (region, offset,
byte size); the server maps the region once and reads the pixels in place. One copy, into the slot,
replaces the serialisation, the socket and the server-side copies of a 4.6 MB frame.

Lifecycle: the region is created and registered on the first frame, re-created when a larger frame
arrives while no call is using it, and unregistered and unlinked by :meth:`SharedMemoryPool.close`
(the clients' ``close()``). If the process dies first (SIGTERM, SIGKILL, a crash), Python's resource
tracker unlinks the region when the process is gone, so nothing is left in ``/dev/shm``.

A slot stays reserved until its call returns, so concurrent calls (threads, asyncio tasks) never share
one; when every slot is busy, or a payload is not raw pixels (PNG/JPEG bytes), that part simply travels
inline as before.
"""

from __future__ import annotations

import os
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing import shared_memory

import numpy as np

from e3grasp_client._frames import EncodedFrame, Part

__all__ = ["DEFAULT_SLOTS", "SharedMemoryLease", "SharedMemoryPool", "SharedMemoryRef"]

DEFAULT_SLOTS = 4
NAME_PREFIX = "e3grasp_"


@dataclass(frozen=True)
class SharedMemoryRef:
    """Where one payload lies: what ``rgb_shm`` / ``depth_shm`` carry on the wire."""

    region: str
    offset: int
    byte_size: int

    def as_dict(self) -> dict[str, int | str]:
        return {"region": self.region, "offset": self.offset, "byte_size": self.byte_size}


@dataclass
class SharedMemoryLease:
    """A frame written into a slot: its references, held until :meth:`release` (the call returned)."""

    rgb: SharedMemoryRef | None = None
    depth: SharedMemoryRef | None = None
    _release: Callable[[], None] | None = field(default=None, repr=False)

    def release(self) -> None:
        """Give the slot back (idempotent)."""
        if self._release is not None:
            self._release()
            self._release = None


def _is_raw(part: Part) -> bool:
    return part.encoding == "raw" and part.height is not None


def _nbytes(part: Part) -> int:
    return memoryview(part.data).nbytes


class _Region:
    """One created region cut into equal slots."""

    def __init__(self, slot_bytes: int, slots: int) -> None:
        name = f"{NAME_PREFIX}{os.getpid()}_{secrets.token_hex(6)}"
        self.memory = shared_memory.SharedMemory(name=name, create=True, size=slot_bytes * slots)
        self.name = self.memory.name.lstrip("/")
        self.slot_bytes = slot_bytes
        self.free = list(range(slots))
        self.slots = slots

    @property
    def idle(self) -> bool:
        return len(self.free) == self.slots

    def write(self, slot: int, parts: list[Part]) -> list[SharedMemoryRef]:
        refs, offset = [], slot * self.slot_bytes
        buffer = self.memory.buf
        if buffer is None:
            raise RuntimeError(f"shared-memory region {self.name} is closed")
        target = np.frombuffer(buffer, np.uint8)
        for part in parts:
            source = np.frombuffer(part.data, np.uint8)
            target[offset : offset + source.size] = source
            refs.append(SharedMemoryRef(self.name, offset, int(source.size)))
            offset += source.size
        return refs

    def destroy(self) -> None:
        self.memory.close()
        try:
            self.memory.unlink()
        except FileNotFoundError:
            pass


class SharedMemoryPool:
    """The client's frame slots in one region, registered with the server through ``register``.

    Args:
        register: registers (name, byte_size) with the server (the transport's lifecycle call).
        unregister: unregisters a name (errors are ignored at close: the server may be gone).
        slots: frames that may be in flight at once.
    """

    def __init__(
        self, register: Callable[[str, int], None], unregister: Callable[[str], None], slots: int = DEFAULT_SLOTS
    ) -> None:
        if slots < 1:
            raise ValueError("slots must be >= 1")
        self._register = register
        self._unregister = unregister
        self.slots = slots
        self._region: _Region | None = None
        self._lock = threading.Lock()
        self._closed = False

    @property
    def region_name(self) -> str | None:
        """The current region's name (``None`` before the first frame and after close)."""
        return self._region.name if self._region is not None else None

    def lease(self, frame: EncodedFrame) -> SharedMemoryLease:
        """Write the frame's raw RGB and depth into a free slot; an empty lease sends everything inline.

        Raises:
            E3GraspError subclasses: registering a new region failed (e.g. the server runs without
                ``--shared-memory``, or on another host).
        """
        parts = [p for p in (frame.rgb, frame.depth) if _is_raw(p)]
        if not parts or self._closed:
            return SharedMemoryLease()
        needed = sum(_nbytes(p) for p in parts)
        with self._lock:
            region = self._region_for(needed)
            if region is None or not region.free:
                return SharedMemoryLease()  # every slot busy with a larger region's calls: go inline
            slot = region.free.pop()
        refs = iter(region.write(slot, parts))
        return SharedMemoryLease(
            rgb=next(refs) if _is_raw(frame.rgb) else None,
            depth=next(refs) if _is_raw(frame.depth) else None,
            _release=lambda: self._give_back(region, slot),
        )

    def _region_for(self, needed: int) -> _Region | None:
        """The current region if its slots fit ``needed`` bytes, else a new, registered one (lock held)."""
        current = self._region
        if current is not None and current.slot_bytes >= needed:
            return current
        if current is not None and not current.idle:
            return None
        region = _Region(needed, self.slots)
        try:
            self._register(region.name, region.slot_bytes * region.slots)
        except BaseException:
            region.destroy()
            raise
        if current is not None:
            self._drop(current)
        self._region = region
        return region

    def _give_back(self, region: _Region, slot: int) -> None:
        with self._lock:
            region.free.append(slot)

    def _drop(self, region: _Region) -> None:
        try:
            self._unregister(region.name)
        except Exception:  # noqa: BLE001 - the server may be gone; the region is still ours to unlink
            pass
        region.destroy()

    def close(self, notify: bool = True) -> None:
        """Unregister (unless ``notify`` is false: the caller did) and unlink the region (idempotent)."""
        with self._lock:
            self._closed = True
            region, self._region = self._region, None
        if region is None:
            return
        if notify:
            self._drop(region)
        else:
            region.destroy()
