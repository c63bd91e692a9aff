"""Throughput, side by side: raw SolverMuJoCo physics, the full env step, and training per task;
and the solver factors (iterations, capacity, cone, impratio) against what they change.

Every rate is policy steps per second of all envs together. The physics and env rows run twice: under
zero actions (the default pose) and replaying the actions of a policy (`replay`), so that they carry the
contact load that training sees.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch
import warp as wp

from ..learning.runner import Runner
from ..learning.train import device_name
from ..learning.env_state import base_env
from ..simulation.config import EnvCfg, SolverCfg
from ..simulation.env import Go2Env
from ..tasks import AttackTask, FinetuneTask, LocomotionTask
from .metrics import as_policy, eval_cfg

# Solver variants for `factors`, one change at a time from the default, then combinations.
FACTORS: dict[str, dict] = {
    "default": {},
    "iterations_10": {"iterations": 10},
    "iterations_4": {"iterations": 4},
    "ls_iterations_10": {"ls_iterations": 10},
    "iterations_10_ls_10": {"iterations": 10, "ls_iterations": 10},
    "tolerance_1e-5": {"tolerance": 1e-5},
    "njmax_128": {"njmax": 128},
    "njmax_96_nconmax_24": {"njmax": 96, "nconmax": 24},
    "elliptic": {"cone": "elliptic"},
    "impratio_1": {"impratio": 1.0},
}


def _sync(env: Go2Env) -> None:
    wp.synchronize_device(env.wp_device)
    if env.wp_device.is_cuda:
        torch.cuda.synchronize()


def _rate(fn, env: Go2Env, steps: int, warmup: int = 3) -> float:
    """Policy steps per second of all envs together for `fn(i)`, one policy step per call."""
    for i in range(warmup):
        fn(i)
    _sync(env)
    start = time.perf_counter()
    for i in range(steps):
        fn(i)
    _sync(env)
    return env.num_envs * steps / (time.perf_counter() - start)


def record_actions(env, policy, steps: int) -> torch.Tensor:
    """(steps, envs, actions) that `policy` takes in `env`, sampled as in training (resets included)."""
    out = torch.empty(steps, env.num_envs, env.num_actions, device=env.device)
    obs = env.get_observations()
    with torch.inference_mode():
        for i in range(steps):
            out[i] = policy(obs)
            obs, *_ = env.step(out[i])
    return out


def raw_physics_rate(env: Go2Env, steps: int, actions: torch.Tensor | None = None) -> float:
    """The env's own model, terrain and substeps through SolverMuJoCo alone, in one captured graph;
    with `actions`, each step first writes that step's joint targets (as the env does), else the
    default pose is held."""
    with wp.ScopedDevice(env.wp_device):
        with wp.ScopedCapture(device=env.wp_device) as cap:
            for _ in range(env.cfg.decimation):
                env.solver.step(env.state_0, env.state_1, env.control, None, env.cfg.sim_dt)
                env.state_0, env.state_1 = env.state_1, env.state_0
    def step(i: int) -> None:
        if actions is not None:
            env.joint_target[:, 7:] = env.default_q + env.cfg.robot.action_scale * actions[i % len(actions)]
        wp.capture_launch(cap.graph)

    return _rate(step, env, steps)


def env_step_rate(env, steps: int, actions: torch.Tensor | None = None) -> float:
    zero = torch.zeros(env.num_envs, env.num_actions, device=env.device)
    with torch.inference_mode():
        return _rate(lambda i: env.step(zero if actions is None else actions[i % len(actions)]), base_env(env), steps)


def train_rate(task, env, iterations: int) -> float:
    """Env steps per second of rollout plus PPO update, after one warm-up iteration; with a log
    directory, so that logging costs what it costs in a real run."""
    cfg = {**task.runner_cfg(env), "save_interval": 10**9}  # no checkpoint inside the few timed iterations
    runner = Runner(env, cfg, log_dir=tempfile.mkdtemp(), device=env.device)
    runner.learn(1)
    base = base_env(env)
    _sync(base)
    start = time.perf_counter()
    runner.learn(iterations)
    _sync(base)
    return env.num_envs * task.ppo.num_steps_per_env * iterations / (time.perf_counter() - start)


def _untrained_runner(task, env) -> Runner:
    return Runner(env, task.runner_cfg(env), log_dir=None, device=env.device)


def _rows(task, env, steps: int, iterations: int) -> dict:
    """All rows of one task: physics and env under zero and replayed actions, then training. The replayed
    actions are the untrained policy's, sampled with its exploration noise: what training starts from."""
    runner = _untrained_runner(task, env)
    actions = record_actions(env, runner.alg.act, steps)
    base = base_env(env)
    row = {"task": task.name, "num_envs": env.num_envs,
           "raw_physics": raw_physics_rate(base, steps), "env_step": env_step_rate(env, steps)}
    env.reset()  # the replays start from standing robots, as the recording did
    row["raw_physics_replay"] = raw_physics_rate(base, steps, _victim_actions(env, actions))
    row["env_step_replay"] = env_step_rate(env, steps, actions)
    row["train"] = train_rate(task, env, iterations)
    row["train_stock_ppo"] = train_rate(replace(task, ppo=replace(task.ppo, fast_update=False)), env, iterations)
    if torch.device(env.device).type == "cuda":
        row["train_graph_tf32"] = graph_tf32_rate(task, env, iterations)
    return row


