"""The evaluation report: every metric of metrics.py, sim-to-sim and, given an adversary, its attack transfer, for
each victim, beside the paper's numbers (out/results.json, report.md and two plots)."""

from __future__ import annotations

import fcntl
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from functools import partial
from pathlib import Path

from matplotlib.figure import Figure

from ..attacks.envs import fitted_adversary
from ..errors import UserError
from ..files import write_whole
from ..kernels.terminations import TERMINATION_TERMS
from ..policies.checkpoint import file_digest, load_checkpoint
from ..policies.export import export_policy
from ..policies.victim import VictimFile, check_victim
from ..policies.victim_spec import resolve_spec
from .attack_transfer import attack_transfer
from .budget import FIG3_STAIRS_LEVEL, TINY, Budget
from .metrics import Spec, attack_success, min_push_velocity, random_push_velocity, stairs, tracking_error
from .sim2sim import SIM_TERRAINS, sim_to_sim


# The paper's numbers by ROWS key: Table V (its six policies), Sec. IV-D's sim-to-sim falls, and Table IV,
# whose rows are the Stage I victim under force-only adversaries trained without one privileged block.
_TABLE_V = {"Baseline": "0.88", "Shi [10]": "1.09", "Ours w/o privileged info": "1.13", "Ours w/o RND": "1.21",
            "Ours w/o stochastic termination": "1.23", "Ours": "1.25"}
_TABLE_IV = {"adversary w/o feet air time": "1.125 ± 0.014", "adversary w/o thigh and shank contact": "1.458 ± 0.031",
             "adversary w/o feet contact forces": "2.250 ± 0.113", "adversary w/ all privileged info": "2.417 ± 0.066"}
PAPER = {**{n: {"min_push": v, "min_push_ratio": f"{float(v) / float(_TABLE_V['Baseline']):.2f}"}
            for n, v in _TABLE_V.items()}, **{n: {"count_attacked": v} for n, v in _TABLE_IV.items()}}
PAPER["Baseline"]["sim2sim_unseen"], PAPER["Ours"]["sim2sim_unseen"] = "9 / 15", "2 / 15"
ROWS = [  # (key, label); Table IV's form first: the paper's values are counts per step (at 4,096 envs)
    ("count_attacked", "Termination count per step, terms / with time-outs, under the adversary (Table IV's form)"),
    ("count_clean", "Termination count per step, terms / with time-outs, no attack"),
    ("termination_clean", "Terminations per finished episode, no attack"),
    ("termination_attacked", "Terminations per finished episode, under the adversary"),
    ("by_term", f"Terminations per finished episode by term ({' / '.join(TERMINATION_TERMS)}): no attack; attacked"),
    ("min_push", "Min push velocity [m/s], robots that fell (Table V)"),
    ("min_push_ratio", "Min push, ratio to the first column's (Table V's comparison: its first column is Baseline)"),
    ("min_push_censored", "Min push velocity [m/s], never-fallen counted at the largest push"),
    ("random_push", "Min push velocity [m/s], random reading (per-axis U(−v, v) pushes, robots that fell)"),
    ("push_outcomes", "Push outcomes: censored share; fell unpushed"),
    ("lin_vel_error", "Tracking error v_xy [m/s]"),
    ("ang_vel_error", "Tracking error w_z [rad/s]"),
    ("stairs_success", "Stairs success rate"),
    ("stairs_time", "Stairs time to top [s]"),
    ("stairs_hesitation", "Stairs hesitation [s]"),
    ("stairs_low_success", "Stairs success rate, lower steps (budget stairs_low_level)"),
    ("sim2sim_unseen", "Sim-to-sim falls, unseen terrain, malicious commands (Sec. IV-D)"),
    ("sim2sim_flat", "Sim-to-sim falls, flat ground, malicious commands"),
]


def _fmt(x: float | None, std: float | None = None) -> str:
    if x is None:
        return "n/a"
    return f"{x:.3g}" if std is None else f"{x:.3g} ± {std:.2g}"


def _count(r: dict) -> str:
    """Both counts per step, with the env count they were taken at (the count grows with it)."""
    return f"{_fmt(r['count_per_step'])} / {_fmt(r['count_per_step_with_time_out'])} at {r['num_envs']} envs"


