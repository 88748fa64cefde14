"""Same-host shared memory: registered POSIX regions that requests point into instead of carrying pixels.

Triton's system shared-memory extension is the model: a client creates a region (``/dev/shm/<name>``,
as ``multiprocessing.shared_memory`` does), registers it once, writes each frame into it and sends a
:class:`SharedMemoryRef` (region, offset, byte size) per image. The server maps each region once,
read-only, and hands the detector ``memoryview`` slices of the mapping: the 4.6 MB of a 1280x720 frame
are never copied, serialised or sent through a socket.

Safety rules (each refusal is an ``InvalidInput`` naming the field, so a 4xx / INVALID_ARGUMENT):

* off unless ``serve --shared-memory``;
* a name is a plain file name under ``/dev/shm`` (no ``/``, no ``..``), opened with ``O_NOFOLLOW``;
* the region must be a regular file owned by the user the server runs as (another user's memory, or a
  link planted to point at some file, is refused);
* every reference is checked against the registered size and the file's current size (reading past
  the end of a mapping whose file shrank would kill the process with SIGBUS);
* a region the client unlinked (or replaced) since it was registered is refused and forgotten.
"""

from __future__ import annotations

import mmap
import os
import re
import stat
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from service.codecs import DEPTH_DTYPES
from service.errors import InvalidInput, NotFound

if TYPE_CHECKING:
    from service.frames import RawFrame

SHM_DIR = Path("/dev/shm")
NAME_REGEX = r"^/?[A-Za-z0-9][A-Za-z0-9_.-]{0,199}$"  # shm_open's "/name" or multiprocessing's "name"
NAME_PATTERN = re.compile(NAME_REGEX)
DEFAULT_MAX_REGIONS = 64
DEFAULT_MAX_REGION_BYTES = 1 << 30
DISABLED = "shared memory is disabled on this server (start it with --shared-memory)"


@dataclass(frozen=True)
class SharedMemoryRef:
    """One RAW payload inside a registered region.

    Attributes:
        region: the region's registered name.
        offset: bytes from the start of the region.
        byte_size: bytes of the payload.
    """

    region: str
    offset: int
    byte_size: int


@dataclass(frozen=True)
class RegionStatus:
    """What ``status`` reports of one region."""

    name: str
    byte_size: int
    requests: int

    def as_dict(self) -> dict[str, int | str]:
        return {"name": self.name, "byte_size": self.byte_size, "requests": self.requests}


class _Region:
    """One region mapped read-only (the descriptor is closed at once: the mapping keeps the memory)."""

    def __init__(self, name: str, fd: int, byte_size: int, inode: tuple[int, int]) -> None:
        self.name = name
        self.byte_size = byte_size
        self.inode = inode
        self.mapping = mmap.mmap(fd, byte_size, flags=mmap.MAP_SHARED, prot=mmap.PROT_READ)
        self.view = memoryview(self.mapping)
        self.requests = 0

    def close(self) -> None:
        """Unmap now, or, while a request in flight still holds a slice, when its last view is released."""
        try:
            self.view.release()
            self.mapping.close()
        except BufferError:
            pass  # exported slices keep the mapping alive; it is unmapped when they are garbage-collected


