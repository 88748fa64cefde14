"""The compiled loops of a frame's CPU path (``model/native/kernels.c``), when this install has them.

Pre-processing, the region stage around the network, decoding and post-processing. pip compiles the C file
into ``model/native/_kernels*.so`` where it installs the package (an optional setuptools extension: an
install without a C compiler still works). Each kernel returns exactly what its numpy (or torch) twin
returns, the bilinear region features to float rounding (the tests compare them); the numpy code is the
reference and the fallback.

``E3GRASP_NATIVE=0`` in the environment turns the kernels off (A/B benchmarks, debugging);
``E3GRASP_NATIVE_LIBRARY=/path/to/lib.so`` loads another build of them (``scripts/native_sanitizers.sh``
runs the tests against an AddressSanitizer + UBSan build that way).

Example:
    >>> from model import native
    >>> native.available() in (True, False)
    True
"""

from __future__ import annotations

import ctypes
import importlib.machinery
import os
from functools import cache
from pathlib import Path

import numpy as np

__all__ = [
    "above_plane",
    "area_downsample",
    "available",
    "cell_min_depth",
    "decode_grasps",
    "depth_cloud",
    "farthest_points",
    "grasp_collision_counts",
    "grasp_collisions_nms_keep",
    "grasp_nms_keep",
    "inside_convex",
    "library_path",
    "metric_depth",
    "network_input",
    "plane_band",
    "positive_median",
    "plane_ransac",
    "propagate_regions",
    "propose_regions",
    "region_moments",
    "sensor_grasp_counts",
    "standing_labels",
    "valid_depth",
    "workspace_keep",
]

# Arrays travel as bare addresses (``_address``): ctypes' ndpointer checks cost ~3 us an argument (~20 us a
# call), and every array here has already been made C-contiguous of the right dtype by ``_shaped`` or
# allocated here. The callers hold a name on each array until the call returns.
_PTR, _I64, _F64, _F32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double, ctypes.c_float
_BYTE = ctypes.c_char
# e3g_grasp_collisions' status for a cloud whose extent needs a larger grid than it builds.
_TOO_LARGE = 3
# Depth dtypes e3g_sensor_grasp_counts reads, by its dtype code.
_DEPTH_CODES = {np.dtype(np.uint16): 0, np.dtype(np.float32): 1, np.dtype(np.float64): 2}


def library_path() -> Path | None:
    """The built library beside its source (``model/native/_kernels`` + an extension suffix), or None.

    ``E3GRASP_NATIVE_LIBRARY`` names another build to load instead.
    """
    override = os.environ.get("E3GRASP_NATIVE_LIBRARY")
    if override:
        return Path(override) if Path(override).is_file() else None
    here = Path(__file__).resolve().parent / "native"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        candidate = here / f"_kernels{suffix}"
        if candidate.is_file():
            return candidate
    return None


