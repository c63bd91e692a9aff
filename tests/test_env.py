"""Go2Env on the cpu: observation groups, domain randomization reaching MuJoCo, pushes, resets."""

from __future__ import annotations

import gc
import math

import newton
import numpy as np
import pytest
import torch

from warpadv.kernels.contact import NUM_PRIVILEGED
from warpadv.simulation import robot
from warpadv.simulation.config import EnvCfg, TerminationCfg
from warpadv.simulation.env import Go2Env

N = 6


@pytest.fixture(scope="module")
def env() -> Go2Env:
    return Go2Env(EnvCfg(), num_envs=N, device="cpu", seed=3)


def robot_geoms(env: Go2Env) -> tuple[np.ndarray, np.ndarray]:
    """(world, mujoco geom) index pairs of the robot's geoms, and their Newton shapes."""
    mapping = env.solver.mjc_geom_to_newton_shape.numpy()
    robot_shapes = set(env.robot_shape.tolist())
    worlds, geoms = np.nonzero(np.isin(mapping, list(robot_shapes)))
    return np.stack([worlds, geoms], 1), mapping[worlds, geoms]


def test_observation_groups(env: Go2Env) -> None:
    obs = env.get_observations()
    assert obs["policy"].shape == (N, 235) and obs["critic"].shape == (N, 235 + NUM_PRIVILEGED)
    obs, rew, dones, extras = env.step(torch.zeros(N, 12))
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    assert extras["time_outs"].shape == (N,) and "/reward/tracking_lin_vel" in extras["log"]
    assert not torch.equal(obs["policy"], obs["critic"][:, :235])  # the actor's view is noisy


def test_friction_and_restitution_reach_mujoco(env: Go2Env) -> None:
    pairs, shapes = robot_geoms(env)
    mu = env.solver.mjw_model.geom_friction.numpy()[pairs[:, 0], pairs[:, 1], 0]
    nominal = np.where(np.char.find(np.asarray(env.model.shape_label)[shapes], "foot") >= 0, 0.8, 0.6)
    ratio = mu / nominal
    assert ratio.min() >= 0.3 - 1e-6 and ratio.max() <= 1.2 + 1e-6
    per_world = [np.unique(ratio[pairs[:, 0] == w].round(5)) for w in range(N)]
    assert all(len(r) == 1 for r in per_world)  # one factor per robot
    assert len({float(r[0]) for r in per_world}) == N
    dampratio = env.solver.mjw_model.geom_solref.numpy()[pairs[:, 0], pairs[:, 1], 1]
    low = -math.log(0.2) / math.sqrt(math.pi**2 + math.log(0.2) ** 2)  # restitution 0.2
    assert dampratio.min() >= low - 1e-5 and dampratio.max() <= 1.0 + 1e-6
    assert np.ptp(dampratio) > 0.01


def test_payload_reaches_mujoco(env: Go2Env) -> None:
    mj_mass = env.solver.mjw_model.body_mass.numpy()
    to_newton = env.solver.mjc_body_to_newton.numpy()
    base = [np.nonzero(to_newton[w] == w * env.bodies_per_env)[0][0] for w in range(N)]
    payload = np.array([mj_mass[w, b] for w, b in zip(range(N), base)]) - 6.921
    assert np.all(np.abs(payload) <= 3.0 + 1e-4) and np.ptp(payload) > 0.1


def test_pd_gains_reach_mujoco(env: Go2Env) -> None:
    kp = env.solver.mjw_model.actuator_gainprm.numpy()[:, :, 0]
    kd = -env.solver.mjw_model.actuator_biasprm.numpy()[:, :, 2]
    for gain, nominal in ((kp, robot.KP), (kd, robot.KD)):
        ratio = gain / nominal
        assert ratio.min() >= 0.8 - 1e-5 and ratio.max() <= 1.3 + 1e-5
        assert np.ptp(ratio[:, 0]) > 0.01  # differs across worlds


def test_reset_offsets_within_bounds(env: Go2Env) -> None:
    env.reset()
    dq = env.joint_q[:, 7:] - env.default_q
    assert dq.abs().max() <= 0.2 + 1e-6 and dq.std() > 0.05
    qd = env.joint_qd[:, 6:]
    assert qd.abs().max() <= 2.0 + 1e-6 and qd.std() > 0.5
    assert env.force_b.abs().max() <= 10.0 and env.torque_b.abs().max() <= 10.0 and env.force_b.std() > 1.0


def test_base_wrench_moves_the_robot() -> None:
    """A base-frame force and torque on one env accelerate it against an identical twin."""
    cfg = EnvCfg()
    cfg.randomization.force = cfg.randomization.torque = cfg.randomization.push_speed = 0.0
    env = Go2Env(cfg, num_envs=2, device="cpu", seed=0)
    env.joint_q[1] = env.joint_q[0]
    env.joint_qd[1] = env.joint_qd[0]
    env.attack_force_b[0] = torch.tensor([0.0, 0.0, 400.0])  # lifts the 15 kg robot
    env.torque_b[0] = torch.tensor([0.0, 0.0, 10.0])
    for _ in range(3):
        env.replay(env.physics_graph)
    assert env.joint_qd[0, 2] - env.joint_qd[1, 2] > 0.5
    assert env.joint_qd[0, 5] - env.joint_qd[1, 5] > 0.2


