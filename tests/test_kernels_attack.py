"""Tests for kernels/perturbation.py and kernels/attacks.py."""

import numpy as np
import pytest
import warp as wp

from kernel_refs import launch, quat_rotate, random_quat, to_wp
from warpadv.kernels.attacks import corrupt_observation, inject_commands, rate_limited_attack, split_attack
from warpadv.kernels.perturbation import apply_base_wrench, joint_targets, push_base

wp.init()

E = 32


# ---------------------------------------------------------------------------------------------
# apply_base_wrench
# ---------------------------------------------------------------------------------------------


def test_apply_base_wrench_rotates_into_world_and_touches_only_bases():
    rng = np.random.default_rng(20)
    bpe = 4
    n = E * bpe
    q = random_quat(rng, n)
    body_q = np.hstack([rng.normal(size=(n, 3)), q])
    force, torque, attack = (rng.normal(size=(E, 3)) for _ in range(3))
    init = rng.normal(size=(n, 6))
    body_f = to_wp(init, wp.spatial_vector)
    launch(
        apply_base_wrench,
        E,
        [to_wp(body_q, wp.transform), bpe, to_wp(force, wp.vec3), to_wp(torque, wp.vec3), to_wp(attack, wp.vec3), body_f],
    )
    out = body_f.numpy()
    base = np.arange(E) * bpe
    qb = q[base]
    np.testing.assert_allclose(out[base, :3], quat_rotate(qb, force + attack), atol=1e-5)
    np.testing.assert_allclose(out[base, 3:], quat_rotate(qb, torque), atol=1e-5)
    others = np.setdiff1d(np.arange(n), base)
    np.testing.assert_array_equal(out[others], init[others].astype(np.float32))


# ---------------------------------------------------------------------------------------------
# push_base
# ---------------------------------------------------------------------------------------------


def run_push(episode_step, interval, max_speed, seed, joint_qd):
    qd = to_wp(joint_qd, float)
    launch(push_base, len(episode_step), [to_wp(episode_step, int), interval, max_speed, to_wp([seed], int), qd])
    return qd.numpy()


PUSH_STEPS = np.array([0, 1, 14, 15, 16, 30, 45, 44, 150, 0, 7, 300] * 8)  # E = 96 envs


def test_push_base_only_at_interval_multiples_and_bounded():
    rng = np.random.default_rng(21)
    qd0 = rng.normal(size=(len(PUSH_STEPS), 18)).astype(np.float32)
    qd = run_push(PUSH_STEPS, 15, 1.0, 5, qd0)
    pushed = (PUSH_STEPS > 0) & (PUSH_STEPS % 15 == 0)
    np.testing.assert_array_equal(qd[~pushed], qd0[~pushed])  # step 0 and off-interval: untouched
    np.testing.assert_array_equal(qd[:, 2:], qd0[:, 2:])  # only world x/y velocity moves
    dv = qd[pushed, :2] - qd0[pushed, :2]
    assert np.all(np.abs(dv) <= 1.0 + 1e-6)
    assert np.all(dv != 0)
    assert dv.min() < -0.3 and dv.max() > 0.3  # spread over the range, both signs
    assert np.std(dv[:, 0]) > 0.1 and abs(np.corrcoef(dv[:, 0], dv[:, 1])[0, 1]) < 0.9  # x, y differ


def test_push_base_deterministic_in_seed():
    qd0 = np.zeros((len(PUSH_STEPS), 18), np.float32)
    a = run_push(PUSH_STEPS, 15, 0.5, 3, qd0)
    b = run_push(PUSH_STEPS, 15, 0.5, 3, qd0)
    c = run_push(PUSH_STEPS, 15, 0.5, 4, qd0)
    np.testing.assert_array_equal(a, b)
    pushed = (PUSH_STEPS > 0) & (PUSH_STEPS % 15 == 0)
    assert np.all(a[pushed, :2] != c[pushed, :2])
    assert np.all(np.abs(a) <= 0.5 + 1e-6)


# ---------------------------------------------------------------------------------------------
# joint_targets
# ---------------------------------------------------------------------------------------------


def test_joint_targets_clip_scale_and_free_joint_untouched():
    rng = np.random.default_rng(22)
    actions = rng.normal(scale=3.0, size=(E, 12))
    default_q = rng.normal(size=12)
    init = rng.normal(size=(E, 19)).astype(np.float32)
    target = to_wp(init, float)
    launch(joint_targets, (E, 12), [to_wp(actions, float), to_wp(default_q, float), 0.25, 2.0, target])
    out = target.numpy()
    np.testing.assert_array_equal(out[:, :7], init[:, :7])
    np.testing.assert_allclose(out[:, 7:], default_q + 0.25 * np.clip(actions, -2.0, 2.0), rtol=1e-6, atol=1e-6)
    assert np.any(np.abs(actions) > 2.0)


