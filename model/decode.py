"""Decode E3GNet's raw outputs into candidate 6-DoF grasps in the camera frame.

Per region centre (u, v, z, θ) the regional head scores every (γ, β) anchor; the ``anchors_per_region``
best anchors (|γ| ≤ ``gamma_limit_deg``) become grasps:

    θ' = θ + dθ,  R = R0(θ') · Rz(γ) · Ry(β),  jaw line = backproject(u, v, z) + (dx, dy, dz),
    t = jaw line − depth · approach,  width = σ(w) · stroke + margin

Score = sqrt(σ(rotation logit) · location-heatmap probability): the geometric mean keeps the score in
[0, 1] and lets both the "where" (global heatmap) and the "how" (rotation heatmap) rank a grasp.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
from e3grasp_client.grasps import Grasps

from model import native
from model.config import E3GNetConfig
from model.geometry import anchor_angles, rotation_from_trig


def anchor_grid(config: E3GNetConfig) -> tuple[np.ndarray, np.ndarray]:
    """(A,) γ and β of every rotation anchor, flat index iγ · Nβ + iβ (read-only arrays, computed once)."""
    return _anchor_grid(config.region.num_gamma, config.region.num_beta)


@functools.cache
def _anchor_grid(num_gamma: int, num_beta: int) -> tuple[np.ndarray, np.ndarray]:
    g, b = np.meshgrid(anchor_angles(num_gamma), anchor_angles(num_beta), indexing="ij")
    gammas, betas = g.reshape(-1), b.reshape(-1)
    gammas.setflags(write=False)  # shared by every call
    betas.setflags(write=False)
    return gammas, betas


@functools.cache
def _gamma_mask(num_gamma: int, num_beta: int, gamma_limit_deg: float) -> torch.Tensor:
    """(A,) bool: the anchors whose |γ| is within the limit."""
    gammas, _ = _anchor_grid(num_gamma, num_beta)
    return torch.from_numpy(np.abs(gammas) <= math.radians(gamma_limit_deg) + 1e-9)


@functools.cache
def _anchor_trig(num_gamma: int, num_beta: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """cos γ, sin γ, cos β, sin β of every anchor (numpy's, as angles_to_rotation takes them; computed once)."""
    gammas, betas = _anchor_grid(num_gamma, num_beta)
    return np.cos(gammas), np.sin(gammas), np.cos(betas), np.sin(betas)


def _decode_numpy(regions: dict[str, np.ndarray], anchors: tuple[np.ndarray, ...],
                  gripper: tuple[float, float, float, float]) -> tuple[np.ndarray, ...]:  # fmt: skip
    """The reference of ``native.decode_grasps``: (scores, widths, translations, rotations, counts per frame).

    ``anchors``: cos γ, sin γ, cos β, sin β of every anchor (:func:`_anchor_trig`, shared with the kernel).
    """
    f32 = np.float32
    max_width, width_margin, max_offset, grasp_depth = gripper
    width = regions["width_prob"] * f32(max_width) + f32(width_margin)
    offset = regions["turns"][..., 1:4] * f32(max_offset)
    uv, z, k = regions["uv"], regions["z"], regions["intrinsics"]
    fx, fy, cx, cy = (k[:, i, None] for i in range(4))
    centre = np.stack([(uv[..., 0] - cx) / fx * z, (uv[..., 1] - cy) / fy * z, z], axis=-1)  # (B, K, 3)
    jaw_line = centre[:, :, None, :] + offset  # where the fingers close
    heat = np.clip(regions["heat"][..., None], f32(0), f32(1))
    score = np.sqrt(regions["top_prob"] * heat)
    # All frames at once: flatten (B, K, M) → rows, keep the valid ones, split per frame at the end.
    keep = np.broadcast_to(regions["valid"][..., None], score.shape).reshape(score.shape[0], -1)
    keep_flat = keep.reshape(-1)
    idx = regions["top_idx"].reshape(-1)[keep_flat]
    theta_trig = (regions["cos_theta"].reshape(-1)[keep_flat], regions["sin_theta"].reshape(-1)[keep_flat])
    rot = rotation_from_trig(*theta_trig, *(values[idx] for values in anchors))
    # GraspNet's grasp point: the fingertips (and the jaw line) reach `depth` past it along the approach.
    position = jaw_line.reshape(-1, 3)[keep_flat].astype(np.float64) - grasp_depth * rot[:, :, 0]
    scores = score.reshape(-1)[keep_flat].astype(np.float64)
    widths = width.reshape(-1)[keep_flat].astype(np.float64)
    return scores, widths, position, rot, keep.sum(axis=1)


def decode_grasps(
    outputs: dict[str, torch.Tensor],
    intrinsics: torch.Tensor,
    config: E3GNetConfig,
    anchors_per_region: int | None = None,
    frame_id: str = "camera",
) -> list[Grasps]:
    """Turn a batch of network outputs (see :meth:`model.e3gnet.E3GNet.forward`) into grasps.

    Args:
        outputs: dict with ``center_uv`` (B,K,2), ``center_z``, ``center_theta``, ``center_heat``,
            ``center_valid`` (B,K), ``rotation`` (B,K,A), ``refine`` (B,K,A,5).
        intrinsics: (B, 4) fx, fy, cx, cy at network resolution.
        config: the model config (anchor layout, stroke, offsets).
        anchors_per_region: M best anchors kept per region (default: ``config.region.anchors_per_region``).

    Returns:
        One :class:`Grasps` per frame (unsorted, unfiltered), in the camera frame.
    """
    rcfg = config.region
    gamma_mask = _gamma_mask(rcfg.num_gamma, rcfg.num_beta, rcfg.gamma_limit_deg)
    prob = torch.sigmoid(outputs["rotation"].float())
    prob = torch.where(gamma_mask.to(prob.device), prob, torch.zeros_like(prob))
    m = min(anchors_per_region or rcfg.anchors_per_region, prob.shape[-1])
    top_prob, top_idx = prob.topk(m, dim=-1)  # (B, K, M)
    refine = outputs["refine"].float().gather(2, top_idx[..., None].expand(-1, -1, -1, 5))  # (B, K, M, 5)
    # torch computes the transcendental functions; the float32 arithmetic after them runs in numpy (which
    # rounds each elementwise operation as torch does: the same values, at a fraction of its per-op cost) or in
    # the compiled loop of model.native, which evaluates the same expressions grasp by grasp.
    width_prob = torch.sigmoid(refine[..., 0]).cpu().numpy()
    turns = torch.tanh(refine[..., 1:5]).cpu().numpy()  # dθ, then the three offset coordinates
    f32 = np.float32
    dtheta = turns[..., 0] * f32(math.pi / config.head.num_theta_bins / 2)
    theta = (outputs["center_theta"].float().cpu().numpy()[..., None] + dtheta).astype(np.float64)
    regions = {
        "top_prob": top_prob.cpu().numpy(),
        "top_idx": top_idx.cpu().numpy(),
        "width_prob": width_prob,
        "turns": turns,
        "uv": outputs["center_uv"].float().cpu().numpy(),
        "z": outputs["center_z"].float().cpu().numpy(),
        "heat": outputs["center_heat"].float().cpu().numpy(),
        "valid": outputs["center_valid"].cpu().numpy(),
        "intrinsics": intrinsics.float().cpu().numpy(),
        "cos_theta": np.cos(theta),
        "sin_theta": np.sin(theta),
    }
    gripper = (config.gripper.max_width, config.gripper.width_margin, rcfg.max_offset, config.gripper.grasp_depth)
    anchors = _anchor_trig(rcfg.num_gamma, rcfg.num_beta)
    compiled = native.decode_grasps(regions, anchors, gripper)
    scores, widths, position, rot, counts = (
        compiled if compiled is not None else _decode_numpy(regions, anchors, gripper)
    )
    bounds = np.cumsum(counts)[:-1]
    return [
        Grasps(
            scores=s_i,
            widths=w_i,
            translations=p_i,
            rotations=r_i,
            heights=config.gripper.finger_height,
            depths=config.gripper.grasp_depth,
            frame_id=frame_id,
        )
        for s_i, w_i, p_i, r_i in zip(
            np.split(scores, bounds),
            np.split(widths, bounds),
            np.split(position, bounds),
            np.split(rot, bounds),
            strict=True,
        )
    ]
