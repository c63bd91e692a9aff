"""Warp's CUDA kernel cache, built ahead of time on a CPU machine, so that a fresh GPU machine skips the compile.

A fresh device machine compiles Newton's, mujoco_warp's and our kernels before its first step (about 70 s for
Stage I and 2 minutes for Stage II on an H100), and the cache that a machine brings back is lost with it. Warp
keys a module's cache folder by a hash that does not depend on the device (CPU objects and CUDA binaries share
the folder), and its NVRTC compiles CUDA code without a GPU. So a CPU run of the campaign's stages records every
module it loads, with the block size the same launch takes on CUDA, and compiles each for the GPU's architecture
at the state it was loaded in. A module that branches on the device (some of mujoco_warp's solver kernels) is
missed and compiles on the GPU as before; a cache that misses costs nothing but its travel.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import tarfile
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import warp as wp

from ..errors import UserError
from . import experiments

CUDA_DEFAULT_BLOCK_DIM = 256
"""What a CUDA launch that names no block_dim gets (warp's `_resolve_launch_block_dim`)."""
DEVICE_ARCHS = (90,)
"""The H100's and the H200's compute capability: sm_90."""
WORKLOAD_FLAGS = ("--device", "cpu", "--num-envs", "2", "--iterations", "1")
"""Each row's stages as the recording trains them: every module loads in the first iteration, and the env count
changes one broadphase kernel alone (specialised on per-world model arrays), which the GPU then compiles (1 s)."""
MODULE_NEUTRAL_FLAGS = ("--attack.attacked-fraction",)
"""Row flags (each with a value) that load no other module: the attacked envs are a torch mask."""


@dataclass
class CudaBuilds:
    """What a recording compiled: (module name, CUDA block_dim, arch) -> seconds, and the modules already cached."""

    compiled: dict[tuple[str, int, int], float] = field(default_factory=dict)
    cached: set[tuple[str, int, int]] = field(default_factory=set)
    failed: dict[tuple[str, int, int], str] = field(default_factory=dict)
    cpu_only: set[str] = field(default_factory=set)
    """Modules a CPU launch asked one thread a block of: code that branches on the device, whose GPU size is unknown."""

    def variants(self) -> set[tuple[str, int, int]]:
        return set(self.compiled) | self.cached

    def line(self) -> str:
        return (f"{len(self.compiled)} CUDA module variants compiled in {sum(self.compiled.values()):.0f} s, "
                f"{len(self.cached)} cached already, {len(self.failed)} failed, {len(self.cpu_only)} left to the GPU "
                "(a CPU-only block size)")


def _cuda_block_dim(requested: int | None) -> int:
    return requested if requested is not None and requested > 0 else CUDA_DEFAULT_BLOCK_DIM


@contextlib.contextmanager
def record_cuda_builds(archs: tuple[int, ...] = DEVICE_ARCHS) -> Iterator[CudaBuilds]:
    """Within the block, every module that a CPU launch loads is compiled for each CUDA arch too, as a cubin (what
    Warp loads where the driver is older than its toolkit, 13.4), into Warp's kernel cache, with the block size that
    the launch asks of a GPU (the CPU runs one thread a block)."""
    from warp._src import context

    if wp.config.enable_cpu_blocks:  # CPU variants of a GPU's block size would share its folder and its .meta
        raise UserError("kernel-cache needs warp.config.enable_cpu_blocks off: it keeps CPU and GPU variants apart")
    builds, local = CudaBuilds(), threading.local()
    launch, launch_tiled, load = context.launch, context.launch_tiled, context.Module.load

    def asking(fn):
        def wrapped(*args, **kwargs):  # the outermost launch's request: launch_tiled calls launch, resolved
            outer = not hasattr(local, "block_dim")
            if outer:
                local.block_dim = kwargs.get("block_dim")
            try:
                return fn(*args, **kwargs)
            finally:
                if outer:
                    del local.block_dim
        return wrapped

    def loading(module, device, block_dim=None, *args, **kwargs):
        exec_ = load(module, device, block_dim, *args, **kwargs)
        if context.runtime.get_device(device).is_cpu:
            bd = _cuda_block_dim(local.block_dim if hasattr(local, "block_dim") else module.options["block_dim"])
            if bd == 1:  # asked for the CPU alone (`dim_block = 1` in a device branch): its GPU size is unknown
                builds.cpu_only.add(module.name)
                return exec_
            for arch in archs:
                key = (module.name, bd, arch)
                start = time.perf_counter()
                try:
                    module.get_module_hash(bd)  # hashes this variant as a GPU load would
                    key = (module.get_module_identifier(bd), bd, arch)
                    if key in builds.compiled or key in builds.cached or key in builds.failed:
                        continue
                    done = module._compile(None, output_arch=arch, use_ptx=False, options=module.resolved_options[bd])
                except Exception as e:  # noqa: BLE001 -- a module that fails here compiles on the GPU as before
                    builds.failed[key] = f"{type(e).__name__}: {e}"
                    continue
                if done:
                    builds.compiled[key] = time.perf_counter() - start
                else:
                    builds.cached.add(key)
        return exec_

    wp.init()
    context.launch, context.launch_tiled = asking(launch), asking(launch_tiled)
    wp.launch, wp.launch_tiled = context.launch, context.launch_tiled
    context.Module.load = loading
    try:
        yield builds
    finally:
        context.launch, context.launch_tiled, context.Module.load = launch, launch_tiled, load
        wp.launch, wp.launch_tiled = launch, launch_tiled


def pack(builds: CudaBuilds, out: str | Path, cache_dir: str | Path | None = None) -> int:
    """Tar the recorded CUDA variants (binary and metadata) as the device unpacks `.warpcache.tgz`: `tar -xzf
    .warpcache.tgz -C ~/.cache` puts them in warp/<version>/<module>/, Warp's default cache. Returns the files."""
    cache_dir = Path(cache_dir or wp.config.kernel_cache_dir)
    files = []
    for name, _, arch in sorted(builds.variants()):
        folder = cache_dir / name
        files += [p for p in (folder / f"{name}.sm{arch}.cubin", folder / f"{name}.meta") if p.is_file()]
    files = list(dict.fromkeys(files))
    with tarfile.open(out, "w:gz") as tar:
        for p in files:  # the device's Warp reads ~/.cache/warp/<its version>, wherever this cache lives
            tar.add(p, arcname=f"warp/{wp.config.version}/{p.parent.name}/{p.name}")
    return len(files)


def _module_key(row) -> tuple:
    """What decides the modules a row's stages load: its adversary and finetune flags, less MODULE_NEUTRAL_FLAGS."""
    if row.finetune is None:
        return row.adversary, None
    flags = list(row.finetune)
    for name in MODULE_NEUTRAL_FLAGS:
        flags = experiments.without_flag(flags, name)
    return row.adversary, tuple(flags)


def workload_rows(tables: Sequence[str]) -> tuple[list[tuple[str, str]], dict[tuple[str, str], tuple[str, str]]]:
    """The (table, row) pairs `build` trains, in the tables' order, and each row it leaves out -> the one before it
    whose stages load the same modules (the share rows: their table5 row's, or each other's)."""
    trained, skipped, first = [], {}, {}
    for t in tables:
        for name, r in experiments.TABLES[t].items():
            if (same := first.setdefault(_module_key(r), (t, name))) != (t, name):
                skipped[(t, name)] = same
            else:
                trained.append((t, name))
    return trained, skipped


def build(out: str | Path = ".warpcache.tgz", tables: Sequence[str] = (), archs: tuple[int, ...] = DEVICE_ARCHS
          ) -> CudaBuilds:
    """Train every row of the tables (default all) for one iteration at 2 envs on the CPU, in a scratch root, but
    those whose modules a row before them loaded (`workload_rows`), and run a tiny evaluation report, recording each
    module's CUDA build; then pack the cache into `out`. The runs' console is dropped with the scratch root: one
    line a row on stderr says how far it is."""
    from ..evaluation.budget import TINY
    from ..evaluation.report import report
    from ..policies.frozen import SHIPPED

    tables = tuple(tables) or tuple(experiments.TABLES)
    if unknown := [t for t in tables if t not in experiments.TABLES]:
        raise UserError(f"kernel-cache --tables {' '.join(unknown)}: choose from {', '.join(experiments.TABLES)}")
    if not Path(out).resolve().parent.is_dir():
        raise UserError(f"kernel-cache --out {out}: its folder does not exist; give a path in an existing folder")
    start = time.perf_counter()
    rows, skipped = workload_rows(tables)
    if skipped:
        print("left out, their modules loaded by an earlier row: " + ", ".join(
            f"{t} {name} ({' '.join(same)})" for (t, name), same in skipped.items()), file=sys.stderr)
    with tempfile.TemporaryDirectory() as scratch, record_cuda_builds(archs) as builds:
        jobs = [(f"{t} {name}", lambda t=t, name=name: experiments.run(t, name, root=Path(scratch) / "campaign",
                                                                       flags=WORKLOAD_FLAGS))
                for t, name in rows]
        # the evaluation's envs (pushes, stairs, tracking) against the shipped policies
        jobs.append(("report", lambda: report(
            {"walker": SHIPPED["victim"]}, Path(scratch) / "report", adversary=SHIPPED["adversary"],
            budget=dataclasses.replace(TINY, sim2sim_trials=0))))
        with open(Path(scratch) / "console.log", "w") as log:
            for i, (label, job) in enumerate(jobs, 1):
                with contextlib.redirect_stdout(log):
                    job()
                print(f"[{i}/{len(jobs)}] {label}: {len(builds.variants())} variants, "
                      f"{time.perf_counter() - start:.0f} s", file=sys.stderr)
    files = pack(builds, out)
    print(f"{builds.line()}; {files} files in {out} ({Path(out).stat().st_size / 1e6:.1f} MB), "
          f"{time.perf_counter() - start:.0f} s in all", file=sys.stderr)
    return builds
