"""Files that readers take as finished once they exist, written whole or not at all."""

from __future__ import annotations

from pathlib import Path


def write_whole(path: str | Path, data: bytes | str) -> None:
    """Write `data` to `path` by way of PATH.partial, renamed into place: a kill mid-way leaves the .partial and
    the file as it was, never a torn file that reads as kept (a checkpoint, a resumable result)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    if isinstance(data, bytes):
        partial.write_bytes(data)
    else:
        partial.write_text(data)
    partial.replace(path)
