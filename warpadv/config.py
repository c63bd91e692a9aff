"""Typed configuration of the Go2 env. Tasks in warpadv.tasks compose and override these."""

from __future__ import annotations

from dataclasses import dataclass, field

from .terrain import TerrainCfg


@dataclass
class CommandCfg:
    lin_vel_x: tuple[float, float] = (-1.0, 1.0)
    lin_vel_y: tuple[float, float] = (-1.0, 1.0)
    yaw_rate: tuple[float, float] = (-1.0, 1.0)
    resample_s: tuple[float, float] = (1.0, 10.0)
    """Each env draws its next resampling time from U(resample_s)."""


@dataclass
class ObsCfg:
    """legged_gym scales; noise is per unit of the unscaled quantity (it is multiplied by the scale)."""

    lin_vel_scale: float = 2.0
    ang_vel_scale: float = 0.25
    command_scale: tuple[float, float, float] = (2.0, 2.0, 0.25)
    joint_vel_scale: float = 0.05
    height_scale: float = 5.0
    height_offset: float = 0.5
    height_clip: float = 1.0
    noise_lin_vel: float = 0.1
    noise_ang_vel: float = 0.2
    noise_gravity: float = 0.05
    noise_joint_pos: float = 0.01
    noise_joint_vel: float = 1.5
    noise_height: float = 0.1
    blind: bool = False
    """Asymmetric actor-critic: the actor sees neither the base linear velocity nor the height scan."""


@dataclass
class RewardCfg:
    """Weights of the 14 terms (kernels/rewards.py REWARD_TERMS); each term is also scaled by the policy dt.

    Tracking and air time follow IsaacLab's Go2 rough task: with legged_gym's 1.0 / 0.5 / 1.0 a
    standing Go2 out-earned a trot (benchmarks/FINDINGS.md, finding 6)."""

    tracking_lin_vel: float = 1.5
    tracking_ang_vel: float = 0.75
    alive: float = 0.25
    base_flat: float = -1.0
    feet_air_time: float = 0.01
    lin_vel_z: float = -2.0
    ang_vel_xy: float = -0.05
    joint_acc: float = -2.5e-7
    joint_vel: float = -1e-4
    torques: float = -2e-4
    base_height: float = -2.0
    action_rate: float = -0.01
    feet_stumble: float = -0.1
    feet_slide: float = -0.1
    tracking_sigma: float = 0.25
    base_height_target: float = 0.32
    air_time_target: float = 0.5
    only_positive: bool = True


@dataclass
class RandomizationCfg:
    """The 10 terms of the paper's Table I."""

    friction: tuple[float, float] = (0.3, 1.2)
    """Multiplies the nominal friction of every robot geom, per env, at start-up."""
    restitution: tuple[float, float] = (0.0, 0.2)
    """Mapped to the contact damping ratio of every robot geom (MuJoCo has no restitution coefficient)."""
    payload: tuple[float, float] = (-3.0, 3.0)
    """kg added to the base, per env, at start-up."""
    force: float = 10.0
    """Constant base-frame force, U(-force, force) per axis, drawn at each reset [N]."""
    torque: float = 0.0
    """Constant base-frame torque, U(-torque, torque) per axis, drawn at each reset [N m]. The paper's
    10 spins the Kp-40 robot about yaw and kept it from learning (benchmarks/FINDINGS.md, finding 6)."""
    joint_pos_offset: float = 0.2
    """Reset joint positions are the default pose plus U(-offset, offset) [rad]."""
    joint_vel_offset: float = 2.0
    """Reset joint velocities are U(-offset, offset) [rad/s]."""
    kp: tuple[float, float] = (0.8, 1.3)
    kd: tuple[float, float] = (0.8, 1.3)
    push_speed: float = 0.65
    """A push adds U(-push_speed, push_speed) to the base's x and y velocity [m/s]."""
    push_interval_s: float = 15.0


@dataclass
class TerminationCfg:
    theta_limit: float = 1.0
    """Eq. 3: terminate when the base tilts more than this from upright [rad]."""
    contact_force: float = 1.0
    """Eq. 4: terminate when a hip or the base/head carries more contact force than this [N]."""
    episode_s: float = 20.0
    stochastic: bool = False
    """Constraints as terminations (CaT): violations of Eq. 3/4 give a termination probability
    delta that discounts the return, instead of ending the episode."""
    fallen_tilt: float = 2.0
    """With stochastic terminations, a base tilted past this [rad] has fallen and is reset."""
    p_max: tuple[float, float] = (0.05, 0.4)
    """Curriculum of the largest termination probability, from start to end of training."""
    p_max_steps: int = 0
    """Policy steps over which p_max moves from start to end (tasks set it from their iterations)."""
    c_max_decay: float = 0.95


@dataclass
class EnvCfg:
    sim_dt: float = 0.005
    decimation: int = 4
    terrain: TerrainCfg = field(default_factory=TerrainCfg)
    curriculum: bool = True
    commands: CommandCfg = field(default_factory=CommandCfg)
    obs: ObsCfg = field(default_factory=ObsCfg)
    rewards: RewardCfg = field(default_factory=RewardCfg)
    randomization: RandomizationCfg = field(default_factory=RandomizationCfg)
    terminations: TerminationCfg = field(default_factory=TerminationCfg)
    contact_threshold: float = 1.0
    """A foot, thigh or calf touches the ground when its contact force exceeds this [N]."""
    nconmax: int = 48
    """Contact slots per world (mujoco_warp); overflow is detected and logged."""
    njmax: int = 256
    """Constraint rows per world (mujoco_warp)."""
    graph_capture: bool = True
    """Replay each step's kernels as captured graphs (off: launch them one by one, for debugging)."""
