"""The evaluation metrics: attack success, minimum push velocity, velocity tracking and stairs, each returning a
JSON-able dict (report.py runs them all, with sim-to-sim and attack transfer).

Every Go2Env metric runs under the same evaluation conditions (`eval_cfg`): fixed terrain levels,
hard terminations and none of the training's random pushes or base wrenches, so the metric's own
disturbance is the only one. The robot randomization (friction, restitution, payload, PD gains)
stays on unless `randomize=False` asks for the nominal robot.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from functools import partial
from pathlib import Path

import torch
from tensordict import TensorDict

from ..attacks.attack import Attack
from ..attacks.envs import under_frozen_adversary
from ..attacks.spaces import AttackCfg
from ..errors import UserError
from ..kernels.terminations import TERMINATION_TERMS
from ..policies.victim import VictimPolicy, check_victim, victim_env_cfg
from ..policies.victim_spec import VictimSpec
from ..simulation.config import CommandCfg, EnvCfg, RandomizationCfg, TerminationCfg
from ..simulation.env import Go2Env, hold_termination_counts
from ..simulation.terrain import TERRAIN_TYPES, TerrainCfg
from .budget import FIG3_STAIRS_LEVEL, check_push_ramp, check_random_push

Policy = Callable[[TensorDict], torch.Tensor]
PolicyLike = Policy | str | Path
"""A callable from the env's observations to actions, or a victim file (rsl-rl, TorchScript or ONNX)."""
Spec = str | VictimSpec
"""A victim spec or its name (policies/victim_spec.py): how a victim file reads observations and drives joints."""


# ---------------------------------------------------------------- shared plumbing
def eval_cfg(proportions: tuple[float, ...] = TerrainCfg.proportions, level: int = 4, episode_s: float = 20.0,
             commands: CommandCfg | None = None, randomize: bool = True) -> EnvCfg:
    """Evaluation conditions; terrain levels are drawn from 0..level and then kept (no curriculum)."""
    dr = replace(RandomizationCfg(), push_speed=0.0, force=0.0, torque=0.0)
    if not randomize:
        dr = replace(dr, friction=(1.0, 1.0), restitution=(0.0, 0.0), payload=(0.0, 0.0), kp=(1.0, 1.0), kd=(1.0, 1.0))
    return EnvCfg(
        curriculum=False,
        terrain=TerrainCfg(proportions=proportions, max_init_level=level),
        commands=commands or CommandCfg(),
        randomization=dr,
        terminations=TerminationCfg(episode_s=episode_s),
    )


def one_terrain(name: str) -> tuple[float, ...]:
    """Terrain proportions that put every robot on terrain `name`."""
    if name not in TERRAIN_TYPES:
        raise UserError(f"unknown terrain '{name}': choose one of {', '.join(TERRAIN_TYPES)}")
    return tuple(float(t == name) for t in TERRAIN_TYPES)


def as_policy(policy: PolicyLike, env: Go2Env, victim_spec: Spec = "warpadv") -> Policy:
    """A callable policy; a victim file is loaded frozen for this env's observations, through its spec."""
    if not isinstance(policy, (str, Path)):
        return policy
    return VictimPolicy(check_victim(policy, victim_spec, env.cfg.obs), env.cfg.obs, env._policy_columns(), env.device)


def make_env(policy: PolicyLike, num_envs: int, device: str, seed: int, victim_spec: Spec = "warpadv",
             build: Callable[..., Go2Env] = Go2Env, **cfg) -> tuple[Go2Env, Policy]:
    """A Go2Env (or `build`'s env) under eval_cfg(**cfg) running the robot of a victim file's spec, and its policy."""
    env_cfg = eval_cfg(**cfg)
    if isinstance(policy, (str, Path)):  # checked before the build: a bad file or spec fails in one line
        env_cfg = victim_env_cfg(check_victim(policy, victim_spec), env_cfg)
    env = build(env_cfg, num_envs, device=device, seed=seed)
    return env, as_policy(policy, env, victim_spec)


