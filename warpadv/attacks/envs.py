"""The two envs built on an Attack: AttackEnv (Stage II, the adversary learns against a frozen victim) and
FinetuneEnv (Stage III, the victim learns under a frozen adversary); the adversary's observation, and Shi et
al.'s auxiliary rewards (--shi)."""

from __future__ import annotations

from dataclasses import fields

import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from ..errors import UserError
from ..kernels.observations import NUM_PROPRIO
from ..kernels.shi import SHI_TERMS, shi_rewards
from ..policies.checkpoint import infos, load_checkpoint, mlp_dims
from ..policies.frozen import act, load_frozen_policy
from ..policies.victim import VictimFile, victim_env_cfg
from ..simulation.columns import PRIVILEGED_BLOCKS, actor_columns
from ..simulation.config import EnvCfg
from ..simulation.env import Go2Env
from .attack import Attack
from .memory import ObservationHistory, history_length, recorded_memory, reset_hidden
from .spaces import AttackCfg, action_count, adversary_width


def adversary_observation(env: Go2Env, privileged: tuple[str, ...],
                          history: ObservationHistory | None = None) -> torch.Tensor:
    """The victim's clean observation plus the chosen privileged contact blocks, and under
    --memory history:K the K-1 previous frames of `history`."""
    parts = [env.obs_clean] + [env.privileged[:, PRIVILEGED_BLOCKS[b]] for b in privileged]
    return torch.cat(parts + ([history.past()] if history is not None else []), dim=1)


def rnd_state(env: Go2Env, privileged: tuple[str, ...]) -> torch.Tensor:
    """RND input: the 48 proprioceptive observations (no height scan) and the privileged blocks the
    adversary sees, so that its curiosity reward carries no information it is denied."""
    return torch.cat([env.obs_clean[:, :NUM_PROPRIO]] + [env.privileged[:, PRIVILEGED_BLOCKS[b]] for b in privileged],
                     dim=1)


def adversary_history(env: Go2Env, privileged: tuple[str, ...], memory: str) -> ObservationHistory | None:
    """The frames a history:K adversary remembers: the same 48 proprioceptive and privileged columns
    that RND reads (a past height scan, 187 columns a frame, says little about the gait); None otherwise."""
    k = history_length(memory)
    return ObservationHistory(rnd_state(env, privileged), k) if k > 1 else None


class ShiReward:
    """Shi et al.'s dense auxiliary rewards (kernels/shi.py), weighted by `weights` in SHI_TERMS order."""

    def __init__(self, env: Go2Env, weights: tuple[float, float, float, float, float]):
        self.env, self.weights = env, weights
        self.terms = torch.zeros(env.num_envs, len(SHI_TERMS), device=env.device)
        self._terms = wp.from_torch(self.terms)

    def measure(self) -> None:
        """This step's terms: call after the physics, before the env's finish_step respawns the fallen."""
        e, n = self.env, self.env.num_envs
        wp.launch(shi_rewards, n, [
            e.wp_arrays["gravity_b"], e.wp_arrays["ang_vel_b"], e.state_0.joint_q.reshape((n, 19)),
            e.state_0.joint_qd.reshape((n, 18)), e.control.joint_target_q.reshape((n, 19)),
            e.model.joint_target_ke.reshape((n, 18)), e.model.joint_target_kd.reshape((n, 18)),
            e.kernel_consts["torque_limit"], *self.weights], [self._terms], device=e.wp_device)

    def reward(self, fell: torch.Tensor, finite: torch.Tensor, log: dict) -> torch.Tensor:
        """The measured terms' sum per env, with no alive penalty where the victim fell and nothing in a
        diverged world (whose state may be NaN); each term's mean goes into `log`."""
        self.terms[:, 0].mul_(1.0 - fell)
        self.terms.masked_fill_(~finite[:, None], 0.0)
        means = self.terms.mean(dim=0)
        log.update({f"/attack/shi_{name}": means[i] for i, name in enumerate(SHI_TERMS)})
        return self.terms.sum(dim=1)


