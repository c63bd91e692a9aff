"""Adversaries on their victim (`paper.py adversaries`: campaign/evaluation.table4_adversaries picks them,
evaluation/adversaries.py runs and tables them): the checkpoint at a pass's length, resuming from the files a
folder holds, and bad sizes or files refused in one line before any run."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from warpadv.campaign import evaluation, experiments
from warpadv.campaign.experiments import Pass
from warpadv.errors import UserError
from warpadv.evaluation import adversaries
from warpadv.evaluation.budget import AdversarySizes

ROOT = Path(__file__).resolve().parents[1]
VICTIM, ADVERSARY = ROOT / "assets/policies/locomotion.pt", ROOT / "assets/policies/adversary.pt"
TINY = AdversarySizes(num_envs=2, steps=5, transfer_trials=1, transfer_s=0.1)


def _adversary_run(root: Path, adversary: str, done: int, target: int, counts: list[float]) -> Path:
    """A run folder as the campaign's chunks leave it: its newest checkpoint (the shipped adversary's bytes), the
    victim it trained on, and its curve of the count per step."""
    run = experiments.adversary_dir(root, adversary)
    run.mkdir(parents=True)
    (run / "progress.json").write_text(json.dumps({
        "args": ["--task", "attack", "--victim", str(VICTIM)], "target": target, "first": 0, "done": done,
        "finished": done == target, "chunks": []}))
    shutil.copy(ADVERSARY, run / f"model_{done - 1}.pt")
    (run / "curves.csv").write_text("iteration,count_per_step\n" + "".join(f"{i},{c}\n" for i, c in enumerate(counts)))
    return run


@pytest.fixture
def campaign(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Table IV's `full` and `no_contact_forces` extended to pass 2's 4 iterations, `no_air_time` at 2 (pass 1's
    length), the rest untrained; passes of 2 and 4 Stage II iterations."""
    monkeypatch.setattr(experiments, "PASSES", {1: Pass(attack=2, finetune=2), 2: Pass(attack=4, finetune=4)})
    root = tmp_path / "camp"
    _adversary_run(root, "force_full", 4, 4, [1.0, 3.0, 5.0, 7.0])
    _adversary_run(root, "force_no_air_time", 2, 4, [2.0, 4.0])
    _adversary_run(root, "force_no_contact_forces", 4, 4, [1.0, 1.0, 1.0, 1.0])
    return root


def test_a_pass_takes_each_run_at_its_length_and_says_why_a_row_is_left_out(campaign: Path) -> None:
    found, left_out = evaluation.table4_adversaries(campaign, "table4", pass_=1)
    assert list(found) == ["force_full", "force_no_air_time", "force_no_contact_forces"]
    full = found["force_full"]  # extended since: its pass-1 checkpoint is no longer in its folder
    assert full["checkpoint"] == experiments.adversary_dir(campaign, "force_full") / "model_1.pt"
    assert not full["checkpoint"].is_file() and full["victim"] == str(VICTIM) and full["curve"] == 2.0
    assert found["force_no_air_time"]["checkpoint"].is_file() and found["force_no_air_time"]["curve"] == 3.0
    assert left_out[0] == f"no_thigh_shank_contact: adversary/force_no_thigh_shank_contact (seed 1) is not trained " \
                          f"under {campaign}" and len(left_out) == 3
    found, left_out = evaluation.table4_adversaries(campaign, "table4", pass_=2)
    assert list(found) == ["force_full", "force_no_contact_forces"] and found["force_full"]["curve"] == 4.0
    assert "no_air_time: adversary/force_no_air_time has trained 2 of pass 2's 4 iterations" in left_out
    found, left_out = evaluation.table4_adversaries(campaign, "table4")  # no pass: the finished runs
    assert list(found) == ["force_full", "force_no_contact_forces"]
    assert found["force_full"]["checkpoint"].name == "model_3.pt"
    assert "no_air_time: adversary/force_no_air_time has not finished (2 of 4 iterations)" in left_out[0]
    memory, _ = evaluation.table4_adversaries(campaign, "memory", pass_=1)  # its MLP rows are Table IV's runs
    assert list(memory) == ["force_full", "force_no_air_time"] and memory["force_full"]["row"] == "mlp_full"


