"""The GPU's kernel cache built on the CPU (warpadv/campaign/kernel_cache.py): each module a CPU launch loads is
compiled for sm_90 where a CUDA load of the same launch looks for it."""

from __future__ import annotations

import tarfile
from pathlib import Path

import pytest
import warp as wp

from warpadv.campaign import kernel_cache


@wp.kernel(module="unique")
def _double(a: wp.array(dtype=float)):
    i = wp.tid()
    a[i] = 2.0 * a[i]


@wp.kernel(module="unique")
def _mark_tiled(a: wp.array(dtype=float)):
    i, lane = wp.tid()
    if lane == 0:
        a[i] = 1.0


@wp.kernel(module="unique")
def _cpu_branch(a: wp.array(dtype=float)):
    i = wp.tid()
    a[i] = 3.0


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A kernel cache of its own, as Warp resolves one (a GPU compile re-resolves the path it does not remember)."""
    from warp._src import build

    path = tmp_path.resolve() / wp.__version__
    path.mkdir()
    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(path))
    monkeypatch.setattr(build, "_resolved_kernel_cache_dir", str(path))
    return path


def _binary(cache: Path, kernel, block_dim: int) -> Path:
    """Where a CUDA load of `kernel` at `block_dim` on an sm_90 GPU looks for its binary (Module.load)."""
    name = kernel.module.get_module_identifier(block_dim)
    return cache / name / f"{name}.sm90.cubin"


def test_each_cpu_launch_leaves_the_binary_a_gpu_launch_loads(cache: Path):
    a = wp.zeros(4, dtype=float, device="cpu")
    launch = wp.launch
    with kernel_cache.record_cuda_builds() as builds:
        wp.launch(_double, dim=4, inputs=[a], device="cpu")
        wp.launch(_double, dim=4, inputs=[a], device="cpu")  # a second launch compiles nothing more
        wp.launch_tiled(_mark_tiled, dim=[4], inputs=[a], block_dim=64, device="cpu")
        wp.launch(_cpu_branch, dim=4, inputs=[a], block_dim=1, device="cpu")
    assert wp.launch is launch  # the recording leaves Warp as it found it
    assert a.numpy().tolist() == [3.0] * 4  # the CPU ran every launch

    double, tiled = _binary(cache, _double, 256), _binary(cache, _mark_tiled, 64)
    for path in (double, tiled):
        assert path.read_bytes()[:4] == b"\x7fELF"  # a CUDA binary
        assert path.with_name(path.name.replace(".sm90.cubin", ".meta")).is_file()
    # launch_tiled asked the GPU for 64 threads a block: the CPU's one-thread variant is not what it loads
    assert not _binary(cache, _mark_tiled, 256).exists() and not _binary(cache, _mark_tiled, 1).exists()
    assert {(n, bd) for n, bd, _ in builds.compiled} == {(double.parent.name, 256), (tiled.parent.name, 64)}
    assert builds.cpu_only == {_cpu_branch.module.name} and not builds.failed
    # Warp's own ahead-of-time compile names the same file for the default block size
    assert wp.compile_aot_module(_double.module, arch=90) == [double]


def test_pack_holds_the_recorded_variants_as_the_device_unpacks_them(cache: Path, tmp_path: Path):
    a = wp.zeros(4, dtype=float, device="cpu")
    with kernel_cache.record_cuda_builds() as builds:
        wp.launch(_double, dim=4, inputs=[a], device="cpu")
    with kernel_cache.record_cuda_builds() as again:  # already in the cache: counted, not compiled
        wp.launch(_double, dim=4, inputs=[a], device="cpu")
    assert again.cached == set(builds.compiled) and not again.compiled
    out = tmp_path / "warpcache.tgz"
    assert kernel_cache.pack(again, out) == 2
    name = _double.module.get_module_identifier(256)
    with tarfile.open(out) as tar:  # no CPU object, no source: a GPU needs the binary and its metadata
        assert sorted(tar.getnames()) == [f"warp/{wp.__version__}/{name}/{name}.meta",
                                          f"warp/{wp.__version__}/{name}/{name}.sm90.cubin"]
