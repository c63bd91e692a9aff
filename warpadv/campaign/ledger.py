"""A campaign's runs: one stage trained in resumable chunks, and the ledger of what every run has done.

Each stage folder keeps, beside its newest checkpoint, `progress.json` (the flags, the target, the
first iteration, the iterations done and one record per chunk: date, device, iterations, env-steps/s,
command) and `curves.csv` (the logged curves of every chunk, merged by iteration). TensorBoard event
files stay out of git, so the curves outlive the machine that wrote them. `train_stage` runs one chunk
of a stage (resuming it, extending it to a larger --iterations, refusing other flags); `tidy` brings a
folder that a killed chunk left back to that form, the chunk recorded by its newest checkpoint;
`ledger(root)` gives one entry per run and `paper.py status` prints them.
"""

from __future__ import annotations

import calendar
import contextlib
import csv
import dataclasses
import fcntl
import io
import json
import statistics
import sys
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

from ..errors import UserError
from . import parking

CURVES = {
    "terrain_level": "/curriculum/terrain_level",
    "episode_metric": "/termination/episode_metric",
    "count_per_step": "/termination/count_per_step",
    "lin_vel_error": "/tracking/lin_vel_error",
    "ang_vel_error": "/tracking/ang_vel_error",
    "env_steps_per_s": "Perf/total_fps",
    "mean_reward": "Train/mean_reward",
    "episode_length": "Train/mean_episode_length",
}
"""curves.csv's columns (after `iteration`) and the logged scalar each one is read from."""
TABLE4_TAIL = 100
"""Table IV's value of a run: the mean count per step over its last TABLE4_TAIL logged iterations."""


def export_curves(log_dir: Path) -> Path:
    """Merge the curves in log_dir's TensorBoard events into log_dir/curves.csv (rows kept by iteration, a
    later chunk's value winning), so a fresh machine's chunk extends the curve instead of replacing it. An
    unchanged file is not rewritten: a device call packs only what changed since it began."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    path = log_dir / "curves.csv"
    rows: dict[int, dict[str, str]] = {}
    old = path.read_bytes().decode() if path.is_file() else None  # as written: csv ends its lines in \r\n
    if old is not None:
        rows = {int(r["iteration"]): r for r in csv.DictReader(io.StringIO(old, newline=""))}
    acc = EventAccumulator(str(log_dir), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for column, tag in CURVES.items():
        for event in acc.Scalars(tag) if tag in tags else ():
            rows.setdefault(event.step, {"iteration": str(event.step)})[column] = f"{event.value:.6g}"
    new = io.StringIO(newline="")
    writer = csv.DictWriter(new, ["iteration", *CURVES], restval="")
    writer.writeheader()
    writer.writerows(rows[i] for i in sorted(rows))
    if new.getvalue() != old:
        with path.open("w", newline="") as f:
            f.write(new.getvalue())
    return path


def read_curves(log_dir: Path, column: str) -> tuple[list[int], list[float]]:
    """(iterations, values) of one curves.csv column, skipping iterations that did not log it."""
    path = Path(log_dir) / "curves.csv"
    if not path.is_file():
        return [], []
    with path.open() as f:
        pairs = [(int(r["iteration"]), float(r[column])) for r in csv.DictReader(f) if r.get(column)]
    return [i for i, _ in pairs], [v for _, v in pairs]


def model_files(log_dir: Path) -> list[Path]:
    """A run's model_<iteration>.pt files, oldest first."""
    return sorted(Path(log_dir).glob("model_*.pt"), key=parking.checkpoint_iteration)


def _checkpoints(log_dir: Path) -> list[Path]:
    """A run's whole checkpoints, oldest first: a file a killed copy cut short has no zip directory at its end
    (Runner.save itself writes a temporary file and renames it)."""
    return [f for f in model_files(log_dir) if zipfile.is_zipfile(f)]


def newest_checkpoint(log_dir: Path) -> Path | None:
    """What a resume starts from: the run's newest whole checkpoint."""
    saved = _checkpoints(log_dir)
    return saved[-1] if saved else None


