"""The adversary's memory (issue 16): `--memory none` (an MLP on the current observation), `gru`
(rsl-rl-lib's RNNModel for actor and critic) or `history:K` (an MLP on the current observation plus
the K-1 previous frames of its proprioceptive and privileged columns, see ObservationHistory)."""

from __future__ import annotations

import torch

from ..errors import UserError
from ..learning.ppo import zero_where_done

MEMORY_HELP = "pass --memory none, gru or history:K with an integer K >= 2"
GRU_CFG = {"rnn_type": "gru", "rnn_hidden_dim": 256, "rnn_num_layers": 1}
"""RNNModel settings of a --memory gru actor and critic; a frozen GRU is rebuilt from its weights."""


def history_length(memory: str) -> int:
    """Observation frames a --memory value shows the adversary: K for history:K, else 1 (a GRU carries
    its past in its hidden state); one line naming the fix for a bad value."""
    if memory in ("none", "gru"):
        return 1
    kind, _, k = memory.partition(":")
    if kind != "history" or not k.isdigit() or int(k) < 2:
        raise UserError(f"--memory {memory!r} is not a memory option: {MEMORY_HELP} "
                        "(history:1 is the plain MLP, --memory none)")
    return int(k)


def recorded_memory(meta: dict) -> str:
    """The --memory a checkpoint was trained with (its infos); older checkpoints are all MLPs."""
    return meta.get("memory") or "none"


def check_memory(meta: dict, path, what: str, memory: str) -> None:
    """One line unless the checkpoint was trained with this --memory."""
    saved = recorded_memory(meta)
    if saved != memory:
        raise UserError(f"{what} checkpoint {path} was trained with --memory {saved}, but this task uses --memory "
                        f"{memory}: pass --memory {saved}, or a checkpoint trained with --memory {memory}")


def reset_hidden(model, dones: torch.Tensor) -> None:
    """Zero a frozen recurrent model's hidden state in the envs that ended, as rsl-rl's PPO does for its learner
    after each step (no step taken yet: the first forward starts from zeros)."""
    if model.rnn.hidden_state is not None:
        model.rnn.hidden_state = zero_where_done(model.rnn.hidden_state, dones)


class ObservationHistory:
    """The last `length` frames of an (envs, dim) observation, in a torch ring buffer on its device.

    An env that resets starts over: every one of its frames becomes its first observation of the new
    episode (as IsaacLab's CircularBuffer fills after a reset), so a fresh episode shows neither the
    last episode's past nor zeros, which the observation normalizer would read as a value."""

    def __init__(self, first: torch.Tensor, length: int):
        self.frames = first.unsqueeze(0).repeat(length, 1, 1)  # (length, envs, dim)
        self.newest = length - 1  # the slot of the latest frame: the same for every env, a host int
        # past()'s frame order for each slot of the latest frame, built once on the frames' device:
        # indexing by a Python list would copy a new index tensor to the device every step
        slots = torch.arange(length, device=first.device)
        self._orders = [(newest - slots[1:]) % length for newest in range(length)]

    def push(self, frame: torch.Tensor, reset: torch.Tensor | None = None) -> None:
        """Append this step's frame; envs where `reset` (bool, envs) is set (all when None) start over."""
        self.newest = (self.newest + 1) % len(self.frames)
        self.frames[self.newest] = frame
        fill = torch.ones_like(frame[:, 0], dtype=torch.bool) if reset is None else reset
        self.frames.copy_(torch.where(fill.view(1, -1, 1), frame.unsqueeze(0), self.frames))

    def past(self) -> torch.Tensor:
        """(envs, (length - 1) * dim): every frame but the latest, the most recent first."""
        return self.frames.index_select(0, self._orders[self.newest]).transpose(0, 1).flatten(1)
