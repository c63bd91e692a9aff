"""The paper's experiments as data: every row of Table V, Table IV and Fig. 2 is the task flags of
its stages, run by `scripts/paper.py`; so are the rows beyond the paper (memory, share).

A campaign lives under one root (default logs/paper), one folder per stage and seed: Stage I in
ROOT/stage1/seed<S>, each adversary in ROOT/adversary/<name>/seed<S>, each finetune in
ROOT/finetune/<row>/seed<S> (a pass after the first: ROOT/finetune/<row>/pass<P>/seed<S>). Later
stages find the checkpoints of earlier ones through their summary.json, so rows that share an
adversary (Ours and Ours w/o stochastic termination) train it once, and every row of every seed
attacks and finetunes one Stage I victim, ROOT/stage1/seed1 (the default seed) unless --victim
names another.

ROOT/campaign.json records the root's reward set (Table II's `paper` unless the root's first command
passes --reward-weights tuned): every stage of the root trains under it, and a command that asks for
another is refused. Paper rows run equal lengths: Stage II's plateau is reported, never a stop.

A pass (`--pass P`, PASSES) gives every row its stages' lengths: pass 1 the breadth-first 1,500 and 1,500, pass 2
the paper's 3,000 (Stage II, extended in its folder) and 4,000 (Stage III, afresh from the victim against the longer
adversary, as the paper's pipeline trains it, in the pass's own folder beside pass 1's).
"""

from __future__ import annotations

import json
import shlex
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ..errors import UserError
from ..simulation.config import REWARD_SETS
from . import chunks, ledger, parking

Stage = Literal["all", "attack", "finetune"]
VICTIM_SEED = 1
"""The seed of the Stage I that every row attacks and finetunes (the tasks' default --seed)."""
DEFAULT_REWARDS = "paper"
"""A new root's reward set: Table II's, which the paper trains every stage under."""
VICTIM_BOUNDS = {"fall_rate": 0.10, "lin_vel_error": 0.20}
"""The bar a root's Stage I must pass, unattacked, to be the victim its later rows attack and finetune: falls per
finished episode and the v_xy tracking error [m/s] of an `evaluate.py report` (else the tuned walker's root)."""
MEMORY_HISTORY = "history:16"
"""The memory rows' history: 16 steps (0.32 s at 50 Hz) span a trot's swing, the air time the adversary is denied."""

ADVERSARIES: dict[str, tuple[str, ...]] = {
    "full": (),
    "no_privileged": ("--no-privileged",),
    "no_rnd": ("--no-rnd",),
    "shi": ("--shi",),
    "force_full": ("--force-only",),
    "force_no_air_time": ("--force-only", "--no-air-time"),
    "force_no_thigh_shank_contact": ("--force-only", "--no-thigh-shank-contact"),
    "force_no_contact_forces": ("--force-only", "--no-contact-forces"),
    "force_no_privileged": ("--force-only", "--no-privileged"),
    "force_no_rnd": ("--force-only", "--no-rnd"),
    "force_gru_full": ("--force-only", "--memory", "gru"),
    "force_gru_no_air_time": ("--force-only", "--no-air-time", "--memory", "gru"),
    "force_history_no_air_time": ("--force-only", "--no-air-time", "--memory", MEMORY_HISTORY),
}
"""Stage II adversaries: name -> AttackTask flags. A finetune against one repeats its flags, so it
gives the adversary the observation layout it was trained on."""


@dataclass(frozen=True)
class Row:
    label: str
    """The row's name in the paper."""
    adversary: str | None
    """Key of ADVERSARIES; None for the Stage I baseline."""
    finetune: tuple[str, ...] | None = None
    """FinetuneTask flags beyond the adversary's; None: the row has no Stage III."""


