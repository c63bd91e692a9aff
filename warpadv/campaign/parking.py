"""Parked checkpoints: finished runs' files that leave the tree every device call carries, kept in git's history.

A device call carries the whole tracked tree, and the kit's parts fill what is left of 64 MiB: so the checkpoints
that no coming call trains on or evaluates should not travel. `park` takes such a checkpoint (of a finished run,
committed as it is) out of the tree with `git rm` and records its blob and commit in ROOT/parked.json; `unpark`
writes it back from git's objects and stages it, so the commit that follows brings it back unchanged (the same
blob: the repository does not grow). The ledger shows a parked checkpoint where it lives, and a row that needs one
restores it first where git is at hand (`restore`), or says in one line what to run where it is not (a device).

The runs the next calls train (in progress, with their Adam moments: 18–21 MB a memory row) can leave the tree too,
so that a fresh machine's kit calls carry larger parts: `carry_copies` writes each one's parked blob into
ROOT/.parked (git-ignored), which the training calls name in their carry, and where git's history is missing `restore`
takes them from there.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import subprocess
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from ..errors import UserError
from ..files import write_whole

PARKED = "parked.json"
"""ROOT/parked.json: each parked checkpoint's path (relative to the root) -> its blob, commit, bytes and date."""
CARRIED = ".parked"
"""ROOT/.parked/<blob>: copies of parked checkpoints that a device call carries (git-ignored)."""
CALL_CARRY_MIB = 63
"""What one device call may carry, tree and kit part together, with 1 MiB of the 64 to spare (calls of 63.7 MiB
went through on 2026-12-24, FINDINGS 36)."""
CALL_CARRY_PATHS = 8
"""How many git-ignored paths one device call may carry beside its tree."""
KIT_LAST_CALL = (".devkit/install-kit.sh", ".devkit/kit.sha256", ".warpcache.tgz")
"""What the kit's last call carries beside its last part, relative to the checkout: the installer and checksums
`make-kit.sh` writes, and the kernel cache (`benchmarks/gpu_session.sh`)."""


def _git(root: Path, *args: str, text: bool = True) -> str | bytes:
    try:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=text, check=False)
    except FileNotFoundError:
        raise UserError("git is not installed: park and unpark need the repository's history (install git)") from None
    if done.returncode != 0:
        err = (done.stderr if text else done.stderr.decode(errors="replace")).strip()
        raise UserError(f"git {' '.join(args[:2])} failed under {root}: {err.splitlines()[-1] if err else ''} (park "
                        "and unpark run in a checkout of the repository, with its history)")
    return done.stdout.strip() if text else done.stdout


def read_parked(root: str | Path) -> dict[str, dict]:
    path = Path(root) / PARKED
    return json.loads(path.read_text()) if path.is_file() else {}


def _write_parked(root: Path, records: dict[str, dict]) -> None:
    path = root / PARKED
    if records:  # whole or not at all: the ledger reads it without the restoring lock
        write_whole(path, (json.dumps(dict(sorted(records.items())), indent=1) + "\n").encode())
    elif path.is_file():
        path.unlink()


def _stage_record(root: Path) -> None:
    """Stage ROOT/parked.json as it now is: written, or gone once nothing is parked."""
    if (root / PARKED).is_file():
        _git(root, "add", "--", PARKED)
    else:
        _git(root, "rm", "-q", "--cached", "--ignore-unmatch", "--", PARKED)


def checkpoint_iteration(path: str | Path) -> int:
    """The iteration a model_<iteration>.pt names."""
    return int(Path(path).stem.split("_")[1])


def parked_in(root: str | Path, run: Path) -> tuple[str, dict] | None:
    """The parked checkpoint of one run folder, as (path relative to root, record), else None: also where the
    folder holds a checkpoint again (trained afresh since), which supersedes the record."""
    run = Path(run).resolve()
    if any(run.glob("model_*.pt")):
        return None
    rel = run.relative_to(Path(root).resolve())
    found = sorted(((p, r) for p, r in read_parked(root).items() if Path(p).parent == rel),
                   key=lambda f: checkpoint_iteration(f[0]))
    return found[-1] if found else None


def kept(run: Path, keep: Iterable[Path]) -> bool:
    """Whether the run folder is one of `keep` or lies under one."""
    return any(run == k or k in run.parents for k in keep)


