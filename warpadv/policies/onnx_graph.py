"""An ONNX policy graph run as torch ops on the env's device, where every node is one of OPS: the graphs
that MLP exporters write (rsl-rl's as_onnx, IsaacLab's exporter, torch.onnx.export of an MLP) are normalizer
arithmetic, Gemm or MatMul, and activations. No host round trip per step, and a file exported with a batch
of 1 runs any batch at once (these ops broadcast over it). A graph with another op is left to onnxruntime."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F

Op = Callable[[list[torch.Tensor], dict], torch.Tensor]


def _gemm(x: list[torch.Tensor], a: dict) -> torch.Tensor:
    """Y = alpha * A' B' + beta * C, A' and B' transposed where transA and transB say so."""
    left = x[0].transpose(-1, -2) if a.get("transA", 0) else x[0]
    right = x[1].transpose(-1, -2) if a.get("transB", 0) else x[1]
    y = a.get("alpha", 1.0) * (left @ right)
    return y + a.get("beta", 1.0) * x[2] if len(x) > 2 and x[2] is not None else y


def _clip(x: list[torch.Tensor], a: dict) -> torch.Tensor:
    """Bounds as inputs (opset 11 on, an empty name for a missing one) or as attributes (before); neither: x."""
    low = x[1] if len(x) > 1 and x[1] is not None else a.get("min")
    high = x[2] if len(x) > 2 and x[2] is not None else a.get("max")
    return x[0] if low is None and high is None else torch.clamp(x[0], low, high)


def _selu(x: list[torch.Tensor], a: dict) -> torch.Tensor:
    """ONNX's Selu, with its alpha and gamma (their defaults are torch's constants)."""
    alpha, gamma = a.get("alpha", 1.67326319217681884765625), a.get("gamma", 1.05070102214813232421875)
    return gamma * torch.where(x[0] > 0, x[0], alpha * torch.expm1(x[0]))


OPS: dict[str, Op] = {
    "Gemm": _gemm,
    "MatMul": lambda x, a: x[0] @ x[1],
    "Add": lambda x, a: x[0] + x[1],
    "Sub": lambda x, a: x[0] - x[1],
    "Mul": lambda x, a: x[0] * x[1],
    "Div": lambda x, a: x[0] / x[1],
    "Neg": lambda x, a: -x[0],
    "Sqrt": lambda x, a: torch.sqrt(x[0]),
    "Identity": lambda x, a: x[0],
    "Clip": _clip,
    "Relu": lambda x, a: F.relu(x[0]),
    "Elu": lambda x, a: F.elu(x[0], a.get("alpha", 1.0)),
    "Selu": _selu,
    "LeakyRelu": lambda x, a: F.leaky_relu(x[0], a.get("alpha", 0.01)),
    "Tanh": lambda x, a: torch.tanh(x[0]),
    "Sigmoid": lambda x, a: torch.sigmoid(x[0]),
    "Softplus": lambda x, a: F.softplus(x[0]),
    "Greater": lambda x, a: x[0] > x[1],  # Greater and Where: softplus's threshold, as torch's exporter writes it
    "Less": lambda x, a: x[0] < x[1],
    "Where": lambda x, a: torch.where(x[0], x[1], x[2]),
}


def _is_weight(node) -> bool:
    """A Constant as exporters write it (one "value" tensor): a weight from the start, not an op to run."""
    return node.op_type == "Constant" and [a.name for a in node.attribute] == ["value"]


class OnnxGraph(torch.nn.Module):
    """The graph's nodes in file order (ONNX stores them topologically sorted), its weights on `device`."""

    def __init__(self, graph, device: str):
        from onnx import helper, numpy_helper

        super().__init__()
        self.values = {t.name: torch.as_tensor(numpy_helper.to_array(t).copy(), device=device)
                       for t in graph.initializer}
        self.nodes = []
        for node in graph.node:
            attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
            if _is_weight(node):
                self.values[node.output[0]] = torch.as_tensor(numpy_helper.to_array(attrs["value"]).copy(),
                                                              device=device)
            else:
                self.nodes.append((OPS[node.op_type], list(node.input), node.output[0], attrs))
        # the observation: old files (IR 3) list the weights among the inputs too
        self.input = next(i.name for i in graph.input if i.name not in self.values)
        self.output = graph.output[0].name

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        values = {**self.values, self.input: x}
        for op, inputs, output, attrs in self.nodes:
            values[output] = op([values[i] if i else None for i in inputs], attrs)
        return values[self.output]


def onnx_on_device(path: Path, device: str, session) -> tuple[OnnxGraph | None, str]:
    """(the graph as torch ops, "") where OPS covers it and it answers a batch of observations as `session`
    (onnxruntime's, run row by row) does, else (None, why not) for onnxruntime to run it."""
    try:
        import onnx
    except ImportError:
        return None, "the onnx package is missing (pip install onnx)"
    graph = onnx.load(str(path)).graph
    others = sorted({"Constant (not a value tensor)" if n.op_type == "Constant" else n.op_type for n in graph.node
                     if n.op_type not in OPS and not _is_weight(n)})
    if others:
        ops = f"ops {', '.join(others)} are" if len(others) > 1 else f"op {others[0]} is"
        return None, f"its {ops} not among warpadv.policies.onnx_graph.OPS"
    on_device = OnnxGraph(graph, device)
    batch = session.get_inputs()[0].shape[0]
    x = torch.randn(3 * batch if isinstance(batch, int) else 3, session.get_inputs()[0].shape[-1],
                    generator=torch.Generator().manual_seed(0))
    expected = onnxruntime_runner(session)(x)
    precision = torch.backends.cuda.matmul.fp32_precision  # TF32 (FastPPO's --ppo.tf32) would miss the tolerance
    try:
        torch.backends.cuda.matmul.fp32_precision = "ieee"
        with torch.inference_mode():
            y = on_device(x.to(device)).cpu()
    except (RuntimeError, KeyError, TypeError, ValueError) as error:  # e.g. a weight shaped by the batch
        return None, f"its torch ops fail on {len(x)} observations ({(str(error).splitlines() or [''])[0]})"
    finally:
        torch.backends.cuda.matmul.fp32_precision = precision
    if y.shape != expected.shape:
        return None, f"its torch ops answer {len(x)} observations in shape {tuple(y.shape)}, " \
                     f"not {tuple(expected.shape)}"
    if not torch.allclose(y, expected, atol=1e-4, rtol=1e-4):
        return None, f"its torch ops answer {len(x)} observations other than onnxruntime does"
    return on_device, ""


def onnxruntime_runner(session) -> Callable[[torch.Tensor], torch.Tensor]:
    """The session as a function of (N, D) torch observations, in chunks of the file's batch where it fixes one
    (the last one padded with zeros): a host round trip per call."""
    name, batch = session.get_inputs()[0].name, session.get_inputs()[0].shape[0]

    def answer(chunk: torch.Tensor) -> torch.Tensor:
        rows = len(chunk)
        if isinstance(batch, int) and rows < batch:
            chunk = torch.cat([chunk, chunk.new_zeros(batch - rows, chunk.shape[1])])
        return torch.from_numpy(session.run(None, {name: chunk.numpy()})[0])[:rows]

    def run(x: torch.Tensor) -> torch.Tensor:
        chunks = x.cpu().split(batch) if isinstance(batch, int) else [x.cpu()]
        return torch.cat([answer(c) for c in chunks]).to(x.device)

    return run
