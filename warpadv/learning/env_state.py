"""The env's training state that a checkpoint carries (infos["env_state"], policies/checkpoint.py), so that a
run split into chunks continues where it stopped: Runner.save writes it, train() restores it on --resume."""

from __future__ import annotations

from dataclasses import replace

import torch


def base_env(env):
    """The Go2Env itself, also under an AttackEnv or FinetuneEnv wrapper."""
    return getattr(env, "env", env)


def env_state(env) -> dict:
    """Host copies of the curriculum and CaT state (a few host syncs: once per checkpoint)."""
    base = base_env(env)

    def host(t: torch.Tensor) -> torch.Tensor:
        return t.to("cpu", copy=True)  # a copy also on the cpu, where .cpu() would alias the live buffer

    return {"terrain_type": host(base.terrain_type), "terrain_level": host(base.terrain_level),
            "common_step_counter": int(base.common_step_counter), "c_max": host(base.c_max),
            "p_max_steps": base.cfg.terminations.p_max_steps}


def levels_by_type(saved_types: torch.Tensor, saved_levels: torch.Tensor, types: torch.Tensor,
                   generator: torch.Generator) -> torch.Tensor:
    """A level for each env of `types`, drawn from the saved levels of its terrain type (from all the
    saved levels where no saved env had that type)."""
    levels = torch.empty_like(types)
    for t in types.unique().tolist():
        pool = saved_levels[saved_types == t]
        pool = pool if len(pool) else saved_levels
        mine = types == t
        levels[mine] = pool[torch.randint(len(pool), (int(mine.sum()),), generator=generator)]
    return levels


def restore_env_state(env, state: dict | None, p_max_steps: int = 0) -> str:
    """Put a checkpoint's curriculum and CaT state into `env` and respawn every robot on its tile;
    returns one line saying what was restored. `p_max_steps`: the p_max ramp from here on, 0 for the
    checkpoint's (a chunk of the run that wrote it, whatever --iterations it got)."""
    if state is None:
        return "it has no curriculum state (an older checkpoint): terrain curriculum, p_max and c_max start fresh"
    base = base_env(env)
    saved_types, saved_levels = state["terrain_type"], state["terrain_level"]
    n = base.num_envs
    if len(saved_levels) == n:
        types, levels = saved_types, saved_levels
        line = f"terrain curriculum of its {n} envs restored (mean level {saved_levels.float().mean():.2f})"
    else:  # another env count (a cpu resume of a gpu run): keep this run's types, draw levels per type
        types = base.terrain_type.cpu()
        levels = levels_by_type(saved_types, saved_levels, types, torch.Generator().manual_seed(base.seed))
        line = (f"terrain curriculum of its {len(saved_levels)} envs mapped onto {n}: each env's level drawn "
                f"from the saved levels of its terrain type (mean {saved_levels.float().mean():.2f} -> "
                f"{levels.float().mean():.2f})")
    base.terrain_type = types.to(base.device)
    base.terrain_level = levels.clamp(max=base.cfg.terrain.num_levels - 1).to(base.device)
    base.common_step_counter = state["common_step_counter"]
    ramp = p_max_steps or state["p_max_steps"]
    base.cfg = replace(base.cfg, terminations=replace(base.cfg.terminations, p_max_steps=ramp))
    base.c_max.copy_(state["c_max"])
    env.reset()  # a wrapper's adversary memory and attacked observation start over too
    if base.cfg.terminations.stochastic:
        was = f" (the checkpoint's ramp: {state['p_max_steps']})" if ramp != state["p_max_steps"] else ""
        line += (f"; p_max at step {base.common_step_counter} of {ramp}{was}, "
                 f"c_max {[round(c, 4) for c in base.c_max.tolist()]}")
    return line
