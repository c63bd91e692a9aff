"""Shipping a campaign's policies (warpadv/campaign/shipping.py, `paper.py ship`): its victim, Ours' adversary and
Ours' finetune become the shipped three, each with a record of its training, or one line says what is not ready."""

from __future__ import annotations

import csv
import json
import os
import statistics
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from warpadv.campaign import shipping
from warpadv.errors import UserError
from warpadv.policies.checkpoint import file_digest

ROOT = Path(__file__).resolve().parents[1]
RUNS = {"victim": ("stage1/seed1", "locomotion", 0, 2000), "adversary": ("adversary/full/seed1", "attack", 0, 1500),
        "finetuned": ("finetune/ours/seed1", "finetune", 2000, 1500)}


def _run(folder: Path, task: str, first: int, target: int, finished: bool = True) -> None:
    """A stage folder as train_stage leaves it: two chunks (the second resumed), curves, task, summary, checkpoint."""
    folder.mkdir(parents=True)
    half = target // 2
    chunks = [{"date": "2026-12-22", "device_name": "NVIDIA H100 80GB HBM3", "start_iteration": first + s,
               "iterations": n, "num_envs": 4096, "env_steps_per_s": 150_000, "wall_time_s": w, "command": "c"}
              for s, n, w in ((0, half, 300.5), (half, target - half, 400.25))]
    (folder / "progress.json").write_text(json.dumps({
        "args": ["--task", task, "--seed", "1"], "target": target, "first": first, "done": target if finished else half,
        "finished": finished, "chunks": chunks if finished else chunks[:1]}))
    (folder / "task.json").write_text(json.dumps({"reward_weights": "paper", "seed": 1, "num_envs": None,
                                                  "ppo": {"num_steps_per_env": 24}}))
    (folder / "summary.json").write_text(json.dumps({"num_envs": 4096}))
    with (folder / "curves.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", *shipping.CURVE_COLUMNS])
        for i in range(first, first + target):
            w.writerow([i, *(0.001 * (i - first) + k for k in range(len(shipping.CURVE_COLUMNS)))])
    with zipfile.ZipFile(folder / f"model_{first + target - 1}.pt", "w") as z:  # a whole checkpoint, distinct bytes
        z.writestr("data.pkl", task * 100)


def _report(campaign: Path, tmp_path: Path, baseline: Path | None = None) -> Path:
    """A Table V results.json of the campaign's Baseline (or another file) and Ours against its adversary."""
    files = {row: campaign / RUNS[role][0] / f"model_{RUNS[role][2] + RUNS[role][3] - 1}.pt"
             for row, role in (("baseline", "victim"), ("ours", "finetuned"), ("adversary", "adversary"))}
    report = tmp_path / "results.json"
    report.write_text(json.dumps({
        "device": "cpu", "budget": {"num_envs": 240}, "settings": {"adversary": file_digest(files["adversary"])},
        "finished": ["baseline", "ours"], "digests": {"baseline": file_digest(baseline or files["baseline"]),
                                                      "ours": file_digest(files["ours"])},
        "results": {"baseline": {"min_push": 2.16},
                    "ours": {"min_push": 2.5, "push": {"per_agent": [1.0, 2.0], "n": 2}}}}))
    return report


def _faced(campaign: Path, adversary: Path) -> None:
    """Record the adversary Ours' finetune trained against, as its chunks' arguments do."""
    progress = campaign / RUNS["finetuned"][0] / "progress.json"
    ran = json.loads(progress.read_text())
    progress.write_text(json.dumps({**ran, "args": [*ran["args"], "--adversary", str(adversary)]}))


@pytest.fixture
def campaign(tmp_path: Path) -> Path:
    root = tmp_path / "camp"
    for folder, task, first, target in RUNS.values():
        _run(root / folder, task, first, target)
    _faced(root, root / RUNS["adversary"][0] / "model_1499.pt")
    verdict = {"checkpoint": "camp/stage1/seed1/model_1999.pt", "accepted": True, "fall_rate": 0.066}
    (root / "campaign.json").write_text(json.dumps({"reward_weights": "paper", "victim": verdict}))
    return root