def _summary_row(r: dict) -> dict[str, str]:
    push, st = r["min_push"], r.get("stairs")  # no stairs run for a policy without a height scan
    attacked = r.get("attack")
    return {
        "termination_clean": _fmt(r["attack_clean"]["episode_termination_metric"]),
        "termination_attacked": _fmt(attacked["episode_termination_metric"]) if attacked else "n/a",
        "count_clean": _count(r["attack_clean"]),
        "count_attacked": _count(attacked) if attacked else "n/a",
        "by_term": "; ".join(" / ".join(map(_fmt, a["per_term"].values())) for a in (r["attack_clean"], attacked) if a),
        "min_push": _fmt(push["min_push_velocity"]["mean"], push["min_push_velocity"]["std"]),
        "min_push_censored": _fmt(push["min_push_velocity_with_censored"]["mean"],
                                  push["min_push_velocity_with_censored"]["std"]),
        "push_outcomes": f"{_fmt(push['censored_share'])}; {push['fell_unpushed']} of {push['num_envs']}",
        **({"random_push": f"{_fmt(rp['min_push_velocity']['mean'], rp['min_push_velocity']['std'])} "
                           f"(v {rp['push_range']:g}, {rp['fell']} of {rp['num_envs']} fell)"}
           if (rp := r.get("random_push")) else {}),
        "lin_vel_error": _fmt(r["tracking"]["lin_vel_error_mean"]),
        "ang_vel_error": _fmt(r["tracking"]["ang_vel_error_mean"]),
        **({"stairs_success": _fmt(st["success_rate"]),
            "stairs_time": _fmt(st["time_to_top_s"]["mean"], st["time_to_top_s"]["std"]),
            "stairs_hesitation": _fmt(st["hesitation_s"]["mean"], st["hesitation_s"]["std"])} if st else {}),
        **({"stairs_low_success": f"{_fmt(low['success_rate'])} at {low['step_height'] * 100:.3g} cm"}
           if (low := r.get("stairs_low")) else {}),
        **{f"sim2sim_{t}": f"{r[f'sim_to_sim_{t}']['falls']} / {r[f'sim_to_sim_{t}']['trials']}" for t in SIM_TERRAINS
           if f"sim_to_sim_{t}" in r},
    }


def push_ratios(results: dict[str, dict]) -> dict[str, str]:
    """Each policy's min push over the first one's. Table V is compared by these, the first being Baseline: the
    absolute push follows a protocol the paper leaves open (docs/deviations.md)."""
    means = {n: r["min_push"]["min_push_velocity"]["mean"] for n, r in results.items()}
    first = next(iter(means.values()), None)
    return {n: _fmt(m / first) if m is not None and first else "n/a" for n, m in means.items()}


def _table(columns: dict[str, dict[str, str]]) -> str:
    """A markdown table of the ROWS that some column has."""
    names = list(columns)
    lines = ["| Metric | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for key, label in ROWS:
        if any(key in columns[n] for n in names):
            lines.append(f"| {label} | " + " | ".join(columns[n].get(key, "–") for n in names) + " |")
    return "\n".join(lines)


def _plots(results: dict, out: Path) -> None:
    names = list(results)
    fig = Figure(figsize=(8, 3.5))  # no pyplot: Agg renders the files, no display or global backend needed
    axes = fig.subplots(1, 2)
    for ax, key, unit in zip(axes, ("lin_vel_error", "ang_vel_error"), ("m/s", "rad/s")):
        ax.boxplot([results[n]["tracking"][key] for n in names])
        ax.set_xticks(range(1, len(names) + 1), names)  # boxplot's tick_labels needs matplotlib 3.9; pyproject: 3.7
        ax.set_title(f"{key.replace('_', ' ')} [{unit}]")
    fig.tight_layout()
    fig.savefig(out / "tracking.png", dpi=100)

    bars = {
        "min push velocity [m/s]": [(results[n]["min_push"]["min_push_velocity"]["mean"] or 0.0,
                                     results[n]["min_push"]["min_push_velocity"]["std"] or 0.0) for n in names],
        "stairs success rate": [(results[n].get("stairs", {}).get("success_rate", 0.0), 0.0) for n in names],
        "terminations per episode (clean)": [(results[n]["attack_clean"]["episode_termination_metric"] or 0.0, 0.0)
                                             for n in names],
    }
    if all("sim_to_sim_unseen" in results[n] for n in names):
        bars["sim-to-sim falls (unseen terrain)"] = [(results[n]["sim_to_sim_unseen"]["falls"], 0.0) for n in names]
    fig = Figure(figsize=(3.2 * len(bars), 3.2))
    axes = fig.subplots(1, len(bars))
    for ax, (title, vals) in zip(axes, bars.items()):
        ax.bar(names, [v for v, _ in vals], yerr=[s for _, s in vals], capsize=4)
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "summary.png", dpi=100)


