"""The report's second stairs reading (Budget.stairs_low_level): the lower steps beside Fig. 3's level 6, and a
folder written before that reading existed, resumed: it keeps what it holds and adds the new reading."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
from test_evaluate import NUM_OBS, save_checkpoint

from warpadv.errors import UserError
from warpadv.evaluation import metrics as ev
from warpadv.evaluation import report as report_module
from warpadv.evaluation.budget import TINY
from warpadv.evaluation.report import report
from warpadv.simulation.terrain import TerrainCfg


@pytest.fixture(scope="module")
def victim(tmp_path_factory):
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "victim.pt", NUM_OBS, 12)


def test_the_report_reads_the_stairs_at_two_heights_and_resumes_a_folder_written_with_one(
        victim, tmp_path, monkeypatch) -> None:
    levels = []

    def counted(*args, level: int = 6, **kwargs):
        levels.append(level)
        return ev.stairs(*args, level=level, **kwargs)

    monkeypatch.setattr(report_module, "stairs", counted)
    budget = replace(TINY, sim2sim_trials=0)
    results = report({"tiny_victim": victim}, tmp_path, budget=budget)["tiny_victim"]
    t = TerrainCfg()
    assert levels == [6, TINY.stairs_low_level] == [6, 3]
    assert results["stairs"]["level"] == 6 and results["stairs_low"]["level"] == 3
    assert results["stairs_low"]["step_height"] == pytest.approx(0.05 + (t.max_step_height - 0.05) * 3 / 9)
    row = next(line for line in (tmp_path / "report.md").read_text().splitlines()
               if line.startswith("| Stairs success rate, lower steps"))
    assert row.endswith(f"| {results['stairs_low']['success_rate']:.3g} at "
                        f"{results['stairs_low']['step_height'] * 100:.3g} cm |")
    # as a folder written before the second reading: no such field in its budget, no such metric in its results
    path = tmp_path / "results.json"
    saved = json.loads(path.read_text())
    del saved["settings"]["budget"]["stairs_low_level"]
    del saved["results"]["tiny_victim"]["stairs_low"]
    path.write_text(json.dumps(saved))
    other = {**saved, "settings": {**saved["settings"], "budget": {
        k: v for k, v in saved["settings"]["budget"].items() if k != "random_pushes"}}}
    path.write_text(json.dumps(other))  # a field missing that is no added metric's: other settings, refused
    with pytest.raises(UserError, match=r"other settings \(budget\)"):
        report({"tiny_victim": victim}, tmp_path, budget=budget, resume=True)
    path.write_text(json.dumps(saved))
    resumed = report({"tiny_victim": victim}, tmp_path, budget=budget, resume=True)["tiny_victim"]
    assert levels == [6, 3, 3]  # the new reading alone ran
    assert {k: v for k, v in resumed.items() if k != "stairs_low"} == {
        k: v for k, v in results.items() if k != "stairs_low"}
    assert json.loads(path.read_text())["settings"]["budget"]["stairs_low_level"] == 3
    assert "stairs_low" not in report({"tiny_victim": victim}, tmp_path / "one", budget=replace(
        budget, stairs_low_level=None))["tiny_victim"] and levels == [6, 3, 3, 6]
    for level in (-1, 6):
        with pytest.raises(UserError, match=r"give --budget.stairs-low-level from 0 to 5 \(steps lower than Fig. 3's"):
            report({"tiny_victim": victim}, tmp_path / "refused", budget=replace(budget, stairs_low_level=level))
    assert not (tmp_path / "refused").exists()
