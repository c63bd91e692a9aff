"""Frozen policies rebuilt from rsl-rl checkpoints, and the shipped ones."""

from __future__ import annotations

from pathlib import Path

import torch
from rsl_rl.models import MLPModel, RNNModel
from tensordict import TensorDict

from ..errors import UserError
from .checkpoint import load_checkpoint, mlp_dims, recurrent_cfg, require_checkpoint

POLICY_DIR = Path(__file__).resolve().parents[2] / "assets" / "policies"
SHIPPED = {"victim": POLICY_DIR / "locomotion.pt", "adversary": POLICY_DIR / "adversary.pt",
           "finetuned": POLICY_DIR / "finetuned.pt"}
"""The shipped policies by role; `paper.py ship` writes them from a campaign (the finetune: Ours' row of Table V)."""
HOW_TO_MAKE = {
    "victim": "python scripts/train.py --task locomotion",
    "adversary": "python scripts/train.py --task attack",
    "finetuned": "python scripts/train.py --task finetune",
}


def resolve_policy_path(path: str | None, role: str) -> Path:
    """The given checkpoint, or the shipped one for `role`; a one-line error when neither exists."""
    if path is not None:
        return require_checkpoint(path, f"--{role}")
    if not SHIPPED[role].is_file():
        raise UserError(f"no --{role} given and no shipped {role} policy at {SHIPPED[role]}: make one with "
                        f"`{HOW_TO_MAKE[role]}` and pass --{role} <log dir>/model_<N>.pt")
    return SHIPPED[role]


def load_frozen_policy(path: Path, obs: TensorDict, obs_group: str, num_actions: int, role: str) -> MLPModel:
    """Rebuild the actor stored in `path` (its layer sizes are read from the weights) for inputs
    obs[obs_group], frozen, in eval mode, on the device of the observations."""
    state = load_checkpoint(path, f"--{role}")["actor_state_dict"]
    rnn = recurrent_cfg(state)  # {} for an MLP; a --memory gru adversary reads its input through the GRU
    dims = mlp_dims(state)
    in_dim, out_dim = dims[0], dims[-1]
    want_in = obs[obs_group].shape[-1]
    if (in_dim, out_dim) != (want_in, num_actions):
        raise UserError(f"--{role} checkpoint {path} maps {in_dim} observations to {out_dim} actions, but this "
                        f"task's {role} needs {want_in} -> {num_actions}: pass a {role} trained with matching "
                        "settings (for example the same --env.obs.blind and attack spaces)")
    has_dist = any(k.startswith("distribution.") for k in state)
    model = (RNNModel if rnn else MLPModel)(
        obs, {"actor": [obs_group]}, "actor", num_actions, **rnn,
        hidden_dims=dims[1:-1],
        obs_normalization="obs_normalizer._mean" in state,
        distribution_cfg={"class_name": "GaussianDistribution"} if has_dist else None,
    )
    model.load_state_dict(state)
    model.eval().requires_grad_(False)
    return model.to(obs[obs_group].device)


@torch.inference_mode()
def act(policy: MLPModel, obs: TensorDict) -> torch.Tensor:
    return policy(obs)