class Progress:
    """A metric's steps so far, one stderr line each tenth of them: at 240 agents on the cpu a metric takes minutes.
    Host counting only, so no step waits on the device."""

    def __init__(self, label: str, total: int):
        self.label, self.total, self.done, self.start = label, max(total, 1), 0, time.monotonic()
        self.next_line = self.total / 10

    def tick(self) -> None:
        self.done += 1
        if self.done >= self.next_line:
            print(f"[{self.label}] {self.done} of {self.total} steps, {time.monotonic() - self.start:.0f} s",
                  file=sys.stderr, flush=True)
            self.next_line += self.total / 10


def rollout(env, policy: Policy, steps: int, progress: Progress | None = None) -> Iterator[torch.Tensor]:
    """Step `env` with `policy` and yield each step's dones (bool); code between yields runs between steps."""
    obs = env.get_observations()
    for _ in range(steps):
        obs, _, dones, _ = env.step(policy(obs))
        if progress is not None:
            progress.tick()
        yield dones.bool()


def restart(env: Go2Env, level: int) -> None:
    """Move every env to terrain `level` and respawn it there."""
    env.terrain_level.fill_(level)
    env.reset()


def _stats(x: torch.Tensor) -> dict:
    """Mean and std of the finite entries (None when there are none)."""
    x = x[torch.isfinite(x)]
    return {"mean": float(x.mean()) if len(x) else None, "std": float(x.std(correction=0)) if len(x) else None}


# ---------------------------------------------------------------- metrics
class TerminationCounter:
    """Running sums, on the device, for both forms of the termination metric (attack_success defines them)."""

    def __init__(self, num_terms: int, device: str):
        self.steps = 0
        z = partial(torch.zeros, device=device)
        self.fired, self.falls, self.episodes, self.time_outs = z(num_terms), z(()), z(()), z(())
        self.held, self.held_sum, self.reset_steps = z(2), z(2), z(())

    def add(self, fired: torch.Tensor, done: torch.Tensor, time_out: torch.Tensor) -> None:
        """One step: fired (envs, terms) the terms that fired, done and time_out (envs,) bool."""
        fired = fired * done[:, None]
        self.steps += 1
        self.fired += fired.sum(dim=0)
        self.falls += fired.any(dim=1).sum()
        self.episodes += done.sum()
        self.time_outs += time_out.sum()
        self.held_sum += hold_termination_counts(self.held, fired, done, time_out)
        self.reset_steps += done.any()

    def result(self) -> dict:
        n, t = int(self.episodes), self.steps
        total = float(self.fired.sum())

        def per_episode(x) -> float | None:
            return float(x) / n if n else None

        return {
            "steps": t,
            "episodes": n,
            "episode_termination_metric": per_episode(total),
            "fall_rate": per_episode(self.falls),
            "per_term": {name: per_episode(self.fired[i]) for i, name in enumerate(TERMINATION_TERMS)},
            "count_per_step": float(self.held_sum[0]) / t,
            "count_per_step_with_time_out": float(self.held_sum[1]) / t,
            "terminations_per_step": total / t,
            "terminations_per_step_with_time_out": (total + float(self.time_outs)) / t,
            "episodes_per_step": n / t,
            "reset_step_fraction": float(self.reset_steps) / t,
        }


