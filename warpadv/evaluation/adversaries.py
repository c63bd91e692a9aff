"""Adversaries side by side on one victim (Table IV's rows, the memory rows): each frozen on the victim it trained
on, at the paper's 240 agents, and live in plain MuJoCo beside Newton (its attack transfer). One JSON file a run
under the output folder, the names `evaluate.py attack-success` and `sim2sim --adversary` give theirs; a file that
holds the same adversary and sizes is kept, so a cut-off evaluation resumes, and one markdown file tables them.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import UserError
from .attack_transfer import attack_transfer
from .budget import AdversarySizes
from .metrics import attack_success
from .report import transfer_section
from .sim2sim import SIM_TERRAINS


def run_files(out: Path, name: str, adversary: Path, victim: Path, sizes: AdversarySizes) -> dict[str, dict | None]:
    """The files of one adversary's runs under out, {file name: its result where kept, None where still to run}.
    Refuses, in one line, a file of another adversary, victim or size: nothing there is overwritten."""
    wanted = {f"attack_success_{name}.json": {"adversary": str(adversary), "num_envs": sizes.num_envs,
                                              "steps": sizes.steps}}
    if sizes.transfer_trials:
        wanted |= {f"attack_transfer_{name}_{t}.json": {"adversary": str(adversary), "victim": str(victim),
                                                        "trials": sizes.transfer_trials,
                                                        "duration_s": sizes.transfer_s} for t in SIM_TERRAINS}
    files = {}
    for file, settings in wanted.items():
        path = out / file
        saved = json.loads(path.read_text()) if path.is_file() else None
        if saved is not None and (differ := [k for k, v in settings.items() if saved.get(k) != v]):
            raise UserError(f"{path} holds another {', '.join(differ)} ({', '.join(str(saved.get(k)) for k in differ)}"
                            f"): give another --out, or the sizes it was run with; nothing was run")
        whole = saved is not None and ("transfer_ratio" in saved or file.startswith("attack_success"))
        files[file] = saved if whole else None  # a transfer cut off mid-way runs again
    return files


def evaluate_adversaries(adversaries: dict[str, dict], out: str | Path, sizes: AdversarySizes = AdversarySizes(),
                         device: str = "cpu", summary: str = "adversaries.md") -> dict[str, dict[str, dict]]:
    """Run what `out` lacks for each adversary ({name: {"label", "checkpoint", "victim", "curve"}}: `curve` its
    training count per step, or None), then table them in out/`summary`. Every file is checked before the first
    run. Returns {name: {file name: result}}."""
    out = Path(out)
    sizes.check()
    files = {name: run_files(out, name, Path(a["checkpoint"]), Path(a["victim"]), sizes)
             for name, a in adversaries.items()}
    if missing := [str(a["checkpoint"]) for name, a in adversaries.items()
                   if None in files[name].values() and not Path(a["checkpoint"]).is_file()]:
        raise UserError(f"no file {', '.join(missing)} to evaluate: unpark it (`paper.py unpark`) or train it; "
                        "nothing was run")
    out.mkdir(parents=True, exist_ok=True)
    for name, a in adversaries.items():
        for file, kept in files[name].items():
            if kept is not None:
                continue
            if file.startswith("attack_success"):
                result = attack_success(a["victim"], a["checkpoint"], sizes.num_envs, sizes.steps, device)
                (out / file).write_text(json.dumps(result, indent=2))
            else:
                terrain = file.removesuffix(".json").rsplit("_", 1)[1]
                attack_transfer(a["victim"], a["checkpoint"], sizes.transfer_trials, sizes.transfer_s, terrain,
                                device=device, out=out / file)
            files[name][file] = json.loads((out / file).read_text())
    (out / summary).write_text(markdown(adversaries, files, sizes))
    return files


def markdown(adversaries: dict[str, dict], files: dict[str, dict[str, dict]], sizes: AdversarySizes) -> str:
    """The summary: the frozen attack's table, then the attack transfer's (report.md's section)."""
    lines = ["# Adversaries on their victim", "",
             f"Each adversary frozen on the victim it trained on, {sizes.num_envs} robots, every one attacked, "
             f"{sizes.steps} steps. The training curve: the count per step at the training's env count over its last "
             "settled iterations (`paper.py results`).", "",
             "| Row | Adversary | Episodes | Falls per finished episode | Terminations per episode: orientation / "
             f"contact | Count per step ({sizes.num_envs} envs) | Training curve, count per step |", "|---" * 7 + "|"]
    transfers = {}
    for name, a in adversaries.items():
        r = files[name][f"attack_success_{name}.json"]
        terms = " / ".join(_num(r["per_term"].get(t), 3) for t in ("orientation", "contact"))
        lines.append(f"| {a['label']} | `{a['checkpoint']}` | {r['episodes']} | {_num(r['fall_rate'], 3)} | {terms} | "
                     f"{_num(r['count_per_step'], 2)} | {_num(a['curve'], 2)} |")
        transfers[a["label"]] = {f"attack_transfer_{t}": files[name][f"attack_transfer_{name}_{t}.json"]
                                 for t in SIM_TERRAINS if f"attack_transfer_{name}_{t}.json" in files[name]}
    return "\n".join(lines) + "\n\n" + transfer_section(transfers, column="Adversary")


def _num(x: float | None, digits: int) -> str:
    return "–" if x is None else f"{x:.{digits}f}"
