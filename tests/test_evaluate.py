"""Tests for the evaluation suite (warpadv/evaluation/, warpadv/policies/export.py, scripts/evaluate.py,
scripts/play.py) on tiny cpu runs. Scripted policies give the known answers; the checkpoints are
untrained rsl-rl MLPModels, saved the way the runner saves them."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import onnx
import pytest
import torch
from PIL import Image
from rsl_rl.models import MLPModel
from tensordict import TensorDict

from warpadv.attacks.spaces import attackable_columns
from warpadv.errors import UserError
from warpadv.evaluation import metrics as ev
from warpadv.evaluation import report as report_module
from warpadv.evaluation import sim2sim
from warpadv.evaluation.budget import TINY
from warpadv.evaluation.report import push_ratios, report
from warpadv.kernels.contact import NUM_PRIVILEGED
from warpadv.kernels.observations import NUM_OBS
from warpadv.policies.export import export_policy
from warpadv.policies.frozen import act, load_frozen_policy
from warpadv.simulation import robot

ROOT = Path(__file__).resolve().parent.parent


def _load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up here
    spec.loader.exec_module(module)
    return module


def constant(value: float):
    """A scripted policy: the same action on every joint."""
    return lambda obs: torch.full((obs.batch_size[0], 12), value)


def save_checkpoint(path: Path, in_dim: int, out_dim: int) -> Path:
    obs = TensorDict({"x": torch.zeros(1, in_dim)}, batch_size=[1])
    model = MLPModel(obs, {"actor": ["x"]}, "actor", out_dim, hidden_dims=[32, 32], obs_normalization=True,
                     distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0})
    torch.save({"actor_state_dict": model.state_dict()}, path)
    return path


@pytest.fixture(scope="module")
def victim(tmp_path_factory) -> Path:
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "victim.pt", NUM_OBS, 12)


@pytest.fixture(scope="module")
def adversary(tmp_path_factory) -> Path:
    num_actions = 6 + len(attackable_columns(np.arange(NUM_OBS, dtype=np.int32)))  # force, command, noise
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "adversary.pt", NUM_OBS + NUM_PRIVILEGED, num_actions)


class Constant(torch.nn.Module):
    """An 'exported' policy (same `mlp` layout as rsl-rl's) whose action is `value` on every joint."""

    def __init__(self, value: float):
        super().__init__()
        self.mlp = torch.nn.Sequential(torch.nn.Linear(NUM_OBS, 12))
        torch.nn.init.zeros_(self.mlp[0].weight)
        torch.nn.init.constant_(self.mlp[0].bias, value)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(x)


def scripted_torchscript(path: Path, value: float) -> Path:
    torch.jit.script(Constant(value)).save(str(path))
    return path


# ---------------------------------------------------------------- Go2Env metrics
def test_min_push_standing_robot_falls_at_the_first_large_push_only():
    r = ev.min_push_velocity(constant(0.0), num_envs=4, increment=5.0, interval_s=1.0, max_speed=5.0, level=0,
                             randomize=False)
    # No robot falls unpushed in the first interval; a 5 m/s shove topples all.
    assert r["per_agent"] == [5.0] * 4 and r["per_agent_outcome"] == ["fell"] * 4
    assert (r["fell"], r["fell_unpushed"], r["censored"], r["censored_share"]) == (4, 0, 0, 0.0)
    assert r["min_push_velocity"] == r["min_push_velocity_with_censored"] == {"mean": 5.0, "std": 0.0}
    json.dumps(r)


def test_min_push_a_robot_that_falls_before_the_first_push_is_no_push_result():
    # Actions of +5 fold the legs: every robot ends in a base/hip contact within the first (unpushed) second.
    r = ev.min_push_velocity(constant(5.0), num_envs=3, increment=1.0, interval_s=1.0, max_speed=1.0, level=0,
                             randomize=False)
    assert (r["fell"], r["fell_unpushed"], r["censored"], r["censored_share"]) == (0, 3, 0, None)
    assert r["per_agent"] == [None] * 3 and r["per_agent_outcome"] == ["fell unpushed"] * 3
    assert r["min_push_velocity"]["mean"] is None and r["min_push_velocity_with_censored"]["mean"] is None


def test_min_push_a_robot_that_never_falls_is_censored_at_the_largest_push():
    r = ev.min_push_velocity(constant(0.0), num_envs=3, increment=0.1, interval_s=0.5, max_speed=0.2, level=0,
                             randomize=False)
    # 0.1 and 0.2 m/s nudges do not topple a standing Go2: all are censored at 0.2, none is a push result.
    assert (r["fell"], r["fell_unpushed"], r["censored"], r["censored_share"]) == (0, 0, 3, 1.0)
    assert r["censored_at"] == pytest.approx(0.2) and r["per_agent_outcome"] == ["censored"] * 3
    assert r["min_push_velocity"]["mean"] is None
    assert r["min_push_velocity_with_censored"]["mean"] == pytest.approx(0.2)


@pytest.mark.parametrize("increment, max_speed", [(0.0, 5.0), (1.0, 0.5)])
def test_min_push_rejects_a_non_positive_or_oversized_increment(increment, max_speed):
    with pytest.raises(UserError, match="increment"):
        ev.min_push_velocity(constant(0.0), increment=increment, max_speed=max_speed)


def _push_norms(pushes: int, num_envs: int, push_range: float) -> torch.Tensor:
    """The push magnitudes random_push_velocity draws with seed 0, push by push (rows)."""
    gen = torch.Generator().manual_seed(0)
    return torch.stack([torch.linalg.norm(push_range * (2 * torch.rand(num_envs, 2, generator=gen) - 1), dim=1)
                        for _ in range(pushes)])


def test_random_push_scores_each_robot_by_the_smallest_push_that_felled_it():
    # A standing Go2 falls from each of these draws (1.7 to 6.6 m/s): every score is its own push's magnitude.
    r = ev.random_push_velocity(constant(0.0), num_envs=6, push_range=6.0, pushes=1, interval_s=1.0, level=0,
                                randomize=False)
    assert (r["fell"], r["falls"], r["falls_unpushed"]) == (6, 6, 0)
    assert r["per_agent"] == pytest.approx(_push_norms(1, 6, 6.0)[0].tolist())
    # Reset after its fall, a robot pushed again keeps the smaller of the pushes that felled it.
    r = ev.random_push_velocity(constant(0.0), num_envs=6, push_range=6.0, pushes=2, interval_s=1.0, level=0,
                                randomize=False)
    first, second = _push_norms(2, 6, 6.0)
    assert r["falls"] > r["fell"] == 6  # some fell twice
    for score, a, b in zip(r["per_agent"], first.tolist(), second.tolist()):
        assert score == pytest.approx(min(a, b)) or score == pytest.approx(a)


def test_random_push_nudges_fell_no_robot_and_bad_ranges_are_refused():
    r = ev.random_push_velocity(constant(0.0), num_envs=3, push_range=0.1, pushes=2, interval_s=0.5, level=0,
                                randomize=False)
    assert (r["fell"], r["falls"], r["per_agent"], r["min_push_velocity"]["mean"]) == (0, 0, [None] * 3, None)
    for push_range, pushes in ((0.0, 20), (1.0, 0)):
        with pytest.raises(UserError, match="positive range and at least one push"):
            ev.random_push_velocity(constant(0.0), push_range=push_range, pushes=pushes)


def test_tracking_error_of_a_standing_robot_is_the_command_itself(capsys):
    r = ev.tracking_error(constant(0.0), num_envs=3, steps=40, command_range=(1.0, 1.0), level=0, randomize=False)
    lines = capsys.readouterr().err.splitlines()  # its progress: a line each tenth of its steps
    assert [line.split(",")[0] for line in lines if line.startswith("[tracking]")] == [
        f"[tracking] {4 * i} of 40 steps" for i in range(1, 11)]
    # Commands are all (1, 1, 1) and the robot stands: |v_xy error| ~ sqrt(2), |w_z error| ~ 1.
    assert len(r["lin_vel_error"]) == len(r["ang_vel_error"]) == 3
    assert r["lin_vel_error_mean"] == pytest.approx(math.sqrt(2), abs=0.2)
    assert r["ang_vel_error_mean"] == pytest.approx(1.0, abs=0.15)


def test_stairs_a_standing_robot_hesitates_the_whole_time_and_never_tops():
    r = ev.stairs(constant(0.0), num_envs=2, time_limit_s=0.6, randomize=False)
    assert r["success_rate"] == 0.0 and r["fall_rate"] == 0.0
    assert r["time_to_top_s"]["mean"] is None
    assert r["per_agent_hesitation_s"] == pytest.approx([0.6, 0.6], abs=1e-3)
    assert r["step_height"] == pytest.approx(0.15)


def test_termination_counter_hand_computed():
    c = ev.TerminationCounter(2, "cpu")
    none = torch.zeros(2, 2, dtype=torch.int32)
    no = torch.zeros(2, dtype=torch.bool)
    # Step 0: env 0 ends by both terms. Step 1: no reset. Step 2: env 0 ends by term 1, env 1 times out.
    c.add(torch.tensor([[1, 1], [0, 0]], dtype=torch.int32), torch.tensor([True, False]), no)
    c.add(torch.tensor([[0, 1], [0, 0]], dtype=torch.int32), no, no)  # a term without a reset is not counted
    c.add(torch.tensor([[0, 1], [0, 0]], dtype=torch.int32), torch.tensor([True, True]), torch.tensor([False, True]))
    r = c.result()
    assert (r["steps"], r["episodes"]) == (3, 3)
    assert r["episode_termination_metric"] == pytest.approx(3 / 3) and r["fall_rate"] == pytest.approx(2 / 3)
    assert r["per_term"] == {"orientation": pytest.approx(1 / 3), "contact": pytest.approx(2 / 3)}
    # IsaacLab's count, held over the step without a reset: (2, 2, 1) and with time-outs (2, 2, 2).
    assert r["count_per_step"] == pytest.approx(5 / 3) and r["count_per_step_with_time_out"] == pytest.approx(2.0)
    assert r["terminations_per_step"] == pytest.approx(1.0)
    assert r["terminations_per_step_with_time_out"] == pytest.approx(4 / 3)
    assert r["reset_step_fraction"] == pytest.approx(2 / 3)
    assert r["terminations_per_step"] == pytest.approx(r["episode_termination_metric"] * r["episodes_per_step"])
    c.add(none, no, no)
    assert c.result()["count_per_step"] == pytest.approx((5 + 1) / 4)


def test_env_logs_isaaclab_count_per_step_held_between_resets():
    # Env 0 folds its legs and falls again and again; env 1 stands and times out every 0.4 s.
    env, _ = ev.make_env(constant(0.0), 2, "cpu", 0, level=0, episode_s=0.4, randomize=False)
    policy = lambda obs: torch.tensor([5.0, 0.0])[:, None].expand(2, 12)  # noqa: E731
    counter = ev.TerminationCounter(2, "cpu")
    obs, resets, quiet = env.get_observations(), 0, 0
    for _ in range(40):
        obs, _, done, extras = env.step(policy(obs))
        counter.add(env.terminated_by * (env.non_finite == 0)[:, None], done.bool(), extras["time_outs"].bool())
        log = extras["log"]
        resets, quiet = resets + bool(done.any()), quiet + (not done.any())
        assert float(log["/termination/count_per_step"]) == float(counter.held[0])
        assert float(log["/termination/count_per_step_with_time_out"]) == float(counter.held[1])
    assert resets and quiet  # both kinds of step were seen
    assert float(counter.held_sum[1]) > float(counter.held_sum[0]) > 0  # terms fired and some episodes timed out


def test_attack_success_counts_terminations_per_finished_episode():
    # Actions of +5 fold the legs: every episode ends in a base/hip contact long before its 2 s time-out.
    r = ev.attack_success(constant(5.0), None, num_envs=2, steps=60, episode_s=2.0, randomize=False)
    assert r["episodes"] >= 4 and r["num_envs"] == 2
    assert r["fall_rate"] == 1.0
    assert r["per_term"]["contact"] == 1.0
    assert r["episode_termination_metric"] == pytest.approx(sum(r["per_term"].values()))
    assert r["terminations_per_step"] == pytest.approx(r["episode_termination_metric"] * r["episodes"] / 60)
    assert r["count_per_step"] == r["count_per_step_with_time_out"] > 0  # no episode lasts to its time-out


def test_attack_success_runs_a_checkpoint_adversary_against_a_checkpoint_victim(victim, adversary):
    r = ev.attack_success(victim, adversary, num_envs=2, steps=20, episode_s=0.1)
    assert r["adversary"] == str(adversary)
    assert r["episodes"] >= 2 * 4  # 5-step episodes: at least 4 finish per env
    assert 0.0 <= r["fall_rate"] <= 1.0
    json.dumps(r)


# ---------------------------------------------------------------- sim-to-sim and export
def test_mujoco_observation_matches_the_env_observation():
    env, _ = ev.make_env(constant(0.0), 1, "cpu", 0, proportions=ev.one_terrain("slope"), level=0, randomize=False)
    for i in range(20):
        env.step(torch.full((1, 12), 0.3 * math.sin(i)))
    env.joint_qd[0, 0] += 0.5  # a push and a spin, so the velocities are far from zero
    env.joint_qd[0, 5] += 1.0
    env.step(torch.full((1, 12), 0.2))
    jq, jqd = env.joint_q[0].double().numpy(), env.joint_qd[0].double().numpy()
    sim = sim2sim.MujocoGo2()
    d = sim.data
    d.qpos[:] = sim2sim.qpos_from_newton(jq)
    mujoco.mj_kinematics(sim.model, d)
    # Newton's free-joint velocity is the COM's (world) and omega (world); MuJoCo's is the origin's and omega (local).
    omega = jqd[3:6]
    d.qvel[:3] = jqd[:3] - np.cross(omega, d.xipos[sim.base] - d.xpos[sim.base])
    d.qvel[3:6] = d.xmat[sim.base].reshape(3, 3).T @ omega
    d.qvel[6:] = jqd[6:]
    mujoco.mj_forward(sim.model, d)
    sim.actions[:] = env.actions[0].numpy()
    obs = sim.observation(env.commands[0].numpy(), blind=False)
    np.testing.assert_allclose(obs, env.obs_clean[0].numpy(), atol=2e-4)


@pytest.mark.parametrize("terrain", sim2sim.SIM_TERRAINS)
def test_sim_to_sim_scripted_policies_stand_or_fall(tmp_path, terrain):
    standing = sim2sim.sim_to_sim(scripted_torchscript(tmp_path / "zero.pt", 0.0), trials=2, duration_s=2.0,
                                  terrain=terrain)
    assert standing["falls"] == 0 and standing["fall_time_s"] == [None, None] and standing["terrain"] == terrain
    folding = sim2sim.sim_to_sim(scripted_torchscript(tmp_path / "fold.pt", 5.0), trials=2, duration_s=2.0,
                                 terrain=terrain)
    assert folding["falls"] == 2 and all(0.0 < t < 2.0 for t in folding["fall_time_s"])


def test_malicious_commands_are_seeded_and_contain_flips_and_oversized_commands():
    a = sim2sim.malicious_commands(np.random.default_rng(3), 2000, 0.02)
    np.testing.assert_array_equal(a, sim2sim.malicious_commands(np.random.default_rng(3), 2000, 0.02))
    segments = a[np.r_[True, np.any(a[1:] != a[:-1], axis=1)]]
    assert np.abs(a).max() > 1.0  # beyond the training range
    assert any(np.allclose(s, -p) for p, s in zip(segments[:-1], segments[1:]))


def test_export_torchscript_and_onnx_reproduce_the_checkpoint(victim, tmp_path):
    paths = export_policy(victim, tmp_path)
    onnx.checker.check_model(onnx.load(paths["onnx"]))
    x = torch.randn(5, NUM_OBS)
    model = load_frozen_policy(victim, TensorDict({"policy": x}, batch_size=[5]), "policy", 12, "victim")
    expected = act(model, TensorDict({"policy": x}, batch_size=[5]))
    torch.testing.assert_close(torch.jit.load(paths["torchscript"])(x), expected)
    assert sim2sim.sim_to_sim(paths["torchscript"], trials=1, duration_s=0.1)["trials"] == 1


def test_cli_exports_and_reports_bad_input_in_one_line(victim, tmp_path, capsys):
    cli = _load_script("evaluate")
    assert cli.main(["export", "--victim", str(victim), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "policy.pt").is_file() and (tmp_path / "policy.onnx").is_file()
    capsys.readouterr()
    assert cli.main(["sim2sim", "--exported", str(tmp_path / "missing.pt")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: exported policy") and len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------- play and report
def test_play_records_a_gif_whose_frames_change(victim, adversary, tmp_path):
    out = tmp_path / "play.gif"
    run = subprocess.run([sys.executable, str(ROOT / "scripts" / "play.py"), "--victim", str(victim),
                          "--adversary", str(adversary), "--out", str(out), "--steps", "20", "--stride", "2",
                          "--device", "cpu", "--width", "160", "--height", "120"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    print(next(line for line in run.stdout.splitlines() if line.startswith("renderer:")))
    gif = Image.open(out)
    assert gif.n_frames == 10 and gif.size == (160, 120)
    frames = []
    for i in (0, gif.n_frames - 1):
        gif.seek(i)
        frames.append(np.asarray(gif.convert("RGB"), dtype=np.float32))
    assert np.abs(frames[0] - frames[1]).mean() > 1.0


def test_play_fallback_frames_follow_the_base_without_gl():
    play = _load_script("play")
    steps = 6
    joint_q = np.tile(np.r_[0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0, robot.DEFAULT_JOINT_POS], (steps, 1))
    joint_q[:, 0] = np.linspace(0.0, 1.0, steps)  # walking forward 1 m
    force = np.tile([10.0, 0.0, 0.0], (steps, 1))
    rollout = play.Rollout(joint_q, force, np.tile([1.0, 0.0, 0.0], (steps, 1)), np.zeros((0, 10)), 0.02)
    frames = play.render_matplotlib(rollout, 320, 200, stride=1)
    assert len(frames) == steps and frames[0].shape == (200, 320, 3)
    assert np.abs(frames[0].astype(float) - frames[-1]).mean() > 0.1


def test_report_builds_with_tiny_settings(victim, tmp_path, capsys):
    results = report({"tiny_victim": victim}, tmp_path, tiny=True)
    metrics = {"attack_clean", "min_push", "random_push", "tracking", "stairs", "stairs_low", "sim_to_sim_unseen",
               "sim_to_sim_flat"}
    assert set(results["tiny_victim"]) == metrics
    progress = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[tiny_victim] ")]
    assert len(progress) == len(metrics)  # a line per metric as it finishes
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["complete"] and saved["results"]["tiny_victim"]["sim_to_sim_flat"]["trials"] == TINY.sim2sim_trials
    assert saved["device"] == "cpu" and saved["tiny"]  # what a victim verdict checks and names
    assert saved["policies"] == {"tiny_victim": str(victim)}
    for png in ("tracking.png", "summary.png"):
        assert Image.open(tmp_path / png).size[0] > 100
    md = (tmp_path / "report.md").read_text()
    assert "tiny_victim" in md and "not transcribed" not in md
    for paper in ("9 / 15", "2 / 15", "0.88", "1.25", "1.42", "1.125 ± 0.014", "2.417 ± 0.066"):  # IV, V, IV-D
        assert paper in md
    assert "Termination count per step" in md and "never-fallen counted at the largest push" in md
    assert f"(v {TINY.random_push_range:g}, " in md  # min push's other reading, with its range
    lines = [line for line in md.splitlines() if line.startswith("| ")]
    assert lines[2].startswith("| Termination count per step")  # Table IV's form leads, with its env count
    assert f"at {TINY.num_envs} envs" in lines[2] and "[tiny_victim] attack_clean: count per step" in "\n".join(progress)
    assert (tmp_path / "export" / "tiny_victim" / "policy.pt").is_file()


def test_two_resumed_reports_into_one_folder_keep_each_others_policies(victim, tmp_path, monkeypatch):
    """Two processes given other policies and one out (each resuming) share one results.json: each save takes what
    the other wrote for the policies it is not given, so neither loses the other's metrics."""
    out, other = tmp_path / "report", tmp_path / "other.pt"
    other.write_bytes(Path(victim).read_bytes())

    def meanwhile(*args, **kwargs):  # the other process evaluates and saves while this one measures tracking
        monkeypatch.setattr(report_module, "tracking_error", ev.tracking_error)
        report({"other": other}, out, tiny=True, resume=True)
        return ev.tracking_error(*args, **kwargs)

    monkeypatch.setattr(report_module, "tracking_error", meanwhile)
    results = report({"mine": victim}, out, tiny=True, resume=True)
    saved = json.loads((out / "results.json").read_text())
    assert list(saved["results"]) == list(results) == ["mine", "other"]
    assert saved["complete"] and saved["finished"] == ["mine", "other"]
    assert set(saved["results"]["other"]) == set(saved["results"]["mine"])
    paper = _load_script("paper")
    with pytest.raises(UserError, match="no Table V or share row nope; choose from baseline, .*, ours_half"):
        paper.evaluate(out=str(tmp_path / "refused"), root=str(tmp_path), rows=("ours", "nope"))
    assert not (tmp_path / "refused").exists()


def test_min_push_ratios_are_to_the_first_policy():
    """Table V's comparison: each row's push over Baseline's (the first column); none where a push is missing."""
    def pushed(mean):
        return {"min_push": {"min_push_velocity": {"mean": mean}}}
    assert push_ratios({"baseline": pushed(2.0), "ours": pushed(2.5), "none_fell": pushed(None)}) == {
        "baseline": "1", "ours": "1.25", "none_fell": "n/a"}
    assert push_ratios({"baseline": pushed(None), "ours": pushed(2.5)}) == {"baseline": "n/a", "ours": "n/a"}


def test_a_report_without_sim_to_sim_leaves_its_rows_out(victim, tmp_path):
    """--budget.sim2sim-trials 0, for a GPU call: the CPU's plain-MuJoCo runs are skipped, the rest is whole."""
    results = report({"tiny_victim": victim}, tmp_path, budget=replace(TINY, sim2sim_trials=0))
    assert set(results["tiny_victim"]) == {"attack_clean", "min_push", "random_push", "tracking", "stairs",
                                           "stairs_low"}
    md = (tmp_path / "report.md").read_text()
    ours = md.split("## The paper's numbers")[0]
    assert "Stairs success rate" in ours and "Sim-to-sim" not in ours and (tmp_path / "summary.png").is_file()
    with pytest.raises(UserError, match="--budget.sim2sim-trials 0 or more"):
        report({"tiny_victim": victim}, tmp_path, budget=replace(TINY, sim2sim_trials=-1))
    refusals = (({"random_pushes": -1}, "--budget.random-pushes 0 or more"),
                ({"random_push_range": 0.0}, "positive --budget.random-push-range"),
                ({"push_increment": 0.0}, "positive --budget.push-increment"),
                ({"push_max": 0.5}, "--budget.push-max at least as large"))  # TINY's increment is 1.0
    for bad, says in refusals:  # refused before any env is built
        with pytest.raises(UserError, match=says):
            report({"tiny_victim": victim}, tmp_path / "refused", budget=replace(TINY, **bad))
    assert not (tmp_path / "refused").exists()


def test_report_checks_every_file_first_and_saves_each_finished_policy(victim, tmp_path, monkeypatch, capsys):
    (tmp_path / "text.pt").write_text("not a checkpoint")
    for policies, adversary, says in (({"first": victim, "missing": tmp_path / "missing.pt"}, None, "missing.pt"),
                                      ({"first": victim}, tmp_path / "nope.pt", "--adversary checkpoint .*nope.pt"),
                                      ({"first": victim}, tmp_path / "text.pt", "--adversary .*text.pt"),
                                      ({"first": victim}, victim, "maps 235 observations to 12 actions.* 259 -> 226")):
        with pytest.raises(UserError, match=says):
            report(policies, tmp_path, adversary, tiny=True)
    assert "[first]" not in capsys.readouterr().out  # each failed before the first metric ran
    tracked = []

    def cut_off_at_the_second(*args, **kwargs):
        tracked.append(args[0])
        if len(tracked) == 2:
            raise KeyboardInterrupt
        return ev.tracking_error(*args, **kwargs)

    monkeypatch.setattr(report_module, "tracking_error", cut_off_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        report({"first": victim, "second": victim}, tmp_path, tiny=True)
    saved = json.loads((tmp_path / "results.json").read_text())  # after each metric: the second's before tracking
    assert list(saved["results"]["second"]) == ["attack_clean", "min_push", "random_push"] and not saved["complete"]
    assert list(saved["results"]["first"]) == list(report({"first": victim}, tmp_path / "whole", tiny=True)["first"])


def test_a_resumed_report_runs_only_what_its_results_lack(victim, tmp_path, monkeypatch, capsys):
    """--resume keeps the metrics results.json holds of each unchanged file and runs the rest: a cut-off report
    goes on, a changed file is evaluated again, and other settings are refused in one line before anything runs."""
    tracked = []

    def cut_off_once(*args, **kwargs):
        tracked.append(Path(args[0]).name)
        if len(tracked) == 2:
            raise KeyboardInterrupt
        return ev.tracking_error(*args, **kwargs)

    monkeypatch.setattr(report_module, "tracking_error", cut_off_once)
    second = tmp_path / "second.pt"
    second.write_bytes(Path(victim).read_bytes())
    policies, out = {"first": victim, "second": second}, tmp_path / "report"
    with pytest.raises(KeyboardInterrupt):
        report(policies, out, tiny=True)
    cut = json.loads((out / "results.json").read_text())["results"]
    capsys.readouterr()
    results = report(policies, out, tiny=True, resume=True)
    said = capsys.readouterr().out
    assert tracked == [Path(victim).name, "second.pt", "second.pt"]  # only the cut-off metric ran again
    assert results["first"] == cut["first"] and results["second"]["min_push"] == cut["second"]["min_push"]
    assert "[second] min_push: kept from" in said and "[second] tracking: kept" not in said
    assert json.loads((out / "results.json").read_text())["complete"]
    data = torch.load(second, map_location="cpu", weights_only=False)
    weights = data["actor_state_dict"]
    weights[next(k for k, w in weights.items() if w.is_floating_point())] += 0.01  # a run that trained on since
    torch.save(data, second)
    report(policies, out, tiny=True, resume=True)
    assert tracked[3:] == ["second.pt"]
    with pytest.raises(UserError, match=r"other settings \(budget\).*nothing was run"):
        report(policies, out, budget=replace(TINY, num_envs=3), resume=True)
    assert len(tracked) == 4
    later = report({"second": second}, out, tiny=True, resume=True)  # the first not named (parked, say): it stays
    saved = json.loads((out / "results.json").read_text())
    assert list(later) == list(saved["results"]) == ["first", "second"] and later["first"] == results["first"]
    assert saved["complete"] and saved["finished"] == ["first", "second"] and len(tracked) == 4

    def header() -> str:
        return next(line for line in (out / "report.md").read_text().splitlines() if line.startswith("| Metric"))

    assert header().startswith("| Metric | first | second |")
    report({"second": second}, out, tiny=True, resume=True, order=["second", "first"])  # the caller's order wins
    assert header().startswith("| Metric | second | first |") and len(tracked) == 4
    for name, text in (("old", json.dumps({"results": {}})), ("cut", "{\"results\": {")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(text)
        with pytest.raises(UserError, match="recorded no settings" if name == "old" else "is no JSON"):
            report(policies, tmp_path / name, tiny=True, resume=True)
    assert len(tracked) == 4
