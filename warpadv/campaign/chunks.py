"""One stage of a campaign row, trained in resumable chunks: `train_stage` runs one chunk (resuming the folder's run,
extending it to a larger --iterations, refusing other flags), writing its start (`PENDING`) before it trains and its
record into progress.json after; `tidy` brings a folder that a killed chunk left back to that form, the chunk
recorded by its newest checkpoint. The records are read by `ledger`.
"""

from __future__ import annotations

import calendar
import contextlib
import dataclasses
import fcntl
import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from ..errors import UserError
from ..files import torch_save_whole
from . import ledger, parking


MOMENTS_DROPPED = "optimizer_moments_dropped"
"""The key a checkpoint whose Adam moments were dropped carries: the iteration it finished at."""

# How a call computes, not what the run learns: a later call may turn the captured update or TF32 on or off. (But
# a recurrent model on cuda without the graph trains with rsl-rl's update, whose RND loss counts the padding:
# keep --ppo.cuda-graph across a GRU row's chunks, as gpu_session.sh's calls do.)
SPEED_FLAGS = {"--ppo.cuda-graph", "--ppo.no-cuda-graph", "--ppo.tf32", "--ppo.no-tf32"}


def _experiment(args: list[str]) -> list[str]:
    """The experiment that args name: each flag with its values, sorted, so that neither the flags' order nor
    tyro's other spellings (--ppo.cuda_graph, --seed=1) make another one; less --time-limit-min, which bounds one
    call, --iterations, which a later call may raise, and SPEED_FLAGS."""
    groups: list[list[str]] = []
    for arg in args:
        if arg.startswith("--"):
            name, eq, value = arg.partition("=")
            groups.append([name.replace("_", "-"), *([value] if eq else [])])
        elif groups:
            groups[-1].append(arg)  # a value of the flag before it (a negative number too)
        else:
            groups.append([arg])
    return sorted(" ".join(g) for g in groups if g[0] not in SPEED_FLAGS | {"--time-limit-min", "--iterations"})


def start_iteration(task) -> int:
    """The first iteration a fresh run of `task` trains: after its --resume checkpoint's, or for a finetune
    after its victim's (Stage III goes on with the victim's iterations), else 0."""
    from ..policies.checkpoint import load_checkpoint
    from ..policies.frozen import resolve_policy_path
    from ..tasks import FinetuneTask

    path = task.resume or (resolve_policy_path(task.victim, "victim") if isinstance(task, FinetuneTask) else None)
    return 0 if path is None else int(load_checkpoint(path, "--resume")["iter"]) + 1


@contextlib.contextmanager
def _only_writer(log_dir: Path) -> Iterator[None]:
    """Hold the stage folder alone: two rows that share an adversary must not train it side by side."""
    log_dir.mkdir(parents=True, exist_ok=True)
    with open(log_dir / ".lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UserError(f"{log_dir} is being trained by another process: let it finish, then run this row "
                            "again (rows that share an adversary train it once)") from None
        yield


def _task(args: list[str]):
    """The task of train.py's args (`--task NAME ...`), not yet validated (its checkpoints may still be parked)."""
    import tyro

    from ..tasks import TASKS  # here, not at the top: `paper.py status` and `tidy` need no torch

    return tyro.cli(TASKS[args[1]], args=args[2:])


def would_train(args: list[str]) -> bool:
    """Whether train_stage(args) trains, rather than saying its folder finished already."""
    task = _task(args)
    progress = ledger.read_progress(Path(task.log_dir))
    if progress is None:
        return True
    return progress["done"] < task.iterations if task.iterations != progress["target"] else not progress["finished"]


