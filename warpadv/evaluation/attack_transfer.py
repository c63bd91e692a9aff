"""Attacks that cross simulators (issue 21): a Newton-trained adversary, frozen, attacks a victim live in plain MuJoCo
(mujoco_env.py) and, with the same episode count and length, in Newton, beside the victim's clean fall rate in
both. An attack that topples the victim in Newton but not in MuJoCo may exploit Newton's physics rather than the
policy; the transfer ratio, MuJoCo's fall rate under attack over Newton's, tells the two apart.

Every run goes through metrics.attack_success, so both simulators count falls the same way (falls per finished
episode, `trials` robots side by side for `duration_s` each, 20 s episodes by default), with the nominal robot
(randomize=False: plain MuJoCo has no Table I randomization) and every episode attacked.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from functools import partial
from pathlib import Path

from ..attacks.envs import fitted_adversary
from ..attacks.spaces import AttackCfg
from ..errors import UserError
from ..policies.checkpoint import infos, load_checkpoint
from ..policies.victim import VictimFile, check_victim, victim_env_cfg
from ..simulation.columns import PRIVILEGED_BLOCKS
from ..simulation.config import EnvCfg
from .metrics import attack_success, one_terrain
from .mujoco_env import MujocoEnv
from .sim2sim import SIM_TERRAINS, SimTerrain

NEWTON_TERRAIN = {"flat": ("slope", 0), "unseen": ("rough", 4)}
"""The Newton terrain (type, highest level) each MuJoCo terrain is compared on. A level-0 slope tile is flat ground;
the unseen heightfield exists only in MuJoCo, and Newton's rough slabs (levels 0-4, up to 6 cm, tilted) are the
training terrain nearest to its bumps and steps."""
MUJOCO_ATTACK_FIELDS = ("force", "command", "observation", "noise_columns", "force_bound", "command_bound",
                        "command_interval_s", "noise_norm", "rate", "attacked_fraction")
"""The AttackCfg fields whose effect MujocoEnv reproduces; an adversary that records any other field at a value
other than its default is refused (a newer attack space would otherwise run silently unmodelled)."""


def recorded_adversary(path: str | Path, victim: VictimFile) -> tuple[AttackCfg, tuple[str, ...]]:
    """The attack (every episode attacked) and privileged blocks that adversary `path` records, checked, before any
    simulator is built, to be computable in MuJoCo and to fit `victim`'s layout (`fitted_adversary`): one line
    naming the expected and the actual value otherwise."""
    data = load_checkpoint(path, "--adversary")
    meta = infos(data)
    recorded, default = meta.get("attack", {}), asdict(AttackCfg())
    foreign = {k: v for k, v in recorded.items() if k not in MUJOCO_ATTACK_FIELDS and v != default.get(k, object())}
    if foreign:
        raise UserError(f"--adversary {path} attacks with {foreign}, which plain MuJoCo does not reproduce: its "
                        f"attack has the fields {', '.join(MUJOCO_ATTACK_FIELDS)}; pass an adversary trained without it")
    privileged = tuple(meta.get("privileged", PRIVILEGED_BLOCKS))
    if not set(privileged) <= set(PRIVILEGED_BLOCKS):
        raise UserError(f"--adversary {path} sees the privileged blocks {list(privileged)}, but MuJoCo computes only "
                        f"{', '.join(PRIVILEGED_BLOCKS)} (kernels/contact.py): pass an adversary trained with those")
    attack, privileged = fitted_adversary(path, victim, data)
    return replace(attack, attacked_fraction=1.0), privileged


def attack_transfer(victim: str | Path, adversary: str | Path, trials: int = 15, duration_s: float = 20.0,
                    terrain: SimTerrain = "unseen", seed: int = 0, device: str = "cpu", victim_spec="warpadv",
                    out: str | Path | None = None) -> dict:
    """Fall rates of `victim`, clean and under the frozen `adversary` (its checkpoint's attack spaces, privileged
    blocks and memory), in Newton on NEWTON_TERRAIN[terrain] and in plain MuJoCo on `terrain`, `trials` robots for
    `duration_s` each; transfer_ratio = MuJoCo's fall rate under attack / Newton's (None where Newton's is 0).
    Prints a line per run and, with `out`, rewrites that JSON file after each run (a cut-off run keeps its part)."""
    if terrain not in SIM_TERRAINS:
        raise UserError(f"unknown sim-to-sim terrain '{terrain}': choose one of {', '.join(SIM_TERRAINS)}")
    victim_file = check_victim(victim, victim_spec)
    attack, privileged = recorded_adversary(adversary, victim_file)
    cfg = victim_env_cfg(victim_file, EnvCfg())
    steps = int(round(duration_s / (cfg.sim_dt * cfg.decimation)))
    kind, level = NEWTON_TERRAIN[terrain]
    sims = {"newton": dict(device=device, proportions=one_terrain(kind), level=level),
            "mujoco": dict(device="cpu", build=partial(MujocoEnv, terrain=terrain))}
    result = {"terrain": terrain, "newton_terrain": f"{kind}, levels 0-{level}", "trials": trials,
              "duration_s": duration_s, "victim": str(victim), "adversary": str(adversary), "victim_spec":
              victim_file.spec.name, "attack": asdict(attack), "privileged": list(privileged)}
    for sim, options in sims.items():
        for label, attacker in (("clean", None), ("attacked", adversary)):
            start = time.perf_counter()
            r = attack_success(victim, attacker, trials, steps, attack=attack, privileged=privileged,
                               episode_s=duration_s, randomize=False, seed=seed, victim_spec=victim_spec, **options)
            result[f"{sim}_{label}"] = {**r, "wall_s": time.perf_counter() - start}
            print(f"[attack transfer, {terrain}] {sim} {label}: fall rate {r['fall_rate']} over {r['episodes']} "
                  f"episodes ({time.perf_counter() - start:.0f} s)", flush=True)
            if out is not None:
                Path(out).write_text(json.dumps(result, indent=2))
    newton, mujoco = result["newton_attacked"]["fall_rate"], result["mujoco_attacked"]["fall_rate"]
    result["transfer_ratio"] = mujoco / newton if newton and mujoco is not None else None
    if out is not None:
        Path(out).write_text(json.dumps(result, indent=2))
    return result
