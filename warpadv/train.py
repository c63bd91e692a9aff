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
from .errors import UserError
from .runner import Runner


def resolve_device(requested: str | None) -> str:
    if requested is None:
        return "cuda:0" if torch.cuda.is_available() else "cpu"
    if requested.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda was asked for but no CUDA GPU is visible here: use --device cpu")
    return "cuda:0" if requested == "cuda" else requested


def require_checkpoint(path: str | Path, what: str) -> Path:
    """The path, or a one-line error when no file is there (checked before the slow simulator build)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{what} checkpoint {path} does not exist: pass the path of a model_*.pt file")
    return path


def load_checkpoint(path: str | Path, what: str) -> dict:
    """torch.load with one-line errors for a missing or unreadable file."""
    path = require_checkpoint(path, what)
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means the same thing to the user
        raise UserError(f"{what} checkpoint {path} is not a readable torch checkpoint ({type(e).__name__})") from e
    if not isinstance(data, dict) or "actor_state_dict" not in data:
        raise UserError(f"{what} checkpoint {path} is not an rsl-rl checkpoint (no actor_state_dict)")
    return data


def load_runner_state(runner: Runner, path: str, what: str = "--resume") -> None:
    data = load_checkpoint(path, what)
    try:
        runner.alg.load(data, None, strict=True)
    except (RuntimeError, KeyError, ValueError) as e:
        first = str(e).strip().splitlines()[0][:200]
        raise UserError(f"{what} checkpoint {path} does not match this task's networks ({first}): "
                        "resume with the task and --ppo settings it was trained with") from e
    runner.current_learning_iteration = int(data.get("iter", 0))


def _jsonable(obj):
    if dataclasses.is_dataclass(obj):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


def _learn(runner: Runner, task, start: float) -> int:
    """runner.learn, in checkpointed chunks when a time limit is set; returns the iterations run."""
    if task.time_limit_min is None:
        runner.learn(task.iterations, init_at_random_ep_len=task.resume is None)
        return task.iterations
    done = 0
    while done < task.iterations and time.time() - start < 60 * task.time_limit_min:
        chunk = min(task.ppo.save_interval, task.iterations - done)
        if done:
            runner.current_learning_iteration += 1  # learn() starts at the last finished index
        runner.learn(chunk, init_at_random_ep_len=done == 0 and task.resume is None)
        done += chunk
    return done


def train(task) -> dict:
    """Train `task` (a warpadv.tasks dataclass); returns the summary also written to summary.json.

    Under torchrun (WORLD_SIZE > 1) each rank steps its own worlds on cuda:LOCAL_RANK with seed + RANK,
    rsl-rl-lib all-reduces the gradients over NCCL, and only rank 0 writes logs and checkpoints."""
    rank, world_size = int(os.getenv("RANK", "0")), int(os.getenv("WORLD_SIZE", "1"))
    if world_size > 1:
        if not torch.cuda.is_available():
            raise UserError("torchrun with several ranks needs a CUDA GPU per rank (rsl-rl-lib reduces over NCCL)")
        task = dataclasses.replace(task, device=f"cuda:{os.getenv('LOCAL_RANK', '0')}", seed=task.seed + rank)
    device = resolve_device(task.device)
    num_envs = task.num_envs if task.num_envs is not None else task.default_num_envs(device)
    if num_envs <= 0:
        raise UserError(f"--num-envs must be positive, got {num_envs}")
    if task.iterations < 0:
        raise UserError(f"--iterations must be >= 0, got {task.iterations}")
    if task.resume:
        require_checkpoint(task.resume, "--resume")
    log_dir = Path(task.log_dir or Path("logs") / task.name / time.strftime("%Y%m%d-%H%M%S"))
    if rank == 0:
        log_dir.mkdir(parents=True, exist_ok=True)
        (log_dir / "task.json").write_text(json.dumps({"task": task.name, **_jsonable(task)}, indent=2))

    env = task.make_env(device, num_envs)
    runner = Runner(env, task.runner_cfg(env), log_dir=str(log_dir), device=device)
    if task.resume:
        load_runner_state(runner, task.resume)
    task.prepare_runner(runner)
    start_it = runner.current_learning_iteration
    start = time.time()
    done = _learn(runner, task, start)
    wall = time.time() - start
    checkpoint = log_dir / f"model_{runner.current_learning_iteration}.pt"
    rewards, lengths = runner.logger.rewbuffer, runner.logger.lenbuffer
    obs = env.get_observations()
    summary = {
        "task": task.name,
        "command": " ".join(["python", *sys.argv]),
        "device": device,
        "device_name": torch.cuda.get_device_name(0) if device.startswith("cuda") else "cpu",
        "num_envs": num_envs,
        "iterations": done,
        "start_iteration": start_it,
        "obs_dims": {k: int(v.shape[-1]) for k, v in obs.items()},
        "action_dim": env.num_actions,
        "env_steps_per_s": num_envs * task.ppo.num_steps_per_env * done / max(wall, 1e-9),
        "wall_time_s": wall,
        "mean_reward": statistics.mean(rewards) if rewards else None,
        "mean_episode_length": statistics.mean(lengths) if lengths else None,
        "checkpoint": str(checkpoint),
        **env.summary(),
    }
    if rank == 0:
        (log_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
