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


def _hand_built(path: Path, nodes: list, weights: dict[str, np.ndarray], obs_shape: list, inputs: tuple = ()) -> Path:
    """A graph as other tools write it: `inputs` (weights) listed before the observation, as old files do."""
    from onnx import TensorProto, helper, numpy_helper

    info = [helper.make_tensor_value_info(n, TensorProto.FLOAT, list(weights[n].shape)) for n in inputs]
    info.append(helper.make_tensor_value_info("obs", TensorProto.FLOAT, obs_shape))
    graph = helper.make_graph(nodes, "policy", info,
                              [helper.make_tensor_value_info("actions", TensorProto.FLOAT, [obs_shape[0], 12])],
                              [numpy_helper.from_array(w, n) for n, w in weights.items()])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], ir_version=7), str(path))
    return path


WEIGHT = np.random.default_rng(0).normal(size=(12, NUM_OBS)).astype(np.float32) * 0.1


def test_attributes_and_weights_listed_as_inputs_as_other_tools_write_them(tmp_path: Path) -> None:
    """Selu's alpha and gamma, a Clip without bounds, and an old file's weight listed before the observation."""
    from onnx import helper

    nodes = [helper.make_node("Gemm", ["obs", "W"], ["h"], transB=1),
             helper.make_node("Selu", ["h"], ["s"], alpha=2.0, gamma=0.5), helper.make_node("Clip", ["s"], ["actions"])]
    path = _hand_built(tmp_path / "old.onnx", nodes, {"W": WEIGHT}, [1, NUM_OBS], inputs=("W",))
    graph, why_not = _on_device(path)
    assert why_not == ""
    x = torch.randn(4, NUM_OBS)
    with torch.inference_mode():
        np.testing.assert_allclose(graph(x).numpy(), _onnxruntime(path, x), atol=1e-5, rtol=1e-5)


def test_a_graph_bound_to_its_batch_goes_to_onnxruntime(tmp_path: Path) -> None:
    """An output that is a weight answers one row whatever the batch, and a bias shaped by a fixed batch of 4
    fails on any other: onnxruntime runs both, in chunks of their batch, the last one padded."""
    from onnx import helper

    constant = _hand_built(tmp_path / "constant.onnx", [helper.make_node("Identity", ["B"], ["actions"])],
                           {"B": np.ones((1, 12), np.float32)}, [1, NUM_OBS])
    assert _on_device(constant) == (None, "its torch ops answer 3 observations in shape (1, 12), not (3, 12)")
    bias = np.arange(48, dtype=np.float32).reshape(4, 12)
    gemm = helper.make_node("Gemm", ["obs", "W", "C"], ["actions"], transB=1)
    batch_bound = _hand_built(tmp_path / "batch4.onnx", [gemm], {"W": WEIGHT, "C": bias}, [4, NUM_OBS])
    graph, why_not = _on_device(batch_bound)
    assert graph is None and why_not.startswith("its torch ops fail on 12 observations (")
    x = torch.randn(6, NUM_OBS)  # a chunk of 4, and one of 2 padded to 4
    expected = x @ torch.from_numpy(WEIGHT).T + torch.from_numpy(bias)[[0, 1, 2, 3, 0, 1]]
    torch.testing.assert_close(_runner(check_victim(batch_bound), "cpu")(x), expected, atol=1e-5, rtol=1e-5)


def test_an_observation_without_a_batch_axis_fails_in_one_line(tmp_path: Path) -> None:
    from onnx import helper

    path = _hand_built(tmp_path / "flat.onnx", [helper.make_node("MatMul", ["W", "obs"], ["actions"])],
                       {"W": WEIGHT}, [NUM_OBS])
    with pytest.raises(UserError, match=r"takes observations of shape \[235\]; warpadv feeds \(N, D\)"):
        check_victim(path)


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