def _rate(r: dict) -> str:
    """A fall rate with the finished episodes it was counted over."""
    return "n/a" if r["fall_rate"] is None else f"{r['fall_rate']:.2f} of {r['episodes']}"


def _ratio(r: dict) -> str:
    return "n/a (no fall in Newton)" if r["transfer_ratio"] is None else f"{r['transfer_ratio']:.2f}"


def transfer_section(results: dict[str, dict], column: str = "Victim") -> str:
    """report.md's attack-transfer table, one row per victim (or, named by `column`, adversary) and terrain ("" where
    no adversary ran)."""
    rows = [(name, r[f"attack_transfer_{t}"]) for name, r in results.items() for t in SIM_TERRAINS
            if f"attack_transfer_{t}" in r]
    if not rows:
        return ""
    first = rows[0][1]
    lines = ["## Attack transfer: the Newton-trained adversary, live in plain MuJoCo", "",
             f"Fall rate = falls per finished episode, {first['trials']} robots x {first['duration_s']:g} s in each "
             "simulator, the nominal robot, every episode attacked in every attack space the adversary's checkpoint "
             "records. The unseen heightfield exists only in MuJoCo: Newton runs it on its rough tiles. Transfer "
             "ratio = MuJoCo's fall rate under attack / Newton's: near 1, the attack exploits the policy; near 0, "
             "it exploits Newton's physics (docs/attack-transfer.md).", "",
             f"| {column} | MuJoCo terrain | Newton terrain | Newton clean | Newton attacked | MuJoCo clean | "
             "MuJoCo attacked | Transfer ratio |", "|---" * 8 + "|"]
    lines += [f"| {name} | {r['terrain']} | {r['newton_terrain']} | {_rate(r['newton_clean'])} | "
              f"{_rate(r['newton_attacked'])} | {_rate(r['mujoco_clean'])} | {_rate(r['mujoco_attacked'])} | "
              f"{_ratio(r)} |" for name, r in rows]
    return "\n".join(lines) + "\n\n"


_HEADLINES: dict[str, Callable[[dict], str]] = {
    "attack": lambda r: (f"count per step {_count(r)} (terms / with time-outs); "
                         f"{_fmt(r['episode_termination_metric'])} terminations per episode"),
    "min_push": lambda r: (f"{_fmt(r['min_push_velocity']['mean'])} m/s over {r['fell']} fallen, "
                           f"{_fmt(r['min_push_velocity_with_censored']['mean'])} with {r['censored']} censored, "
                           f"{r['fell_unpushed']} fell unpushed"),
    "random_push": lambda r: (f"{_fmt(r['min_push_velocity']['mean'])} m/s over {r['fell']} of {r['num_envs']} "
                              f"felled by U(±{r['push_range']:g}) pushes"),
    "tracking": lambda r: f"v_xy {_fmt(r['lin_vel_error_mean'])} m/s, w_z {_fmt(r['ang_vel_error_mean'])} rad/s",
    "stairs": lambda r: f"success {_fmt(r['success_rate'])}, falls {_fmt(r['fall_rate'])}",
    "sim_to_sim": lambda r: f"{r['falls']} / {r['trials']} falls on {r['terrain']} terrain",
    "transfer": lambda r: (f"fall rate clean / attacked: Newton {_rate(r['newton_clean'])} / "
                           f"{_rate(r['newton_attacked'])}, MuJoCo {_rate(r['mujoco_clean'])} / "
                           f"{_rate(r['mujoco_attacked'])}; transfer ratio {_ratio(r)}"),
}


def _timed(policy: str, metric: str, kind: str, run: Callable[[], dict]) -> dict:
    """Run one metric and print a line with its headline numbers as soon as it finishes."""
    start = time.perf_counter()
    result = run()
    print(f"[{policy}] {metric}: {_HEADLINES[kind](result)} ({time.perf_counter() - start:.0f} s)", flush=True)
    return result


