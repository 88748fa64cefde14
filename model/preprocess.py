"""Frame validation and pre-processing: RGB-D + intrinsics → the 6-channel network input.

Channels (E3GNet's geometry-aware input): RGB / 255, normalised depth, and the ray grid
((u − cx)/fx, (v − cy)/fy). Depth is normalised robustly per frame: (z − median valid z) / scale,
clipped, 0 where invalid, so the network sees shape rather than distance; the metric depth travels
beside the tensor for the region sampler and decoding.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch

from model import native
from model.config import InputConfig
from model.geometry import ray_grid
from model.postprocess import check_source_mask_shapes
from model.types import (
    MAX_DEPTH_SCALE,
    MIN_DEPTH_SCALE,
    CameraIntrinsics,
    CheckedFrame,
    DetectOptions,
    FrameRequest,
    InputError,
)

# From this integer scale on the compiled area downsampling beats OpenCV's (1280x720 RGB: 4x 0.59 vs 0.97 ms,
# 8x 0.56 vs 1.31 ms); at 2x OpenCV has a SIMD path far faster than ours (0.13 vs 1.18 ms), at 3x ours is
# slower too (1920x1080: 3.9 vs 2.6 ms).
NATIVE_AREA_MIN_FACTOR = 4

MAX_IMAGE_SIDE = 4096
MIN_IMAGE_SIDE = 16
DEPTH_DTYPES = (np.uint16, np.uint32, np.int32, np.float32, np.float64)


@dataclass
class PreparedFrame:
    """One frame resized to the network input.

    Attributes:
        rgb: (h, w, 3) uint8 at network size.
        depth_m: (h, w) float32 metres at network size, 0 = invalid.
        intrinsics: intrinsics at network size.
        source_intrinsics: intrinsics of the original frame.
        source_size: (H, W) of the original frame.
        scale: (sx, sy) network size / original size.
        warnings: notes for the response.
        cloud_depth_m: metric depth of the caller's frame, every ``s``-th pixel (about 320 px wide),
            for the collision check: its density must not depend on the network input size.
        cloud_intrinsics: intrinsics of ``cloud_depth_m``.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: CameraIntrinsics
    source_intrinsics: CameraIntrinsics
    source_size: tuple[int, int]
    scale: tuple[float, float]
    warnings: list[str] = field(default_factory=list)
    cloud_depth_m: np.ndarray | None = None
    cloud_intrinsics: CameraIntrinsics | None = None


