"""Every Table V row, Table IV / Fig. 2's force-only adversaries and the Fig. 2 plot, at smoke size,
through warpadv/experiments.py (what scripts/paper.py runs), sharing one Stage I victim."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from warpadv.campaign import chunks, curves, evaluation, experiments, ledger
from warpadv.errors import UserError
from warpadv.policies.checkpoint import load_checkpoint
from warpadv.simulation.terrain import TERRAIN_TYPES

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ("--device", "cpu", "--num-envs", "2", "--iterations", "1", "--ppo.num-steps-per-env", "4",
         "--ppo.num-learning-epochs", "1", "--ppo.num-mini-batches", "1")


def _summary(log_dir: Path) -> dict:
    return json.loads((log_dir / "summary.json").read_text())


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("paper")
    experiments.run("table5", "baseline", root=root, flags=SMOKE)
    return root


@pytest.fixture(scope="module")
def table5(root: Path) -> dict[str, list[dict]]:
    return {name: experiments.run("table5", name, root=root, flags=SMOKE)
            for name in experiments.TABLES["table5"] if name != "baseline"}


@pytest.fixture(scope="module")
def table4(root: Path) -> dict[str, list[dict]]:
    return {name: experiments.run("table4", name, root=root, flags=(*SMOKE, "--iterations", "2"))
            for name in experiments.TABLES["table4"]}


def _moments(checkpoint: str | Path) -> int:
    """How many parameters' Adam moments a checkpoint holds."""
    import torch

    return len(torch.load(checkpoint, map_location="cpu", weights_only=False)["optimizer_state_dict"]["state"])


def test_baseline_is_stage1(root: Path) -> None:
    summary = _summary(experiments.stage1_dir(root))
    assert summary["task"] == "locomotion" and Path(summary["checkpoint"]).is_file()
    assert _moments(summary["checkpoint"]) > 0  # a finished Stage I keeps its Adam moments: Stage III goes on with them


# row: (adversary input, RND input or None, finetune termination mode)
TABLE5 = {"shi": (235, None, "hard"), "no_privileged": (235, 48, "stochastic"), "no_rnd": (259, None, "stochastic"),
          "no_stochastic": (259, 72, "hard"), "ours": (259, 72, "stochastic")}


@pytest.mark.parametrize("name", list(TABLE5))
def test_table5_row(root: Path, table5: dict, name: str) -> None:
    adv_dim, rnd_dim, mode = TABLE5[name]
    row = experiments.TABLES["table5"][name]
    adversary = _summary(experiments.adversary_dir(root, row.adversary))
    finetune = table5[name][-1]
    assert adversary["obs_dims"]["adversary"] == adv_dim and adversary["rnd_state_dim"] == rnd_dim
    assert finetune["task"] == "finetune" and finetune["termination_mode"] == mode
    task = json.loads((Path(finetune["checkpoint"]).parent / "task.json").read_text())
    assert task["adversary"] == adversary["checkpoint"]
    assert task["victim"] == _summary(experiments.stage1_dir(root))["checkpoint"]  # one Stage I victim for every row
    attack = json.loads((Path(adversary["checkpoint"]).parent / "task.json").read_text())
    assert attack["victim"] == task["victim"]
    if name == "shi":
        assert task["naive"] and not task["privileged"] and not attack["rnd"]


def test_rows_that_share_an_adversary_train_it_once(root: Path, table5: dict) -> None:
    assert sorted(p.name for p in (root / "adversary").iterdir()) == ["full", "no_privileged", "no_rnd", "shi"]
    assert sorted(len(table5[n]) for n in ("ours", "no_stochastic")) == [1, 2]  # the second reuses it


def test_a_finetune_against_another_layout_fails_in_one_line(root: Path, table5: dict) -> None:
    shi = _summary(experiments.adversary_dir(root, "shi"))["checkpoint"]
    with pytest.raises(UserError, match="235 observations.*needs 259"):  # before any env is built
        experiments.run("table5", "ours", "finetune", root, (*SMOKE, "--adversary", shi))


# row: (adversary input, RND input or None)
TABLE4 = {"full": (259, 72), "no_air_time": (255, 68), "no_thigh_shank_contact": (251, 64),
          "no_contact_forces": (247, 60), "no_privileged": (235, 48), "no_rnd": (259, None)}


@pytest.mark.parametrize("name", list(TABLE4))
def test_table4_row_is_a_force_only_adversary(table4: dict, name: str) -> None:
    [summary] = table4[name]
    assert summary["task"] == "attack" and summary["action_dim"] == 3 and summary["iterations"] == 2
    assert (summary["obs_dims"]["adversary"], summary["rnd_state_dim"]) == TABLE4[name]


