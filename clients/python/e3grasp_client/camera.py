"""Pinhole camera intrinsics: the one parser of fx/fy/cx/cy, a 3×3 K, or a mapping holding either.

The client checks a frame's intrinsics with it before sending, the overlay projects with it, and the
model re-exports it (``model.types.CameraIntrinsics`` is this class), so a request's intrinsics are
read by one function wherever they arrive. Numpy only, like :mod:`e3grasp_client.grasps`.

Example:
    >>> k = CameraIntrinsics.from_any({"K": [[615, 0, 320], [0, 615, 240], [0, 0, 1]]})
    >>> k.scaled(0.5, 0.5).as_dict()
    {'fx': 307.5, 'fy': 307.5, 'cx': 159.75, 'cy': 119.75}
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["CameraIntrinsics", "InputError"]

INTRINSIC_NAMES = ("fx", "fy", "cx", "cy")


class InputError(ValueError):
    """An input value the contract refuses; ``field`` names it (e.g. ``"intrinsics.fx"``).

    The model's validation raises it too (``model.types.InputError`` is this class); the client turns
    it into :class:`e3grasp_client.InvalidRequest` before anything is sent.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def _number(name: str, value: Any) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(name, f"must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise InputError(name, f"must be finite, got {number}")
    return number


def _positive(name: str, value: Any) -> float:
    number = _number(name, value)
    if number <= 0:
        raise InputError(name, f"must be finite and > 0, got {number}")
    return number


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (u = column, v = row, origin top-left; OpenCV convention).

    Attributes:
        fx, fy: focal lengths in pixels, finite and > 0.
        cx, cy: principal point in pixels, finite.

    Raises:
        InputError: a value is not a finite number (focal lengths: not > 0); ``field`` names it.
    """

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "fx", _positive("intrinsics.fx", self.fx))
        object.__setattr__(self, "fy", _positive("intrinsics.fy", self.fy))
        object.__setattr__(self, "cx", _number("intrinsics.cx", self.cx))
        object.__setattr__(self, "cy", _number("intrinsics.cy", self.cy))

    @classmethod
    def from_any(cls, value: Any) -> CameraIntrinsics:
        """Read intrinsics from any form a request may carry them in.

        Args:
            value: a ``CameraIntrinsics``; a mapping with fx, fy, cx, cy (or with ``K`` only); an object
                with fx, fy, cx, cy attributes; or a 3×3 matrix K.

        Raises:
            InputError: missing, not numbers, or not 3×3; ``field`` is ``intrinsics`` or
                ``intrinsics.<name>``.
        """
        if isinstance(value, CameraIntrinsics):
            return value
        if value is None:
            raise InputError("intrinsics", "required (fx, fy, cx, cy in pixels, or a 3x3 matrix K)")
        if isinstance(value, Mapping):
            if "K" in value and "fx" not in value:
                return cls.from_any(value["K"])
            missing = [name for name in INTRINSIC_NAMES if name not in value]
            if missing:
                raise InputError(f"intrinsics.{missing[0]}", "required")
            return cls(value["fx"], value["fy"], value["cx"], value["cy"])
        if all(hasattr(value, name) for name in INTRINSIC_NAMES):
            return cls(*(getattr(value, name) for name in INTRINSIC_NAMES))
        try:
            k = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError("intrinsics", "must be a mapping with fx, fy, cx, cy or a 3x3 matrix") from None
        if k.shape != (3, 3):
            raise InputError("intrinsics", f"matrix must be 3x3, got shape {k.shape}")
        return cls(k[0, 0], k[1, 1], k[0, 2], k[1, 2])

    def scaled(self, sx: float, sy: float) -> CameraIntrinsics:
        """Intrinsics of the image resized by (sx, sy) (pixel-centre convention, as cv2.resize).

        Pixel centres map as u' + 0.5 = sx · (u + 0.5), so cx' = sx · (cx + 0.5) − 0.5.
        """
        return CameraIntrinsics(self.fx * sx, self.fy * sy, sx * (self.cx + 0.5) - 0.5, sy * (self.cy + 0.5) - 0.5)

    def as_matrix(self) -> np.ndarray:
        """The 3×3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def as_dict(self) -> dict[str, float]:
        """``{"fx": …, "fy": …, "cx": …, "cy": …}``, as the REST body and the proto message carry them."""
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}
