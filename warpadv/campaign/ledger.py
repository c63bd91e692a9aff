"""A campaign's ledger: what every run has done, read from its stage folder.

Each stage folder keeps, beside its newest checkpoint, `progress.json` (the flags, the target, the
first iteration, the iterations done and one record per chunk: date, device, iterations, env-steps/s,
command) and `curves.csv` (the logged curves of every chunk, merged by iteration). TensorBoard event
files stay out of git, so the curves outlive the machine that wrote them. `chunks` trains and tidies those
folders; `ledger(root)` gives one entry per run and `paper.py status` prints them.
"""
from __future__ import annotations

import calendar
import csv
import io
import json
import statistics
import time
import zipfile
from pathlib import Path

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
"""Table IV's value of a run: the mean count per step over its last TABLE4_TAIL settled iterations."""
RESUME_WARMUP = 10
"""Iterations from each resumed chunk's start that a run's statistics and curves leave out: a resumed chunk starts
every env afresh at once, so no robot falls at first and then many fall together (Table V's adversaries on
2026-12-22: count per step 0, then 2-9, then 15-32, against 12 and 27 when settled, for 4-5 iterations)."""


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


def settled_curves(log_dir: Path, column: str, length: int | None = None) -> tuple[list[int], list[float]]:
    """read_curves less the RESUME_WARMUP iterations from each resumed chunk's start (progress.json's chunks); of the
    run's first `length` iterations where given (a pass that a longer run has gone beyond)."""
    progress = read_progress(log_dir) or {}
    starts = [c["start_iteration"] for c in progress.get("chunks", []) if "start_iteration" in c]
    first = progress.get("first", min(starts, default=0))
    unsettled = {i for s in starts if s > first for i in range(s, s + RESUME_WARMUP)}
    pairs = [(i, v) for i, v in zip(*read_curves(log_dir, column))
             if i not in unsettled and (length is None or i < first + length)]
    return [i for i, _ in pairs], [v for _, v in pairs]


def trailing_mean(values: list[float], window: int) -> list[float]:
    """Each value's mean with the window - 1 before it (fewer at the start): a curve as a reader sees its trend."""
    sums = [0.0]
    for v in values:
        sums.append(sums[-1] + v)
    return [(sums[i + 1] - sums[max(0, i + 1 - window)]) / min(i + 1, window) for i in range(len(values))]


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


def tail_mean(log_dir: Path, column: str, length: int | None = None) -> float | None:
    """The mean of the last TABLE4_TAIL settled values (of the run's first `length` iterations where given)."""
    values = settled_curves(log_dir, column, length)[1][-TABLE4_TAIL:]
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


# ---------------------------------------------------------------- a stage folder's progress record
def read_progress(log_dir: Path) -> dict | None:
    """What the chunks of a stage have done so far: {"args", "target", "first" (the first iteration the stage
    trains: 0, or after its --resume or, for a finetune, its victim), "done", "finished", "chunks"} (None: never
    run through train_stage)."""
    path = Path(log_dir) / "progress.json"
    return json.loads(path.read_text()) if path.is_file() else None


def recorded_flag(log_dir: Path, flag: str) -> str | None:
    """The value of `flag` in the arguments a stage's chunks ran with (the last one, as tyro reads it); None where the
    folder holds no run or its run had no such flag."""
    args = (read_progress(log_dir) or {}).get("args", [])
    values = [v for f, v in zip(args, args[1:]) if f == flag]
    return values[-1] if values else None


def finished(log_dir: Path) -> bool:
    """A stage is done when its last chunk ran to its end or stopped on its own rule (a plateau), not
    on --time-limit-min or a kill."""
    progress = read_progress(log_dir)
    return progress["finished"] if progress else (Path(log_dir) / "summary.json").is_file()
