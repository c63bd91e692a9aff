"""Train the paper's rows and plot Fig. 2 (the rows are data in warpadv/campaign/experiments.py).

    python scripts/paper.py table5 ROW [--stage all|attack|finetune] [--pass 1|2] [--root DIR]
                                       [--reward-weights paper|tuned] [task flags...]
    python scripts/paper.py table4 ROW [--pass 1|2] [--root DIR] [--reward-weights paper|tuned] [task flags...]
    python scripts/paper.py memory ROW [--pass 1|2] [--root DIR] [--reward-weights paper|tuned] [task flags...]
    python scripts/paper.py share ROW [--stage all|finetune] [--pass 1|2] [--root DIR]
                                      [--reward-weights paper|tuned] [task flags...]
    python scripts/paper.py fig2 [LOGDIR...] [--root DIR] [--table table4|memory] [--metric TAG] [--out fig2.png]
                                 [--pass P]   # each run's first iterations of the pass's Stage II length
    python scripts/paper.py status [--root DIR] [--pass P]   # the campaign's ledger: every run, and ROOT/ledger.json
    python scripts/paper.py results [--root DIR] [--table table4|memory] [--pass P]   # Table IV from the curves
    python scripts/paper.py tidy [--root DIR]        # curves.csv and the newest checkpoint only, after a killed chunk
    python scripts/paper.py victim --report RESULTS_JSON [--root DIR]   # judge Stage I as the campaign's victim
    python scripts/paper.py park --keep ROW|FOLDER... [--root DIR] [--carry]   # checkpoints out of the carried tree
    python scripts/paper.py unpark [--keep ROW|FOLDER...] [--root DIR]   # back from git history (all without --keep)
    python scripts/paper.py unpack CALL_DIR     # a device call's return (gpu_session.sh pack) into this tree
    python scripts/paper.py evaluate --out DIR [--root DIR] [--rows ROW...] [--device cpu] [--unfinished] [--no-resume]
                                     [--pass P] [--budget.*]
                                     # Table V's report at 240 agents, resumed where --out holds results
    python scripts/paper.py adversaries --out DIR [--root DIR] [--table table4|memory] [--pass P] [--device cpu]
                                        [--sizes.*]   # each adversary on its victim at 240 agents, resumable
    python scripts/paper.py kernel-cache [--out .warpcache.tgz]   # a GPU's kernel cache, compiled on this CPU
    python scripts/paper.py ship [--root DIR] [--report RESULTS_JSON] [--pass P]   # victim, Ours' adversary, finetune
                                     # become assets/policies' defaults, with their records

table5 rows: baseline (Stage I), shi, no_privileged, no_rnd, no_stochastic, ours. table4 rows
(force-only adversaries): full, no_air_time, no_thigh_shank_contact, no_contact_forces, and Fig. 2's
no_privileged and no_rnd. memory rows (issue 16, force-only): mlp_full, mlp_no_air_time, gru_full,
gru_no_air_time, history_no_air_time. share rows (beyond the paper: a finetune of Ours' family with part of the
envs attacked, its table5 row's adversary): ours_half (50%), ours_5pct (5%, Shi's share), and at 50%
no_stochastic_half, no_privileged_half, no_rnd_half; Table V's report evaluates them too.
Task flags (--num-envs, --iterations, --device, --seed, --victim,
...) go to every stage the command trains; each seed trains in its own folder. --pass gives each stage the pass's
length (pass 1: Stage II and III 1,500; pass 2: Stage II 3,000, extended in its folder, and Stage III 4,000, afresh
against it in finetune/ROW/pass2/); --iterations beside it is refused. A root's first command
records its reward set (default paper, Table II) and every later stage of it inherits that set.
park and unpark stage their changes for the commit that follows: a parked checkpoint lives in git history,
recorded in ROOT/parked.json, and a row that needs it unparks it first. --keep takes rows (table5:ours:1:
what its stages train on) and folders under the root (finetune: every finetune). park --carry parks the kept runs in
progress too and copies them into ROOT/.parked (git-ignored): the kit calls carry the smaller tree, the training calls
name ROOT/.parked in their carry, and a device without git's history restores them from there; where the tree and
ROOT/.parked pass what one call carries, park prints which call carries which copy (the kit's last call first), and
the rows each call can run, in the order of --keep.
kernel-cache trains every row for one iteration on the CPU (but one that loads an earlier row's modules: the share
rows, as their table5 rows) and compiles each Warp module it loads for the H100's sm_90 too: carry the tgz with the
last kit part, and a fresh device machine loads what it would compile.
fig2 without log dirs plots the rows of --table (default table4, Fig. 2's) found under --root, in
Table IV's count per step.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import tyro

from warpadv.campaign import chunks, curves, evaluation, experiments, ledger, parking, returns
from warpadv.errors import UserError, run_cli
from warpadv.evaluation.budget import AdversarySizes, Budget

USAGE = ("usage: paper.py {table5,table4,memory,share} ROW [--stage all|attack|finetune] [--pass P] [--root DIR] "
         "[--reward-weights paper|tuned] [flags] | paper.py fig2 ... | paper.py status | paper.py results | "
         "paper.py victim ... | paper.py park|unpark --keep ... | paper.py unpack CALL_DIR | "
         "paper.py evaluate --out DIR | paper.py kernel-cache | paper.py ship")


PassOption = Annotated[int | None, tyro.conf.arg(name="pass", help="a pass of the campaign (experiments.PASSES: 1 or "
                                                                   "2): its stages' lengths and finetune folders")]


def fig2(log_dirs: Annotated[tuple[str, ...], tyro.conf.Positional] = (), root: str = "logs/paper",
         metric: str = curves.FIG2_METRIC, out: str = "fig2.png", table: str = "table4", smooth: int = 25,
         pass_: PassOption = None) -> None:
    """Plot a logged scalar against iterations for each run (default: the rows of --table under --root), as its
    trailing mean over --smooth iterations beside the raw values (--smooth 1: raw only); --pass P: each run's
    first iterations of that pass's Stage II length."""
    if smooth < 1:
        raise UserError(f"fig2 --smooth {smooth}: pass a window of 1 (raw values) or more iterations")
    lengths = experiments.checked_pass(pass_)
    dirs, labels = (list(log_dirs), None) if log_dirs else curves.fig2_dirs(root, table)
    print(f"wrote {curves.plot_fig2(dirs, out, metric, labels, smooth, lengths.attack if lengths else None)}")