def test_fig2_plots_the_logged_metric_of_each_run(root: Path, table4: dict, table5: dict, tmp_path: Path) -> None:
    dirs, labels = curves.fig2_dirs(root)
    assert len(dirs) == len(experiments.FIG2_ROWS) and labels[0] == "Ours w/ total Privileged Info."
    assert curves.plot_fig2.__defaults__[0] == "/termination/count_per_step"  # Table IV's form
    steps, values = curves.read_curve(dirs[0], "/termination/count_per_step")  # from curves.csv
    assert steps == [0, 1] and len(values) == 2
    assert curves.read_curve(dirs[0], "Loss/learning_rate")[0] == [0, 1]  # no curves.csv column: the events
    assert curves.read_curve(dirs[0], "/termination/count_per_step", 1)[0] == [0]  # a pass's first iterations
    assert curves.read_curve(dirs[0], "Loss/learning_rate", 1)[0] == [0]
    finetune = experiments.finetune_dir(root, "ours")  # its iterations go on from the victim's
    first = ledger.read_progress(finetune)["first"]
    assert first > 0 and curves.read_curve(finetune, "Loss/learning_rate", 1)[0] == [first]
    with pytest.raises(UserError, match="no logged scalar /no/such"):
        curves.read_curve(dirs[0], "/no/such")
    out = tmp_path / "fig2.png"
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper.py"), "fig2", "--root", str(root),
                             "--out", str(out)], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper.py"), "fig2", "--root", str(root), "--smooth",
                          "0", "--out", str(tmp_path / "bad.png")], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode != 0 and bad.stderr.strip().splitlines() == [
        "error: fig2 --smooth 0: pass a window of 1 (raw values) or more iterations"]
    assert not (tmp_path / "bad.png").exists()
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper.py"), "fig2", "--root", str(root), "--pass",
                          "7", "--out", str(tmp_path / "bad.png")], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode != 0 and len(bad.stderr.strip().splitlines()) == 1 and "--pass 7 is no pass" in bad.stderr
    assert not (tmp_path / "bad.png").exists()


def test_fig2s_trend_is_each_values_trailing_mean() -> None:
    values = np.random.default_rng(0).normal(size=50)
    reference = [values[max(0, i - 9):i + 1].mean() for i in range(50)]
    np.testing.assert_allclose(ledger.trailing_mean(list(values), 10), reference, rtol=0, atol=1e-12)
    assert ledger.trailing_mean([1.0, 3.0, 8.0], 1) == [1.0, 3.0, 8.0]


def test_a_paper_row_records_its_plateau_and_runs_its_length(root: Path, tmp_path: Path) -> None:
    """With a tolerance nothing exceeds, the first pair of one-chunk windows is a plateau: the row notes where
    (summary, ledger) and trains all its iterations, so every row of a table runs the same length."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    [summary] = experiments.run("table4", "full", "attack", tmp_path, (
        *SMOKE, "--victim", _summary(experiments.stage1_dir(root))["checkpoint"], "--iterations", "8",
        "--ppo.save-interval", "2", "--plateau-window", "2", "--plateau-tolerance", "1e9", "--plateau-min-iterations", "0"))
    assert summary["iterations"] == 8 and summary["stop_reason"] is None and summary["plateau_iteration"] == 4
    log_dir = experiments.adversary_dir(tmp_path, "force_full")
    acc = EventAccumulator(str(log_dir))
    acc.Reload()
    assert len(acc.Scalars("/termination/plateau_change")) == 2  # after the 2nd and 3rd chunks; the 4th ends the run
    assert [f.name for f in log_dir.glob("model_*.pt")] == ["model_7.pt"]  # the newest only: what a resume needs
    [chunk] = json.loads((log_dir / "progress.json").read_text())["chunks"]
    assert chunk["plateau_iteration"] == 4 and chunk["iterations"] == 8 and chunk["device_name"] == "cpu"


def test_a_root_records_its_reward_set_and_every_stage_inherits_it(root: Path, table5: dict, tmp_path: Path) -> None:
    assert json.loads((root / "campaign.json").read_text()) == {"reward_weights": "paper"}  # Table II by default
    for log_dir in (experiments.stage1_dir(root), experiments.adversary_dir(root, "full"),
                    experiments.finetune_dir(root, "ours")):
        assert json.loads((log_dir / "task.json").read_text())["reward_weights"] == "paper", log_dir
    with pytest.raises(UserError, match="trains every stage with --reward-weights paper, not tuned"):
        experiments.run("table5", "ours", root=root, flags=SMOKE, rewards="tuned")
    with pytest.raises(UserError, match="as paper.py's own option"):
        experiments.run("table5", "ours", root=root, flags=(*SMOKE, "--reward-weights", "paper"))
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper.py"), "table5", "baseline", "--root",
                             str(tmp_path), "--reward-weights", "nope"], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 2 and "--reward-weights must be one of" in result.stderr.strip().splitlines()[-1]
    args = experiments.stage_args("table5", "ours", "attack", tmp_path, ("--seed", "3"), rewards="tuned")
    assert args[args.index("--reward-weights") + 1] == "tuned" and "--no-plateau-stop" in args
    assert args[args.index("--log-dir") + 1] == str(tmp_path / "adversary" / "full" / "seed3")


def test_a_stage_cut_by_the_time_limit_resumes_for_the_rest(root: Path, tmp_path: Path) -> None:
    """Two calls with --time-limit-min 0 (one chunk each) together run the stage's 5 iterations once, and
    the second resumes where the first stopped; a third call finds it finished."""
    flags = (*SMOKE, "--victim", _summary(experiments.stage1_dir(root))["checkpoint"], "--iterations", "5",
             "--ppo.save-interval", "3", "--time-limit-min", "0")
    [first] = experiments.run("table4", "full", "attack", tmp_path, flags)
    log_dir = experiments.adversary_dir(tmp_path, "force_full")
    assert first["iterations"] == 4 and first["stop_reason"].startswith("--time-limit-min")  # iterations 0-3
    assert not ledger.finished(log_dir)
    [second] = experiments.run("table4", "full", "attack", tmp_path, flags)
    assert second["start_iteration"] == 4 and second["iterations"] == 1 and Path(second["checkpoint"]).name == "model_4.pt"
    progress = json.loads((log_dir / "progress.json").read_text())
    assert (progress["target"], progress["done"], progress["finished"]) == (5, 5, True)
    assert experiments.run("table4", "full", "attack", tmp_path, flags)[0] == second


class Killed(Exception):
    """A call's process killed by its timeout: after training wrote its checkpoints, before anything else."""


