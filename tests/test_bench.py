"""The solver settings reach mujoco_warp, the solver-load log counts what the solver used, and the
bench's replay rows replay what they recorded."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from warpadv.evaluation import bench
from warpadv.evaluation.bench import FACTORS, graph_tf32_rate, raw_physics_rate, record_actions
from warpadv.simulation.config import EnvCfg, SolverCfg
from warpadv.simulation.env import Go2Env
from warpadv.tasks import LocomotionTask

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def env() -> Go2Env:
    return Go2Env(EnvCfg(), 3, device="cpu", seed=2)


def test_solver_settings_reach_mujoco_warp() -> None:
    cfg = SolverCfg(nconmax=20, njmax=100, iterations=7, ls_iterations=3, tolerance=1e-5, cone="elliptic",
                    impratio=4.0)
    e = Go2Env(EnvCfg(solver=cfg), 2, device="cpu")
    opt, data = e.solver.mjw_model.opt, e.solver.mjw_data
    assert (opt.iterations, opt.ls_iterations, opt.cone) == (7, 3, 1)  # mjCONE_ELLIPTIC
    assert opt.tolerance.numpy()[0] == pytest.approx(1e-5)
    assert np.allclose(opt.impratio_invsqrt.numpy(), 0.5)
    assert (data.njmax, data.naconmax) == (100, 40)  # nconmax is per world


def test_default_solver_keeps_the_asset_options(env: Go2Env) -> None:
    opt = env.solver.mjw_model.opt
    assert (opt.iterations, opt.ls_iterations, opt.cone) == (100, 50, 0)  # MuJoCo's defaults, pyramidal
    assert np.allclose(opt.impratio_invsqrt.numpy(), 0.1)  # assets/go2.xml: impratio 100


def test_solver_load_counts_contacts_and_rows_per_world(env: Go2Env) -> None:
    for _ in range(40):  # 0.8 s: landed from the spawn height
        env.step(torch.zeros(3, 12))
    d = env.solver.mjw_data
    world = d.contact.worldid.numpy()[: int(d.nacon.numpy()[0])]
    per_world = np.bincount(world, minlength=3)
    assert per_world.min() >= 4  # a standing robot has four feet down
    assert env.solver_load.contacts_per_world().tolist() == per_world.tolist()
    log = env.solver_load.log()
    assert log["/env/max_contacts"].item() == per_world.max()
    assert log["/env/max_constraint_rows"].item() == d.nefc.numpy().max() > 0
    assert log["/env/contact_overflow_worlds"].item() == 0


def test_raw_physics_replays_the_recorded_joint_targets(env: Go2Env) -> None:
    actions = record_actions(env, lambda obs: torch.full((3, 12), 0.5), 2)
    assert actions.shape == (2, 3, 12) and torch.all(actions == 0.5)
    assert raw_physics_rate(env, 2, actions) > 0
    assert torch.allclose(env.joint_target[:, 7:], env.default_q + 0.25 * 0.5)


def test_every_factor_is_a_solver_setting() -> None:
    for overrides in FACTORS.values():
        SolverCfg(**overrides)


def test_unknown_factor_fails_in_one_line() -> None:
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench.py"), "--factors", "warp_speed"],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode != 0
    assert r.stderr.strip().splitlines()[-1].startswith("error: unknown factor variant warp_speed")


def test_a_failed_capture_leaves_a_line_and_the_precision(monkeypatch) -> None:
    """The graph + TF32 row reports what stopped it, instead of taking the later rows down, and sets TF32 back."""
    before = torch.backends.cuda.matmul.fp32_precision

    def capture_fails(task, env, iterations):
        assert task.ppo.cuda_graph and task.ppo.tf32
        torch.backends.cuda.matmul.fp32_precision = "tf32"
        raise RuntimeError("CUDA error: operation not permitted when stream is capturing\nmore")

    monkeypatch.setattr(bench, "train_rate", capture_fails)
    assert graph_tf32_rate(LocomotionTask(), None, 1) == (
        "failed: CUDA error: operation not permitted when stream is capturing")
    assert torch.backends.cuda.matmul.fp32_precision == before
