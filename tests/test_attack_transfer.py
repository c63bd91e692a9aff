"""Attacks that cross simulators (issue 21, evaluation/attack_transfer.py): the adversary's recorded attack and privileged
blocks, checked before any simulator is built, one line for each kind of bad adversary; its memory kept in MuJoCo as
in Newton; and the attack transfer at smoke size, from its CLI and in the report."""

from __future__ import annotations

import json
import re
from dataclasses import asdict, fields
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from rsl_rl.models import MLPModel, RNNModel
from tensordict import TensorDict

from warpadv.attacks.envs import adversary_observation, rnd_state, under_frozen_adversary
from warpadv.attacks.spaces import AttackCfg
from warpadv.errors import UserError
from warpadv.evaluation import metrics as ev
from warpadv.evaluation.attack_transfer import MUJOCO_ATTACK_FIELDS, attack_transfer, recorded_adversary
from warpadv.evaluation.mujoco_env import MujocoEnv
from warpadv.evaluation.budget import TINY
from warpadv.evaluation.report import report
from warpadv.kernels.observations import NUM_OBS
from warpadv.policies.frozen import SHIPPED
from warpadv.policies.victim import check_victim
from warpadv.simulation.columns import PRIVILEGED_BLOCKS
from warpadv.simulation.env import Go2Env

from test_evaluate import _load_script

CFG = ev.eval_cfg(proportions=ev.one_terrain("slope"), level=0, randomize=False)
FORCE_ONLY = AttackCfg(command=False, observation=False)


def save_adversary(path: Path, in_dim: int, out_dim: int, infos: dict, gru: bool = False) -> Path:
    """An untrained adversary actor, saved as the runner saves it, with `infos` as its warpadv metadata."""
    obs = TensorDict({"adversary": torch.zeros(1, in_dim)}, batch_size=[1])
    rnn = dict(rnn_type="gru", rnn_hidden_dim=8) if gru else {}
    model = (RNNModel if gru else MLPModel)(obs, {"actor": ["adversary"]}, "actor", out_dim, hidden_dims=[16],
                                            obs_normalization=True, **rnn)
    torch.save({"actor_state_dict": model.state_dict(), "infos": infos}, path)
    return path


def test_the_adversary_attacks_as_its_checkpoint_records_and_every_episode_is_attacked(tmp_path):
    victim = check_victim(SHIPPED["victim"])
    assert recorded_adversary(SHIPPED["adversary"], victim) == (AttackCfg(), tuple(PRIVILEGED_BLOCKS))  # no infos
    shi = AttackCfg(noise_columns="imu", attacked_fraction=0.05)  # 3 + 3 + 6 IMU columns, no privileged blocks
    path = save_adversary(tmp_path / "shi.pt", NUM_OBS, 12, {"attack": asdict(shi), "privileged": []})
    attack, privileged = recorded_adversary(path, victim)
    assert attack.noise_columns == "imu" and attack.attacked_fraction == 1.0 and privileged == ()


def test_every_attack_field_is_one_mujoco_reproduces():
    """A new AttackCfg field must be modelled in MujocoEnv, or refused there, before it ships: once it is, add it to
    MUJOCO_ATTACK_FIELDS (an adversary recording an unlisted field at a non-default value is refused)."""
    assert set(MUJOCO_ATTACK_FIELDS) == {f.name for f in fields(AttackCfg)}


BAD = {  # case: (widths, infos, victim spec, what the one line names)
    "an attack MuJoCo does not model": (
        (259, 226), {"attack": {**asdict(AttackCfg()), "torque": True}}, "warpadv", "'torque': True"),
    "a privileged block MuJoCo does not compute": (
        (259, 226), {"privileged": ["air_time", "lidar"]}, "warpadv", "['air_time', 'lidar'], but MuJoCo"),
    "a width for another victim layout": (
        (259, 226), {}, "legged_gym_go2", "maps 259 observations to 226 actions, but against --victim-spec "
                                          "legged_gym_go2 (48 inputs)"),
}


@pytest.mark.parametrize("case", BAD)
def test_a_bad_adversary_fails_in_one_line_before_any_simulator(case, tmp_path, monkeypatch, capsys):
    (in_dim, out_dim), infos, spec, message = BAD[case]
    adversary = save_adversary(tmp_path / "adversary.pt", in_dim, out_dim, infos)
    victim = SHIPPED["victim"]
    if spec != "warpadv":  # a 48-input legged_gym policy: its adversary has 3 + 3 + 33 actions, not 226
        victim = save_adversary(tmp_path / "victim.pt", 48, 12, {})
    for cls in (Go2Env, MujocoEnv):
        monkeypatch.setattr(cls, "__init__", lambda *a, **k: pytest.fail("a simulator was built before the check"))
    with pytest.raises(UserError, match=re.escape(message)):
        attack_transfer(victim, adversary, trials=1, duration_s=0.1, terrain="flat", victim_spec=spec)
    cli = _load_script("evaluate")
    argv = ["sim2sim", "--exported", str(victim), "--adversary", str(adversary), "--victim-spec", spec]
    assert cli.main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --adversary") and len(err.splitlines()) == 1
    if spec != "warpadv":
        assert "need 259 -> 39" in err  # the expected widths beside the actual ones


