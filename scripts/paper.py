"""Train the paper's rows and plot Fig. 2 (the rows are data in warpadv/experiments.py).

    python scripts/paper.py table5 ROW [--stage all|attack|finetune] [--root DIR] [task flags...]
    python scripts/paper.py table4 ROW [--root DIR] [task flags...]
    python scripts/paper.py memory ROW [--root DIR] [task flags...]
    python scripts/paper.py fig2 [LOGDIR...] [--root DIR] [--table table4|memory] [--metric TAG] [--out fig2.png]

table5 rows: baseline (Stage I), shi, no_privileged, no_rnd, no_stochastic, ours. table4 rows
(force-only adversaries): full, no_air_time, no_thigh_shank_contact, no_contact_forces, and Fig. 2's
no_privileged and no_rnd. memory rows (issue 16, force-only): mlp_full, mlp_no_air_time, gru_full,
gru_no_air_time, history_no_air_time. Task flags (--num-envs, --iterations, --device, --victim, ...) go
to every stage the command trains; fig2 without log dirs plots the rows of --table (default table4,
Fig. 2's) found under --root.
"""

from __future__ import annotations

import sys
from typing import Annotated

import tyro

from warpadv import experiments
from warpadv.errors import UserError, run_cli

USAGE = ("usage: paper.py {table5,table4,memory} ROW [--stage all|attack|finetune] [--root DIR] [flags] "
         "| paper.py fig2 ...")


def fig2(log_dirs: Annotated[tuple[str, ...], tyro.conf.Positional] = (), root: str = "logs/paper",
         metric: str = "/termination/episode_metric", out: str = "fig2.png", table: str = "table4") -> None:
    """Plot a logged scalar against iterations for each run (default: the rows of --table under --root)."""
    dirs, labels = (list(log_dirs), None) if log_dirs else experiments.fig2_dirs(root, table)
    print(f"wrote {experiments.plot_fig2(dirs, out, metric, labels)}")


def _pop_option(args: list[str], name: str, default: str) -> str:
    if name in args:
        i = args.index(name)
        if i + 1 >= len(args):
            raise UserError(f"{name} needs a value")
        value = args[i + 1]
        del args[i : i + 2]
        return value
    return default


def main(argv: list[str]) -> int:
    if argv[:1] in (["-h"], ["--help"]):
        print(__doc__)
        return 0
    if argv[:1] == ["fig2"]:
        return run_cli(lambda: tyro.cli(fig2, args=argv[1:]))
    if len(argv) < 2 or argv[1].startswith("-"):
        print(f"error: {USAGE}", file=sys.stderr)
        return 2

    def body() -> None:
        table, name, rest = argv[0], argv[1], list(argv[2:])
        stage, root = _pop_option(rest, "--stage", "all"), _pop_option(rest, "--root", "logs/paper")
        if stage not in ("all", "attack", "finetune"):
            raise UserError(f"--stage must be all, attack or finetune, got '{stage}'")
        for summary in experiments.run(table, name, stage, root, rest):
            print(f"done: {summary['task']} in {summary['checkpoint']}")

    return run_cli(body)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
