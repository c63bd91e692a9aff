"""Stage III: the victim resumes training under a frozen adversary, with stochastic termination."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar

from warpadv.config import EnvCfg, TerminationCfg

from .attack import AttackTask


def _stochastic_env() -> EnvCfg:
    return EnvCfg(terminations=TerminationCfg(stochastic=True))


@dataclass
class FinetuneTask(AttackTask):
    """Stage III: finetune the locomotion policy under attack (constraints as terminations)."""

    name: ClassVar[str] = "finetune"

    iterations: int = 1000
    adversary: str | None = None
    """Adversary checkpoint; defaults to the shipped assets/policies/adversary.pt."""
    env: EnvCfg = field(default_factory=_stochastic_env)
    naive: bool = False
    """Shi et al.'s naive scheme: only 5% of the envs attacked, hard terminations."""

    def make_env(self, device: str, num_envs: int):
        from tensordict import TensorDict

        from warpadv.adversarial import Attack, FinetuneEnv, adversary_observation
        from warpadv.env import Go2Env
        from warpadv.policy import load_frozen_policy, resolve_policy_path

        env_cfg, attack_cfg = self.env, self.attack_cfg()
        if self.naive:
            env_cfg = replace(env_cfg, terminations=replace(env_cfg.terminations, stochastic=False))
            attack_cfg = replace(attack_cfg, attacked_fraction=0.05)
        steps = self.iterations * self.ppo.num_steps_per_env
        env_cfg = replace(env_cfg, terminations=replace(env_cfg.terminations, p_max_steps=steps))
        resolve_policy_path(self.victim, "victim")  # a missing victim fails before the slow build
        adversary_path = resolve_policy_path(self.adversary, "adversary")
        base = Go2Env(env_cfg, num_envs, device=device, seed=self.seed)
        attack = Attack(attack_cfg, base, seed=self.seed)
        adv_obs = TensorDict({"adversary": adversary_observation(base, self.privileged_blocks())},
                             batch_size=[num_envs])
        adversary = load_frozen_policy(adversary_path, adv_obs, "adversary", attack.num_actions, "adversary")
        return FinetuneEnv(base, attack, adversary, self.privileged_blocks())

    def runner_cfg(self, env) -> dict:
        algorithm = "warpadv.ppo:CaTPPO" if env.cfg.terminations.stochastic else "PPO"
        return self.ppo.runner_cfg({"actor": ["policy"], "critic": ["critic"]}, algorithm_class=algorithm)

    def prepare_runner(self, runner) -> None:
        """Start from the victim's Stage I weights, optimizer and iteration. A --resume run (already
        restored) instead picks the p_max curriculum up at the finetune iterations it has done."""
        from warpadv.policy import resolve_policy_path
        from warpadv.train import load_checkpoint, load_runner_state

        victim = str(resolve_policy_path(self.victim, "victim"))
        if self.resume is None:
            load_runner_state(runner, victim, "--victim")
        else:
            # rsl-rl reruns the checkpoint's index: a finetune from a victim at iteration V runs V, V+1, ...
            done = runner.current_learning_iteration - load_checkpoint(victim, "--victim").get("iter", 0) + 1
            runner.env.env.common_step_counter = max(done, 0) * self.ppo.num_steps_per_env