TABLES: dict[str, dict[str, Row]] = {
    "table5": {
        "baseline": Row("Baseline", None),
        "shi": Row("Shi [10]", "shi", ()),  # --shi: 5% of the envs attacked, hard terminations
        "no_privileged": Row("Ours w/o Privileged Info.", "no_privileged", ()),
        "no_rnd": Row("Ours w/o RND", "no_rnd", ()),
        "no_stochastic": Row("Ours w/o Stochastic Termination", "full", ("--env.terminations.no-stochastic",)),
        "ours": Row("Ours", "full", ()),
    },
    # Force-only (+-25 N) adversaries: Table IV's four rows, then Fig. 2's two extra curves.
    "table4": {
        "full": Row("Ours w/ total Privileged Info.", "force_full"),
        "no_air_time": Row("Ours w/o feet airtime", "force_no_air_time"),
        "no_thigh_shank_contact": Row("Ours w/o thigh and shank contact", "force_no_thigh_shank_contact"),
        "no_contact_forces": Row("Ours w/o feet contact forces", "force_no_contact_forces"),
        "no_privileged": Row("Ours w/o Privileged Info. (Fig. 2)", "force_no_privileged"),
        "no_rnd": Row("Ours w/o RND (Fig. 2)", "force_no_rnd"),
    },
    # Issue 16, the paper's hypothesis that memory makes up for a missing air time: force-only, as table4,
    # against the same Stage I; the MLP rows are table4's own adversaries, trained once.
    "memory": {
        "mlp_full": Row("MLP w/ total Privileged Info.", "force_full"),
        "mlp_no_air_time": Row("MLP w/o feet airtime", "force_no_air_time"),
        "gru_full": Row("GRU w/ total Privileged Info.", "force_gru_full"),
        "gru_no_air_time": Row("GRU w/o feet airtime", "force_gru_no_air_time"),
        "history_no_air_time": Row(f"{MEMORY_HISTORY} w/o feet airtime", "force_history_no_air_time"),
    },
    # Beyond the paper, which does not say what share of the envs its own Stage III attacks: Ours' finetune (its
    # adversary, stochastic termination) with part of the envs clean, beside table5's ours (all attacked) and shi (5%,
    # hard terminations). Ours' family lost the clean task with every env attacked and Ours kept it with half
    # (FINDINGS 37): the rest of the family finetunes at half too, each as its table5 row (ours_half is Ours itself).
    # Row names are finetune folders, so they differ from table5's.
    "share": {
        "ours_half": Row("Ours, half the envs attacked", "full", ("--attack.attacked-fraction", "0.5")),
        "ours_5pct": Row("Ours, 5% of the envs attacked (Shi's share)", "full", ("--attack.attacked-fraction", "0.05")),
        "no_stochastic_half": Row("Ours w/o Stochastic Termination, half the envs attacked", "full",
                                  ("--env.terminations.no-stochastic", "--attack.attacked-fraction", "0.5")),
        "no_privileged_half": Row("Ours w/o Privileged Info., half the envs attacked", "no_privileged",
                                  ("--attack.attacked-fraction", "0.5")),
        "no_rnd_half": Row("Ours w/o RND, half the envs attacked", "no_rnd", ("--attack.attacked-fraction", "0.5")),
    },
}
FIG2_ROWS = ("full", "no_privileged", "no_rnd")
"""Fig. 2's curves (force-only adversaries of table4); `paper.py fig2` plots these by default."""
FIGURE_ROWS = {"table4": FIG2_ROWS, "memory": tuple(TABLES["memory"])}
"""The rows `paper.py fig2 --table T` plots: Fig. 2's, or the memory rows' curves in Fig. 2's form."""


def row(table: str, name: str) -> Row:
    if table not in TABLES:
        raise UserError(f"unknown table '{table}': choose one of {', '.join(TABLES)} (or fig2 to plot)")
    if name not in TABLES[table]:
        raise UserError(f"unknown {table} row '{name}': choose one of {', '.join(TABLES[table])}")
    return TABLES[table][name]


def seed_of(flags: Sequence[str]) -> int:
    """The --seed among task flags (the last one wins, as in tyro), else the tasks' default."""
    seed = VICTIM_SEED
    for i, f in enumerate(flags):
        value = flags[i + 1] if f == "--seed" and i + 1 < len(flags) else f[7:] if f.startswith("--seed=") else None
        if value is not None:
            try:
                seed = int(value)
            except ValueError:
                raise UserError(f"--seed must be an integer, got '{value}'") from None
    return seed


