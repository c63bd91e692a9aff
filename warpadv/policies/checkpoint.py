"""What an rsl-rl checkpoint holds, read without building anything, and the checks of it that the tasks'
validate() methods ask for before a simulator is built (each takes the widths and names it compares with).

rsl-rl's own fields hold the networks (actor, critic, RND), the optimizers and "iter", the last iteration it
finished. warpadv's ride in rsl-rl's `infos` slot, so rsl-rl's own loaders still read the file:
infos = {"task", "reward_weights", "memory" (the adversary's --memory), "attack" and "privileged" (the
adversary's action spaces and privileged blocks), "obs_groups", "env_state": {the terrain type and level of
every env, the CaT step counter and ramp length (the p_max progress), c_max}, "task_state": the task's own
(AttackTask: {"metric_history"}, its plateau stop's per-chunk means)}. learning/runner.py writes them and
learning/env_state.py the env state. RND's and the optimizers' states travel in PPO.save, the observation
normalizers inside the models.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from ..errors import UserError


def file_digest(path: str | Path) -> str:
    """A policy file's identity where reports and records name it: the first 16 hex digits of its sha-256."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def require_checkpoint(path: str | Path, what: str) -> Path:
    """The path, or a one-line error when no file is there."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{what} checkpoint {path} does not exist: pass the path of a model_*.pt file")
    return path


def load_checkpoint(path: str | Path, what: str) -> dict:
    """torch.load with one-line errors for a missing, unreadable or non-rsl-rl file."""
    path = require_checkpoint(path, what)
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means the same thing to the user
        raise UserError(f"{what} checkpoint {path} is not a readable torch checkpoint ({type(e).__name__})") from e
    if not isinstance(data, dict) or not isinstance(data.get("actor_state_dict"), dict):
        raise UserError(f"{what} checkpoint {path} is not an rsl-rl checkpoint (no actor_state_dict)")
    return data


def infos(data: dict) -> dict:
    """The checkpoint's warpadv metadata ({} for older files and other rsl-rl checkpoints)."""
    return data["infos"] if isinstance(data.get("infos"), dict) else {}


def mlp_dims(state: dict) -> list[int]:
    """[input, hidden..., output] widths of an rsl-rl MLPModel state dict ([] if it has no MLP); the input
    of an RNNModel (--memory gru) is its RNN's."""
    layers = sorted((k for k in state if k.startswith("mlp.") and k.endswith(".weight")),
                    key=lambda k: int(k.split(".")[1]))
    first = state.get("rnn.rnn.weight_ih_l0", state[layers[0]] if layers else None)
    return [int(first.shape[1]), *(int(state[k].shape[0]) for k in layers)] if layers else []


def recurrent_cfg(state: dict) -> dict:
    """RNNModel's rnn_* arguments, read from the weights of an actor's state dict; {} for an MLP."""
    if "rnn.rnn.weight_hh_l0" not in state:
        return {}
    hidden = int(state["rnn.rnn.weight_hh_l0"].shape[1])
    gates = int(state["rnn.rnn.weight_ih_l0"].shape[0]) // hidden
    return {"rnn_type": {3: "gru", 4: "lstm"}[gates], "rnn_hidden_dim": hidden,
            "rnn_num_layers": sum(k.startswith("rnn.rnn.weight_hh_l") for k in state)}


def check_networks(data: dict, path, what: str, actor: tuple[int, int], critic: int | None = None,
                    hidden: tuple | None = None) -> None:
    """One line unless the actor maps actor[0] -> actor[1] and, where given, the critic reads `critic`
    inputs and both have the `hidden` (actor, critic) layer sizes."""
    fix = ("pass a checkpoint trained with matching settings (--env.obs.blind, the attack spaces and "
           "privileged blocks, --ppo.actor-hidden/--ppo.critic-hidden)")
    got = mlp_dims(data["actor_state_dict"])
    if not got or (got[0], got[-1]) != actor:
        shown = f"{got[0]} observations to {got[-1]} actions" if got else "nothing (no MLP)"
        raise UserError(f"{what} checkpoint {path} maps {shown}, but this task needs {actor[0]} -> {actor[1]}: {fix}")
    if critic is None:
        return
    got_critic = mlp_dims(data.get("critic_state_dict") or {})
    if not got_critic or got_critic[0] != critic:
        raise UserError(f"{what} checkpoint {path} has a critic of {got_critic[:1] or 'no'} inputs, but this task's "
                        f"critic reads {critic}: {fix}")
    if hidden and (got[1:-1], got_critic[1:-1]) != (list(hidden[0]), list(hidden[1])):
        raise UserError(f"{what} checkpoint {path} has hidden layers {got[1:-1]} (actor) and {got_critic[1:-1]} "
                        f"(critic), but this task builds {list(hidden[0])} and {list(hidden[1])}: {fix}")


def check_task(data: dict, path, what: str, actor_group: str, name: str | None = None) -> None:
    """One line when the recorded task differs from `name` or its actor did not read `actor_group`."""
    meta = infos(data)
    if "task" not in meta:
        return  # an older file: its networks were checked, its task is unknown
    if name is not None and meta["task"] != name:
        raise UserError(f"{what} checkpoint {path} was trained by --task {meta['task']}, not {name}: resume it "
                        f"with --task {meta['task']}, or drop --resume to start {name} afresh")
    groups = meta.get("obs_groups", {}).get("actor")
    if groups != [actor_group]:
        raise UserError(f"{what} checkpoint {path} was trained by --task {meta['task']}, whose actor reads {groups}, "
                        f"not the {actor_group} observation: pass a checkpoint whose actor is the {actor_group} policy")
