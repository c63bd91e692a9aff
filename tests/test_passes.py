"""The campaign's passes (experiments.PASSES): each stage's length, the adversary extended in its folder, and each
pass's finetune afresh from the victim in a folder of its own, beside pass 1's, which stays as it was."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from warpadv.campaign import evaluation, experiments, ledger
from warpadv.errors import UserError

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ("--device", "cpu", "--num-envs", "2", "--ppo.num-steps-per-env", "4", "--ppo.num-learning-epochs", "1",
         "--ppo.num-mini-batches", "1")
"""test_experiments' smoke flags less --iterations: the pass gives each stage's."""


def _finished(log_dir: Path, iterations: int) -> None:
    """A stage folder as a finished run of `iterations` leaves it, less the checkpoint's bytes."""
    log_dir.mkdir(parents=True)
    (log_dir / "progress.json").write_text(json.dumps({"args": [], "target": iterations, "first": 0,
                                                       "done": iterations, "finished": True, "chunks": []}))
    (log_dir / "summary.json").write_text(json.dumps({"checkpoint": str(log_dir / f"model_{iterations - 1}.pt")}))


def _value(args: list[str], flag: str) -> str:
    """The value tyro reads for a flag: its last one."""
    return args[len(args) - 1 - args[::-1].index(flag) + 1]


def test_a_pass_gives_each_stage_its_length_and_each_finetune_its_folder(tmp_path: Path) -> None:
    _finished(experiments.stage1_dir(tmp_path), 2000)
    _finished(experiments.adversary_dir(tmp_path, "full"), 1500)
    attack = experiments.stage_args("table5", "ours", "attack", tmp_path, (), pass_=2)
    assert _value(attack, "--iterations") == "3000" and _value(attack, "--log-dir").endswith("adversary/full/seed1")
    with pytest.raises(UserError, match=r"--pass 2 sets each stage's length \(Stage II 3000, Stage III 4000\): drop "
                                        "--iterations, or drop --pass"):
        experiments.stage_args("table5", "ours", "attack", tmp_path, ("--iterations=8000",), pass_=2)
    pass1 = experiments.stage_args("table5", "ours", "finetune", tmp_path, (), pass_=1)
    assert _value(pass1, "--iterations") == "1500" and _value(pass1, "--log-dir").endswith("finetune/ours/seed1")
    assert _value(pass1, "--adversary").endswith("adversary/full/seed1/model_1499.pt")
    assert "--iterations" not in experiments.stage_args("table5", "ours", "finetune", tmp_path, ())  # no pass
    assert "--iterations" not in experiments.stage_args("table5", "baseline", "locomotion", tmp_path, (), pass_=2)
    with pytest.raises(UserError, match=r"needs the adversary 'full', which is not finished at 3000 iterations \(1500 "
                                        r"so far\) under .*: run `python scripts/paper.py table5 ours --pass 2 --stage "
                                        "attack --root .*` until it finishes, or pass --adversary"):
        experiments.stage_args("table5", "ours", "finetune", tmp_path, (), pass_=2)
    assert experiments.still_to_run(tmp_path, pass_=2)["table5"][6:] == [
        "adversary/full/seed1", "finetune/no_stochastic/pass2/seed1", "finetune/ours/pass2/seed1"]
    assert experiments.still_to_run(tmp_path, pass_=1)["table5"][6:] == [
        "finetune/no_stochastic/seed1", "finetune/ours/seed1"]  # the adversary is long enough for pass 1
    _finished(experiments.adversary_dir(tmp_path, "force_full"), 1500)
    assert experiments.still_to_run(tmp_path, pass_=2)["table4"][0] == "adversary/force_full/seed1"
    # a finetune in progress keeps its adversary, parked or not: the row restores a parked one before it trains
    _finished(experiments.adversary_dir(tmp_path, "full", seed=2), 3000)
    pass2 = experiments.finetune_dir(tmp_path, "ours", seed=2, pass_=2)
    faced = experiments.adversary_dir(tmp_path, "full", seed=2) / "model_2999.pt"
    pass2.mkdir(parents=True)
    (pass2 / "progress.json").write_text(json.dumps({"args": ["--adversary", str(faced)], "target": 4000, "first": 2000,
                                                     "done": 500, "finished": False, "chunks": []}))
    with pytest.raises(UserError, match=f"{pass2} trains against {faced}, which the tree no longer holds"):
        experiments.stage_args("table5", "ours", "finetune", tmp_path, ("--seed", "2"), pass_=2)
    (tmp_path / "parked.json").write_text(json.dumps({"adversary/full/seed2/model_2999.pt": {"blob": "0" * 40}}))
    assert _value(experiments.stage_args("table5", "ours", "finetune", tmp_path, ("--seed", "2"), pass_=2),
                  "--adversary") == str(faced)
    with pytest.raises(UserError, match="--pass 3 is no pass: choose one of 1, 2, or leave it out"):
        experiments.stage_args("table5", "ours", "attack", tmp_path, (), pass_=3)
    kept = experiments.needs("table5", "ours", tmp_path)  # park keeps every pass's finetune of a row it runs
    assert {experiments.finetune_dir(tmp_path, "ours", pass_=p) for p in (1, 2)} <= set(kept)
    assert experiments.keep_dirs(tmp_path, ["table5:ours:1@2"]) == [  # gpu_session.sh's ROWS, as they are
        experiments.stage1_dir(tmp_path), experiments.adversary_dir(tmp_path, "full"),
        experiments.finetune_dir(tmp_path, "ours", pass_=2)]
    with pytest.raises(UserError, match=r"--keep table5:ours:1@x is neither table:row\[:seed\]\[@pass\] nor a folder"):
        experiments.keep_dirs(tmp_path, ["table5:ours:1@x"])