def stage1_dir(root: Path, seed: int = VICTIM_SEED) -> Path:
    return Path(root) / "stage1" / f"seed{seed}"


def adversary_dir(root: Path, adversary: str, seed: int = VICTIM_SEED) -> Path:
    return Path(root) / "adversary" / adversary / f"seed{seed}"


@dataclass(frozen=True)
class Pass:
    attack: int
    """Stage II's iterations: one adversary folder across passes, extended to them."""
    finetune: int
    """Stage III's iterations, against the adversary at `attack` iterations or more, in the pass's own folder."""


PASSES = {1: Pass(attack=1500, finetune=1500), 2: Pass(attack=3000, finetune=4000)}
"""The campaign's passes (results/campaign/README.md): pass 1 breadth first, pass 2 the paper's lengths (Sec. III:
Stage III 4,000; Stage II 8,000 in the paper, where 3,000 is what the device time allows)."""


def checked_pass(pass_: int | None) -> Pass | None:
    if pass_ is not None and pass_ not in PASSES:
        raise UserError(f"--pass {pass_} is no pass: choose one of {', '.join(map(str, PASSES))}, or leave it out to "
                        "set the lengths with --iterations")
    return None if pass_ is None else PASSES[pass_]


def finetune_dir(root: Path, row_name: str, seed: int = VICTIM_SEED, pass_: int | None = None) -> Path:
    """A row's finetune of one pass (None: pass 1's folder, its lengths as the flags say)."""
    folder = Path(root) / "finetune" / row_name
    return (folder if pass_ in (None, 1) else folder / f"pass{pass_}") / f"seed{seed}"


def adversary_ready(root: Path, adversary: str, seed: int = VICTIM_SEED, pass_: int | None = None) -> bool:
    """Whether an adversary is finished, at the pass's Stage II length or beyond where a pass is given."""
    adv_dir = adversary_dir(root, adversary, seed)
    lengths = checked_pass(pass_)
    return ledger.finished(adv_dir) and (lengths is None or ledger.reach(adv_dir) >= lengths.attack)


def reward_set(root: Path, asked: str | None = None) -> str:
    """The root's reward set: recorded in ROOT/campaign.json by its first command (`asked`, else
    DEFAULT_REWARDS); a later command that asks for another is refused."""
    if asked is not None and asked not in REWARD_SETS:
        raise UserError(f"--reward-weights must be one of {', '.join(REWARD_SETS)}, got '{asked}'")
    record = Path(root) / "campaign.json"
    if record.is_file():
        recorded = ledger.read_campaign(root)["reward_weights"]
        if asked is not None and asked != recorded:
            raise UserError(f"{root} trains every stage with --reward-weights {recorded}, not {asked}: drop "
                            f"--reward-weights, or start a campaign with another --root")
        return recorded
    chosen = asked or DEFAULT_REWARDS
    record.parent.mkdir(parents=True, exist_ok=True)
    record.write_text(json.dumps({"reward_weights": chosen}, indent=2) + "\n")
    return chosen