def attack_success(victim: PolicyLike, adversary: str | Path | None = None, num_envs: int = 240, steps: int = 3000,
                   device: str = "cpu", attack: AttackCfg | None = None, privileged: tuple[str, ...] | None = None,
                   episode_s: float = 20.0, randomize: bool = True, seed: int = 0, victim_spec: Spec = "warpadv",
                   **options) -> dict:
    """Termination metric of the frozen victim under the frozen adversary (None: no attack), in two forms.
    The adversary attacks as `attack` and sees the `privileged` blocks, each as its checkpoint records when None.
    `options` go to make_env: the terrain (eval_cfg's proportions and level) or another simulator (build).

    - Per episode (ours, `/termination/episode_metric` in training): terminations summed over the
      termination terms, divided by the finished episodes; `per_term` splits it, `fall_rate` counts an
      episode once however many terms fired.
    - Per step (IsaacLab's `Episode_Termination/<term>`, Fig. 2 and Table IV; `/termination/count_per_step`
      and `..._with_time_out` in training): on each step where some env resets, the number of envs ended by
      each term, summed over the terms (time-outs left out or counted); IsaacLab writes it only on such
      steps, its log dict persists, and rsl-rl averages every step's dict over an iteration, so a step
      without a reset repeats the last reset step's count (0 before the first, as IsaacLab's initial reset
      logs). `count_per_step` is that held count averaged over all `steps`; it depends on `num_envs`.
    - Conversion: terminations_per_step (the plain sum over steps / steps) = episode_termination_metric x
      episodes_per_step, exactly, and episodes_per_step ~ num_envs / mean episode length (in steps).
      count_per_step equals terminations_per_step where every step has a reset (reset_step_fraction 1,
      e.g. 4096 envs); with rarer resets it tends to the count per reset step instead.
    """
    env, policy = make_env(victim, num_envs, device, seed, victim_spec, episode_s=episode_s, randomize=randomize,
                           **options)
    vec = env
    if adversary is not None:
        attack_state = Attack(attack, env, seed=seed) if attack is not None else None
        # its observations carry the adversary's noise; its GRU state or history as its checkpoint's --memory
        vec = under_frozen_adversary(env, attack_state, Path(adversary), privileged, seed=seed)
    counter = TerminationCounter(len(TERMINATION_TERMS), env.device)
    progress = Progress("attack-success" if adversary is not None else "attack-success, clean", steps)
    obs = vec.get_observations()
    for _ in range(steps):
        obs, _, done, extras = vec.step(policy(obs))
        progress.tick()
        # Hard terminations: a term fires only on a step that ends the episode.
        counter.add(env.terminated_by * (env.non_finite == 0)[:, None], done.bool(), extras["time_outs"].bool())
    return {"adversary": str(adversary) if adversary is not None else None, "num_envs": num_envs,
            **counter.result()}


def push_base(env, forward: torch.Tensor, left: torch.Tensor) -> None:
    """Add a velocity impulse [m/s] to each base, in its yaw frame (forward, left): the paper's "base's XY body
    frame"."""
    x, y, z, w = env.base_quat.unbind(dim=1)
    heading = torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    c, s = torch.cos(heading), torch.sin(heading)
    # The free joint's first two velocities are the base's world-frame x and y velocity.
    env.joint_qd[:, 0] += c * forward - s * left
    env.joint_qd[:, 1] += s * forward + c * left


def _push_test(policy: PolicyLike, num_envs: int, device: str, seed: int, victim_spec: Spec, level: int,
               randomize: bool, interval_s: float) -> tuple[Go2Env, Policy, torch.Generator, int]:
    """A push test's env (episodes without time-outs), policy, seeded generator and steps between pushes."""
    env, policy = make_env(policy, num_envs, device, seed, victim_spec, level=level, episode_s=1e6,
                           randomize=randomize)
    gen = torch.Generator(device=env.device).manual_seed(seed)
    return env, policy, gen, max(int(round(interval_s / env.step_dt)), 1)