def test_a_killed_call_is_counted_by_its_checkpoints(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A kill leaves progress.json as its call wrote it before training, its chunk's start (chunks.PENDING), every
    periodic checkpoint and no summary or curves.csv. `paper.py tidy` (what gpu_session.sh runs before it packs)
    exports the curves, keeps the newest checkpoint and records the chunk by it; the next call resumes from it for
    exactly the iterations left (recording a killed chunk tidy did not see), and a changed --time-limit-min keeps
    the stage."""
    import warpadv.learning.train

    flags = (*SMOKE, "--iterations", "8", "--ppo.save-interval", "2")
    log_dir = experiments.stage1_dir(tmp_path)
    real = warpadv.learning.train.train

    def killed(task):
        real(task)
        (log_dir / "summary.json").unlink()
        raise Killed

    monkeypatch.setattr(warpadv.learning.train, "train", killed)
    with pytest.raises(Killed):
        experiments.run("table5", "baseline", root=tmp_path, flags=(*flags, "--time-limit-min", "0.0001"))
    assert sorted(int(f.stem[6:]) for f in log_dir.glob("model_*.pt")) == [0, 2]  # iterations 0-2
    assert not (log_dir / "curves.csv").exists()
    (log_dir / "model_2.pt.partial").write_bytes(b"cut off")  # a slimming killed mid-write: never packed
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper.py"), "tidy", "--root", str(tmp_path)],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0 and str(log_dir) in result.stdout, result.stderr[-2000:]
    assert [f.name for f in log_dir.glob("model_*.pt*")] == ["model_2.pt"]
    killed = json.loads((log_dir / "progress.json").read_text())  # tidy recorded the killed chunk from its start
    assert killed["done"] == 3 and [c["iterations"] for c in killed["chunks"]] == [3]
    assert killed["chunks"][0]["stop_reason"].startswith("killed") and killed["chunks"][0]["wall_time_s"] > 0
    assert not (log_dir / chunks.PENDING).exists()
    assert ledger.read_curves(log_dir, "count_per_step")[0] == [0, 1, 2]
    os.utime(log_dir / "curves.csv", ns=(1, 1))
    chunks.tidy(tmp_path)  # nothing new: the curves stay as they were (a device call packs what changed)
    assert (log_dir / "curves.csv").stat().st_mtime_ns == 1
    with pytest.raises(Killed):  # killed again: iterations 3-4, counted from the newest checkpoint
        experiments.run("table5", "baseline", root=tmp_path, flags=(*flags, "--time-limit-min", "0.0001"))
    monkeypatch.setattr(warpadv.learning.train, "train", real)
    [third] = experiments.run("table5", "baseline", root=tmp_path, flags=(*flags, "--time-limit-min", "60"))
    assert (third["start_iteration"], third["iterations"]) == (5, 3) and Path(third["checkpoint"]).name == "model_7.pt"
    progress = json.loads((log_dir / "progress.json").read_text())
    assert (progress["first"], progress["done"], progress["finished"]) == (0, 8, True)
    # the killed calls' chunks recorded from their checkpoints: by tidy, and by the next call that found one
    assert [(c["start_iteration"], c["iterations"]) for c in progress["chunks"]] == [(0, 3), (3, 2), (5, 3)]
    assert [c["setup_s"] is None for c in progress["chunks"]] == [True, True, False]
    assert all(time.strptime(c["started_utc"], "%Y-%m-%dT%H:%M:%SZ") for c in progress["chunks"])  # in time
    assert ledger.read_curves(log_dir, "count_per_step")[0] == list(range(8))  # every chunk's curve, merged


def test_table4_at_a_pass_length_counts_each_run_that_trained_that_far_over_its_iterations_before_it(
        root: Path, table4: dict, tmp_path: Path) -> None:
    """`paper.py results --pass P`: a run that a later pass extends keeps its value at the earlier pass's length."""
    copy = shutil.copytree(root, tmp_path / "paper")
    shutil.copytree(experiments.adversary_dir(copy, "force_full", 1), experiments.adversary_dir(copy, "force_full", 2))
    for seed, counts in ((1, (4.0, 8.0)), (2, (2.0, 6.0))):
        path = experiments.adversary_dir(copy, "force_full", seed) / "curves.csv"
        rows = list(csv.DictReader(path.open()))
        assert [int(r["iteration"]) for r in rows] == [0, 1]
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows({**r, "count_per_step": c} for r, c in zip(rows, counts))
    assert "| 5.000 ± 1.414 (2 seeds) | 2 | 2 | 0 |" in curves.table4(copy).splitlines()[2]
    at_one = curves.table4(copy, length=1).splitlines()
    assert at_one[0].endswith("| short of 1 |") and at_one[2].endswith("| 3.000 ± 1.414 (2 seeds) | 2 | 1 | 0 |")
    assert curves.table4(copy, length=3).splitlines()[2] == "| Ours w/ total Privileged Info. | – | – | – | 2 |"
    # a run a later pass is extending counts at the earlier pass's length, and apart without one
    progress = experiments.adversary_dir(copy, "force_full", 2) / "progress.json"
    progress.write_text(json.dumps({**json.loads(progress.read_text()), "finished": False}))
    assert curves.table4(copy, length=1).splitlines()[2].endswith("| 3.000 ± 1.414 (2 seeds) | 2 | 1 | 0 |")
    assert curves.table4(copy).splitlines()[2].endswith("| 6.000 (1 seed) | 2 | 2 | 1 |")


def test_a_resumed_chunks_first_iterations_stay_out_of_the_statistics_and_curves(tmp_path: Path) -> None:
    """A resumed chunk starts every env afresh (no robot falls at first, then many together): its first
    RESUME_WARMUP iterations stay out of the ledger's tail means and Fig. 2's curves; the run's first chunk stays."""
    warmup = ledger.RESUME_WARMUP
    (tmp_path / "progress.json").write_text(json.dumps({"first": 0, "done": 40, "finished": True, "chunks": [
        {"start_iteration": 0}, {"start_iteration": 20}]}))
    values = {i: 5.0 if i < 3 else 0.0 if i == 20 else 50.0 if i == 24 else 1.0 for i in range(40)}
    rows = "".join(f"{i},{v}\n" for i, v in values.items())
    (tmp_path / "curves.csv").write_text("iteration,count_per_step\n" + rows)
    settled = [i for i in range(40) if not 20 <= i < 20 + warmup]
    assert ledger.settled_curves(tmp_path, "count_per_step") == (settled, [values[i] for i in settled])
    assert curves.read_curve(tmp_path, curves.FIG2_METRIC)[0] == settled
    assert ledger.tail_mean(tmp_path, "count_per_step") == pytest.approx((3 * 5.0 + 27 * 1.0) / 30)
    assert ledger.tail_mean(tmp_path, "count_per_step", length=15) == pytest.approx((3 * 5.0 + 12 * 1.0) / 15)
    # a finetune's first chunk starts after its victim's iterations (first 2000): only its resumed chunk settles
    (tmp_path / "progress.json").write_text(json.dumps({"first": 10, "chunks": [{"start_iteration": 10},
                                                                               {"start_iteration": 30}]}))
    assert ledger.settled_curves(tmp_path, "count_per_step")[0] == [i for i in range(40) if not 30 <= i < 30 + warmup]
    # at a length: the settled iterations before first + length (25 here)
    early = [values[i] for i in range(25)]
    assert ledger.tail_mean(tmp_path, "count_per_step", length=15) == pytest.approx(sum(early) / len(early))
    (tmp_path / "progress.json").unlink()  # a folder of no chunk records: its curve as logged
    assert ledger.settled_curves(tmp_path, "count_per_step")[0] == list(range(40))


def test_a_finetune_in_chunks_runs_its_length_after_the_victims_iterations(root: Path, table5: dict,
                                                                            tmp_path: Path) -> None:
    """Stage III goes on with the victim's iterations: two time-limited calls train exactly --iterations."""
    victim = _summary(experiments.stage1_dir(root))["checkpoint"]
    adversary = _summary(experiments.adversary_dir(root, "full"))["checkpoint"]
    flags = (*SMOKE, "--victim", victim, "--adversary", adversary, "--iterations", "5", "--ppo.save-interval", "3",
             "--time-limit-min", "0")
    with pytest.raises(UserError, match="ramps p_max over its --iterations \\(5\\): drop --p-max-iterations"):
        experiments.run("table5", "ours", "finetune", tmp_path, (*flags, "--p-max-iterations", "3"))
    [first] = experiments.run("table5", "ours", "finetune", tmp_path, flags)
    [second] = experiments.run("table5", "ours", "finetune", tmp_path, flags)
    start = int(Path(victim).stem[6:]) + 1
    assert first["start_iteration"] == start and second["start_iteration"] == start + first["iterations"]
    assert first["iterations"] + second["iterations"] == 5
    progress = json.loads((experiments.finetune_dir(tmp_path, "ours") / "progress.json").read_text())
    assert (progress["first"], progress["done"], progress["finished"]) == (start, 5, True)
    # pass 2 extends it: p_max climbs over the 8 iterations from here on, as an 8-iteration run's would
    ramp = [load_checkpoint(second["checkpoint"], "")["infos"]["env_state"]["p_max_steps"]]
    for _ in range(3):  # time-limited chunks, to its end
        [longer] = experiments.run("table5", "ours", "finetune", tmp_path, (*flags, "--iterations", "8"))
        ramp.append(load_checkpoint(longer["checkpoint"], "")["infos"]["env_state"]["p_max_steps"])
        if ledger.read_progress(experiments.finetune_dir(tmp_path, "ours"))["finished"]:
            break
    assert ramp[0] == 5 * 4 and set(ramp[1:]) == {8 * 4} and longer["p_max_end"] == pytest.approx(0.4)


@pytest.mark.parametrize("attack_min, finetune_limit", [(3.0, 1.5), (4.2, None), (4.8, None)])
def test_a_rows_time_limit_bounds_its_stages_together(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      attack_min: float, finetune_limit: float | None) -> None:
    """An adversary that finishes inside the row's --time-limit-min leaves its finetune the rest less the finetune's
    setup (so a device call's timeout never kills the finetune before its chunk is recorded), and none worth a start:
    the next call."""
    clock, trained = [100.0], []

    def train_stage(args: list[str]) -> dict:
        trained.append(args)
        if args[1] == "attack":  # finished in attack_min minutes
            clock[0] += 60 * attack_min
            log_dir = Path(args[args.index("--log-dir") + 1])
            log_dir.mkdir(parents=True)
            (log_dir / "progress.json").write_text(json.dumps({"finished": True}))
            (log_dir / "summary.json").write_text(json.dumps({"checkpoint": str(log_dir / "model_9.pt")}))
        return {"task": args[1]}

    monkeypatch.setattr(experiments.time, "monotonic", lambda: clock[0])
    monkeypatch.setattr(chunks, "train_stage", train_stage)
    monkeypatch.setattr(chunks, "would_train", lambda args: False)
    experiments.run("table5", "ours", root=tmp_path, flags=("--victim", "v.pt", "--time_limit_min=5", "--seed", "1"))
    assert [experiments._time_limit(a) for a in trained] == [5, *([finetune_limit] if finetune_limit else [])]
    assert all(a.count("--seed") == 1 and a[a.index("--seed") + 1] == "1" for a in trained)  # the others as given


def test_a_rows_time_limit_is_the_last_one_given_as_tyro_reads_it() -> None:
    flags = ["--seed", "1", "--time-limit-min", "9", "--time_limit_min=5"]
    assert experiments._time_limit(flags) == 5 and experiments._time_limit(["--seed", "1"]) is None
    assert experiments._with_time_limit(flags, 2) == ["--seed", "1", "--time-limit-min", "2.000"]
    for bad in (["--time-limit-min"], ["--time-limit-min=soon"]):
        with pytest.raises(UserError, match="--time-limit-min needs a number of minutes"):
            experiments._time_limit(bad)


def test_a_used_folder_refuses_other_flags_and_extends_to_more_iterations(root: Path, tmp_path: Path) -> None:
    flags = (*SMOKE, "--victim", _summary(experiments.stage1_dir(root))["checkpoint"], "--iterations", "2")
    [first] = experiments.run("table4", "full", "attack", tmp_path, flags)
    log_dir = experiments.adversary_dir(tmp_path, "force_full")
    assert _moments(first["checkpoint"]) == 0  # finished: its Adam moments dropped
    assert not chunks.drop_optimizer_moments(Path(first["checkpoint"]))  # once
    with pytest.raises(UserError, match="holds a run of other flags \\(the run's alone: none; this call's alone: "
                                        "--lambda-term 5\\): repeat them"):
        experiments.run("table4", "full", "attack", tmp_path, (*flags, "--lambda-term", "5"))
    assert [f.name for f in log_dir.glob("model_*.pt")] == [Path(first["checkpoint"]).name]  # nothing lost
    # pass 2, on a GPU that captures the update: a speed flag, or a time limit, is no other experiment (either
    # spelling), nor are the same flags in another order
    call = ("--iterations", "4", "--ppo.tf32", "--ppo.no_cuda_graph", "--time_limit_min=60")
    [longer] = experiments.run("table4", "full", "attack", tmp_path, (*flags[2:], "--device=cpu", *call))
    assert (longer["start_iteration"], longer["iterations"]) == (2, 2)
    progress = json.loads((log_dir / "progress.json").read_text())
    assert (progress["target"], progress["done"], progress["finished"]) == (4, 4, True)
    assert [c.get("fresh_optimizer_moments") for c in progress["chunks"]] == [None, True]  # pass 2 said so
    assert _moments(longer["checkpoint"]) == 0


def test_an_adversary_keeps_its_adam_moments_until_it_finishes(root: Path, tmp_path: Path) -> None:
    """A run in progress keeps its moments, so that its resume is exact; finished, it drops them (most of its
    size: every device call carries the tree)."""
    flags = (*SMOKE, "--victim", _summary(experiments.stage1_dir(root))["checkpoint"], "--iterations", "4",
             "--ppo.save-interval", "2", "--time-limit-min", "0")
    [cut] = experiments.run("table5", "no_rnd", "attack", tmp_path, flags)
    assert cut["stop_reason"].startswith("--time-limit-min") and _moments(cut["checkpoint"]) > 0
    in_progress = Path(cut["checkpoint"]).stat().st_size
    [done] = experiments.run("table5", "no_rnd", "attack", tmp_path, flags)
    assert done["stop_reason"] is None and _moments(done["checkpoint"]) == 0
    assert Path(done["checkpoint"]).stat().st_size < 0.5 * in_progress


def test_a_row_needs_a_finished_victim_and_adversary(tmp_path: Path) -> None:
    """A stage cut short (here by the time limit) is not a row's victim or adversary unless passed as a flag."""
    for log_dir in (experiments.stage1_dir(tmp_path), experiments.adversary_dir(tmp_path, "full")):
        log_dir.mkdir(parents=True)
        (log_dir / "progress.json").write_text(json.dumps({"args": [], "target": 8, "done": 4, "finished": False}))
    with pytest.raises(UserError, match=r"Stage I under .* not finished: run `python scripts/paper.py table5 baseline"):
        experiments.stage_args("table5", "ours", "attack", tmp_path, ())
    args = experiments.stage_args("table5", "ours", "attack", tmp_path, ("--victim", "v.pt"))
    assert "--victim" in args
    with pytest.raises(UserError, match="adversary 'full', which is not finished.*or pass --adversary"):
        experiments.stage_args("table5", "ours", "finetune", tmp_path, ("--victim", "v.pt"))
    args = experiments.stage_args("table5", "ours", "finetune", tmp_path, ("--victim", "v.pt", "--adversary", "a.pt"))
    assert args.count("--adversary") == 1


def test_seeds_train_apart_and_the_tables_give_mean_and_std(root: Path, table4: dict) -> None:
    """A second seed of Table IV's first row trains in its own folder against the same victim; `results` gives
    mean ± std over both, and `status` lists every run and writes the ledger."""
    [second] = experiments.run("table4", "full", root=root, flags=(*SMOKE, "--iterations", "2", "--seed", "2"))
    assert Path(second["checkpoint"]).parent == experiments.adversary_dir(root, "force_full", 2)
    task = json.loads((Path(second["checkpoint"]).parent / "task.json").read_text())
    assert task["seed"] == 2 and task["victim"] == _summary(experiments.stage1_dir(root))["checkpoint"]
    values = [ledger.read_curves(experiments.adversary_dir(root, "force_full", s), "count_per_step")[1]
              for s in (1, 2)]
    row = curves.table4(root).splitlines()[2]
    assert row.startswith("| Ours w/ total Privileged Info. |") and "(2 seeds) | 2 | 2 | 0 |" in row
    assert f"{(sum(values[0]) / 2 + sum(values[1]) / 2) / 2:.3f} ±" in row
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper.py"), "status", "--root", str(root)],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    entries = json.loads((root / "ledger.json").read_text())
    runs = {(e["run"], e["seed"]) for e in entries}
    assert {("stage1", 1), ("adversary/force_full", 1), ("adversary/force_full", 2), ("finetune/ours", 1)} <= runs
    assert "| adversary/force_full | 2 | paper | 2 / 2 | cpu |" in result.stdout  # the set each run inherited
    assert all(e["checkpoint"] and e["env_steps_per_s"] > 0 and e["chunks"] for e in entries)


def test_stage1_is_judged_as_the_victim_and_a_rejected_one_stops_the_later_rows(root: Path, tmp_path: Path) -> None:
    """`paper.py victim` holds the root's Stage I to issue 19's bar (clean fall rate ≤ 0.10, v_xy ≤ 0.20 m/s, both
    inclusive) by a full-size report of its own checkpoint, records the verdict beside the reward set, shows it in
    the ledger, and a rejected Stage I stops the rows that would attack it, unless --victim names another."""
    import shutil

    shutil.copytree(root / "stage1", tmp_path / "stage1")
    report = tmp_path / "results.json"
    checkpoint = _summary(experiments.stage1_dir(tmp_path))["checkpoint"]

    def judged(fall_rate: float, lin_vel_error: float, evaluated: str = checkpoint, tiny: bool = False) -> dict:
        report.write_text(json.dumps({"budget": {"num_envs": 48}, "tiny": tiny, "device": "cpu",
                                      "policies": {"other": "other.pt", "walker": evaluated}, "results": {
            "other": {}, "walker": {"attack_clean": {"fall_rate": fall_rate, "episodes": 48},
                                    "tracking": {"lin_vel_error_mean": lin_vel_error}}}}))
        return experiments.judge_victim(tmp_path, report)

    with pytest.raises(UserError, match="has no campaign.json with its reward set"):
        judged(0.0, 0.0)
    shutil.copy(root / "campaign.json", tmp_path)
    verdict = judged(0.10, 0.20)
    assert verdict["accepted"] and verdict["checkpoint"] == checkpoint and verdict["policy"] == "walker"
    assert json.loads((tmp_path / "campaign.json").read_text())["reward_weights"] == "paper"  # kept beside it
    [stage1] = [e for e in ledger.ledger(tmp_path) if e["run"] == "stage1"]
    assert stage1["victim"] == verdict
    line = f"victim: {checkpoint} is the campaign's victim: clean fall rate 0.100 over 48 episodes"
    assert line in ledger.status_table([stage1]) and "stale" not in ledger.status_table([stage1])
    assert "stale: Stage I is now stage1/seed1/model_9.pt" in ledger.status_table(
        [{**stage1, "checkpoint": "stage1/seed1/model_9.pt"}])
    args = experiments.stage_args("table5", "ours", "attack", tmp_path, SMOKE)
    assert args[args.index("--victim") + 1] == checkpoint
    assert not judged(0.05, 0.25)["accepted"] and not judged(0.11, 0.1)["accepted"]
    with pytest.raises(UserError, match="is not the campaign's victim: clean fall rate 0.110.*the tuned reward set"):
        experiments.stage_args("table5", "ours", "attack", tmp_path, SMOKE)
    args = experiments.stage_args("table5", "ours", "attack", tmp_path, (*SMOKE, "--victim", "other.pt"))
    assert args[args.index("--victim") + 1] == "other.pt"
    for other_file, tiny in (("model_0.pt", False), (checkpoint, True)):  # another checkpoint's report, a smoke one
        with pytest.raises(UserError, match="run `python scripts/evaluate.py report --policies stage1"):
            judged(0.0, 0.0, other_file, tiny)
    assert not json.loads((tmp_path / "campaign.json").read_text())["victim"]["accepted"]  # the last verdict stands
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper.py"), "victim", "--root", str(tmp_path),
                             "--report", str(tmp_path / "none.json")], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode != 0 and result.stderr.strip().splitlines()[-1].endswith(
        "none.json is no file: give the results.json that `evaluate.py report` wrote"), result.stderr[-2000:]


