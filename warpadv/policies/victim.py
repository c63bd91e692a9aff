"""A frozen victim policy from any file a VictimSpec describes (rsl-rl checkpoint, TorchScript or ONNX),
checked against the spec before any simulator is built, and run in our env through the spec's layout.

In the step loop the adapter is three torch ops on the device: a gather of our actor view into the
policy's input order (a precomputed index), a multiply by the policy's scale over ours and a clamp, then
a gather of the actions back into our joint order. The rsl-rl and TorchScript paths never leave the
device, nor does an ONNX graph of MLP ops (what MLP exporters write): it runs as torch ops on the device
at any batch (.onnx_graph). Any other ONNX graph runs in onnxruntime on the cpu, as it says in one line:
each step copies the observation to the host and the actions back, one host round trip (a sync) per step
on cuda, in chunks of the file's batch where it is fixed (rsl-rl's and IsaacLab's exporters fix it at 1:
one session call per env and step), so export a dynamic batch axis, or pass the TorchScript file.
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from ..errors import UserError
from ..simulation.config import EnvCfg, ObsCfg
from .checkpoint import load_checkpoint, mlp_dims, require_checkpoint
from .frozen import load_frozen_policy
from .onnx_graph import onnx_on_device, onnxruntime_runner
from .victim_spec import VictimSpec, resolve_spec

NUM_ACTIONS = 12


def file_format(path: Path, spec: VictimSpec) -> str:
    if spec.file_format != "auto":
        return spec.file_format
    if path.suffix == ".onnx":
        return "onnx"
    if zipfile.is_zipfile(path) and any(n.endswith("/constants.pkl") for n in zipfile.ZipFile(path).namelist()):
        return "torchscript"  # torch.save archives have no constants.pkl; TorchScript archives do
    return "rsl_rl"


def _onnx_session(path: Path):
    try:
        import onnxruntime
    except ImportError as e:
        raise UserError(f"--victim {path} is ONNX, which needs onnxruntime: pip install onnxruntime") from e
    try:
        session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime's own error types (invalid graph, no kernel for an op or dtype)
        raise UserError(f"--victim {path}: onnxruntime cannot load it: {(str(e).splitlines() or [''])[0]}") from e
    if len(session.get_inputs()) != 1:
        names = [i.name for i in session.get_inputs()]
        raise UserError(f"--victim {path} has {len(names)} inputs {names}; warpadv feeds one observation tensor: "
                        "export the policy with a single (N, D) input")
    if len(session.get_inputs()[0].shape) != 2:
        raise UserError(f"--victim {path} takes observations of shape {session.get_inputs()[0].shape}; warpadv feeds "
                        "(N, D): export the policy with a batch axis")
    if session.get_inputs()[0].type != "tensor(float)":
        raise UserError(f"--victim {path} takes {session.get_inputs()[0].type} observations; warpadv feeds float32: "
                        "export the policy in float32")
    return session


def _torchscript_width(module: torch.jit.ScriptModule, candidates: list[int]) -> int:
    """The first candidate width the module runs on, else the width of its first weight matrix."""
    for width in candidates:
        try:
            module(torch.zeros(1, width))
            return width
        except RuntimeError:
            continue
    return next(int(v.shape[-1]) for v in module.state_dict().values() if v.ndim == 2)


def _width(path: Path, fmt: str, candidates: list[int]) -> tuple[int, int]:
    """(inputs, outputs) of the policy in `path` (a TorchScript file is probed at the `candidates` widths)."""
    if fmt == "onnx":
        session = _onnx_session(path)
        dims = session.get_inputs()[0].shape[-1], session.get_outputs()[0].shape[-1]
        if not all(isinstance(d, int) for d in dims):
            raise UserError(f"--victim {path} has symbolic feature widths {dims}: export it with fixed ones")
        return dims
    if fmt == "torchscript":
        module = torch.jit.load(str(path), map_location="cpu")
        with torch.inference_mode():
            width = _torchscript_width(module, candidates)
            return width, int(module(torch.zeros(1, width)).shape[-1])
    state = load_checkpoint(path, "--victim")["actor_state_dict"]
    if "rnn.rnn.weight_hh_l0" in state:  # its hidden state would never be reset where episodes end
        raise UserError(f"--victim checkpoint {path} has a recurrent actor, but warpadv expects an MLP victim: "
                        "recurrent victims are not supported yet (export the policy with its state handling)")
    dims = mlp_dims(state)
    if not dims:
        raise UserError(f"--victim checkpoint {path} has no MLP actor: pass an rsl-rl MLPModel checkpoint")
    return dims[0], dims[-1]


@dataclass(frozen=True)
class VictimFile:
    """A victim file checked against its spec: what the env must hide and how wide the policy is."""

    path: Path
    spec: VictimSpec
    format: str
    blind: bool
    """It reads the spec's terms without lin vel and height scan (our asymmetric blind actor)."""

    @property
    def width(self) -> int:
        return self.spec.input_width(ObsCfg(blind=self.blind))


