"""``e3grasp soup``: the weighted mean of two weights files, with its provenance in the card."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from model.config import E3GNetConfig
from model.e3gnet import E3GNet
from model.weights import load_weights, save_weights
from training.soup import main as soup_main
from training.soup import make_soup


def _weights(path: Path, seed: int, variant: str = "tiny") -> Path:
    torch.manual_seed(seed)
    net = E3GNet(E3GNetConfig().with_variant(variant).with_input_size(64, 64)).eval().reparameterize()
    save_weights(net, path, card={"name": "e3gnet-tiny", "training": {"steps": seed}})
    return path


def test_soup_is_the_weighted_mean(tmp_path: Path) -> None:
    a = _weights(tmp_path / "a" / "a.safetensors", 1)
    b = _weights(tmp_path / "b" / "b.safetensors", 2)
    card = make_soup([(a, 3.0), (b, 1.0)], tmp_path / "out")  # weights normalised to 0.75 / 0.25
    soup, loaded = load_weights(tmp_path / "out" / "e3gnet-tiny.safetensors")
    sa, sb = load_weights(a)[0].state_dict(), load_weights(b)[0].state_dict()
    for key, value in soup.state_dict().items():
        if value.is_floating_point():
            torch.testing.assert_close(value, 0.75 * sa[key] + 0.25 * sb[key], rtol=1e-5, atol=1e-6)
    assert [r["weight"] for r in card["soup"]] == [0.75, 0.25]
    assert [r["steps"] for r in loaded["soup"]] == [1, 2]
    assert loaded["reparameterized"] is True


def test_soup_refuses_other_architectures_and_bad_weights(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    a = _weights(tmp_path / "a" / "a.safetensors", 1)
    s0 = _weights(tmp_path / "c" / "c.safetensors", 3, variant="s0")
    with pytest.raises(ValueError, match="architecture differs"):
        make_soup([(a, 1.0), (s0, 1.0)], tmp_path / "out")
    assert soup_main([f"{a}:0.5", f"{s0}:0.5", "--out", str(tmp_path / "out")]) == 2
    assert "architecture differs" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        soup_main([f"{a}:zero", f"{a}:1", "--out", str(tmp_path / "out")])