def status(root: str = "logs/paper", pass_: PassOption = None) -> None:
    """Print the ledger of every run under --root and write ROOT/ledger.json; what is still to run (of --pass)."""
    experiments.checked_pass(pass_)
    entries = ledger.ledger(_campaign_root(root))
    print(ledger.status_table(entries))
    of = f", pass {pass_}" if pass_ else ""
    for table, dirs in experiments.still_to_run(root, pass_=pass_).items():
        print(f"\n{table}, still to run or unfinished (seed {experiments.VICTIM_SEED}{of}): {', '.join(dirs)}")
    print(f"wrote {ledger.write_ledger(root, entries)}")


def _campaign_root(root: str) -> Path:
    if not Path(root).is_dir():
        raise UserError(f"no campaign under {root}: pass --root DIR of one (results/campaign is the committed one)")
    return Path(root)


def results(root: str = "logs/paper", table: str = "table4", pass_: PassOption = None) -> None:
    """Print Table IV (or the memory rows) from the adversaries' curves under --root: of the finished runs, or at
    --pass P's Stage II length, of every run that has trained that far (those a later pass extends too)."""
    _campaign_root(root)
    if table not in ("table4", "memory"):
        raise UserError(f"results --table must be table4 or memory, got '{table}'")
    lengths = experiments.checked_pass(pass_)
    print(curves.table4(root, table, lengths.attack if lengths else None))


def tidy(root: str = "logs/paper") -> None:
    """Bring every run under --root to what a finished chunk leaves: curves.csv merged from its event files, and
    only its newest checkpoint (a killed chunk leaves all of them)."""
    for run in chunks.tidy(_campaign_root(root)):
        print(f"tidied {run}")


def victim(report: str, root: str = "logs/paper") -> None:
    """Judge the root's Stage I as the victim of its later rows, by an `evaluate.py report` of its checkpoint
    (--report: its results.json), and record the verdict in ROOT/campaign.json."""
    print(ledger.victim_line(experiments.judge_victim(_campaign_root(root), report)))