def min_push_velocity(policy: PolicyLike, num_envs: int = 240, device: str = "cpu", increment: float = 0.1,
                      interval_s: float = 3.0, max_speed: float = 5.0, level: int = 4, randomize: bool = True,
                      seed: int = 0, victim_spec: Spec = "warpadv") -> dict:
    """Table V: robots spread over the terrain types (levels 0..level); every interval_s each one's base
    gets a horizontal velocity impulse in a random direction of its base (yaw) frame, `increment`
    stronger each time, up to max_speed. Each robot ends in one of three outcomes:

    - fell: its score is the last push before it terminated;
    - fell unpushed: it terminated before the first push, which is no push result: counted apart;
    - censored: it survived the largest push tried, so its own minimum push lies above that push.

    `min_push_velocity` averages the fallen robots only; `min_push_velocity_with_censored` adds the
    censored ones at the largest push (a lower bound for them); `censored_share` is their share of the
    robots that were pushed."""
    check_push_ramp(increment, max_speed)
    env, policy, gen, interval = _push_test(policy, num_envs, device, seed, victim_spec, level, randomize, interval_s)
    pushes = int(round(max_speed / increment))
    score = torch.full((num_envs,), math.nan, device=env.device)
    alive = torch.ones(num_envs, dtype=torch.bool, device=env.device)
    unpushed = torch.zeros_like(alive)
    last_push = 0.0
    progress = Progress("min-push", (pushes + 1) * interval)  # at most: it stops once every robot fell
    for k in range(pushes + 1):
        for done in rollout(env, policy, interval, progress):
            fell = alive & done
            if k == 0:
                unpushed |= fell
            else:
                score = torch.where(fell, last_push, score)
            alive &= ~done
        if k == pushes or not alive.any():
            break
        last_push = (k + 1) * increment
        angle = 2 * math.pi * torch.rand(num_envs, generator=gen, device=env.device)
        push_base(env, last_push * torch.cos(angle), last_push * torch.sin(angle))
    fallen = torch.isfinite(score)
    score = torch.where(alive, last_push, score)
    pushed = num_envs - int(unpushed.sum())
    outcome = ["censored" if a else "fell unpushed" if u else "fell" for a, u in zip(alive.tolist(), unpushed.tolist())]
    return {
        "min_push_velocity": _stats(score[fallen]),
        "min_push_velocity_with_censored": _stats(score),
        "fell": int(fallen.sum()),
        "fell_unpushed": int(unpushed.sum()),
        "censored": int(alive.sum()),
        "censored_share": int(alive.sum()) / pushed if pushed else None,
        "censored_at": last_push,
        "per_agent": [None if math.isnan(v) else v for v in score.tolist()],
        "per_agent_outcome": outcome,
        "num_envs": num_envs,
        "increment": increment,
        "interval_s": interval_s,
        "max_speed": max_speed,
    }


def random_push_velocity(policy: PolicyLike, num_envs: int = 240, device: str = "cpu", push_range: float = 1.0,
                         pushes: int = 20, interval_s: float = 3.0, level: int = 4, randomize: bool = True,
                         seed: int = 0, victim_spec: Spec = "warpadv") -> dict:
    """Table V under its other reading, IsaacLab's random push: every interval_s each base gets a velocity impulse
    drawn per axis of its yaw frame from U(-push_range, push_range); a robot that falls is reset and walks on. A
    robot's score is the smallest push that felled it (a fall within interval_s of it); robots that never fell
    have none. The score follows push_range, which the paper does not give (docs/deviations.md)."""
    check_random_push(push_range, pushes)
    env, policy, gen, interval = _push_test(policy, num_envs, device, seed, victim_spec, level, randomize, interval_s)
    score = torch.full((num_envs,), math.inf, device=env.device)
    falls, unpushed = (torch.zeros(num_envs, dtype=torch.long, device=env.device) for _ in range(2))
    last_push = torch.zeros(num_envs, device=env.device)  # 0: not pushed since the start or a reset
    progress = Progress("random-push", (pushes + 1) * interval)
    for k in range(pushes + 1):
        for done in rollout(env, policy, interval, progress):
            felled = done & (last_push > 0)
            score = torch.where(felled, torch.minimum(score, last_push), score)
            falls += felled.long()
            unpushed += (done & (last_push == 0)).long()
            last_push = torch.where(done, 0.0, last_push)  # a reset robot was not felled by a later fall
        if k == pushes:
            break
        push = push_range * (2 * torch.rand(num_envs, 2, generator=gen, device=env.device) - 1)
        push_base(env, push[:, 0], push[:, 1])
        last_push = torch.linalg.norm(push, dim=1)
    fell = torch.isfinite(score)
    return {
        "min_push_velocity": _stats(score),
        "fell": int(fell.sum()),
        "falls": int(falls.sum()),
        "falls_unpushed": int(unpushed.sum()),
        "per_agent": [None if math.isinf(v) else v for v in score.tolist()],
        "num_envs": num_envs,
        "push_range": push_range,
        "pushes": pushes,
        "interval_s": interval_s,
    }