class _Wrapper(VecEnv):
    """An env with an adversary inside; `history` is that adversary's observation history (history:K)."""

    history: ObservationHistory | None = None

    def __init__(self, env: Go2Env):
        self.env = env
        self.num_envs, self.device, self.cfg = env.num_envs, env.device, env.cfg
        self.max_episode_length = env.max_episode_length
        self.step_dt = env.step_dt

    @property
    def unwrapped(self) -> _Wrapper:
        return self

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length_buf.copy_(value)

    def summary(self) -> dict:
        return self.env.summary()

    def _adversary_obs(self) -> torch.Tensor:
        return adversary_observation(self.env, self.privileged, self.history)

    def remember(self, dones: torch.Tensor | None = None) -> None:
        """After a step (dones) or a respawn of every env (None): the adversary's history takes this
        step's frame and starts over where an episode ended."""
        if self.history is not None:
            self.history.push(rnd_state(self.env, self.privileged), None if dones is None else dones > 0)

    def reset(self) -> TensorDict:
        """Respawn every env; the adversary's memory starts over with them."""
        self.env.reset()
        self.remember()
        return self.get_observations()


class AttackEnv(_Wrapper):
    """Stage II: the learner is the adversary; the victim policy is frozen inside the env.

    Reward: lambda_term * 1[terminated] (with `rnd`, rsl-rl-lib adds RND's curiosity term on the
    `rnd_state` group; with `shi`, its auxiliary rewards are added)."""

    def __init__(self, env: Go2Env, attack: Attack, victim, privileged: tuple[str, ...], lambda_term: float,
                 rnd: bool = True, memory: str = "none", shi: ShiReward | None = None):
        super().__init__(env)
        self.attack, self.victim, self.privileged, self.lambda_term = attack, victim, privileged, lambda_term
        self.rnd, self.shi = rnd, shi
        self.num_actions = attack.num_actions
        self.history = adversary_history(env, privileged, memory)  # a GRU learner's state is rsl-rl's

    def get_observations(self) -> TensorDict:
        obs = {"adversary": self._adversary_obs()}
        if self.rnd:
            obs["rnd_state"] = rnd_state(self.env, self.privileged)
        return TensorDict(obs, batch_size=[self.num_envs])

    def summary(self) -> dict:
        rnd_dim = int(rnd_state(self.env, self.privileged).shape[1]) if self.rnd else None
        return {**self.env.summary(), "rnd_state_dim": rnd_dim}

    def step(self, actions: torch.Tensor):
        self.attack.act(actions)
        victim_obs = self.attack.corrupt()
        victim_actions = act(self.victim, TensorDict({"policy": victim_obs}, batch_size=[self.num_envs]))
        self.env.simulate(victim_actions)
        if self.shi is not None:
            self.shi.measure()
        _, _, dones, extras = self.env.finish_step()
        self.remember(dones)
        # A fall earns the adversary its reward; a time-out or a diverged (NaN) world does not.
        finite = self.env.non_finite == 0
        terminated = dones * (1.0 - extras["time_outs"]) * finite.float()
        reward = self.lambda_term * terminated
        extras["log"]["/attack/force_norm"] = self.env.attack_force_b.norm(dim=1).mean()
        if self.shi is not None:
            reward = reward + self.shi.reward(terminated, finite, extras["log"])
        return self.get_observations(), reward, dones, extras


