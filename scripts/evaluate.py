"""Evaluate policies: python scripts/evaluate.py
{attack-success,min-push,random-push,tracking,stairs,sim2sim,export,report} ...

Each subcommand writes its result as JSON under --out (report writes a whole folder) and prints where.
--victim and --adversary default to the shipped assets/policies/ checkpoints. A victim may be any Go2 policy
file (rsl-rl checkpoint, TorchScript or ONNX): --victim-spec says how it was trained (warpadv, legged_gym_go2,
isaaclab_go2, or module:attribute of your own warpadv.policies.victim_spec.VictimSpec).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Literal

import tyro

from warpadv.attacks.spaces import AttackCfg
from warpadv.errors import run_cli
from warpadv.evaluation import metrics
from warpadv.evaluation.attack_transfer import attack_transfer
from warpadv.evaluation.budget import FIG3_STAIRS_LEVEL, Budget
from warpadv.evaluation.report import report as write_report
from warpadv.evaluation.sim2sim import SimTerrain, sim_to_sim
from warpadv.learning.train import resolve_device
from warpadv.policies.export import export_policy
from warpadv.policies.frozen import resolve_policy_path

Device = Literal["cpu", "cuda"] | None
"""Defaults to cuda when a GPU is visible, else cpu."""


def _write(out: str, name: str, result: dict) -> str:
    path = Path(out) / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    return str(path)


def attack_success(victim: str | None = None, adversary: str | None = None, clean: bool = False, out: str = "eval",
                   device: Device = None, num_envs: int = 240, steps: int = 3000,
                   attack: AttackCfg = AttackCfg(), privileged: tuple[str, ...] | None = None,
                   seed: int = 0, victim_spec: str = "warpadv") -> str:
    """Episode termination metric of the victim under the adversary (--clean: without one). Its attack spaces
    and privileged blocks are those its checkpoint records, unless --attack.* or --privileged change them."""
    adv = None if clean else resolve_policy_path(adversary, "adversary")
    return _write(out, "attack_success", metrics.attack_success(
        resolve_policy_path(victim, "victim"), adv, num_envs, steps, resolve_device(device),
        None if attack == AttackCfg() else attack, privileged, seed=seed, victim_spec=victim_spec))


def min_push(victim: str | None = None, out: str = "eval", device: Device = None, num_envs: int = 240,
             increment: float = 0.1, interval_s: float = 3.0, max_speed: float = 5.0, seed: int = 0,
             victim_spec: str = "warpadv") -> str:
    """Smallest push velocity that makes each robot fall (Table V)."""
    return _write(out, "min_push", metrics.min_push_velocity(
        resolve_policy_path(victim, "victim"), num_envs, resolve_device(device), increment, interval_s, max_speed,
        seed=seed, victim_spec=victim_spec))


def random_push(victim: str | None = None, out: str = "eval", device: Device = None, num_envs: int = 240,
                push_range: float = 1.0, pushes: int = 20, interval_s: float = 3.0, seed: int = 0,
                victim_spec: str = "warpadv") -> str:
    """Table V's other reading: IsaacLab's random pushes, per axis U(-push_range, push_range), every interval_s;
    each robot's smallest push that felled it."""
    return _write(out, "random_push", metrics.random_push_velocity(
        resolve_policy_path(victim, "victim"), num_envs, resolve_device(device), push_range, pushes, interval_s,
        seed=seed, victim_spec=victim_spec))


def tracking(victim: str | None = None, out: str = "eval", device: Device = None, num_envs: int = 240,
             steps: int = 1000, seed: int = 0, victim_spec: str = "warpadv") -> str:
    """Per-agent velocity tracking errors under random commands."""
    return _write(out, "tracking", metrics.tracking_error(
        resolve_policy_path(victim, "victim"), num_envs, steps, resolve_device(device), seed=seed,
        victim_spec=victim_spec))


def stairs(victim: str | None = None, out: str = "eval", device: Device = None, num_envs: int = 240,
           terrain: str = "stairs_up", level: int = FIG3_STAIRS_LEVEL, time_limit_s: float = 20.0, seed: int = 0,
           victim_spec: str = "warpadv") -> str:
    """Stairs success rate, time to the top and hesitation at a constant 0.5 m/s forward command."""
    return _write(out, "stairs", metrics.stairs(
        resolve_policy_path(victim, "victim"), num_envs, resolve_device(device), terrain, level,
        time_limit_s=time_limit_s, seed=seed, victim_spec=victim_spec))


def sim2sim(exported: str, out: str = "eval", trials: int = 15, duration_s: float = 20.0, seed: int = 0,
            terrain: SimTerrain = "unseen", victim_spec: str = "warpadv", adversary: str | None = None,
            device: Device = None) -> str:
    """Falls of an exported policy (TorchScript or ONNX) in plain MuJoCo under malicious commands, on terrain unseen
    in training (a heightfield of bumps and steps) or on flat ground. With --adversary, a Newton-trained adversary
    attacks it live instead, in MuJoCo and in Newton (on --device), in every attack space its checkpoint records:
    the fall rates, clean and attacked, in both simulators and the transfer ratio (evaluation/attack_transfer.py)."""
    if adversary is None:
        result = sim_to_sim(exported, trials, duration_s, seed, terrain, victim_spec)
        return _write(out, f"sim_to_sim_{terrain}", result)
    path = Path(out) / f"attack_transfer_{terrain}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    attack_transfer(exported, adversary, trials, duration_s, terrain, seed, resolve_device(device), victim_spec, path)
    return str(path)


def export(victim: str | None = None, out: str = "eval/export") -> str:
    """Export a checkpoint's actor to out/policy.pt (TorchScript) and out/policy.onnx."""
    return json.dumps(export_policy(resolve_policy_path(victim, "victim"), out))


def report(policies: dict[str, str], adversary: str | None = None, out: str = "eval/report", tiny: bool = False,
           device: Device = None, budget: Budget = Budget(), victim_spec: str = "warpadv", resume: bool = False) -> str:
    """All metrics for each named victim file (--policies baseline a.pt ours b.pt); writes JSON, PNGs, report.md.
    --budget.* sizes the runs (--tiny overrides it with smoke-test sizes). --resume keeps what out/results.json
    holds of each unchanged file under the same settings, and runs the rest."""
    write_report(policies, out, adversary, tiny, resolve_device(device), None if tiny else budget, victim_spec,
                 resume)
    return str(Path(out) / "report.md")


COMMANDS = {"attack-success": attack_success, "min-push": min_push, "random-push": random_push, "tracking": tracking,
            "stairs": stairs, "sim2sim": sim2sim, "export": export, "report": report}


def main(argv: list[str]) -> int:
    return run_cli(lambda: print(f"done: {tyro.extras.subcommand_cli_from_dict(COMMANDS, args=argv, description=__doc__)}"))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
