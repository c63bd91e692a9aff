"""Attacks on a live env: contact features on a scripted scene, corruption, and force that topples."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from warpadv.adversarial import Attack, AttackCfg, AttackEnv, adversary_observation
from warpadv.config import EnvCfg
from warpadv.env import Go2Env
from warpadv.kernels.contact import NUM_PRIVILEGED


def quiet_cfg() -> EnvCfg:
    """Flat ground, no random wrenches, pushes, offsets or payload: a scene with known contacts."""
    cfg = EnvCfg(curriculum=False)
    cfg.terrain.proportions = (0.0, 1.0, 0.0, 0.0, 0.0)
    cfg.terrain.max_init_level = 0
    r = cfg.randomization
    r.force = r.torque = r.push_speed = r.joint_pos_offset = r.joint_vel_offset = 0.0
    r.payload = r.restitution = (0.0, 0.0)  # bouncy contacts chatter at rest, biasing a one-substep force sample
    return cfg


def test_privileged_features_on_a_scripted_scene() -> None:
    """Standing: four feet carry the weight, no thigh or calf touches, air time 0. Lifted: all zero
    forces and air time grows by one policy dt per step."""
    env = Go2Env(quiet_cfg(), num_envs=2, device="cpu", seed=0)
    for _ in range(100):
        env.step(torch.zeros(2, 12))
    priv = env.privileged
    weight = float(env.model.body_mass.numpy()[: env.bodies_per_env].sum()) * 9.81
    feet_z = priv[:, 12:24].view(2, 4, 3)[..., 2] / 0.01
    assert feet_z.sum(dim=1).tolist() == pytest.approx([weight] * 2, rel=0.02)
    assert (feet_z > 5.0).all() and (priv[:, 4:12] == 0).all() and (priv[:, :4] == 0).all()
    env.attack_force_b[:] = torch.tensor([0.0, 0.0, 1000.0])  # launch both robots into the air
    for _ in range(10):
        env.step(torch.zeros(2, 12))
    assert (env.privileged[:, 12:] == 0).all()
    assert env.privileged[:, :4].min() >= 5 * env.step_dt


def make_attack_env(fraction: float, action_std: float = 0.0, **cfg) -> AttackEnv:
    """8 envs; the victim holds the default pose, or acts like an untrained policy (Gaussian actions)."""
    env = Go2Env(quiet_cfg(), num_envs=8, device="cpu", seed=1)
    attack = Attack(AttackCfg(attacked_fraction=fraction, **cfg), env, seed=0)
    g = torch.Generator().manual_seed(0)
    victim = lambda obs: action_std * torch.randn(obs.batch_size[0], 12, generator=g)  # noqa: E731
    return AttackEnv(env, attack, victim, ("air_time", "thigh_shank_contact", "contact_forces"), 10.0)


def test_max_force_topples_more_than_no_force() -> None:
    adv = make_attack_env(0.5, action_std=1.0, command=False, observation=False)
    attacked = adv.attack.attacked
    falls = torch.zeros(8)
    for _ in range(200):
        _, reward, _, _ = adv.step(torch.ones(8, 3))  # +25 N on every base axis, ramped by the rate cap
        falls += reward / adv.lambda_term
    assert adv.attack.value[attacked].max() == 25.0 and (adv.attack.value[~attacked] == 0).all()
    assert falls[attacked].sum() > falls[~attacked].sum()


def test_victim_sees_corrupted_observations_the_adversary_clean_ones() -> None:
    adv = make_attack_env(1.0)
    seen = {}

    def spy(obs: TensorDict) -> torch.Tensor:
        seen["obs"] = obs["policy"].clone()
        return torch.zeros(8, 12)

    adv.victim = spy
    for _ in range(6):
        before = adv.env.obs_policy.clone()
        adv.step(torch.ones(8, adv.num_actions))
    noise = seen["obs"] - before
    assert torch.linalg.norm(noise, dim=1).max() <= 0.1 + 1e-5 and noise.abs().max() > 0
    assert (noise[:, 9:12] == 0).all() and (noise[:, 36:48] == 0).all()  # commands and actions are exempt
    obs = adv.get_observations()
    torch.testing.assert_close(obs["adversary"], adversary_observation(adv.env, adv.privileged))
    assert obs["adversary"].shape[1] == 235 + NUM_PRIVILEGED
    assert (adv.env.commands.abs() <= 0.5).all()  # malicious commands replace the sampled ones


def test_a_fall_is_rewarded_a_diverged_world_is_not() -> None:
    adv = make_attack_env(1.0, command=False, observation=False)
    base, simulate = adv.env, adv.env.simulate

    def fall_and_diverge(actions: torch.Tensor) -> None:
        simulate(actions)
        base.terminated_by[0, 0] = 1  # world 0 tipped over this step
        base.terminated_by[1, 0] = 1  # world 1 tipped over too, but its state also holds a NaN
        base.joint_qd[1, 7] = float("nan")

    base.simulate = fall_and_diverge
    _, reward, dones, _ = adv.step(torch.zeros(8, 3))
    assert dones[0] == dones[1] == 1
    assert reward[0] == adv.lambda_term and reward[1] == 0.0 and (reward[2:] == 0).all()
