"""Tests for kernels/contact.py, rewards.py (and the reward sets), terminations.py and stochastic_termination.py."""

import dataclasses

import numpy as np
import pytest
import tyro
import warp as wp

from kernel_refs import launch, quat_rotate, quat_rotate_inv, random_quat, terrain_height_ref, to_wp
from warpadv.errors import UserError
from warpadv.kernels.contact import BASE, CALVES, FEET, HIPS, NUM_PRIVILEGED, NUM_SENSED, THIGHS
from warpadv.kernels.contact import feet_air_time, privileged_features
from warpadv.kernels.rewards import REWARD_TERMS, rewards
from warpadv.kernels.stochastic_termination import termination_probability
from warpadv.kernels.terminations import quarantine_diverged, terminations
from warpadv.learning.train import _jsonable
from warpadv.simulation.config import REWARD_SETS, EnvCfg, RewardCfg
from warpadv.tasks import AttackTask, FinetuneTask, LocomotionTask

wp.init()

E = 32
BASE_AND_HIPS = slice(BASE, HIPS + 4)  # rows that can terminate an episode


def random_forces(rng, scale=20.0):
    return rng.normal(scale=scale, size=(E, NUM_SENSED, 3))


# ---------------------------------------------------------------------------------------------
# feet_air_time
# ---------------------------------------------------------------------------------------------


def run_air_time(forces, threshold, dt, air_time, last_contact):
    air = to_wp(air_time, float)
    last = to_wp(last_contact, int)
    first = to_wp(np.full(air_time.shape, -1.0), float)
    launch(feet_air_time, air_time.shape, [to_wp(forces, wp.vec3), threshold, dt, air, last, first])
    return air.numpy(), last.numpy(), first.numpy()


def air_time_ref(forces, threshold, dt, air_time, last_contact):
    """legged_gym's _reward_feet_air_time bookkeeping."""
    contact = np.abs(forces[:, FEET : FEET + 4, 2]) > threshold
    filt = contact | (last_contact != 0)
    first = (air_time > 0) & filt
    t = air_time + dt
    return np.where(filt, 0.0, t), contact.astype(int), np.where(first, t, 0.0)


def test_feet_air_time_matches_reference_random():
    rng = np.random.default_rng(10)
    forces = random_forces(rng)
    air = np.where(rng.random((E, 4)) < 0.5, 0.0, rng.uniform(0.01, 0.5, (E, 4)))
    last = rng.integers(0, 2, (E, 4))
    got = run_air_time(forces, 15.0, 0.02, air, last)
    ref = air_time_ref(forces, 15.0, 0.02, air, last)
    for g, r, name in zip(got, ref, ("air_time", "last_contact", "first_contact_air")):
        np.testing.assert_allclose(g, r, rtol=1e-6, atol=1e-7, err_msg=name)
    assert 0 < np.count_nonzero(ref[2]) < ref[2].size  # some touch-downs, not all


def test_feet_air_time_scripted_sequence():
    """One foot: stand, lift for 4 steps, touch down, stand, a one-step flicker off and back."""
    dt = 0.02
    contacts = [1, 0, 0, 0, 0, 1, 1, 0, 1]
    exp_air = [0, 0, 1, 2, 3, 0, 0, 0, 0]
    exp_first = [0, 0, 0, 0, 0, 4, 0, 0, 0]  # touch-down reports 4 dt, then nothing
    air = np.zeros((1, 4))
    last = np.ones((1, 4), dtype=int)
    for n, c in enumerate(contacts):
        f = np.zeros((1, NUM_SENSED, 3))
        f[0, FEET:, 2] = -30.0 * c  # |F_z| counts, so a negative vertical force is contact too
        f[0, FEET:, :2] = 100.0  # tangential force does not count
        air, last, first = run_air_time(f, 1.0, dt, air, last)
        np.testing.assert_allclose(air[0], exp_air[n] * dt, atol=1e-7, err_msg=f"step {n}")
        np.testing.assert_allclose(first[0], exp_first[n] * dt, atol=1e-7, err_msg=f"step {n}")
        np.testing.assert_array_equal(last[0], c)