def judge_victim(root: str | Path, report: str | Path) -> dict:
    """Judge the root's finished Stage I (seed 1) by an `evaluate.py report` of its checkpoint (the report's
    results.json, at full size): its clean fall rate and v_xy error against VICTIM_BOUNDS. The verdict goes into
    ROOT/campaign.json, where the ledger shows it and a rejected victim stops the root's later rows."""
    root, report = Path(root), Path(report)
    campaign, stage1 = ledger.read_campaign(root), stage1_dir(root)
    if "reward_weights" not in campaign:
        raise UserError(f"{root} has no campaign.json with its reward set: pass --root of a campaign paper.py trains")
    if not ledger.finished(stage1):
        raise UserError(f"{stage1} holds no finished Stage I: train it (`paper.py table5 baseline --root {root}`) "
                        "and evaluate it before judging it")
    checkpoint = _checkpoint(stage1)
    if not report.is_file():
        raise UserError(f"--report {report} is no file: give the results.json that `evaluate.py report` wrote")
    try:
        evaluated = json.loads(report.read_text())
    except json.JSONDecodeError:
        raise UserError(f"--report {report} is no complete JSON file: let the report finish, or run it again") from None
    rerun = f"run `python scripts/evaluate.py report --policies stage1 {checkpoint}` and give its results.json"
    policies = evaluated.get("policies")
    if not isinstance(policies, dict) or evaluated.get("tiny") is not False:
        raise UserError(f"{report} names no policy files or is a --tiny report: {rerun}")
    names = [n for n, path in policies.items() if Path(path).resolve() == Path(checkpoint).resolve()]
    metrics = evaluated.get("results", {}).get(names[0], {}) if names else {}
    if "attack_clean" not in metrics or "tracking" not in metrics:
        raise UserError(f"{report} has no clean attack and tracking rows of {checkpoint} (it evaluated "
                        f"{', '.join(map(str, policies.values())) or 'nothing'}): {rerun}")
    clean = metrics["attack_clean"]
    fall_rate, lin = clean["fall_rate"], metrics["tracking"]["lin_vel_error_mean"]
    verdict = {"checkpoint": checkpoint, "accepted": fall_rate <= VICTIM_BOUNDS["fall_rate"]
               and lin <= VICTIM_BOUNDS["lin_vel_error"], "fall_rate": fall_rate, "episodes": clean["episodes"],
               "lin_vel_error": lin, "bounds": dict(VICTIM_BOUNDS), "num_envs": evaluated["budget"]["num_envs"],
               "device": evaluated.get("device", "not recorded"), "date": time.strftime("%Y-%m-%d", time.gmtime()),
               "report": str(report), "policy": names[0]}
    (root / "campaign.json").write_text(json.dumps({**campaign, "victim": verdict}, indent=2) + "\n")
    return verdict


def _checkpoint(log_dir: Path) -> str | None:
    summary = log_dir / "summary.json"
    return json.loads(summary.read_text())["checkpoint"] if summary.is_file() else None


def _has(flags: Sequence[str], name: str) -> bool:
    return any(f == name or f.startswith(name + "=") for f in flags)


MIN_STAGE_MIN = 0.5
"""The fewest minutes of a row's --time-limit-min worth starting its next stage for (setup and one chunk)."""
STAGE_SETUP_MIN = 0.5
"""What a row's later stage spends before its own --time-limit-min starts counting (env build and runner: 11-27 s a
finetune on an H100, two rows at once, 2026-12-22 and 24), taken from what the earlier stages left of the row's."""


def _flag_at(flags: Sequence[str], name: str) -> list[tuple[int, int]]:
    """(index, width) of each `name` flag in flags, either spelling (tyro's - or _): width 2 for `name value`, 1 for
    `name=v`."""
    return [(i, 1 if "=" in f else 2) for i, f in enumerate(flags) if f.partition("=")[0].replace("_", "-") == name]


def without_flag(flags: Sequence[str], name: str) -> list[str]:
    """flags less every `name` flag (one that takes a value) and its value."""
    dropped = {j for i, width in _flag_at(flags, name) for j in range(i, i + width)}
    return [f for j, f in enumerate(flags) if j not in dropped]


def _time_limit(flags: Sequence[str]) -> float | None:
    """The minutes of --time-limit-min in flags (the last one, as tyro takes it); None without one."""
    if not (at := _flag_at(flags, "--time-limit-min")):
        return None
    i, width = at[-1]
    value = flags[i].partition("=")[2] if width == 1 else (flags[i + 1] if i + 1 < len(flags) else "")
    try:
        return float(value)
    except ValueError:
        raise UserError(f"--time-limit-min needs a number of minutes, got '{value}': write it like "
                        "--time-limit-min 8") from None


def _with_time_limit(flags: Sequence[str], minutes: float) -> list[str]:
    """flags with every --time-limit-min replaced by one of `minutes`."""
    return without_flag(flags, "--time-limit-min") + ["--time-limit-min", f"{minutes:.3f}"]


