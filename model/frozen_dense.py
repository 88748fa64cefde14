"""E3GNet's dense pass as a frozen TorchScript graph, for fp32 and bf16 inference on the CPU.

``torch.jit.freeze`` of the traced dense pass (encoder → FPN → location heatmap head) folds the weights
into the graph as constants, and with them oneDNN fuses each convolution with the ReLU after it and
keeps the weights in its own blocked layout: the same float32 arithmetic (outputs within a few 1e-6 of
eager mode), without one ReLU pass over every feature map and one weight reorder per convolution.

Measured on the 2-core development CPU (S0, shipped weights, 60 interleaved runs, p50): 320×180
8.52 → 6.98 ms at batch 1 and 21.9 → 18.5 ms at batch 4; 640×360 21.4 → 18.3 ms. Tracing and freezing
take about 0.3 s, once, when the detector is built.

Most of the gain is Python: eager mode pays one ``nn.Module`` call and one dispatch per convolution and
per ReLU (~150 per frame), the graph runs them from C++.

The graph is traced at the detector's input size and is used only where it stands for the eager pass:
eval mode, no autograd, float32 CPU input of that size, the dense weights' dtype it was traced with
(``--precision bf16`` traces again after converting them: 6.2 → 4.8 ms at 320×180, the bf16 arithmetic
of oneDNN's fused kernels, within 0.07 of eager bf16 on the logits), and not while the network is
itself being traced or exported.

TorchScript is deprecated in favour of ``torch.compile``, which would need a C++ toolchain at start-up
and tens of seconds of compiling (the cold-start budget is 5 s); the supported torch range is pinned in
pyproject.toml, and where tracing or freezing fails the detector runs the eager pass (``try_freeze``).
"""

from __future__ import annotations

import logging
import warnings

import torch
from torch import nn

__all__ = ["DenseGraph", "try_freeze"]

log = logging.getLogger(__name__)


class _DenseOutputs(nn.Module):
    """``forward_dense`` with its dict as a tuple in a fixed key order (traceable)."""

    def __init__(self, net: nn.Module, keys: tuple[str, ...]) -> None:
        super().__init__()
        self.net = net
        self.keys = keys

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.net.forward_dense(x)
        return tuple(out[k] for k in self.keys)


class DenseGraph:
    """A frozen trace of ``net.forward_dense`` at one input size; call :meth:`accepts` before running it.

    Args:
        net: the eval-mode, reparameterised E3GNet (float32, on the CPU); its weights are copied into
            the graph, so later changes to them are not seen (the detector freezes once, after loading).
        height, width: the input size the graph is traced at.
    """

    def __init__(self, net: nn.Module, height: int, width: int) -> None:
        example = torch.zeros(1, 6, height, width).contiguous(memory_format=torch.channels_last)
        with torch.no_grad(), warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.jit")
            keys = tuple(sorted(net.forward_dense(example)))
            traced = torch.jit.trace(_DenseOutputs(net, keys).eval(), example, check_trace=False)
            self.graph = torch.jit.freeze(traced)
        self.keys = keys
        self.size = (height, width)
        # The dense weights' dtype when traced (bf16 is traced after model/precision.py converts them).
        self.dtype: torch.dtype = getattr(net, "dense_dtype", torch.float32)

    def __deepcopy__(self, memo: dict) -> DenseGraph:
        # The graph is immutable (its weights are constants): a copied network shares it, and a copy whose
        # weights then change calls thaw_dense() (model/onnx_export.py exports with tracing, which the
        # graph never serves anyway).
        return self

    def accepts(self, x: torch.Tensor) -> bool:
        """Whether running the graph on ``x`` is what eager ``forward_dense`` would compute."""
        return (
            x.dtype == torch.float32
            and x.device.type == "cpu"
            and tuple(x.shape[-2:]) == self.size
            and not torch.is_grad_enabled()
            and not torch.jit.is_tracing()
            and not torch.onnx.is_in_onnx_export()
            and not torch.compiler.is_compiling()
        )

    def __call__(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        return dict(zip(self.keys, self.graph(x), strict=True))


def try_freeze(net: nn.Module, height: int, width: int) -> DenseGraph | None:
    """A :class:`DenseGraph` of ``net``, or None (logged) where this torch cannot trace or freeze it."""
    try:
        return DenseGraph(net, height, width)
    except (RuntimeError, AttributeError, TypeError) as err:  # e.g. a torch without TorchScript
        log.warning("dense pass runs eagerly: freezing it failed (%s)", err)
        return None