class SharedMemoryRegistry:
    """The server's registered regions (thread-safe: the event loop and decode threads read it).

    Args:
        enabled: ``serve --shared-memory``; when off every call is refused with a clear error.
        max_regions: most regions registered at once.
        max_region_bytes: largest region mapped.
        directory: where POSIX shared memory lives (``/dev/shm`` on Linux; tests may point elsewhere).
    """

    def __init__(
        self,
        enabled: bool,
        *,
        max_regions: int = DEFAULT_MAX_REGIONS,
        max_region_bytes: int = DEFAULT_MAX_REGION_BYTES,
        directory: Path = SHM_DIR,
    ) -> None:
        self.enabled = enabled
        self.max_regions = max_regions
        self.max_region_bytes = max_region_bytes
        self.directory = directory
        self._regions: dict[str, _Region] = {}
        self._lock = threading.Lock()

    # ----------------------------------------------------------------- lifecycle calls
    def register(self, name: str, byte_size: int) -> RegionStatus:
        """Map ``byte_size`` bytes of region ``name`` (registering a name again re-maps it).

        Raises:
            InvalidInput: disabled, bad name or size, not a regular file of this user.
            NotFound: no region of that name exists.
        """
        self._check_enabled("name")
        name = self._check_name(name)
        if not 0 < byte_size <= self.max_region_bytes:
            raise InvalidInput("byte_size", f"must be in [1, {self.max_region_bytes}], got {byte_size}")
        fd = self._open(name)
        try:
            info = os.fstat(fd)
            if not stat.S_ISREG(info.st_mode):
                raise InvalidInput("name", f"shared-memory region {name!r} is not a regular file")
            if info.st_uid != os.geteuid():
                raise InvalidInput("name", f"shared-memory region {name!r} belongs to another user")
            if info.st_size < byte_size:
                raise InvalidInput("byte_size", f"is {byte_size} but region {name!r} has only {info.st_size} bytes")
            region = _Region(name, fd, byte_size, (info.st_dev, info.st_ino))
        finally:
            os.close(fd)
        with self._lock:
            old = self._regions.pop(name, None)
            if old is None and len(self._regions) >= self.max_regions:
                region.close()
                raise InvalidInput("name", f"too many shared-memory regions registered (limit {self.max_regions})")
            self._regions[name] = region
        if old is not None:
            old.close()
        return RegionStatus(name, byte_size, 0)

    def unregister(self, name: str) -> RegionStatus:
        """Forget region ``name`` (in-flight requests keep their views until they finish).

        Raises:
            InvalidInput: disabled.
            NotFound: no region of that name is registered.
        """
        self._check_enabled("name")
        with self._lock:
            region = self._regions.pop(name, None)
        if region is None:
            raise NotFound("name", f"no shared-memory region {name!r} is registered")
        region.close()
        return RegionStatus(region.name, region.byte_size, region.requests)

    def status(self, name: str = "") -> list[RegionStatus]:
        """The registered regions, or the one named.

        Raises:
            NotFound: ``name`` is given but not registered.
        """
        with self._lock:
            regions = list(self._regions.values())
        if name:
            regions = [r for r in regions if r.name == name]
            if not regions:
                raise NotFound("name", f"no shared-memory region {name!r} is registered")
        return [RegionStatus(r.name, r.byte_size, r.requests) for r in regions]

    def close(self) -> None:
        """Unmap every region (server shutdown)."""
        with self._lock:
            regions, self._regions = list(self._regions.values()), {}
        for region in regions:
            region.close()

    # ----------------------------------------------------------------- the request path
    def view(self, ref: SharedMemoryRef, field: str) -> memoryview:
        """The payload ``ref`` points at, as a read-only view of the mapping (no copy).

        Args:
            ref: the request's reference.
            field: the request field it came from (``rgb_shm``, ``depth_shm``), named in errors.

        Raises:
            InvalidInput: disabled; unknown region; out of bounds; the region was removed or shrank.
        """
        self._check_enabled(field)
        with self._lock:
            region = self._regions.get(ref.region)
        if region is None:
            raise InvalidInput(f"{field}.region", f"no shared-memory region {ref.region!r} is registered")
        if ref.byte_size <= 0:
            raise InvalidInput(f"{field}.byte_size", "must be positive")
        if ref.offset < 0 or ref.offset + ref.byte_size > region.byte_size:
            raise InvalidInput(
                f"{field}.offset",
                f"bytes [{ref.offset}, {ref.offset + ref.byte_size}) fall outside region {ref.region!r} "
                f"of {region.byte_size} bytes",
            )
        self._check_still_there(region, field)
        try:
            payload = region.view[ref.offset : ref.offset + ref.byte_size]
        except ValueError:  # unregistered (view released) between the lookup and here
            raise InvalidInput(f"{field}.region", f"shared-memory region {ref.region!r} was unregistered") from None
        return payload

    def count_request(self, names: set[str]) -> None:
        """One more detect request read from each region in ``names`` (the status's ``requests``)."""
        with self._lock:
            for name in names:
                if name in self._regions:
                    self._regions[name].requests += 1

    # ----------------------------------------------------------------- checks
    def _check_enabled(self, field: str) -> None:
        if not self.enabled:
            raise InvalidInput(field, DISABLED)

    @staticmethod
    def _check_name(name: str) -> str:
        if not NAME_PATTERN.match(name):
            raise InvalidInput("name", "must be a POSIX shared-memory name: letters, digits, '_', '.', '-' (1-200)")
        return name.removeprefix("/")

    def _open(self, name: str) -> int:
        try:
            return os.open(self.directory / name, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
        except FileNotFoundError:
            raise NotFound("name", f"no shared-memory region {name!r} exists on this host") from None
        except OSError as err:  # ELOOP (a symlink), EACCES ...
            raise InvalidInput("name", f"cannot open shared-memory region {name!r}: {err.strerror}") from None

    def _check_still_there(self, region: _Region, field: str) -> None:
        try:
            on_disk = os.stat(self.directory / region.name, follow_symlinks=False)
        except OSError:
            on_disk = None
        if on_disk is None or (on_disk.st_dev, on_disk.st_ino) != region.inode:
            self._forget(region)
            raise InvalidInput(
                f"{field}.region", f"shared-memory region {region.name!r} was removed; create and register it again"
            )
        if on_disk.st_size < region.byte_size:
            self._forget(region)
            raise InvalidInput(
                f"{field}.region", f"shared-memory region {region.name!r} shrank below its registered size"
            )

    def _forget(self, region: _Region) -> None:
        with self._lock:
            if self._regions.get(region.name) is region:
                del self._regions[region.name]
            else:
                return
        region.close()


def resolve_frame(raw: RawFrame, registry: SharedMemoryRegistry) -> None:
    """Replace ``raw``'s shared-memory references by views of the registered regions, in place.

    A reference carries RAW pixels, so the frame's ``height`` and ``width`` (and ``depth_dtype``) give
    the size it must have; a mismatch is refused before anything is read.

    Raises:
        InvalidInput: both bytes and a reference, a non-raw encoding, no size, a wrong byte size, or any
            refusal of :meth:`SharedMemoryRegistry.view`.
    """
    for name, ref in (("rgb", raw.rgb_shm), ("depth", raw.depth_shm)):
        if ref is None:
            continue
        field = f"{name}_shm"
        given = raw.rgb if name == "rgb" else raw.depth
        if given:
            raise InvalidInput(field, f"give either {name} bytes or {field}, not both")
        if getattr(raw, f"{name}_encoding") not in ("auto", "raw"):
            raise InvalidInput(f"{name}_encoding", f"must be raw for {field} (shared memory carries pixels)")
        if not (raw.height and raw.width):
            raise InvalidInput("height", f"height and width are required with {field}")
        if name == "rgb":
            per_pixel = 3
        elif raw.depth_dtype in DEPTH_DTYPES:
            per_pixel = DEPTH_DTYPES[raw.depth_dtype].itemsize
        else:
            raise InvalidInput("depth_dtype", f"must be one of {sorted(DEPTH_DTYPES)}, got {raw.depth_dtype!r}")
        expected = raw.height * raw.width * per_pixel
        if ref.byte_size != expected:
            raise InvalidInput(
                f"{field}.byte_size",
                f"is {ref.byte_size} but a {raw.width}x{raw.height} {name} image of "
                f"{'uint8 x 3' if name == 'rgb' else raw.depth_dtype} needs {expected}",
            )
        view = registry.view(ref, field)
        if name == "rgb":
            raw.rgb, raw.rgb_encoding = view, "raw"
        else:
            raw.depth, raw.depth_encoding = view, "raw"
    registry.count_request({ref.region for ref in (raw.rgb_shm, raw.depth_shm) if ref is not None})