def stage_args(table: str, name: str, stage: Literal["locomotion", "attack", "finetune"], root: Path,
               flags: Sequence[str], rewards: str = DEFAULT_REWARDS, pass_: int | None = None) -> list[str]:
    """The `scripts/train.py` arguments of one stage of a row under the root's reward set, with the pass's length
    for the stage (user flags last, so they win; Stage I is one run for every pass)."""
    r, seed, lengths = row(table, name), seed_of(flags), checked_pass(pass_)
    if lengths and _flag_at(flags, "--iterations"):
        raise UserError(f"--pass {pass_} sets each stage's length (Stage II {lengths.attack}, Stage III "
                        f"{lengths.finetune}): drop --iterations, or drop --pass to set the lengths yourself")
    length = ["--iterations", str(getattr(lengths, stage))] if lengths and stage != "locomotion" else []
    flags = ["--reward-weights", rewards, *length, *flags]
    if stage == "locomotion":
        return ["--task", "locomotion", "--log-dir", str(stage1_dir(root, seed)), *flags]
    stage1 = stage1_dir(root)
    if not _has(flags, "--victim") and stage1.is_dir() and not ledger.finished(stage1):  # none: the shipped one
        raise UserError(f"Stage I under {stage1} is not finished: run `python scripts/paper.py table5 baseline "
                        f"--root {root}` until it finishes, or pass --victim")
    verdict = ledger.read_campaign(root).get("victim")
    rejected = verdict and not verdict["accepted"] and ledger.judged(verdict, _checkpoint(stage1))
    if not _has(flags, "--victim") and rejected:
        other = next(r for r in REWARD_SETS if r != rewards)
        raise UserError(f"{ledger.victim_line(verdict)}: run the later rows under a root of the {other} reward set "
                        "(--root), or pass --victim")
    victim = [] if _has(flags, "--victim") else ["--victim", c] if (c := _checkpoint(stage1)) else []
    adversary = ADVERSARIES[r.adversary]
    adv_dir = adversary_dir(root, r.adversary, seed)
    if stage == "attack":
        return ["--task", "attack", "--log-dir", str(adv_dir), *victim, *adversary, "--no-plateau-stop", *flags]
    given = [] if _has(flags, "--adversary") else ["--adversary", _finetune_adversary(table, name, root, seed, pass_)]
    return ["--task", "finetune", "--log-dir", str(finetune_dir(root, name, seed, pass_)), *victim, *given,
            *adversary, *r.finetune, *flags]


def _finetune_adversary(table: str, name: str, root: Path, seed: int, pass_: int | None) -> str:
    """The adversary checkpoint a row's finetune trains against: the one its folder's run recorded, since a finetune
    faces one adversary from start to end while the adversary's folder trains on in a later pass; else the
    adversary's, finished at the pass's length and, for a fresh finetune of a pass, short of the next pass's."""
    r, lengths, at = row(table, name), checked_pass(pass_), f" --pass {pass_}" if pass_ else ""
    log_dir, adv_dir = finetune_dir(root, name, seed, pass_), adversary_dir(root, r.adversary, seed)
    if recorded := ledger.recorded_flag(log_dir, "--adversary"):
        if not ledger.finished(log_dir) and not Path(recorded).is_file() and not _parked_here(root, Path(recorded)):
            raise UserError(f"{log_dir} trains against {recorded}, which the tree no longer holds (its adversary "
                            f"trained on since): bring it back from git history (`git log -- {recorded}` names its "
                            f"commit), or delete {log_dir} to start this finetune afresh")
        return recorded
    if not adversary_ready(root, r.adversary, seed, pass_):
        short = (f" at {lengths.attack} iterations ({ledger.reach(adv_dir)} so far)" if ledger.finished(adv_dir)
                 else "")
        raise UserError(f"{table} row '{name}' needs the adversary '{r.adversary}', which is not finished{short} "
                        f"under {adv_dir}: run `python scripts/paper.py {table} {name}{at} --stage attack --root "
                        f"{root}` until it finishes, or pass --adversary")
    later = PASSES.get(pass_ + 1) if pass_ else None
    if later and (reach := ledger.reach(adv_dir)) >= later.attack:
        raise UserError(f"the adversary '{r.adversary}' has trained {reach} iterations, pass "
                        f"{pass_ + 1}'s length: pass {pass_}'s finetunes faced it at {lengths.attack}. Train this one "
                        f"with --pass {pass_ + 1}, or pass --adversary")
    return _checkpoint(adv_dir)