def test_runs_that_trained_at_once_give_their_aggregate_rate() -> None:
    """Two adversaries side by side on one GPU from 14:00:00 and 14:00:10 (100 s each), a later chunk, and one on
    another GPU at the same time: one group, its env steps over the 110 s from the first start to the last end."""
    def chunk(start: str, wall: float, rate: int, gpu: str = "H100") -> dict:
        return {"started_utc": f"2026-12-17T{start}Z", "wall_time_s": wall, "env_steps_per_s": rate, "device_name": gpu}
    def entry(run: str, *chunks: dict) -> dict:  # a ledger entry, as status_table reads it
        return {"run": run, "seed": 1, "chunks": list(chunks), "done": 1, "target": 1, "finished": True,
                "reward_weights": "paper", "devices": [], "dates": [], "checkpoint": None,
                **dict.fromkeys(("count_per_step", "episode_metric", "terrain_level", "lin_vel_error",
                                 "env_steps_per_s"))}
    entries = [entry("adversary/full", chunk("14:00:00", 100, 150_000), chunk("15:00:00", 50, 1)),
               entry("adversary/shi", chunk("14:00:10", 100, 140_000)),
               entry("stage1", chunk("14:00:05", 30, 9, gpu="H200"), {"wall_time_s": 5})]
    [group] = ledger.side_by_side(entries)
    assert group["runs"] == ["adversary/full/seed1", "adversary/shi/seed1"]
    assert group["aggregate_env_steps_per_s"] == round((150_000 * 100 + 140_000 * 100) / 110)
    assert ("side by side from 2026-12-17T14:00:00Z on H100: 2 runs, 263,636 env-steps/s together "
            "(adversary/full/seed1, adversary/shi/seed1: 150,000, 140,000)") in ledger.status_table(entries)


