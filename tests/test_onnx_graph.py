"""ONNX victims as torch ops on the device (warpadv/policies/onnx_graph.py), against onnxruntime as reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from warpadv.errors import UserError
from warpadv.kernels.observations import NUM_OBS
from warpadv.policies.onnx_graph import OPS, onnx_on_device
from warpadv.policies.victim import _onnx_session, _runner, check_victim

onnx = pytest.importorskip("onnx")
onnxruntime = pytest.importorskip("onnxruntime")


class EveryOp(torch.nn.Module):
    """Each op of OPS that torch's exporter writes for these torch calls, on a 235 -> 12 policy."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        for name, value in (("mean", torch.randn(NUM_OBS)), ("std", torch.rand(NUM_OBS) + 0.5),
                            ("weight", torch.randn(32, 32) * 0.2), ("bias", torch.randn(32))):
            self.register_buffer(name, value)  # buffers, so that .double() converts them
        self.first, self.last = torch.nn.Linear(NUM_OBS, 32), torch.nn.Linear(32, 12)

    def forward(self, x):
        h = self.first((x - self.mean) / self.std)  # Sub, Div, Gemm
        h = torch.nn.functional.elu(h, 0.7) + torch.relu(h) * torch.tanh(h)  # Elu, Relu, Mul, Tanh, Add
        h = h @ self.weight + self.bias  # MatMul, Add
        h = torch.sigmoid(h) - torch.nn.functional.softplus(-h) + torch.nn.functional.leaky_relu(h, 0.2)
        h = torch.selu(h) + torch.sqrt(torch.clamp(h, 0.0, 3.0))  # Neg above; Selu, Sqrt, Clip
        return torch.clamp(self.last(h), max=2.5)


def _export(module: torch.nn.Module, path: Path, dynamo: bool = False) -> Path:
    """With a batch of 1, as rsl-rl's and IsaacLab's exporters write it; torch's default exporter where `dynamo`."""
    dtype = next(iter(module.state_dict().values())).dtype
    torch.onnx.export(module, (torch.zeros(1, NUM_OBS, dtype=dtype),), str(path), input_names=["obs"],
                      output_names=["actions"], dynamo=dynamo)
    return path


def _on_device(path: Path):
    return onnx_on_device(path, "cpu", _onnx_session(path))


def _onnxruntime(path: Path, x: torch.Tensor) -> np.ndarray:
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return np.concatenate([session.run(None, {"obs": row[None].numpy()})[0] for row in x])


def test_every_op_matches_onnxruntime_at_any_batch(tmp_path: Path) -> None:
    written = set()
    for dynamo in (False, True):  # the legacy exporter (IsaacLab's) and torch's default (rsl-rl's as_onnx)
        path = _export(EveryOp(), tmp_path / f"every_op_{dynamo}.onnx", dynamo)
        written |= {n.op_type for n in onnx.load(str(path)).graph.node}
        graph, why_not = _on_device(path)
        assert why_not == ""
        x = torch.randn(7, NUM_OBS) * 2  # seven rows through a file of batch 1, at once
        with torch.inference_mode():
            y = graph(x)
        assert y.shape == (7, 12) and y.std() > 0.1
        np.testing.assert_allclose(y.numpy(), _onnxruntime(path, x), atol=1e-5, rtol=1e-5)
    assert written - {"Constant"} == set(OPS) - {"Identity", "Less"}  # the test covers the op set


def test_attributes_and_weights_listed_as_inputs_as_other_tools_write_them(tmp_path: Path) -> None:
    """Selu's alpha and gamma, a Clip without bounds, and an old file's weight listed before the observation."""
    from onnx import TensorProto, helper, numpy_helper

    weight = np.random.default_rng(0).normal(size=(12, NUM_OBS)).astype(np.float32) * 0.1
    nodes = [helper.make_node("Gemm", ["obs", "W"], ["h"], transB=1),
             helper.make_node("Selu", ["h"], ["s"], alpha=2.0, gamma=0.5),
             helper.make_node("Clip", ["s"], ["actions"])]
    graph = helper.make_graph(nodes, "mlp", [helper.make_tensor_value_info("W", TensorProto.FLOAT, [12, NUM_OBS]),
                                             helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, NUM_OBS])],
                              [helper.make_tensor_value_info("actions", TensorProto.FLOAT, [1, 12])],
                              [numpy_helper.from_array(weight, "W")])
    path = tmp_path / "old.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], ir_version=7), str(path))
    graph, why_not = _on_device(path)
    assert why_not == ""
    x = torch.randn(4, NUM_OBS)
    with torch.inference_mode():
        np.testing.assert_allclose(graph(x).numpy(), _onnxruntime(path, x), atol=1e-5, rtol=1e-5)


def test_a_graph_that_ignores_the_batch_goes_to_onnxruntime(tmp_path: Path) -> None:
    """An output that is a weight answers one row whatever the batch: the torch ops would broadcast it wrong."""
    from onnx import TensorProto, helper, numpy_helper

    graph = helper.make_graph([helper.make_node("Identity", ["B"], ["actions"])], "fixed",
                              [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, NUM_OBS])],
                              [helper.make_tensor_value_info("actions", TensorProto.FLOAT, [1, 12])],
                              [numpy_helper.from_array(np.ones((1, 12), np.float32), "B")])
    path = tmp_path / "fixed.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], ir_version=7), str(path))
    assert _on_device(path) == (None, "its torch ops answer 3 observations in shape (1, 12), not (3, 12)")


def test_a_float64_file_fails_in_one_line(tmp_path: Path) -> None:
    """One onnxruntime runs (a Gemm) and one it cannot load (its Elu has no float64 kernel)."""
    loads = _export(torch.nn.Linear(NUM_OBS, 12).double(), tmp_path / "gemm.onnx")
    fails = _export(EveryOp().double(), tmp_path / "every_op.onnx")
    for path, says in ((loads, r"takes tensor\(double\) observations; warpadv feeds float32"),
                       (fails, r"onnxruntime cannot load it: .*Elu")):
        with pytest.raises(UserError, match=says) as err:
            check_victim(path)
        assert "\n" not in str(err.value)


def test_an_mlp_victim_steps_without_onnxruntime(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = _export(EveryOp(), tmp_path / "victim.onnx")
    run = _runner(check_victim(path), "cpu")  # onnxruntime reads the widths and checks the torch ops, once
    monkeypatch.setattr(onnxruntime.InferenceSession, "run", lambda *a, **k: pytest.fail("a host round trip"))
    x = torch.randn(5, NUM_OBS)
    with torch.inference_mode():
        torch.testing.assert_close(run(x), EveryOp()(x), atol=1e-5, rtol=1e-5)


class WithSine(EveryOp):
    def forward(self, x):
        return torch.sin(super().forward(x))


def test_another_op_is_left_to_onnxruntime_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = _export(WithSine(), tmp_path / "sine.onnx")
    graph, why_not = _on_device(path)
    assert graph is None and why_not == "its op Sin is not among warpadv.policies.onnx_graph.OPS"
    run = _runner(check_victim(path), "cpu")
    [line] = capsys.readouterr().out.splitlines()
    assert "Sin is not among" in line and "onnxruntime runs it on the cpu" in line
    x = torch.randn(3, NUM_OBS)
    with torch.inference_mode():
        torch.testing.assert_close(run(x), WithSine()(x), atol=1e-5, rtol=1e-5)
