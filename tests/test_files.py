"""Files that readers take as finished once they exist: checkpoints, resumable results, parked records."""

from __future__ import annotations

from pathlib import Path

import pytest

from warpadv.files import torch_save_whole, write_whole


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


def test_a_torch_checkpoint_saved_whole_loads_back(tmp_path: Path) -> None:
    import torch

    path = tmp_path / "model_3.pt"
    torch_save_whole(path, {"iter": 3, "w": torch.arange(4.0)})
    loaded = torch.load(path, weights_only=False)
    assert loaded["iter"] == 3 and torch.equal(loaded["w"], torch.arange(4.0))
    assert not path.with_name("model_3.pt.partial").exists()
