"""Stage III: the victim resumes training under a frozen adversary, with stochastic termination."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar

from warpadv.attacks.memory import check_memory
from warpadv.attacks.spaces import AttackCfg
from warpadv.errors import UserError
from warpadv.learning.train import load_runner_state
from warpadv.policies.checkpoint import check_networks, check_task, infos, load_checkpoint
from warpadv.policies.frozen import resolve_policy_path
from warpadv.simulation.config import EnvCfg, RewardSet, TerminationCfg

from .attack import AttackTask
from .locomotion import LocomotionTask


def _stochastic_env() -> EnvCfg:
    return EnvCfg(terminations=TerminationCfg(stochastic=True))


@dataclass
class FinetuneTask(AttackTask):
    """Stage III: finetune the locomotion policy under attack (constraints as terminations)."""

    name: ClassVar[str] = "finetune"

    iterations: int = 4000
    """The paper's Stage III length; the p_max ramp spans it."""
    p_max_iterations: int = 0
    """The iterations over which p_max climbs from 0.05 to 0.4 (Sec. III-C: "over training iterations"): 0 for
    --iterations on a fresh run and, on --resume, the resumed run's ramp. A longer one on --resume stretches it:
    p_max falls back to where the longer run would stand, then climbs to 0.4 at its end (the campaign's chunks pass
    the stage's whole length, so pass 2's 1,500 -> 4,000 ramps as a 4,000-iteration run does from 1,500 on)."""
    adversary: str | None = None
    """Adversary checkpoint; defaults to the shipped assets/policies/adversary.pt."""
    env: EnvCfg = field(default_factory=_stochastic_env)
    naive: bool = False
    """Shi et al.'s naive scheme: only 5% of the envs attacked, hard terminations (--shi sets it)."""
    reward_weights: RewardSet | None = None
    """Table II's reward set; by default the one its walker was trained with (--resume's, else --victim's, as the
    checkpoint records it; tuned where it records none), since Stages I and III share Eq. 5's rewards."""

    def __post_init__(self) -> None:
        if self.reward_weights is None:
            self.reward_weights = self._walker_reward_set()
        super().__post_init__()
        if self.shi:  # Shi's baseline: Shi's adversary (layout set above) and Shi's finetune scheme
            self.naive = True
        if self.naive and self.attack.attacked_fraction != AttackCfg.attacked_fraction:
            raise UserError(f"--naive/--shi attack 5% of the envs, but --attack.attacked-fraction "
                            f"{self.attack.attacked_fraction} was given too: drop one of them")

    def _walker_reward_set(self) -> RewardSet:
        if self.resume is None and self.victim_spec != "warpadv":
            return "tuned"  # validate() refuses a victim trained elsewhere, in its own line
        walker, what = (self.resume, "--resume") if self.resume else (resolve_policy_path(self.victim, "victim"),
                                                                      "--victim")
        return infos(load_checkpoint(walker, what)).get("reward_weights") or "tuned"

    stop_reason = LocomotionTask.stop_reason  # no plateau stop: the p_max ramp spans all the iterations

    def validate(self) -> None:
        """Check the files this task reads against what it will build, in about a second and with no simulator:
        --resume, this task's own walker; without it --victim, the walker it starts from, trained under this reward
        set (Stages I and III share Eq. 5's rewards); and --adversary (its --memory and networks)."""
        if self.p_max_iterations < 0:
            raise UserError(f"--p-max-iterations must be >= 0 (0: the run's own ramp), got {self.p_max_iterations}")
        if self.resume:
            self.check_walker(self.resume, "--resume", self.name)
        if self.victim_spec != "warpadv":
            raise UserError(f"--victim-spec {self.victim_spec}: a finetune trains its victim's own networks, so it "
                            "needs a warpadv victim: drop --victim-spec (attack and evaluate other policies instead)")
        if self.resume is None:  # the victim's networks become the learner's
            victim = resolve_policy_path(self.victim, "victim")
            theirs = infos(self.check_walker(victim, "--victim")).get("reward_weights")
            if theirs is not None and theirs != self.reward_weights:
                raise UserError(f"--victim checkpoint {victim} was trained with --reward-weights {theirs}, this "
                                f"finetune uses {self.reward_weights}: pass --reward-weights {theirs} (Stages I and "
                                "III share one reward set)")
        adversary = resolve_policy_path(self.adversary, "adversary")
        data = load_checkpoint(adversary, "--adversary")
        check_memory(infos(data), adversary, "--adversary", self.memory)
        check_networks(data, adversary, "--adversary", (self.adversary_width(), self.attack_actions()))
        check_task(data, adversary, "--adversary", "adversary")

    def make_env(self, device: str, num_envs: int):
        from warpadv.attacks.attack import Attack  # here, not at the top: they load Newton, which validation skips
        from warpadv.attacks.envs import under_frozen_adversary
        from warpadv.simulation.env import Go2Env

        env_cfg, attack_cfg = self.env, self.attack_cfg()
        if self.naive:
            env_cfg = replace(env_cfg, terminations=replace(env_cfg.terminations, stochastic=False))
            attack_cfg = replace(attack_cfg, attacked_fraction=0.05)
        steps = (self.p_max_iterations or self.iterations) * self.ppo.num_steps_per_env
        env_cfg = replace(env_cfg, terminations=replace(env_cfg.terminations, p_max_steps=steps))
        resolve_policy_path(self.victim, "victim")  # a missing victim fails before the slow build
        adversary_path = resolve_policy_path(self.adversary, "adversary")
        base = Go2Env(env_cfg, num_envs, device=device, seed=self.seed)
        attack = Attack(attack_cfg, base, seed=self.seed)
        return under_frozen_adversary(base, attack, adversary_path, self.privileged_blocks(), self.memory)

    def runner_cfg(self, env) -> dict:
        algorithm = "warpadv.learning.ppo:CaTPPO" if env.cfg.terminations.stochastic else "PPO"
        return self.ppo.runner_cfg({"actor": ["policy"], "critic": ["critic"]}, algorithm_class=algorithm)

    def prepare_runner(self, runner) -> None:
        """Start from the victim's Stage I weights, optimizer and iteration. A --resume run is already
        restored, its p_max progress (the env's step counter) and c_max included."""
        if self.resume is None:
            load_runner_state(runner, str(resolve_policy_path(self.victim, "victim")), "--victim")