def prune_checkpoints(log_dir: Path) -> Path | None:
    """Keep only the newest whole model_*.pt of a run (what a resume needs) and return it."""
    newest = newest_checkpoint(log_dir)
    for old in model_files(log_dir):
        if old != newest:
            old.unlink()
    return newest


def run_dirs(root: Path) -> list[Path]:
    """Every stage folder under root (one that train_stage has run: it holds progress.json)."""
    return sorted(p.parent for p in root.glob("**/progress.json"))


def reach(log_dir: Path) -> int:
    """The iterations a stage has trained: its chunks' record, or further where a killed chunk left checkpoints
    beyond it (the next chunk resumes from them and records them)."""
    progress, newest = read_progress(log_dir) or {"done": 0, "first": 0}, newest_checkpoint(log_dir)
    return max(progress["done"], parking.checkpoint_iteration(newest) + 1 - progress["first"] if newest else 0)


def tail_mean(log_dir: Path, column: str) -> float | None:
    values = read_curves(log_dir, column)[1][-TABLE4_TAIL:]
    return statistics.mean(values) if values else None


def read_campaign(root: str | Path) -> dict:
    """ROOT/campaign.json: the root's reward set and, once judged, its victim verdict ({} before the first command)."""
    path = Path(root) / "campaign.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def ledger(root: str | Path) -> list[dict]:
    """One entry per run under root: row folder, seed, iterations done and target, the chunks' devices and
    dates, the newest checkpoint, its metrics, and env-steps/s; Stage I of seed 1 adds the root's victim verdict
    (None before one)."""
    root = Path(root)
    verdict = read_campaign(root).get("victim")
    entries = []
    for run in run_dirs(root):
        progress = read_progress(run)
        chunks = progress.get("chunks", [])
        newest = newest_checkpoint(run)
        parked = parking.parked_in(root, run)
        summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").is_file() else {}
        task = json.loads((run / "task.json").read_text()) if (run / "task.json").is_file() else {}
        entries.append({
            "run": str(run.relative_to(root).parent),
            "seed": int(run.name[4:]) if run.name[4:].isdigit() else None,
            "task": progress["args"][1],
            "reward_weights": task.get("reward_weights"),
            "done": reach(run),
            "target": progress["target"],
            "finished": progress["finished"],
            "num_envs": summary.get("num_envs"),
            "devices": sorted({c["device_name"] for c in chunks}),
            "dates": sorted({c["date"] for c in chunks}),
            "command": "python scripts/train.py " + " ".join(progress["args"]),
            "checkpoint": str(newest.relative_to(root)) if newest else parked[0] if parked else None,
            "parked": parked[1]["commit"] if parked and not newest else None,
            "plateau_iteration": min((c["plateau_iteration"] for c in chunks if c.get("plateau_iteration")
                                      is not None), default=None),
            "count_per_step": tail_mean(run, "count_per_step"),
            "episode_metric": tail_mean(run, "episode_metric"),
            "terrain_level": tail_mean(run, "terrain_level"),
            "lin_vel_error": tail_mean(run, "lin_vel_error"),
            "terrain_level_by_type": summary.get("terrain_level_by_type"),
            "env_steps_per_s": statistics.mean(rates) if (rates := [c["env_steps_per_s"] for c in chunks
                                                                    if c["env_steps_per_s"] is not None]) else None,
            "chunks": chunks,
            **({"victim": verdict} if run == root / "stage1" / "seed1" else {}),
        })
    return entries