def test_pass_2_extends_the_adversary_then_finetunes_afresh_beside_pass_1(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(experiments.PASSES, 1, experiments.Pass(attack=1, finetune=1))
    monkeypatch.setitem(experiments.PASSES, 2, experiments.Pass(attack=2, finetune=3))
    experiments.run("table5", "baseline", root=tmp_path, flags=(*SMOKE, "--iterations", "1"))
    [adversary1, _] = experiments.run("table5", "ours", root=tmp_path, flags=SMOKE, pass_=1)
    pass1 = experiments.finetune_dir(tmp_path, "ours")
    before = (pass1 / "progress.json").read_text()
    _, short, left_out = evaluation.table5_evaluation(tmp_path, pass_=2)
    assert short is None and left_out[0] == ("Ours' adversary has trained 1 of pass 2's 2 iterations: extend it first "
                                             f"(`paper.py table5 ours --pass 2 --stage attack --root {tmp_path}`)")
    [adversary2, finetune2] = experiments.run("table5", "ours", root=tmp_path, flags=SMOKE, pass_=2)
    assert (adversary2["start_iteration"], adversary2["iterations"]) == (1, 1)  # pass 1's adversary, extended
    pass2 = experiments.finetune_dir(tmp_path, "ours", pass_=2)
    args = ledger.read_progress(pass2)["args"]
    victim = int(Path(_value(args, "--victim")).stem[6:])
    assert (finetune2["start_iteration"], finetune2["iterations"]) == (victim + 1, 3)  # afresh from the victim
    assert _value(args, "--adversary") == adversary2["checkpoint"]
    assert Path(finetune2["checkpoint"]).parent == pass2 and ledger.finished(pass2)
    assert (pass1 / "progress.json").read_text() == before and ledger.newest_checkpoint(pass1).is_file()
    assert _value(ledger.read_progress(pass1)["args"], "--adversary") == adversary1["checkpoint"]  # pass 1's
    policies, adversary, _ = evaluation.table5_evaluation(tmp_path, pass_=2)
    assert policies["ours"].parent == pass2 and adversary == Path(adversary2["checkpoint"])
    assert evaluation.table5_evaluation(tmp_path)[0]["ours"].parent == pass1
    assert {e["run"] for e in ledger.ledger(tmp_path)} >= {"finetune/ours", "finetune/ours/pass2"}
    assert experiments.run("table5", "ours", root=tmp_path, flags=SMOKE, pass_=2)[0]["checkpoint"] == \
        finetune2["checkpoint"]  # finished: nothing trains again
    # pass 1 after pass 2: its finetune faced the adversary it recorded, which the extension pruned from the tree
    assert not Path(adversary1["checkpoint"]).exists()
    [again] = experiments.run("table5", "ours", root=tmp_path, flags=SMOKE, pass_=1)
    assert Path(again["checkpoint"]).parent == pass1 and (pass1 / "progress.json").read_text() == before
    with pytest.raises(UserError, match="the adversary 'full' has trained 2 iterations, pass 2's length: pass 1's "
                                        "finetunes faced it at 1. Train this one with --pass 2"):
        experiments.run("table5", "no_stochastic", root=tmp_path, flags=SMOKE, pass_=1)  # a fresh pass-1 finetune
    (pass1 / "progress.json").write_text(json.dumps({**json.loads(before), "finished": False}))
    with pytest.raises(UserError, match=f"{pass1} trains against .*model_0.pt, which the tree no longer holds"):
        experiments.run("table5", "ours", root=tmp_path, flags=SMOKE, pass_=1)  # cut short: no resume


@pytest.mark.parametrize("given, line", [("3", "--pass 3 is no pass: choose one of 1, 2"),
                                         ("two", "--pass must be a pass number (1, 2), got 'two'")])
def test_a_bad_pass_is_refused_in_one_line_before_anything_builds(tmp_path: Path, given: str, line: str) -> None:
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper.py"), "table5", "ours", "--root",
                             str(tmp_path / "camp"), "--pass", given], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0 and line in result.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "camp").exists()


@pytest.mark.parametrize("knobs, line", [
    ({"ROWS": "table4:full:1@x"}, "ROWS entry 'table4:full:1@x' is not table:row:seed[:root][@pass]"),
    ({"ROWS": "table4:full:1@2", "PAPER_FLAGS": "--ppo.tf32 --iterations=3000"},
     "ROWS entry 'table4:full:1@2' names a pass and PAPER_FLAGS an --iterations, which paper.py refuses beside a pass"),
    ({"ROWS": "memory:gru_full:1 table4:full:1@2", "PAPER_FLAGS": "--ppo.tf32"},
     "ROWS entry 'memory:gru_full:1' names no pass and PAPER_FLAGS no --iterations: write it memory:gru_full:1@1 or"),
    ({"EVAL_PASS": "two"}, "EVAL_PASS=two is no pass number")])
def test_gpu_session_refuses_a_pass_it_cannot_run_in_one_line(tmp_path: Path, knobs: dict, line: str) -> None:
    """A device call's rows name their pass (gpu_session.sh's ROWS, table:row:seed@pass), its Table V evaluation too
    (EVAL_PASS); a bad one stops the call before the kit or a compile is spent on it."""
    result = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_session.sh"), "paper"], capture_output=True,
                            text=True, timeout=60, cwd=tmp_path,
                            env={"PATH": "/usr/bin:/bin", "OUT": str(tmp_path), **knobs})
    [said] = result.stderr.strip().splitlines()
    assert result.returncode == 2 and said.startswith(f"gpu_session.sh: {line}") and not list(tmp_path.iterdir())