def graph_tf32_rate(task, env, iterations: int) -> float | str:
    """train_rate with FastPPO's captured update and TF32 matmuls (both off by default), or the error that stopped
    it, so that a failed capture leaves the other rows. TF32 is process-wide: it is set back after."""
    precision = torch.backends.cuda.matmul.fp32_precision
    try:
        return train_rate(replace(task, ppo=replace(task.ppo, cuda_graph=True, tf32=True)), env, iterations)
    except RuntimeError as error:  # torch.AcceleratorError is one
        return f"failed: {(str(error).splitlines() or [type(error).__name__])[0]}"
    finally:
        torch.backends.cuda.matmul.fp32_precision = precision


def _victim_actions(env, actions: torch.Tensor) -> torch.Tensor | None:
    """Joint actions to replay in raw physics: the learner's own for Stage I and III; Stage II's learner
    is the adversary, whose actions do not drive the joints, so its physics replay holds the pose."""
    return actions if actions.shape[-1] == 12 else None


def run(device: str, num_envs: list[int], steps: int, iterations: int) -> dict:
    """Every row for locomotion at each size; attack and finetune at the last size, against untrained
    stand-ins for the victim and adversary (speed does not depend on skill)."""
    rows = []
    tmp = Path(tempfile.mkdtemp())
    for n in num_envs:
        task = LocomotionTask(num_envs=n)
        env = task.make_env(device, n)
        rows.append(_rows(task, env, steps, iterations))
        print(_format(rows[-1]), flush=True)
    n = num_envs[-1]
    victim = tmp / "victim.pt"
    _untrained_runner(task, env).save(str(victim))
    attack = AttackTask(num_envs=n, victim=str(victim))
    attack_env = attack.make_env(device, n)
    adversary = tmp / "adversary.pt"
    _untrained_runner(attack, attack_env).save(str(adversary))
    finetune = FinetuneTask(num_envs=n, victim=str(victim), adversary=str(adversary))
    for task, env in ((attack, attack_env), (finetune, finetune.make_env(device, n))):
        rows.append(_rows(task, env, steps, iterations))
        print(_format(rows[-1]), flush=True)
    for row in rows:
        row["env_over_physics"] = row["env_step_replay"] / row["raw_physics_replay"]
        row["train_over_env"] = row["train"] / row["env_step_replay"]
        if isinstance(row.get("train_graph_tf32"), float):
            row["train_graph_tf32_over_env"] = row["train_graph_tf32"] / row["env_step_replay"]
    return {**_device_info(device), "steps": steps, "iterations": iterations, "rows": rows}


def _device_info(device: str) -> dict:
    return {
        "device": device,
        "device_name": device_name(device),
        "versions": {"warp": wp.__version__, "torch": torch.__version__, "newton": __import__("newton").__version__},
    }


def stand(cfg: EnvCfg, device: str, num_envs: int = 64, seconds: float = 2.0) -> dict:
    """The nominal robot holding its default pose on flat ground: base height and the feet's share of its weight."""
    flat = eval_cfg(proportions=(1.0, 0.0, 0.0, 0.0, 0.0), level=0, randomize=False)
    env = Go2Env(replace(flat, solver=cfg.solver), num_envs, device=device)
    zero = torch.zeros(num_envs, 12, device=env.device)
    with torch.inference_mode():
        for _ in range(int(round(seconds / env.step_dt))):
            env.step(zero)
        feet_fz = env.contact_forces[:, -4:, 2].sum(dim=1)
        weight = wp.to_torch(env.model.body_mass).view(num_envs, -1).sum(dim=1) * 9.81
        return {"base_height": float(env.base_pos[:, 2].mean()), "feet_force_over_weight": float((feet_fz / weight).mean())}


