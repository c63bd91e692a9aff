"""Go2Env's step loop on plain-MuJoCo physics (issue 21): the robots of sim2sim.py (our MJCF, PD control and
ray-cast height scan) stepped in MuJoCo, with everything else Go2Env's own: its resets, command sampling, dones,
attack hooks and its observation, contact-feature, air-time and termination kernels (Warp on the cpu). An adversary
trained in Newton therefore attacks here through the very code it was trained with (warpadv.attacks).

Go2Env's buffers are views of Newton-shaped arrays (joint_q, joint_qd, body_q, body_qd, the contact sensor's
per-body forces, the PD targets and gains), which this env mirrors from MuJoCo after the physics and writes back
into MuJoCo where a reset drew a new state. What it does not simulate: Table I's start-up randomization (friction,
restitution, payload, PD gains; the nominal robot runs) and velocity pushes, neither of which the evaluation
conditions with randomize=False have.
"""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import mujoco
import numpy as np
import torch
import warp as wp

from ..errors import UserError
from ..kernels import contact, observations, perturbation, terminations
from ..kernels.observations import NUM_OBS
from ..simulation.config import EnvCfg
from ..simulation.env import SENSED_BODIES, Go2Env
from ..simulation.terrain import PARKED_Z, TERRAIN_TYPES, TerrainTiles
from .sim2sim import MujocoGo2, SimTerrain, mujoco_model, newton_from_mujoco, qpos_from_newton, qvel_from_newton


class _NoSolverLoad:
    """Plain MuJoCo has no per-world solver capacity (nconmax, njmax) to log."""

    @staticmethod
    def log() -> dict:
        return {}


