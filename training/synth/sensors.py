"""Depth sensors of the field: intrinsics at native resolution and a depth-artefact model per family.

Real frames come from several sensor families whose depth fails in different ways
(../shared/research/sim-to-real.md):

* **active stereo** (RealSense D4xx): noise that grows about with z², holes in the shadow that a near
  surface casts for the second imager, fattened foreground edges, missing blobs on dark or shiny parts;
* **structured light** (Primesense / Kinect v1, PhoXi): holes where the projector is occluded (a wide
  shadow band beside every near edge), holes on grazing surfaces, and disparity quantisation (depth steps
  that grow with z²); PhoXi-like frames have about 30 % invalid pixels but little noise;
* **time of flight** (Azure Kinect, Kinect v2): flying pixels that interpolate between the foreground and
  the background at depth discontinuities, low and nearly constant noise.

Some pipelines hand the detector hole-filled depth (the gqcnn frames are), so a share of frames is
in-painted after the artefacts. Every parameter is drawn per frame from a range, so no single sensor
setting is learned. The numbers are physically motivated orders of magnitude, not fits to any frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from model.types import CameraIntrinsics

FAMILIES = ("active_stereo", "structured_light", "time_of_flight")


@dataclass(frozen=True)
class SensorProfile:
    """A camera model: native size and pinhole intrinsics, and its depth family.

    Attributes:
        name: a short id (recorded per view in ``e3grasp_scene.json``).
        family: one of :data:`FAMILIES`.
        size: native (width, height).
        focal: native (fx, fy) in pixels; the principal point is drawn near the image centre.
        baseline_m: emitter-to-imager (or imager-to-imager) baseline, for shadows.
    """

    name: str
    family: str
    size: tuple[int, int]
    focal: tuple[float, float]
    baseline_m: float

    def intrinsics(self, width: int, rng: np.random.Generator | None = None) -> tuple[CameraIntrinsics, int]:
        """Intrinsics at ``width`` (height keeps the native aspect, even) and that height.

        The principal point is jittered by up to 2 % of the size when ``rng`` is given (real units
        are never centred exactly).
        """
        nw, nh = self.size
        s = width / nw
        height = max(8, int(round(nh * s / 2)) * 2)
        jx, jy = rng.uniform(-0.02, 0.02, 2) if rng is not None else (0.0, 0.0)
        cx = (nw / 2 + jx * nw + 0.5) * s - 0.5
        cy = (nh / 2 + jy * nh + 0.5) * (height / nh) - 0.5
        return CameraIntrinsics(self.focal[0] * s, self.focal[1] * (height / nh), cx, cy), height


# Nominal values of common units (datasheets / published calibrations, rounded).
SENSORS: tuple[SensorProfile, ...] = (
    SensorProfile("realsense_d435_720p", "active_stereo", (1280, 720), (927.2, 927.4), 0.050),
    SensorProfile("realsense_d435_480p", "active_stereo", (640, 480), (616.4, 616.2), 0.050),
    SensorProfile("realsense_d415", "active_stereo", (1280, 720), (1380.0, 1380.0), 0.055),
    SensorProfile("primesense_carmine", "structured_light", (640, 480), (525.0, 525.0), 0.075),
    SensorProfile("phoxi_m", "structured_light", (1032, 772), (1105.0, 1105.0), 0.200),
    SensorProfile("azure_kinect_720p", "time_of_flight", (1280, 720), (605.0, 605.0), 0.0),
    SensorProfile("kinect_v2", "time_of_flight", (1280, 720), (631.5, 631.2), 0.0),
)


def sensor_by_name(name: str) -> SensorProfile:
    """The profile called ``name``; ``ValueError`` lists the known names."""
    for sensor in SENSORS:
        if sensor.name == name:
            return sensor
    raise ValueError(f"unknown sensor {name!r}; known: {[s.name for s in SENSORS]}")


# ---------------------------------------------------------------------------------------------- artefacts


def emitter_shadow(depth_m: np.ndarray, fx: float, baseline_m: float, side: int = 1) -> np.ndarray:
    """(H, W) bool: pixels the emitter (projector or second imager) cannot see, for a horizontal baseline.

    An emitter displaced by ``side · baseline`` along the image x axis sees a pixel u of depth z at
    u − side · fx · b / z. Scanning a row away from the emitter, a pixel is shadowed when a nearer one
    further along the row lands at or before it in the emitter's image (its ray is blocked).
    """
    h, w = depth_m.shape
    valid = depth_m > 0
    u = np.arange(w, dtype=np.float64)[None, :]
    with np.errstate(divide="ignore"):
        up = u - side * fx * baseline_m / np.where(valid, depth_m, np.inf)
    if side < 0:
        up = -up[:, ::-1]
    up = np.where(valid if side > 0 else valid[:, ::-1], up, np.inf)
    suffix = np.minimum.accumulate(up[:, ::-1], axis=1)[:, ::-1]
    after = np.full_like(suffix, np.inf)
    after[:, :-1] = suffix[:, 1:]
    shadow = up > after + 0.5
    return shadow if side > 0 else shadow[:, ::-1]


def grazing_mask(depth_m: np.ndarray, intrinsics: CameraIntrinsics, max_angle_deg: float) -> np.ndarray:
    """(H, W) bool: surfaces seen at more than ``max_angle_deg`` from their normal (no return there)."""
    h, w = depth_m.shape
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (uu - intrinsics.cx) / intrinsics.fx * depth_m
    y = (vv - intrinsics.cy) / intrinsics.fy * depth_m
    pts = np.stack([x, y, depth_m], axis=-1)
    du = np.gradient(pts, axis=1)
    dv = np.gradient(pts, axis=0)
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1)
    ray = pts / np.maximum(np.linalg.norm(pts, axis=-1, keepdims=True), 1e-9)
    cos = np.abs((n * ray).sum(-1)) / np.maximum(norm, 1e-12)
    return (depth_m > 0) & (cos < np.cos(np.deg2rad(max_angle_deg)))


def depth_edges(depth_m: np.ndarray, jump_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(near side, far side) bool masks of depth discontinuities larger than ``jump_m`` (4-neighbours)."""
    near = np.zeros(depth_m.shape, bool)
    far = np.zeros(depth_m.shape, bool)
    for axis in (0, 1):
        a = np.swapaxes(depth_m, 0, axis)
        d = a[1:] - a[:-1]  # > 0: the next pixel is farther
        jump = (np.abs(d) > jump_m) & (a[1:] > 0) & (a[:-1] > 0)
        n = np.swapaxes(near, 0, axis)
        f = np.swapaxes(far, 0, axis)
        n[:-1] |= jump & (d > 0)
        f[1:] |= jump & (d > 0)
        n[1:] |= jump & (d < 0)
        f[:-1] |= jump & (d < 0)
    return near, far


