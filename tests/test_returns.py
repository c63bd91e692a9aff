"""A campaign's records without training: how far a stage folder has come, and what comes back from a device
call, into the caller's tree (`unpack`) or a later call's copy of it (`catch_up`)."""

from __future__ import annotations

import hashlib
import io
import json
import os
import tarfile
import zipfile
from pathlib import Path

import pytest

from warpadv.campaign import chunks, ledger, returns
from warpadv.errors import UserError


def _run(root: Path, run: str, first: int, done: int, checkpoints: tuple[int, ...] = (), curves: str = "",
         finished: bool = False) -> Path:
    log_dir = root / "results" / "campaign" / run
    log_dir.mkdir(parents=True, exist_ok=True)
    (log_dir / "progress.json").write_text(json.dumps({"args": ["--task", "attack"], "target": 1500, "first": first,
                                                        "done": done, "finished": finished, "chunks": []}))
    for it in checkpoints:  # a zip, as torch.save writes
        with zipfile.ZipFile(log_dir / f"model_{it}.pt", "w") as f:
            f.writestr("data.pkl", f"{run} {it}")
    if curves:
        (log_dir / "curves.csv").write_text(curves)
    return log_dir


def test_reach_counts_a_killed_chunks_checkpoints_past_its_record(tmp_path: Path) -> None:
    assert ledger.reach(_run(tmp_path, "finetune/ours/seed1", 2000, 0, (2175,))) == 176  # killed: no chunk record
    assert ledger.reach(_run(tmp_path, "adversary/full/seed1", 0, 351, (350,))) == 351
    assert ledger.reach(_run(tmp_path, "stage1/seed1", 0, 2000)) == 2000  # parked: its checkpoint in git history