# ---------------------------------------------------------------------------------------------
# rate_limited_attack
# ---------------------------------------------------------------------------------------------

N_ATTACK, NOISE_START = 3 + 3 + 10, 6  # force (3) | command (3) | observation noise (10)


def attack_bounds():
    return np.array([30.0, 30.0, 20.0, 1.0, 1.0, 0.5] + [0.3] * 10)


def rate_step(actions, bound, rate, noise_start, noise_norm, value):
    v = to_wp(value, float)
    launch(rate_limited_attack, len(actions), [to_wp(actions, float), to_wp(bound, float), rate, noise_start, noise_norm, v])
    return v.numpy()


def rate_ref(actions, bound, rate, noise_start, noise_norm, value):
    target = bound * np.clip(actions, -1, 1)
    v = np.clip(value + np.clip(target - value, -rate * bound, rate * bound), -bound, bound)
    # Noise block: target shrunk onto the ball, then one step of at most rate * noise_norm in L2.
    t = target[:, noise_start:]
    tn = np.linalg.norm(t, axis=1, keepdims=True)
    t = t * np.where(tn > noise_norm, noise_norm / np.maximum(tn, 1e-30), 1.0)
    d = t - value[:, noise_start:]
    dn = np.linalg.norm(d, axis=1, keepdims=True)
    v[:, noise_start:] = value[:, noise_start:] + d * np.minimum(1.0, rate * noise_norm / np.maximum(dn, 1e-30))
    return v


@pytest.mark.parametrize("noise_norm", [0.15, 10.0])
def test_rate_limited_attack_matches_reference(noise_norm):
    rng = np.random.default_rng(23)
    bound = attack_bounds()
    actions = rng.normal(scale=1.5, size=(E, N_ATTACK))
    value = rng.uniform(-1, 1, (E, N_ATTACK)) * bound
    value[:, NOISE_START:] *= 0.1 * min(noise_norm, 1.0)  # inside the ball
    value[::5, :NOISE_START] *= 3.0  # force/command left outside the bound (a bound change) is clipped back
    got = rate_step(actions, bound, 0.2, NOISE_START, noise_norm, value)
    ref = rate_ref(actions, bound, 0.2, NOISE_START, noise_norm, value)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)
    assert np.all(np.abs(got[:, :NOISE_START]) <= bound[:NOISE_START] * (1 + 1e-6))
    if noise_norm < 1:  # the target shrink must have been active for some envs
        target = bound[NOISE_START:] * np.clip(actions[:, NOISE_START:], -1, 1)
        assert np.any(np.linalg.norm(target, axis=1) > noise_norm)


def test_rate_limited_attack_invariants_over_many_steps():
    """Force and command: each column moves at most rate * bound a step. Noise: the vector stays in
    the ball and moves at most rate * noise_norm in L2 a step (not per column)."""
    rng = np.random.default_rng(24)
    bound = attack_bounds()
    rate, noise_norm = 0.1, 0.5
    value = np.zeros((E, N_ATTACK), np.float32)
    tol = 1e-5 * bound + 1e-6
    for _ in range(40):
        actions = rng.normal(scale=2.0, size=(E, N_ATTACK))
        new = rate_step(actions, bound, rate, NOISE_START, noise_norm, value)
        f = slice(0, NOISE_START)
        assert np.all(np.abs(new - value)[:, f] <= rate * bound[f] + tol[f])
        assert np.all(np.abs(new[:, f]) <= bound[f] + tol[f])
        noise_step = np.linalg.norm(new[:, NOISE_START:] - value[:, NOISE_START:], axis=1)
        assert np.all(noise_step <= rate * noise_norm * (1 + 1e-5))
        assert np.all(np.linalg.norm(new[:, NOISE_START:], axis=1) <= noise_norm * (1 + 1e-5))
        value = new
    assert np.any(np.abs(value[:, :NOISE_START]) > 0.5 * bound[:NOISE_START])  # it did move