@cache
def _library() -> ctypes.CDLL | None:
    if os.environ.get("E3GRASP_NATIVE", "1") == "0":
        return None
    path = library_path()
    if path is None:
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError:
        return None
    lib.e3g_grasp_collisions.restype = ctypes.c_int
    lib.e3g_grasp_collisions.argtypes = [
        *[_PTR] * 3, _I64,  # coordinate rows (float64), points
        _PTR, _PTR, _F64,  # origin, spread (float64), voxel size
        *[_PTR] * 4, _I64,  # rotations, translations, widths, depths (float64), grasps
        *[_F64] * 5,  # height, finger width, palm depth, palm thickness, approach distance
        _PTR, _PTR,  # between, colliding (int64, out)
    ]  # fmt: skip
    lib.e3g_grasp_collisions_nms.restype = ctypes.c_int
    lib.e3g_grasp_collisions_nms.argtypes = [
        *lib.e3g_grasp_collisions.argtypes[:-2],  # as e3g_grasp_collisions, without its outputs
        _I64, _I64, _F64, _F64,  # collision tolerance, empty threshold, NMS distance, cos of the NMS angle
        _PTR,  # keep (uint8, out)
    ]  # fmt: skip
    lib.e3g_depth_cloud.restype = ctypes.c_int64
    lib.e3g_depth_cloud.argtypes = [
        _PTR, _I64, _I64, *[_F64] * 4,  # depth (float32), h, w, K
        _I64, *[_PTR] * 3,  # capacity, x, y, z rows (float64, out)
    ]  # fmt: skip
    lib.e3g_farthest_points.restype = ctypes.c_int
    lib.e3g_farthest_points.argtypes = [
        _PTR, _PTR, _PTR, _I64, _I64, _I64, _PTR,  # distances (float32), inside (uint8), first, b, m, k, picks (int64)
    ]  # fmt: skip
    lib.e3g_area_downsample_u8.restype = ctypes.c_int
    lib.e3g_area_downsample_u8.argtypes = [_PTR, _I64, _I64, _I64, _I64, _PTR]
    lib.e3g_network_input.restype = ctypes.c_int
    lib.e3g_network_input.argtypes = [
        _PTR, ctypes.c_int, ctypes.c_int, _PTR, _PTR, _PTR,  # rgb, bytes, channels last, depth, median, intrinsics
        _I64, _I64, _I64, ctypes.c_float, ctypes.c_float, _PTR,  # b, h, w, scale, clip, out (float32)
    ]  # fmt: skip
    lib.e3g_cell_min_depth.restype = ctypes.c_int
    lib.e3g_cell_min_depth.argtypes = [_PTR, *[_I64] * 6, _PTR]  # depth (float32), b, h, w, stride, cells, out
    lib.e3g_propagate_regions.restype = ctypes.c_int
    lib.e3g_propagate_regions.argtypes = [
        _PTR, *[_I64] * 4, *[_I64] * 3,  # features (float32), b, c, h, w, element strides of c, y, x
        _PTR, _I64, _I64,  # depth (float32), h, w
        *[_PTR] * 6, _I64, _I64, _PTR,  # uv, z, cos, sin, radius (m), fx (float32), k, s, out (float32)
    ]  # fmt: skip
    lib.e3g_valid_depth.restype = ctypes.c_int
    lib.e3g_valid_depth.argtypes = [_PTR, *[_I64] * 4, _PTR]  # src (float32), h, w, strides y, x, out
    lib.e3g_plane_ransac.restype = ctypes.c_int
    lib.e3g_plane_ransac.argtypes = [
        _PTR, _I64, _I64, _PTR, _PTR,  # depth, h, w, ray x, ray y (float32)
        _I64, _PTR, _I64, _PTR,  # sample size, triplets (int64), iterations, up (float32 or NULL)
        _F32, _F32, _I64, _I64,  # min cos, band, prescore step, finalists
        _PTR, _PTR, _PTR,  # best (int64), normal, point (float32, out)
    ]  # fmt: skip
    lib.e3g_plane_band.restype = ctypes.c_int
    lib.e3g_plane_band.argtypes = [_PTR, _I64, _I64, _PTR, _PTR, _PTR, _F32, _F32, _PTR]
    lib.e3g_above_plane.restype = ctypes.c_int
    lib.e3g_above_plane.argtypes = [_PTR, _I64, _I64, _PTR, _PTR, _PTR, _F32, _F32, _F32, _PTR]
    lib.e3g_standing_labels.restype = ctypes.c_int
    lib.e3g_standing_labels.argtypes = [
        _PTR, _PTR, _I64, _I64, _I64,  # labels (int32), depth (float32), h, w, count
        _F32, _F64, _I64, _PTR,  # pixel scale, min area, border, out (uint8)
    ]  # fmt: skip
    lib.e3g_region_moments.restype = ctypes.c_int
    lib.e3g_region_moments.argtypes = [
        _PTR, _I64, _I64, ctypes.c_int32, _PTR, _PTR, _PTR,  # labels (int32), h, w, label, depth, ray x, ray y
        _I64, _I64, _PTR, _PTR, _PTR,  # region pixels, sample, region (uint8), origin, scatter (float64, out)
    ]  # fmt: skip
    lib.e3g_propose_regions.restype = ctypes.c_int
    lib.e3g_propose_regions.argtypes = [
        *[_PTR] * 7,  # heat, surface, z, width, theta logits, theta tanh, intrinsics (float32)
        *[_I64] * 7, _F32, _I64, _I64,  # b, hh, ww, bins, stride, h, w, threshold, k, n
        *[_PTR] * 6,  # uv, z, heat, width, theta (float32), valid (uint8) (out)
    ]  # fmt: skip
    lib.e3g_grasp_nms.restype = ctypes.c_int
    lib.e3g_grasp_nms.argtypes = [_PTR, _PTR, _I64, _F64, _F64, _PTR]  # translations, rotations, n, distance, cos, keep
    lib.e3g_inside_convex.restype = ctypes.c_int
    lib.e3g_inside_convex.argtypes = [_PTR, _I64, _PTR, _I64, _F64, _F64, _PTR]  # points, n, hull, k, sign, margin, out
    lib.e3g_workspace_keep.restype = ctypes.c_int
    lib.e3g_workspace_keep.argtypes = [
        _PTR, _I64, _PTR, _PTR, _I64, _I64,  # translations, n, intrinsics (float64), things (uint8), h, w
        _PTR, _F64, _F64, _PTR, _PTR, _PTR, _I64,  # normal, offset, above, origin, basis, hull (float64), k
        _F64, _F64, _PTR,  # orientation, margin, keep (out)
    ]  # fmt: skip
    lib.e3g_sensor_grasp_counts.restype = ctypes.c_int
    lib.e3g_sensor_grasp_counts.argtypes = [
        _PTR, ctypes.c_int, _I64, _I64, *[_F64] * 7,  # depth, dtype, h, w, scale, fx, fy, cx, cy, min/max depth
        *[_PTR] * 4, _I64, *[_F64] * 5, _PTR,  # rotations, translations, widths, depths, n, geometry, side, counts
    ]  # fmt: skip
    lib.e3g_metric_depth.restype = ctypes.c_int
    lib.e3g_metric_depth.argtypes = [
        _PTR, ctypes.c_int, *[_I64] * 4, *[_F32] * 3, _PTR, _PTR,  # raw, dtype, h, w, strides, scale, range, out
    ]  # fmt: skip
    lib.e3g_positive_median.restype = ctypes.c_int64
    lib.e3g_positive_median.argtypes = [_PTR, _I64, _PTR]  # values (float32), n, out
    lib.e3g_decode_grasps.restype = ctypes.c_int
    lib.e3g_decode_grasps.argtypes = [
        *[_I64] * 3, *[_PTR] * 15, _I64,  # b, k, m, 9 region arrays, theta cos/sin, anchor cos/sin, anchors
        _F32, _F32, _F32, _F64, *[_PTR] * 5,  # max width, width margin, max offset, grasp depth, outputs
    ]  # fmt: skip
    return lib


def available() -> bool:
    """True when the compiled kernels are loaded (and not turned off by ``E3GRASP_NATIVE=0``)."""
    return _library() is not None


def _shaped(values: np.ndarray, shape: tuple[int, ...], name: str, dtype: type = np.float64) -> np.ndarray:
    """``values`` as a C-contiguous array of ``shape``: the C loops trust their arrays' lengths."""
    array = np.ascontiguousarray(values, dtype=dtype)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    return array


