"""Ship a campaign's policies: its victim (Stage I), Ours' adversary and Ours' finetune become assets/policies'
locomotion.pt, adversary.pt and finetuned.pt, the defaults of every later stage, each beside a record of how it was
trained (`paper.py ship`). The record comes from the run's own folder: its command, chunks (date, device,
iterations, env-steps/s, wall time), curves and the report that judged it. The run's checkpoint then becomes a
relative link to the shipped file: every device call carries the whole tree, and a link travels as a link, so the
bytes travel once (the victim and Ours' adversary are 10 MB of the tree).
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
from pathlib import Path

from ..errors import UserError
from ..policies.checkpoint import file_digest
from ..policies.frozen import POLICY_DIR, SHIPPED
from . import ledger, parking
from .experiments import TABLES, VICTIM_SEED, adversary_dir, finetune_dir, stage1_dir

CURVE_EVERY = 100
"""A record's curves: means over blocks of CURVE_EVERY iterations of the run's settled curves (curves.csv holds
every iteration)."""
CURVE_COLUMNS = ("terrain_level", "episode_metric", "count_per_step", "lin_vel_error", "ang_vel_error")
EVALUATED = {"victim": "baseline", "finetuned": "ours"}
"""The Table V report's row that judged each shipped role."""
STAGES = {"victim": "I (locomotion): the campaign's victim", "adversary": "II (attack): Table V's Ours adversary",
          "finetuned": "III (finetune): Table V's Ours row, the victim finetuned under Ours' adversary"}


def shipped_runs(root: Path, seed: int = VICTIM_SEED, pass_: int | None = None) -> dict[str, Path]:
    """{role: stage folder} of what ships from root (Ours' finetune of the pass), or one line naming what is not
    ready and what to run."""
    ours = TABLES["table5"]["ours"]
    runs = {"victim": stage1_dir(root, seed), "adversary": adversary_dir(root, ours.adversary, seed),
            "finetuned": finetune_dir(root, "ours", seed, pass_)}
    verdict = ledger.read_campaign(root).get("victim")
    if not (verdict and verdict["accepted"] and ledger.judged(verdict, ledger.newest_checkpoint(runs["victim"]))):
        raise UserError(f"{root}'s Stage I is not judged its victim: evaluate it and run `python scripts/paper.py "
                        f"victim --report RESULTS_JSON --root {root}` first")
    for role, run in runs.items():
        if parking.parked_in(root, run):
            raise UserError(f"{run}'s checkpoint is parked (the {role} that ships): run `python scripts/paper.py "
                            f"unpark --root {root}` first")
        if ledger.newest_checkpoint(run) is None or not ledger.finished(run):
            at = f" --pass {pass_}" if pass_ else ""
            raise UserError(f"{run} is not a finished run (the {role} that ships): train it to its end with "
                            f"`python scripts/paper.py table5 ours{at} --root {root} ...` first")
    faced, ships = ledger.recorded_flag(runs["finetuned"], "--adversary"), ledger.newest_checkpoint(runs["adversary"])
    if faced and not Path(faced).is_file():  # recorded as train.py was given it: from the repository's root
        faced = str(POLICY_DIR.parents[1] / faced)
    if faced and not (Path(faced).is_file() and os.path.samefile(faced, ships)):
        raise UserError(f"{runs['finetuned']} trained against {faced}, not the adversary that ships ({ships}): ship "
                        "the pass whose finetune faced it (--pass P)")
    return runs


def _git(*args: str) -> str | None:
    """git's answer, or None where there is no git or no answer (a tree without history)."""
    try:
        done = subprocess.run(["git", *args], capture_output=True, text=True)
    except OSError:
        return None
    return (done.stdout.strip() or None) if done.returncode == 0 else None