def check_victim(path: str | Path, spec: str | VictimSpec = "warpadv", obs: ObsCfg | None = None) -> VictimFile:
    """The victim at `path` under `spec`, or one line naming expected and actual widths. A policy whose width
    is the spec's minus lin vel and height scan runs blind, unless `obs` (the env's) fixes the actor view."""
    path = require_checkpoint(path, "--victim")
    spec = resolve_spec(spec)
    fmt = file_format(path, spec)
    full, blind = spec.input_width(ObsCfg()), spec.input_width(ObsCfg(blind=True))
    allowed = [spec.input_width(obs)] if obs is not None else [full, blind]
    width, actions = _width(path, fmt, allowed)
    if width not in allowed or actions != NUM_ACTIONS:
        terms = ", ".join(t.name for t in spec.terms)
        raise UserError(f"--victim {path} ({fmt}) maps {width} observations to {actions} actions, but --victim-spec "
                        f"{spec.name} ({terms}) expects {' or '.join(map(str, dict.fromkeys(allowed)))} -> "
                        f"{NUM_ACTIONS}: pass the spec the policy was trained with")
    return VictimFile(path, spec, fmt, blind=width == blind and width != full if obs is None else obs.blind)


def _runner(victim: VictimFile, device: str) -> Callable[[torch.Tensor], torch.Tensor]:
    """The policy as a function of its own (N, D) input."""
    if victim.format == "onnx":
        session = _onnx_session(victim.path)
        graph, why_not = onnx_on_device(victim.path, device, session)
        if graph is not None:
            return graph
        print(f"--victim {victim.path}: {why_not}, so onnxruntime runs it on the cpu, a host round trip per step")
        return onnxruntime_runner(session)
    if victim.format == "torchscript":
        return torch.jit.load(str(victim.path), map_location=device).eval()
    obs = TensorDict({"policy": torch.zeros(1, victim.width, device=device)}, batch_size=[1])
    model = load_frozen_policy(victim.path, obs, "policy", NUM_ACTIONS, "victim")
    return lambda x: model(TensorDict({"policy": x}, batch_size=[x.shape[0]]))


class VictimPolicy:
    """Our env's actor observation (a TensorDict's "policy") -> the victim's actions in our joint order."""

    def __init__(self, victim: VictimFile, obs: ObsCfg, policy_col: np.ndarray, device: str):
        source, gain, clip = victim.spec.observation_map(obs, policy_col)
        self.source = torch.as_tensor(source, dtype=torch.long, device=device)
        self.gain = torch.as_tensor(gain, device=device)
        self.clip = torch.as_tensor(clip, device=device)
        self.to_ours = torch.as_tensor(np.argsort(victim.spec.joint_index), dtype=torch.long, device=device)
        self.run = _runner(victim, device)

    def __call__(self, obs: TensorDict) -> torch.Tensor:
        x = obs["policy"][:, self.source] * self.gain
        with torch.inference_mode():
            return self.run(torch.clamp(x, -self.clip, self.clip))[:, self.to_ours]


def victim_env_cfg(victim: VictimFile, cfg: EnvCfg) -> EnvCfg:
    """The env config that runs `victim`: its spec's robot, blind when the policy is."""
    cfg = victim.spec.env_cfg(cfg)
    return replace(cfg, obs=replace(cfg.obs, blind=victim.blind))