def _blobs(shape: tuple[int, int], rng: np.random.Generator, count: int, max_radius: float) -> np.ndarray:
    h, w = shape
    mask = np.zeros(shape, np.uint8)
    for _ in range(count):
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (max(1, int(rng.uniform(1, max_radius * w))), max(1, int(rng.uniform(1, max_radius * w))))
        cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return mask.astype(bool)


def _correlated_noise(shape: tuple[int, int], rng: np.random.Generator, scale_px: float) -> np.ndarray:
    """Unit-variance noise with a correlation length of about ``scale_px`` (stereo matching windows)."""
    h, w = shape
    small = rng.standard_normal((max(2, int(h / scale_px)), max(2, int(w / scale_px)))).astype(np.float32)
    field = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return field / max(float(field.std()), 1e-6)


def active_stereo(
    depth_m: np.ndarray, intrinsics: CameraIntrinsics, baseline_m: float, rng: np.random.Generator
) -> np.ndarray:
    """RealSense-like: σ ∝ z², imager shadows, fattened foreground, dark-surface blobs."""
    z = depth_m.copy()
    valid = z > 0
    a = rng.uniform(0.001, 0.005)  # σ at 1 m (m); D435 datasheet-ish < 2 % at 2 m
    noise = 0.6 * rng.standard_normal(z.shape) + 0.8 * _correlated_noise(z.shape, rng, rng.uniform(3, 8))
    z = np.where(valid, z + a * z**2 * noise, 0.0)
    near, far = depth_edges(depth_m, 0.01)
    fatten = cv2.dilate(near.astype(np.uint8), np.ones((1, 3), np.uint8)).astype(bool) & far
    fg = cv2.dilate(np.where(near, depth_m, 0).astype(np.float32), np.ones((3, 3), np.uint8))
    z = np.where(fatten & (fg > 0), fg, z)
    holes = emitter_shadow(depth_m, intrinsics.fx, baseline_m, side=1 if rng.random() < 0.8 else -1)
    holes |= far & (rng.random(z.shape) < 0.5)
    holes |= _blobs(z.shape, rng, int(rng.integers(0, 6)), 0.04)
    holes |= rng.random(z.shape) < rng.uniform(0.0, 0.02)
    return np.where(valid & ~holes, z, 0.0)