class FinetuneEnv(_Wrapper):
    """Stage III: the learner is the victim, attacked by a frozen adversary. The observations it
    gets are already corrupted by the adversary's noise for the coming step. A recurrent adversary's
    hidden state, and a history:K adversary's history, start over in the envs that end."""

    def __init__(self, env: Go2Env, attack: Attack, adversary, privileged: tuple[str, ...],
                 history: ObservationHistory | None = None):
        super().__init__(env)
        self.attack, self.adversary, self.privileged, self.history = attack, adversary, privileged, history
        self.num_actions = env.num_actions
        self._attack_next()

    def remember(self, dones: torch.Tensor | None = None) -> None:
        super().remember(dones)
        if getattr(self.adversary, "is_recurrent", False):  # a scripted adversary in tests is a plain callable
            reset_hidden(self.adversary, torch.ones(self.num_envs, device=self.device) if dones is None else dones)

    def _attack_next(self) -> None:
        adv_obs = TensorDict({"adversary": self._adversary_obs()}, batch_size=[self.num_envs])
        self.attack.act(act(self.adversary, adv_obs))
        self._obs = TensorDict({"policy": self.attack.corrupt(),
                                "critic": torch.cat([self.env.obs_clean, self.env.privileged], dim=1)},
                               batch_size=[self.num_envs])

    def get_observations(self) -> TensorDict:
        return self._obs

    def reset(self) -> TensorDict:
        super().reset()
        self._attack_next()  # the cached attacked observation was from before the respawn
        return self._obs

    def step(self, actions: torch.Tensor):
        _, rewards, dones, extras = self.env.step(actions)
        self.remember(dones)
        self._attack_next()
        return self._obs, rewards, dones, extras


def fitted_adversary(path, victim: VictimFile, data: dict | None = None) -> tuple[AttackCfg, tuple[str, ...]]:
    """The attack and privileged blocks that adversary `path` (its checkpoint `data`, where loaded already) records
    (older checkpoints: AttackCfg() and every block), checked to fit `victim`'s layout before any env is built: one
    line naming both widths otherwise."""
    data = load_checkpoint(path, "--adversary") if data is None else data
    meta = infos(data)
    known = {f.name for f in fields(AttackCfg)}
    attack = AttackCfg(**{k: v for k, v in meta.get("attack", {}).items() if k in known})
    privileged = tuple(meta.get("privileged", PRIVILEGED_BLOCKS))
    policy_col = actor_columns(victim_env_cfg(victim, EnvCfg()).obs)
    want = adversary_width(privileged, recorded_memory(meta)), action_count(attack, policy_col)
    got = mlp_dims(data["actor_state_dict"])
    if not got or (got[0], got[-1]) != want:
        shown = f"{got[0]} observations to {got[-1]} actions" if got else "nothing (no MLP)"
        spaces = [s for s in ("force", "command", "observation") if getattr(attack, s)]
        raise UserError(f"--adversary {path} maps {shown}, but against --victim-spec {victim.spec.name} "
                        f"({victim.width} inputs{', blind' if victim.blind else ''}) its recorded attack "
                        f"({', '.join(spaces)}; noise on {attack.noise_columns}) and privileged blocks need "
                        f"{want[0]} -> {want[1]}: pass an adversary trained against a victim of this layout")
    return attack, privileged


def under_frozen_adversary(env: Go2Env, attack: Attack | None, path, privileged: tuple[str, ...] | None = None,
                           memory: str | None = None, seed: int = 0) -> FinetuneEnv:
    """`env` attacked by the frozen adversary of checkpoint `path`, which attacks as `attack`, sees the
    `privileged` blocks and remembers as `memory`; each None: as its checkpoint records (the attack seeded
    by `seed`; older checkpoints: AttackCfg() and every block; its weights tell an MLP from a GRU)."""
    meta = infos(load_checkpoint(path, "--adversary"))
    if attack is None:
        attack = Attack(AttackCfg(**meta.get("attack", {})), env, seed=seed)
    if privileged is None:
        privileged = tuple(meta.get("privileged", PRIVILEGED_BLOCKS))
    if memory is None:
        memory = recorded_memory(meta)
    history = adversary_history(env, privileged, memory)
    obs = TensorDict({"adversary": adversary_observation(env, privileged, history)}, batch_size=[env.num_envs])
    adversary = load_frozen_policy(path, obs, "adversary", attack.num_actions, "adversary")
    return FinetuneEnv(env, attack, adversary, privileged, history)