def park(root: str | Path, runs: Iterable[Path]) -> list[str]:
    """`git rm` the checkpoints of these run folders, once each is committed unchanged; record where its blob lives
    (a run's newest last, so that its record is the one kept). Folders are paths as given (relative to the working
    directory, like root). Returns the parked paths, relative to the root."""
    root = Path(root).resolve()
    head = _git(root, "rev-parse", "HEAD")
    chosen = [c for run in sorted(Path(r).resolve() for r in runs)
              for c in sorted(run.glob("model_*.pt"), key=checkpoint_iteration)
              if not c.is_symlink()]  # a link to a shipped copy weighs nothing
    for checkpoint in chosen:  # every one checked before any leaves: a refusal leaves the tree as it was
        if not _git(root, "ls-files", "--", str(checkpoint)) or _git(root, "status", "--porcelain", "--",
                                                                      str(checkpoint)):
            raise UserError(f"{checkpoint} is not committed as it is: commit it first (git history is where a parked "
                            "checkpoint lives), then park")
    records = read_parked(root)
    for checkpoint in chosen:
        rel = checkpoint.relative_to(root).as_posix()
        for stale in [p for p in records if Path(p).parent == Path(rel).parent]:
            del records[stale]  # an older parking of this run, superseded by the checkpoint trained since
        records[rel] = {"blob": _git(root, "rev-parse", f"HEAD:./{rel}"), "commit": head,
                        "bytes": checkpoint.stat().st_size, "date": time.strftime("%Y-%m-%d", time.gmtime())}
    _write_parked(root, records)  # the record first: a kill mid-way leaves records of files still in the tree
    for checkpoint in chosen:
        _git(root, "rm", "-q", "--", str(checkpoint))
    _stage_record(root)
    return [c.relative_to(root).as_posix() for c in chosen]


def unpark(root: str | Path, runs: Iterable[str | Path] | None = None) -> list[str]:
    """Write back from git's objects, and stage, every parked checkpoint under the folders given (paths, like root;
    all of them for None). A record whose folder holds a checkpoint again is dropped, never written over it.
    Returns the paths restored, relative to the root."""
    root = Path(root).resolve()
    wanted = None if runs is None else [Path(r).resolve() for r in runs]
    records, restored = read_parked(root), []
    for rel, record in list(records.items()):
        path = root / rel
        if wanted is not None and not kept(path.parent, wanted):
            continue
        if any(path.parent.glob("model_*.pt")):  # trained afresh since it was parked: the record is stale
            del records[rel]
            continue
        data = _git(root, "cat-file", "blob", record["blob"], text=False)
        if not is_parked(data, record):
            in_repo = path.relative_to(Path(_git(root, "rev-parse", "--show-toplevel"))).as_posix()
            raise UserError(f"git's blob {record['blob']} is not {rel} as it was parked: restore it by hand "
                            f"(git show {record['commit'][:12]}:{in_repo} > {in_repo})")
        write_whole(path, data)
        _git(root, "add", "--", str(path))
        del records[rel]
        restored.append(rel)
    _write_parked(root, records)
    _stage_record(root)
    return restored


def is_parked(data: bytes, record: dict) -> bool:
    """Whether `data` is the checkpoint as it was parked: its size and, for git's sha1 ids, its blob id."""
    return len(data) == record["bytes"] and (len(record["blob"]) != 40 or hashlib.sha1(
        b"blob %d\0" % len(data) + data).hexdigest() == record["blob"])


def carry_copies(root: str | Path, runs: Iterable[str | Path]) -> list[str]:
    """Write ROOT/.parked/<blob> for the parked checkpoint of each run folder given, from git's objects, and drop
    the copies no such checkpoint names any more. Returns the parked paths it holds, relative to the root."""
    root = Path(root).resolve()
    carried = root / CARRIED
    wanted = {rel: record for run in runs if (found := parked_in(root, Path(run))) for rel, record in [found]}
    for rel, record in wanted.items():
        copy = carried / record["blob"]
        if not (copy.is_file() and is_parked(copy.read_bytes(), record)):
            write_whole(copy, _git(root, "cat-file", "blob", record["blob"], text=False))
    blobs = {record["blob"] for record in wanted.values()}
    for stale in (f for f in carried.glob("*") if f.name not in blobs) if carried.is_dir() else ():
        stale.unlink()
    return sorted(wanted)


@contextmanager
def restoring_lock(root: Path) -> Iterator[None]:
    """One restore at a time in a checkout: rows that start side by side share git's index and ROOT/parked.json (on
    2026-12-25 the second of two rows started together stopped on git's index.lock), rows of two roots the index."""
    root = Path(root).resolve()
    top = next((d for d in (root, *root.parents) if (d / ".git").exists()), root)
    fd = os.open(top, os.O_RDONLY)  # a lock on the folder itself: no lock file to ignore or clean up
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # and with it the lock


