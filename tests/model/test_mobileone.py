"""MobileOne reparameterisation is exact: the inference form computes the train form's function."""

from __future__ import annotations

import copy

import pytest
import torch

from model.config import E3GNetConfig
from model.e3gnet import E3GNet
from model.mobileone import MobileOneBlock


def _calibrated(variant: str, seed: int = 0) -> E3GNet:
    """A network with non-trivial BN statistics (as after training), in eval mode."""
    torch.manual_seed(seed)
    net = E3GNet(E3GNetConfig().with_variant(variant))
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.momentum = None
            with torch.no_grad():
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    net.train()
    with torch.no_grad():
        for _ in range(2):
            net.forward_dense(torch.rand(2, 6, 64, 96))
    return net.eval()


@pytest.mark.parametrize("variant", ["s0", "s1"])
def test_reparameterised_network_equals_train_form(variant: str) -> None:
    # float64 isolates the algebra from float32 rounding accumulated over ~45 layers.
    net = _calibrated(variant).double()
    fused = copy.deepcopy(net).reparameterize()
    assert fused.is_reparameterized and not net.is_reparameterized
    x = torch.rand(1, 6, 64, 96, dtype=torch.float64)
    with torch.no_grad():
        a, b = net.forward_dense(x), fused.forward_dense(x)
    for key in a:
        assert (a[key] - b[key]).abs().max().item() <= 1e-4, key
        assert (a[key] - b[key]).abs().max().item() <= 1e-9, key


@pytest.mark.parametrize(
    ("in_ch", "out_ch", "kernel", "stride", "groups", "branches"),
    [(6, 48, 3, 2, 1, 4), (48, 48, 3, 1, 48, 4), (48, 128, 1, 1, 1, 4), (64, 64, 1, 1, 1, 1), (96, 96, 3, 2, 96, 1)],
)
def test_each_block_reparameterises_in_float32(in_ch, out_ch, kernel, stride, groups, branches) -> None:
    torch.manual_seed(1)
    block = MobileOneBlock(in_ch, out_ch, kernel, stride, groups, branches)
    for m in block.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            with torch.no_grad():
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    block.eval()
    x = torch.randn(2, in_ch, 17, 23)
    with torch.no_grad():
        before = block(x)
        block.reparameterize()
        after = block(x)
    assert block.fused is not None and len(block.branches) == 0
    assert (before - after).abs().max().item() <= 1e-4


def test_encoder_strides_and_channels() -> None:
    cfg = E3GNetConfig().with_variant("s1")
    net = E3GNet(cfg).eval()
    with torch.no_grad():
        feats = net.encoder(torch.rand(1, 6, 96, 160))
    assert [tuple(f.shape[1:]) for f in feats] == [(96, 24, 40), (192, 12, 20), (512, 6, 10), (1280, 3, 5)]
