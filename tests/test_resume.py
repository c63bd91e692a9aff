"""Exact resume (issue 13, part 3): a checkpoint carries the curriculum and CaT state, a resumed run
continues them, chunked learning learns what one learn() call learns, a killed run loses no
checkpoint, and a bad checkpoint fails with one line before any simulator is built."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from warpadv.errors import UserError
from warpadv.learning import train as train_module
from warpadv.learning.train import train
from warpadv.policies.checkpoint import load_checkpoint
from warpadv.learning.env_state import env_state, levels_by_type, restore_env_state
from warpadv.simulation.config import EnvCfg, ObsCfg, TerminationCfg
from warpadv.tasks import AttackTask, FinetuneTask, LocomotionTask, PPOCfg

ROOT = Path(__file__).resolve().parent.parent
POLICIES = ROOT / "assets" / "policies"


# ---------------------------------------------------------------- restoring, on a stand-in env (no Warp)
def _stand_in(types: list[int], levels: list[int]) -> SimpleNamespace:
    env = SimpleNamespace(num_envs=len(levels), device="cpu", seed=0, cfg=EnvCfg(), common_step_counter=0,
                          terrain_type=torch.tensor(types), terrain_level=torch.tensor(levels),
                          c_max=torch.tensor([0.5, 50.0]), resets=0)
    env.reset = lambda: setattr(env, "resets", env.resets + 1)
    return env


def _saved(types: list[int], levels: list[int]) -> dict:
    saved = _stand_in(types, levels)
    saved.common_step_counter, saved.c_max = 480, torch.tensor([0.25, 20.0])
    saved.cfg = EnvCfg(terminations=TerminationCfg(stochastic=True, p_max_steps=960))
    return env_state(saved)


def test_restore_puts_back_every_envs_tile_and_the_cat_state() -> None:
    env = _stand_in([0, 0, 0, 0], [1, 1, 1, 1])
    env.cfg = EnvCfg(terminations=TerminationCfg(stochastic=True))
    line = restore_env_state(env, _saved([0, 1, 2, 4], [5, 7, 9, 2]))
    assert env.terrain_type.tolist() == [0, 1, 2, 4] and env.terrain_level.tolist() == [5, 7, 9, 2]
    assert env.common_step_counter == 480 and env.cfg.terminations.p_max_steps == 960
    assert env.c_max.tolist() == [0.25, 20.0] and env.resets == 1  # respawned on the restored tiles
    assert "\n" not in line and "restored" in line and "step 480 of 960" in line
    # a longer ramp given (a finished finetune extended): the step counter stays, p_max falls back along it
    line = restore_env_state(env, _saved([0, 1, 2, 4], [5, 7, 9, 2]), p_max_steps=1920)
    assert env.common_step_counter == 480 and env.cfg.terminations.p_max_steps == 1920
    assert "step 480 of 1920 (the checkpoint's ramp: 960)" in line


def test_restore_onto_another_env_count_draws_levels_per_terrain_type() -> None:
    env = _stand_in([0, 1, 0, 1, 3, 3], [0] * 6)
    line = restore_env_state(env, _saved([0, 0, 1, 1], [3, 4, 8, 9]))
    assert env.terrain_type.tolist() == [0, 1, 0, 1, 3, 3]  # this run's own types are kept
    assert set(env.terrain_level[[0, 2]].tolist()) <= {3, 4} and set(env.terrain_level[[1, 3]].tolist()) <= {8, 9}
    assert set(env.terrain_level[4:].tolist()) <= {3, 4, 8, 9}  # no saved env of type 3: all saved levels
    assert "mapped onto 6" in line and "\n" not in line
    g = torch.Generator().manual_seed(0)
    many = levels_by_type(torch.tensor([2, 2]), torch.tensor([1, 7]), torch.full((4000,), 2), g)
    assert abs(many.float().mean().item() - 4.0) < 0.2  # the saved distribution, not a fresh one


def test_a_checkpoint_without_state_says_the_curriculum_starts_fresh() -> None:
    env = _stand_in([0, 1], [2, 3])
    line = restore_env_state(env, None)
    assert "start fresh" in line and env.resets == 0 and env.terrain_level.tolist() == [2, 3]


# ---------------------------------------------------------------- N + N against 2N on the real env
N = 2  # save_interval: chunks end on rsl-rl's periodic checkpoints, at multiples of N


def _finetune(log_dir: Path, **kwargs) -> FinetuneTask:
    # 0.5 s episodes: robots finish episodes within the few iterations, so their terrain levels move
    env = EnvCfg(terminations=TerminationCfg(stochastic=True, episode_s=0.5))
    kwargs = {"iterations": 2 * N + 1, "ppo": PPOCfg(save_interval=N), **kwargs}
    return FinetuneTask(device="cpu", num_envs=4, env=env, log_dir=str(log_dir), victim=str(POLICIES / "locomotion.pt"),
                        adversary=str(POLICIES / "adversary.pt"), **kwargs)


def _curve(log_dir: Path, tag: str) -> dict[int, float]:
    events = EventAccumulator(str(log_dir))
    events.Reload()
    return {e.step: e.value for e in events.Scalars(tag)}


def test_chunks_and_a_resume_learn_what_one_straight_run_learns(tmp_path: Path, monkeypatch) -> None:
    straight = train(_finetune(tmp_path / "straight"))  # learns in 2 chunks
    one_call = train(_finetune(tmp_path / "one_call", ppo=PPOCfg(save_interval=100)))  # one learn() call
    final = [torch.load(s["checkpoint"], weights_only=False) for s in (straight, one_call)]
    for key in ("actor_state_dict", "critic_state_dict"):  # chunking changes nothing, bit for bit
        for name, value in final[0][key].items():
            assert torch.equal(value, final[1][key][name]), name

    restored = {}

    def spy(env, state, p_max_steps=0):
        line = restore_env_state(env, state, p_max_steps)
        restored.update(env_state(env), line=line)
        return line

    monkeypatch.setattr(train_module, "restore_env_state", spy)
    # The finetune numbers on from the victim's iteration: resume from the end of the first chunk
    first = straight["start_iteration"]
    cut = first + N - first % N
    done = cut - first + 1
    resume_from = tmp_path / "straight" / f"model_{cut}.pt"
    # --iterations: what is left; the p_max ramp is the checkpoint's, whatever this chunk's length
    resumed = train(_finetune(tmp_path / "resumed", iterations=2 * N + 1 - done, resume=str(resume_from)))
    saved = load_checkpoint(resume_from, "--resume")["infos"]["env_state"]
    assert torch.equal(restored["terrain_level"], saved["terrain_level"])
    assert torch.equal(restored["terrain_type"], saved["terrain_type"])
    num_levels = EnvCfg().terrain.num_levels
    assert torch.equal(torch.bincount(restored["terrain_level"], minlength=num_levels),
                       torch.bincount(saved["terrain_level"], minlength=num_levels))
    assert restored["common_step_counter"] == saved["common_step_counter"] == done * 24
    assert restored["p_max_steps"] == (2 * N + 1) * 24 and torch.equal(restored["c_max"], saved["c_max"])
    last = first + 2 * N
    assert resumed["start_iteration"] == cut + 1 and Path(resumed["checkpoint"]).name == f"model_{last}.pt"

    # p_max is a function of the step counter: the resumed curve is the straight one exactly
    p_straight, p_resumed = _curve(tmp_path / "straight", "/cat/p_max"), _curve(tmp_path / "resumed", "/cat/p_max")
    assert sorted(p_resumed) == list(range(cut + 1, last + 1))
    assert all(p_resumed[i] == pytest.approx(p_straight[i], abs=1e-6) for i in p_resumed)
    # The terrain levels start equal; after the resume the RNG streams differ (the robots respawn),
    # so "within noise" is: each iteration's mean level within 1 level of the straight run's. A fresh
    # curriculum (the old resume) would restart at U{0..max_init_level}, whatever the run had reached.
    lv_straight = _curve(tmp_path / "straight", "/curriculum/terrain_level")
    lv_resumed = _curve(tmp_path / "resumed", "/curriculum/terrain_level")
    assert all(abs(lv_resumed[i] - lv_straight[i]) <= 1.0 for i in lv_resumed), (lv_straight, lv_resumed)
    assert resumed["p_max_end"] == pytest.approx(straight["p_max_end"])


def test_a_resumed_attack_continues_its_plateau_history(tmp_path: Path) -> None:
    """Stage II's plateau history rides in the checkpoint, so a resume does not restart the stop rule's windows."""
    def attack(log_dir: str, **kwargs) -> AttackTask:
        task = AttackTask(device="cpu", num_envs=2, force_only=True, log_dir=str(tmp_path / log_dir), **kwargs)
        task.ppo = PPOCfg(save_interval=2, num_steps_per_env=4, num_learning_epochs=1, num_mini_batches=1)
        return task

    first = attack("first", iterations=4)  # chunks: iterations 0-2 (model_2), then 3 (model_3)
    train(first)
    history = [load_checkpoint(tmp_path / "first" / f"model_{i}.pt", "--resume")["infos"]["task_state"]
               ["metric_history"] for i in (2, 3)]
    assert history[0] == first._metric_history[:1] and len(history[1]) == 2  # each with its own chunk's mean
    resumed = attack("resumed", iterations=2, resume=str(tmp_path / "first" / "model_2.pt"))
    train(resumed)  # iterations 3-4: one chunk, which ends the run (no stop_reason call)
    assert resumed._metric_history == history[0]  # continued from the checkpoint, not started empty
    after = load_checkpoint(tmp_path / "resumed" / "model_4.pt", "--resume")["infos"]["task_state"]
    assert after["metric_history"][:1] == history[0] and len(after["metric_history"]) == 2


@dataclass
class _StopsAfterAChunk(LocomotionTask):
    def stop_reason(self, runner) -> str | None:
        return "enough for this test"


def test_a_killed_run_resumes_from_its_newest_checkpoint(tmp_path: Path, capsys) -> None:
    log_dir = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "scripts" / "train.py"), "--task", "locomotion", "--device", "cpu",
         "--num-envs", "4", "--iterations", "1000", "--ppo.save-interval", "1", "--env.terminations.episode-s", "0.5",
         "--log-dir", str(log_dir)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 600
    while not list(log_dir.glob("model_*.pt")):
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert time.time() < deadline
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)  # after its first periodic checkpoint, before the next one
    proc.wait()
    saved = {int(p.stem.split("_")[1]): load_checkpoint(p, "--resume") for p in log_dir.glob("model_*.pt")}
    for it, data in saved.items():  # every checkpoint it wrote is whole, and says which iteration it is
        assert data["iter"] == it and data["infos"]["task"] == "locomotion" and "env_state" in data["infos"]
    newest = max(saved)
    # The resumed run also shows a task's stop reason ending training after the chunk that gave it.
    task = _StopsAfterAChunk(device="cpu", num_envs=4, iterations=10, resume=str(log_dir / f"model_{newest}.pt"),
                             ppo=PPOCfg(save_interval=1), env=EnvCfg(terminations=TerminationCfg(episode_s=0.5)),
                             log_dir=str(tmp_path / "r"))
    summary = train(task)
    assert summary["start_iteration"] == newest + 1 and summary["iterations"] == 2  # the first chunk: 2 iterations
    assert Path(summary["checkpoint"]).name == f"model_{newest + 2}.pt" and Path(summary["checkpoint"]).is_file()
    written = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["stop_reason"] == written["stop_reason"] == "enough for this test"
    assert "stopped after iteration" in capsys.readouterr().out
    # A stage killed after its final save resumes for 0 iterations: its summary names that checkpoint, no new one.
    last = summary["checkpoint"]
    done = train(dataclasses.replace(task, iterations=0, resume=last))
    assert (done["checkpoint"], done["start_iteration"], done["iterations"]) == (last, newest + 3, 0)
    assert max(int(p.stem[6:]) for p in (tmp_path / "r").glob("model_*.pt")) == int(Path(last).stem[6:])


# ---------------------------------------------------------------- validation, before any env is built
@pytest.fixture
def no_env(monkeypatch):
    def build(*args):
        raise AssertionError("the env was built before the checkpoint was checked")

    for cls in (LocomotionTask, AttackTask, FinetuneTask):
        monkeypatch.setattr(cls, "make_env", build)


def _variant(tmp_path: Path, source: str, name: str, infos: dict | None = None, actor_inputs: int | None = None) -> str:
    data = torch.load(POLICIES / source, map_location="cpu", weights_only=False)
    if infos is not None:
        data["infos"] = infos
    if actor_inputs is not None:
        data["actor_state_dict"]["mlp.0.weight"] = torch.zeros(512, actor_inputs)
    torch.save(data, tmp_path / name)
    return str(tmp_path / name)


def _garbage(tmp_path: Path) -> str:
    (tmp_path / "g.pt").write_bytes(b"not a checkpoint")
    return str(tmp_path / "g.pt")


def _not_rsl_rl(tmp_path: Path) -> str:
    torch.save({"model": 1}, tmp_path / "n.pt")
    return str(tmp_path / "n.pt")


WALKER = {"actor": ["policy"], "critic": ["critic"]}
BLIND = EnvCfg(obs=ObsCfg(blind=True))
BAD_CHECKPOINTS = {  # case: (write the file, the task given it, what the one line says)
    "garbage": (_garbage, lambda p: LocomotionTask(resume=p), "is not a readable torch checkpoint"),
    "not rsl-rl": (_not_rsl_rl, lambda p: LocomotionTask(resume=p), "is not an rsl-rl checkpoint"),
    "wrong task": (lambda d: _variant(d, "locomotion.pt", "f.pt", {"task": "finetune", "obs_groups": WALKER}),
                   lambda p: LocomotionTask(resume=p), "was trained by --task finetune, not locomotion"),
    "blind for a sighted task": (lambda d: _variant(d, "locomotion.pt", "b.pt", actor_inputs=45),
                                 lambda p: LocomotionTask(resume=p), "maps 45 observations to 12 actions, but this "
                                 "task needs 235 -> 12"),
    "sighted for a blind task": (lambda d: str(POLICIES / "locomotion.pt"),
                                 lambda p: LocomotionTask(resume=p, env=BLIND), "needs 45 -> 12"),
    "adversary of other blocks": (lambda d: str(POLICIES / "adversary.pt"),
                                  lambda p: FinetuneTask(adversary=p, privileged=False), "maps 259 observations"),
    "victim of another reward set": (
        lambda d: _variant(d, "locomotion.pt", "v.pt", {"task": "locomotion", "obs_groups": WALKER,
                                                         "reward_weights": "paper"}),
        lambda p: FinetuneTask(victim=p, reward_weights="tuned"), "was trained with --reward-weights paper"),
}


@pytest.mark.parametrize("case", BAD_CHECKPOINTS)
def test_a_bad_checkpoint_fails_in_a_second_with_one_line(case: str, tmp_path: Path, no_env) -> None:
    write, make_task, message = BAD_CHECKPOINTS[case]
    task = make_task(write(tmp_path))
    task.device, task.log_dir = "cpu", str(tmp_path / "log")
    start = time.perf_counter()
    with pytest.raises(UserError) as err:
        train(task)
    assert time.perf_counter() - start < 2.0
    assert message in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "log").exists()  # nothing written either


def test_a_finetune_takes_its_walkers_reward_set_unless_told(tmp_path: Path) -> None:
    """Stages I and III share Eq. 5's rewards, so a finetune defaults to the set its checkpoint records."""
    def walker(name: str, reward_set: str | None) -> str:
        return _variant(tmp_path, "locomotion.pt", name, {"task": "locomotion", "obs_groups": WALKER} |
                        ({"reward_weights": reward_set} if reward_set else {}))
    paper, tuned, unrecorded = walker("p.pt", "paper"), walker("t.pt", "tuned"), walker("u.pt", None)
    assert FinetuneTask(victim=paper).reward_weights == "paper"
    assert FinetuneTask(victim=paper).env.rewards.feet_air_time == 1.0  # Table II's weight, resolved
    assert FinetuneTask(victim=tuned).reward_weights == "tuned"
    assert FinetuneTask(victim=unrecorded).reward_weights == "tuned"
    assert FinetuneTask(victim=tuned, resume=paper).reward_weights == "paper"  # a resumed finetune: its own set
    assert FinetuneTask(victim=paper, reward_weights="tuned").reward_weights == "tuned"  # validate() then refuses
