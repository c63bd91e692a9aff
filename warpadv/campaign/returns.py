"""What a device call returns, back into the tree: `benchmarks/gpu_session.sh pack` sends the stage folders that
changed (campaign.tar.part*) and Warp's kernel cache (warpcache.tgz.part*).

Both ways take a stage folder only where it trained further than the tree's copy (`newer`), so that a return
unpacked late, or twice, never puts an older state over a newer one: `unpack` brings a call's return into the
caller's tree (`paper.py unpack`), and `catch_up` brings, on a warm device machine, what it returned before into a
call's tree that was copied before the caller had unpacked it (every call runs on a copy of the caller's tree).
"""

from __future__ import annotations

import io
import shutil
import tarfile
import tempfile
from pathlib import Path, PurePosixPath

from ..errors import UserError
from . import chunks, ledger, parking


def newer(there: Path, here: Path) -> bool:
    """Whether stage folder `there` is ahead of `here`: more iterations, or as many and finished where `here` is
    not (a finished run's tidy drops its Adam moments and writes its summary)."""
    if not here.is_dir():
        return True
    ahead, behind = ledger.reach(there), ledger.reach(here)
    finished = ledger.finished(there) and not ledger.finished(here)
    return ahead > behind or (ahead == behind and finished)


def catch_up(kept: Path, tree: Path = Path("."), parked_too: bool = False) -> list[str]:
    """Bring into tree what `kept` holds at the same paths: each stage folder that is `newer` there (its newest
    checkpoint and records, in place of the tree's) and each other file the tree lacks (console logs). Copies get
    a fresh time, so a device call's pack returns them. parked_too (a device call's): also the newest checkpoint of
    a folder the tree holds as far but without one, parked since it came back (the caller unpacked and parked it
    again, so that the tree fits beside the copies still to carry): this machine has its bytes, so the call need
    not carry them. Returns one line per run or file brought."""
    kept, tree, lines = Path(kept), Path(tree), []
    runs = ledger.run_dirs(kept)
    for run in runs:
        mine = tree / run.relative_to(kept)
        if not newer(run, mine):
            if parked_too and (line := _parked_since(run, mine, tree / Path(*run.relative_to(kept).parts[:2]))):
                lines.append(line)
            continue
        here = ledger.reach(mine) if mine.is_dir() else 0
        mine.mkdir(parents=True, exist_ok=True)
        newest = ledger.newest_checkpoint(run)
        stale = [*ledger.model_files(mine)] if newest is not None else []  # none there: the tree's stay
        for old in [*stale, mine / chunks.PENDING]:
            old.unlink(missing_ok=True)  # a start the return records, or does not have
        for f in run.iterdir():
            if f.is_file() and f.name != ".lock" and (not f.name.startswith("model_") or f == newest):
                (mine / f.name).write_bytes(f.read_bytes())
        lines.append(f"{mine}: {ledger.reach(run)} iterations there, {here} here: taken")
    for f in sorted(kept.glob("results/campaign*/**/*")):
        mine = tree / f.relative_to(kept)
        if f.is_file() and not any(run in f.parents for run in runs) and not mine.exists():
            mine.parent.mkdir(parents=True, exist_ok=True)
            mine.write_bytes(f.read_bytes())
            lines.append(f"{mine}: new here: taken")
    return lines


def _parked_since(run: Path, mine: Path, root: Path) -> str | None:
    """Put back the checkpoint of `run` into `mine` (a run folder of campaign root `root`), keeping its time, where
    it is the very checkpoint that root's parked.json records for that folder."""
    newest, parked = ledger.newest_checkpoint(run), parking.parked_in(root, mine)
    if newest is None or parked is None or not parking.is_parked(newest.read_bytes(), parked[1]):
        return None
    shutil.copy2(newest, mine / newest.name)  # its old time: the call's pack sends back only what trains further
    return f"{mine / newest.name}: parked since it came back, taken from what this machine returned"


def _joined(parts: list[Path]) -> io.BytesIO:
    return io.BytesIO(b"".join(p.read_bytes() for p in parts))


def unpack(call_dir: Path, tree: Path = Path(".")) -> list[str]:
    """Unpack one device call's return (the folder its files came back to) into tree: the campaign's stage folders
    that trained further there (`catch_up`), the roots' ledgers written again, and the machine's kernel cache as
    tree/.warpcache.tgz. Only paths under results/campaign* are taken. Returns what it did, one line each."""
    call_dir, tree = Path(call_dir), Path(tree)
    parts, cache = sorted(call_dir.glob("campaign.tar.part*")), sorted(call_dir.glob("warpcache.tgz.part*"))
    if not parts and not cache:
        raise UserError(f"{call_dir} holds no campaign.tar.part* or warpcache.tgz.part*: give the folder a device "
                        "call's files came back to")
    lines = []
    if parts:
        with tempfile.TemporaryDirectory() as tmp, tarfile.open(fileobj=_joined(parts), mode="r:") as tar:
            for m in tar.getmembers():
                name = PurePosixPath(m.name)
                if (len(name.parts) < 3 or name.parts[0] != "results" or not name.parts[1].startswith("campaign")
                        or ".." in name.parts or not (m.isfile() or m.isdir())):
                    raise UserError(f"{parts[0]} holds {m.name}, no file under results/campaign*: not a campaign "
                                    "return; nothing was unpacked")
            tar.extractall(tmp, filter="data")
            lines += catch_up(Path(tmp), tree)
            roots = {PurePosixPath(m.name).parts[1] for m in tar.getmembers()}
        for root in sorted(r for r in roots if (tree / "results" / r).is_dir()):
            ledger.write_ledger(tree / "results" / root, ledger.ledger(tree / "results" / root))
    if cache:
        (tree / ".warpcache.tgz").write_bytes(_joined(cache).getvalue())
        lines.append(f"{tree / '.warpcache.tgz'}: the machine's kernel cache, {len(cache)} part(s)")
    return lines