def park(keep: tuple[str, ...] = (), root: str = "logs/paper", carry: bool = False) -> None:
    """Take out of the tree every finished run's checkpoint that the --keep rows and folders do not need (it stays in
    git history, recorded in ROOT/parked.json), and print what the tree that travels to a device weighs now. --carry:
    the kept runs in progress too, copied into ROOT/.parked, which the training calls carry."""
    if not keep:
        raise UserError("park needs --keep: the rows the next device calls run (like table5:ours:1) or folders, so "
                        "that what they train on stays in the tree")
    root_dir = _campaign_root(root)
    for path in experiments.park(root_dir, keep, carry):
        print(f"parked {path}")
    carried = root_dir / parking.CARRIED
    if carry and carried.is_dir():
        copies = parking.mib(carried.iterdir())
        top = parking.checkout_top(root_dir)
        name = _from_top(carried, top)  # what a call's carry names
        tree, kit = parking.travelling_mib(root), parking.kit_last_call(root_dir)
        if copies + tree + parking.mib(kit) > parking.CALL_CARRY_MIB:
            print(f"{name}: {copies:.1f} MiB that the training calls carry, from the kit's last on")
            _carry_plan(root_dir, keep, top, name, (tree, copies), kit)
        else:
            print(f"{name}: {copies:.1f} MiB that the training calls carry (carry [\"{name}\", ...]); the kit calls "
                  "need not")
    _travel_line(root)


def _carry_plan(root: Path, keep: tuple[str, ...], top: Path, carried: str, sizes: tuple[float, float],
                kit: list[Path]) -> None:
    """Where the tree and all of ROOT/.parked (`carried`, from the checkout's top; `sizes` their MiB) pass what one
    call carries, or what the kit's last call leaves: which call carries which copy, in the order of the --keep
    rows, and the rows that each call can run."""
    runs = [(root / e["run"] / f"seed{e['seed']}").resolve() for e in ledger.ledger(root)]
    rows = []
    for k in keep:
        dirs = [d.resolve() for d in experiments.keep_dirs(root, [k])]
        found = [f for run in runs if parking.kept(run, dirs) and (f := parking.parked_in(root, run))]
        rows.append((k, [(_from_top(root / parking.CARRIED / r["blob"], top), r["bytes"] / 2**20) for _, r in found]))
    whole, free, kit_mib = sum(sizes), parking.CALL_CARRY_MIB - sizes[0], parking.mib(kit)
    first = (free - kit_mib, parking.CALL_CARRY_PATHS - len(kit))
    calls = parking.carry_calls(rows, first, (free, parking.CALL_CARRY_PATHS))
    room = (f"the {parking.CALL_CARRY_MIB} MiB a call carries" if whole > parking.CALL_CARRY_MIB else
            f"the {parking.CALL_CARRY_MIB - kit_mib:.1f} MiB that the kit's last call leaves")
    print(f"the tree and {carried} make {whole:.1f} MiB, more than {room}: carry the copies one by one over these "
          "calls (a warm machine keeps what came before)")
    if first[0] < 0:
        print(f"  warning: the kit's last call alone passes {parking.CALL_CARRY_MIB} MiB by {-first[0]:.1f} MiB: "
              "make the kit with smaller parts (KIT_PART, below)")
    ready = []
    for i, (copies, rows_ready) in enumerate(calls):
        ready += rows_ready
        beside = f", the kit's last, beside {' '.join(_from_top(f, top) for f in kit)}" if i == 0 and kit else ""
        print(f"  call {i + 1}{beside}: carry {json.dumps(copies)}; rows it can run: {' '.join(ready) or 'none'}")
    if not kit:
        print("  (no kit in .devkit: make it, then park again, so that its last call carries copies beside it)")
    elif whole <= parking.CALL_CARRY_MIB:
        print(f"  (a machine that has the kit already: one call carries them all, carry [\"{carried}\"])")


def _from_top(path: Path, top: Path) -> str:
    """A path as a device call's carry names it: from the checkout's top, wherever this command runs."""
    return str(path.resolve().relative_to(top.resolve()))


