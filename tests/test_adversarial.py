"""Attacks on a live env: contact features on a scripted scene, corruption, and force that topples."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict

from warpadv.attacks.attack import Attack
from warpadv.attacks.envs import AttackEnv, adversary_observation
from warpadv.attacks.spaces import AttackCfg
from warpadv.kernels.contact import NUM_PRIVILEGED
from warpadv.simulation.columns import PRIVILEGED_BLOCKS
from warpadv.simulation.config import EnvCfg
from warpadv.simulation.env import Go2Env
from warpadv.tasks import AttackTask, FinetuneTask
from warpadv.tasks.attack import plateau_change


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


def make_attack_env(fraction: float, action_std: float = 0.0, privileged: tuple[str, ...] = tuple(PRIVILEGED_BLOCKS),
                    rnd: bool = True, **cfg) -> AttackEnv:
    """8 envs; the victim holds the default pose, or acts like an untrained policy (Gaussian actions)."""
    env = Go2Env(quiet_cfg(), num_envs=8, device="cpu", seed=1)
    attack = Attack(AttackCfg(attacked_fraction=fraction, **cfg), env, seed=0)
    g = torch.Generator().manual_seed(0)
    victim = lambda obs: action_std * torch.randn(obs.batch_size[0], 12, generator=g)  # noqa: E731
    return AttackEnv(env, attack, victim, privileged, 10.0, rnd=rnd)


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


@pytest.mark.parametrize("privileged, rnd, width", [
    (tuple(PRIVILEGED_BLOCKS), True, 72), (("air_time", "contact_forces"), True, 64), ((), True, 48), ((), False, None),
])
def test_rnd_state_holds_only_the_privileged_blocks_the_adversary_sees(privileged, rnd, width) -> None:
    adv = make_attack_env(1.0, privileged=privileged, rnd=rnd, command=False, observation=False)
    obs = adv.get_observations()
    assert adv.summary()["rnd_state_dim"] == width
    if width is None:
        assert "rnd_state" not in obs.keys()
        return
    assert obs["rnd_state"].shape[1] == width
    torch.testing.assert_close(obs["rnd_state"][:, :48], adv.env.obs_clean[:, :48])
    torch.testing.assert_close(obs["rnd_state"][:, 48:], obs["adversary"][:, 235:])  # the same blocks, same order


def test_a_reset_env_gets_a_fresh_command_then_the_post_reset_malicious_one() -> None:
    """A freshly reset attacked env runs a freshly sampled command until the adversary's next
    injection, which carries the malicious command built after the reset (from zero)."""
    adv = make_attack_env(1.0, force=False, observation=False, command_interval_s=0.1)  # inject every 5 steps
    interval, env = adv.attack.command_interval, adv.env
    for _ in range(3 * interval):
        adv.step(torch.ones(8, 3))  # malicious command ramps toward +0.5 on every axis
    before_reset = adv.attack.malicious.clone()
    assert (before_reset[0] > 0.2).all() and (env.commands[0] > 0).all()
    mask = torch.zeros(8, dtype=torch.bool)
    mask[0] = True
    env.reset(mask)
    assert not torch.equal(env.commands[0], before_reset[0])  # not the pre-reset malicious command
    assert adv.attack.value[0].abs().max() == 0
    fresh = env.commands[0].clone()
    for _ in range(interval - 1):
        adv.step(-torch.ones(8, 3))  # the adversary now pushes toward -0.5
        torch.testing.assert_close(env.commands[0], fresh)  # held until the next injection
    adv.step(-torch.ones(8, 3))
    assert int(env.episode_step[0]) == interval
    torch.testing.assert_close(env.commands[0], adv.attack.malicious[0])
    assert (env.commands[0] < 0).all()  # built after the reset, not left over from before it


def test_plateau_change_compares_the_last_window_with_the_one_before() -> None:
    assert plateau_change([0.1, 0.2, 0.3], window=2) is None  # fewer than two windows
    assert plateau_change([0.0, 0.1, 0.5, 0.7], window=2) == pytest.approx(0.55)
    assert plateau_change([9.0, 0.7, 0.72, 0.69, 0.71], window=2) == pytest.approx(0.01)


def _runner(metric: float, it: int, steps: int = 24) -> SimpleNamespace:
    """A chunk whose steps averaged `metric`."""
    base = SimpleNamespace(metric_sum=torch.tensor([metric * steps]), metric_steps=torch.tensor([float(steps)]))
    return SimpleNamespace(env=SimpleNamespace(env=base), current_learning_iteration=it,
                           logger=SimpleNamespace(writer=None))


def test_a_plateau_sample_is_the_metrics_mean_over_every_step_of_its_chunk() -> None:
    """Go2Env._log_terminations sums the per-step metric on the device; stop_reason averages it once a chunk."""
    state = SimpleNamespace(terminated_by=torch.zeros(4, 2, dtype=torch.int32), nan_resets=torch.zeros(1),
                            _decayed_counts=torch.zeros(2), _held_counts=torch.zeros(2),
                            _decayed_count_per_step=torch.zeros(2),
                            episode_termination_metric=torch.zeros(1), metric_sum=torch.zeros(1),
                            metric_steps=torch.zeros(1))
    runner = SimpleNamespace(env=SimpleNamespace(env=state), current_learning_iteration=50,
                             logger=SimpleNamespace(writer=None))
    task, no = AttackTask(), torch.zeros(4, dtype=torch.bool)

    def chunk(steps: list[tuple[list[int], list[int]]]) -> list[float]:
        metrics = []
        for fallen, timed_out in steps:  # these envs end their episode by a fall or a time-out
            done = torch.zeros(4, dtype=torch.bool)
            done[fallen + timed_out] = True
            state.terminated_by.zero_()[fallen, 0] = 1
            log = Go2Env._log_terminations(state, no, done, no)
            metrics.append(float(log["/termination/count_per_step"]))
        return metrics

    first = chunk([([0, 3], [1]), ([], []), ([2], []), ([], [0, 1, 3]), ([1], [])])
    assert len(set(first)) > 2  # the held count moves within the chunk: its last value is not its mean
    task.stop_reason(runner)
    assert task._metric_history == pytest.approx([sum(first) / len(first)])
    assert state.metric_sum.item() == state.metric_steps.item() == 0  # read, then zeroed for the next chunk
    second = chunk([([], [2]), ([3], []), ([], [])])
    task.stop_reason(runner)
    assert task._metric_history == pytest.approx([sum(first) / len(first), sum(second) / len(second)])


def test_the_episode_metric_holds_while_no_episode_is_in_its_window() -> None:
    """Stochastic terms fire without ending an episode; where none ends for long (a resumed chunk's synchronised
    first episodes), terminations over a decayed episode count near zero would grow without bound."""
    state = SimpleNamespace(terminated_by=torch.zeros(4, 2, dtype=torch.int32), nan_resets=torch.zeros(1),
                            _decayed_counts=torch.zeros(2), _held_counts=torch.zeros(2),
                            _decayed_count_per_step=torch.zeros(2), episode_termination_metric=torch.zeros(1),
                            metric_sum=torch.zeros(1), metric_steps=torch.zeros(1))
    no = torch.zeros(4, dtype=torch.bool)

    def step(fired: list[int], done: list[int]) -> tuple[float, float]:
        state.terminated_by.zero_()[fired, 0] = 1
        ended = torch.zeros(4, dtype=torch.bool)
        ended[done] = True
        metric = float(Go2Env._log_terminations(state, no, ended, no)["/termination/episode_metric"])
        return metric, float(state._decayed_counts[1])

    assert step([0, 1], [0, 1, 2]) == pytest.approx((2 / 3, 3.0))
    readings = [step([3], []) for _ in range(1000)]  # env 3's term fires every step, no episode ends
    in_window = [m for m, episodes in readings if episodes >= 1.0]
    assert 0 < len(in_window) < 1000 and in_window == sorted(in_window)  # firings pile up on the fading episodes
    assert [m for m, episodes in readings if episodes < 1.0] == [in_window[-1]] * (1000 - len(in_window))
    terminations, episodes = state._decayed_counts.tolist()
    assert step([2], [2]) == pytest.approx(((0.99 * terminations + 1) / (0.99 * episodes + 1), 0.99 * episodes + 1))


def test_attack_stops_on_a_plateau_of_the_termination_metric_and_finetune_never_does() -> None:
    task = AttackTask(plateau_window=100, plateau_tolerance=0.03, plateau_min_iterations=300)
    task.ppo.save_interval = 50  # two samples a window
    rising = [0.1, 0.3, 0.5, 0.6, 0.7, 0.72]
    reasons = [task.stop_reason(_runner(m, 50 * (i + 1))) for i, m in enumerate(rising)]
    assert reasons == [None] * 6  # too few samples, then still rising (the last window moved by 0.16)
    assert task.stop_reason(_runner(0.71, 350)) is None  # (0.72, 0.71) against (0.6, 0.7): moved by 0.065
    assert task.stop_reason(_runner(0.70, 400)) is not None  # (0.71, 0.70) against (0.7, 0.72): 0.005
    reason = task.stop_reason(_runner(0.70, 450))
    assert "/termination/count_per_step plateaued at 0.70" in reason and "iteration 450" in reason
    # The tolerance is relative: the same curve ten times higher (ten times the envs) plateaus alike.
    tall = AttackTask(plateau_window=100, plateau_tolerance=0.03, plateau_min_iterations=300)
    tall.ppo.save_interval = 50
    assert [tall.stop_reason(_runner(10 * m, 50 * (i + 1))) is None for i, m in enumerate([*rising, 0.71, 0.70])] \
        == [True] * 7 + [False]
    # Paper rows run on: the plateau is recorded where it is first reached, never a stop.
    on = AttackTask(plateau_window=100, plateau_tolerance=0.03, plateau_min_iterations=300, plateau_stop=False)
    on.ppo.save_interval = 50
    assert all(on.stop_reason(_runner(m, 50 * (i + 1))) is None for i, m in enumerate([*rising, 0.71, 0.70, 0.70]))
    assert on.plateau_iteration == 400
    early = AttackTask(plateau_window=50, plateau_tolerance=1.0, plateau_min_iterations=1000)
    assert [early.stop_reason(_runner(0.5, i)) for i in (50, 100)] == [None, None]  # before the minimum
    finetune = FinetuneTask(plateau_window=50, plateau_tolerance=1.0, plateau_min_iterations=0)
    assert [finetune.stop_reason(_runner(0.5, i)) for i in (50, 100, 150)] == [None] * 3


def test_shi_preset_is_shis_adversary_and_finetune_scheme() -> None:
    shi = AttackTask(shi=True)
    assert shi.privileged_blocks() == () and not shi.rnd
    assert AttackTask().rnd and AttackTask().privileged_blocks() == tuple(PRIVILEGED_BLOCKS)
    finetune = FinetuneTask(shi=True)
    assert finetune.naive and finetune.privileged_blocks() == () and not FinetuneTask().naive