def walk(env: Go2Env, policy_path: str, steps: int) -> dict:
    """A trained policy in `env`: the rollout rate (env + policy), falls, tracking, and the largest
    per-world solver load seen."""
    num_envs, policy = env.num_envs, as_policy(policy_path, env)
    # falls, episodes, summed v_xy and w_z errors, largest contacts and constraint rows of a world
    acc = torch.zeros(6, device=env.device)
    obs = env.get_observations()

    def step(_: int) -> None:
        nonlocal obs
        cmd = env.commands.clone()
        obs, _, done, _ = env.step(policy(obs))
        acc[0] += (env.terminated_by.any(dim=1) & (done > 0)).sum()
        acc[1] += done.sum()
        acc[2] += torch.linalg.norm(cmd[:, :2] - env.lin_vel_b[:, :2], dim=1).mean()
        acc[3] += (cmd[:, 2] - env.ang_vel_b[:, 2]).abs().mean()
        acc[4] = torch.maximum(acc[4], env.solver_load.contacts_per_world().amax().float())
        acc[5] = torch.maximum(acc[5], env.solver_load.constraint_rows[:num_envs].amax().float())

    with torch.inference_mode():
        rate = _rate(step, env, steps, warmup=0)
    falls, episodes, lin, ang, contacts, rows = acc.tolist()
    return {"rollout_rate": rate, "falls_per_env_minute": falls / (num_envs * steps * env.step_dt / 60.0),
            "fall_share_of_episodes": falls / max(episodes, 1.0),
            "lin_vel_error": lin / steps, "ang_vel_error": ang / steps,
            "max_contacts": int(contacts), "max_constraint_rows": int(rows)}


def factors(device: str, num_envs: int, steps: int, policy: str, names: list[str]) -> dict:
    """For each solver variant of FACTORS: raw physics, the policy's rollout rate, falls and tracking
    (evaluation terrain, levels 0-4), the solver load, and the nominal robot's stand."""
    rows = []
    for name in names:
        cfg = replace(eval_cfg(), solver=SolverCfg(**FACTORS[name]))
        env = Go2Env(cfg, num_envs, device=device)
        row = {"variant": name, "solver": FACTORS[name], **walk(env, policy, steps)}
        row["raw_physics"] = raw_physics_rate(env, steps)  # from where the walkers left off
        row.update(stand(cfg, device))
        del env
        rows.append(row)
        print(_format_factor(row), flush=True)
    return {**_device_info(device), "policy": policy, "num_envs": num_envs, "steps": steps, "rows": rows}


def _format(row: dict) -> str:
    return (f"{row['task']:>10} {row['num_envs']:>6} envs: raw physics {row['raw_physics']:>9.0f} "
            f"(replay {row['raw_physics_replay']:>9.0f})  env {row['env_step']:>9.0f} (replay "
            f"{row['env_step_replay']:>9.0f})  train {row['train']:>9.0f} policy steps/s")


def _format_factor(row: dict) -> str:
    return (f"{row['variant']:>20}: raw {row['raw_physics']:>9.0f}  rollout {row['rollout_rate']:>9.0f}  "
            f"falls/env-min {row['falls_per_env_minute']:.3f}  v_xy err {row['lin_vel_error']:.3f}  "
            f"stand {row['base_height']:.3f} m  feet/weight {row['feet_force_over_weight']:.2f}  "
            f"max contacts {row['max_contacts']}  rows {row['max_constraint_rows']}")


def _markdown(title: str, columns: list[str], rows: list[list[str]]) -> str:
    lines = [title, "| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def table(result: dict) -> str:
    graph = [r.get("train_graph_tf32", "-") for r in result["rows"]]  # cuda only
    return _markdown(f"device: {result['device_name']}", [
        "task", "envs", "raw physics (zero / replay)", "env step (zero / replay)", "train", "train, stock PPO",
        "train, graph + TF32", "env/physics", "train/env"], [[
            r["task"], str(r["num_envs"]), f"{r['raw_physics']:.0f} / {r['raw_physics_replay']:.0f}",
            f"{r['env_step']:.0f} / {r['env_step_replay']:.0f}", f"{r['train']:.0f}", f"{r['train_stock_ppo']:.0f}",
            f"{g:.0f}" if isinstance(g, float) else g, f"{r['env_over_physics']:.2f}", f"{r['train_over_env']:.2f}"]
        for r, g in zip(result["rows"], graph)])


def factor_table(result: dict) -> str:
    return _markdown(f"device: {result['device_name']}, {result['num_envs']} envs, policy {result['policy']}", [
        "variant", "raw physics", "rollout", "falls / env-min", "v_xy err", "w_z err", "stand [m]", "feet / weight",
        "max contacts", "max rows"], [[
            r["variant"], f"{r['raw_physics']:.0f}", f"{r['rollout_rate']:.0f}", f"{r['falls_per_env_minute']:.3f}",
            f"{r['lin_vel_error']:.3f}", f"{r['ang_vel_error']:.3f}", f"{r['base_height']:.3f}",
            f"{r['feet_force_over_weight']:.2f}", str(r["max_contacts"]), str(r["max_constraint_rows"])]
        for r in result["rows"]])