def unpark(keep: tuple[str, ...] = (), root: str = "logs/paper") -> None:
    """Bring parked checkpoints back from git history: those the --keep rows and folders need, or all of them."""
    root_dir = _campaign_root(root)
    for path in parking.unpark(root_dir, experiments.keep_dirs(root_dir, keep) if keep else None):
        print(f"unparked {path}")
    _travel_line(root)


def evaluate(out: str, root: str = "logs/paper", device: str = "cpu", budget: Budget = Budget(),
             unfinished: bool = False, resume: bool = True, rows: tuple[str, ...] = (), pass_: PassOption = None
             ) -> None:
    """Table V's report (`evaluate.py report`, the paper's 240 agents by default): the root's Baseline and each
    finished finetune, in the paper's order, against Ours' adversary, into --out. It resumes by default: each
    policy's metrics already in --out/results.json for the same file and settings are kept (--no-resume: afresh).
    --rows takes some of them: two processes given other rows and one --out share its cores and keep each other's
    results. --pass P evaluates that pass's finetunes (without it, pass 1's folders) against Ours' adversary at the
    pass's length or beyond."""
    from warpadv.evaluation.report import report as write_report  # here: torch and warp load for this command only
    from warpadv.learning.train import resolve_device

    known = evaluation.report_rows()
    if unknown := [r for r in rows if r not in known]:
        raise UserError(f"evaluate --rows: no Table V or share row {', '.join(unknown)}; choose from "
                        f"{', '.join(known)}")
    policies, adversary, left_out = evaluation.table5_evaluation(_campaign_root(root), unfinished, rows, pass_)
    if adversary is None:
        raise UserError(f"{left_out[0]}; nothing was evaluated")
    for line in left_out:
        print(f"left out: {line}")
    if not policies:
        raise UserError(f"no Table V policy under {root} to evaluate ({len(left_out)} left out, above): train one, or "
                        "pass --unfinished")
    print(f"evaluating {', '.join(policies)} against {adversary} on {device}, into {out}")
    write_report(policies, out, adversary, device=resolve_device(device), budget=budget, resume=resume,
                 order=list(known))  # the paper's order, then the share rows, whichever process added them
    print(f"wrote {Path(out) / 'report.md'}")


def adversaries(out: str, root: str = "logs/paper", table: str = "table4", pass_: PassOption = None,
                device: str = "cpu", sizes: AdversarySizes = AdversarySizes()) -> None:
    """Table IV's adversaries (--table memory: the memory rows') each frozen on its victim at 240 agents, and their
    attack transfer to plain MuJoCo, into --out (one JSON a run, TABLE.md): at --pass P's Stage II length, or
    without one the finished runs. It resumes: a file of the same adversary and sizes is kept, so that a pass's
    folder keeps the runs since extended (their checkpoint at that length is no longer in their folder)."""
    if table not in ("table4", "memory"):
        raise UserError(f"adversaries --table must be table4 or memory, got '{table}'")
    sizes.check()
    found, left_out = evaluation.table4_adversaries(_campaign_root(root), table, pass_)
    for line in left_out:
        print(f"left out: {line}")
    if not found:
        raise UserError(f"no adversary of {table} under {root} to evaluate ({len(left_out)} left out, above)")
    from warpadv.evaluation.adversaries import evaluate_adversaries  # here: torch and warp load for this command only
    from warpadv.learning.train import resolve_device

    print(f"evaluating {', '.join(found)} on {device}, into {out}")
    evaluate_adversaries(found, out, sizes, resolve_device(device), summary=f"{table}.md")
    print(f"wrote {Path(out) / f'{table}.md'}")


def ship(root: str = "logs/paper", report: str | None = None, pass_: PassOption = None) -> None:
    """Make the root's victim, Ours' adversary and Ours' finetune the shipped policies (assets/policies'
    locomotion.pt, adversary.pt, finetuned.pt), each with a .json record of its training; --report (a Table V
    results.json, `paper.py evaluate`) adds the Baseline's and Ours' evaluation. Each run's checkpoint becomes a link
    to its shipped copy, so that a device call carries the bytes once. --pass P ships that pass's finetune. Commit
    them after."""
    from warpadv.campaign import shipping

    for path in shipping.ship(_campaign_root(root), report, pass_):
        print(f"wrote {path}")