def _parked_here(root: Path, checkpoint: Path) -> bool:
    """Whether a checkpoint under root is parked (out of the tree, in git history): the row restores it before it
    trains."""
    folder = checkpoint.parent.resolve()
    if not folder.is_relative_to(Path(root).resolve()):
        return False
    parked = parking.parked_in(root, folder)
    return parked is not None and Path(parked[0]).name == checkpoint.name


def stage_reads(table: str, name: str, stage: Literal["locomotion", "attack", "finetune"], root: str | Path,
                seed: int = VICTIM_SEED, flags: Sequence[str] = (), pass_: int | None = None) -> list[Path]:
    """The stage folders whose checkpoints one stage of a row trains on: its own (a resume), and the victim's and,
    for a finetune, its adversary's, unless flags name another (--victim, --adversary)."""
    r, root = row(table, name), Path(root)
    if stage == "locomotion":
        return [stage1_dir(root, seed)]
    victim = [] if _has(flags, "--victim") else [stage1_dir(root)]
    if stage == "attack":
        return [*victim, adversary_dir(root, r.adversary, seed)]
    adversary = [] if _has(flags, "--adversary") else [adversary_dir(root, r.adversary, seed)]
    return [*victim, *adversary, finetune_dir(root, name, seed, pass_)]


def needs(table: str, name: str, root: str | Path, seed: int = VICTIM_SEED, pass_: int | None = None) -> list[Path]:
    """The stage folders whose checkpoints a row's stages train on, in the pass (None: in every pass): its own
    Stage I, or the victim, its adversary and its finetunes."""
    r = row(table, name)
    stages = ["locomotion"] if r.adversary is None else ["attack"] + (["finetune"] if r.finetune is not None else [])
    checked_pass(pass_)
    passes = list(PASSES) if pass_ is None else [pass_]
    return list(dict.fromkeys(d for s in stages for p in passes for d in stage_reads(table, name, s, root, seed,
                                                                                    pass_=p)))


def keep_dirs(root: str | Path, keep: Sequence[str]) -> list[Path]:
    """The folders under root that `paper.py park --keep` keeps: each row given as table:row[:seed][@pass] (what its
    stages train on in the pass, else in every pass, `needs`: gpu_session.sh's ROWS as they are), or each folder
    relative to root (every run under it: `finetune` keeps all the finetunes)."""
    dirs = []
    for k in keep:
        if ":" in k:
            spec, _, pass_ = k.partition("@")
            table, name, *rest = spec.split(":")
            if len(rest) > 1 or (rest and not rest[0].isdigit()) or (pass_ and not pass_.isdigit()):
                raise UserError(f"--keep {k} is neither table:row[:seed][@pass] nor a folder: write it like "
                                "table5:ours:1, table4:full:1@2 or finetune/ours")
            dirs += needs(table, name, root, int(rest[0]) if rest else VICTIM_SEED, int(pass_) if pass_ else None)
        elif not (Path(root) / k).is_dir():
            raise UserError(f"--keep {k} is no folder under {root}: give a stage folder like stage1/seed1 or "
                            "adversary/full, or a row like table5:ours:1")
        else:
            dirs.append(Path(root) / k)
    return dirs


def park(root: str | Path, keep: Sequence[str], carry: bool = False) -> list[str]:
    """Park the checkpoint of every finished run under root that the rows or folders of `keep` do not need; with
    `carry`, the kept runs in progress too, and every kept run's parked checkpoint is copied into ROOT/.parked for
    the training calls to carry."""
    kept = [d.resolve() for d in keep_dirs(root, keep)]
    runs = [((Path(root) / e["run"] / f"seed{e['seed']}").resolve(), e) for e in ledger.ledger(root)]
    parked = parking.park(root, [run for run, e in runs if not e["parked"] and (
        not parking.kept(run, kept) if e["finished"] else carry and parking.kept(run, kept))])
    if carry:
        parking.carry_copies(root, [run for run, _ in runs if parking.kept(run, kept)])
    return parked


