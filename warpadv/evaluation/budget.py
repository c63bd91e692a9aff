"""The sizes of an evaluation report's runs (`evaluate.py report --budget.*`): plain data, checked up front, so
that a command can take them as flags without loading the simulator."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..errors import UserError


def check_push_ramp(increment: float, largest: float, flags: tuple[str, str] = ("--increment", "--max-speed")) -> None:
    """Min push's ramp (pushes `increment` apart up to `largest`), in one line that names the flags to fix."""
    if increment <= 0 or largest < increment:
        raise UserError(f"the push increment must be positive and at most the largest push, got {flags[0]} "
                        f"{increment} and {flags[1]} {largest}: give a positive {flags[0]} and a {flags[1]} at least "
                        "as large")


def check_random_push(push_range: float, pushes: int, flags: tuple[str, str] = ("--push-range", "--pushes"),
                      fewest: str = "1 or more") -> None:
    """The random push's reading (per axis U(-push_range, push_range), `pushes` of them), likewise; `fewest` says
    what the caller takes for pushes."""
    if push_range <= 0 or pushes < 1:
        raise UserError(f"the random push needs a positive range and at least one push, got {flags[0]} {push_range} "
                        f"and {flags[1]} {pushes}: give a positive {flags[0]} and {flags[1]} {fewest}")


FIG3_STAIRS_LEVEL = 6
"""The stairs' level of the report's first reading (15 cm steps), metrics.stairs' default."""


@dataclass
class Budget:
    """Sizes of the report's runs."""

    num_envs: int = 240
    attack_steps: int = 3000
    episode_s: float = 20.0
    tracking_steps: int = 1000
    push_increment: float = 0.1
    push_interval_s: float = 3.0
    push_max: float = 5.0
    random_push_range: float = 1.0
    """Min push's other reading (IsaacLab's random push, per axis U(-v, v)): its v [m/s], which the paper leaves
    open."""
    random_pushes: int = 20
    """Random pushes per robot, push_interval_s apart; 0 leaves that reading out."""
    stairs_time_s: float = 20.0
    stairs_low_level: int | None = 3
    """A second stairs reading, at this curriculum level (3: 10 cm steps), beside Fig. 3's level 6 (15 cm): level 6
    reads the tail of what these policies climb, and the lower steps part them less and agree between one run's
    checkpoints (FINDINGS 55); None leaves it out."""
    sim2sim_trials: int = 15
    """Plain-MuJoCo trials per terrain; 0 leaves sim-to-sim and attack transfer out (they run on the CPU, so a
    GPU call skips them and the CPU runs them apart)."""
    sim2sim_s: float = 20.0

    def check(self) -> None:
        """One line on the first size that no metric could run with, before any env is built."""
        if self.num_envs < 1 or self.sim2sim_trials < 0:
            raise UserError(f"report budget num_envs={self.num_envs}, sim2sim_trials={self.sim2sim_trials}: give "
                            "--budget.num-envs 1 or more and --budget.sim2sim-trials 0 or more (0 skips sim-to-sim)")
        check_push_ramp(self.push_increment, self.push_max, ("--budget.push-increment", "--budget.push-max"))
        if self.stairs_low_level is not None and not 0 <= self.stairs_low_level < FIG3_STAIRS_LEVEL:
            raise UserError(f"report budget stairs_low_level={self.stairs_low_level}: give --budget.stairs-low-level "
                            f"from 0 to {FIG3_STAIRS_LEVEL - 1} (steps lower than Fig. 3's level {FIG3_STAIRS_LEVEL}), "
                            "or None to leave that reading out")
        if self.random_pushes < 0:
            raise UserError(f"report budget random_pushes={self.random_pushes}: give --budget.random-pushes 0 or more "
                            "(0 skips the random reading)")
        if self.random_pushes:
            check_random_push(self.random_push_range, self.random_pushes,
                              ("--budget.random-push-range", "--budget.random-pushes"), "0 or more (0 skips it)")


TINY = Budget(num_envs=2, attack_steps=10, episode_s=0.1, tracking_steps=10, push_increment=1.0,
              push_interval_s=0.1, push_max=1.0, random_pushes=1, stairs_time_s=0.2, sim2sim_trials=2, sim2sim_s=0.2)


@dataclass(frozen=True)
class AdversarySizes:
    """Sizes of the runs that set adversaries side by side on their victim (`paper.py adversaries`)."""

    num_envs: int = 240
    """Robots attacked at once (the paper's 240)."""
    steps: int = 1000
    """Policy steps of the frozen attack (20 s at 50 Hz)."""
    transfer_trials: int = 15
    """Robots per simulator and terrain in the attack transfer; 0 leaves it out."""
    transfer_s: float = 20.0
    """Each attack-transfer episode's length [s]."""

    def check(self) -> None:
        """One line on the first size no run could take, before any simulator is built."""
        for name, value in asdict(self).items():
            if value < 0 or value == 0 and name != "transfer_trials":
                raise UserError(f"--sizes.{name.replace('_', '-')} {value}: give "
                                + ("0 or more (0 leaves the attack transfer out)" if name == "transfer_trials"
                                   else "a size above 0"))