def _address(array: np.ndarray) -> int:
    """The address of a C-contiguous array's first element (the caller keeps the array alive).

    Through a ctypes view of a writable array's buffer (~0.7 us), else through ``__array_interface__``,
    which builds a dict each time (~2-3 us; a frame passes ~120 arrays).
    """
    try:
        return ctypes.addressof(_BYTE.from_buffer(array))
    except (TypeError, ValueError, BufferError):  # read-only, empty or not contiguous
        return int(array.__array_interface__["data"][0])


def _check(status: int, name: str) -> None:
    if status == 1:
        raise MemoryError(f"{name}: out of memory")
    if status != 0:
        raise ValueError(f"{name}: bad argument (status {status})")


def area_downsample(image: np.ndarray, factor: int) -> np.ndarray | None:
    """``cv2.resize(image, (w // factor, h // factor), interpolation=cv2.INTER_AREA)``, or None.

    The same bytes as OpenCV for a uint8 (H, W, C) image whose sides are multiples of ``factor`` (its
    rounding: half up for 2, ties to even otherwise); faster than OpenCV from 4x on (1280x720 -> 320x180:
    ~0.4 against 1.2-1.9 ms), slower at 2x, where OpenCV has a SIMD path (the caller picks). None
    without the kernels or for any other input (the caller runs OpenCV).
    """
    lib = _library()
    if lib is None or image.dtype != np.uint8 or image.ndim != 3 or factor < 2 or factor > 256:
        return None
    h, w, channels = image.shape
    if h % factor or w % factor:
        return None
    source = np.ascontiguousarray(image)
    out = np.empty((h // factor, w // factor, channels), dtype=np.uint8)
    _check(lib.e3g_area_downsample_u8(_address(source), h, w, channels, factor, _address(out)), "area_downsample")
    return out


def farthest_points(distances: np.ndarray, inside: np.ndarray, first: np.ndarray, k: int) -> np.ndarray | None:
    """(B, k) greedy farthest-point picks on (B, M, M) float32 squared distances, or None without the kernels.

    The numpy loop of :func:`model.region_feature_propagation.farthest_point_sample` in one call: the same
    picks (only minimum and first-argmax, no arithmetic), without one numpy round per pick.

    Args:
        distances: (B, M, M) float32 squared distances between each frame's candidates.
        inside: (B, M) bool, the frame's valid candidates.
        first: (B,) the first pick per frame.
        k: picks per frame.
    """
    lib = _library()
    if lib is None or distances.dtype != np.float32 or distances.ndim != 3:
        return None
    b, m, _ = distances.shape
    matrix = _shaped(distances, (b, m, m), "distances", np.float32)
    mask = _shaped(inside, (b, m), "inside", np.uint8)
    start = _shaped(first, (b,), "first", np.int64)
    picks = np.empty((b, k), dtype=np.int64)
    status = lib.e3g_farthest_points(_address(matrix), _address(mask), _address(start), b, m, k, _address(picks))
    _check(status, "fps")
    return picks


def depth_cloud(depth_m: np.ndarray, intrinsics: tuple[float, float, float, float]) -> np.ndarray | None:
    """(3, P) coordinate rows of the pixels with depth > 0, row-major, or None without the kernels.

    Args:
        depth_m: (H, W) float32 metric depth (other dtypes: None, the caller's numpy code runs).
        intrinsics: fx, fy, cx, cy of ``depth_m``.
    """
    lib = _library()
    if lib is None or depth_m.dtype != np.float32 or depth_m.ndim != 2:
        return None
    image = np.ascontiguousarray(depth_m)
    h, w = image.shape
    # Sized exactly (a cheap count first), so the rows are one contiguous (3, P) block.
    rows = np.empty((3, int(np.count_nonzero(image > 0))), dtype=np.float64)
    x, y, z = rows  # contiguous rows of a C-contiguous block
    count = lib.e3g_depth_cloud(
        _address(image), h, w, *map(float, intrinsics), rows.shape[1], _address(x), _address(y), _address(z)
    )
    if count < 0:
        raise MemoryError("e3g_depth_cloud: out of memory")
    if count != rows.shape[1]:
        raise ValueError(f"e3g_depth_cloud: {count} points, {rows.shape[1]} expected")
    return rows


def _collision_call(
    columns: np.ndarray,
    origin: np.ndarray,
    spread: np.ndarray,
    voxel_size: float | None,
    rotations: np.ndarray,
    translations: np.ndarray,
    widths: np.ndarray,
    depths: np.ndarray,
    geometry: tuple[float, float, float, float, float],
) -> tuple[list[np.ndarray], tuple[int | float, ...]]:
    """The collision kernels' common leading arguments, and the arrays behind them (keep those alive)."""
    rows = np.ascontiguousarray(columns, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[0] != 3:
        raise ValueError(f"columns must have shape (3, P), got {rows.shape}")
    n = len(widths)
    arrays = [
        *rows, _shaped(origin, (3,), "origin"), _shaped(spread, (3,), "spread"),
        _shaped(rotations, (n, 3, 3), "rotations"), _shaped(translations, (n, 3), "translations"),
        _shaped(widths, (n,), "widths"), _shaped(depths, (n,), "depths"),
    ]  # fmt: skip
    x, y, z, first, extent, rot, trans, width, depth = (_address(a) for a in arrays)
    voxel = float(voxel_size) if voxel_size is not None else 0.0
    args = (x, y, z, rows.shape[1], first, extent, voxel, rot, trans, width, depth, n, *map(float, geometry))
    return arrays, args


def grasp_collision_counts(
    columns: np.ndarray,
    origin: np.ndarray,
    spread: np.ndarray,
    voxel_size: float | None,
    rotations: np.ndarray,
    translations: np.ndarray,
    widths: np.ndarray,
    depths: np.ndarray,
    geometry: tuple[float, float, float, float, float],
) -> tuple[np.ndarray, np.ndarray] | None:
    """(points between the fingers, points inside the gripper) per grasp, or None without the kernels
    (or for a cloud so spread out that its column grid would not fit; the numpy passes take it).

    Args:
        columns: (3, P) finite cloud coordinates; ``origin`` is their per-axis minimum, ``spread`` max − min.
        voxel_size: average the points per voxel of this size first (None: test the raw points).
        rotations, translations, widths, depths: the grasps, (N, 3, 3), (N, 3), (N,), (N,).
        geometry: height, finger width, palm depth, palm thickness, approach distance (m).
    """
    lib = _library()
    if lib is None:
        return None
    arrays, args = _collision_call(
        columns, origin, spread, voxel_size, rotations, translations, widths, depths, geometry
    )
    between = np.zeros(len(widths), dtype=np.int64)
    colliding = np.zeros(len(widths), dtype=np.int64)
    status = lib.e3g_grasp_collisions(*args, _address(between), _address(colliding))
    del arrays  # held until the call returned
    if status == _TOO_LARGE:  # a cloud spread over tens of metres: the numpy passes take it
        return None
    _check(status, "e3g_grasp_collisions")
    return between, colliding


def grasp_collisions_nms_keep(
    columns: np.ndarray,
    origin: np.ndarray,
    spread: np.ndarray,
    voxel_size: float | None,
    rotations: np.ndarray,
    translations: np.ndarray,
    widths: np.ndarray,
    depths: np.ndarray,
    geometry: tuple[float, float, float, float, float],
    verdict: tuple[int, int],
    nms: tuple[float, float],
) -> np.ndarray | None:
    """(N,) bool: the grasps, given best first, that pass the collision check and then greedy NMS, or None
    without the kernels (or for a cloud too spread out for the column grid).

    The check of :func:`grasp_collision_counts` (valid: at most ``collision_tolerance`` points colliding and
    at least ``empty_threshold`` between the fingers) followed by :func:`grasp_nms_keep` on the valid
    grasps, in one pass that counts only the grasps no kept better grasp suppresses.

    Args:
        columns, origin, spread, voxel_size, rotations, translations, widths, depths, geometry: as
            :func:`grasp_collision_counts`, the grasps in rank order.
        verdict: (collision tolerance, empty threshold).
        nms: (distance in m, cosine of the angle threshold).
    """
    lib = _library()
    if lib is None:
        return None
    arrays, args = _collision_call(
        columns, origin, spread, voxel_size, rotations, translations, widths, depths, geometry
    )
    keep = np.empty(len(widths), dtype=np.uint8)
    tolerance, empty_threshold = (int(v) for v in verdict)
    status = lib.e3g_grasp_collisions_nms(
        *args, tolerance, empty_threshold, float(nms[0]), float(nms[1]), _address(keep)
    )
    del arrays
    if status == _TOO_LARGE:
        return None
    _check(status, "e3g_grasp_collisions_nms")
    return keep.view(np.bool_)


def sensor_grasp_counts(
    depth: np.ndarray,
    depth_scale: float,
    intrinsics: tuple[float, float, float, float],
    depth_range: tuple[float, float],
    rotations: np.ndarray,
    translations: np.ndarray,
    widths: np.ndarray,
    depths: np.ndarray,
    geometry: tuple[float, float, float, float],
    max_side: float,
) -> np.ndarray | None:
    """(N, 3) weighted sensor pixels inside each grasp's fingers and palm, or None (no kernels, other dtype).

    Args:
        depth: (H, W) raw depth, uint16, float32 or float64; depth_scale: metres per raw unit.
        intrinsics: fx, fy, cx, cy of ``depth``; depth_range: the valid metres (min, max).
        rotations, translations, widths, depths: the N grasps.
        geometry: the gripper's height, finger width, palm depth and palm thickness (m).
        max_side: windows wider or taller than this many pixels are strided.
    """
    lib = _library()
    code = _DEPTH_CODES.get(depth.dtype)
    if lib is None or code is None or depth.ndim != 2:
        return None
    image = np.ascontiguousarray(depth)
    n = len(translations)
    arrays = (_shaped(rotations, (n, 3, 3), "rotations"), _shaped(translations, (n, 3), "translations"),
              _shaped(widths, (n,), "widths"), _shaped(depths, (n,), "depths"))  # fmt: skip
    counts = np.zeros((n, 3), dtype=np.float64)
    status = lib.e3g_sensor_grasp_counts(
        _address(image), code, *image.shape, float(depth_scale), *map(float, intrinsics), *map(float, depth_range),
        *(_address(a) for a in arrays), n, *map(float, geometry), float(max_side), _address(counts),
    )  # fmt: skip
    _check(status, "e3g_sensor_grasp_counts")
    return counts


# Raw depth dtypes e3g_metric_depth reads, by its dtype code.
_RAW_DEPTH_CODES = {
    np.dtype(t): code for code, t in enumerate((np.uint16, np.float32, np.float64, np.uint32, np.int32))
}


def metric_depth(raw: np.ndarray, scale: float, min_depth: float, max_depth: float
                 ) -> tuple[np.ndarray, int, int] | None:  # fmt: skip
    """(float32 metres, pixels > 0, pixels in range) of a raw depth view, or None (no kernels, other dtype).

    ``(float32)raw · float32(scale)``, 0 where not finite or outside [min_depth, max_depth] (float32 bounds).

    Args:
        raw: (H, W) raw depth, any strides (a strided view is read in place).
        scale: metres per raw unit.
        min_depth, max_depth: the working range (m).
    """
    lib = _library()
    code = _RAW_DEPTH_CODES.get(raw.dtype)
    if lib is None or code is None or raw.ndim != 2 or any(step % raw.itemsize for step in raw.strides):
        return None
    h, w = raw.shape
    out = np.empty((h, w), dtype=np.float32)
    counts = np.zeros(2, dtype=np.int64)
    stride_y, stride_x = (step // raw.itemsize for step in raw.strides)
    status = lib.e3g_metric_depth(
        raw.__array_interface__["data"][0], code, h, w, stride_y, stride_x, np.float32(scale), np.float32(min_depth),
        np.float32(max_depth), _address(out), _address(counts),
    )  # fmt: skip
    _check(status, "e3g_metric_depth")
    return out, int(counts[0]), int(counts[1])


def positive_median(values: np.ndarray) -> tuple[float, int] | None:
    """(lower median of the values > 0, their count) of a float32 array, or None without the kernels.

    The ((n − 1) // 2)-th smallest value, the one ``torch.median`` and ``np.partition`` pick; 0.0 when n = 0.
    """
    lib = _library()
    if lib is None or values.dtype != np.float32:
        return None
    flat = np.ascontiguousarray(values).reshape(-1)
    out = np.zeros(1, dtype=np.float32)
    count = lib.e3g_positive_median(_address(flat), len(flat), _address(out))
    if count < 0:
        raise MemoryError("e3g_positive_median: out of memory")
    return float(out[0]), int(count)


def decode_grasps(
    regions: dict[str, np.ndarray],
    anchors: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    gripper: tuple[float, float, float, float],
) -> tuple[np.ndarray, ...] | None:
    """The valid regions' grasps of ``model.decode.decode_grasps`` from its per-anchor arrays, or None.

    Args:
        regions: ``top_prob``, ``top_idx``, ``width_prob``, ``cos_theta``, ``sin_theta`` (B, K, M); ``turns``
            (B, K, M, 4); ``uv`` (B, K, 2); ``z``, ``heat``, ``valid`` (B, K); ``intrinsics`` (B, 4).
        anchors: cos γ, sin γ, cos β, sin β of every anchor (A,).
        gripper: max width, width margin, max offset (float32) and grasp depth.

    Returns:
        (scores, widths, translations, rotations, counts per frame), the grasps frame by frame.
    """
    lib = _library()
    if lib is None:
        return None
    b, k, m = regions["top_prob"].shape
    f32 = np.float32
    shapes = {
        "top_prob": ((b, k, m), f32), "top_idx": ((b, k, m), np.int64), "width_prob": ((b, k, m), f32),
        "turns": ((b, k, m, 4), f32), "uv": ((b, k, 2), f32), "z": ((b, k), f32), "heat": ((b, k), f32),
        "valid": ((b, k), np.uint8), "intrinsics": ((b, 4), f32), "cos_theta": ((b, k, m), np.float64),
        "sin_theta": ((b, k, m), np.float64),
    }  # fmt: skip
    arrays = [_shaped(regions[name], shape, name, dtype) for name, (shape, dtype) in shapes.items()]
    a = len(anchors[0])
    names = ("cos_gamma", "sin_gamma", "cos_beta", "sin_beta")
    trig = [_shaped(v, (a,), name) for v, name in zip(anchors, names, strict=True)]
    n = b * k * m
    scores, widths = np.empty(n), np.empty(n)
    translations, rotations, counts = np.empty((n, 3)), np.empty((n, 3, 3)), np.zeros(b, dtype=np.int64)
    status = lib.e3g_decode_grasps(
        b, k, m, *(_address(v) for v in (*arrays, *trig)), a, f32(gripper[0]), f32(gripper[1]), f32(gripper[2]),
        float(gripper[3]), *(_address(v) for v in (scores, widths, translations, rotations, counts)),
    )  # fmt: skip
    _check(status, "e3g_decode_grasps")
    total = int(counts.sum())
    return scores[:total], widths[:total], translations[:total], rotations[:total], counts


def network_input(
    rgb: np.ndarray,
    channels_last: bool,
    depth: np.ndarray,
    median: np.ndarray,
    intrinsics: np.ndarray,
    scale: float,
    clip: float,
) -> np.ndarray | None:
    """(B, 6, H, W) float32 network input (:func:`model.preprocess.build_input`'s values), or None without the kernels.

    Args:
        rgb: float32 in [0, 1] or uint8 (divided by 255 here), (B, H, W, 3) when ``channels_last``, else
            (B, 3, H, W).
        depth: (B, H, W) float32 metres, 0 = invalid.
        median: (B,) each frame's depth median; intrinsics: (B, 4) fx, fy, cx, cy.
        scale, clip: the depth normalisation (``InputConfig.depth_norm_scale``, ``depth_clip``).
    """
    lib = _library()
    if lib is None or depth.ndim != 3:
        return None
    b, h, w = depth.shape
    rgb_bytes = rgb.dtype == np.uint8
    colour = _shaped(rgb, (b, h, w, 3) if channels_last else (b, 3, h, w), "rgb", np.uint8 if rgb_bytes else np.float32)
    arrays = (
        colour, _shaped(depth, (b, h, w), "depth", np.float32), _shaped(median, (b,), "median", np.float32),
        _shaped(intrinsics, (b, 4), "intrinsics", np.float32),
    )  # fmt: skip
    out = np.empty((b, 6, h, w), dtype=np.float32)
    first, z, middle, k = (_address(a) for a in arrays)
    status = lib.e3g_network_input(
        first, int(rgb_bytes), int(channels_last), z, middle, k, b, h, w, scale, clip, _address(out)
    )
    _check(status, "e3g_network_input")
    return out


def propagate_regions(
    features: np.ndarray,
    depth: np.ndarray,
    centers_uv: np.ndarray,
    centers_z: np.ndarray,
    cos_theta: np.ndarray,
    sin_theta: np.ndarray,
    radius_m: np.ndarray,
    fx: np.ndarray,
    grid_size: int,
) -> np.ndarray | None:
    """(B·K, C + 2, s·s) regional-head input of ``propagate_region_features``; None without the kernels.

    Args:
        features: (B, C, H/4, W/4) float32 in NCHW or channels-last memory (each frame one block of values).
        depth: (B, H, W) float32 metres of the network input.
        centers_uv: (B, K, 2), centers_z, cos_theta, sin_theta, radius_m: (B, K) float32 region centres (input
            px), their depths (m), the cosine and sine of their angles and their radii (m).
        fx: (B,) float32 focal lengths at the input's resolution.
        grid_size: s.
    """
    lib = _library()
    if lib is None or features.ndim != 4 or features.dtype != np.float32 or depth.ndim != 3:
        return None
    b, c, fh, fw = features.shape
    # The C loop trusts that every frame is one block of C·H·W values in one of these two layouts.
    strides = tuple(step // features.itemsize for step in features.strides)
    if strides not in ((c * fh * fw, fh * fw, fw, 1), (c * fh * fw, 1, fw * c, c)):
        raise ValueError(f"features strides {features.strides} are neither NCHW nor channels-last for {features.shape}")
    h, w = depth.shape[1:]
    image = _shaped(depth, (b, h, w), "depth", np.float32)
    k = centers_z.shape[1] if centers_z.ndim == 2 else -1
    uv = _shaped(centers_uv, (b, k, 2), "centers_uv", np.float32)
    named = {"centers_z": centers_z, "cos_theta": cos_theta, "sin_theta": sin_theta, "radius_m": radius_m}
    per_region = [_shaped(a, (b, k), name, np.float32) for name, a in named.items()]
    focal = _shaped(fx, (b,), "fx", np.float32)
    out = np.empty((b * k, c + 2, grid_size * grid_size), dtype=np.float32)
    status = lib.e3g_propagate_regions(
        _address(features), b, c, fh, fw, *strides[1:], _address(image), h, w, _address(uv),
        *(_address(a) for a in per_region), _address(focal), k, grid_size, _address(out),
    )  # fmt: skip
    _check(status, "e3g_propagate_regions")
    return out


def cell_min_depth(depth: np.ndarray, stride: int, cells: tuple[int, int]) -> np.ndarray | None:
    """(B, cells_y, cells_x) nearest valid (> 0, finite) depth per stride×stride cell, 0 where none; or None.

    None without the kernels.

    Args:
        depth: (B, H, W) float32 metres.
        stride: the cell side in pixels.
        cells: (cells_y, cells_x), the cells from the image's top-left corner (those past its edge stay 0).
    """
    lib = _library()
    if lib is None or depth.ndim != 3 or depth.dtype != np.float32 or stride < 1:
        return None
    image = np.ascontiguousarray(depth)
    b, h, w = image.shape
    out = np.empty((b, *cells), dtype=np.float32)
    _check(lib.e3g_cell_min_depth(_address(image), b, h, w, stride, *cells, _address(out)), "e3g_cell_min_depth")
    return out


# ---------------------------------------------------------------------------------------- workspace="auto"
# The twins of model.workspace's numpy steps on a work map: (h, w) float32 depth (0 = invalid) with its
# float32 pixel rays ray_x (w,) and ray_y (h,); a point is depth · (ray_x, ray_y, 1).


def _work_map(depth: np.ndarray, ray_x: np.ndarray, ray_y: np.ndarray) -> tuple[np.ndarray, ...]:
    image = _shaped(depth, depth.shape, "depth", np.float32)
    if image.ndim != 2:
        raise ValueError(f"depth must be 2-D, got shape {depth.shape}")
    h, w = image.shape
    return image, _shaped(ray_x, (w,), "ray_x", np.float32), _shaped(ray_y, (h,), "ray_y", np.float32)


def valid_depth(depth: np.ndarray) -> np.ndarray | None:
    """(h, w) float32 copy of a 2-D depth view (any strides), 0 where not finite or ≤ 0; None without kernels."""
    lib = _library()
    if lib is None or depth.ndim != 2 or depth.dtype != np.float32:
        return None
    if any(step < 0 or step % depth.itemsize for step in depth.strides):
        return None
    h, w = depth.shape
    out = np.empty((h, w), dtype=np.float32)
    stride_y, stride_x = (step // depth.itemsize for step in depth.strides)
    src = depth.__array_interface__["data"][0]
    _check(lib.e3g_valid_depth(src, h, w, stride_y, stride_x, _address(out)), "e3g_valid_depth")
    return out


def plane_ransac(
    depth: np.ndarray,
    ray_x: np.ndarray,
    ray_y: np.ndarray,
    n_sample: int,
    triplets: np.ndarray,
    up: np.ndarray | None,
    min_cos: float,
    band: float,
    prescore_step: int,
    finalists: int,
) -> tuple[np.ndarray, np.ndarray] | None | bool:
    """``model.workspace._ransac_plane`` of ``n_sample`` evenly spread valid pixels of a work map.

    Args:
        depth, ray_x, ray_y: the work map.
        n_sample: sample size, at most the number of valid pixels.
        triplets: (T, 3) int64 sample indices of each hypothesis' three points.
        up: (3,) the up direction hypotheses must face within ``min_cos``, or None.
        min_cos, band, prescore_step, finalists: the RANSAC settings.

    Returns:
        (normal, point) as float64, None when no hypothesis qualifies, or False without the kernels.
    """
    lib = _library()
    if lib is None:
        return False
    image, rx, ry = _work_map(depth, ray_x, ray_y)
    picks = np.ascontiguousarray(triplets, dtype=np.int64)
    if picks.ndim != 2 or picks.shape[1] != 3:
        raise ValueError(f"triplets must have shape (T, 3), got {picks.shape}")
    up32 = None if up is None else _shaped(up, (3,), "up", np.float32)
    best = np.full(1, -1, dtype=np.int64)
    normal, point = np.zeros(3, dtype=np.float32), np.zeros(3, dtype=np.float32)
    status = lib.e3g_plane_ransac(
        _address(image), *image.shape, _address(rx), _address(ry), n_sample, _address(picks), len(picks),
        None if up32 is None else _address(up32), min_cos, band, prescore_step, finalists,
        _address(best), _address(normal), _address(point),
    )  # fmt: skip
    _check(status, "e3g_plane_ransac")
    if best[0] < 0:
        return None
    return normal.astype(np.float64), point.astype(np.float64)


def _plane_map(kernel: str, depth: np.ndarray, ray_x: np.ndarray, ray_y: np.ndarray, normal: np.ndarray,
               offset: float, *thresholds: float) -> np.ndarray | None:  # fmt: skip
    """(h, w) uint8 of a per-pixel plane test kernel on a work map, or None without the kernels."""
    lib = _library()
    if lib is None:
        return None
    image, rx, ry = _work_map(depth, ray_x, ray_y)
    n = _shaped(normal, (3,), "normal", np.float32)
    out = np.empty(image.shape, dtype=np.uint8)
    status = getattr(lib, kernel)(
        _address(image), *image.shape, _address(rx), _address(ry), _address(n), np.float32(offset), *thresholds,
        _address(out),
    )  # fmt: skip
    _check(status, kernel)
    return out


def plane_band(depth: np.ndarray, ray_x: np.ndarray, ray_y: np.ndarray, normal: np.ndarray, offset: float,
               band: float) -> np.ndarray | None:  # fmt: skip
    """(h, w) uint8: valid pixels within ``band`` of the plane n·p + offset = 0 (float32); None without kernels."""
    return _plane_map("e3g_plane_band", depth, ray_x, ray_y, normal, offset, band)


def above_plane(depth: np.ndarray, ray_x: np.ndarray, ray_y: np.ndarray, normal: np.ndarray, offset: float,
                above: float, jump: float) -> np.ndarray | None:  # fmt: skip
    """(h, w) uint8: valid pixels more than ``above`` over the plane and not the occluded rim of a depth jump.

    None without the kernels.
    """
    return _plane_map("e3g_above_plane", depth, ray_x, ray_y, normal, offset, above, jump)


def standing_labels(labels: np.ndarray, depth: np.ndarray, count: int, pixel_scale: float, min_area: float,
                    border: int) -> np.ndarray | None:  # fmt: skip
    """(h, w) uint8: pixels of the labels whose area reaches ``min_area`` and that keep off the border.

    None without the kernels.

    Args:
        labels: (h, w) int32 connected-component labels in [0, count), 0 = none.
        depth: (h, w) float32 depth (m).
        count: the number of labels.
        pixel_scale: fx · fy (float32): a pixel covers z² / pixel_scale m².
        min_area: the least area of a standing thing (m²).
        border: a label with a pixel within this many pixels of the edge does not stand.
    """
    lib = _library()
    if lib is None:
        return None
    ids = _shaped(labels, labels.shape, "labels", np.int32)
    image = _shaped(depth, ids.shape, "depth", np.float32)
    out = np.empty(ids.shape, dtype=np.uint8)
    status = lib.e3g_standing_labels(_address(ids), _address(image), *ids.shape, count, pixel_scale, min_area,
                                     border, _address(out))  # fmt: skip
    _check(status, "e3g_standing_labels")
    return out


def region_moments(labels: np.ndarray, label: int, depth: np.ndarray, ray_x: np.ndarray, ray_y: np.ndarray,
                   n_region: int, n_sample: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:  # fmt: skip
    """(uint8 mask of ``label``, mean, 3×3 scatter matrix) of ``n_sample`` of its points; None without kernels.

    Args:
        labels: (h, w) int32 connected-component labels.
        label: the region's label; it must cover ``n_region`` pixels.
        depth, ray_x, ray_y: the work map (point = depth · ray, float64).
        n_region: the region's pixel count.
        n_sample: how many of its pixels, evenly spread in raster order, the moments are taken over.
    """
    lib = _library()
    if lib is None:
        return None
    ids = _shaped(labels, labels.shape, "labels", np.int32)
    image, rx, ry = _work_map(depth, ray_x, ray_y)
    if image.shape != ids.shape:
        raise ValueError(f"labels {ids.shape} and depth {image.shape} differ in shape")
    region = np.empty(ids.shape, dtype=np.uint8)
    origin, scatter = np.empty(3), np.empty((3, 3))
    status = lib.e3g_region_moments(
        _address(ids), *ids.shape, label, _address(image), _address(rx), _address(ry), n_region, n_sample,
        _address(region), _address(origin), _address(scatter),
    )  # fmt: skip
    _check(status, "e3g_region_moments")
    return region, origin, scatter


def propose_regions(
    heat: np.ndarray,
    surface: np.ndarray,
    z: np.ndarray,
    width: np.ndarray,
    theta_logits: np.ndarray,
    theta_tanh: np.ndarray,
    intrinsics: np.ndarray,
    stride: int,
    image_size: tuple[int, int],
    threshold: float,
    k: int,
    n: int,
) -> dict[str, np.ndarray] | None:
    """The regions of ``propose_region_centers`` from its elementwise maps, or None without the kernels.

    Args:
        heat, surface, z, width: (B, hh, ww) float32: location probability, nearest valid depth per cell (0 =
            none), grasp-point depth and width fraction.
        theta_logits, theta_tanh: (B, T, hh, ww) float32: θ-bin logits and the tanh of their offsets.
        intrinsics: (B, 4) float32 fx, fy, cx, cy at the input's resolution.
        stride: the cells' size in input pixels.
        image_size: the input's (H, W).
        threshold: the candidate threshold on ``heat``.
        k: centres per frame.
        n: θ candidates per centre (regions per centre).

    Returns:
        ``uv`` (B, n·K, 2), ``z``, ``heat``, ``width``, ``theta`` (B, n·K) float32 and ``valid`` (B, n·K) bool.
    """
    lib = _library()
    if lib is None or heat.ndim != 3:
        return None
    b, hh, ww = heat.shape
    maps = [_shaped(a, (b, hh, ww), name, np.float32) for a, name in ((heat, "heat"), (surface, "surface"),
                                                                        (z, "z"), (width, "width"))]  # fmt: skip
    bins = theta_logits.shape[1] if theta_logits.ndim == 4 else 0
    angles = [_shaped(a, (b, bins, hh, ww), name, np.float32)
              for a, name in ((theta_logits, "theta_logits"), (theta_tanh, "theta_tanh"))]  # fmt: skip
    k_matrix = _shaped(intrinsics, (b, 4), "intrinsics", np.float32)
    regions = n * k
    out = {name: np.empty((b, regions), dtype=np.float32) for name in ("z", "heat", "width", "theta")}
    uv = np.empty((b, regions, 2), dtype=np.float32)
    valid = np.empty((b, regions), dtype=np.uint8)
    status = lib.e3g_propose_regions(
        *(_address(a) for a in (*maps, *angles, k_matrix)), b, hh, ww, bins, stride, *image_size, threshold, k, n,
        _address(uv), *(_address(out[name]) for name in ("z", "heat", "width", "theta")), _address(valid),
    )  # fmt: skip
    _check(status, "e3g_propose_regions")
    return {"uv": uv, **out, "valid": valid.view(np.bool_)}


def grasp_nms_keep(translations: np.ndarray, rotations: np.ndarray, distance: float, cos_angle: float
                   ) -> np.ndarray | None:  # fmt: skip
    """(N,) bool: greedy NMS of grasps given best first (``model.postprocess.grasp_nms``); None without kernels.

    Args:
        translations: (N, 3) float64; rotations: (N, 3, 3) float64, in rank order.
        distance: translation threshold (m); cos_angle: the cosine of the rotation threshold.
    """
    lib = _library()
    if lib is None:
        return None
    t = _shaped(translations, (len(translations), 3), "translations")
    r = _shaped(rotations, (len(t), 3, 3), "rotations")
    keep = np.empty(len(t), dtype=np.uint8)
    _check(lib.e3g_grasp_nms(_address(t), _address(r), len(t), distance, cos_angle, _address(keep)), "e3g_grasp_nms")
    return keep.view(np.bool_)


def inside_convex(points: np.ndarray, hull: np.ndarray, orientation: float, margin: float) -> np.ndarray | None:
    """(N,) bool: 2-D points inside a convex polygon or within ``margin`` of it; None without the kernels.

    ``model.workspace._inside_convex``'s per-point loop.

    Args:
        points: (N, 2) float64; hull: (K, 2) float64 vertices in order.
        orientation: the sign (±1) of the hull's signed area; margin: the distance allowed outside (m).
    """
    lib = _library()
    if lib is None:
        return None
    p = _shaped(points, (len(points), 2), "points")
    v = _shaped(hull, (len(hull), 2), "hull")
    out = np.empty(len(p), dtype=np.uint8)
    status = lib.e3g_inside_convex(_address(p), len(p), _address(v), len(v), orientation, margin, _address(out))
    _check(status, "e3g_inside_convex")
    return out.view(np.bool_)


def workspace_keep(
    translations: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    things: np.ndarray,
    plane: tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray],
    above: float,
    orientation: float,
    margin: float,
) -> np.ndarray | None:
    """(N,) bool: ``model.workspace.AutoWorkspace.keep`` of grasp centres; None without the kernels.

    Args:
        translations: (N, 3) float64 grasp centres (camera frame).
        intrinsics: fx, fy, cx, cy of ``things``, the (h, w) bool map of things standing on the surface.
        plane: normal (3,), offset, origin (3,), basis (2, 3) and hull (K, 2) of the support surface.
        above: the least height above the plane; orientation: the sign (±1) of the hull's signed area;
        margin: how far outside the hull a foot point may lie (m).
    """
    lib = _library()
    if lib is None:
        return None
    t = _shaped(translations, (len(translations), 3), "translations")
    k = np.array(intrinsics, dtype=np.float64)
    if things.ndim != 2 or k.shape != (4,):
        raise ValueError(f"things must be (h, w) and intrinsics 4 numbers, got {things.shape} and {k.shape}")
    mask = np.ascontiguousarray(things, dtype=np.bool_).view(np.uint8)
    normal, offset, origin, basis, hull = plane
    n3, o3 = _shaped(normal, (3,), "normal"), _shaped(origin, (3,), "origin")
    b = _shaped(basis, (2, 3), "basis")
    v = _shaped(hull, (len(hull), 2), "hull")
    keep = np.empty(len(t), dtype=np.uint8)
    status = lib.e3g_workspace_keep(
        _address(t), len(t), _address(k), _address(mask), *mask.shape, _address(n3), float(offset), above,
        _address(o3), _address(b), _address(v), len(v), orientation, margin, _address(keep),
    )  # fmt: skip
    _check(status, "e3g_workspace_keep")
    return keep.view(np.bool_)