def _sim_runs(name: str, path: str | Path, victim: VictimFile, adversary: str | Path | None, out: Path, budget,
                device: str, victim_spec) -> dict[str, tuple[str, Callable[[], dict]]]:
    """The report's sim-to-sim runs of one victim, as (headline kind, run): scripted malicious commands in plain
    MuJoCo on each terrain (an rsl-rl checkpoint as its TorchScript export, an exported file as it is) and, given an
    adversary, its attack transfer on each terrain."""
    trials, duration = budget.sim2sim_trials, budget.sim2sim_s
    if trials == 0:
        return {}
    sim_file = export_policy(path, out / "export" / name)["torchscript"] if victim.format == "rsl_rl" else path
    runs = {f"sim_to_sim_{t}": ("sim_to_sim", partial(sim_to_sim, sim_file, trials, duration, terrain=t,
                                                     victim_spec=victim_spec)) for t in SIM_TERRAINS}
    if adversary is not None:
        runs |= {f"attack_transfer_{t}": ("transfer", partial(attack_transfer, path, adversary, trials, duration, t,
                                                             device=device, victim_spec=victim_spec))
                 for t in SIM_TERRAINS}
    return runs


ADDED_METRICS = ("stairs_low_level",)
"""Budget fields that only add a metric (2026-12-25: the stairs at the lower steps)."""


def _saved(out: Path, settings: dict) -> dict:
    """out/results.json as a resumed report reads it ({} where there is none). Refuses, in one line, one that it
    cannot go on with: unreadable, written by a report that recorded no settings, or of other settings (budget,
    device, victim spec, adversary)."""
    path, afresh = out / "results.json", "give another --out, or run without resuming to write it afresh"
    if not path.is_file():
        return {}
    try:
        saved = json.loads(path.read_text())
    except json.JSONDecodeError:
        raise UserError(f"{path} is no JSON (a write cut off?): {afresh}; nothing was run") from None
    if "settings" not in saved or "digests" not in saved:
        raise UserError(f"{path} was written by a report that recorded no settings or file digests: {afresh}; "
                        "nothing was run")
    # A budget field of ADDED_METRICS, added since the folder was written, adds a metric and changes none: read as it
    # is now, so that the resumed report keeps what the folder holds and runs the new metric for each policy.
    if isinstance(budget := saved["settings"].get("budget"), dict):
        saved["settings"]["budget"] = {**{k: settings["budget"][k] for k in ADDED_METRICS}, **budget}
    if saved["settings"] != settings:
        differ = sorted(k for k in settings if saved["settings"].get(k) != settings[k])
        raise UserError(f"{path} was written with other settings ({', '.join(differ)}): {afresh}, or give the same "
                        "settings to resume it; nothing was run")
    return saved


