"""Parked checkpoints (warpadv/campaign/parking.py): finished runs' files out of the tree a device call carries,
back from git history when a row needs them."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
import threading
import zipfile
from pathlib import Path

import pytest

from warpadv.campaign import chunks, evaluation, experiments, ledger, parking, shipping
from warpadv.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
RUNS = ("stage1/seed1", "adversary/full/seed1", "adversary/shi/seed1", "finetune/ours/seed1")


def _save(checkpoint: Path, data: bytes) -> None:
    """A checkpoint of distinct bytes, a zip as torch.save writes (the ledger takes no other for whole)."""
    with zipfile.ZipFile(checkpoint, "w") as f:
        f.writestr("data.pkl", data)


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True).stdout


@pytest.fixture
def campaign(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A committed campaign root of four finished runs (a checkpoint of distinct bytes each) and one in progress."""
    monkeypatch.chdir(tmp_path)
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "config", "user.email", "ci@warpadv")
    _git(tmp_path, "config", "user.name", "ci")
    root = Path("camp")
    for i, run in enumerate((*RUNS, "adversary/no_rnd/seed1")):
        (root / run).mkdir(parents=True)
        done = i < len(RUNS)
        (root / run / "progress.json").write_text(json.dumps({
            "args": ["--task", "attack"], "target": 4, "first": 0, "done": 4 if done else 2, "finished": done,
            "chunks": []}))
        _save(root / run / f"model_{3 if done else 1}.pt", bytes([i]) * (1000 + i))
    (root / "campaign.json").write_text(json.dumps({"reward_weights": "paper"}))
    _git(tmp_path, "add", "-A")
    _git(tmp_path, "commit", "-qm", "campaign")
    return root


def test_park_keeps_what_the_rows_train_on_and_unpark_brings_back_the_same_bytes(campaign: Path) -> None:
    before = {run: (campaign / run / "model_3.pt").read_bytes() for run in RUNS}
    parked = experiments.park(campaign, ["table5:shi:1"])
    # Shi's row trains on the victim and its own adversary; the run in progress is never parked
    assert parked == ["adversary/full/seed1/model_3.pt", "finetune/ours/seed1/model_3.pt"]
    assert not (campaign / "adversary/full/seed1/model_3.pt").exists()
    assert (campaign / "stage1/seed1/model_3.pt").is_file()
    assert (campaign / "adversary/no_rnd/seed1/model_1.pt").is_file()
    staged = _git(Path.cwd(), "status", "--porcelain").splitlines()
    assert sorted(staged) == ["A  camp/parked.json", "D  camp/adversary/full/seed1/model_3.pt",
                              "D  camp/finetune/ours/seed1/model_3.pt"]
    head = _git(Path.cwd(), "rev-parse", "HEAD").strip()
    assert parking.read_parked(campaign)["adversary/full/seed1/model_3.pt"]["commit"] == head
    _git(Path.cwd(), "commit", "-qm", "park")

    entries = {e["run"]: e for e in ledger.ledger(campaign)}
    assert entries["adversary/full"]["parked"] == head and entries["adversary/shi"]["parked"] is None
    assert entries["adversary/full"]["checkpoint"] == "adversary/full/seed1/model_3.pt"
    table = ledger.status_table(list(entries.values()))
    assert f"adversary/full/seed1/model_3.pt (parked: commit {head[:12]})" in table
    assert [(p["row"], p["parked"]) for p in evaluation.table5_policies(campaign)] == [
        ("baseline", None), ("ours", head), ("adversary", head)]  # gpu_session.sh's eval leaves the parked ones out

    assert parking.unpark(campaign, [campaign / "finetune"]) == ["finetune/ours/seed1/model_3.pt"]
    assert (campaign / "finetune/ours/seed1/model_3.pt").read_bytes() == before["finetune/ours/seed1"]
    assert list(parking.read_parked(campaign)) == ["adversary/full/seed1/model_3.pt"]
    assert parking.unpark(campaign) == ["adversary/full/seed1/model_3.pt"]
    assert not (campaign / parking.PARKED).exists()
    _git(Path.cwd(), "commit", "-qm", "unpark")
    assert _git(Path.cwd(), "diff", "--stat", "HEAD~2", "HEAD") == ""  # the tree is the one parked, to the byte