def restore(root: str | Path, runs: Iterable[Path]) -> list[str]:
    """Make sure the checkpoints of these run folders are in the tree before a row trains on them: unpark them
    where git's history is at hand, else write them from the copies a call carried (ROOT/.parked), else stop in
    one line that says what to run where it is."""
    root, runs = Path(root), list(runs)
    if not (root / PARKED).is_file():
        return []
    with restoring_lock(root):  # what a row beside this one restored meanwhile is no longer missing
        return _restore(root, runs)


def _restore(root: Path, runs: list[Path]) -> list[str]:
    missing = [p for run in runs if (p := parked_in(root, run))]
    if not missing:
        return []
    try:
        for _, record in missing:
            _git(root, "cat-file", "-e", record["blob"])
    except UserError:
        copies = [root / CARRIED / record["blob"] for _, record in missing]
        data = [c.read_bytes() if c.is_file() else None for c in copies]  # each read once: 18–21 MB a memory row
        torn = [c for c, d, (_, r) in zip(copies, data, missing) if d is not None and not is_parked(d, r)]
        if torn:
            raise UserError(f"{', '.join(map(str, torn))} carried, but not the checkpoint as it was parked: run "
                            "`python scripts/paper.py park --carry` in the repository and carry it again") from None
        if all(d is not None for d in data):
            for d, (rel, _) in zip(data, missing):  # a device's tree, without git: the record stays
                write_whole(root / rel, d)
            return [rel for rel, _ in missing]
        names = " ".join(str(Path(p).parent) for p, _ in missing)
        commits = ", ".join(sorted({r["commit"][:12] for _, r in missing}))
        raise UserError(f"{', '.join(p for p, _ in missing)} parked (in commit {commits}) and this checkout's git "
                        f"history lacks them: run `python scripts/paper.py unpark --root {root} --keep {names}` in the "
                        f"repository before the call, or carry {root / CARRIED} (`paper.py park --carry` writes it)"
                        ) from None
    return unpark(root, [root / Path(p).parent for p, _ in missing])


def kit_last_call(repo: str | Path) -> list[Path]:
    """What the kit's last call carries beside the tree, where the kit is made (`make-kit.sh` writes .devkit): its
    last part and those of KIT_LAST_CALL that are here."""
    top = checkout_top(repo)
    parts = sorted(top.glob(".devkit/kit.tar.part*"))
    return [parts[-1], *(f for f in map(top.joinpath, KIT_LAST_CALL) if f.is_file())] if parts else []


def carry_calls(rows: Sequence[tuple[str, Sequence[tuple[str, float]]]], first: tuple[float, int],
                later: tuple[float, int]) -> list[tuple[list[str], list[str]]]:
    """Spread the carried copies over device calls in the order of the rows that need them, each row given as its
    name and its copies' (path, MiB): the first call has `first` (MiB, carry paths) free beside the tree, each later
    one `later`. Returns each call's copies and the rows that join in it: each row in the first call by which it
    and every row before it have all their copies (a warm machine keeps what earlier calls carried)."""
    calls: list[tuple[list[str], list[str]]] = [([], [])]
    mib, paths = first
    sent: set[str] = set()
    for name, copies in rows:
        for path, size in copies:
            if path in sent:  # rows that share a run share its copy
                continue
            if size > mib or paths < 1:
                if size > later[0]:
                    raise UserError(f"{path} ({size:.1f} MiB) fits in no call beside the tree ({later[0]:.1f} MiB "
                                    "free): park it (--keep fewer rows) and train its row on a later machine")
                calls.append(([], []))
                mib, paths = later
            calls[-1][0].append(path)
            mib, paths, sent = mib - size, paths - 1, sent | {path}
        calls[-1][1].append(name)
    return calls


def checkout_top(repo: str | Path) -> Path:
    """The top folder of the git checkout that holds `repo`."""
    return Path(_git(Path(repo), "rev-parse", "--show-toplevel"))


def travelling_mib(repo: str | Path) -> float:
    """What every device call carries of this checkout: its tracked files and the untracked ones git does not
    ignore, in MiB."""
    top = checkout_top(repo)
    listed = _git(top, "ls-files", "-z", "--cached", "--others", "--exclude-standard", text=False)
    files = {top / f.decode() for f in listed.split(b"\0") if f}
    return mib(f for f in files if f.is_file() or f.is_symlink())


def mib(files: Iterable[Path]) -> float:
    """The files' size in MiB, a link's own (a link travels as one)."""
    return sum(f.lstat().st_size for f in files) / 2**20
