"""ONNX victims as torch ops on the device (warpadv/policies/onnx_graph.py), against onnxruntime as reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from warpadv.kernels.observations import NUM_OBS
from warpadv.policies.onnx_graph import OPS, onnx_on_device
from warpadv.policies.victim import _runner, check_victim

onnx = pytest.importorskip("onnx")
onnxruntime = pytest.importorskip("onnxruntime")


class EveryOp(torch.nn.Module):
    """Each op of OPS that torch's exporter writes for these torch calls, on a 235 -> 12 policy."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.mean, self.std = torch.randn(NUM_OBS), torch.rand(NUM_OBS) + 0.5
        self.first, self.last = torch.nn.Linear(NUM_OBS, 32), torch.nn.Linear(32, 12)
        self.weight, self.bias = torch.randn(32, 32) * 0.2, torch.randn(32)

    def forward(self, x):
        h = self.first((x - self.mean) / self.std)  # Sub, Div, Gemm
        h = torch.nn.functional.elu(h, 0.7) + torch.relu(h) * torch.tanh(h)  # Elu, Relu, Mul, Tanh, Add
        h = h @ self.weight + self.bias  # MatMul, Add
        h = torch.sigmoid(h) - torch.nn.functional.softplus(-h) + torch.nn.functional.leaky_relu(h, 0.2)
        h = torch.selu(h) + torch.sqrt(torch.clamp(h, 0.0, 3.0))  # Neg above; Selu, Sqrt, Clip
        return torch.clamp(self.last(h), max=2.5)


def _export(module: torch.nn.Module, path: Path) -> Path:
    """With a batch of 1, as rsl-rl's and IsaacLab's exporters write it."""
    torch.onnx.export(module, (torch.zeros(1, NUM_OBS),), str(path), input_names=["obs"], output_names=["actions"],
                      dynamo=False)
    return path


def _onnxruntime(path: Path, x: torch.Tensor) -> np.ndarray:
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return np.concatenate([session.run(None, {"obs": row[None].numpy()})[0] for row in x])


def test_every_op_matches_onnxruntime_at_any_batch(tmp_path: Path) -> None:
    path = _export(EveryOp(), tmp_path / "every_op.onnx")
    written = {n.op_type for n in onnx.load(str(path)).graph.node}
    assert written - {"Constant"} == set(OPS) - {"Identity"}  # the test covers the op set
    graph, why_not = onnx_on_device(path, "cpu")
    assert why_not == ""
    x = torch.randn(7, NUM_OBS) * 2  # seven rows through a file of batch 1, at once
    with torch.inference_mode():
        y = graph(x)
    assert y.shape == (7, 12) and y.std() > 0.1
    np.testing.assert_allclose(y.numpy(), _onnxruntime(path, x), atol=1e-5, rtol=1e-5)


def test_an_mlp_victim_never_calls_onnxruntime(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = _export(EveryOp(), tmp_path / "victim.onnx")
    victim = check_victim(path)  # onnxruntime reads the file's widths here, before any step
    monkeypatch.setattr(onnxruntime.InferenceSession, "run", lambda *a, **k: pytest.fail("a host round trip"))
    run = _runner(victim, "cpu")
    x = torch.randn(5, NUM_OBS)
    with torch.inference_mode():
        torch.testing.assert_close(run(x), EveryOp()(x), atol=1e-5, rtol=1e-5)


class WithSine(EveryOp):
    def forward(self, x):
        return torch.sin(super().forward(x))


def test_another_op_is_left_to_onnxruntime_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = _export(WithSine(), tmp_path / "sine.onnx")
    graph, why_not = onnx_on_device(path, "cpu")
    assert graph is None and why_not == "its op Sin is not among warpadv.policies.onnx_graph.OPS"
    run = _runner(check_victim(path), "cpu")
    [line] = capsys.readouterr().out.splitlines()
    assert "Sin is not among" in line and "onnxruntime runs it on the cpu" in line
    x = torch.randn(3, NUM_OBS)
    with torch.inference_mode():
        torch.testing.assert_close(run(x), WithSine()(x), atol=1e-5, rtol=1e-5)
