"""What the adversaries' curves give: Fig. 2 (a logged scalar against iterations) and Table IV (the count per step
over a run's last iterations), from a campaign root's stage folders or any training run's log dir."""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from pathlib import Path

from ..errors import UserError
from . import ledger
from .experiments import FIG2_ROWS, FIGURE_ROWS, TABLES, adversary_dir


def read_curve(log_dir: str | Path, metric: str, length: int | None = None) -> tuple[list[int], list[float]]:
    """(iterations, values) of one logged scalar: from log_dir's curves.csv where it has the scalar (a campaign
    run's, which spans every chunk; settled, as its statistics are: `ledger.settled_curves`), else from the
    TensorBoard event files in log_dir; of the run's first `length` iterations where given."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    column = {tag: c for c, tag in ledger.CURVES.items()}.get(metric)
    if column and (Path(log_dir) / "curves.csv").is_file():
        return ledger.settled_curves(Path(log_dir), column, length)
    acc = EventAccumulator(str(log_dir), size_guidance={"scalars": 0})
    acc.Reload()
    if metric not in acc.Tags()["scalars"]:
        raise UserError(f"{log_dir} has no logged scalar {metric}: pass the log dir of a training run "
                        "(it holds events.out.tfevents.*) and a --metric it logged")
    events = acc.Scalars(metric)
    first = (ledger.read_progress(Path(log_dir)) or {}).get("first", min((e.step for e in events), default=0))
    events = [e for e in events if length is None or e.step < first + length]
    return [e.step for e in events], [e.value for e in events]


FIG2_METRIC = "/termination/count_per_step"
"""Fig. 2's and Table IV's metric: IsaacLab's termination count per step, as the paper's values are (issue 20)."""


def plot_fig2(log_dirs: Sequence[str | Path], out: str | Path, metric: str = FIG2_METRIC,
              labels: Sequence[str] | None = None, smooth: int = 25, length: int | None = None) -> Path:
    """One curve of `metric` against iterations per log dir, in one PNG (the shape of Fig. 2): each run's trailing
    mean over `smooth` iterations, over its raw values drawn faint (smooth 1: the raw values alone); each of its
    first `length` iterations where given (a pass's length, that longer runs have gone beyond)."""
    from matplotlib.figure import Figure

    if not log_dirs:
        raise UserError("fig2 needs at least one log dir: pass them, or train Fig. 2's rows with "
                        f"`python scripts/paper.py table4 ROW` (rows {', '.join(FIG2_ROWS)})")
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    names = [Path(d).name for d in log_dirs]
    for i, d in enumerate(log_dirs):  # runs of one name (seed1) are told apart by their folders
        name = names[i] if names.count(names[i]) == 1 else "/".join(Path(d).parts[-2:])
        steps, values = read_curve(d, metric, length)
        line, = ax.plot(steps, ledger.trailing_mean(values, smooth), label=labels[i] if labels else name)
        if smooth > 1:
            ax.plot(steps, values, color=line.get_color(), alpha=0.2, linewidth=0.6)
    ax.set(xlabel="iteration", ylabel=metric if smooth <= 1 else f"{metric}, mean of {smooth} iterations")
    ax.grid(alpha=0.3)
    ax.legend()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    return out


def seeds(stage_dir: Path) -> list[int]:
    """The seeds run under one stage's folder (its seed<S> subfolders)."""
    return sorted(int(d.name[4:]) for d in stage_dir.glob("seed*") if d.name[4:].isdigit())


def fig2_dirs(root: str | Path, table: str = "table4") -> tuple[list[Path], list[str]]:
    """Log dirs and labels of the rows of FIGURE_ROWS[table] (Fig. 2's by default) that exist under root."""
    if table not in FIGURE_ROWS:
        raise UserError(f"fig2 has no --table {table}: choose one of {', '.join(FIGURE_ROWS)}")
    rows = [TABLES[table][n] for n in FIGURE_ROWS[table]]
    found = []
    for r in rows:
        runs = seeds(Path(root) / "adversary" / r.adversary)
        found += [(adversary_dir(Path(root), r.adversary, s), r.label if len(runs) == 1 else f"{r.label}, seed {s}")
                  for s in runs]
    found = [(d, label) for d, label in found if d.is_dir()]
    return [d for d, _ in found], [label for _, label in found]


def mean_std(values: list[float]) -> str:
    """"mean ± std (n seeds)", the paper's ± being a standard deviation over runs."""
    if not values:
        return "–"
    std = f" ± {statistics.stdev(values):.3f}" if len(values) > 1 else ""
    return f"{statistics.mean(values):.3f}{std} ({len(values)} seed{'s' if len(values) > 1 else ''})"


def table4(root: str | Path, table: str = "table4", length: int | None = None) -> str:
    """Table IV from the adversaries' curves: the count per step over each finished run's last
    ledger.TABLE4_TAIL iterations, mean ± std over seeds, with the env count and iterations it was taken at
    (the count grows with the env count); runs still training are counted apart. With `length` (a pass's Stage II
    iterations), each run that has trained that far counts, over its last TABLE4_TAIL iterations before it."""
    entries = ledger.ledger(root)
    apart = "still training" if length is None else f"short of {length}"
    lines = [f"| Method | Episode termination metric (count per step) | envs | iterations | {apart} |",
             "|---|---|---|---|---|"]
    for r in TABLES[table].values():
        runs = [e for e in entries if e["run"] == f"adversary/{r.adversary}"]
        done = [e for e in runs if (e["finished"] if length is None else e["done"] >= length)]
        values = [v for e in done if (v := e["count_per_step"] if length is None else ledger.tail_mean(
            Path(root) / e["run"] / f"seed{e['seed']}", "count_per_step", length)) is not None]
        envs, its = {e["num_envs"] for e in done}, {e["done"] if length is None else length for e in done}
        lines.append(f"| {r.label} | {mean_std(values)} | {', '.join(map(str, sorted(envs))) or '–'} | "
                     f"{', '.join(map(str, sorted(its))) or '–'} | {len(runs) - len(done)} |")
    return "\n".join(lines)
