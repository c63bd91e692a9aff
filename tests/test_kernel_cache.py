"""The GPU's kernel cache built on the CPU (warpadv/campaign/kernel_cache.py): each module a CPU launch loads is
compiled for sm_90 where a CUDA load of the same launch looks for it."""

from __future__ import annotations

import tarfile
from pathlib import Path
from types import SimpleNamespace

import pytest
import warp as wp

from warpadv.campaign import experiments, kernel_cache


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

    wp.init()  # first: an init inside the test would set the paths that the monkeypatch then puts back to None
    path = tmp_path.resolve() / wp.__version__
    path.mkdir()
    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(path))
    monkeypatch.setattr(build, "_resolved_kernel_cache_dir", str(path))
    return path


def _h100(driver: tuple[int, int]):
    """A CUDA device as Warp sees an H100 (sm_90) under `driver`, for Warp's own naming of what a load looks for."""
    from warp._src import context

    device = object.__new__(context.Device)
    device.ordinal, device.arch, device.alias, device.is_cubin_supported = 0, 90, "cuda:0", True
    device.runtime = SimpleNamespace(driver_version=driver, toolkit_version=context.runtime.toolkit_version)
    return device


def _binary(cache: Path, kernel, block_dim: int, driver: tuple[int, int] = (13, 0)) -> Path:
    """Where Module.load of `kernel` at `block_dim` on an H100 looks for its binary: the driver of 2026-12-17's
    machines (13.0) is older than Warp's toolkit (13.4), so Warp loads a cubin."""
    name = kernel.module.get_module_identifier(block_dim)
    return cache / name / kernel.module._get_compile_output_name(_h100(driver), block_dim=block_dim)


def _warp_entry_points() -> tuple:
    from warp._src import context

    return wp.launch, wp.launch_tiled, context.launch, context.launch_tiled, context.Module.load


def test_each_cpu_launch_leaves_the_binary_a_gpu_launch_loads(cache: Path):
    a = wp.zeros(4, dtype=float, device="cpu")
    untouched = _warp_entry_points()
    with kernel_cache.record_cuda_builds() as builds:
        wp.launch(_double, dim=4, inputs=[a], device="cpu")
        wp.launch(_double, dim=4, inputs=[a], device="cpu")  # a second launch compiles nothing more
        wp.launch_tiled(_mark_tiled, dim=[4], inputs=[a], block_dim=64, device="cpu")
        wp.launch(_cpu_branch, dim=4, inputs=[a], block_dim=1, device="cpu")
    assert _warp_entry_points() == untouched  # the recording leaves Warp as it found it
    assert a.numpy().tolist() == [3.0] * 4  # the CPU ran every launch
    assert not builds.cached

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
    # a driver as new as the toolkit would load PTX instead: the cache then misses (and the GPU compiles)
    assert _binary(cache, _double, 256, driver=(13, 4)).suffix == ".ptx"


def test_a_failing_workload_leaves_warp_as_it_found_it(cache: Path):
    untouched = _warp_entry_points()
    with pytest.raises(ValueError, match="workload"), kernel_cache.record_cuda_builds():
        raise ValueError("the workload failed")
    assert _warp_entry_points() == untouched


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


def test_rows_that_load_an_earlier_rows_modules_are_trained_once():
    """A share row loads its table5 row's modules (the attacked share is a torch mask), and the memory MLP rows are
    table4's: the cache trains each module set once."""
    trained, skipped = kernel_cache.workload_rows(("table5", "table4", "memory", "share"))
    assert skipped == {("memory", "mlp_full"): ("table4", "full"),
                       ("memory", "mlp_no_air_time"): ("table4", "no_air_time"),
                       ("share", "ours_half"): ("table5", "ours"), ("share", "ours_5pct"): ("table5", "ours"),
                       ("share", "no_stochastic_half"): ("table5", "no_stochastic"),
                       ("share", "no_privileged_half"): ("table5", "no_privileged"),
                       ("share", "no_rnd_half"): ("table5", "no_rnd")}
    assert len(trained) + len(skipped) == sum(len(experiments.TABLES[t]) for t in experiments.TABLES)
    trained, skipped = kernel_cache.workload_rows(("share",))  # alone, they train: 5% as half
    assert [name for _, name in trained] == ["ours_half", "no_stochastic_half", "no_privileged_half", "no_rnd_half"]
    assert skipped == {("share", "ours_5pct"): ("share", "ours_half")}