def test_table5_policies_are_the_baseline_and_each_rows_finetune_in_the_papers_order(root: Path, table5: dict,
                                                                                     tmp_path: Path) -> None:
    """What `gpu_session.sh eval` with EVAL_SET=table5 evaluates: the six policies, then Ours' adversary."""
    found = evaluation.table5_policies(root)
    assert [p["row"] for p in found] == [*experiments.TABLES["table5"], "adversary"]
    assert all(p["finished"] and p["checkpoint"].is_file() for p in found)
    assert found[0]["checkpoint"].parent == experiments.stage1_dir(root)
    assert found[-1]["checkpoint"].parent == experiments.adversary_dir(root, "full")
    assert found[-2]["checkpoint"] == Path(table5["ours"][-1]["checkpoint"])
    assert evaluation.table5_policies(tmp_path) == []  # nothing trained: nothing to evaluate


def test_table5_evaluation_takes_the_finished_policies_and_says_what_it_left_out(root: Path, table5: dict,
                                                                               tmp_path: Path) -> None:
    """What `paper.py evaluate` reports: the finished policies in the paper's order against Ours' adversary, an
    unfinished finetune only with --unfinished, and without Ours' adversary nothing, in one line that says why."""
    camp = tmp_path / "camp"
    shutil.copytree(root, camp)
    policies, adversary, left_out = evaluation.table5_evaluation(camp)
    assert list(policies) == list(experiments.TABLES["table5"]) and left_out == []
    assert adversary.parent == experiments.adversary_dir(camp, "full")
    shi = camp / Path(table5["shi"][-1]["checkpoint"]).parent.relative_to(root)
    progress = json.loads((shi / "progress.json").read_text())
    (shi / "progress.json").write_text(json.dumps({**progress, "finished": False}))
    policies, _, left_out = evaluation.table5_evaluation(camp)
    assert "shi" not in policies and left_out == [
        f"shi is not finished ({ledger.newest_checkpoint(shi).name}): pass --unfinished to evaluate it"]
    assert list(evaluation.table5_evaluation(camp, unfinished=True)[0]) == list(experiments.TABLES["table5"])
    policies, _, left_out = evaluation.table5_evaluation(camp, rows=("ours", "baseline"))
    assert list(policies) == ["baseline", "ours"] and left_out == []  # --rows: shi's line is not theirs
    progress = json.loads((adversary.parent / "progress.json").read_text())
    (adversary.parent / "progress.json").write_text(json.dumps({**progress, "finished": False}))
    assert evaluation.table5_evaluation(camp)[1] is None  # an adversary that trains on: no report would resume
    assert evaluation.table5_evaluation(camp)[2][0].startswith("Ours' adversary is not finished")
    assert evaluation.table5_evaluation(camp, unfinished=True)[1] == adversary
    (tmp_path / "none").mkdir()
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper.py"), "evaluate", "--root",
                             str(tmp_path / "none"), "--out", str(tmp_path / "report")], capture_output=True, text=True)
    assert result.returncode != 0 and result.stderr.strip().splitlines()[-1].endswith(
        "Ours' adversary is not trained under " f"{tmp_path / 'none'}: train it first (`paper.py table5 ours --root "
        f"{tmp_path / 'none'}`); "
        "nothing was evaluated")
    assert not (tmp_path / "report").exists()