def still_to_run(root: str | Path, seed: int = VICTIM_SEED, pass_: int | None = None) -> dict[str, list[str]]:
    """Each table's stage folders (relative to root) that hold no finished run of `seed` yet (of the pass, where
    given: an adversary short of its length counts), in the table's order: Stage I, then each row's adversary (once,
    where rows share it), then its finetune."""
    root, lengths = Path(root), checked_pass(pass_)
    left = {}
    for table, rows in TABLES.items():
        dirs, short = [], set()
        for name, r in rows.items():
            if r.adversary is None:
                dirs.append(stage1_dir(root, seed))
            else:
                dirs.append(adversary_dir(root, r.adversary, seed))
                short |= {dirs[-1]} if lengths and ledger.reach(dirs[-1]) < lengths.attack else set()
            dirs += [finetune_dir(root, name, seed, pass_)] if r.finetune is not None else []
        unfinished = [str(d.relative_to(root)) for d in dict.fromkeys(dirs) if not ledger.finished(d) or d in short]
        if unfinished:
            left[table] = unfinished
    return left


def run(table: str, name: str, stage: Stage = "all", root: str | Path = "logs/paper",
        flags: Sequence[str] = (), rewards: str | None = None, pass_: int | None = None) -> list[dict]:
    """Train the stages of one row and return their summaries. `all` trains the row's adversary
    unless it has finished already, then its finetune; a stage cut short by --time-limit-min resumes
    where it stopped on the next call, and a finished one named by --stage (or Stage I) is extended to a
    larger --iterations. A pass (PASSES) sets each stage's length: its adversary extended to the pass's, then the
    pass's own finetune. Flags go to every stage trained, but --time-limit-min bounds the row: a later stage trains
    for what the earlier ones left of it, less its setup. `rewards` (--reward-weights) must match the root's set,
    which its first command records."""
    r, root, seed = row(table, name), Path(root), seed_of(flags)
    checked_pass(pass_)
    if _has(flags, "--reward-weights"):
        raise UserError("pass --reward-weights before the task flags, as paper.py's own option: the root records it")
    if r.adversary is None and stage != "all":
        raise UserError(f"{table} row '{name}' is Stage I only: drop --stage")
    rewards = reward_set(root, rewards)
    if r.adversary is None:
        stages = ["locomotion"]  # train_stage says so if it is finished, and extends it to a larger --iterations
    elif stage == "all":
        stages = [] if adversary_ready(root, r.adversary, seed, pass_) else ["attack"]
        stages += ["finetune"] if r.finetune is not None else []
    elif stage == "finetune" and r.finetune is None:
        raise UserError(f"{table} row '{name}' has no finetune stage: use --stage attack")
    else:
        stages = [stage]
    summaries, limit, started = [], _time_limit(flags), time.monotonic()
    for s in stages:
        stage_flags = flags
        if limit is not None and summaries:  # --time-limit-min bounds the row: a later stage gets what is left
            left = limit - (time.monotonic() - started) / 60 - STAGE_SETUP_MIN
            if left < MIN_STAGE_MIN:
                print(f"{table} {name}: {max(left, 0):.1f} of --time-limit-min {limit:g} left; "
                      f"its {s} waits for the next call")
                break
            stage_flags = _with_time_limit(flags, left)
        args = stage_args(table, name, s, root, stage_flags, rewards, pass_)
        print("$ python scripts/train.py " + shlex.join(args))
        if chunks.would_train(args):  # what it trains on back in the tree, where it was parked
            for restored in parking.restore(root, stage_reads(table, name, s, root, seed, flags, pass_)):
                print(f"unparked {restored} (staged: commit it with this row's results)")
        summaries.append(chunks.train_stage(args))
        if s == "attack" and "finetune" in stages and not adversary_ready(root, r.adversary, seed, pass_):
            print(f"{table} {name}: adversary '{r.adversary}' not finished yet; its finetune waits for the next call")
            break
    if not stages:
        print(f"{table} {name}: already trained under {root}")
    return summaries