def unpack(call_dir: Annotated[str, tyro.conf.Positional]) -> None:
    """Unpack a device call's return (the folder its files came back to: gpu_session.sh pack's campaign.tar.part*,
    warpcache.tgz.part*) into this tree: each stage folder that trained further there, new console logs, the
    kernel cache; an older return never overwrites a newer state. Then commit before the next call."""
    if not Path(call_dir).is_dir():
        raise UserError(f"no folder {call_dir}: give the folder a device call's files came back to")
    lines = returns.unpack(Path(call_dir))
    for line in lines:
        print(line)
    print("now commit it (git add -A results; git commit), before or while the next call runs")
    if any("iterations there" in line for line in lines):
        print(f"the tree a device call carries is now {parking.travelling_mib('.'):.1f} MiB: where the next call's "
              "copies no longer fit beside it, `paper.py park --keep ROWS --carry` again and commit; a warm machine "
              "takes the checkpoints it returned back itself, so leave their new .parked copies out of that call")


def kernel_cache(out: str = ".warpcache.tgz", tables: tuple[str, ...] = ()) -> None:
    """Compile, on this CPU, the CUDA kernels every row's stages and the evaluation load (--tables: default all), for
    the H100's and H200's sm_90, into --out: the Warp cache a fresh device machine unpacks instead of compiling."""
    from warpadv.campaign import kernel_cache as cache  # here: warp and torch load only for this command

    cache.build(out, tables)


def _travel_line(root: str) -> None:
    mib = parking.travelling_mib(root)
    part = int(parking.CALL_CARRY_MIB - mib)
    print(f"staged: commit it. The tree a device call carries is {mib:.1f} MiB: kit parts of {part} MiB fit beside it "
          f"(KIT_PART={part}M ../shared/gpu-kit/make-kit.sh)" if part > 0 else
          f"staged: commit it. The tree is {mib:.1f} MiB: no kit part fits beside it; park more (--keep fewer rows)")


def _pop_option(args: list[str], name: str, default: str | None) -> str | None:
    """Remove `name VALUE` or `name=VALUE` from args and return the value (the last one given wins)."""
    value = default
    while True:
        at = [i for i, a in enumerate(args) if a == name or a.startswith(name + "=")]
        if not at:
            return value
        i = at[0]
        if args[i] == name:
            if i + 1 >= len(args):
                raise UserError(f"{name} needs a value")
            value = args.pop(i + 1)
        else:
            value = args[i].split("=", 1)[1]
        del args[i]


def main(argv: list[str]) -> int:
    if argv[:1] in (["-h"], ["--help"]):
        print(__doc__)
        return 0
    commands = {"fig2": fig2, "status": status, "results": results, "tidy": tidy, "victim": victim, "park": park,
                "unpark": unpark, "unpack": unpack, "evaluate": evaluate, "adversaries": adversaries, "ship": ship,
                "kernel-cache": kernel_cache}
    if argv[:1] and argv[0] in commands:
        return run_cli(lambda: tyro.cli(commands[argv[0]], args=argv[1:]))
    if len(argv) < 2 or argv[1].startswith("-"):
        print(f"error: {USAGE}", file=sys.stderr)
        return 2

    def body() -> None:
        table, name, rest = argv[0], argv[1], list(argv[2:])
        stage, root = _pop_option(rest, "--stage", "all"), _pop_option(rest, "--root", "logs/paper")
        rewards, pass_ = _pop_option(rest, "--reward-weights", None), _pop_option(rest, "--pass", None)
        if stage not in ("all", "attack", "finetune"):
            raise UserError(f"--stage must be all, attack or finetune, got '{stage}'")
        if pass_ is not None and not pass_.isdigit():
            raise UserError(f"--pass must be a pass number ({', '.join(map(str, experiments.PASSES))}), got '{pass_}'")
        pass_ = None if pass_ is None else int(pass_)
        for summary in experiments.run(table, name, stage, root, rest, rewards, pass_):
            print(f"done: {summary['task']} in {summary['checkpoint']}")

    return run_cli(body)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