def side_by_side(entries: list[dict]) -> list[dict]:
    """The chunks that trained at once on one device (their training spans overlap), in groups of two or more:
    each group's aggregate env-steps/s is all their env steps over the span from the first start to the last end,
    so a run that trains alone for a while lowers it. What decides how many rows a device call runs."""
    spans = []
    for e in entries:
        for c in e["chunks"]:
            if c.get("started_utc") and c.get("wall_time_s"):  # chunks recorded before it was logged, or killed
                # where their checkpoint gave no save time, have no place in time
                start = calendar.timegm(time.strptime(c["started_utc"], "%Y-%m-%dT%H:%M:%SZ"))
                spans.append((start, start + c["wall_time_s"], c, f"{e['run']}/seed{e['seed']}"))
    groups: list[list] = []
    for span in sorted(spans, key=lambda s: (s[2]["device_name"], s[0])):  # each device's chunks in time order
        group = groups[-1] if groups else None
        if group and span[2]["device_name"] == group[0][2]["device_name"] and span[0] < max(s[1] for s in group):
            group.append(span)
        else:
            groups.append([span])
    return [{"started_utc": g[0][2]["started_utc"], "device_name": g[0][2]["device_name"],
             "runs": [name for *_, name in g], "env_steps_per_s": [c["env_steps_per_s"] for _, _, c, _ in g],
             "aggregate_env_steps_per_s": round(sum(c["env_steps_per_s"] * c["wall_time_s"] for _, _, c, _ in g)
                                                / (max(s[1] for s in g) - g[0][0]))}
            for g in groups if len(g) > 1]


def _fmt(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}g}"


def status_table(entries: list[dict]) -> str:
    """Ledger entries as a markdown table (`paper.py status`)."""
    lines = ["| run | seed | rewards | iterations | device | dates | count/step | episode metric | terrain level | "
             "v_xy err | env-steps/s | checkpoint |", "|---" * 12 + "|"]
    for e in entries:
        done = f"{e['done']} / {e['target']}" + ("" if e["finished"] else " (running)")
        lines.append(f"| {e['run']} | {e['seed']} | {e['reward_weights']} | {done} | {', '.join(e['devices']) or '–'} | "
                     f"{', '.join(e['dates']) or '–'} | {_fmt(e['count_per_step'])} | {_fmt(e['episode_metric'])} | "
                     f"{_fmt(e['terrain_level'])} | {_fmt(e['lin_vel_error'])} | {_fmt(e['env_steps_per_s'])} | "
                     f"{e['checkpoint'] or '–'}{f' (parked: commit {p[:12]})' if (p := e.get('parked')) else ''} |")
    for e in entries:
        if by_type := e.get("terrain_level_by_type"):
            lines.append(f"\nterrain level by type at the end of {e['run']}/seed{e['seed']}: "
                         + ", ".join(f"{name} {level:.2f}" for name, level in by_type.items()))
    for g in side_by_side(entries):
        lines.append(f"\nside by side from {g['started_utc']} on {g['device_name']}: {len(g['runs'])} runs, "
                     f"{g['aggregate_env_steps_per_s']:,} env-steps/s together ({', '.join(g['runs'])}: "
                     f"{', '.join(f'{x:,}' for x in g['env_steps_per_s'])})")
    for e in entries:
        if v := e.get("victim"):
            stale = not judged(v, e["checkpoint"])
            lines.append(f"\nvictim: {victim_line(v)}" + (f"; stale: Stage I is now {e['checkpoint']}, judge it "
                                                          "again (paper.py victim)" if stale else ""))
    return "\n".join(lines)


def judged(verdict: dict, checkpoint: str | Path | None) -> bool:
    """Whether a victim verdict judged this Stage I checkpoint (one extended since is unjudged). By file name: the
    verdict names it as training wrote it, the ledger relative to the root."""
    return checkpoint is not None and Path(verdict["checkpoint"]).name == Path(checkpoint).name


def victim_line(v: dict) -> str:
    """A victim verdict in words: which checkpoint, taken or not, and the numbers it was judged by."""
    return (f"{v['checkpoint']} {'is' if v['accepted'] else 'is not'} the campaign's victim: clean fall rate "
            f"{v['fall_rate']:.3f} over {v['episodes']} episodes (at most {v['bounds']['fall_rate']}), v_xy error "
            f"{v['lin_vel_error']:.3f} m/s (at most {v['bounds']['lin_vel_error']}), {v['num_envs']} envs, "
            f"{v['device']}, {v['date']} ({v['report']})")


