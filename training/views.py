"""Training views for ``e3grasp train``: where views come from, one epoch's shard, and view → tensors + targets.

Every per-view random choice comes from ``numpy.random.default_rng((seed, epoch, index))`` and the epoch order
from ``(seed, epoch, 7919)``, so a run is deterministic for a seed whatever the number of workers or ranks.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np
import torch
import torch.distributed as dist
from e3grasp_client.grasps import Grasps
from torch.utils.data import Dataset

from model.config import E3GNetConfig
from model.preprocess import prepare_frame
from model.types import FrameRequest
from training.augment import AugmentConfig, augment_frame
from training.targets import TargetConfig, build_targets


class ViewSource(Protocol):
    """Where training views come from (the synthetic/GraspNet layout, or the toy generator)."""

    def views(self) -> list[tuple[int, int]]:
        """Currently available (scene, view) ids; re-read every epoch so a growing dataset is used."""
        ...

    def load(self, view: tuple[int, int]) -> tuple[FrameRequest, Grasps]:
        """One frame and its ground-truth grasps in the camera frame."""
        ...


class GraspNetSource:
    """Training views of a GraspNet-1Billion-layout directory via ``training.dataset.GraspNetLayout``."""

    def __init__(self, root: str | Path, split: str = "train", max_per_object: int | None = 300) -> None:
        from training.dataset import GraspNetLayout  # the reader is optional for toy runs

        self.layout = GraspNetLayout(root)
        self.split, self.max_per_object = split, max_per_object

    def views(self) -> list[tuple[int, int]]:
        return [(s, v) for s in self.layout.scene_ids(self.split) for v in self.layout.view_ids(s)]

    def load(self, view: tuple[int, int]) -> tuple[FrameRequest, Grasps]:
        sample = self.layout.load_view(*view)
        grasps = self.layout.load_grasps(*view, max_per_object=self.max_per_object)
        frame = FrameRequest(
            rgb=sample.rgb, depth=sample.depth, intrinsics=sample.intrinsics, depth_scale=sample.depth_scale
        )
        return frame, grasps


def open_source(spec: str, config: E3GNetConfig, seed: int, split: str = "train") -> ViewSource:
    """``toy:N`` → N procedural views at the network size; anything else is a dataset directory."""
    if spec.startswith("toy:"):
        from training.toy_data import ToySource

        return ToySource(int(spec[4:]), config.input.width, config.input.height, seed=seed)
    if not Path(spec).is_dir():
        raise ValueError(f"--data: no such directory {spec!r} (or use toy:N)")
    return GraspNetSource(spec, split=split)


class TrainViews(Dataset):
    """One epoch's views → network-size tensors + targets (augmented, deterministic per index)."""

    def __init__(
        self,
        source: ViewSource,
        views: list[tuple[int, int]],
        config: E3GNetConfig,
        seed: int,
        epoch: int,
        augment: AugmentConfig,
        targets: TargetConfig,
        offset: int = 0,
    ) -> None:
        self.source, self.views, self.config = source, views, config
        self.seed, self.epoch, self.augment, self.targets = seed, epoch, augment, targets
        self.offset = offset  # position of views[0] in the epoch, so a resumed epoch draws the same noise

    def __len__(self) -> int:
        return len(self.views)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng((self.seed, self.epoch, self.offset + index))
        frame, grasps = self.source.load(self.views[index])
        prepared = prepare_frame(frame, self.config.input)
        rgb, depth = augment_frame(prepared.rgb, prepared.depth_m, self.augment, rng)
        k = prepared.intrinsics
        item = build_targets(grasps, depth, k, self.config, rng, self.targets)
        item["rgb"] = np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32) / 255.0
        item["depth"] = depth[None]
        item["intrinsics"] = np.array([k.fx, k.fy, k.cx, k.cy], dtype=np.float32)
        return {name: torch.from_numpy(np.ascontiguousarray(a)) for name, a in item.items()}


def epoch_views(
    source: ViewSource, epoch: int, seed: int, rank: int, world: int, batch: int
) -> tuple[list[tuple[int, int]], int]:
    """This rank's shuffled views for ``epoch`` and the number of full batches (equal on every rank)."""
    views = source.views()
    if world > 1:  # every rank must shard the same list, even while the dataset grows
        shared = [views]
        dist.broadcast_object_list(shared, src=0)
        views = shared[0]
    order = np.random.default_rng((seed, epoch, 7919)).permutation(len(views))
    per_rank = len(views) // world
    mine = [views[i] for i in order[rank * per_rank : (rank + 1) * per_rank]]
    return mine, per_rank // batch