def train_stage(args: list[str]) -> dict:
    """Train one stage; a stage cut short earlier (time limit, killed) resumes from its newest checkpoint for
    the iterations it still has to run, so a row split over GPU calls learns what one long run would. A larger
    --iterations extends a finished stage (an adversary's or finetune's with fresh Adam moments, since tidy_run
    dropped its own: not exactly what one long run would learn, and its chunk record says so); other flags than
    the folder's run are refused in one line."""
    from ..learning.train import train  # here, not at the top: `paper.py status` and `tidy` need no torch
    from ..policies.checkpoint import load_checkpoint
    from ..tasks import FinetuneTask

    task = _task(args)
    log_dir = Path(task.log_dir)
    done = ledger.read_progress(log_dir)
    if done and done["finished"] and done["target"] == task.iterations and _experiment(done["args"]) == _experiment(
            args):  # nothing trains: its inputs need not be here (a finetune's adversary trained on in a later pass)
        return _finished_already(log_dir, done)
    task.validate()  # bad input fails here, before this folder's record changes
    with _only_writer(log_dir):
        record_killed_chunk(log_dir)  # held alone: a chunk start left behind is one a kill cut off
        progress = ledger.read_progress(log_dir)
        if progress is None:
            progress = {"args": args, "target": task.iterations, "first": start_iteration(task), "done": 0,
                        "finished": False, "chunks": []}
        elif _experiment(progress["args"]) != _experiment(args):
            ran, given = set(_experiment(progress["args"])), set(_experiment(args))
            alone = [", ".join(sorted(only)) or "none" for only in (ran - given, given - ran)]
            raise UserError(f"{log_dir} holds a run of other flags (the run's alone: {alone[0]}; this call's alone: "
                            f"{alone[1]}): repeat them (only --iterations, --time-limit-min and the --ppo speed flags "
                            "may change), or use another --root")
        elif task.iterations != progress["target"]:  # a longer (or shorter) target: pass 2 extends pass 1
            progress["target"], progress["finished"] = task.iterations, progress["done"] >= task.iterations
        if progress["finished"]:
            return _finished_already(log_dir, progress)
        progress["args"] = args
        newest = ledger.newest_checkpoint(log_dir)
        if newest is None and progress["done"] > 0:  # a fresh start here would silently throw its iterations away
            root = next((p for p in log_dir.parents if (p / "campaign.json").is_file()), log_dir.parent)
            raise UserError(f"{log_dir} has trained {progress['done']} iterations but holds no checkpoint: if it is "
                            f"parked, run `python scripts/paper.py unpark --root {root} --keep "
                            f"{log_dir.relative_to(root)}` first; else bring its newest model_*.pt back, or delete "
                            "its progress.json to start afresh")
        if isinstance(task, FinetuneTask):  # p_max climbs over the stage's whole length, every chunk alike
            if task.p_max_iterations not in (0, progress["target"]):
                raise UserError(f"--p-max-iterations {task.p_max_iterations}: a campaign's finetune ramps p_max over "
                                f"its --iterations ({progress['target']}): drop --p-max-iterations")
            task = dataclasses.replace(task, p_max_iterations=progress["target"])
        fresh_moments = False
        if newest is not None:  # count by checkpoint iterations, as a killed call leaves no summary
            saved = load_checkpoint(newest, "--resume")
            to_go = progress["first"] + progress["target"] - int(saved["iter"]) - 1
            task = dataclasses.replace(task, resume=str(newest), iterations=to_go)
            fresh_moments = MOMENTS_DROPPED in saved
            print(f"{log_dir}: resuming from {newest.name}, {to_go} of {progress['target']} iterations to go"
                  + (" (its Adam moments were dropped when it finished: they start afresh)" if fresh_moments else ""))
        (log_dir / "progress.json").write_text(json.dumps(progress, indent=1))
        start = int(saved["iter"]) + 1 if newest is not None else progress["first"]
        (log_dir / PENDING).write_text(json.dumps(_pending(task, start)))
        summary = train(task)
        reason = summary.get("stop_reason")
        progress["done"] = summary["start_iteration"] + summary["iterations"] - progress["first"]
        progress["finished"] = (progress["done"] >= progress["target"]
                                or not (reason or "").startswith("--time-limit-min"))
        progress["chunks"].append({
            "date": time.strftime("%Y-%m-%d", time.gmtime()), "device_name": summary["device_name"],
            "start_iteration": summary["start_iteration"], "iterations": summary["iterations"],
            "num_envs": summary["num_envs"], "env_steps_per_s": round(summary["env_steps_per_s"]),
            "wall_time_s": round(summary["wall_time_s"], 1), "setup_s": round(summary["setup_s"], 1),
            "started_utc": summary["started_utc"], "stop_reason": reason,
            "plateau_iteration": summary.get("plateau_iteration"), "command": summary["command"],
            **({"fresh_optimizer_moments": True} if fresh_moments else {})})
        (log_dir / "progress.json").write_text(json.dumps(progress, indent=1))
        (log_dir / PENDING).unlink()
        _tidy(log_dir)
    return summary


def _finished_already(log_dir: Path, progress: dict) -> dict:
    print(f"{log_dir}: finished already ({progress['done']} iterations)")
    return json.loads((log_dir / "summary.json").read_text())


PENDING = "chunk.json"
"""A chunk's start, written before it trains and removed once its record is written: a kill leaves it behind."""