def test_rate_limited_attack_noise_reaches_the_sphere_in_one_over_rate_steps():
    """The paper's values: L2 bound 0.1, cap 0.05 x 0.1 = 0.005 a step, so from zero a target on the
    sphere takes 20 steps (a per-column cap would let 10 columns get there in about 7)."""
    rng = np.random.default_rng(29)
    bound = attack_bounds()
    bound[NOISE_START:] = 0.1
    actions = rng.choice([-1.0, 1.0], size=(E, N_ATTACK))  # target 0.1 * sign: outside, shrunk onto the sphere
    target = 0.1 * actions[:, NOISE_START:] / np.linalg.norm(actions[:, NOISE_START:], axis=1, keepdims=True)
    value = np.zeros((E, N_ATTACK), np.float32)
    for k in range(1, 21):
        new = rate_step(actions, bound, 0.05, NOISE_START, 0.1, value)
        step = np.linalg.norm(new[:, NOISE_START:] - value[:, NOISE_START:], axis=1)
        np.testing.assert_allclose(step, 0.005, rtol=1e-4)
        np.testing.assert_allclose(np.linalg.norm(new[:, NOISE_START:], axis=1), 0.005 * k, rtol=1e-4)
        value = new
    np.testing.assert_allclose(value[:, NOISE_START:], target, rtol=1e-4, atol=1e-7)


def test_rate_limited_attack_converges_to_constant_target():
    bound = attack_bounds()
    actions = np.tile(np.linspace(-1.5, 1.5, N_ATTACK), (2, 1))
    value = np.zeros((2, N_ATTACK), np.float32)
    for n in range(1, 6):
        value = rate_step(actions, bound, 0.25, N_ATTACK, 0.0, value)  # no noise block at all
        target = bound * np.clip(actions, -1, 1)
        np.testing.assert_allclose(value, np.clip(target, -n * 0.25 * bound, n * 0.25 * bound), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(value, target, rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# split_attack
# ---------------------------------------------------------------------------------------------


def run_split(value, force_col, command_col):
    f = to_wp(np.full((len(value), 3), 9.0), wp.vec3)
    c = to_wp(np.full((len(value), 3), 9.0), wp.vec3)
    launch(split_attack, len(value), [to_wp(value, float), force_col, command_col, f, c])
    return f.numpy(), c.numpy()


@pytest.mark.parametrize("force_col,command_col", [(0, 3), (3, 0), (-1, 0), (2, -1), (-1, -1)])
def test_split_attack(force_col, command_col):
    rng = np.random.default_rng(26)
    value = rng.normal(size=(E, 8)).astype(np.float32)
    f, c = run_split(value, force_col, command_col)
    ref_f = value[:, force_col : force_col + 3] if force_col >= 0 else np.zeros((E, 3))
    ref_c = value[:, command_col : command_col + 3] if command_col >= 0 else np.zeros((E, 3))
    np.testing.assert_array_equal(f, ref_f)
    np.testing.assert_array_equal(c, ref_c)


# ---------------------------------------------------------------------------------------------
# inject_commands
# ---------------------------------------------------------------------------------------------


def test_inject_commands_every_interval_for_attacked_envs_not_at_episode_start():
    rng = np.random.default_rng(27)
    steps = np.array([0, 1, 9, 10, 11, 20, 25, 100, 0, 3] * 3)
    attacked = np.arange(len(steps)) % 7 != 3
    malicious = rng.normal(size=(len(steps), 3)).astype(np.float32)
    cmd0 = rng.normal(size=(len(steps), 3)).astype(np.float32)
    cmd = to_wp(cmd0, wp.vec3)
    launch(inject_commands, len(steps), [to_wp(malicious, wp.vec3), to_wp(steps, int), 10,
                                         wp.array(attacked, dtype=wp.bool, device="cpu"), cmd])
    hit = (steps % 10 == 0) & (steps > 0) & attacked  # step 0 keeps the freshly sampled command
    assert (steps[~attacked] % 10 == 0).any()  # an unattacked env at an interval step keeps its command
    np.testing.assert_array_equal(cmd.numpy(), np.where(hit[:, None], malicious, cmd0))
    assert hit.any() and (~hit).any() and ((steps == 0) & attacked).any()


# ---------------------------------------------------------------------------------------------
# corrupt_observation
# ---------------------------------------------------------------------------------------------


def test_corrupt_observation():
    rng = np.random.default_rng(28)
    n_obs, n_val = 48, 16
    clean = rng.normal(size=(E, n_obs)).astype(np.float32)
    value = rng.normal(size=(E, n_val)).astype(np.float32)
    noise_col = np.full(n_obs, -1)
    picked = rng.choice(n_obs, 10, replace=False)
    noise_col[picked] = rng.permutation(np.arange(6, n_val))  # the noise block, shuffled
    out = wp.zeros((E, n_obs), dtype=float, device="cpu")
    launch(corrupt_observation, (E, n_obs), [to_wp(clean, float), to_wp(value, float), to_wp(noise_col, int), out])
    ref = clean.copy()
    ref[:, picked] += value[:, noise_col[picked]]
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-6, atol=1e-7)
    untouched = noise_col < 0
    np.testing.assert_array_equal(out.numpy()[:, untouched], clean[:, untouched])
