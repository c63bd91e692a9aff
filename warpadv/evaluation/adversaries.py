"""Adversaries side by side on one victim (Table IV's rows, the memory rows): each frozen on the victim it trained
on, at the paper's 240 agents, and live in plain MuJoCo beside Newton (its attack transfer). One JSON file a run
under the output folder, `attack_success_<adversary>.json` and `attack_transfer_<adversary>_<terrain>.json` (what
`evaluate.py attack-success` and `sim2sim --adversary` write, by adversary); a file that holds the same adversary and
sizes is kept, so a cut-off evaluation resumes, and one markdown file tables them.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import UserError
from ..files import write_whole
from ..kernels.terminations import TERMINATION_TERMS
from .attack_transfer import attack_transfer
from .budget import AdversarySizes
from .metrics import attack_success
from .report import transfer_section
from .sim2sim import SIM_TERRAINS


PATHS = ("adversary", "victim")
"""The settings that name files: kept where they name the same file, however the path was spelled."""


def run_files(out: Path, name: str, adversary: Path, victim: Path, sizes: AdversarySizes
              ) -> dict[str, tuple[str | None, dict | None]]:
    """The files of one adversary's runs under out, {file name: (its transfer terrain or None for the frozen attack,
    its result where kept or None where still to run)}. A file is kept where it holds the same adversary, sizes and
    (where it records one: the frozen attack's files before 2026-12-25 do not) victim; one cut off mid-way runs
    again. Refuses, in one line, a file of another: nothing there is overwritten."""
    common = {"adversary": str(adversary), "victim": str(victim)}
    wanted = {f"attack_success_{name}.json": (None, {**common, "num_envs": sizes.num_envs, "steps": sizes.steps})}
    if sizes.transfer_trials:
        wanted |= {f"attack_transfer_{name}_{t}.json": (t, {**common, "trials": sizes.transfer_trials,
                                                            "duration_s": sizes.transfer_s}) for t in SIM_TERRAINS}
    files = {}
    for file, (terrain, settings) in wanted.items():
        saved = _read(out / file)
        differ = [k for k, v in settings.items() if saved is not None and k in saved and not _same(k, saved[k], v)]
        if differ:
            raise UserError(f"{out / file} holds another {' and '.join(differ)} ("
                            f"{'; '.join(f'{saved[k]}, not {settings[k]}' for k in differ)}): give another --out, "
                            "or the --root and sizes it was run with; nothing was run")
        whole = saved is not None and all(k in saved for k in settings if k != "victim") and (
            terrain is None or "transfer_ratio" in saved)
        files[file] = (terrain, saved if whole else None)
    return files


def _read(path: Path) -> dict | None:
    """A run's file, None where there is none or it was cut off mid-write."""
    try:
        return json.loads(path.read_text()) if path.is_file() else None
    except json.JSONDecodeError:
        return None


def _same(key: str, saved, wanted) -> bool:
    return Path(saved).resolve() == Path(wanted).resolve() if key in PATHS else saved == wanted


def evaluate_adversaries(adversaries: dict[str, dict], out: str | Path, sizes: AdversarySizes = AdversarySizes(),
                         device: str = "cpu", summary: str = "adversaries.md") -> dict[str, dict[str, dict]]:
    """Run what `out` lacks for each adversary ({name: {"label", "checkpoint", "victim", "curve"}}: `curve` its
    training count per step, or None), then table them in out/`summary`. Every file, kept or needed, is checked
    before the first run. Returns {name: {file name: result}}."""
    out = Path(out)
    sizes.check()
    files = {name: run_files(out, name, Path(a["checkpoint"]), Path(a["victim"]), sizes)
             for name, a in adversaries.items()}
    todo = [(name, file, terrain) for name, runs in files.items() for file, (terrain, kept) in runs.items()
            if kept is None]
    needed = dict.fromkeys(p for name, _, _ in todo for p in (adversaries[name]["checkpoint"],
                                                              adversaries[name]["victim"]))
    if missing := [str(p) for p in needed if not Path(p).is_file()]:
        raise UserError(f"no file {', '.join(missing)} to evaluate: unpark it (`paper.py unpark`), or, where its run "
                        f"has trained past it, restore it from git's history (`git log --all -- PATH`, then `git show "
                        "COMMIT:PATH > PATH`); nothing was run")
    print(f"{len(todo)} runs to make, {sum(len(r) for r in files.values()) - len(todo)} kept in {out}", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    for name, file, terrain in todo:
        a = adversaries[name]
        if terrain is None:
            result = attack_success(a["victim"], a["checkpoint"], sizes.num_envs, sizes.steps, device)
            write_whole(out / file, json.dumps({**result, "victim": str(a["victim"])}, indent=2))
        else:  # it rewrites its file after each of its four runs
            attack_transfer(a["victim"], a["checkpoint"], sizes.transfer_trials, sizes.transfer_s, terrain,
                            device=device, out=out / file)
        files[name][file] = (terrain, _read(out / file))
    results = {name: {file: r for file, (_, r) in runs.items()} for name, runs in files.items()}
    (out / summary).write_text(markdown(adversaries, results, sizes))
    return results


def markdown(adversaries: dict[str, dict], files: dict[str, dict[str, dict]], sizes: AdversarySizes) -> str:
    """The summary: the frozen attack's table, then the attack transfer's (report.md's section)."""
    lines = ["# Adversaries on their victim", "",
             f"Each adversary frozen on the victim it trained on, {sizes.num_envs} robots, every one attacked, "
             f"{sizes.steps} steps. The training curve: the count per step at the training's env count over its last "
             "settled iterations (`paper.py results`).", "",
             "| Row | Adversary | Episodes | Falls per finished episode | Terminations per episode: "
             f"{' / '.join(TERMINATION_TERMS)} | Count per step ({sizes.num_envs} envs) | Training curve, count per "
             "step |", "|---" * 7 + "|"]
    transfers = {}
    for name, a in adversaries.items():
        r = files[name][f"attack_success_{name}.json"]
        terms = " / ".join(_num(r["per_term"].get(t), 3) for t in TERMINATION_TERMS)
        lines.append(f"| {a['label']} | `{r['adversary']}` | {r['episodes']} | {_num(r['fall_rate'], 3)} | {terms} | "
                     f"{_num(r['count_per_step'], 2)} | {_num(a['curve'], 2)} |")
        transfers[a["label"]] = {f"attack_transfer_{t}": files[name][f"attack_transfer_{name}_{t}.json"]
                                 for t in SIM_TERRAINS if f"attack_transfer_{name}_{t}.json" in files[name]}
    return "\n".join(lines) + "\n\n" + transfer_section(transfers, column="Adversary")


def _num(x: float | None, digits: int) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"