def test_stage1_policies_are_each_roots_stage1_of_the_victim_seed(root: Path, tmp_path: Path) -> None:
    """What `gpu_session.sh eval` compares by default: one Stage I per root that has one, named by its root."""
    found = evaluation.stage1_policies([root, tmp_path])
    assert [p["row"] for p in found] == [f"{root.name}_stage1"]
    assert found[0]["checkpoint"].parent == experiments.stage1_dir(root) and found[0]["checkpoint"].is_file()
    assert evaluation.stage1_policies([root], seed=2) == []  # no Stage I of that seed


def test_still_to_run_lists_each_tables_unfinished_stages_once(root: Path, table5: dict, tmp_path: Path) -> None:
    """What `paper.py status` prints under the ledger: the campaign's plan left, read from its folders."""
    assert experiments.still_to_run(tmp_path)["table5"] == [
        "stage1/seed1", "adversary/shi/seed1", "finetune/shi/seed1", "adversary/no_privileged/seed1",
        "finetune/no_privileged/seed1", "adversary/no_rnd/seed1", "finetune/no_rnd/seed1", "adversary/full/seed1",
        "finetune/no_stochastic/seed1", "finetune/ours/seed1"]  # Ours' adversary, shared with no_stochastic, once
    assert "table5" not in experiments.still_to_run(root)  # every Table V stage of the fixture finished
    assert experiments.still_to_run(root, seed=2)["table5"][0] == "stage1/seed2"


def test_status_gives_each_runs_terrain_level_by_type(root: Path) -> None:
    [stage1] = [e for e in ledger.ledger(root) if e["run"] == "stage1"]
    by_type = stage1["terrain_level_by_type"]
    assert by_type and set(by_type) <= set(TERRAIN_TYPES) and all(0 <= v <= 9 for v in by_type.values())
    assert (f"terrain level by type at the end of stage1/seed1: {next(iter(by_type))} "
            in ledger.status_table(ledger.ledger(root)))