def test_the_base_force_acts_at_the_base_com_in_the_base_frame():
    env = MujocoEnv(CFG, 1, seed=0)
    env.attack_force_b[0] = torch.tensor([3.0, 25.0, 0.0])  # the adversary's, base frame
    env.force_b[0] = torch.tensor([0.0, 0.0, -5.0])  # the episode's random wrench adds to it (none in evaluation)
    env.step(torch.zeros(1, 12))
    sim = env.robots[0]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, sim.data.qpos[3:7])  # the last substep's pose, one 5 ms substep on
    assert abs(rot[0]) < 0.5  # the reset turned the robot: its base axes are not the world's
    np.testing.assert_allclose(sim.data.xfrc_applied[sim.base, :3], rot.reshape(3, 3) @ [3.0, 25.0, -5.0], atol=0.2)
    assert (sim.data.xfrc_applied[sim.base, 3:] == 0).all()  # no torque
    assert (np.delete(sim.data.xfrc_applied, sim.base, 0) == 0).all()  # on the base alone


def test_a_history_adversary_in_mujoco_starts_over_on_the_first_frame_where_an_episode_ends(tmp_path):
    blocks = ("air_time", "contact_forces")
    path = save_adversary(tmp_path / "history.pt", NUM_OBS + 16 + 2 * (48 + 16), 3,
                          {"attack": asdict(FORCE_ONLY), "privileged": list(blocks), "memory": "history:3"})
    env = MujocoEnv(CFG, 2, seed=0)
    vec = under_frozen_adversary(env, None, path, seed=0)
    for _ in range(3):
        vec.step(torch.zeros(2, 12))
    env.episode_length_buf[0] = env.max_episode_length - 1  # robot 0 times out on the next step
    _, _, dones, _ = vec.step(torch.zeros(2, 12))
    assert dones.tolist() == [1.0, 0.0]
    frame, past = rnd_state(env, blocks), vec.history.past()  # 48 proprioceptive and 16 privileged columns a frame
    assert (past[0] == frame[0].repeat(2)).all() and not (past[1] == frame[1].repeat(2)).all()


def test_a_gru_adversary_in_mujoco_restarts_its_hidden_state_only_where_an_episode_ends(tmp_path):
    path = save_adversary(tmp_path / "gru.pt", NUM_OBS + 24, 3, {"attack": asdict(FORCE_ONLY), "memory": "gru"},
                          gru=True)
    env = MujocoEnv(CFG, 2, seed=0)
    vec = under_frozen_adversary(env, None, path, seed=0)
    gru = vec.adversary
    for _ in range(3):
        vec.step(torch.zeros(2, 12))
    env.episode_length_buf[0] = env.max_episode_length - 1
    before = gru.rnn.hidden_state.clone()
    _, _, dones, _ = vec.step(torch.zeros(2, 12))
    assert dones.tolist() == [1.0, 0.0] and (before[:, 0] != 0).any()
    x = gru.obs_normalizer(adversary_observation(env, tuple(PRIVILEGED_BLOCKS))).unsqueeze(0)
    _, expected = gru.rnn.rnn(x, torch.stack([torch.zeros_like(before[:, 0]), before[:, 1]], dim=1))
    torch.testing.assert_close(gru.rnn.hidden_state, expected)


def test_the_attack_transfer_runs_from_its_cli_at_smoke_size(tmp_path, capsys):
    cli = _load_script("evaluate")
    argv = ["sim2sim", "--exported", str(SHIPPED["victim"]), "--adversary", str(SHIPPED["adversary"]), "--trials", "2",
            "--duration-s", "0.2", "--terrain", "flat", "--device", "cpu", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    r = json.loads((tmp_path / "attack_transfer_flat.json").read_text())
    runs = ("newton_clean", "newton_attacked", "mujoco_clean", "mujoco_attacked")
    assert all(r[k]["episodes"] == 2 and r[k]["steps"] == 10 for k in runs)  # two robots, one 0.2 s episode each
    assert r["newton_terrain"] == "slope, levels 0-0" and r["attack"] == asdict(AttackCfg())
    assert r["privileged"] == list(PRIVILEGED_BLOCKS)
    newton, mujoco = r["newton_attacked"]["fall_rate"], r["mujoco_attacked"]["fall_rate"]
    assert r["transfer_ratio"] == (mujoco / newton if newton else None)  # MuJoCo's attacked fall rate over Newton's
    progress = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[attack transfer, flat]")]
    assert len(progress) == len(runs)


def test_an_outside_victim_is_attacked_through_its_spec_in_both_simulators(tmp_path):
    victim = save_adversary(tmp_path / "legged.pt", 48, 12, {})  # a legged_gym policy: 48 inputs, no scan
    adversary = save_adversary(tmp_path / "adversary.pt", 259, 39, {})  # noise on the 33 columns it reads
    r = attack_transfer(victim, adversary, trials=1, duration_s=0.1, terrain="unseen", victim_spec="legged_gym_go2")
    assert r["victim_spec"] == "legged_gym_go2" and r["mujoco_attacked"]["episodes"] == 1


def test_the_report_has_an_attack_transfer_section_when_given_an_adversary(tmp_path, capsys):
    results = report({"shipped": SHIPPED["victim"]}, tmp_path, adversary=SHIPPED["adversary"], tiny=True)
    for terrain in ("flat", "unseen"):
        r = results["shipped"][f"attack_transfer_{terrain}"]
        assert r["trials"] == TINY.sim2sim_trials and r["duration_s"] == TINY.sim2sim_s
    md = (tmp_path / "report.md").read_text()
    section = md[md.index("## Attack transfer"):md.index("## The paper's numbers")]
    rows = [line for line in section.splitlines() if line.startswith("| shipped |")]
    assert [row.split(" | ")[1] for row in rows] == ["unseen", "flat"]
    assert "rough, levels 0-4" in rows[0] and "Transfer ratio" in section
    assert "[shipped] attack_transfer_flat: fall rate clean / attacked: Newton" in capsys.readouterr().out