def test_a_checkpoint_a_kill_cut_short_is_none(tmp_path: Path) -> None:
    """A copy killed mid-write leaves the newest model file without its zip directory: tidy drops it, and the
    run resumes from the whole one before it."""
    log_dir = _run(tmp_path, "adversary/full/seed1", 0, 0, (175, 200))
    whole = (log_dir / "model_200.pt").read_bytes()
    (log_dir / "model_200.pt").write_bytes(whole[: len(whole) // 2])
    assert ledger.reach(log_dir) == 176
    assert ledger.prune_checkpoints(log_dir) == log_dir / "model_175.pt"
    assert [f.name for f in log_dir.iterdir() if f.suffix == ".pt"] == ["model_175.pt"]


def test_catch_up_takes_what_the_machine_trained_further_and_nothing_else(tmp_path: Path) -> None:
    kept, tree = tmp_path / "kept", tmp_path / "tree"
    _run(kept, "adversary/full/seed1", 0, 1001, (350, 1000), curves="new")  # an older return's checkpoint too
    (kept / "results/campaign/adversary/full/seed1/.lock").write_text("")
    _pending(_run(tree, "adversary/full/seed1", 0, 351, (350,), curves="old"), 100)  # stale: recorded there
    _run(kept, "finetune/ours/seed1", 2000, 0, (2175,))  # a killed chunk the tree has not started
    _run(kept, "stage1/seed1", 0, 2000, (1999,))
    _run(tree, "stage1/seed1", 0, 2000)  # parked in the tree: as far, so left parked
    _run(kept, "adversary/shi/seed1", 0, 100, (99,))
    _run(tree, "adversary/shi/seed1", 0, 200, (199,))  # the tree is further: it stays
    (kept / "results/campaign/console").mkdir()
    (kept / "results/campaign/console/2026-12-22T071419_table5_ours_1.log.gz").write_bytes(b"log")
    (kept / "results/campaign/ledger.json").write_text("machine's")
    (tree / "results/campaign/ledger.json").write_text("tree's")
    for f in kept.rglob("*"):
        os.utime(f, (1, 1))

    lines = returns.catch_up(kept, tree)

    assert len(lines) == 3 and "1001 iterations there, 351 here: taken" in lines[0]
    full = tree / "results/campaign/adversary/full/seed1"
    assert sorted(f.name for f in full.iterdir()) == ["curves.csv", "model_1000.pt", "progress.json"]
    assert zipfile.ZipFile(full / "model_1000.pt").read("data.pkl") == b"adversary/full/seed1 1000"
    assert (full / "curves.csv").read_text() == "new"
    assert ledger.reach(full) == 1001 and (full / "curves.csv").stat().st_mtime > 1  # fresh: the call's pack returns it
    assert [f.name for f in (tree / "results/campaign/finetune/ours/seed1").glob("model_*")] == ["model_2175.pt"]
    assert not list((tree / "results/campaign/stage1/seed1").glob("model_*"))
    assert [f.name for f in (tree / "results/campaign/adversary/shi/seed1").glob("model_*")] == ["model_199.pt"]
    assert (tree / "results/campaign/console/2026-12-22T071419_table5_ours_1.log.gz").read_bytes() == b"log"
    assert (tree / "results/campaign/ledger.json").read_text() == "tree's"
    assert returns.catch_up(kept, tree) == []  # caught up


def _parked(tree: Path, checkpoints: dict[str, bytes]) -> None:
    """The tree's parked.json, recording each checkpoint (its path under the root: its bytes) by git's blob id."""
    records = {rel: {"blob": hashlib.sha1(b"blob %d\0" % len(d) + d).hexdigest(), "bytes": len(d), "commit": "c" * 40}
               for rel, d in checkpoints.items()}
    (tree / "results/campaign/parked.json").write_text(json.dumps(records))


def test_catch_up_on_a_device_puts_back_a_returned_checkpoint_the_caller_parked_since(tmp_path: Path) -> None:
    """The caller unpacked a return and parked its checkpoint (the tree as far, without one): a device call takes
    it back from what its machine returned, with its old time, so that the call neither carries nor returns it;
    only the very checkpoint that the tree records as parked."""
    kept, tree = tmp_path / "kept", tmp_path / "tree"
    returned = _run(kept, "adversary/full/seed1", 1500, 0, (2725,)) / "model_2725.pt"
    _run(tree, "adversary/full/seed1", 1500, 1226)  # unpacked, recorded, then parked
    shi = _run(kept, "adversary/shi/seed1", 0, 100, (99,)) / "model_99.pt"
    _run(tree, "adversary/shi/seed1", 0, 100, finished=True)  # as far, but another checkpoint parked
    _run(kept, "adversary/no_rnd/seed1", 0, 100, (99,))
    _run(tree, "adversary/no_rnd/seed1", 0, 100)  # as far, nothing parked: the tree's record stands
    _parked(tree, {"adversary/full/seed1/model_2725.pt": returned.read_bytes(),
                   "adversary/shi/seed1/model_99.pt": shi.read_bytes() + b" finished"})
    for f in kept.rglob("*"):
        os.utime(f, (1, 1))
    assert returns.catch_up(kept, tree) == []  # the caller's unpack: what it parked stays parked

    lines = returns.catch_up(kept, tree, parked_too=True)

    full = tree / "results/campaign/adversary/full/seed1"
    assert len(lines) == 1 and "model_2725.pt: parked since it came back" in lines[0]
    assert zipfile.ZipFile(full / "model_2725.pt").read("data.pkl") == b"adversary/full/seed1 2725"
    assert (full / "model_2725.pt").stat().st_mtime == 1  # not newer than the call's start: pack leaves it
    for other in ("shi", "no_rnd"):
        assert not list((tree / f"results/campaign/adversary/{other}/seed1").glob("model_*"))
    assert returns.catch_up(kept, tree, parked_too=True) == []


def _pack(kept: Path, out: Path, part_bytes: int = 700) -> None:
    """What gpu_session.sh pack sends: the changed files in one tar, split into parts."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        for f in sorted(kept.rglob("*")):
            if f.is_file():
                tar.add(f, arcname=str(f.relative_to(kept)))
    data = buffer.getvalue()
    out.mkdir(parents=True)
    for i in range(0, len(data), part_bytes):
        (out / f"campaign.tar.part{i // part_bytes:02d}").write_bytes(data[i:i + part_bytes])


def test_unpack_takes_a_return_only_where_it_is_newer(tmp_path: Path) -> None:
    """A call's return comes in whole; an older return unpacked after a newer one changes nothing; a finished run
    of as many iterations (its moments dropped) replaces the unfinished copy; the ledger is written again."""
    tree, first, second = tmp_path / "tree", tmp_path / "first", tmp_path / "second"
    _run(tree, "adversary/full/seed1", 0, 351, (350,))
    _run(first, "adversary/full/seed1", 0, 1001, (1000,), curves="first")
    _run(second, "adversary/full/seed1", 0, 1500, (1499,), curves="second")
    _run(second, "adversary/shi/seed1", 0, 1500, (1499,), finished=True)
    (second / "results/campaign/console").mkdir()
    (second / "results/campaign/console/call2.log.gz").write_bytes(b"log")
    _pack(first, tmp_path / "call1")
    _pack(second, tmp_path / "call2")
    (tmp_path / "call2/warpcache.tgz.part00").write_bytes(b"cache")
    _run(tree, "adversary/shi/seed1", 0, 1500, (1499,))  # as far, not yet finished

    assert len(returns.unpack(tmp_path / "call2", tree)) == 4  # full, shi, the console log, the cache
    assert returns.unpack(tmp_path / "call1", tree) == []  # the older return, unpacked late
    full = tree / "results/campaign/adversary/full/seed1"
    assert ledger.reach(full) == 1500 and (full / "curves.csv").read_text() == "second"
    assert [f.name for f in full.glob("model_*")] == ["model_1499.pt"]
    assert ledger.finished(tree / "results/campaign/adversary/shi/seed1")
    assert (tree / "results/campaign/console/call2.log.gz").read_bytes() == b"log"
    assert (tree / ".warpcache.tgz").read_bytes() == b"cache"
    entries = json.loads((tree / "results/campaign/ledger.json").read_text())
    assert [(e["run"], e["done"]) for e in entries] == [("adversary/full", 1500), ("adversary/shi", 1500)]


def test_unpack_refuses_what_is_no_campaign_return(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="holds no campaign.tar.part"):
        returns.unpack(tmp_path)
    (tmp_path / "elsewhere/results/x").mkdir(parents=True)
    (tmp_path / "elsewhere/results/x/README.md").write_text("not ours")
    _pack(tmp_path / "elsewhere", tmp_path / "call")
    with pytest.raises(UserError, match="no file under results/campaign.*nothing was unpacked"):
        returns.unpack(tmp_path / "call", tmp_path / "tree")
    escape = tmp_path / "escape.tar.part00"  # a name that climbs out of results/campaign
    with tarfile.open(escape, "w") as tar:
        info = tarfile.TarInfo("results/campaign/../../conftest.py")
        info.size = 4
        tar.addfile(info, io.BytesIO(b"boom"))
    (tmp_path / "call2").mkdir()
    escape.rename(tmp_path / "call2/campaign.tar.part00")
    with pytest.raises(UserError, match="no file under results/campaign"):
        returns.unpack(tmp_path / "call2", tmp_path / "tree")
    assert not (tmp_path / "tree").exists()


def _pending(log_dir: Path, start: int, started_utc: str = "2026-12-22T07:00:00Z") -> None:
    (log_dir / chunks.PENDING).write_text(json.dumps({
        "date": "2026-12-22", "device_name": "NVIDIA H100 80GB HBM3", "start_iteration": start, "num_envs": 4096,
        "steps_per_env": 24, "started_utc": started_utc, "command": "python scripts/paper.py table5 ours"}))


def test_a_killed_chunk_is_recorded_once_to_its_newest_checkpoints_save(tmp_path: Path) -> None:
    import calendar
    import time

    import torch

    log_dir = _run(tmp_path, "adversary/full/seed1", 0, 200)
    started = calendar.timegm(time.strptime("2026-12-22T07:00:00Z", "%Y-%m-%dT%H:%M:%SZ"))
    torch.save({"iter": 299, "infos": {"saved_unix": started + 100.0}}, log_dir / "model_299.pt")
    _pending(log_dir, 200)
    assert chunks.record_killed_chunk(log_dir) and not (log_dir / chunks.PENDING).exists()
    [chunk] = json.loads((log_dir / "progress.json").read_text())["chunks"]
    assert (chunk["start_iteration"], chunk["iterations"], chunk["wall_time_s"]) == (200, 100, 100.0)
    assert chunk["env_steps_per_s"] == 4096 * 24 and chunk["stop_reason"].startswith("killed")
    assert ledger.reach(log_dir) == 300
    _pending(log_dir, 200)  # left behind by a kill after the record was written, or brought by a stale copy
    assert not chunks.record_killed_chunk(log_dir) and not (log_dir / chunks.PENDING).exists()
    assert len(json.loads((log_dir / "progress.json").read_text())["chunks"]) == 1
    torch.save({"iter": 349, "infos": {}}, log_dir / "model_349.pt")  # no save time: no rate either
    _pending(log_dir, 300)
    assert chunks.record_killed_chunk(log_dir)
    last = json.loads((log_dir / "progress.json").read_text())["chunks"][-1]
    assert (last["iterations"], last["wall_time_s"], last["env_steps_per_s"]) == (50, None, None)


def test_tidy_leaves_a_folder_alone_while_a_chunk_trains_there(tmp_path: Path) -> None:
    log_dir = _run(tmp_path, "adversary/full/seed1", 0, 200, (175, 199))
    _pending(log_dir, 200)
    with chunks._only_writer(log_dir):  # a chunk training here
        assert not chunks.tidy_run(log_dir)
        assert chunks.tidy(tmp_path / "results/campaign") == []
    assert sorted(f.name for f in log_dir.glob("model_*")) == ["model_175.pt", "model_199.pt"]
    assert (log_dir / chunks.PENDING).exists()
