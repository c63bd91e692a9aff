"""The share rows (beyond the paper): Ours' finetune with part of the envs attacked trains against Ours' own
adversary, trained once, with the row's share, and Table V's report picks them up after the paper's rows."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from warpadv.campaign import evaluation, experiments
from warpadv.errors import UserError

from test_experiments import SMOKE

SHARES = {"ours_half": 0.5, "ours_5pct": 0.05}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> tuple[Path, dict[str, list[dict]]]:
    root = tmp_path_factory.mktemp("share")
    experiments.run("table5", "baseline", root=root, flags=SMOKE)
    experiments.run("table5", "ours", "attack", root, SMOKE)
    return root, {name: experiments.run("share", name, root=root, flags=SMOKE) for name in SHARES}


def _ours_adversary(root: Path) -> str:
    return json.loads((experiments.adversary_dir(root, "full") / "summary.json").read_text())["checkpoint"]


def test_share_rows_finetune_against_ours_adversary_with_their_share(campaign) -> None:
    root, runs = campaign
    adversary = _ours_adversary(root)
    for name, share in SHARES.items():
        [finetune] = runs[name]  # the adversary is Ours', finished already: no second Stage II
        assert finetune["task"] == "finetune" and finetune["termination_mode"] == "stochastic"
        task = json.loads((experiments.finetune_dir(root, name) / "task.json").read_text())
        assert task["attack"]["attacked_fraction"] == share and task["adversary"] == adversary


def test_the_report_evaluates_share_rows_after_the_papers(campaign) -> None:
    root, _ = campaign
    policies, adversary, _ = evaluation.table5_evaluation(root, unfinished=True)
    assert list(policies) == ["baseline", "ours_half", "ours_5pct"]  # Ours' own finetune is not trained here
    assert adversary == Path(_ours_adversary(root))
    assert list(evaluation.report_rows())[-2:] == list(SHARES)


def test_share_row_names_are_finetune_folders_of_their_own() -> None:
    paper = set(experiments.TABLES["table5"])
    assert not paper & set(experiments.TABLES["share"])
    with pytest.raises(UserError, match="unknown share row 'ours'"):
        experiments.row("share", "ours")