def write_ledger(root: str | Path, entries: list[dict]) -> Path:
    """ROOT/ledger.json, the ledger that machines read."""
    path = Path(root) / "ledger.json"
    path.write_text(json.dumps(entries, indent=1) + "\n")
    return path


# ---------------------------------------------------------------- chunked stage runs
def read_progress(log_dir: Path) -> dict | None:
    """What the chunks of a stage have done so far: {"args", "target", "first" (the first iteration the stage
    trains: 0, or after its --resume or, for a finetune, its victim), "done", "finished", "chunks"} (None: never
    run through train_stage)."""
    path = Path(log_dir) / "progress.json"
    return json.loads(path.read_text()) if path.is_file() else None


def finished(log_dir: Path) -> bool:
    """A stage is done when its last chunk ran to its end or stopped on its own rule (a plateau), not
    on --time-limit-min or a kill."""
    progress = read_progress(log_dir)
    return progress["finished"] if progress else (Path(log_dir) / "summary.json").is_file()


MOMENTS_DROPPED = "optimizer_moments_dropped"
"""The key a checkpoint whose Adam moments were dropped carries: the iteration it finished at."""

# How a call computes, not what the run learns: a later call may turn the captured update or TF32 on or off.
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
    progress = read_progress(Path(task.log_dir))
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

    task = _task(args)
    task.validate()  # bad input fails here, before this folder's record changes
    log_dir = Path(task.log_dir)
    with _only_writer(log_dir):
        record_killed_chunk(log_dir)  # held alone: a chunk start left behind is one a kill cut off
        progress = read_progress(log_dir)
        if progress is None:
            progress = {"args": args, "target": task.iterations, "first": start_iteration(task), "done": 0,
                        "finished": False, "chunks": []}
        elif _experiment(progress["args"]) != _experiment(args):
            raise UserError(f"{log_dir} holds a run of other flags ({' '.join(_experiment(progress['args']))}): "
                            "repeat them (only --iterations, --time-limit-min and the --ppo speed flags may change), "
                            "or use another --root")
        elif task.iterations != progress["target"]:  # a longer (or shorter) target: pass 2 extends pass 1
            progress["target"], progress["finished"] = task.iterations, progress["done"] >= task.iterations
        if progress["finished"]:
            print(f"{log_dir}: finished already ({progress['done']} iterations)")
            return json.loads((log_dir / "summary.json").read_text())
        progress["args"] = args
        newest = newest_checkpoint(log_dir)
        if newest is None and progress["done"] > 0:  # a fresh start here would silently throw its iterations away
            root = next((p for p in log_dir.parents if (p / "campaign.json").is_file()), log_dir.parent)
            raise UserError(f"{log_dir} has trained {progress['done']} iterations but holds no checkpoint: if it is "
                            f"parked, run `python scripts/paper.py unpark --root {root} --keep "
                            f"{log_dir.relative_to(root)}` first; else bring its newest model_*.pt back, or delete "
                            "its progress.json to start afresh")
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
    pending_path, progress = Path(log_dir) / PENDING, read_progress(log_dir)
    if not pending_path.is_file() or progress is None:
        return False
    pending, newest = json.loads(pending_path.read_text()), newest_checkpoint(log_dir)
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
    partial = checkpoint.with_name(checkpoint.name + ".partial")  # a kill mid-write keeps the full file
    torch.save(data, partial)
    partial.replace(checkpoint)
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
    export_curves(log_dir)
    for partial in [*Path(log_dir).glob("model_*.pt.partial"), *Path(log_dir).glob("model_*.pt.tmp")]:
        partial.unlink()  # a save or drop_optimizer_moments killed mid-write
    newest = prune_checkpoints(log_dir)
    record_killed_chunk(log_dir)
    progress = read_progress(log_dir)
    if newest is not None and progress and progress["finished"] and progress["args"][1] != "locomotion":
        drop_optimizer_moments(newest)


def tidy(root: str | Path) -> list[Path]:
    """tidy_run every run folder under root; returns those it tidied (none that a chunk is training)."""
    return [run for run in run_dirs(Path(root)) if tidy_run(run)]