def test_adversaries_run_what_the_folder_lacks_and_keep_what_it_holds(
        campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    found, _ = evaluation.table4_adversaries(campaign, "table4", pass_=2)
    found = {"force_full": found["force_full"]}
    out = tmp_path / "eval"
    files = adversaries.evaluate_adversaries(found, out, TINY, summary="table4.md")["force_full"]
    assert sorted(files) == ["attack_success_force_full.json", "attack_transfer_force_full_flat.json",
                             "attack_transfer_force_full_unseen.json"]
    success = files["attack_success_force_full.json"]
    assert success["adversary"] == str(found["force_full"]["checkpoint"]) and success["num_envs"] == 2
    assert success["victim"] == str(VICTIM)
    assert all(files[f"attack_transfer_force_full_{t}.json"]["mujoco_attacked"]["num_envs"] == 1
               for t in ("flat", "unseen"))
    md = (out / "table4.md").read_text()
    assert f"| Ours w/ total Privileged Info. | `{found['force_full']['checkpoint']}` | {success['episodes']} |" in md
    assert md.rstrip().endswith("|") and "| Adversary | MuJoCo terrain |" in md and md.count("| Ours w/ total") == 3

    def no_run(*args, **kwargs):
        raise AssertionError("a kept file ran again")

    monkeypatch.setattr(adversaries, "attack_success", no_run)
    monkeypatch.setattr(adversaries, "attack_transfer", no_run)
    transfer = out / "attack_transfer_force_full_flat.json"
    assert adversaries.evaluate_adversaries(found, out, TINY)["force_full"] == files  # resumed: nothing ran
    spelled = {"force_full": {**found["force_full"], "checkpoint": Path("..") / Path.cwd().name / Path(os.path.relpath(
        found["force_full"]["checkpoint"]))}}  # the same file, its path spelled otherwise
    assert adversaries.evaluate_adversaries(spelled, out, TINY)["force_full"] == files
    cut = {k: v for k, v in json.loads(transfer.read_text()).items() if k != "transfer_ratio"}
    transfer.write_text(json.dumps(cut))  # a transfer cut off mid-way runs again
    with pytest.raises(AssertionError, match="a kept file ran again"):
        adversaries.evaluate_adversaries(found, out, TINY)
    # pass 1's checkpoint of `full` is gone from its folder: where the folder lacks its files, nothing runs
    earlier, _ = evaluation.table4_adversaries(campaign, "table4", pass_=1)
    with pytest.raises(UserError, match=r"^no file .*force_full/seed1/model_1.pt, .*force_no_contact_forces/seed1/"
                                        r"model_1.pt to evaluate: unpark it .*restore it from git's history"):
        adversaries.evaluate_adversaries(earlier, tmp_path / "pass1", TINY)
    assert not (tmp_path / "pass1").exists()


def test_a_file_of_other_sizes_or_another_adversary_is_refused_before_any_run(
        campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    found, _ = evaluation.table4_adversaries(campaign, "table4", pass_=2)
    out = tmp_path / "eval"
    out.mkdir()
    ran = []
    monkeypatch.setattr(adversaries, "attack_success", lambda *args, **kwargs: ran.append(args))
    monkeypatch.setattr(adversaries, "attack_transfer", lambda *args, **kwargs: ran.append(args))
    other = str(found["force_full"]["checkpoint"])  # the second adversary's file holds the first's
    bad = {"attack_success_force_no_contact_forces.json": ({"adversary": other, "num_envs": 2, "steps": 5},
                                                           "adversary"),
           "attack_transfer_force_no_contact_forces_flat.json": ({"victim": str(ADVERSARY), "trials": 1,
                                                                  "duration_s": 0.1}, "victim"),
           "attack_success_force_full.json": ({"adversary": other, "num_envs": 240, "steps": 5}, "num_envs")}
    for file, (saved, key) in bad.items():
        (out / file).write_text(json.dumps(saved))
        with pytest.raises(UserError, match=rf"{file} holds another {key} \({re.escape(str(saved[key]))}, not .*\): "
                                            r"give another --out, or the --root and sizes it was run with; nothing"):
            adversaries.evaluate_adversaries(found, out, TINY)
        (out / file).unlink()
    assert ran == [] and list(out.iterdir()) == []
    with pytest.raises(UserError, match=r"^--sizes.steps 0: give a size above 0$"):
        AdversarySizes(steps=0).check()
    with pytest.raises(UserError, match=r"^--sizes.transfer-trials -1: give 0 or more \(0 leaves the attack"):
        AdversarySizes(transfer_trials=-1).check()
    AdversarySizes(transfer_trials=0).check()
    assert list(adversaries.run_files(out, "x", ADVERSARY, VICTIM, AdversarySizes(transfer_trials=0))) == [
        "attack_success_x.json"]


def test_paper_py_adversaries_refuses_a_bad_table_or_size_in_one_line(campaign: Path) -> None:
    cli = [sys.executable, str(ROOT / "scripts" / "paper.py"), "adversaries", "--out", "x", "--root", str(campaign)]
    for flags, line in ((["--table", "table5"], "adversaries --table must be table4 or memory, got 'table5'"),
                        (["--sizes.num-envs", "0"], "--sizes.num-envs 0: give a size above 0")):
        done = subprocess.run([*cli, *flags], capture_output=True, text=True)
        assert done.returncode != 0 and done.stderr.strip().splitlines()[-1].endswith(line), done.stderr