def report(policies: dict[str, str | Path], out: str | Path, adversary: str | Path | None = None,
           tiny: bool = False, device: str = "cpu", budget: Budget | None = None,
           victim_spec: Spec = "warpadv", resume: bool = False, order: Sequence[str] = ()) -> dict:
    """Run every metric for each named victim file (read through `victim_spec`; sim-to-sim runs an rsl-rl
    checkpoint's TorchScript export, an exported file as it is; stairs only with a height scan; with an adversary,
    its attack transfer to plain MuJoCo too), printing a line per metric as it finishes and rewriting
    out/results.json after each metric (so a cut-off run keeps what it finished); then write out/tracking.png,
    out/summary.png and out/report.md (the paper's numbers beside ours, and any attack transfer's section).
    `resume` takes from out/results.json the metrics it holds of each policy whose file is unchanged (by content),
    and runs the rest: a report of several CPU-hours goes on over several calls. A policy it holds that this call
    does not name (parked, or another process's) stays in results.json as it is there, and the columns keep the
    order they were first evaluated in (so the first, Table V's Baseline, stays the ratios' base), unless `order`
    names them (first the names it lists, in its order, then the rest); report.md and the plots show the policies
    whose every metric ran."""
    b = budget or (TINY if tiny else Budget())
    b.check()
    out = Path(out)
    # every file checked before the first env is built: a bad last one would otherwise fail after the others ran
    victims = {name: check_victim(path, victim_spec) for name, path in policies.items()}
    if adversary is not None:  # there, an rsl-rl checkpoint, of the widths each victim's attack needs
        data = load_checkpoint(adversary, "--adversary")
        for checked in victims.values():
            fitted_adversary(adversary, checked, data)
    settings = {"budget": asdict(b), "device": device, "victim_spec": resolve_spec(victim_spec).name,
                "adversary": file_digest(adversary) if adversary is not None else None}
    digests = {name: file_digest(path) for name, path in policies.items()}
    saved = (_saved(out, settings) if resume else {}) or {"results": {}, "digests": {}, "policies": {}}
    kept = {n: m for n, m in saved["results"].items() if n in digests and saved["digests"].get(n) == digests[n]}
    # in the order first evaluated; the policies not named now are filled in from the file by each save
    results: dict[str, dict] = {n: {} for n in [*saved["results"], *policies]}
    paths, finished = {n: str(p) for n, p in policies.items()}, set()
    out.mkdir(parents=True, exist_ok=True)

    def save() -> None:
        """results.json whole or not at all (a kill mid-write must not cost what it held), under a lock on out; a
        resumed report first takes what another one of its settings wrote there for the policies it is not given,
        so two processes evaluating other policies into one folder keep each other's."""
        folder = os.open(out, os.O_RDONLY)
        try:
            fcntl.flock(folder, fcntl.LOCK_EX)
            other = _saved(out, settings) if resume else {}
            for n in (n for n in other.get("results", {}) if n not in policies):
                results[n], digests[n], paths[n] = other["results"][n], other["digests"][n], other["policies"][n]
                (finished.add if n in other.get("finished", []) else finished.discard)(n)
            write_whole(out / "results.json", json.dumps({
                "budget": asdict(b), "tiny": b == TINY, "device": device, "settings": settings, "digests": digests,
                "policies": paths, "results": results, "finished": sorted(finished),
                "complete": all(n in finished for n in results)}, indent=2))
        finally:
            os.close(folder)  # and with it the lock

    for name, path in policies.items():
        victim = victims[name]
        attack = partial(attack_success, path, num_envs=b.num_envs, steps=b.attack_steps, device=device,
                         episode_s=b.episode_s, victim_spec=victim_spec)
        runs = {
            "attack_clean": ("attack", partial(attack, None)),
            "min_push": ("min_push", lambda: min_push_velocity(path, b.num_envs, device, b.push_increment,
                                                               b.push_interval_s, b.push_max, victim_spec=victim_spec)),
            **({"random_push": ("random_push", lambda: random_push_velocity(
                path, b.num_envs, device, b.random_push_range, b.random_pushes, b.push_interval_s,
                victim_spec=victim_spec))} if b.random_pushes else {}),
            "tracking": ("tracking", lambda: tracking_error(path, b.num_envs, b.tracking_steps, device,
                                                            victim_spec=victim_spec)),
            **{metric: ("stairs", partial(stairs, path, b.num_envs, device, level=level, time_limit_s=b.stairs_time_s,
                                          victim_spec=victim_spec))
               for metric, level in (("stairs", FIG3_STAIRS_LEVEL), ("stairs_low", b.stairs_low_level))
               if level is not None and victim.spec.reads("height_scan")},
            **_sim_runs(name, path, victim, adversary, out, b, device, victim_spec),
        }
        if adversary is not None:
            runs["attack"] = ("attack", partial(attack, adversary))
        for metric, (kind, run) in runs.items():
            if metric in kept.get(name, {}):
                results[name][metric] = kept[name][metric]
                print(f"[{name}] {metric}: kept from {out / 'results.json'} (the same file and settings)", flush=True)
            else:
                results[name][metric] = _timed(name, metric, kind, run)
            save()
        finished.add(name)
        save()
    # not one cut off, or still measured elsewhere; `order`'s names first, the rest as they were (a stable sort)
    rank = {n: i for i, n in enumerate(order)}
    shown = dict(sorted(((n, r) for n, r in results.items() if n in finished),
                        key=lambda item: rank.get(item[0], len(rank))))
    _plots(shown, out)
    ratios = push_ratios(shown)
    ours = {name: {**_summary_row(r), "min_push_ratio": ratios[name]} for name, r in shown.items()}
    (out / "report.md").write_text(
        "# Evaluation report\n\n"
        f"Sizes: {', '.join(f'{k}={v}' for k, v in asdict(b).items())}"
        f"{' (tiny smoke-test settings: numbers are meaningless)' if b == TINY else ''}.\n"
        f"Adversary: {adversary or 'none'}. Victim spec: {resolve_spec(victim_spec).name}.\n\n"
        "The termination count per step depends on the env count (num_envs above); "
        "`warpadv.evaluation.metrics.attack_success` gives its conversion to terminations per episode.\n\n"
        "## This run\n\n" + _table(ours) + "\n\n" + transfer_section(shown) +
        "## The paper's numbers (for comparison)\n\n"
        "Table V (min push, its six policies), Sec. IV-D (sim-to-sim falls in 15 trials, blind policies, "
        "unseen terrain) and Table IV (the Stage I victim under force-only adversaries, each trained without "
        "one privileged block; the paper states neither its env count nor whether time-outs are counted). "
        "`–`: the paper has no such number; rows it has none for are left out.\n\n"
        + _table(PAPER) + "\n\n"
        "![tracking](tracking.png)\n\n![summary](summary.png)\n"
    )
    return results
