"""Export: a run becomes fused, loadable weights whose outputs match the trained network."""

from __future__ import annotations

import json

import pytest
import torch

from model.config import E3GNetConfig
from model.e3gnet import E3GNet
from model.weights import load_weights
from training.checkpoint import load_checkpoint
from training.export import _probe_input
from training.export import main as export_main
from training.train import main as train_main


@pytest.mark.timeout(120)
def test_export_writes_fused_weights_and_a_card_with_training_facts(tmp_path):
    run, out = tmp_path / "run", tmp_path / "weights"
    train = ["--data", "toy:4", "--out", str(run), "--batch", "2", "--steps", "3", "--log-every", "1"]
    assert train_main([*train, "--variant", "tiny", "--size", "96x64", "--workers", "0", "--threads", "1"]) == 0
    assert export_main(["--run", str(run), "--out", str(out), "--note", "toy"]) == 0
    path = out / "e3gnet-tiny.safetensors"
    model, card = load_weights(path)
    assert model.is_reparameterized and card["reparameterized"] and card["storage_dtype"] == "float16"
    assert json.loads((out / "model_card.json").read_text())["training"]["steps"] == 3
    t = card["training"]
    assert t["images_seen"] == 6 and t["input_size"] == [96, 64] and t["note"] == "toy"
    assert [row["step"] for row in t["loss_curve"]] == [1, 2, 3]
    assert card["checks"]["reparam_max_abs_diff"] < 1e-3
    # The shipped file reproduces the trained (train-form) network in eval mode.
    config = E3GNetConfig().with_variant("tiny").with_input_size(96, 64)
    trained = E3GNet(config)
    load_checkpoint(run, trained)
    trained.eval()
    x = _probe_input(config)
    with torch.no_grad():
        a, b = trained.forward_dense(x), model.forward_dense(x)
    assert max(float((a[k] - b[k]).abs().max()) for k in a) < 5e-2


def test_export_refuses_a_directory_that_is_not_a_run(tmp_path, capsys):
    assert export_main(["--run", str(tmp_path), "--out", str(tmp_path / "w")]) == 2
    assert "--run" in capsys.readouterr().err