def test_ship_copies_the_three_and_records_their_training_and_evaluation(campaign: Path, tmp_path: Path) -> None:
    report = _report(campaign, tmp_path)
    sources = {role: campaign / folder / f"model_{first + target - 1}.pt" for role, (folder, _, first, target)
               in RUNS.items()}
    before = {role: source.read_bytes() for role, source in sources.items()}
    written = shipping.ship(campaign, report, dest=tmp_path / "policies")
    assert [p.name for p in written] == ["locomotion.pt", "locomotion.json", "adversary.pt", "adversary.json",
                                         "finetuned.pt", "finetuned.json"]
    for role, (folder, task, first, target) in RUNS.items():
        name = shipping.SHIPPED[role].name
        source = sources[role]
        assert (tmp_path / "policies" / name).read_bytes() == before[role]
        # the run's checkpoint is now a relative link to its shipped copy: its bytes travel once
        assert source.is_symlink() and source.resolve() == (tmp_path / "policies" / name).resolve()
        assert not Path(os.readlink(source)).is_absolute()
        note = json.loads((tmp_path / "policies" / name).with_suffix(".json").read_text())
        assert note["iterations"] == target and note["env_steps"] == target * 24 * 4096
        assert note["training_wall_time_s"] == 700.8 and note["reward_weights"] == "paper"
        assert note["source"] == str(source) and note["replaces"] is None  # no git history here
        rows = note["curves"]["rows"]
        assert rows[0][0] == first + 99 and rows[-1][0] == first + target - 1
        # each row is its block's mean of the settled curve: the resumed chunk's first 10 iterations left out
        second = first + target // 2
        block = [i for i in range(second - second % 100, second - second % 100 + 100) if not second <= i < second + 10]
        row = next(r for r in rows if r[0] == block[-1])
        assert row[1] == pytest.approx(statistics.mean(0.001 * (i - first) for i in block), abs=1e-4)
    old = json.loads((tmp_path / "policies" / "locomotion.json").read_text()) | {"replaces": "git show abc:x.pt"}
    (tmp_path / "policies" / "locomotion.json").write_text(json.dumps(old))
    shipping.ship(campaign, report, dest=tmp_path / "policies")  # again, the same files: the first one's "replaces"
    assert json.loads((tmp_path / "policies" / "locomotion.json").read_text())["replaces"] == "git show abc:x.pt"
    assert all(sources[r].is_symlink() and sources[r].read_bytes() == before[r] for r in RUNS)  # linked, not lost
    notes = {r: json.loads((tmp_path / "policies" / shipping.SHIPPED[r].name).with_suffix(".json").read_text())
             for r in RUNS}
    assert notes["victim"]["evaluation"]["metrics"] == {"min_push": 2.16}
    assert notes["finetuned"]["evaluation"]["metrics"] == {"min_push": 2.5, "push": {"n": 2}}  # the report keeps lists
    assert notes["adversary"]["evaluation"] is None and notes["victim"]["victim_verdict"]["fall_rate"] == 0.066


def test_ship_says_what_is_not_ready_and_writes_nothing(campaign: Path, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    dest = tmp_path / "policies"
    stale = _report(campaign, tmp_path, baseline=campaign / RUNS["adversary"][0] / "model_1499.pt")
    with pytest.raises(UserError, match="evaluated another baseline or adversary than .*camp/stage1/seed1/model_1999"):
        shipping.ship(campaign, stale, dest=dest)
    with pytest.raises(UserError, match=r"finetune/ours/pass2/seed1 is not a finished run \(the finetuned that "
                                        r"ships\): train it .*table5 ours --pass 2 --root"):
        shipping.ship(campaign, pass_=2, dest=dest)  # pass 2's finetune, not trained yet
    _faced(campaign, campaign / RUNS["adversary"][0] / "model_749.pt")  # pass 1's, before pass 2 extended it
    with pytest.raises(UserError, match=r"finetune/ours/seed1 trained against .*model_749.pt, not the adversary that "
                                        r"ships \(.*model_1499.pt\): ship the pass whose finetune faced it"):
        shipping.ship(campaign, dest=dest)
    adversary = campaign / RUNS["adversary"][0] / "model_1499.pt"
    _faced(campaign, Path(os.path.relpath(adversary, ROOT)))  # as train.py records it, run from the repository
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert shipping.shipped_runs(campaign)["finetuned"] == campaign / RUNS["finetuned"][0]  # from any folder
    _faced(campaign, adversary)
    with pytest.raises(UserError, match="--report nope.json is no file"):
        shipping.ship(campaign, "nope.json", dest=dest)
    checkpoint = campaign / RUNS["finetuned"][0] / "model_3499.pt"
    parked = {"finetune/ours/seed1/model_3499.pt": {"blob": "0" * 40, "commit": "1" * 40}}
    (campaign / "parked.json").write_text(json.dumps(parked))
    checkpoint.rename(tmp_path / "parked.pt")
    with pytest.raises(UserError, match="finetune/ours/seed1's checkpoint is parked .*paper.py unpark --root"):
        shipping.ship(campaign, dest=dest)
    (campaign / "parked.json").unlink()
    (tmp_path / "parked.pt").rename(checkpoint)
    (campaign / RUNS["finetuned"][0]).rename(tmp_path / "finished")
    _run(campaign / RUNS["finetuned"][0], "finetune", 2000, 1500, finished=False)  # killed on its way
    with pytest.raises(UserError, match=r"finetune/ours/seed1 is not a finished run \(the finetuned that ships\)"):
        shipping.ship(campaign, dest=dest)
    campaign.joinpath("campaign.json").write_text(json.dumps({"reward_weights": "paper"}))
    with pytest.raises(UserError, match="Stage I is not judged its victim: evaluate it and run `python scripts/pap"):
        shipping.ship(campaign, dest=dest)
    assert not dest.exists()


def test_paper_py_ship_refuses_in_one_line(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper.py"), "ship", "--root", str(tmp_path)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode != 0 and done.stderr.strip().splitlines()[-1].startswith("error: ")
    assert "is not judged its victim" in done.stderr