def _curves(run: Path) -> dict:
    """The run's settled curves as means over consecutive blocks of CURVE_EVERY iterations (a single iteration's
    value is noisy: few episodes end in one), each row named by its block's last iteration."""
    rows = {}
    for c in CURVE_COLUMNS:
        for i, v in zip(*ledger.settled_curves(run, c)):
            rows.setdefault(i // CURVE_EVERY, {}).setdefault(c, []).append((i, v))
    table = []
    for block in sorted(rows):
        cols = rows[block]
        last = max(i for pairs in cols.values() for i, _ in pairs)
        table.append([last, *(round(statistics.mean(v for _, v in cols[c]), 4) if c in cols else None
                              for c in CURVE_COLUMNS)])
    return {"columns": ["last iteration", *CURVE_COLUMNS], "block": CURVE_EVERY, "rows": table}


def _evaluation(report: Path | None, data: dict | None, row: str | None, shipping: dict[str, tuple[Path, str]],
                role: str) -> dict | None:
    """The report's metrics of Table V's row (None where it has none), or one line where the report evaluated
    another file than the role's or faced another adversary (shipping: {role: (checkpoint, digest)})."""
    if data is None or row not in data.get("finished", []):
        return None
    (checkpoint, digest), (adversary, adversary_digest) = shipping[role], shipping["adversary"]
    if data["digests"][row] != digest or data["settings"]["adversary"] != adversary_digest:
        raise UserError(f"--report {report} evaluated another {row} or adversary than {checkpoint} and {adversary}: "
                        f"evaluate these (`python scripts/paper.py evaluate`), or ship without --report")
    return {"report": str(report), "device": data["device"], "num_envs": data["budget"]["num_envs"],
            "adversary": data["settings"]["adversary"], "metrics": _without_lists(data["results"][row])}


def _without_lists(metrics: dict) -> dict:
    """The metrics less their per-agent lists (the report keeps those)."""
    return {k: _without_lists(v) if isinstance(v, dict) else v for k, v in metrics.items() if not isinstance(v, list)}


def _in_repo(path: Path) -> str:
    """path as the repository names it (relative to its root), where it lies inside it."""
    repo = POLICY_DIR.parents[1]
    return str(path.resolve().relative_to(repo)) if path.resolve().is_relative_to(repo) else str(path)


def record(role: str, run: Path, checkpoint: Path, digest: str, shipped: Path, evaluation: dict | None,
           verdict: dict | None) -> dict:
    """What a shipped file's .json says: its source, how it was trained, its curves and its evaluation."""
    progress = ledger.read_progress(run)
    chunks = progress["chunks"]
    task = json.loads((run / "task.json").read_text())
    num_envs = json.loads((run / "summary.json").read_text())["num_envs"]  # task.json's None: the device's default
    done = progress["done"]
    before = _git("log", "-1", "--format=%h", "--", str(shipped)) if shipped.is_file() else None
    replaces = f"git show {before}:{_in_repo(shipped)}" if before else None
    # the commit that wrote the checkpoint, not a later park's that took it out of the tree
    source_commit = _git("log", "-1", "--diff-filter=AM", "--format=%h", "--", str(checkpoint))
    note = shipped.with_suffix(".json")
    if shipped.is_file() and file_digest(shipped) == digest and note.is_file():  # shipped again, the same file:
        replaces = json.loads(note.read_text()).get("replaces")  # what it replaced the first time
    return {
        "file": _in_repo(shipped), "stage": STAGES[role], "source": str(checkpoint), "digest": digest,
        "source_commit": source_commit, "replaces": replaces,
        "reward_weights": task["reward_weights"], "seed": task["seed"], "num_envs": num_envs,
        "iterations": done, "target": progress["target"], "first_iteration": progress["first"],
        "env_steps": done * task["ppo"]["num_steps_per_env"] * num_envs,
        "devices": sorted({c["device_name"] for c in chunks}), "dates": sorted({c["date"] for c in chunks}),
        "training_wall_time_s": round(sum(c["wall_time_s"] or 0.0 for c in chunks), 1),
        "command": "python scripts/train.py " + " ".join(progress["args"]),
        "chunks": chunks,
        "curves": _curves(run), "curves_file": str(run / "curves.csv"),
        "victim_verdict": verdict, "evaluation": evaluation,
    }


def ship(root: str | Path, report: str | Path | None = None, pass_: int | None = None, dest: Path | None = None
         ) -> list[Path]:
    """Copy root's victim, Ours' adversary and Ours' finetune over the shipped policies (in dest, default
    assets/policies) with their records; `report` is a Table V results.json whose Baseline and Ours rows the records
    take. Each run's checkpoint becomes a link to its shipped copy (`link_to_shipped`). Returns the files written."""
    root, report = Path(root), Path(report) if report is not None else None
    if report is not None and not report.is_file():
        raise UserError(f"--report {report} is no file: give a Table V report's results.json (paper.py evaluate)")
    runs = shipped_runs(root, pass_=pass_)
    checkpoints = {role: ledger.newest_checkpoint(run) for role, run in runs.items()}
    shipping = {role: (path, file_digest(path)) for role, path in checkpoints.items()}
    data = json.loads(report.read_text()) if report is not None else None
    verdict = ledger.read_campaign(root)["victim"]  # shipped_runs checked it
    shipped = {role: SHIPPED[role] if dest is None else Path(dest) / SHIPPED[role].name for role in runs}
    records = {role: record(role, runs[role], *shipping[role], shipped[role],
                            _evaluation(report, data, EVALUATED.get(role), shipping, role),
                            verdict if role == "victim" else None)
               for role in runs}  # every check before the first write
    written = []
    for role, checkpoint in checkpoints.items():
        shipped[role].parent.mkdir(parents=True, exist_ok=True)
        if checkpoint.resolve() != shipped[role].resolve():  # shipped before, and linked to it since
            shutil.copyfile(checkpoint, shipped[role])
        note = shipped[role].with_suffix(".json")
        note.write_text(json.dumps(records[role], indent=1) + "\n")
        link_to_shipped(checkpoint, shipped[role])
        written += [shipped[role], note]
    return written


def link_to_shipped(checkpoint: Path, shipped: Path) -> None:
    """Replace a run's checkpoint by a relative link to its shipped copy, the same bytes. Training that goes on
    in the run saves new checkpoints beside it and unlinks it, which leaves the shipped file alone."""
    if checkpoint.is_symlink() and checkpoint.resolve() == shipped.resolve():
        return
    if file_digest(checkpoint) != file_digest(shipped):
        raise UserError(f"{checkpoint} is not {shipped} byte for byte: ship it again (python scripts/paper.py ship)")
    link = checkpoint.with_name(checkpoint.name + ".link")
    link.unlink(missing_ok=True)
    link.symlink_to(os.path.relpath(shipped.resolve(), checkpoint.parent.resolve()))
    link.replace(checkpoint)  # atomic: the run never lacks its checkpoint
