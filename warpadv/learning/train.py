"""Training entry point shared by all tasks: device and size defaults, checkpoints, summary.json."""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch

from ..errors import UserError
from ..policies.checkpoint import infos, load_checkpoint
from .env_state import restore_env_state
from .runner import Runner


def resolve_device(requested: str | None) -> str:
    if requested is None:
        return "cuda:0" if torch.cuda.is_available() else "cpu"
    if requested.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda was asked for but no CUDA GPU is visible here: use --device cpu")
    return "cuda:0" if requested == "cuda" else requested


def device_name(device: str) -> str:
    """The name a summary and a chunk record give the device: the GPU's model, or cpu."""
    return torch.cuda.get_device_name(torch.device(device)) if device.startswith("cuda") else "cpu"


def env_count(task, device: str) -> int:
    """--num-envs, or the task's default on this device."""
    return task.num_envs if task.num_envs is not None else task.default_num_envs(device)


def load_runner_state(runner: Runner, path: str, what: str = "--resume") -> dict:
    """Restore networks, optimizers and RND from `path`; the runner then goes on with the iteration after
    the checkpoint's. Returns the checkpoint's warpadv infos."""
    data = load_checkpoint(path, what)
    try:
        runner.alg.load(data, None, strict=True)
    except (RuntimeError, KeyError, ValueError) as e:
        first = str(e).strip().splitlines()[0][:200]
        raise UserError(f"{what} checkpoint {path} does not match this task's networks ({first}): "
                        "resume with the task and --ppo settings it was trained with") from e
    runner.current_learning_iteration = int(data.get("iter", 0)) + 1  # "iter" is the last one it finished
    return infos(data)


def _jsonable(obj):
    if dataclasses.is_dataclass(obj):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


def _learn(runner: Runner, task, start: float) -> tuple[int, str | None]:
    """runner.learn in chunks of save_interval iterations, each ending on one of rsl-rl's periodic
    checkpoints (the first chunk also runs iteration 0); between chunks the time limit and
    task.stop_reason may end training. Returns the iterations run and why training stopped early.

    A chunk learns what the same iterations of one long learn() would: each call re-reads the env's
    current observations and restarts nothing else (random episode lengths only on a fresh start,
    one logging writer per run, see DeferredLogger)."""
    every, done = task.ppo.save_interval, 0
    while done < task.iterations:
        if done:
            runner.current_learning_iteration += 1  # learn() leaves it at the last iteration it ran
        chunk = min(every - runner.current_learning_iteration % every + 1, task.iterations - done)
        runner.learn(chunk, init_at_random_ep_len=done == 0 and task.resume is None)
        done += chunk
        if done == task.iterations:
            break
        reason = task.stop_reason(runner)
        if reason is None and task.time_limit_min is not None and time.time() - start >= 60 * task.time_limit_min:
            reason = f"--time-limit-min {task.time_limit_min} reached"
        if (reason := _rank0_decides(reason, runner)) is not None:
            return done, reason
    return done, None


def _rank0_decides(reason: str | None, runner: Runner) -> str | None:
    """Under torchrun every rank must stop after the same chunk, or the others hang in the all-reduce:
    rank 0's decision holds for all (one broadcast a chunk)."""
    if not runner.is_distributed:
        return reason
    stop = torch.tensor([reason is not None], dtype=torch.int32, device=runner.device)
    torch.distributed.broadcast(stop, src=0)
    return (reason or "rank 0 stopped training") if stop.item() else None


