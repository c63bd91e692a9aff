"""Files that readers take as finished once they exist, written whole or not at all."""

from __future__ import annotations

import io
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


def torch_save_whole(path: str | Path, obj: object) -> None:
    """`torch.save` into `path`, whole or not at all (`write_whole`)."""
    import torch  # here: what only writes records loads no torch

    buffer = io.BytesIO()
    torch.save(obj, buffer)
    write_whole(path, buffer.getvalue())
