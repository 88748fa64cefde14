"""The frozen dense graph (model/frozen_dense.py): eager's outputs, and only where it is exact."""

from __future__ import annotations

import copy

import torch

from model.detector import GraspDetector
from model.frozen_dense import DenseGraph


def _detector() -> GraspDetector:
    return GraspDetector.random_init("tiny", input_size=(160, 96))


def test_the_cpu_detector_runs_the_frozen_graph_with_eagers_outputs() -> None:
    net = _detector().model
    graph = net._dense_graph
    assert isinstance(graph, DenseGraph)
    x = torch.rand(3, 6, 96, 160).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        frozen = net.forward_dense(x)
        net.thaw_dense()
        eager = net.forward_dense(x)
    assert frozen.keys() == eager.keys()
    for name, value in eager.items():
        torch.testing.assert_close(frozen[name], value, rtol=1e-4, atol=1e-4, msg=name)
    assert net._dense_graph is None  # the eager pass ran the second time


def test_the_graph_steps_aside_where_it_would_not_be_exact() -> None:
    graph = _detector().model._dense_graph
    assert graph is not None
    x = torch.rand(1, 6, 96, 160)
    with torch.no_grad():
        assert graph.accepts(x)
        assert not graph.accepts(torch.rand(1, 6, 64, 160))  # another input size
        assert not graph.accepts(x.double())
    assert not graph.accepts(x)  # autograd on (training)


def test_copies_share_the_graph_and_the_export_thaws_it() -> None:
    net = _detector().model
    twin = copy.deepcopy(net)
    assert twin._dense_graph is net._dense_graph
    assert twin.thaw_dense()._dense_graph is None and net._dense_graph is not None


def test_eager_dense_runs_the_modules_for_forward_hooks() -> None:
    net = _detector().model
    calls: list[str] = []
    handle = net.encoder.register_forward_hook(lambda *_: calls.append("encoder"))
    x = torch.rand(1, 6, 96, 160)
    with torch.inference_mode():
        net.forward_dense(x)
        assert calls == []  # the frozen graph runs no module
        with net.eager_dense():
            net.forward_dense(x)
    handle.remove()
    assert calls == ["encoder"] and net._dense_graph is not None