def train(task) -> dict:
    """Train `task` (a warpadv.tasks dataclass); returns the summary also written to summary.json.

    Under torchrun (WORLD_SIZE > 1) each rank steps its own worlds on cuda:LOCAL_RANK with seed + RANK,
    rsl-rl-lib all-reduces the gradients over NCCL, and only rank 0 writes logs and checkpoints."""
    entered = time.time()
    rank, world_size = int(os.getenv("RANK", "0")), int(os.getenv("WORLD_SIZE", "1"))
    if world_size > 1:
        if not torch.cuda.is_available():
            raise UserError("torchrun with several ranks needs a CUDA GPU per rank (rsl-rl-lib reduces over NCCL)")
        task = dataclasses.replace(task, device=f"cuda:{os.getenv('LOCAL_RANK', '0')}", seed=task.seed + rank)
    device = resolve_device(task.device)
    num_envs = env_count(task, device)
    if num_envs <= 0:
        raise UserError(f"--num-envs must be positive, got {num_envs}")
    if task.iterations < 0:
        raise UserError(f"--iterations must be >= 0, got {task.iterations}")
    task.validate()
    log_dir = Path(task.log_dir or Path("logs") / task.name / time.strftime("%Y%m%d-%H%M%S"))
    if rank == 0:
        log_dir.mkdir(parents=True, exist_ok=True)
        (log_dir / "task.json").write_text(json.dumps({"task": task.name, **_jsonable(task)}, indent=2))

    env = task.make_env(device, num_envs)
    meta = {"task": task.name, "reward_weights": _jsonable(getattr(task, "reward_weights", None)),
            "memory": getattr(task, "memory", None)}  # the adversary's --memory (attacks/memory.py)
    if hasattr(task, "attack_cfg"):  # the adversary's action spaces and observation, to rebuild it for evaluation
        meta |= {"attack": dataclasses.asdict(task.attack_cfg()), "privileged": list(task.privileged_blocks())}
    runner = Runner(env, task.runner_cfg(env), log_dir=str(log_dir), device=device, meta=meta)
    if task.resume:
        saved = load_runner_state(runner, task.resume)
        ramp = getattr(task, "p_max_iterations", 0) * task.ppo.num_steps_per_env  # 0: the checkpoint's
        print(f"--resume {task.resume}: {restore_env_state(env, saved.get('env_state'), ramp)}")
        runner.resumed_task_state = saved.get("task_state")
    task.prepare_runner(runner)
    start_it = runner.current_learning_iteration
    start = time.time()
    print(f"setup: {start - entered:.1f} s (env build with its kernels' compile or cache load, runner"
          f"{', resume' if task.resume else ''})")
    done, stop_reason = _learn(runner, task, start)
    wall = time.time() - start
    if stop_reason is not None:
        print(f"stopped after iteration {runner.current_learning_iteration}: {stop_reason}")
    checkpoint = log_dir / f"model_{runner.current_learning_iteration}.pt"
    if done == 0 and task.resume:  # nothing trained: the run stands where its checkpoint left it
        checkpoint = Path(task.resume)
    elif done == 0 and rank == 0:  # --iterations 0: the summary still names a checkpoint, as before
        runner.save(str(checkpoint))
    runner.logger.close()
    rewards, lengths = runner.logger.rewbuffer, runner.logger.lenbuffer
    obs = env.get_observations()
    summary = {
        "task": task.name,
        "command": " ".join(["python", *sys.argv]),
        "device": device,
        "device_name": device_name(device),
        "num_envs": num_envs,
        "iterations": done,
        "stop_reason": stop_reason,
        "start_iteration": start_it,
        "obs_dims": {k: int(v.shape[-1]) for k, v in obs.items()},
        "action_dim": env.num_actions,
        "env_steps_per_s": num_envs * task.ppo.num_steps_per_env * done / max(wall, 1e-9),
        "wall_time_s": wall,
        "setup_s": start - entered,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(start)),  # training's start: side by side
        "mean_reward": statistics.mean(rewards) if rewards else None,
        "mean_episode_length": statistics.mean(lengths) if lengths else None,
        "checkpoint": str(checkpoint),
        **({"plateau_iteration": task.plateau_iteration} if hasattr(task, "plateau_iteration") else {}),
        **env.summary(),
    }
    if rank == 0:
        (log_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