class MujocoEnv(Go2Env):
    """`num_envs` Go2s in plain MuJoCo on one terrain (sim2sim's flat ground or unseen heightfield, plus terrain
    `boxes` (K, 10) where given), as an rsl-rl VecEnv with Go2Env's interface; always on the cpu.

    Physics per policy step, as Go2Env's: the PD targets from the actions (kernels/perturbation.py joint_targets),
    then `decimation` MuJoCo steps, each applying the base wrench of kernels/perturbation.py apply_base_wrench (the
    episode's random wrench and the adversary's force, base frame, rotated by the base pose of that substep) as
    xfrc_applied at the base COM. Contact forces are those of the last substep's solve, as Newton's sensor reads
    them, summed per body of SENSED_BODIES."""

    def __init__(self, cfg: EnvCfg, num_envs: int, device: str = "cpu", seed: int = 0, terrain: SimTerrain = "flat",
                 boxes: np.ndarray | None = None):
        if num_envs <= 0:
            raise UserError(f"num_envs must be positive, got {num_envs}: pass --num-envs N with N >= 1")
        wp.init()
        with wp.ScopedDevice("cpu"):  # Warp's default device is cuda:0 wherever a GPU is seen
            # One tile (the MuJoCo terrain), no curriculum, and the kernels launched one by one (replay calls them).
            one_tile = replace(cfg.terrain, num_levels=1, max_init_level=0,
                               proportions=(1.0,) + (0.0,) * (len(TERRAIN_TYPES) - 1))
            self.cfg = replace(cfg, terrain=one_tile, curriculum=False, graph_capture=False)
            self.num_envs, self.device, self.wp_device, self.seed = num_envs, "cpu", wp.get_device("cpu"), seed
            torch.manual_seed(seed)
            self.rng = np.random.default_rng(seed)
            self.step_dt = cfg.sim_dt * cfg.decimation
            self.max_episode_length = int(round(cfg.terminations.episode_s / self.step_dt))
            self.num_actions, self.attack, self.common_step_counter = 12, None, 0
            model = mujoco_model(boxes, terrain=terrain, seed=seed)
            self.robots = [MujocoGo2(self.cfg, model=model) for _ in range(num_envs)]
            self.sensed = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in SENSED_BODIES])
            self.com_b = model.body_ipos[self.robots[0].base].copy()
            self._newton_shaped_arrays(float(self.robots[0].ground_height(np.zeros((1, 2)))[0]))
            self._build_buffers()
            self.solver_load = _NoSolverLoad()
            self.physics_graph, self.post_reset_graph = self._launch_physics, self._launch_post_reset
            self.reset()

    def _newton_shaped_arrays(self, ground_z: float) -> None:
        """The Newton state, control, gains, contact sensor and terrain tile that Go2Env._build_buffers views."""
        n, r = self.num_envs, self.cfg.robot

        def gains(g: float) -> wp.array:  # per dof: the free base's 6, then the 12 joints
            return wp.array(np.tile(np.r_[np.zeros(6), np.full(12, g)], n), dtype=float)

        self.state_0 = SimpleNamespace(joint_q=wp.zeros(n * 19), joint_qd=wp.zeros(n * 18),
                                       body_q=wp.zeros(n, dtype=wp.transform),
                                       body_qd=wp.zeros(n, dtype=wp.spatial_vector))
        self.control = SimpleNamespace(joint_target_q=wp.zeros(n * 19))
        self.model = SimpleNamespace(joint_target_ke=gains(r.kp), joint_target_kd=gains(r.kd))
        self.sensor = SimpleNamespace(total_force=wp.zeros(n * contact.NUM_SENSED, dtype=wp.vec3))
        self.body_f = wp.zeros(n, dtype=wp.spatial_vector)
        self.bodies_per_env = 1  # body_q and body_qd hold the base alone
        parked = np.zeros((1, 1, 10), np.float32)
        parked[..., 2], parked[..., 6], parked[..., 7:] = PARKED_Z, 1.0, 0.01
        # The spawn height reads the tile's centre: the ground height under the spawn point.
        self.tiles = TerrainTiles(parked, np.full((1, 3, 3), ground_z, np.float32), 1.0, 1)

    def _mirror(self) -> None:
        """Newton's view of every robot's MuJoCo state: joint coordinates and the base's pose and twist (its COM's
        velocity and omega, world axes: what kernels/base_state.py reads from body_qd)."""
        q, qd = self.state_0.joint_q.numpy().reshape(-1, 19), self.state_0.joint_qd.numpy().reshape(-1, 18)
        body_q, body_qd = self.state_0.body_q.numpy(), self.state_0.body_qd.numpy()
        for e, sim in enumerate(self.robots):
            q[e], qd[e] = newton_from_mujoco(sim.data.qpos, sim.data.qvel, self.com_b)
            body_q[e], body_qd[e] = q[e, :7], qd[e, :6]

    def _launch_physics(self) -> None:
        a, k, cfg, n = self.wp_arrays, self.kernel_consts, self.cfg, self.num_envs
        wp.launch(perturbation.joint_targets, (n, 12), [a["actions"], k["default_q"], cfg.robot.action_scale, 100.0],
                  [self.control.joint_target_q.reshape((n, 19))])
        targets, wrenches = self.joint_target[:, 7:].numpy(), self.body_f.numpy()
        for _ in range(cfg.decimation):
            self._mirror()  # the wrench turns with the base pose of this substep
            wp.launch(perturbation.apply_base_wrench, n, [self.state_0.body_q, self.bodies_per_env, a["force_b"],
                      a["torque_b"], a["attack_force_b"]], [self.body_f])
            for sim, target, wrench in zip(self.robots, targets, wrenches):
                sim.substep(target, wrench)
        self._mirror()
        forces = self.sensor.total_force.numpy().reshape(n, contact.NUM_SENSED, 3)
        for e, sim in enumerate(self.robots):
            forces[e] = sim.body_forces(self.sensed)
        self._launch_base_state()
        wp.launch(contact.feet_air_time, (n, 4), [self.sensor.total_force.reshape((n, contact.NUM_SENSED)),
                  cfg.contact_threshold, self.step_dt], [a["air_time"], a["last_contact"], a["first_contact_air"]])
        t = cfg.terminations
        wp.launch(terminations.terminations, n, [
            a["base_pos"], a["gravity_b"], a["lin_vel_b"], self.sensor.total_force.reshape((n, contact.NUM_SENSED)),
            t.theta_limit, t.contact_force], [a["terminated_by"], a["violation"], a["non_finite"]])

    def _launch_post_reset(self) -> None:
        """Robots that reset start from the state Go2Env's reset drew; then every robot's observations and
        privileged features, as Go2Env's post-reset graph computes them (the scan ray-cast onto the MuJoCo terrain)."""
        a, k, n = self.wp_arrays, self.kernel_consts, self.num_envs
        q, qd = self.joint_q.double().numpy(), self.joint_qd.double().numpy()
        for e in np.flatnonzero(self.reset_mask[:n].numpy()):
            self.robots[e].load(qpos_from_newton(q[e]), qvel_from_newton(q[e], qd[e], self.com_b))
        self._mirror()
        self._launch_base_state()
        self.scan.copy_(torch.from_numpy(np.stack([sim.height_scan() for sim in self.robots])))
        wp.launch(observations.observations, (n, NUM_OBS), [
            a["lin_vel_b"], a["ang_vel_b"], a["gravity_b"], a["commands"], self.state_0.joint_q.reshape((n, 19)),
            self.state_0.joint_qd.reshape((n, 18)), k["default_q"], a["actions"], a["scan"], k["obs_scale"],
            k["obs_noise"], k["policy_col"], a["rng_seed"]], [a["obs_clean"], a["obs_policy"]])
        wp.launch(contact.privileged_features, n, [self.sensor.total_force.reshape((n, contact.NUM_SENSED)),
                  a["air_time"], a["base_quat"], self.cfg.contact_threshold, 0.01],
                  [a["privileged"]])
