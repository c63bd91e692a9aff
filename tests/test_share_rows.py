"""The share rows (beyond the paper): a finetune of Ours' family with part of the envs attacked trains as its
table5 row does, against that row's adversary, trained once, with the row's share, and Table V's report picks them
up after the paper's rows."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from warpadv.campaign import evaluation, experiments
from warpadv.errors import UserError

from test_experiments import SMOKE

# share row: (its table5 row, the share of envs attacked)
SHARES = {"ours_half": ("ours", 0.5), "ours_5pct": ("ours", 0.05), "no_stochastic_half": ("no_stochastic", 0.5),
          "no_privileged_half": ("no_privileged", 0.5), "no_rnd_half": ("no_rnd", 0.5)}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> tuple[Path, dict[str, list[dict]]]:
    root = tmp_path_factory.mktemp("share")
    experiments.run("table5", "baseline", root=root, flags=SMOKE)
    for twin in ("ours", "no_privileged", "no_rnd"):
        experiments.run("table5", twin, "attack", root, SMOKE)
    return root, {name: experiments.run("share", name, root=root, flags=SMOKE) for name in SHARES}


def _adversary(root: Path, twin: str = "ours") -> str:
    adversary = experiments.adversary_dir(root, experiments.TABLES["table5"][twin].adversary)
    return json.loads((adversary / "summary.json").read_text())["checkpoint"]


def test_share_rows_finetune_as_their_table5_rows_with_their_share(campaign) -> None:
    root, runs = campaign
    for name, (twin, share) in SHARES.items():
        [finetune] = runs[name]  # the adversary is the table5 row's, finished already: no second Stage II
        mode = "hard" if twin == "no_stochastic" else "stochastic"
        assert finetune["task"] == "finetune" and finetune["termination_mode"] == mode
        task = json.loads((experiments.finetune_dir(root, name) / "task.json").read_text())
        assert task["attack"]["attacked_fraction"] == share and task["adversary"] == _adversary(root, twin)


@pytest.mark.parametrize("name", list(SHARES))
def test_a_share_rows_finetune_is_its_table5_rows_with_the_share(tmp_path: Path, name: str) -> None:
    twin, share = SHARES[name]
    given = ("--victim", "v.pt", "--adversary", "a.pt")
    paper = experiments.stage_args("table5", twin, "finetune", tmp_path, given)
    args = experiments.stage_args("share", name, "finetune", tmp_path, given)
    r = experiments.TABLES["table5"][twin]
    user = ["--reward-weights", "paper", *given]
    assert paper == ["--task", "finetune", "--log-dir", str(experiments.finetune_dir(tmp_path, twin)),
                     *experiments.ADVERSARIES[r.adversary], *r.finetune, *user]
    assert args == ["--task", "finetune", "--log-dir", str(experiments.finetune_dir(tmp_path, name)),
                    *experiments.ADVERSARIES[r.adversary], *r.finetune, "--attack.attacked-fraction", str(share), *user]
    assert experiments.TABLES["share"][name].adversary == r.adversary


def test_the_report_evaluates_share_rows_after_the_papers(campaign) -> None:
    root, _ = campaign
    policies, adversary, _ = evaluation.table5_evaluation(root, unfinished=True)
    assert list(policies) == ["baseline", *SHARES]  # table5's finetunes are not trained here
    assert adversary == Path(_adversary(root))  # Ours', which every column faces
    assert list(evaluation.report_rows())[-len(SHARES):] == list(SHARES)


def test_share_row_names_are_finetune_folders_of_their_own() -> None:
    paper = set(experiments.TABLES["table5"])
    assert not paper & set(experiments.TABLES["share"])
    with pytest.raises(UserError, match="unknown share row 'ours'"):
        experiments.row("share", "ours")
