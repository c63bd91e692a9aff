"""DeferredLogger must record exactly the episodes rsl-rl-lib's Logger records, in the same order;
Runner's checkpoints carry the training state in a file that rsl-rl's own runner reads."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils.logger import Logger
from tensordict import TensorDict

from warpadv.learning import runner as runner_module
from warpadv.learning.runner import DeferredLogger, Runner
from warpadv.simulation.config import EnvCfg
from warpadv.tasks import PPOCfg


def _logger(cls, num_envs: int, rnd: bool):
    cfg = {"algorithm": {"rnd_cfg": {"weight": 1.0} if rnd else None}, "num_steps_per_env": 5}
    logger = cls(log_dir=None, cfg=cfg, env_cfg={}, num_envs=num_envs, is_distributed=False, gpu_world_size=1,
                 gpu_global_rank=0, device="cpu")
    logger.writer = object()  # both only book-keep when a writer exists; nothing is written here
    return logger


@pytest.mark.parametrize("rnd", [False, True])
def test_deferred_logger_matches_the_stock_logger(rnd: bool) -> None:
    n = 7
    stock, deferred = _logger(Logger, n, rnd), _logger(DeferredLogger, n, rnd)
    g = torch.Generator().manual_seed(3)
    for iteration in range(3):
        for _ in range(5):
            rewards = torch.randn(n, generator=g)
            dones = (torch.rand(n, generator=g) < 0.3).float()
            intrinsic = torch.rand(n, generator=g) if rnd else None
            extras = {"log": {"/x": rewards.mean()}}
            stock.process_env_step(rewards, dones, extras, intrinsic)
            deferred.process_env_step(rewards, dones, extras, intrinsic)
        if iteration == 0:  # nothing is gathered (no host sync) before the flush
            assert len(deferred.rewbuffer) == 0 < len(stock.rewbuffer)
        deferred.flush()
        names = ["rewbuffer", "lenbuffer"] + (["erewbuffer", "irewbuffer"] if rnd else [])
        for name in names:
            assert list(getattr(deferred, name)) == pytest.approx(list(getattr(stock, name)))
        torch.testing.assert_close(deferred.cur_reward_sum, stock.cur_reward_sum)
        torch.testing.assert_close(deferred.cur_episode_length, stock.cur_episode_length)
    assert len(deferred.ep_extras) == len(stock.ep_extras) == 15


class _Scalars:
    """A writer that keeps what add_scalar was given."""

    def __init__(self):
        self.scalars: dict[str, float] = {}

    def add_scalar(self, key, value, step) -> None:
        self.scalars[key] = float(value)


def test_deferred_log_writes_the_stock_logs_extras() -> None:
    """Scalars, 0-d and 1-d tensors, ints and bools, keys missing from some steps: the same means, bit for bit."""
    n = 4
    stock, deferred = _logger(Logger, n, False), _logger(DeferredLogger, n, False)
    g = torch.Generator().manual_seed(5)
    for step in range(6):
        extras = {"log": {"/a": torch.rand((), generator=g), "/b": torch.rand(3, generator=g),
                          "/count": torch.tensor(step), "/flag": torch.tensor(step % 2 == 0), "len": 0.1 * step,
                          **({"/sometimes": torch.rand((), generator=g)} if step % 3 else {})}}
        for logger in (stock, deferred):
            logger.process_env_step(torch.zeros(n), torch.zeros(n), copy.deepcopy(extras))
    for logger in (stock, deferred):
        logger.writer = _Scalars()
        logger.log(it=0, start_it=0, total_it=1, collect_time=1.0, learn_time=1.0, loss_dict={}, learning_rate=1e-3,
                   action_std=torch.ones(2), rnd_weight=None)
    assert deferred.writer.scalars == stock.writer.scalars
    assert {"/a", "/b", "/count", "/flag", "/sometimes", "Episode/len"} <= stock.writer.scalars.keys()


class _StandInEnv(VecEnv):
    """The few attributes that the runner and warpadv/learning/env_state.py read, without a simulator."""

    num_envs, num_actions, max_episode_length, device = 3, 2, 8, "cpu"

    def __init__(self):
        self.cfg = EnvCfg()
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long)
        self.terrain_type, self.terrain_level = torch.tensor([0, 2, 4]), torch.tensor([3, 5, 1])
        self.common_step_counter, self.c_max = 7, torch.tensor([0.5, 50.0])

    def get_observations(self) -> TensorDict:
        return TensorDict({"policy": torch.randn(self.num_envs, 4)}, batch_size=[self.num_envs])

    def step(self, actions):
        self.common_step_counter += 1
        return self.get_observations(), torch.randn(self.num_envs), torch.zeros(self.num_envs), {}


def test_runner_checkpoints_carry_the_training_state_and_rsl_rl_reads_them(tmp_path) -> None:
    cfg = PPOCfg(num_steps_per_env=4, save_interval=1, actor_hidden=(8,), critic_hidden=(8,), num_mini_batches=1,
                 num_learning_epochs=1).runner_cfg({"actor": ["policy"], "critic": ["policy"]})
    runner = Runner(_StandInEnv(), cfg, log_dir=str(tmp_path), meta={"task": "stand_in", "reward_weights": "tuned"})
    runner.learn(2)
    runner.current_learning_iteration += 1
    runner.learn(1)  # a second chunk, as train._learn runs them
    runner.logger.close()
    events = [p for p in tmp_path.iterdir() if p.name.startswith("events.out.tfevents")]
    assert len(events) == 1  # one writer for the run, not one per chunk
    assert sorted(p.name for p in tmp_path.glob("model_*")) == ["model_0.pt", "model_1.pt", "model_2.pt"]  # no .tmp
    stock = OnPolicyRunner(_StandInEnv(), copy.deepcopy(cfg), log_dir=None)
    infos = stock.load(str(tmp_path / "model_2.pt"))
    assert stock.current_learning_iteration == 2
    assert infos["task"] == "stand_in" and infos["reward_weights"] == "tuned"
    assert infos["obs_groups"] == {"actor": ["policy"], "critic": ["policy"]}
    state = infos["env_state"]
    assert state["terrain_level"].tolist() == [3, 5, 1] and state["terrain_type"].tolist() == [0, 2, 4]
    assert state["common_step_counter"] == 7 + 3 * 4 and state["c_max"].tolist() == [0.5, 50.0]


def test_a_chunk_writes_its_last_checkpoint_once(tmp_path, monkeypatch) -> None:
    """rsl-rl saves model_N.pt periodically and again at the end of learn(); the second write is skipped."""
    cfg = PPOCfg(num_steps_per_env=4, save_interval=2, actor_hidden=(8,), critic_hidden=(8,), num_mini_batches=1,
                 num_learning_epochs=1).runner_cfg({"actor": ["policy"], "critic": ["policy"]})
    runner = Runner(_StandInEnv(), cfg, log_dir=str(tmp_path), meta={"task": "stand_in"})
    written = []
    monkeypatch.setattr(runner_module, "torch_save_whole", lambda path, obj: written.append(Path(path).name))
    runner.learn(3)  # iterations 0-2: periodic saves at 0 and 2, then the final save of 2 again
    runner.logger.close()
    assert written == ["model_0.pt", "model_2.pt"]