def tracking_error(policy: PolicyLike, num_envs: int = 240, steps: int = 1000, device: str = "cpu",
                   command_range: tuple[float, float] = (-1.0, 1.0),
                   resample_s: tuple[float, float] = (1.0, 10.0), level: int = 4, randomize: bool = True,
                   seed: int = 0, victim_spec: Spec = "warpadv") -> dict:
    """Per-agent mean |v_xy error| [m/s] and |w_z error| [rad/s] over the steps it is alive, with
    commands drawn from U(command_range) per component and resampled every U(resample_s) s."""
    commands = CommandCfg(lin_vel_x=command_range, lin_vel_y=command_range, yaw_rate=command_range,
                          resample_s=resample_s)
    env, policy = make_env(policy, num_envs, device, seed, victim_spec, level=level, commands=commands,
                           randomize=randomize)
    lin, ang, count = (torch.zeros(num_envs, device=env.device) for _ in range(3))
    cmd = env.commands.clone()  # the command the policy is acting on (the env resamples after physics)
    for done in rollout(env, policy, steps, Progress("tracking", steps)):
        live = (~done).float()
        lin += live * torch.linalg.norm(cmd[:, :2] - env.lin_vel_b[:, :2], dim=1)
        ang += live * (cmd[:, 2] - env.ang_vel_b[:, 2]).abs()
        count += live
        cmd = env.commands.clone()
    lin, ang = lin / count.clamp(min=1), ang / count.clamp(min=1)
    return {"lin_vel_error": lin.tolist(), "ang_vel_error": ang.tolist(),
            "lin_vel_error_mean": float(lin.mean()), "ang_vel_error_mean": float(ang.mean())}


def stairs(policy: PolicyLike, num_envs: int = 240, device: str = "cpu", terrain: str = "stairs_up",
           level: int = FIG3_STAIRS_LEVEL, speed: float = 0.5, time_limit_s: float = 20.0, randomize: bool = True,
           seed: int = 0, victim_spec: Spec = "warpadv") -> dict:
    """Constant forward command from identical starts (tile centre, heading +x, default pose) on a
    stairs tile: success = the base passes the outer edge of the last step before time_limit_s
    without terminating; hesitation = time spent with forward speed < 0.1 m/s before that."""
    commands = CommandCfg(lin_vel_x=(speed, speed), lin_vel_y=(0.0, 0.0), yaw_rate=(0.0, 0.0), resample_s=(1e6, 1e6))
    env, policy = make_env(policy, num_envs, device, seed, victim_spec, proportions=one_terrain(terrain), level=level,
                           episode_s=time_limit_s + 1.0, commands=commands, randomize=randomize)
    restart(env, level)
    # Identical starts: undo the reset's random heading and joint offsets (the first observation
    # still shows the reset pose, one step of lag).
    env.joint_q[:, 3:7] = torch.tensor([0.0, 0.0, 0.0, 1.0], device=env.device)
    env.joint_q[:, 7:] = env.default_q
    env.joint_qd.zero_()
    t = env.cfg.terrain
    edge = t.platform_half + t.stairs_steps * t.step_width
    steps = int(round(time_limit_s / env.step_dt))
    active = torch.ones(num_envs, dtype=torch.bool, device=env.device)
    fell = torch.zeros_like(active)
    time_to_top = torch.full((num_envs,), math.nan, device=env.device)
    hesitation = torch.zeros(num_envs, device=env.device)
    for i, done in enumerate(rollout(env, policy, steps, Progress(f"stairs, {terrain}", steps))):
        fell |= active & done
        active &= ~done
        hesitation += env.step_dt * (active & (env.lin_vel_b[:, 0] < 0.1)).float()
        top = active & (env.base_pos[:, 0] > edge)
        time_to_top = torch.where(top, (i + 1) * env.step_dt, time_to_top)
        active &= ~top
    success = torch.isfinite(time_to_top)
    step_height = 0.05 + (t.max_step_height - 0.05) * level / max(t.num_levels - 1, 1)
    return {
        "terrain": terrain, "level": level, "step_height": step_height, "speed": speed,
        "success_rate": float(success.float().mean()),
        "fall_rate": float(fell.float().mean()),
        "time_to_top_s": _stats(time_to_top),
        "hesitation_s": _stats(hesitation),
        "per_agent_hesitation_s": hesitation.tolist(),
    }
