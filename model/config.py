"""Every number of the E3GNet model in one frozen dataclass tree, with a JSON round trip.

Defaults follow the E3GNet paper where it gives numbers and HGGD (THU-VCLab/HGGD) where it does not;
the reasons are recorded in model/weights/MODEL_CARD.md.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

# The most region centres a frame may ask for at inference (the proposal picks them among the heatmap's cells).
MAX_INFERENCE_REGIONS = 1024

# MobileOne stage widths (stem, stage1..4) and train-time branch counts (Vasu et al., 2023, Table 8).
MOBILEONE_VARIANTS: dict[str, dict[str, Any]] = {
    "s0": {"widths": (48, 48, 128, 256, 1024), "num_branches": 4},
    "s1": {"widths": (64, 96, 192, 512, 1280), "num_branches": 1},
    # A narrow variant for fast tests and very small edge boards (not from the paper).
    "tiny": {"widths": (16, 16, 32, 64, 128), "num_branches": 1},
}


@dataclass(frozen=True)
class EncoderConfig:
    """Geometry-aware MobileOne encoder.

    Attributes:
        variant: one of ``MOBILEONE_VARIANTS`` (s0, s1, tiny).
        in_channels: RGB (3) + depth (1) + ray grid (2).
        depths: blocks per stage 1..4 (MobileOne: 2, 8, 10, 1).
    """

    variant: str = "s0"
    in_channels: int = 6
    depths: tuple[int, int, int, int] = (2, 8, 10, 1)

    @property
    def widths(self) -> tuple[int, ...]:
        return tuple(MOBILEONE_VARIANTS[self.variant]["widths"])

    @property
    def num_branches(self) -> int:
        return int(MOBILEONE_VARIANTS[self.variant]["num_branches"])


@dataclass(frozen=True)
class HeadConfig:
    """FPN and the global (dense) heads.

    Attributes:
        fpn_channels: width of every FPN level.
        head_stride: stride of the dense heads (8 → 45×80 cells at 640×360).
        num_theta_bins: in-plane angle anchors over [0, π).
    """

    fpn_channels: int = 64
    head_stride: int = 8
    num_theta_bins: int = 6


@dataclass(frozen=True)
class RegionConfig:
    """Region Feature Propagation and the regional rotation head.

    Attributes:
        num_regions: K region centres picked by farthest point sampling.
        grid_size: s, the s×s sampling grid per region.
        region_radius: half-extent (m) of the square region in metric units at the centre's depth.
        scale_jitter: training draws the region scale uniformly in [1 − j, 1 + j].
        candidate_threshold: heatmap probability above which a cell is a candidate centre.
        num_gamma, num_beta: rotation-heatmap anchors over [−90°, 90°).
        gamma_limit_deg: anchors with |γ| above this are masked at inference (HGGD keeps |γ| < 60°).
        hidden: width of the first FC layer.
        inference_regions: region centres picked at inference (training samples ``num_regions``); more
            centres cost little (the regional head is two FC layers) and feed more candidates to NMS.
        theta_candidates: at inference, each centre becomes a region for each of its n best θ bins.
        anchors_per_region: at inference, the best M anchors of each region become grasps.
        max_offset: centre-offset refinement range (m).
        align_corners: ``grid_sample`` convention (False: pixel centres at half-integers).
    """

    num_regions: int = 48
    grid_size: int = 8
    region_radius: float = 0.05
    scale_jitter: float = 0.2
    candidate_threshold: float = 0.1
    num_gamma: int = 9
    num_beta: int = 9
    gamma_limit_deg: float = 60.0
    hidden: int = 256
    max_offset: float = 0.02
    inference_regions: int = 64
    theta_candidates: int = 1
    anchors_per_region: int = 8
    align_corners: bool = False

    @property
    def num_anchors(self) -> int:
        return self.num_gamma * self.num_beta


@dataclass(frozen=True)
class InputConfig:
    """Network input size and depth normalisation.

    Attributes:
        width, height: network input size; frames are resized to it (intrinsics scaled with them).
        depth_norm_scale: (z − median valid z) / scale, then clipped to ±depth_clip.
        max_depth: depths beyond this (m) are treated as invalid.
    """

    width: int = 640
    height: int = 360
    depth_norm_scale: float = 0.25
    depth_clip: float = 3.0
    min_depth: float = 0.1
    max_depth: float = 3.0


@dataclass(frozen=True)
class GripperConfig:
    """The two-finger gripper the model is trained for (GraspNet box gripper, Robotiq-2F-85-like).

    Attributes:
        width_margin: the jaws open this much wider than the predicted contact width (clipped to the
            stroke later): clearance for width errors, so a finger does not land on the object.
    """

    max_width: float = 0.10
    width_margin: float = 0.03
    finger_height: float = 0.02
    grasp_depth: float = 0.02


@dataclass(frozen=True)
class E3GNetConfig:
    """The whole model configuration; saved in the model card and validated on load."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    region: RegionConfig = field(default_factory=RegionConfig)
    input: InputConfig = field(default_factory=InputConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)

    def to_dict(self) -> dict[str, Any]:
        """Nested plain-dict view (tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> E3GNetConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them."""
        parts: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            sub_cls = {
                "encoder": EncoderConfig,
                "head": HeadConfig,
                "region": RegionConfig,
                "input": InputConfig,
                "gripper": GripperConfig,
            }[f.name]
            values = dict(data.get(f.name, {}))
            known = {sf.name for sf in dataclasses.fields(sub_cls)}
            unknown = sorted(set(values) - known)
            if unknown:
                raise ValueError(f"unknown config keys in {f.name!r}: {unknown}")
            for sf in dataclasses.fields(sub_cls):
                if sf.name in values and isinstance(values[sf.name], list):
                    values[sf.name] = tuple(values[sf.name])
            parts[f.name] = sub_cls(**values)
        extra = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
        if extra:
            raise ValueError(f"unknown config sections: {extra}")
        config = cls(**parts)
        if config.encoder.variant not in MOBILEONE_VARIANTS:
            raise ValueError(f"unknown encoder variant {config.encoder.variant!r}")
        return config

    def with_input_size(self, width: int, height: int) -> E3GNetConfig:
        """A copy with another network input size (the weights do not depend on it)."""
        return dataclasses.replace(self, input=dataclasses.replace(self.input, width=width, height=height))

    def with_regions(self, regions: int) -> E3GNetConfig:
        """A copy that picks ``regions`` region centres per frame at inference (the weights do not depend on it:
        fewer is faster and finds fewer grasps; the model card's cost table has both)."""
        if not 1 <= regions <= MAX_INFERENCE_REGIONS:
            raise ValueError(f"regions must be in [1, {MAX_INFERENCE_REGIONS}], got {regions}")
        return dataclasses.replace(self, region=dataclasses.replace(self.region, inference_regions=int(regions)))

    def with_variant(self, variant: str) -> E3GNetConfig:
        """A copy with another encoder variant."""
        if variant not in MOBILEONE_VARIANTS:
            raise ValueError(f"unknown encoder variant {variant!r}; choose from {sorted(MOBILEONE_VARIANTS)}")
        return dataclasses.replace(self, encoder=dataclasses.replace(self.encoder, variant=variant))
