"""End-to-end cpu training of all three stages, resume, task extension, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import pytest
import torch
import tyro

from warpadv.learning.train import train
from warpadv.simulation.config import EnvCfg, ObsCfg, RewardCfg, TerminationCfg
from warpadv.tasks import AttackTask, FinetuneTask, LocomotionTask

ROOT = Path(__file__).resolve().parent.parent


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "train.py"), *args],
                          capture_output=True, text=True, cwd=ROOT)


@pytest.fixture(scope="module")
def victim(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("loco")
    # 0.5 s episodes, so time-outs end some within the 48 steps and the episode statistics exist
    result = run_cli("--task", "locomotion", "--device", "cpu", "--num-envs", "4", "--iterations", "2",
                     "--env.terminations.episode-s", "0.5", "--log-dir", str(out))
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads((out / "summary.json").read_text())


def test_locomotion_summary(victim: dict) -> None:
    assert victim["task"] == "locomotion" and victim["device"] == "cpu" and victim["num_envs"] == 4
    assert victim["obs_dims"] == {"policy": 235, "critic": 259} and victim["action_dim"] == 12
    assert victim["iterations"] == 2 and victim["env_steps_per_s"] > 0
    assert victim["setup_s"] > 0  # the env build before the first iteration, apart from the training wall time
    assert victim["mean_episode_length"] > 0 and victim["termination_mode"] == "hard"
    ckpt = Path(victim["checkpoint"])
    assert ckpt.is_file() and (ckpt.parent / "task.json").is_file()
    assert any(p.name.startswith("events.out.tfevents") for p in ckpt.parent.iterdir())


def test_resume_continues_the_iteration_count(victim: dict, tmp_path: Path, capsys) -> None:
    summary = train(LocomotionTask(device="cpu", num_envs=4, iterations=1, resume=victim["checkpoint"],
                                   log_dir=str(tmp_path)))
    # the checkpoint's "iter" is the last iteration it finished (1): the resume goes on with 2
    assert summary["start_iteration"] == 2 and Path(summary["checkpoint"]).name == "model_2.pt"
    assert "terrain curriculum of its 4 envs restored" in capsys.readouterr().out
    before = torch.load(victim["checkpoint"], weights_only=False)["actor_state_dict"]["mlp.0.weight"]
    after = torch.load(summary["checkpoint"], weights_only=False)["actor_state_dict"]["mlp.0.weight"]
    assert not torch.equal(before, after)


@pytest.fixture(scope="module")
def adversary(victim: dict, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("attack")
    return train(AttackTask(device="cpu", num_envs=4, iterations=2, victim=victim["checkpoint"], log_dir=str(out)))


def test_attack_summary(adversary: dict) -> None:
    assert adversary["obs_dims"] == {"adversary": 259, "rnd_state": 72}
    assert adversary["action_dim"] == 3 + 3 + 220
    assert adversary["episode_termination_metric"] >= 0


def test_attack_ablation_flags_shape_the_adversary(victim: dict, tmp_path: Path) -> None:
    summary = train(AttackTask(device="cpu", num_envs=4, iterations=1, victim=victim["checkpoint"],
                               log_dir=str(tmp_path), force_only=True, privileged=False, rnd=False))
    assert summary["obs_dims"] == {"adversary": 235} and summary["action_dim"] == 3  # no RND: no rnd_state
    blocks = AttackTask(air_time=False, contact_forces=False).privileged_blocks()
    assert blocks == ("thigh_shank_contact",)


@pytest.mark.parametrize("naive", [False, True])
def test_finetune(victim: dict, adversary: dict, tmp_path: Path, naive: bool) -> None:
    summary = train(FinetuneTask(device="cpu", num_envs=4, iterations=2, victim=victim["checkpoint"],
                                 adversary=adversary["checkpoint"], log_dir=str(tmp_path), naive=naive))
    assert summary["start_iteration"] == 2  # goes on from the victim's last Stage I iteration (1)
    if naive:
        assert summary["termination_mode"] == "hard"
    else:
        assert summary["termination_mode"] == "stochastic"
        assert summary["p_max_start"] == 0.05 and summary["p_max_end"] == pytest.approx(0.4)
        # a resumed finetune's p_max and c_max: tests/test_resume.py



def test_blind_victim_is_trained_attacked_and_finetuned_end_to_end(tmp_path: Path) -> None:
    """--env.obs.blind: the actor drops base linear velocity and the height scan, the critic keeps all."""
    blind = EnvCfg(obs=ObsCfg(blind=True))
    loco = train(LocomotionTask(device="cpu", num_envs=4, iterations=1, env=blind, log_dir=str(tmp_path / "l")))
    assert loco["obs_dims"] == {"policy": 235 - 3 - 187, "critic": 259}
    attack = train(AttackTask(device="cpu", num_envs=4, iterations=1, env=blind, victim=loco["checkpoint"],
                              log_dir=str(tmp_path / "a")))
    assert attack["obs_dims"]["adversary"] == 259  # the adversary sees the clean full observation
    finetune = train(FinetuneTask(device="cpu", num_envs=4, iterations=1, victim=loco["checkpoint"],
                                  adversary=attack["checkpoint"], log_dir=str(tmp_path / "f"),
                                  env=EnvCfg(obs=ObsCfg(blind=True), terminations=TerminationCfg(stochastic=True))))
    assert finetune["obs_dims"] == loco["obs_dims"] and finetune["termination_mode"] == "stochastic"

# The README's extension example, verbatim.
@dataclass
class GentleTask(LocomotionTask):
    """Locomotion on gentler terrain with a stronger air-time reward."""

    name: ClassVar[str] = "gentle"
    iterations: int = 300
    env: EnvCfg = field(default_factory=lambda: EnvCfg(rewards=RewardCfg(feet_air_time=2.0)))


def test_extended_task_runs(tmp_path: Path) -> None:
    task = tyro.cli(GentleTask, args=["--device", "cpu", "--num-envs", "2", "--iterations", "1",
                                      "--env.terrain.max-init-level", "0", "--log-dir", str(tmp_path)])
    assert task.env.rewards.feet_air_time == 2.0 and task.env.terrain.max_init_level == 0
    summary = train(task)
    assert summary["task"] == "gentle" and summary["mean_terrain_level"] <= 1.0


@pytest.mark.parametrize("args, message", [
    (["--task", "walk"], "unknown task 'walk'"),
    (["--num-envs", "0", "--device", "cpu"], "--num-envs must be positive"),
    (["--device", "cpu", "--resume", "missing.pt"], "missing.pt does not exist"),
    (["--task", "attack", "--device", "cpu", "--victim", "missing.pt"], "missing.pt does not exist"),
    (["--task", "finetune", "--device", "cpu", "--p-max-iterations", "-1"], "--p-max-iterations must be >= 0"),
])
def test_bad_input_gives_one_line_errors(args: list[str], message: str) -> None:
    result = run_cli(*args)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_mismatched_checkpoint_is_named(adversary: dict) -> None:
    result = run_cli("--task", "attack", "--device", "cpu", "--num-envs", "2", "--victim", adversary["checkpoint"])
    assert result.returncode == 2 and "maps 259 observations to 226 actions" in result.stderr
    assert "Traceback" not in result.stderr


def test_cuda_without_gpu_is_refused() -> None:
    if torch.cuda.is_available():
        pytest.skip("a GPU is visible")
    result = run_cli("--device", "cuda")
    assert result.returncode == 2 and "no CUDA GPU is visible" in result.stderr


def test_naive_finetune_refuses_an_explicit_attacked_fraction() -> None:
    from warpadv.attacks.spaces import AttackCfg
    from warpadv.errors import UserError

    with pytest.raises(UserError, match="--naive/--shi attack 5% of the envs"):
        FinetuneTask(naive=True, attack=AttackCfg(attacked_fraction=0.5))
    assert FinetuneTask(shi=True).naive