def test_park_refuses_a_checkpoint_not_committed_as_it_is(campaign: Path) -> None:
    _save(campaign / "finetune/ours/seed1/model_3.pt", b"trained on since")
    with pytest.raises(UserError, match="model_3.pt is not committed as it is: commit it first"):
        experiments.park(campaign, ["table5:shi:1"])
    # checked before any left: adversary/full, parked first otherwise, is still in the tree and nothing is staged
    assert _git(Path.cwd(), "status", "--porcelain").splitlines() == [" M camp/finetune/ours/seed1/model_3.pt"]
    assert not (campaign / parking.PARKED).exists()


def test_a_row_restores_its_parked_checkpoints_where_git_is_and_says_what_to_run_where_it_is_not(
        campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    experiments.park(campaign, ["adversary/shi"])
    _git(Path.cwd(), "commit", "-qm", "park")
    assert experiments.needs("table5", "ours", campaign) == [
        campaign / "stage1/seed1", campaign / "adversary/full/seed1", campaign / "finetune/ours/seed1",
        campaign / "finetune/ours/pass2/seed1"]  # every pass's finetune
    device = tmp_path_factory.mktemp("device")  # what a device call gets: the tree, without git's history
    shutil.copytree(campaign, device / "camp")
    with pytest.raises(UserError, match=r"parked \(in commit .*\) and this checkout's git history lacks them: run "
                                        r"`python scripts/paper.py unpark --root .*device.*/camp --keep"):
        parking.restore(device / "camp", experiments.needs("table5", "ours", device / "camp"))
    restored = parking.restore(campaign, experiments.needs("table5", "ours", campaign))
    assert restored == ["adversary/full/seed1/model_3.pt", "finetune/ours/seed1/model_3.pt", "stage1/seed1/model_3.pt"]
    assert parking.restore(campaign, experiments.needs("table5", "ours", campaign)) == []


def test_rows_started_side_by_side_restore_one_after_the_other(campaign: Path) -> None:
    """Two rows restoring at once shared git's index (index.lock) and parked.json: the second waits for the first,
    also where the two are of two roots."""
    experiments.park(campaign, ["adversary/shi"])
    _git(Path.cwd(), "commit", "-qm", "park")
    needs = experiments.needs("table5", "ours", campaign)
    restored: list[list[str]] = []
    (other := Path("campaign-tuned")).mkdir()
    with parking.restoring_lock(other):  # a row beside this one, of another root in this checkout, mid-restore
        row = threading.Thread(target=lambda: restored.append(parking.restore(campaign, needs)))
        row.start()
        row.join(timeout=0.5)
        assert row.is_alive() and not (campaign / "finetune/ours/seed1/model_3.pt").exists()
    row.join(timeout=30)
    assert restored == [["adversary/full/seed1/model_3.pt", "finetune/ours/seed1/model_3.pt",
                         "stage1/seed1/model_3.pt"]]
    # two rows that read the same runs, at once: one restores them, the other finds them in the tree
    _git(Path.cwd(), "commit", "-qm", "unpark")
    experiments.park(campaign, ["adversary/shi"])
    _git(Path.cwd(), "commit", "-qm", "park again")
    restored.clear()
    rows = [threading.Thread(target=lambda: restored.append(parking.restore(campaign, needs))) for _ in range(2)]
    for row in rows:
        row.start()
    for row in rows:
        row.join(timeout=30)
    assert sorted(restored, key=len) == [[], ["adversary/full/seed1/model_3.pt", "finetune/ours/seed1/model_3.pt",
                                              "stage1/seed1/model_3.pt"]]
    assert not parking.read_parked(campaign)  # and parked.json, rewritten by one of them, says none is parked


def test_keep_names_rows_or_folders_and_bad_ones_in_one_line(campaign: Path) -> None:
    assert experiments.keep_dirs(campaign, ["table5:baseline", "finetune"]) == [campaign / "stage1/seed1",
                                                                                campaign / "finetune"]
    with pytest.raises(UserError, match="--keep adversary/nope is no folder under camp"):
        experiments.keep_dirs(campaign, ["adversary/nope"])
    with pytest.raises(UserError, match="--keep table5:ours:x is neither table:row"):
        experiments.keep_dirs(campaign, ["table5:ours:x"])
    with pytest.raises(UserError, match="unknown table5 row 'nope'"):
        experiments.keep_dirs(campaign, ["table5:nope"])


def test_a_run_with_iterations_but_no_checkpoint_is_not_restarted_from_scratch(tmp_path: Path) -> None:
    log_dir = tmp_path / "stage1" / "seed1"
    log_dir.mkdir(parents=True)
    args = ["--task", "locomotion", "--log-dir", str(log_dir), "--iterations", "8"]
    (log_dir / "progress.json").write_text(json.dumps({"args": args, "target": 8, "first": 0, "done": 4,
                                                       "finished": False, "chunks": []}))
    with pytest.raises(UserError, match="has trained 4 iterations but holds no checkpoint: if it is parked, run "
                                        "`python scripts/paper.py unpark"):
        chunks.train_stage(args)


def test_paper_py_park_prints_the_tree_a_call_carries_and_needs_keep(campaign: Path) -> None:
    cli = [sys.executable, str(ROOT / "scripts" / "paper.py")]
    refused = subprocess.run([*cli, "park", "--root", "camp"], capture_output=True, text=True)
    assert refused.returncode != 0 and "park needs --keep" in refused.stderr
    assert (campaign / "finetune/ours/seed1/model_3.pt").is_file()  # nothing moved
    done = subprocess.run([*cli, "park", "--root", "camp", "--keep", "table5:ours:1"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    mib = parking.travelling_mib(Path.cwd())
    part = int(63 - mib)  # 1 MiB of a call's 64 to spare
    assert done.stdout.splitlines() == ["parked adversary/shi/seed1/model_3.pt",
                                        f"staged: commit it. The tree a device call carries is {mib:.1f} MiB: kit "
                                        f"parts of {part} MiB fit beside it (KIT_PART={part}M "
                                        "../shared/gpu-kit/make-kit.sh)"]


def test_a_checkpoint_linked_to_its_shipped_copy_stays_and_travels_as_a_link(campaign: Path) -> None:
    shipped = Path("assets/adversary.pt")
    shipped.parent.mkdir()
    checkpoint = campaign / "adversary/full/seed1/model_3.pt"
    shutil.copyfile(checkpoint, shipped)
    before = parking.travelling_mib(Path.cwd())
    shipping.link_to_shipped(checkpoint, shipped)
    assert checkpoint.is_symlink() and checkpoint.read_bytes() == shipped.read_bytes()
    assert parking.travelling_mib(Path.cwd()) == pytest.approx(before - (shipped.stat().st_size - len(
        str(checkpoint.readlink()))) / 2**20)  # the link's few bytes in place of the copy's
    _git(Path.cwd(), "add", "-A")
    _git(Path.cwd(), "commit", "-qm", "ship")
    # nothing to gain, and git's blob of a link is its target's path: park leaves it, and parks the rest
    assert experiments.park(campaign, ["table5:shi:1"]) == ["finetune/ours/seed1/model_3.pt"]
    assert checkpoint.is_symlink() and ledger.newest_checkpoint(checkpoint.parent) == checkpoint
    _save(shipped.with_name("other.pt"), b"not the same")
    with pytest.raises(UserError, match="is not assets/other.pt byte for byte: ship it again"):
        shipping.link_to_shipped(campaign / "stage1/seed1/model_3.pt", shipped.with_name("other.pt"))


def test_a_record_superseded_by_a_checkpoint_trained_since_is_never_written_over_it(campaign: Path) -> None:
    experiments.park(campaign, ["table5:shi:1"])
    _git(Path.cwd(), "commit", "-qm", "park")
    retrained = campaign / "finetune/ours/seed1/model_7.pt"  # trained afresh since (progress.json deleted)
    _save(retrained, b"new weights")
    assert [e["parked"] for e in ledger.ledger(campaign) if e["run"] == "finetune/ours"] == [None]
    assert parking.restore(campaign, [campaign / "finetune/ours/seed1"]) == []
    assert parking.unpark(campaign) == ["adversary/full/seed1/model_3.pt"]  # the stale record dropped, not written
    assert sorted(p.name for p in retrained.parent.glob("model_*.pt")) == ["model_7.pt"]
    assert zipfile.ZipFile(retrained).read("data.pkl") == b"new weights" and not (campaign / parking.PARKED).exists()


def test_each_stage_restores_only_what_it_trains_on(campaign: Path) -> None:
    root = campaign
    assert experiments.stage_reads("table5", "ours", "attack", root) == [root / "stage1/seed1",
                                                                         root / "adversary/full/seed1"]
    assert experiments.stage_reads("table5", "ours", "finetune", root, flags=["--victim", "v.pt"]) == [
        root / "adversary/full/seed1", root / "finetune/ours/seed1"]
    assert experiments.stage_reads("table4", "full", "locomotion", root, seed=2) == [root / "stage1/seed2"]
    log_dir = root / "adversary/full/seed1"  # finished at 4 of 4: a rerun only says so, and needs nothing back
    args = ["--task", "attack", "--log-dir", str(log_dir), "--iterations", "4"]
    assert not chunks.would_train(args)
    assert chunks.would_train([*args[:-1], "6"])  # pass 2: a larger target trains on
    assert not chunks.would_train([*args[:-1], "3"])
    assert chunks.would_train(["--task", "attack", "--log-dir", str(root / "adversary/no_rnd/seed1")])  # in progress
    # asked before the restore: a parked adversary is no file yet, and that is no error here
    assert chunks.would_train(["--task", "finetune", "--log-dir", str(root / "finetune/shi/seed1"), "--adversary",
                               str(root / "adversary/shi/seed1/model_9.pt")])


def test_park_carry_parks_the_kept_runs_in_progress_and_a_device_restores_them_from_the_carried_copies(
        campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    in_progress = campaign / "adversary/no_rnd/seed1/model_1.pt"
    data = in_progress.read_bytes()
    parked = experiments.park(campaign, ["table5:no_rnd:1"], carry=True)
    # the finished runs no_rnd's row does not train on, and its own run in progress; the victim stays
    assert parked == ["adversary/full/seed1/model_3.pt", "adversary/no_rnd/seed1/model_1.pt",
                      "adversary/shi/seed1/model_3.pt", "finetune/ours/seed1/model_3.pt"]
    assert not in_progress.exists() and (campaign / "stage1/seed1/model_3.pt").exists()
    blob = parking.read_parked(campaign)["adversary/no_rnd/seed1/model_1.pt"]["blob"]
    assert [f.name for f in (campaign / parking.CARRIED).iterdir()] == [blob]
    assert (campaign / parking.CARRIED / blob).read_bytes() == data
    _git(Path.cwd(), "commit", "-qm", "park, carried")
    device = tmp_path_factory.mktemp("device")  # a device call: the tree and the carried folder, no git history
    shutil.copytree(campaign, device / "camp", ignore=shutil.ignore_patterns(parking.CARRIED))
    with pytest.raises(UserError, match=r"or carry .*device.*/camp/\.parked \(`paper.py park --carry` writes it\)"):
        parking.restore(device / "camp", experiments.needs("table5", "no_rnd", device / "camp"))
    shutil.copytree(campaign / parking.CARRIED, device / "camp" / parking.CARRIED)
    (device / "camp" / parking.CARRIED / blob).write_bytes(data[:-1] + b"x")  # a copy torn in transit is refused
    with pytest.raises(UserError, match=r"carried, but not the checkpoint as it was parked: run `python "
                                        r"scripts/paper.py park --carry`"):
        parking.restore(device / "camp", experiments.needs("table5", "no_rnd", device / "camp"))
    (device / "camp" / parking.CARRIED / blob).write_bytes(data)
    restored = parking.restore(device / "camp", experiments.needs("table5", "no_rnd", device / "camp"))
    assert restored == ["adversary/no_rnd/seed1/model_1.pt"]
    assert (device / "camp/adversary/no_rnd/seed1/model_1.pt").read_bytes() == data
    assert parking.restore(device / "camp", experiments.needs("table5", "no_rnd", device / "camp")) == []
    # parked again for Shi's row: its adversary, parked above, is carried now, and no_rnd's copy leaves
    experiments.park(campaign, ["table5:shi:1"], carry=True)
    shi = parking.read_parked(campaign)["adversary/shi/seed1/model_3.pt"]["blob"]
    assert [f.name for f in (campaign / parking.CARRIED).iterdir()] == [shi]
    assert parking.unpark(campaign, [campaign / "adversary/no_rnd"]) == ["adversary/no_rnd/seed1/model_1.pt"]
    assert in_progress.read_bytes() == data


def test_a_run_with_several_checkpoints_keeps_the_record_of_its_newest(campaign: Path) -> None:
    """model_10 sorts before model_9 as text: the record kept must be the newest by iteration, whatever the names."""
    run = campaign / "adversary/no_rnd/seed1"
    _save(run / "model_9.pt", b"newer")
    _save(run / "model_10.pt", b"newest")
    _git(Path.cwd(), "add", "-A")
    _git(Path.cwd(), "commit", "-qm", "a second checkpoint")
    parked = experiments.park(campaign, ["adversary/no_rnd"], carry=True)
    assert [p for p in parked if p.startswith("adversary/no_rnd")] == [
        "adversary/no_rnd/seed1/model_1.pt", "adversary/no_rnd/seed1/model_9.pt",
        "adversary/no_rnd/seed1/model_10.pt"]
    assert [p for p in parking.read_parked(campaign) if p.startswith("adversary/no_rnd")] == [
        "adversary/no_rnd/seed1/model_10.pt"]


def test_carry_calls_spread_the_copies_in_the_rows_order_and_refuse_one_no_call_holds() -> None:
    rows = [("a", [("x", 5.0), ("y", 5.0)]), ("b", [("y", 5.0)]), ("c", [("z", 9.0)]), ("d", [])]
    # x and y fill the first call; b shares y, so it runs there too; z opens the second, where d needs nothing more
    assert parking.carry_calls(rows, first=(10.0, 4), later=(12.0, 8)) == [(["x", "y"], ["a", "b"]),
                                                                          (["z"], ["c", "d"])]
    assert parking.carry_calls(rows, first=(100.0, 1), later=(14.0, 2)) == [(["x"], []), (["y", "z"], ["a", "b", "c",
                                                                                                       "d"])]
    assert parking.carry_calls(rows, first=(0.0, 4), later=(20.0, 8)) == [([], []), (["x", "y", "z"],
                                                                                     ["a", "b", "c", "d"])]
    with pytest.raises(UserError, match=r"^w \(13.0 MiB\) fits in no call beside the tree \(12.0 MiB free\)"):
        parking.carry_calls([("e", [("w", 13.0)])], first=(5.0, 4), later=(12.0, 8))
    assert parking.carry_calls([("e", [("w", 13.0)])], first=(20.0, 4), later=(12.0, 8)) == [(["w"], ["e"])]


def test_park_carry_plans_the_calls_where_the_tree_and_the_copies_pass_a_call(
        campaign: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    (Path.cwd() / ".gitignore").write_text(".devkit/\n.parked/\n")
    experiments.park(campaign, ["table5:no_rnd:1"])  # Shi's finished adversary leaves the tree
    _git(Path.cwd(), "add", "-A")
    _git(Path.cwd(), "commit", "-qm", "shi parked")
    paper = _load_paper()
    keep = ("table5:no_rnd:1", "table5:shi:1")
    paper.park(keep, root="camp", carry=True)
    records = parking.read_parked(campaign)
    no_rnd, shi = (records[f"adversary/{r}/seed1/model_{i}.pt"] for r, i in (("no_rnd", 1), ("shi", 3)))
    copy = max(no_rnd["bytes"], shi["bytes"])
    kit = Path(".devkit")
    kit.mkdir()
    for name, size in (("kit.tar.part00", 4 * copy), ("kit.tar.part01", copy), ("install-kit.sh", 10)):
        (kit / name).write_bytes(b"k" * size)
    # room for one copy beside the tree alone, and none beside the kit's last part
    monkeypatch.setattr(parking, "CALL_CARRY_MIB", parking.travelling_mib(Path.cwd()) + 1.5 * copy / 2**20)
    capsys.readouterr()
    paper.park(keep, root=str(campaign.resolve()), carry=True)  # an absolute root: carry still names from the top
    lines = capsys.readouterr().out.splitlines()
    assert lines[2:5] == ["  call 1, the kit's last, beside .devkit/kit.tar.part01 .devkit/install-kit.sh: carry []; "
                          "rows it can run: none",
                          f'  call 2: carry ["camp/.parked/{no_rnd["blob"]}"]; rows it can run: table5:no_rnd:1',
                          f'  call 3: carry ["camp/.parked/{shi["blob"]}"]; rows it can run: table5:no_rnd:1 '
                          'table5:shi:1']
    assert lines[0] == "camp/.parked: 0.0 MiB that the training calls carry, from the kit's last on"
    assert "more than the" in lines[1] and len(lines) == 6
    top = Path.cwd()
    monkeypatch.chdir(campaign)  # from inside the root, a carry still names its copies from the checkout's top
    paper.park(keep, root=".", carry=True)
    assert capsys.readouterr().out.splitlines()[3] == lines[3]
    monkeypatch.chdir(top)
    # the tree and both copies fit one call, but not beside the kit's last part: planned too
    monkeypatch.setattr(parking, "CALL_CARRY_MIB", parking.travelling_mib(Path.cwd()) + 2.5 * copy / 2**20)
    paper.park(keep, root="camp", carry=True)
    lines = capsys.readouterr().out.splitlines()
    room = parking.CALL_CARRY_MIB - (copy + 10) / 2**20  # less the kit's last part and install-kit.sh
    assert f"MiB, more than the {room:.1f} MiB that the kit's last call leaves: carry the copies" in lines[1]
    assert lines[2].startswith("  call 1, the kit's last, beside .devkit/kit.tar.part01") and "call 2" in lines[3]
    assert lines[-2] == '  (a machine that has the kit already: one call carries them all, carry ["camp/.parked"])'
    (kit / "kit.tar.part01").write_bytes(b"k" * (3 * copy))  # a last part that leaves the call no room
    paper.park(keep, root="camp", carry=True)
    assert "  warning: the kit's last call alone passes" in capsys.readouterr().out.splitlines()[2]


def _load_paper():
    spec = importlib.util.spec_from_file_location("paper", ROOT / "scripts" / "paper.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_kits_last_call_is_its_last_part_and_the_files_beside_it(campaign: Path) -> None:
    assert parking.kit_last_call(campaign) == []  # no kit made
    kit = Path(".devkit")
    kit.mkdir()
    for name in ("kit.tar.part09", "kit.tar.part10", "kit.tar.part00", "install-kit.sh", "kit.sha256"):
        (kit / name).write_bytes(b"k")
    top = Path.cwd().resolve()
    assert parking.kit_last_call(campaign) == [top / ".devkit/kit.tar.part10", top / ".devkit/install-kit.sh",
                                               top / ".devkit/kit.sha256"]
    (top / ".warpcache.tgz").write_bytes(b"c")
    assert parking.kit_last_call(campaign)[-1] == top / ".warpcache.tgz"