def _pending(task, start_iteration: int) -> dict:
    from ..learning.train import device_name, env_count, resolve_device

    device = resolve_device(task.device)
    return {"date": time.strftime("%Y-%m-%d", time.gmtime()), "device_name": device_name(device),
            "start_iteration": start_iteration, "num_envs": env_count(task, device),
            "steps_per_env": task.ppo.num_steps_per_env,
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "command": " ".join(["python", *sys.argv])}  # as train's summary gives it


def _saved_unix(checkpoint: Path) -> float | None:
    import torch  # here: `paper.py status` needs no torch

    infos = torch.load(checkpoint, map_location="cpu", weights_only=False).get("infos")
    return infos.get("saved_unix") if isinstance(infos, dict) else None


def record_killed_chunk(log_dir: Path) -> bool:
    """Record the chunk a kill left unrecorded (its PENDING start) by the newest checkpoint it wrote: iterations to
    it, wall time from the chunk's start (setup included) to that checkpoint's save (None where the checkpoint
    does not say). A start the record already covers (a kill between the two writes) is dropped. Returns whether
    it recorded. Call it holding the folder (_only_writer): a live chunk's start is no killed one."""
    pending_path, progress = Path(log_dir) / PENDING, ledger.read_progress(log_dir)
    if not pending_path.is_file() or progress is None:
        return False
    pending, newest = json.loads(pending_path.read_text()), ledger.newest_checkpoint(log_dir)
    iterations = (parking.checkpoint_iteration(newest) + 1 if newest else 0) - pending["start_iteration"]
    recorded = pending["start_iteration"] < progress["first"] + progress["done"]
    if iterations > 0 and not recorded:
        started = calendar.timegm(time.strptime(pending["started_utc"], "%Y-%m-%dT%H:%M:%SZ"))
        saved = _saved_unix(newest)
        wall = max(saved - started, 1.0) if saved is not None else None
        progress["chunks"].append({
            **{k: pending[k] for k in ("date", "device_name", "start_iteration", "num_envs")}, "iterations": iterations,
            "env_steps_per_s": (round(pending["num_envs"] * pending["steps_per_env"] * iterations / wall)
                                if wall else None),
            "wall_time_s": round(wall, 1) if wall else None, "setup_s": None, "started_utc": pending["started_utc"],
            "stop_reason": "killed: recorded from its newest checkpoint", "plateau_iteration": None,
            "command": pending["command"]})
        progress["done"] = max(progress["done"], pending["start_iteration"] + iterations - progress["first"])
        (Path(log_dir) / "progress.json").write_text(json.dumps(progress, indent=1))
    pending_path.unlink()
    return iterations > 0 and not recorded


def drop_optimizer_moments(checkpoint: Path) -> bool:
    """Drop the Adam moments (two thirds of a checkpoint) of a finished adversary or finetune: a frozen policy
    needs its weights only, and every call carries the whole tree. The optimizers' groups (the adaptive learning
    rate) stay, so a pass 2 that extends the run resumes with fresh moments. Returns whether the file changed."""
    import torch  # here: `paper.py status` needs no torch

    data = torch.load(checkpoint, map_location="cpu", weights_only=False)
    if MOMENTS_DROPPED in data:
        return False
    for key in ("optimizer_state_dict", "rnd_optimizer_state_dict"):
        if key in data:
            data[key] = {**data[key], "state": {}}
    data[MOMENTS_DROPPED] = int(data.get("iter", 0))
    torch_save_whole(checkpoint, data)  # a kill mid-write keeps the full file
    return True


def tidy_run(log_dir: Path) -> bool:
    """The curves into curves.csv, only the newest checkpoint kept and a killed chunk recorded: what a chunk leaves
    when it ends, and what a killed chunk's folder is brought back to (gpu_session.sh runs `paper.py tidy` before it
    packs). A finished adversary or finetune drops its Adam moments; Stage I keeps them, since Stage III goes on
    with them. Returns False, touching nothing, while a chunk trains in the folder."""
    try:
        with _only_writer(log_dir):
            _tidy(log_dir)
    except UserError:
        return False
    return True


def _tidy(log_dir: Path) -> None:
    ledger.export_curves(log_dir)
    for partial in Path(log_dir).glob("model_*.pt.partial"):
        partial.unlink()  # a save or drop_optimizer_moments killed mid-write
    newest = ledger.prune_checkpoints(log_dir)
    record_killed_chunk(log_dir)
    progress = ledger.read_progress(log_dir)
    if newest is not None and progress and progress["finished"] and progress["args"][1] != "locomotion":
        drop_optimizer_moments(newest)


def tidy(root: str | Path) -> list[Path]:
    """tidy_run every run folder under root; returns those it tidied (none that a chunk is training)."""
    return [run for run in ledger.run_dirs(Path(root)) if tidy_run(run)]