# ---------------------------------------------------------------------------------------------
# privileged_features
# ---------------------------------------------------------------------------------------------


def test_privileged_features_matches_reference():
    rng = np.random.default_rng(11)
    forces = random_forces(rng, scale=5.0)
    air = rng.uniform(0, 1, (E, 4))
    q = random_quat(rng, E)
    out = wp.zeros((E, NUM_PRIVILEGED), dtype=float, device="cpu")
    launch(privileged_features, E, [to_wp(forces, wp.vec3), to_wp(air, float), to_wp(q, wp.quat), 8.0, 0.1, out])
    norm = np.linalg.norm(forces, axis=2)
    feet_b = quat_rotate_inv(q[:, None, :], forces[:, FEET : FEET + 4]) * 0.1
    ref = np.hstack(
        [
            air,
            (norm[:, THIGHS : THIGHS + 4] > 8.0).astype(float),
            (norm[:, CALVES : CALVES + 4] > 8.0).astype(float),
            feet_b.reshape(E, 12),
        ]
    )
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-5, atol=1e-6)
    assert 0 < ref[:, 4:12].mean() < 1


# ---------------------------------------------------------------------------------------------
# rewards
# ---------------------------------------------------------------------------------------------

BPE = 17
FOOT_BODY = np.array([4, 8, 12, 16])
N_GRID, RES = 21, 0.2