def validate_frame(frame: FrameRequest) -> CheckedFrame:
    """Check a frame cheaply (numpy only): the one validation of a request's arrays, intrinsics and options.

    Returns:
        the :class:`CheckedFrame` pre-processing trusts (depth squeezed to (H, W), intrinsics parsed).

    Raises:
        InputError: naming the field at fault (``rgb``, ``depth``, ``intrinsics.fx``, ``depth_scale``,
            ``options``, ``options.workspace_mask`` ...).
    """
    rgb, depth = frame.rgb, frame.depth
    if not isinstance(rgb, np.ndarray):
        raise InputError("rgb", f"must be a numpy array, got {type(rgb).__name__}")
    if not isinstance(depth, np.ndarray):
        raise InputError("depth", f"must be a numpy array, got {type(depth).__name__}")
    if rgb.size == 0:
        raise InputError("rgb", "is empty")
    if depth.size == 0:
        raise InputError("depth", "is empty")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError("rgb", f"must have shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise InputError("rgb", f"must be uint8, got {rgb.dtype}")
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.ndim != 2:
        raise InputError("depth", f"must have shape (H, W), got {depth.shape}")
    if depth.dtype not in DEPTH_DTYPES:
        raise InputError("depth", f"dtype must be one of uint16, uint32, int32, float32, float64; got {depth.dtype}")
    if rgb.shape[:2] != depth.shape:
        raise InputError("depth", f"size {depth.shape[1]}x{depth.shape[0]} != rgb size {rgb.shape[1]}x{rgb.shape[0]}")
    h, w = depth.shape
    if min(h, w) < MIN_IMAGE_SIDE or max(h, w) > MAX_IMAGE_SIDE:
        raise InputError("rgb", f"image sides must be in [{MIN_IMAGE_SIDE}, {MAX_IMAGE_SIDE}], got {w}x{h}")
    intrinsics = CameraIntrinsics.from_any(frame.intrinsics)
    try:
        scale = float(frame.depth_scale)
    except (TypeError, ValueError):
        raise InputError("depth_scale", f"must be a number, got {frame.depth_scale!r}") from None
    if not math.isfinite(scale) or not MIN_DEPTH_SCALE <= scale <= MAX_DEPTH_SCALE:
        raise InputError(
            "depth_scale", f"must be in [{MIN_DEPTH_SCALE}, {MAX_DEPTH_SCALE}] metres per unit, got {scale}"
        )
    if not isinstance(frame.options, DetectOptions):
        raise InputError("options", f"must be DetectOptions, got {type(frame.options).__name__}")
    check_source_mask_shapes(frame.options, depth.shape[:2])
    return CheckedFrame(rgb, depth, intrinsics, scale, frame.options)


def prepare_frame(frame: CheckedFrame | FrameRequest, config: InputConfig) -> PreparedFrame:
    """Resize one frame to the network input size (intrinsics scaled with it).

    A :class:`CheckedFrame` is trusted as it is; a ``FrameRequest`` (training, benchmarks) is validated
    first.
    """
    checked = frame if isinstance(frame, CheckedFrame) else validate_frame(frame)
    rgb, depth, intrinsics, depth_scale = checked.rgb, checked.depth, checked.intrinsics, checked.depth_scale
    h, w = depth.shape
    sx, sy = config.width / w, config.height / h
    step: int | None = 1  # depth_n is depth[::step, ::step] (None: resampled by OpenCV)
    if (w, h) != (config.width, config.height):
        interp = cv2.INTER_AREA if sx < 1 and sy < 1 else cv2.INTER_LINEAR
        factor = w // config.width
        rgb_n = None
        exact = factor * config.width == w and factor * config.height == h
        if interp == cv2.INTER_AREA and exact and factor >= NATIVE_AREA_MIN_FACTOR:
            rgb_n = native.area_downsample(rgb, factor)  # OpenCV's bytes for an integer scale, faster
        if rgb_n is None:
            rgb_n = cv2.resize(rgb, (config.width, config.height), interpolation=interp)
        # Nearest keeps invalid zeros from being averaged into fake surfaces; resizing the raw depth
        # first makes every later pass run on network-size arrays.
        if exact and factor > 1:
            # OpenCV's INTER_NEAREST takes source pixel floor(i · factor) for an integer downscale: a strided
            # view (0.13 -> 0.01 ms at 1280x720 -> 320x180; the test compares them).
            depth_n, step = depth[::factor, ::factor], factor
        else:
            raw = depth if depth.dtype != np.uint32 else depth.astype(np.float64)
            depth_n = cv2.resize(raw, (config.width, config.height), interpolation=cv2.INTER_NEAREST)
            step = None
    else:
        rgb_n, depth_n = rgb, depth
    depth_m, n_nonzero, n_valid = _metric_depth(depth_n, depth_scale, config)
    warnings: list[str] = []
    if n_valid == 0:
        if n_nonzero:
            metres = depth_n.astype(np.float32) * np.float32(depth_scale)
            med = float(np.median(metres[np.isfinite(metres) & (metres > 0)]))
            raise InputError(
                "depth",
                f"no pixels within [{config.min_depth}, {config.max_depth}] m (median {med:.4g} m): check depth_scale",
            )
        raise InputError("depth", "no valid depth pixels (all zero or NaN)")
    fraction = n_valid / depth_m.size
    if fraction < 0.05:
        warnings.append(f"only {fraction:.1%} of depth pixels are valid")
    if n_nonzero and (n_nonzero - n_valid) > 0.5 * n_nonzero:
        warnings.append("over half of the non-zero depth pixels are outside the working range: check depth_scale")
    # Collision cloud from the caller's depth: ~320 px wide whatever the network size (3 mm spacing at
    # 0.5 m for a D435), so thin parts are not missed when the network runs at low resolution.
    stride = max(1, w // 320)
    if step == stride:  # the same pixels, scaled and range-checked alike: the same array (a 320x180 network)
        cloud = depth_m
    else:
        cloud = _metric_depth(depth[::stride, ::stride], depth_scale, config)[0]
    cloud_k = CameraIntrinsics(
        intrinsics.fx / stride, intrinsics.fy / stride, intrinsics.cx / stride, intrinsics.cy / stride
    )
    return PreparedFrame(
        rgb=np.ascontiguousarray(rgb_n),
        depth_m=np.ascontiguousarray(depth_m, dtype=np.float32),
        intrinsics=intrinsics.scaled(sx, sy),
        source_intrinsics=intrinsics,
        source_size=(h, w),
        scale=(sx, sy),
        warnings=warnings,
        cloud_depth_m=cloud,
        cloud_intrinsics=cloud_k,
    )


def _metric_depth(raw: np.ndarray, depth_scale: float, config: InputConfig) -> tuple[np.ndarray, int, int]:
    """(float32 metres, pixels > 0, pixels in range) of a raw depth view: ``raw · scale``, 0 where not finite
    or outside the working range. One compiled pass where this install has it (the same values), else numpy.
    """
    compiled = native.metric_depth(raw, depth_scale, config.min_depth, config.max_depth)
    if compiled is not None:
        return compiled
    depth_m = raw.astype(np.float32) * np.float32(depth_scale)
    depth_m[~np.isfinite(depth_m)] = 0.0
    n_nonzero = int(np.count_nonzero(depth_m > 0))
    valid = (depth_m >= np.float32(config.min_depth)) & (depth_m <= np.float32(config.max_depth))
    depth_m[~valid] = 0.0
    return depth_m, n_nonzero, int(np.count_nonzero(valid))


def valid_depth_median(depth_m: torch.Tensor) -> torch.Tensor:
    """(B, ...) metres → (B,) median of each frame's valid (> 0) depths, 0 for a frame without any.

    The lower median, as ``torch.median``: the ((n − 1) // 2)-th smallest value. On the CPU it is picked
    by the compiled radix selection of :mod:`model.native` or else ``np.partition`` on a zero-copy view (the
    same element, cheaper than torch's boolean indexing and sort); elsewhere by ``torch.median``.
    """
    medians = []
    for f in depth_m.flatten(1):
        if f.device.type == "cpu" and not f.requires_grad:
            values = f.numpy()
            compiled = native.positive_median(values)  # the same element, by radix selection
            if compiled is not None:
                medians.append(f.new_tensor(compiled[0]))
                continue
            positive = values[values > 0]
            if len(positive) == 0:
                medians.append(f.new_tensor(0.0))
            else:
                middle = (len(positive) - 1) // 2
                medians.append(f.new_tensor(np.partition(positive, middle)[middle]))
        else:
            medians.append(f[f > 0].median() if bool((f > 0).any()) else f.new_tensor(0.0))
    return torch.stack(medians)


def normalise_depth(depth_m: torch.Tensor, config: InputConfig) -> torch.Tensor:
    """(B, 1, H, W) metres → robustly centred depth channel, 0 where invalid."""
    valid = depth_m > 0
    med = valid_depth_median(depth_m).view(-1, 1, 1, 1)
    out = ((depth_m - med) / config.depth_norm_scale).clamp(-config.depth_clip, config.depth_clip)
    return torch.where(valid, out, torch.zeros_like(out))


def build_input(
    rgb: torch.Tensor, depth_m: torch.Tensor, intrinsics: torch.Tensor, config: InputConfig
) -> torch.Tensor:
    """Assemble the 6-channel input.

    Args:
        rgb: (B, 3, H, W) float in [0, 1], or uint8 (``collate(..., rgb_bytes=True)``: divided by 255 here).
        depth_m: (B, 1, H, W) metres, 0 = invalid.
        intrinsics: (B, 4) fx, fy, cx, cy at this resolution.

    Returns:
        (B, 6, H, W) float tensor.
    """
    fast = _native_input(rgb, depth_m, intrinsics, config)
    if fast is not None:
        return fast
    if rgb.dtype == torch.uint8:
        rgb = rgb.float().div_(255.0)
    h, w = rgb.shape[-2:]
    rays = ray_grid(h, w, intrinsics[:, 0], intrinsics[:, 1], intrinsics[:, 2], intrinsics[:, 3])
    return torch.cat([rgb, normalise_depth(depth_m, config), rays.to(rgb.dtype)], dim=1)


def _native_input(
    rgb: torch.Tensor, depth_m: torch.Tensor, intrinsics: torch.Tensor, config: InputConfig
) -> torch.Tensor | None:
    """:func:`build_input` in one compiled pass (the same float32 values, 0.9 -> 0.3 ms at 320×180), or None.

    Only for what it stands for exactly: CPU float32 tensors that need no gradient, with RGB (float32 or
    uint8) in channels-last memory (as :func:`collate` makes it) or contiguous.
    """
    tensors = (depth_m, intrinsics)
    if not all(t.device.type == "cpu" and t.dtype == torch.float32 and not t.requires_grad for t in tensors):
        return None
    if rgb.device.type != "cpu" or rgb.dtype not in (torch.float32, torch.uint8) or rgb.requires_grad:
        return None
    if rgb.dim() != 4 or rgb.shape[1] != 3 or depth_m.dim() != 4 or depth_m.shape[1] != 1:
        return None
    if torch.jit.is_tracing() or not native.available():
        return None
    channels_last = rgb.permute(0, 2, 3, 1).is_contiguous()
    if not channels_last and not rgb.is_contiguous():
        return None
    colour = (rgb.permute(0, 2, 3, 1) if channels_last else rgb).numpy()
    out = native.network_input(
        colour,
        channels_last,
        depth_m[:, 0].contiguous().numpy(),
        valid_depth_median(depth_m).numpy(),
        intrinsics.contiguous().numpy(),
        config.depth_norm_scale,
        config.depth_clip,
    )
    return None if out is None else torch.from_numpy(out)


def collate(
    frames: Sequence[PreparedFrame], device: torch.device | str = "cpu", rgb_bytes: bool = False
) -> dict[str, torch.Tensor]:
    """Stack prepared frames into tensors: rgb (B,3,H,W) in [0,1], depth (B,1,H,W), intrinsics (B,4).

    With ``rgb_bytes`` the RGB stays uint8 (channels-last memory), which :func:`build_input` divides by 255
    itself: one pass over the pixels instead of two (the detector's inference path).
    """
    rgb = torch.from_numpy(np.stack([f.rgb for f in frames])).permute(0, 3, 1, 2)
    if not rgb_bytes:
        rgb = rgb.float().div_(255.0)
    depth = torch.from_numpy(np.stack([f.depth_m for f in frames]))[:, None]
    k = torch.tensor(
        [[f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy] for f in frames], dtype=torch.float32
    )
    return {"rgb": rgb.to(device), "depth": depth.to(device), "intrinsics": k.to(device)}
