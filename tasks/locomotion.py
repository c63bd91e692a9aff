"""Stage I: Go2 velocity tracking on rough terrain (the victim policy)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar, Literal

from warpadv.kernels.observations import ACTIONS
from warpadv.policies.checkpoint import check_networks, check_task, load_checkpoint
from warpadv.simulation.columns import CRITIC_WIDTH, actor_columns
from warpadv.simulation.config import EnvCfg, RewardSet


@dataclass
class PPOCfg:
    """rsl-rl-lib PPO and network settings (legged_gym's rough-terrain values)."""

    num_steps_per_env: int = 24
    save_interval: int = 50
    actor_hidden: tuple[int, ...] = (512, 256, 128)
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    activation: str = "elu"
    init_noise_std: float = 1.0
    obs_normalization: bool = True
    learning_rate: float = 1e-3
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    entropy_coef: float = 0.01
    value_loss_coef: float = 1.0
    max_grad_norm: float = 1.0
    desired_kl: float = 0.01
    schedule: str = "adaptive"
    normalize_advantage_per_mini_batch: bool = False
    """Normalize advantages within each minibatch (off: once over the whole rollout)."""
    use_clipped_value_loss: bool = True
    """Clip the value loss as the ratio is clipped: the value moves at most clip_param from the rollout's."""
    fast_update: bool = True
    """warpadv.learning.ppo.FastPPO's update: no host sync per minibatch (off: rsl-rl-lib's own update)."""
    cuda_graph: bool = False
    """With fast_update on cuda: each minibatch step replays one captured CUDA graph (off until
    tests/test_ppo_recurrent.py's cuda test has passed on a GPU)."""
    tf32: bool = False
    """With fast_update on cuda: TF32 matmuls, for the whole process."""

    def actor_cfg(self) -> dict:
        return {
            "class_name": "MLPModel",
            "hidden_dims": list(self.actor_hidden),
            "activation": self.activation,
            "obs_normalization": self.obs_normalization,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": self.init_noise_std},
        }

    def runner_cfg(self, obs_groups: dict, algorithm_class: str = "PPO", rnd_cfg: dict | None = None) -> dict:
        """The train_cfg dict that rsl-rl-lib's OnPolicyRunner takes."""
        return {
            "num_steps_per_env": self.num_steps_per_env,
            "save_interval": self.save_interval,
            # rsl-rl's check costs four host syncs a step; the env resets and counts NaN worlds itself.
            "check_for_nan": False,
            "obs_groups": obs_groups,
            "actor": self.actor_cfg(),
            "critic": {"class_name": "MLPModel", "hidden_dims": list(self.critic_hidden),
                       "activation": self.activation, "obs_normalization": self.obs_normalization},
            "algorithm": {
                # FastPPO is rsl-rl's PPO with the fast update; CaTPPO builds on it and takes the same flags.
                "class_name": "warpadv.learning.ppo:FastPPO" if algorithm_class == "PPO" else algorithm_class,
                "fast_update": self.fast_update,
                "cuda_graph": self.cuda_graph,
                "tf32": self.tf32,
                "learning_rate": self.learning_rate,
                "num_learning_epochs": self.num_learning_epochs,
                "num_mini_batches": self.num_mini_batches,
                "clip_param": self.clip_param,
                "gamma": self.gamma,
                "lam": self.lam,
                "entropy_coef": self.entropy_coef,
                "value_loss_coef": self.value_loss_coef,
                "max_grad_norm": self.max_grad_norm,
                "desired_kl": self.desired_kl,
                "schedule": self.schedule,
                "normalize_advantage_per_mini_batch": self.normalize_advantage_per_mini_batch,
                "use_clipped_value_loss": self.use_clipped_value_loss,
                "rnd_cfg": rnd_cfg,
            },
        }


@dataclass
class LocomotionTask:
    """Stage I: train a Go2 velocity-tracking policy on rough terrain."""

    name: ClassVar[str] = "locomotion"

    device: Literal["cpu", "cuda"] | None = None
    """Defaults to cuda when a GPU is visible, else cpu."""
    num_envs: int | None = None
    """Defaults to 4096 on cuda and 16 on cpu."""
    iterations: int = 1500
    seed: int = 1
    log_dir: str | None = None
    """Defaults to logs/<task>/<timestamp>."""
    resume: str | None = None
    """Checkpoint (model_*.pt) to continue training from, optimizer state and iteration included."""
    time_limit_min: float | None = None
    """Stop at the first checkpoint after this many minutes of training (None: run all iterations)."""
    env: EnvCfg = field(default_factory=EnvCfg)
    ppo: PPOCfg = field(default_factory=PPOCfg)
    reward_weights: RewardSet = "tuned"
    """Table II's reward set (warpadv.simulation.config.REWARD_SETS): ours, which walks (benchmarks/FINDINGS.md,
    finding 6), or the paper's. It fills every --env.rewards field left unset; one given explicitly wins.
    Stage III must use its victim's set (Eq. 5)."""

    def __post_init__(self) -> None:
        # Resolved here, so task.json records the weights that train; a copy, since callers may share an EnvCfg.
        self.env = replace(self.env, rewards=self.env.rewards.resolve(self.reward_weights))

    def check_walker(self, path, what: str, trained_by: str | None = None) -> dict:
        """The checkpoint at `path`, or one line unless it holds this task's walker: an actor from the policy
        observation to the joint actions (which it read as its actor group) and a critic of the critic observation,
        at --ppo's hidden sizes, trained by --task `trained_by` where given."""
        data = load_checkpoint(path, what)
        walker = (int((actor_columns(self.env.obs) >= 0).sum()), ACTIONS.stop - ACTIONS.start)
        check_networks(data, path, what, walker, CRITIC_WIDTH, (self.ppo.actor_hidden, self.ppo.critic_hidden))
        check_task(data, path, what, "policy", trained_by)
        return data

    def validate(self) -> None:
        """Check the files this task reads against what it will build, in about a second and with no simulator:
        here --resume, this task's own walker."""
        if self.resume:
            self.check_walker(self.resume, "--resume", self.name)

    def default_num_envs(self, device: str) -> int:
        return 4096 if device.startswith("cuda") else 16

    def make_env(self, device: str, num_envs: int):
        from warpadv.simulation.env import Go2Env  # here, not at the top: it loads Newton, which validation skips

        return Go2Env(self.env, num_envs, device=device, seed=self.seed)

    def runner_cfg(self, env) -> dict:
        return self.ppo.runner_cfg({"actor": ["policy"], "critic": ["critic"]})

    def prepare_runner(self, runner) -> None:
        """Hook between restoring --resume and training (Stage III loads the victim here)."""

    def stop_reason(self, runner) -> str | None:
        """Called between chunks of save_interval iterations: a reason to stop training early, or None."""
        return None
