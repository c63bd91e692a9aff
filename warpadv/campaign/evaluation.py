"""What a campaign's reports evaluate: Table V's policies trained so far under a root (Baseline and each row's
finetune, in the paper's order) with Ours' adversary they face, each root's Stage I, and the adversaries of Table
IV's rows (or the memory rows') on their victim. `paper.py evaluate`, `paper.py adversaries` and `gpu_session.sh
eval` take their policies from here.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from . import ledger
from .experiments import TABLES, VICTIM_SEED, Row, adversary_dir, checked_pass, finetune_dir

REPORT_TABLES = ("table5", "share")
"""The tables whose policies Table V's report evaluates: the paper's rows, then the attacked share's (beyond it)."""


def report_rows() -> dict[str, Row]:
    """Every row Table V's report may evaluate, the paper's first: {name: Row} (names are unique across them)."""
    return {name: r for table in REPORT_TABLES for name, r in TABLES[table].items()}


def table5_policies(root: str | Path, seed: int = VICTIM_SEED, pass_: int | None = None) -> list[dict]:
    """Table V's policies trained so far under root, in the paper's order: Baseline (Stage I) and each row's
    finetune (of the pass), then the share rows' finetunes (beyond the paper), as {"row", "label", "checkpoint" (its
    newest), "finished", "done"}; with the adversary of Ours (the attacks Table V's policies face) as
    {"row": "adversary", ...} last, where it exists. A parked one's "parked" is the commit that holds it (None where
    it is in the tree)."""
    runs = {(e["run"], e["seed"]): e for e in ledger.ledger(root)}
    wanted = [(name, r.label, "stage1" if r.adversary is None else str(finetune_dir(Path(), name, seed, pass_).parent))
              for name, r in report_rows().items()]
    wanted.append(("adversary", "Ours' adversary", f"adversary/{TABLES['table5']['ours'].adversary}"))
    return [{"row": name, "label": label, "checkpoint": Path(root) / e["checkpoint"], "finished": e["finished"],
             "done": e["done"], "parked": e["parked"]}
            for name, label, run in wanted if (e := runs.get((run, seed))) and e["checkpoint"]]


def table5_evaluation(root: str | Path, unfinished: bool = False, rows: Sequence[str] = (), pass_: int | None = None
                      ) -> tuple[dict[str, Path], Path | None, list[str]]:
    """What Table V's report evaluates under root: {row: checkpoint} of its policies (finetunes of the pass) in the
    paper's order (the finished ones, or every one trained so far with `unfinished`; of `rows` only, where given),
    Ours' adversary they face (None where it is untrained, parked, short of the pass's length or, without
    `unfinished`, unfinished) and a line for each of them left out, saying what to do."""
    lengths = checked_pass(pass_)
    found, left_out = table5_policies(root, pass_=pass_), []
    adversary = next((p for p in found if p["row"] == "adversary"), None)
    at = f" --pass {pass_}" if pass_ else ""
    short = adversary is not None and lengths is not None and adversary["done"] < lengths.attack
    if adversary is None:
        left_out.append(f"Ours' adversary is not trained under {root}: train it first (`paper.py table5 ours{at} "
                        f"--root {root}`)")
    elif short:  # pass 1's adversary would judge pass 2's finetunes
        left_out.append(f"Ours' adversary has trained {adversary['done']} of pass {pass_}'s {lengths.attack} "
                        f"iterations: extend it first (`paper.py table5 ours{at} --stage attack --root {root}`)")
    elif adversary["parked"]:
        left_out.append(f"Ours' adversary is parked in commit {adversary['parked'][:12]}: run `python scripts/paper.py "
                        f"unpark --root {root} --keep table5:ours` first")
    elif not (adversary["finished"] or unfinished):  # its file changes as it trains: a report would not resume
        left_out.append(f"Ours' adversary is not finished ({adversary['checkpoint'].name}): let it finish, or pass "
                        "--unfinished")
    policies = {}
    for p in found:
        if p["row"] == "adversary" or rows and p["row"] not in rows:
            continue
        if p["parked"]:
            left_out.append(f"{p['row']} is parked in commit {p['parked'][:12]}: `paper.py unpark` it to evaluate it")
        elif not (p["finished"] or unfinished):
            left_out.append(f"{p['row']} is not finished ({p['checkpoint'].name}): pass --unfinished to evaluate it")
        else:
            policies[p["row"]] = p["checkpoint"]
    usable = adversary and not short and not adversary["parked"] and (adversary["finished"] or unfinished)
    return policies, adversary["checkpoint"] if usable else None, left_out


def stage1_policies(roots: Sequence[str | Path], seed: int = VICTIM_SEED) -> list[dict]:
    """Each root's Stage I of seed (its ledger's newest checkpoint), as table5_policies gives them, named
    <root>_stage1: what `gpu_session.sh eval` compares by default, beside the shipped walker."""
    found = []
    for root in map(Path, roots):
        found += [{"row": f"{root.name}_stage1", "label": f"{root.name}'s Stage I",
                   "checkpoint": root / e["checkpoint"], "finished": e["finished"], "done": e["done"],
                   "parked": e["parked"]}
                  for e in ledger.ledger(root) if e["run"] == "stage1" and e["seed"] == seed and e["checkpoint"]]
    return found


def table4_adversaries(root: str | Path, table: str = "table4", pass_: int | None = None, seed: int = VICTIM_SEED
                       ) -> tuple[dict[str, dict], list[str]]:
    """The adversaries of a table's rows under root, once each, in its order: {adversary: {"label", "checkpoint"
    (at the pass's Stage II length, which a run extended since no longer holds in its folder; without a pass, the
    finished run's newest), "victim" (the one it trained on), "curve" (its training count per step there)}}, and a
    line for each row left out: untrained, short of the pass, or, without one, unfinished."""
    lengths = checked_pass(pass_)
    runs = {(e["run"], e["seed"]): e for e in ledger.ledger(root)}
    found: dict[str, dict] = {}
    left_out = []
    for name, r in TABLES[table].items():
        run, log_dir = f"adversary/{r.adversary}", adversary_dir(Path(root), r.adversary, seed)
        if r.adversary in found:  # the memory rows' MLPs are Table IV's runs
            continue
        if (e := runs.get((run, seed))) is None:
            left_out.append(f"{name}: {run} (seed {seed}) is not trained under {root}")
        elif lengths is None and not e["finished"]:
            left_out.append(f"{name}: {run} has not finished ({e['done']} of {e['target']} iterations): let it "
                            "finish, or give the --pass it has reached")
        elif lengths is not None and e["done"] < lengths.attack:
            left_out.append(f"{name}: {run} has trained {e['done']} of pass {pass_}'s {lengths.attack} iterations")
        elif (victim := ledger.recorded_flag(log_dir, "--victim")) is None:
            left_out.append(f"{name}: {run} recorded no --victim: evaluate it with `evaluate.py attack-success`")
        else:
            first = (ledger.read_progress(log_dir) or {}).get("first", 0)
            checkpoint = Path(root) / e["checkpoint"] if lengths is None else log_dir / (
                f"model_{first + lengths.attack - 1}.pt")
            found[r.adversary] = {"row": name, "label": r.label, "checkpoint": checkpoint,
                                  "victim": victim,
                                  "curve": ledger.tail_mean(log_dir, "count_per_step",
                                                            None if lengths is None else lengths.attack)}
    return found, left_out