def structured_light(
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    baseline_m: float,
    rng: np.random.Generator,
    native_fx: float | None = None,
) -> np.ndarray:
    """Primesense / PhoXi-like: projector shadows, grazing-angle holes, disparity noise and quantisation.

    The sensor matches in disparity at its native resolution (``native_fx``): the measured disparity
    f·b/z gets matching noise and is rounded to the sensor's sub-pixel step, so depth takes discrete
    values whose spacing grows with z² (Kinect v1: ~1/8 px of a 75 mm baseline at f ≈ 580 px).
    """
    valid = depth_m > 0
    subpixel = rng.uniform(0.05, 0.2)
    k = (native_fx or intrinsics.fx) * baseline_m / subpixel  # depth = k / (disparity in sub-pixel steps)
    disparity = k / np.where(valid, depth_m, 1.0) + rng.uniform(0.1, 0.5) * rng.standard_normal(depth_m.shape)
    z = np.where(valid, k / np.maximum(np.round(disparity), 1.0), 0.0)
    holes = emitter_shadow(depth_m, intrinsics.fx, baseline_m, side=1 if rng.random() < 0.8 else -1)
    holes |= grazing_mask(depth_m, intrinsics, rng.uniform(65, 80))
    _, far = depth_edges(depth_m, 0.01)
    holes |= cv2.dilate(far.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & (rng.random(z.shape) < 0.6)
    holes |= _blobs(z.shape, rng, int(rng.integers(0, 10)), 0.05)
    return np.where(valid & ~holes, z, 0.0)


def time_of_flight(depth_m: np.ndarray, intrinsics: CameraIntrinsics, rng: np.random.Generator) -> np.ndarray:
    """Azure Kinect-like: flying pixels between foreground and background, low constant noise."""
    del intrinsics  # ToF artefacts here do not depend on the projection
    valid = depth_m > 0
    z = np.where(valid, depth_m + rng.uniform(0.0005, 0.002) * rng.standard_normal(depth_m.shape), 0.0)
    near, far = depth_edges(depth_m, 0.02)
    edge = cv2.dilate((near | far).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & valid
    lo = -cv2.dilate(-np.where(valid, depth_m, 1e3).astype(np.float32), np.ones((5, 5), np.uint8))
    hi = cv2.dilate(depth_m.astype(np.float32), np.ones((5, 5), np.uint8))
    mix = rng.random(depth_m.shape)
    flying = edge & (rng.random(depth_m.shape) < rng.uniform(0.3, 0.9))
    z = np.where(flying, lo + mix * (hi - lo), z)
    # Multipath and dark surfaces: a few blobs get a few mm of bias or no return.
    bias = _blobs(depth_m.shape, rng, int(rng.integers(0, 4)), 0.06)
    z = np.where(bias, z + rng.uniform(0.002, 0.01), z)
    holes = _blobs(depth_m.shape, rng, int(rng.integers(0, 4)), 0.03) | (rng.random(z.shape) < rng.uniform(0, 0.01))
    return np.where(valid & ~holes, z, 0.0)


def fill_holes(depth_m: np.ndarray) -> np.ndarray:
    """In-paint invalid pixels from their neighbours (what hole-filled pipelines hand on)."""
    valid = depth_m > 0
    if valid.all() or not valid.any():
        return depth_m
    scale = float(depth_m[valid].max()) / 60000.0
    d16 = np.round(depth_m / scale).astype(np.uint16)
    filled = cv2.inpaint(d16, (~valid).astype(np.uint8), 3, cv2.INPAINT_NS).astype(np.float64) * scale
    return np.where(valid, depth_m, filled)


def apply_sensor(
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    sensor: SensorProfile,
    rng: np.random.Generator,
    fill_probability: float = 0.15,
) -> np.ndarray:
    """The sensor's depth artefacts on an exact rendered depth (H, W) metres, 0 = nothing hit."""
    depth_m = np.asarray(depth_m, dtype=np.float64)
    if sensor.family == "active_stereo":
        out = active_stereo(depth_m, intrinsics, sensor.baseline_m, rng)
    elif sensor.family == "structured_light":
        out = structured_light(depth_m, intrinsics, sensor.baseline_m, rng, native_fx=sensor.focal[0])
    elif sensor.family == "time_of_flight":
        out = time_of_flight(depth_m, intrinsics, rng)
    else:
        raise ValueError(f"unknown sensor family {sensor.family!r}; known: {FAMILIES}")
    out = np.clip(out, 0.0, None)
    if rng.random() < fill_probability:
        out = np.where(depth_m > 0, fill_holes(out), 0.0)
    return out
