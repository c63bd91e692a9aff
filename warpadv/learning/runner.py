"""rsl-rl-lib's OnPolicyRunner with a logger that does not sync with the host on every step.

The stock Logger gathers finished episodes with `nonzero()` and `.cpu()` each step, which stops the
CPU from queueing the next step while the GPU still runs this one. DeferredLogger keeps each step's
done mask and running sums on the device and gathers them once per iteration, just before logging,
together with the episode extras, which the stock log concatenates step by step.
Runner.save writes rsl-rl's checkpoint with warpadv's training state in its `infos` (policies/checkpoint.py).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils.logger import Logger

from ..files import torch_save_whole
from .env_state import env_state


class DeferredLogger(Logger):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._steps: list[tuple[torch.Tensor, torch.Tensor]] = []  # (done mask, stacked running sums)

    def _sums_and_buffers(self) -> tuple[list[torch.Tensor], list]:
        sums, buffers = [self.cur_reward_sum, self.cur_episode_length], [self.rewbuffer, self.lenbuffer]
        if self.cfg["algorithm"].get("rnd_cfg"):
            sums += [self.cur_ereward_sum, self.cur_ireward_sum]
            buffers += [self.erewbuffer, self.irewbuffer]
        return sums, buffers

    def process_env_step(self, rewards, dones, extras, intrinsic_rewards=None) -> None:
        if self.writer is None:
            return
        if "episode" in extras:
            self.ep_extras.append(extras["episode"])
        elif "log" in extras:
            self.ep_extras.append(extras["log"])
        if intrinsic_rewards is not None:
            self.cur_ereward_sum += rewards
            self.cur_ireward_sum += intrinsic_rewards
            self.cur_reward_sum += rewards + intrinsic_rewards
        else:
            self.cur_reward_sum += rewards
        self.cur_episode_length += 1
        done = dones.view(-1) > 0
        sums, _ = self._sums_and_buffers()
        self._steps.append((done, torch.stack(sums)))
        for s in sums:
            s.masked_fill_(done, 0.0)

    def flush(self) -> None:
        """Move the episodes finished since the last flush into the reward and length buffers (one sync)."""
        if not self._steps:
            return
        done = torch.stack([d for d, _ in self._steps])  # (steps, envs)
        sums = torch.stack([s for _, s in self._steps]).transpose(0, 1)  # (sums, steps, envs)
        finished = sums[:, done].cpu()  # step-major, as the stock logger appends them
        for buf, row in zip(self._sums_and_buffers()[1], finished):
            buf.extend(row.tolist())
        self._steps.clear()

    def gather_extras(self) -> None:
        """Each key's values of the iteration's steps as one tensor. rsl-rl's log concatenates them step by step (a
        copy and a cat per key and step: some 1,400 launches an iteration for 27 keys and 24 steps), then takes
        each key's mean; from one tensor per key it takes the same means."""
        if not self.ep_extras:
            return
        keys = list(dict.fromkeys(k for ep in self.ep_extras for k in ep))
        start = torch.empty(0, device=self.device)  # rsl-rl's: float32, so that ints and bools promote as there
        self.ep_extras = [{k: torch.cat([start, *(torch.as_tensor(ep[k], device=self.device).reshape(-1)
                                                  for ep in self.ep_extras if k in ep)]) for k in keys}]

    def log(self, *args, **kwargs) -> None:
        self.flush()
        self.gather_extras()
        super().log(*args, **kwargs)

    def init_logging_writer(self) -> None:
        if self.writer is None:  # learn() runs once per chunk: one writer, one events file, per run
            super().init_logging_writer()

    def stop_logging_writer(self) -> None:
        """learn() calls this after each chunk: only flush, so a run killed later loses nothing logged."""
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        """Close the run's (tensorboard) writer, after the last chunk."""
        if self.writer is not None:
            self.writer.close()
            self.writer = None


class Runner(OnPolicyRunner):
    """OnPolicyRunner with DeferredLogger and checkpoints that carry the training state; `meta`
    (task name, reward set) goes into every checkpoint's infos."""

    def __init__(self, env, train_cfg: dict, log_dir: str | None = None, device: str = "cpu",
                 meta: dict | None = None):
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.meta = meta or {}
        self.logger = DeferredLogger(
            log_dir=log_dir, cfg=self.cfg, env_cfg=self.env.cfg, num_envs=self.env.num_envs,
            is_distributed=self.is_distributed, gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank, device=self.device,
        )

    # The task's own state across --resume (AttackTask's plateau history): task_state, set by the task,
    # gives what to save; train.py puts the saved dict in resumed_task_state before task.prepare_runner.
    task_state: Callable[[], dict] | None = None
    resumed_task_state: dict | None = None
    _last_save: tuple[str, int] | None = None  # (path, iteration) of the last checkpoint written

    def save(self, path: str, infos: dict | None = None) -> None:
        """rsl-rl's checkpoint (models, optimizers, RND, iter) with the metadata, obs groups, env state and
        task state in `infos`; written to a temporary file and renamed, so a kill mid-save leaves no torn file.
        A chunk ends on a periodic save, which rsl-rl's final save would write again: that one is skipped."""
        if (path, self.current_learning_iteration) == self._last_save:
            return
        self._last_save = (path, self.current_learning_iteration)
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = {**self.meta, "obs_groups": self.cfg["obs_groups"], "env_state": env_state(self.env),
                          "task_state": self.task_state() if self.task_state else {},
                          "saved_unix": time.time(),  # a killed chunk's record ends here (campaign/chunks.py)
                          **(infos or {})}
        torch_save_whole(path, saved)  # a kill mid-save leaves the checkpoint before it whole
        self.logger.save_model(path, self.current_learning_iteration)
