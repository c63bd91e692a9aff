"""Files that readers take as finished once they exist: checkpoints, resumable results, parked records."""

from __future__ import annotations

from pathlib import Path

import pytest

from warpadv.files import write_whole


def test_a_write_killed_midway_leaves_the_file_as_it_was(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path, partial = tmp_path / "run" / "results.json", tmp_path / "run" / "results.json.partial"
    write_whole(path, "kept")  # its folder made
    real = Path.write_bytes

    def killed(self: Path, data: bytes) -> int:
        real(self, data[:3])
        raise KeyboardInterrupt

    monkeypatch.setattr(Path, "write_bytes", killed)
    with pytest.raises(KeyboardInterrupt):
        write_whole(path, b"a newer checkpoint")
    assert path.read_text() == "kept" and partial.read_bytes() == b"a n"
    monkeypatch.undo()
    write_whole(path, b"a newer checkpoint")
    assert path.read_bytes() == b"a newer checkpoint" and not partial.exists()