def test_push_changes_base_velocity(env: Go2Env) -> None:
    interval = int(round(env.cfg.randomization.push_interval_s / env.step_dt))
    before = env.joint_qd.clone()
    env.episode_step.copy_(torch.tensor([interval, 1, 2 * interval, 3, 0, interval + 1], dtype=torch.int32))
    env.rng_seed += 1
    env.replay(env.post_reset_graph)
    delta = (env.joint_qd - before)[:, :2]
    pushed = torch.tensor([True, False, True, False, False, False])
    assert (delta[pushed].abs() > 0).all() and (delta[pushed].abs() <= 0.65).all()
    assert (delta[~pushed] == 0).all()


def test_terrain_follows_the_curriculum(env: Go2Env) -> None:
    """Resetting env 0 onto a new tile rewrites its boxes in MuJoCo and leaves env 1's alone."""
    mj = env.solver.mjw_model
    box_geoms = np.nonzero(np.isin(env.solver.mjc_geom_to_newton_shape.numpy()[0], env.box_shape.numpy()[0]))[0]
    before = mj.geom_pos.numpy()[:2, box_geoms].copy()
    env.terrain_type[:2] = 3  # stairs_down: a stacked pyramid
    env.terrain_level[0] = 9
    env.reset(torch.arange(N) == 0)
    after = mj.geom_pos.numpy()[:2, box_geoms]
    tile = env.tiles.tile(3, 9)
    np.testing.assert_allclose(np.sort(after[0], axis=0), np.sort(env.tiles.boxes[tile, :, :3], axis=0), atol=1e-5)
    np.testing.assert_array_equal(after[1], before[1])
    assert env.joint_q[0, 2] == pytest.approx(env.tiles.heights[tile].max() + robot.SPAWN_HEIGHT, abs=1e-4)


def test_the_summary_gives_each_terrain_types_mean_level(env: Go2Env) -> None:
    saved = env.terrain_type.clone(), env.terrain_level.clone()
    env.terrain_type[:] = torch.tensor([2, 2, 2, 0, 0, 4])
    env.terrain_level[:] = torch.tensor([1, 2, 6, 5, 5, 9])
    by_type = env.summary()["terrain_level_by_type"]
    env.terrain_type.copy_(saved[0])
    env.terrain_level.copy_(saved[1])
    assert by_type == {"slope": 5.0, "stairs_up": 3.0, "blocks": 9.0}  # types no env has are left out


def test_nan_world_is_reset_and_counted(env: Go2Env) -> None:
    env.step(torch.zeros(N, 12))
    before = int(env.nan_resets)
    env.simulate(torch.zeros(N, 12))
    # World 0 diverged in that step. (Stepping MuJoCo Warp on NaN input crashes on the cpu, so the
    # divergence is written into the step's outputs, where the env must catch it.)
    env.joint_qd[0, 7] = float("nan")
    env.contact_forces[0, 13] = float("nan")
    obs, rew, dones, extras = env.finish_step()
    assert int(env.nan_resets) == before + 1 and extras["log"]["/env/nan_resets"] == 1
    assert dones[0] == 1 and env.episode_length_buf[0] == 0
    assert all(torch.isfinite(v).all() for v in obs.values()) and torch.isfinite(rew).all()
    obs, _, _, _ = env.step(torch.zeros(N, 12))
    assert all(torch.isfinite(v).all() for v in obs.values()) and int(env.nan_resets) == before + 1


def test_diverged_state_never_reaches_the_solver(env: Go2Env) -> None:
    """A NaN or exploding state entering a step (which would crash MuJoCo Warp on the cpu) is parked
    at its spawn pose before the first substep, and the world is reset and counted."""
    env.step(torch.zeros(N, 12))
    before = int(env.nan_resets)
    env.joint_qd[0, 7] = float("nan")
    env.joint_qd[1, 0] = 1.0e4
    obs, rew, dones, extras = env.step(torch.zeros(N, 12))
    assert dones[:2].tolist() == [1.0, 1.0] and (dones[2:] == 0).all()
    assert int(env.nan_resets) == before + 2 and extras["log"]["/env/nan_resets"] == 2
    assert all(torch.isfinite(v).all() for v in obs.values()) and torch.isfinite(rew).all()
    assert (rew[:2] == 0).all() and int(env.diverged.sum()) == 0


def test_a_fall_on_the_last_step_is_no_time_out() -> None:
    """Both end the episode, but PPO bootstraps a time-out: a fall must not pass as one."""
    cfg = EnvCfg(terminations=TerminationCfg(episode_s=0.02, theta_limit=-1.0))  # every step falls and times out
    e = Go2Env(cfg, 2, device="cpu")
    _, _, dones, extras = e.step(torch.zeros(2, 12))
    assert dones.tolist() == [1.0, 1.0] and extras["time_outs"].tolist() == [0.0, 0.0]
    assert extras["log"]["/termination/time_out"].item() == 0.0


def test_a_new_env_frees_the_memory_of_the_env_dropped_before_it() -> None:
    """Stage III after Stage II in one process (paper.py), or a report's metric after metric: the env let go
    of is a reference cycle, so without a collection its model and device arrays would live beside the next."""
    def live() -> int:
        return sum(isinstance(o, newton.Model) for o in gc.get_objects())

    gc.collect()
    before = live()
    gc.disable()
    try:
        Go2Env(EnvCfg(), 2, device="cpu")
        assert live() == before + 1  # dropped, and still alive: only a collection frees it
        kept = Go2Env(EnvCfg(), 2, device="cpu")
        assert live() == before + 1 and kept.num_envs == 2
    finally:
        gc.enable()