def reward_inputs(rng):
    cmd = rng.uniform(-1, 1, (E, 3))
    cmd[: E // 4, :2] *= 0.05  # standing commands: |c_xy| < 0.1, air-time reward off
    forces = random_forces(rng)
    forces[::3, FEET + 1, :2] *= 50.0  # stumbling feet
    forces[1::3, FEET + 2, :2] = 4.0 * np.abs(forces[1::3, FEET + 2, 2:]) * [0.6, 0.8]  # stumble at ratio 3, not 5
    first = np.where(rng.random((E, 4)) < 0.4, rng.uniform(0.05, 1.0, (E, 4)), 0.0)
    base_pos = np.column_stack([rng.uniform(-2.5, 2.5, (E, 2)), rng.uniform(0.2, 0.5, E)])
    base_pos[-3:, :2] = 5.0  # off the height grid
    kp = rng.uniform(10, 40, (E, 18))
    kp[::4] *= 20.0  # saturating torques
    return dict(
        base_pos=base_pos,
        lin=rng.normal(scale=0.7, size=(E, 3)),
        ang=rng.normal(scale=0.7, size=(E, 3)),
        grav=rng.normal(size=(E, 3)) * 0.3 + [0, 0, -1],
        cmd=cmd,
        joint_q=rng.normal(size=(E, 19)),
        joint_qd=rng.normal(size=(E, 18)),
        last_qd=rng.normal(size=(E, 12)),
        target=rng.normal(size=(E, 19)),
        kp=kp,
        kd=rng.uniform(0.2, 1.0, (E, 18)),
        torque_limit=rng.uniform(15, 30, 12),
        actions=rng.normal(size=(E, 12)),
        last_actions=rng.normal(size=(E, 12)),
        forces=forces,
        first=first,
        last_contact=rng.integers(0, 2, (E, 4)),
        body_qd=rng.normal(size=(E * BPE, 6)),
        env_tile=rng.integers(0, 2, E),
        heights=rng.uniform(-0.1, 0.1, (2, N_GRID, N_GRID)),
        params=dict(tracking_sigma=0.25, base_height_target=0.3, air_time_target=0.5, dt=0.02),
    )


def reward_forms(reward_set):
    """The kernel's form parameters of a named set of REWARD_SETS."""
    s = REWARD_SETS[reward_set]
    return dict(base_flat_form=s["base_flat_form"], stumble_ratio=s["stumble_ratio"],
                air_time_moving_only=s["air_time_moving_only"])


def rewards_ref(d, weights, forms):
    """The 14 raw terms r_i per legged_gym / Isaac Lab, or Table II's forms, then weights * dt * r.
    Joint velocities and accelerations follow Table II's row labels, not its formulas."""
    p = d["params"]
    v, w, g, c = d["lin"], d["ang"], d["grav"], d["cmd"]
    qd = d["joint_qd"][:, 6:]
    tau = d["kp"][:, 6:] * (d["target"][:, 7:] - d["joint_q"][:, 7:]) - d["kd"][:, 6:] * qd
    tau = np.clip(tau, -d["torque_limit"], d["torque_limit"])
    first = d["first"]
    moving = (np.linalg.norm(c[:, :2], axis=1) > 0.1) | (not forms["air_time_moving_only"])
    air = np.sum((first - p["air_time_target"]) * (first > 0), axis=1) * moving
    F = d["forces"][:, FEET : FEET + 4]
    stumble = np.any(np.linalg.norm(F[..., :2], axis=-1) > forms["stumble_ratio"] * np.abs(F[..., 2]), axis=1)
    flat = (1 - g[:, 2]) ** 2 if forms["base_flat_form"] == "level" else g[:, 0] ** 2 + g[:, 1] ** 2
    foot_v = d["body_qd"].reshape(E, BPE, 6)[:, FOOT_BODY, :2]
    slide = np.sum(np.linalg.norm(foot_v, axis=-1) * d["last_contact"], axis=1)
    b = d["base_pos"]
    h = terrain_height_ref(d["heights"], d["env_tile"], b[:, 0], b[:, 1], RES)
    r = np.column_stack(
        [
            np.exp(-np.sum((c[:, :2] - v[:, :2]) ** 2, axis=1) / p["tracking_sigma"]),
            np.exp(-((c[:, 2] - w[:, 2]) ** 2) / p["tracking_sigma"]),
            np.ones(E),
            flat,
            air,
            v[:, 2] ** 2,
            w[:, 0] ** 2 + w[:, 1] ** 2,
            np.sum(((qd - d["last_qd"]) / p["dt"]) ** 2, axis=1),  # joint accelerations
            np.sum(qd**2, axis=1),  # joint velocities
            np.sum(tau**2, axis=1),
            (b[:, 2] - h - p["base_height_target"]) ** 2,
            np.sum((d["actions"] - d["last_actions"]) ** 2, axis=1),
            stumble.astype(float),
            slide,
        ]
    )
    return r * weights * p["dt"]


def run_rewards(d, weights, only_positive, forms):
    p = d["params"]
    terms = wp.zeros((E, len(REWARD_TERMS)), dtype=float, device="cpu")
    total = wp.zeros(E, dtype=float, device="cpu")
    launch(
        rewards,
        E,
        [
            to_wp(d["base_pos"], wp.vec3),
            to_wp(d["lin"], wp.vec3),
            to_wp(d["ang"], wp.vec3),
            to_wp(d["grav"], wp.vec3),
            to_wp(d["cmd"], wp.vec3),
            to_wp(d["joint_q"], float),
            to_wp(d["joint_qd"], float),
            to_wp(d["last_qd"], float),
            to_wp(d["target"], float),
            to_wp(d["kp"], float),
            to_wp(d["kd"], float),
            to_wp(d["torque_limit"], float),
            to_wp(d["actions"], float),
            to_wp(d["last_actions"], float),
            to_wp(d["forces"], wp.vec3),
            to_wp(d["first"], float),
            to_wp(d["last_contact"], int),
            to_wp(d["body_qd"], wp.spatial_vector),
            BPE,
            to_wp(FOOT_BODY, int),
            to_wp(d["env_tile"], int),
            to_wp(d["heights"], float),
            RES,
            to_wp(weights, float),
            p["tracking_sigma"],
            p["base_height_target"],
            p["air_time_target"],
            int(forms["base_flat_form"] == "level"),
            int(forms["air_time_moving_only"]),
            forms["stumble_ratio"],
            p["dt"],
            only_positive,
            terms,
            total,
        ],
    )
    return terms.numpy(), total.numpy()


@pytest.mark.parametrize("reward_set", REWARD_SETS)
@pytest.mark.parametrize("only_positive", [0, 1])
def test_rewards_term_by_term(only_positive, reward_set):
    rng = np.random.default_rng(12)
    d = reward_inputs(rng)
    forms = reward_forms(reward_set)
    weights = np.array([REWARD_SETS[reward_set][name] for name in REWARD_TERMS])  # totals of both signs here
    terms, total = run_rewards(d, weights, only_positive, forms)
    ref = rewards_ref(d, weights, forms)
    for i, name in enumerate(REWARD_TERMS):
        np.testing.assert_allclose(terms[:, i], ref[:, i], rtol=2e-5, atol=1e-7, err_msg=name)
        assert np.any(ref[:, i] != 0), name  # every term is exercised
    raw = ref.sum(axis=1)
    assert np.any(raw < 0) and np.any(raw > 0)
    expect = np.maximum(raw, 0.0) if only_positive else raw
    np.testing.assert_allclose(total, expect, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("reward_set", REWARD_SETS)
def test_rewards_unit_weights_isolate_each_term(reward_set):
    """One weight at a time equal to 1: only that column is non-zero and equals dt * r_i."""
    rng = np.random.default_rng(13)
    d = reward_inputs(rng)
    forms = reward_forms(reward_set)
    for i, name in enumerate(REWARD_TERMS):
        w = np.zeros(len(REWARD_TERMS))
        w[i] = 1.0
        terms, total = run_rewards(d, w, 0, forms)
        ref = rewards_ref(d, w, forms)
        np.testing.assert_allclose(terms, ref, rtol=2e-5, atol=1e-7, err_msg=name)
        np.testing.assert_allclose(total, ref[:, i], rtol=2e-5, atol=1e-7, err_msg=name)


def test_reward_forms_by_hand():
    """An upright base, one foot pushing sideways at 4 |F_z| and a touch-down after 0.3 s under a standing
    command: Table II's forms pay (1 - g_z)^2 = 4, a stumble and the air time; ours pay none of them."""
    d = reward_inputs(np.random.default_rng(16))
    d["grav"][0], d["cmd"][0], d["first"][0] = [0.0, 0.0, -1.0], [0.0, 0.0, 0.5], [0.3, 0.0, 0.0, 0.0]
    d["forces"][0, FEET : FEET + 4] = [[4.0, 0.0, 1.0], [0.0, 0.0, 10.0], [0.0, 0.0, 10.0], [0.0, 0.0, 10.0]]
    w = np.array([name in ("base_flat", "feet_air_time", "feet_stumble") for name in REWARD_TERMS], float)
    cols = [REWARD_TERMS.index(name) for name in ("base_flat", "feet_air_time", "feet_stumble")]
    dt = d["params"]["dt"]
    paper, _ = run_rewards(d, w, 0, reward_forms("paper"))
    tuned, _ = run_rewards(d, w, 0, reward_forms("tuned"))
    np.testing.assert_allclose(paper[0, cols], [4.0 * dt, (0.3 - 0.5) * dt, dt], rtol=1e-6)
    np.testing.assert_allclose(tuned[0, cols], 0.0, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# reward sets (warpadv.simulation.config.REWARD_SETS) and the task's --reward-weights
# ---------------------------------------------------------------------------------------------

# Table II and its note, written out here independently of REWARD_SETS.
TABLE_II = dict(
    tracking_lin_vel=2.5, tracking_ang_vel=0.75, alive=0.2, base_flat=0.1, feet_air_time=1.0, lin_vel_z=-2.0,
    ang_vel_xy=-0.05, joint_acc=-5e-7, joint_vel=-5e-3, torques=-2.5e-5, base_height=-5.0, action_rate=-0.05,
    feet_stumble=-0.5, feet_slide=-0.1, base_flat_form="level", stumble_ratio=3.0, air_time_moving_only=False,
)
# The tuned set: the RewardCfg defaults before the sets existed (finding 6).
TUNED = dict(
    tracking_lin_vel=1.5, tracking_ang_vel=0.75, alive=0.25, base_flat=-1.0, feet_air_time=0.01, lin_vel_z=-2.0,
    ang_vel_xy=-0.05, joint_acc=-2.5e-7, joint_vel=-1e-4, torques=-2e-4, base_height=-2.0, action_rate=-0.01,
    feet_stumble=-0.1, feet_slide=-0.1, base_flat_form="tilt", stumble_ratio=5.0, air_time_moving_only=True,
)
OURS = dict(tracking_sigma=0.25, base_height_target=0.32, air_time_target=0.5, only_positive=True)  # both sets


def reward_fields(cfg):
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}


@pytest.mark.parametrize("reward_set, expected", [("paper", TABLE_II), ("tuned", TUNED)])
def test_reward_sets_resolve_exactly(reward_set, expected):
    assert reward_fields(RewardCfg().resolve(reward_set)) == {**expected, **OURS}
    assert set(REWARD_SETS[reward_set]) == {f.name for f in dataclasses.fields(RewardCfg) if f.default is None}


@pytest.mark.parametrize("task_cls", [LocomotionTask, AttackTask, FinetuneTask])
def test_reward_weights_flag_picks_the_set(task_cls):
    # a finetune's default is its victim's set (test_resume), the other tasks' is tuned
    tuned = tyro.cli(task_cls, args=["--reward-weights", "tuned"] if task_cls is FinetuneTask else [])
    paper = tyro.cli(task_cls, args=["--reward-weights", "paper"])
    assert reward_fields(tuned.env.rewards) == {**TUNED, **OURS}
    assert reward_fields(paper.env.rewards) == {**TABLE_II, **OURS}
    assert paper.reward_weights == "paper"
    assert _jsonable(paper)["env"]["rewards"] == {**TABLE_II, **OURS}  # what train.py writes to task.json
    if task_cls is FinetuneTask:  # its own env default keeps its stochastic terminations
        assert paper.env.terminations.stochastic


def test_explicit_reward_flag_wins_over_the_set():
    """Even a value equal to the other set's: a flag is never told apart from a default by its value."""
    task = tyro.cli(LocomotionTask, args=["--reward-weights", "paper", "--env.rewards.feet-air-time", "0.01",
                                          "--env.rewards.base-flat-form", "tilt", "--env.rewards.alive", "2.0"])
    assert reward_fields(task.env.rewards) == {**TABLE_II, **OURS, "feet_air_time": 0.01, "base_flat_form": "tilt",
                                               "alive": 2.0}


def test_reward_set_fills_a_task_env_without_changing_it():
    """The README's GentleTask way (EnvCfg(rewards=RewardCfg(feet_air_time=2.0))), shared by two tasks."""
    shared = EnvCfg(rewards=RewardCfg(feet_air_time=2.0))
    paper = LocomotionTask(env=shared, reward_weights="paper")
    tuned = LocomotionTask(env=shared)
    assert reward_fields(paper.env.rewards) == {**TABLE_II, **OURS, "feet_air_time": 2.0}
    assert reward_fields(tuned.env.rewards) == {**TUNED, **OURS, "feet_air_time": 2.0}
    assert shared.rewards.alive is None and dataclasses.replace(paper).env.rewards == paper.env.rewards


@pytest.mark.parametrize("reward_set", REWARD_SETS)
def test_env_launches_the_rewards_with_its_sets_forms(reward_set):
    """Go2Env's launch: the set's weights, base-flat form and dt reach the kernel (EnvCfg() resolves to tuned)."""
    import torch

    from warpadv.simulation.env import Go2Env

    cfg = EnvCfg() if reward_set == "tuned" else EnvCfg(rewards=RewardCfg().resolve(reward_set))
    env = Go2Env(cfg, 2, device="cpu", seed=0)
    env.step(torch.zeros(2, 12))
    w, dt, g = REWARD_SETS[reward_set], env.step_dt, env.gravity_b.numpy().astype(float)
    flat = (1 - g[:, 2]) ** 2 if w["base_flat_form"] == "level" else g[:, 0] ** 2 + g[:, 1] ** 2
    terms = env.reward_terms.numpy()
    np.testing.assert_allclose(terms[:, REWARD_TERMS.index("alive")], w["alive"] * dt, rtol=1e-6)
    np.testing.assert_allclose(terms[:, REWARD_TERMS.index("base_flat")], w["base_flat"] * dt * flat, rtol=1e-4)


def test_unknown_reward_set_is_one_line():
    with pytest.raises(UserError, match="unknown reward set 'papr': pass --reward-weights tuned or paper"):
        LocomotionTask(reward_weights="papr")


# ---------------------------------------------------------------------------------------------
# terminations
# ---------------------------------------------------------------------------------------------


def run_terminations(base_pos, grav, lin, forces, theta_limit, force_threshold):
    n = len(base_pos)
    terminated = wp.zeros((n, 2), dtype=int, device="cpu")
    violation = wp.zeros((n, 2), dtype=float, device="cpu")
    non_finite = wp.zeros(n, dtype=int, device="cpu")
    launch(
        terminations,
        n,
        [to_wp(base_pos, wp.vec3), to_wp(grav, wp.vec3), to_wp(lin, wp.vec3), to_wp(forces, wp.vec3),
         theta_limit, force_threshold, terminated, violation, non_finite],
    )
    return terminated.numpy(), violation.numpy(), non_finite.numpy()


def test_terminations_matches_reference():
    rng = np.random.default_rng(14)
    q = random_quat(rng, E)
    grav = quat_rotate_inv(q, np.tile([0.0, 0.0, -1.0], (E, 1)))
    forces = random_forces(rng, scale=3.0)
    for row in range(BASE, HIPS + 4):  # a big force on the base or on each hip in turn
        forces[row :: 6, row] *= 10.0
    forces[:, THIGHS:] *= 100.0  # thighs, calves and feet never terminate
    term, viol, bad = run_terminations(rng.normal(size=(E, 3)), grav, rng.normal(size=(E, 3)), forces, 1.0, 40.0)
    z_axis = quat_rotate(q, np.tile([0.0, 0.0, 1.0], (E, 1)))
    tilt = np.arccos(np.clip(z_axis[:, 2], -1, 1))
    fmax = np.linalg.norm(forces[:, BASE_AND_HIPS], axis=2).max(axis=1)
    ref = np.column_stack([np.maximum(tilt - 1.0, 0), np.maximum(fmax - 40.0, 0)])
    np.testing.assert_allclose(viol, ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(term, (ref > 0).astype(int))
    assert 0 < term[:, 0].mean() < 1 and 0 < term[:, 1].mean() < 1
    np.testing.assert_array_equal(bad, 0)



def test_terminations_upright_and_non_finite():
    n = 8
    pos = np.zeros((n, 3))
    grav = np.tile([0.0, 0.0, -1.0], (n, 1))
    lin = np.zeros((n, 3))
    pos[1, 0] = np.nan
    lin[3, 2] = np.inf
    grav[5, 1] = -np.inf
    term, viol, bad = run_terminations(pos, grav, lin, np.zeros((n, NUM_SENSED, 3)), 0.5, 1.0)
    np.testing.assert_array_equal(bad, [0, 1, 0, 1, 0, 1, 0, 0])
    ok = [0, 2, 4, 6, 7]
    np.testing.assert_array_equal(term[ok], 0)
    np.testing.assert_allclose(viol[ok], 0.0, atol=1e-6)
    # Upside down: tilt = pi.
    _, viol, _ = run_terminations(pos[:1], -grav[:1], lin[:1], np.zeros((1, NUM_SENSED, 3)), 0.5, 1.0)
    np.testing.assert_allclose(viol[0, 0], np.pi - 0.5, atol=1e-5)


def quarantine_reference(safe_q, max_speed, q, qd, warm, diverged):
    q, qd, warm, diverged = q.copy(), qd.copy(), warm.copy(), diverged.copy()
    bad = ~np.isfinite(q).all(axis=1) | ~(np.abs(qd) <= max_speed).all(axis=1)
    q[bad], qd[bad], warm[bad] = safe_q[bad], 0.0, 0.0
    diverged[bad] = 1
    return q, qd, warm, diverged


def test_quarantine_diverged_matches_reference():
    rng = np.random.default_rng(11)
    n = 12
    f32 = np.float32
    safe_q = rng.normal(size=(n, 19)).astype(f32)
    q, qd = rng.normal(size=(n, 19)).astype(f32), rng.normal(scale=5.0, size=(n, 18)).astype(f32)
    warm = rng.normal(size=(n, 18)).astype(f32)
    q[1, 4], q[2, 0], qd[3, 7], qd[4, 2], qd[5, 9] = np.nan, np.inf, np.nan, -np.inf, 250.0  # 250 > max_speed
    diverged = np.zeros(n, np.int32)
    diverged[6] = 1  # an earlier substep's flag stays set
    arrays = [to_wp(q, float), to_wp(qd, float), to_wp(warm, float), to_wp(diverged, int)]
    launch(quarantine_diverged, n, [to_wp(safe_q, float), 100.0, *arrays])
    want = quarantine_reference(safe_q, 100.0, q, qd, warm, diverged)
    for got, ref in zip(arrays, want):
        np.testing.assert_array_equal(got.numpy(), ref)
    np.testing.assert_array_equal(arrays[3].numpy(), [0, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0])


# ---------------------------------------------------------------------------------------------
# termination_probability (CaT)
# ---------------------------------------------------------------------------------------------


def run_probability(violation, c_max, p_max):
    delta = wp.zeros(len(violation), dtype=float, device="cpu")
    launch(termination_probability, len(violation), [to_wp(violation, float), to_wp(c_max, float), to_wp(p_max, float), delta])
    return delta.numpy()


def test_termination_probability_matches_reference():
    rng = np.random.default_rng(15)
    c_max = np.array([0.5, 20.0, 2.0])
    p_max = np.array([0.3, 0.9, 0.6])
    viol = rng.uniform(0, 1.5, (E, 3)) * c_max
    viol[rng.random((E, 3)) < 0.3] = 0.0
    delta = run_probability(viol, c_max, p_max)
    ref = np.max(p_max * np.clip(viol / c_max, 0, 1), axis=1)
    np.testing.assert_allclose(delta, ref, rtol=1e-6, atol=1e-7)


def test_termination_probability_edges():
    c_max = np.array([0.5, 20.0])
    p_max = np.array([0.4, 0.9])
    viol = np.array(
        [
            [0.0, 0.0],  # no violation -> 0
            [0.5, 0.0],  # exactly c_max -> p_max
            [7.0, 0.0],  # beyond c_max saturates
            [0.0, 20.0],
            [0.0, 1e4],
            [3.0, 25.0],  # both saturated -> the larger p_max
            [-1.0, -5.0],  # negative (never produced, but must not give a negative probability)
            [0.25, 0.0],  # half of c_max -> half of p_max
        ]
    )
    np.testing.assert_allclose(run_probability(viol, c_max, p_max), [0, 0.4, 0.4, 0.9, 0.9, 0.9, 0, 0.2], atol=1e-7)
