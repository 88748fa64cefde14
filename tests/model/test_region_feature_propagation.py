"""Region Feature Propagation (centre proposal, farthest point sampling) and decode equal the loops they replaced."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from e3grasp_client.grasps import Grasps

from model.config import E3GNetConfig
from model.decode import anchor_grid, decode_grasps
from model.e3gnet import E3GNet
from model.geometry import angles_to_rotation
from model.region_feature_propagation import _farthest_point_sample_loop, farthest_point_sample


def _decode_per_frame(outputs: dict[str, torch.Tensor], intrinsics: torch.Tensor, config: E3GNetConfig) -> list[Grasps]:
    """The per-frame decode loop that ``decode_grasps`` replaced (same maths, one frame at a time)."""
    rcfg = config.region
    gammas, betas = anchor_grid(config)
    gamma_mask = torch.from_numpy(np.abs(gammas) <= math.radians(rcfg.gamma_limit_deg) + 1e-9)
    prob = torch.sigmoid(outputs["rotation"].float())
    prob = torch.where(gamma_mask, prob, torch.zeros_like(prob))
    top_prob, top_idx = prob.topk(min(rcfg.anchors_per_region, prob.shape[-1]), dim=-1)
    refine = outputs["refine"].float().gather(2, top_idx[..., None].expand(-1, -1, -1, 5))
    width = torch.sigmoid(refine[..., 0]) * config.gripper.max_width + config.gripper.width_margin
    dtheta = torch.tanh(refine[..., 1]) * (math.pi / config.head.num_theta_bins / 2)
    offset = torch.tanh(refine[..., 2:5]) * rcfg.max_offset
    uv, z = outputs["center_uv"].float(), outputs["center_z"].float()
    fx, fy, cx, cy = (intrinsics[:, i].view(-1, 1) for i in range(4))
    centre = torch.stack([(uv[..., 0] - cx) / fx * z, (uv[..., 1] - cy) / fy * z, z], dim=-1)
    jaw_line = centre[:, :, None, :] + offset
    theta = outputs["center_theta"].float()[..., None] + dtheta
    # numpy's square root, as decode_grasps takes it (correctly rounded; torch's vectorised one may not be)
    score = torch.from_numpy(np.sqrt((top_prob * outputs["center_heat"].float()[..., None].clamp(0, 1)).numpy()))
    valid = outputs["center_valid"][..., None].expand_as(score)
    g_all, b_all = torch.from_numpy(gammas), torch.from_numpy(betas)
    results = []
    for i in range(score.shape[0]):
        keep = valid[i].reshape(-1)
        idx = top_idx[i].reshape(-1)[keep]
        rot = angles_to_rotation(theta[i].reshape(-1)[keep].double().numpy(), g_all[idx].numpy(), b_all[idx].numpy())
        position = jaw_line[i].reshape(-1, 3)[keep].double().numpy() - config.gripper.grasp_depth * rot[:, :, 0]
        results.append(
            Grasps(
                scores=score[i].reshape(-1)[keep].double().numpy(),
                widths=width[i].reshape(-1)[keep].double().numpy(),
                translations=position,
                rotations=rot,
                depths=config.gripper.grasp_depth,
            )
        )
    return results


@pytest.mark.parametrize("seed", range(8))
def test_fps_equals_the_loop(seed: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    b, n = 3, 400
    points = torch.rand(b, n, 3, generator=gen)
    points[:, ::7] = points[:, :1]  # duplicates: ties in the distance argmax
    valid = torch.rand(b, n, generator=gen) < torch.tensor([[0.02], [0.3], [0.0]])  # few, many, none
    scores = torch.rand(b, n, generator=gen)
    for k in (1, 16, 64):
        for s in (scores, None):
            expected = _farthest_point_sample_loop(points, valid, k, s)
            for use_native in (False, True):  # numpy rounds and the compiled loop (model.native)
                assert torch.equal(farthest_point_sample(points, valid, k, s, use_native=use_native), expected)


def test_fps_falls_back_to_the_loop_on_huge_candidate_sets() -> None:
    points = torch.rand(1, 1500, 3, generator=torch.Generator().manual_seed(1))
    valid = torch.ones(1, 1500, dtype=torch.bool)
    assert torch.equal(farthest_point_sample(points, valid, 8), _farthest_point_sample_loop(points, valid, 8))


def test_fps_picks_mutually_far_points() -> None:
    corners = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0.01, 0, 0], [0, 1, 0], [0.5, 0.5, 0]]])
    idx = farthest_point_sample(
        corners, torch.ones(1, 5, dtype=torch.bool), 3, scores=torch.tensor([[0, 0, 0, 0, 1.0]])
    )
    assert idx[0].tolist()[0] == 4 and set(idx[0].tolist()[1:]) <= {0, 1, 3}


def _tiny_outputs(batch: int) -> tuple[E3GNet, dict[str, torch.Tensor], torch.Tensor]:
    torch.manual_seed(0)
    config = E3GNetConfig().with_variant("tiny").with_input_size(160, 96)
    net = E3GNet(config).eval()
    gen = torch.Generator().manual_seed(2)
    rgb = torch.rand(batch, 3, 96, 160, generator=gen)
    depth = 0.5 + 0.2 * torch.rand(batch, 1, 96, 160, generator=gen)
    depth[:, :, :10] = 0  # invalid rows
    intrinsics = torch.tensor([[140.0, 140.0, 80.0, 48.0]] * batch)
    with torch.inference_mode():
        return net, net(rgb, depth, intrinsics), intrinsics


@pytest.mark.parametrize("batch", [1, 3])
def test_batched_decode_equals_per_frame_decode(batch: int) -> None:
    net, outputs, intrinsics = _tiny_outputs(batch)
    got = decode_grasps(outputs, intrinsics, net.config)
    expected = _decode_per_frame(outputs, intrinsics, net.config)
    assert len(got) == batch
    for g, e in zip(got, expected, strict=True):
        assert len(g) > 0
        for field in ("scores", "widths", "translations", "rotations", "depths"):
            np.testing.assert_array_equal(getattr(g, field), getattr(e, field))


def test_frames_of_a_batch_are_proposed_independently() -> None:
    """Batching over frames changes nothing: frame i of a batch gets the centres it gets alone."""
    net, outputs, intrinsics = _tiny_outputs(3)
    gen = torch.Generator().manual_seed(2)
    rgb = torch.rand(3, 3, 96, 160, generator=gen)
    depth = 0.5 + 0.2 * torch.rand(3, 1, 96, 160, generator=gen)
    depth[:, :, :10] = 0
    with torch.inference_mode():
        single = net(rgb[1:2], depth[1:2], intrinsics[1:2])
    for name in ("center_uv", "center_z", "center_theta", "center_valid"):
        assert torch.allclose(outputs[name][1:2].float(), single[name].float(), atol=1e-5), name
