"""The Go2 rough-terrain env: Newton/SolverMuJoCo physics glued to the warpadv kernels.

Everything per step stays on the device: one captured graph runs the physics substeps, the
contact sensor and the reward/termination kernels; torch handles resets and the curriculum with
masked (sync-free) ops; a second captured graph writes reset terrain, refreshes kinematics and
assembles the observations. Torch reads every Warp buffer through zero-copy views.
"""

from __future__ import annotations

import gc
import math

import newton
import numpy as np
import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from ..errors import UserError
from ..kernels import base_state, contact, observations, perturbation, rewards, stochastic_termination, terminations
from ..kernels import terrain as terrain_kernels
from ..kernels.observations import NUM_OBS
from . import robot
from .columns import actor_columns, column_scales
from .config import EnvCfg
from .randomization import randomize_startup, uniform
from .solver_load import SolverLoad
from .terrain import TERRAIN_TYPES, build_tiles

SENSED_BODIES = ("base", *(f"{leg}_{part}" for part in ("hip", "thigh", "calf", "foot") for leg in robot.LEGS))
DIVERGED_SPEED = 500.0  # m/s or rad/s: no coordinate of a Go2 moves this fast unless the solve blew up
SCAN_POINTS = np.stack(np.meshgrid(np.linspace(-0.8, 0.8, 17), np.linspace(-0.5, 0.5, 11), indexing="ij"), -1)


def hold_termination_counts(held: torch.Tensor, fired: torch.Tensor, done: torch.Tensor,
                            time_out: torch.Tensor) -> torch.Tensor:
    """IsaacLab's termination counts, [envs ended by the terms, by the terms or a time-out], written into
    `held` on steps where some env resets and kept otherwise, as IsaacLab logs them; fired is (envs, terms)."""
    ended = torch.stack([(fired * done[:, None]).sum(), time_out.sum()]).cumsum(0)
    return held.copy_(torch.where(done.any(), ended, held))


class Go2Env(VecEnv):
    """rsl-rl VecEnv of `num_envs` Go2s, one Newton world each, on rough terrain."""

    def __init__(self, cfg: EnvCfg, num_envs: int, device: str = "cpu", seed: int = 0):
        if num_envs <= 0:
            raise UserError(f"num_envs must be positive, got {num_envs}: pass --num-envs N with N >= 1")
        if cfg.decimation % 2:
            raise UserError(f"decimation must be even (state buffers swap each substep), got {cfg.decimation}")
        gc.collect()  # an env dropped earlier is a reference cycle (model, solver, graphs): free its memory first
        wp.init()
        self.cfg = cfg
        self.num_envs = num_envs
        self.device = device
        self.wp_device = wp.get_device(device)
        self.seed = seed
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.step_dt = cfg.sim_dt * cfg.decimation
        self.max_episode_length = int(round(cfg.terminations.episode_s / self.step_dt))
        self.num_actions = 12
        self.attack = None  # an attacks.attack.Attack registers itself here
        self.common_step_counter = 0
        if self.wp_device.is_cuda:  # torch and Warp on one stream: ordered without host syncs
            torch.cuda.set_stream(wp.stream_to_torch(wp.get_stream(self.wp_device)))
        with wp.ScopedDevice(self.wp_device):
            self._build_sim()
            self._build_buffers()
            randomize_startup(self)
            self._update_curriculum(torch.zeros(num_envs, dtype=torch.bool, device=device))
            for _ in range(2):  # run everything once eagerly: first calls allocate, which capture forbids
                self.reset_mask[:num_envs] = True
                self._reset_envs()
                self._launch_post_reset()
                self._launch_physics()
            self.reset_mask[:num_envs] = True
            self._reset_envs()
            self._capture()
            self.replay(self.post_reset_graph)
        self.reset_mask.zero_()

    @property
    def unwrapped(self) -> Go2Env:
        return self

    # ---------------------------------------------------------------- building
    def _build_sim(self) -> None:
        cfg, n = self.cfg, self.num_envs
        self.tiles = build_tiles(cfg.terrain, seed=self.seed)
        k = self.tiles.boxes.shape[1]
        terrain_shape = newton.ModelBuilder.ShapeConfig(mu=cfg.terrain.friction)
        world = newton.ModelBuilder()
        newton.solvers.SolverMuJoCo.register_custom_attributes(world)
        robot.add_go2(world, cfg.robot)
        self.bodies_per_env = world.body_count
        for i in range(k):
            world.add_shape_box(
                -1, xform=wp.transform((0.0, 0.0, -50.0 - i), wp.quat_identity()), hx=0.01, hy=0.01, hz=0.01,
                cfg=terrain_shape, label=f"terrain_box_{i}",
            )
        builder = newton.ModelBuilder()
        newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
        builder.rigid_gap = robot.RIGID_GAP
        builder.add_ground_plane(cfg=terrain_shape)
        builder.replicate(world, n)
        self.model = builder.finalize(device=self.wp_device)
        labels = self.model.body_label
        local = [next(i for i in range(self.bodies_per_env) if labels[i].endswith("/" + b)) for b in SENSED_BODIES]
        self.foot_body = wp.array(local[-4:], dtype=int)
        sensed = [e * self.bodies_per_env + i for e in range(n) for i in local]
        shape_label = self.model.shape_label
        box_ids = [i for i, s in enumerate(shape_label) if "terrain_box_" in s]
        self.box_shape = wp.array(np.array(box_ids, dtype=np.int32).reshape(n, k), dtype=int)
        self.robot_shape = np.flatnonzero(self.model.shape_body.numpy() >= 0).astype(np.int64)

        sv = cfg.solver
        self.solver = newton.solvers.SolverMuJoCo(
            self.model, use_mujoco_cpu=False, nconmax=sv.nconmax, njmax=sv.njmax, cone=sv.cone,
            iterations=sv.iterations, ls_iterations=sv.ls_iterations, tolerance=sv.tolerance, impratio=sv.impratio,
        )
        self.state_0, self.state_1 = self.model.state(), self.model.state()
        self.control = self.model.control()
        self.contacts = newton.CollisionPipeline(
            self.model, rigid_contact_max=self.solver.get_max_contact_count(), soft_contact_max=0
        ).contacts()
        self.sensor = newton.sensors.SensorContact(self.model, sensing_bodies=sensed, request_contact_attributes=False)
        kinds = {self.solver.ObservableKind.CONTACT_F, self.solver.ObservableKind.OVERFLOW}
        self.observables = self.solver.observables(kinds=kinds, contacts=self.contacts)
        self.solver_load = SolverLoad(self.solver, self.observables, n)

    def _build_buffers(self) -> None:
        n, cfg, dev = self.num_envs, self.cfg, self.device
        t = wp.to_torch
        self.joint_q = t(self.state_0.joint_q).view(n, 19)
        self.joint_qd = t(self.state_0.joint_qd).view(n, 18)
        self.joint_target = t(self.control.joint_target_q).view(n, 19)
        self.kp = t(self.model.joint_target_ke).view(n, 18)
        self.kd = t(self.model.joint_target_kd).view(n, 18)
        self.contact_forces = t(self.sensor.total_force).view(n, contact.NUM_SENSED, 3)

        def buf(*shape, dtype=torch.float32):
            return torch.zeros(shape, dtype=dtype, device=dev)

        self.actions, self.last_actions = buf(n, 12), buf(n, 12)
        self.last_joint_qd = buf(n, 12)
        self.commands = buf(n, 3)
        self.base_pos, self.base_quat = buf(n, 3), buf(n, 4)
        self.lin_vel_b, self.ang_vel_b, self.gravity_b = buf(n, 3), buf(n, 3), buf(n, 3)
        self.scan = buf(n, SCAN_POINTS.shape[0] * SCAN_POINTS.shape[1])
        self.air_time, self.first_contact_air = buf(n, 4), buf(n, 4)
        self.last_contact = buf(n, 4, dtype=torch.int32)
        self.reward_terms, self.reward = buf(n, len(rewards.REWARD_TERMS)), buf(n)
        self.terminated_by = buf(n, len(terminations.TERMINATION_TERMS), dtype=torch.int32)
        self.violation = buf(n, len(terminations.TERMINATION_TERMS))
        self.non_finite = buf(n, dtype=torch.int32)
        self.diverged = buf(n, dtype=torch.int32)  # set by a substep's quarantine, cleared each step
        self.spawn_q = buf(n, 19)  # the episode's spawn pose: the curriculum's start, a diverged world's parking
        self.privileged = buf(n, contact.NUM_PRIVILEGED)
        self.obs_clean = buf(n, NUM_OBS)
        policy_cols = self._policy_columns()
        self.obs_policy = buf(n, int((policy_cols >= 0).sum()))
        self.episode_length_buf = buf(n, dtype=torch.int64)
        self.episode_step = buf(n, dtype=torch.int32)  # int32 twin of episode_length_buf for kernels
        self.command_timer = buf(n)
        self.commands_held = buf(n, dtype=torch.bool)  # set by a command attack: resampled only at resets
        self.force_b, self.torque_b, self.attack_force_b = buf(n, 3), buf(n, 3), buf(n, 3)
        self.reset_mask = buf(n + 1, dtype=torch.bool)  # Newton's world masks end with the global world
        self.rng_seed = torch.tensor([self.seed], dtype=torch.int32, device=dev)
        terrain = cfg.terrain
        types = self.rng.choice(len(TERRAIN_TYPES), size=n, p=np.asarray(terrain.proportions) / sum(terrain.proportions))
        self.terrain_type = torch.as_tensor(types, device=dev)
        self.terrain_level = torch.randint(0, terrain.max_init_level + 1, (n,), device=dev)
        self.env_tile = buf(n, dtype=torch.int32)
        centre = self.tiles.heights.shape[1] // 2
        self.tile_spawn_z = torch.as_tensor(self.tiles.heights[:, centre, centre], device=dev)
        self.default_q = torch.tensor(cfg.robot.default_joint_pos, device=dev)
        self.episode_termination_metric = buf(1)
        # ~100-step moving averages (as ratios of decayed sums, so unbiased from the first step)
        self._tracking_sum, self._tracking_weight = buf(2), buf(1)
        num_terms = len(terminations.TERMINATION_TERMS)
        self.c_max = torch.tensor([0.5, 50.0], device=dev)[:num_terms]  # prior scale until the EMA takes over
        self.p_max = buf(num_terms)
        self.termination_prob = buf(n)
        self.nan_resets = buf(1)
        self._decayed_counts, self._held_counts = buf(2), buf(2)  # _log_terminations' running state
        self._decayed_count_per_step = buf(2)  # count_per_step's ~100-step moving average, for summary.json
        self.metric_sum, self.metric_steps = buf(1), buf(1)  # count_per_step's sum over steps, read and zeroed a chunk

        self.wp_arrays = {name: wp.from_torch(getattr(self, name), dtype=dt) for name, dt in [
            ("actions", wp.float32), ("last_actions", wp.float32), ("last_joint_qd", wp.float32), ("scan", wp.float32),
            ("air_time", wp.float32), ("first_contact_air", wp.float32), ("last_contact", wp.int32), ("reward_terms", wp.float32),
            ("reward", wp.float32), ("terminated_by", wp.int32), ("violation", wp.float32), ("non_finite", wp.int32),
            ("diverged", wp.int32), ("spawn_q", wp.float32),
            ("privileged", wp.float32), ("obs_clean", wp.float32), ("obs_policy", wp.float32), ("rng_seed", wp.int32),
            ("env_tile", wp.int32), ("episode_step", wp.int32),
            ("commands", wp.vec3), ("base_pos", wp.vec3), ("base_quat", wp.quat), ("lin_vel_b", wp.vec3),
            ("ang_vel_b", wp.vec3), ("gravity_b", wp.vec3), ("force_b", wp.vec3), ("torque_b", wp.vec3),
            ("attack_force_b", wp.vec3), ("reset_mask", wp.bool), ("c_max", wp.float32), ("p_max", wp.float32),
            ("termination_prob", wp.float32),
        ]}
        self.wp_arrays["art_mask"] = wp.from_torch(self.reset_mask[:n], dtype=wp.bool)
        scale, noise = column_scales(cfg.obs)
        r = self.reward_cfg = cfg.rewards.resolve()  # a cfg built outside a task: None fields from the default set
        self.kernel_consts = dict(
            obs_scale=wp.array(scale), obs_noise=wp.array(noise), policy_col=wp.array(policy_cols, dtype=int),
            default_q=wp.array(cfg.robot.default_joint_pos, dtype=float), torque_limit=wp.array(robot.TORQUE_LIMITS),
            weights=wp.array([getattr(r, name) for name in rewards.REWARD_TERMS], dtype=float),
            scan_points=wp.array(SCAN_POINTS.reshape(-1, 2), dtype=wp.vec2),
            heights=wp.array(self.tiles.heights, dtype=float),
            tile_pose=wp.array(self.tiles.boxes[:, :, :7], dtype=wp.transform),
            tile_half=wp.array(self.tiles.boxes[:, :, 7:], dtype=wp.vec3),
        )

    def _policy_columns(self) -> np.ndarray:
        return actor_columns(self.cfg.obs)  # --env.obs.blind hides some terms, a victim spec those it does not read

    # ---------------------------------------------------------------- graphs
    def _capture(self) -> None:
        """Capture the two per-step graphs (cuda and cpu alike: Warp 1.19 captures on the cpu too)."""
        if not self.cfg.graph_capture:
            self.physics_graph, self.post_reset_graph = self._launch_physics, self._launch_post_reset
            return
        with wp.ScopedCapture(device=self.wp_device) as cap:
            self._launch_physics()
        self.physics_graph = cap.graph
        with wp.ScopedCapture(device=self.wp_device) as cap:
            self._launch_post_reset()
        self.post_reset_graph = cap.graph

    def replay(self, graph) -> None:
        if self.cfg.graph_capture:
            wp.capture_launch(graph)
        else:
            with wp.ScopedDevice(self.wp_device):
                graph()

    def _launch_physics(self) -> None:
        a, k, cfg = self.wp_arrays, self.kernel_consts, self.cfg
        n = self.num_envs
        wp.launch(perturbation.joint_targets, (n, 12), [a["actions"], k["default_q"], cfg.robot.action_scale, 100.0],
                  [self.control.joint_target_q.reshape((n, 19))])
        for s in range(cfg.decimation):
            self.step_physics_substep(last=s == cfg.decimation - 1)
        self.sensor.update(self.state_0, self.contacts, observables=self.observables)
        self._launch_base_state()
        wp.launch(contact.feet_air_time, (n, 4), [self.sensor.total_force.reshape((n, contact.NUM_SENSED)),
                  cfg.contact_threshold, self.step_dt], [a["air_time"], a["last_contact"], a["first_contact_air"]])
        r = self.reward_cfg
        wp.launch(rewards.rewards, n, [
            a["base_pos"], a["lin_vel_b"], a["ang_vel_b"], a["gravity_b"], a["commands"],
            self.state_0.joint_q.reshape((n, 19)), self.state_0.joint_qd.reshape((n, 18)), a["last_joint_qd"],
            self.control.joint_target_q.reshape((n, 19)), self.model.joint_target_ke.reshape((n, 18)),
            self.model.joint_target_kd.reshape((n, 18)), k["torque_limit"], a["actions"], a["last_actions"],
            self.sensor.total_force.reshape((n, contact.NUM_SENSED)), a["first_contact_air"], a["last_contact"],
            self.state_0.body_qd, self.bodies_per_env, self.foot_body, a["env_tile"], k["heights"], self.tiles.res,
            k["weights"], r.tracking_sigma, r.base_height_target, r.air_time_target, int(r.base_flat_form == "level"),
            int(r.air_time_moving_only), r.stumble_ratio, self.step_dt, int(r.only_positive)], [a["reward_terms"], a["reward"]])
        t = cfg.terminations
        wp.launch(terminations.terminations, n, [
            a["base_pos"], a["gravity_b"], a["lin_vel_b"], self.sensor.total_force.reshape((n, contact.NUM_SENSED)),
            t.theta_limit, t.contact_force], [a["terminated_by"], a["violation"], a["non_finite"]])

    def step_physics_substep(self, last: bool) -> None:
        a, n = self.wp_arrays, self.num_envs
        wp.launch(terminations.quarantine_diverged, n, [a["spawn_q"], DIVERGED_SPEED], [
            self.state_0.joint_q.reshape((n, 19)), self.state_0.joint_qd.reshape((n, 18)),
            self.solver.mjw_data.qacc_warmstart, a["diverged"]])
        wp.launch(perturbation.apply_base_wrench, n, [self.state_0.body_q, self.bodies_per_env, a["force_b"],
                  a["torque_b"], a["attack_force_b"]], [self.state_0.body_f])
        self.solver.step(self.state_0, self.state_1, self.control, self.contacts if last else None,
                         self.cfg.sim_dt, observables=self.observables if last else None)
        self.state_0, self.state_1 = self.state_1, self.state_0

    def _launch_base_state(self) -> None:
        a = self.wp_arrays
        wp.launch(base_state.base_state, self.num_envs, [self.state_0.body_q, self.state_0.body_qd,
                  self.bodies_per_env], [a["base_pos"], a["base_quat"], a["lin_vel_b"], a["ang_vel_b"], a["gravity_b"]])

    def _launch_post_reset(self) -> None:
        a, k, n, o = self.wp_arrays, self.kernel_consts, self.num_envs, self.cfg.obs
        kb = self.tiles.boxes.shape[1]
        wp.launch(terrain_kernels.write_tiles, (n, kb), [a["env_tile"], a["reset_mask"], k["tile_pose"],
                  k["tile_half"], self.box_shape], [self.model.shape_transform, self.model.shape_scale])
        self.solver.notify_model_changed(newton.ModelFlags.SHAPE_PROPERTIES)
        dr = self.cfg.randomization
        wp.launch(perturbation.push_base, n, [a["episode_step"], max(int(round(dr.push_interval_s / self.step_dt)), 1),
                  dr.push_speed, a["rng_seed"]], [self.state_0.joint_qd.reshape((n, 18))])
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0, mask=a["art_mask"])
        self.solver.reset(self.state_0, world_mask=a["reset_mask"], flags=0)
        self._launch_base_state()
        wp.launch(terrain_kernels.height_scan, (n, self.scan.shape[1]), [
            a["base_pos"], a["base_quat"], a["env_tile"], k["heights"], self.tiles.res, k["scan_points"],
            o.height_offset, o.height_clip, o.height_scale], [a["scan"]])
        wp.launch(observations.observations, (n, NUM_OBS), [
            a["lin_vel_b"], a["ang_vel_b"], a["gravity_b"], a["commands"], self.state_0.joint_q.reshape((n, 19)),
            self.state_0.joint_qd.reshape((n, 18)), k["default_q"], a["actions"], a["scan"], k["obs_scale"],
            k["obs_noise"], k["policy_col"], a["rng_seed"]], [a["obs_clean"], a["obs_policy"]])
        wp.launch(contact.privileged_features, n, [self.sensor.total_force.reshape((n, contact.NUM_SENSED)),
                  a["air_time"], a["base_quat"], self.cfg.contact_threshold, 0.01], [a["privileged"]])

    def summary(self) -> dict:
        """Final metrics for summary.json (host syncs: call once, after training)."""
        tracking = (self._tracking_sum / self._tracking_weight.clamp(min=1e-6)).tolist()
        return {
            "tracking_error_lin_vel": tracking[0],
            "tracking_error_ang_vel": tracking[1],
            "mean_terrain_level": float(self.terrain_level.float().mean()),
            # Fig. 3's stairs follow their own type's frontier, which the mean hides
            "terrain_level_by_type": {
                name: float(self.terrain_level[of_type].float().mean())
                for i, name in enumerate(TERRAIN_TYPES) if (of_type := self.terrain_type == i).any()},
            "episode_termination_metric": float(self.episode_termination_metric),
            # Table IV's form; it grows with the env count, so the count it was taken at rides beside it
            "count_per_step": float(self._decayed_count_per_step[0] / self._decayed_count_per_step[1].clamp(min=1e-6)),
            "count_per_step_num_envs": self.num_envs,
            "nan_resets": int(self.nan_resets),
            "termination_mode": "stochastic" if self.cfg.terminations.stochastic else "hard",
            **({"p_max_start": self.cfg.terminations.p_max[0], "p_max_end": float(self.p_max.max())}
               if self.cfg.terminations.stochastic else {}),
        }

    # ---------------------------------------------------------------- stepping
    def reset(self, envs: torch.Tensor | None = None) -> TensorDict:
        """Respawn `envs` (a bool mask; all by default) on the tiles of their current terrain type and
        level, with fresh commands, and return the observations."""
        mask = torch.ones(self.num_envs, dtype=torch.bool, device=self.device) if envs is None else envs
        self._respawn(mask, promote=False, elapsed=0.0)
        self.replay(self.post_reset_graph)
        self.reset_mask.zero_()
        return self.get_observations()

    def get_observations(self) -> TensorDict:
        return TensorDict(
            {"policy": self.obs_policy.clone(), "critic": torch.cat([self.obs_clean, self.privileged], dim=1)},
            batch_size=[self.num_envs],
        )

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        self.simulate(actions)
        return self.finish_step()

    def simulate(self, actions: torch.Tensor) -> None:
        """First half of a step: the physics substeps, contact sensing, rewards and terminations."""
        self.actions.copy_(actions)
        self.rng_seed += 1
        self.replay(self.physics_graph)

    def finish_step(self) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Second half: dones, resets, curriculum and commands, then the next observations."""
        self.episode_length_buf += 1
        extras = self._post_physics()
        self.replay(self.post_reset_graph)
        self.reset_mask.zero_()
        return self.get_observations(), self.reward.clone(), self.dones, extras

    def _post_physics(self) -> dict:
        """Dones, logs, resets, commands and pushes: torch ops on the device with no host sync."""
        self.common_step_counter += 1
        # A diverged world may show NaN in its contact forces or joints before its base: catch all three.
        finite = torch.isfinite(self.contact_forces).all(dim=(1, 2)) & torch.isfinite(self.joint_qd).all(dim=1)
        self.non_finite.masked_fill_(~finite | (self.diverged > 0), 1)
        self.diverged.zero_()
        bad = self.non_finite > 0  # a NaN world is reset, not learned from: clear what it left behind
        t = self.cfg.terminations
        time_out = self.episode_length_buf >= self.max_episode_length
        if t.stochastic:
            fallen = self.gravity_b[:, 2] > -math.cos(t.fallen_tilt)
            terminated = fallen | bad
            self._update_termination_probability(bad)
        else:
            terminated = self.terminated_by.any(dim=1) | bad
        done = terminated | time_out
        time_out = time_out & ~terminated  # a fall on the last step is a fall: PPO must not bootstrap it
        self.dones = done.float()
        self.reward.masked_fill_(bad, 0.0)
        self.contact_forces.masked_fill_(bad[:, None, None], 0.0)
        err = torch.stack([torch.linalg.norm(self.commands[:, :2] - self.lin_vel_b[:, :2], dim=1),
                           (self.commands[:, 2] - self.ang_vel_b[:, 2]).abs()], dim=1)
        err = torch.nan_to_num(err, nan=0.0).mean(dim=0)
        self._tracking_sum.mul_(0.99).add_(err)
        self._tracking_weight.mul_(0.99).add_(1.0)
        self.last_joint_qd.copy_(self.joint_qd[:, 6:])
        self.last_actions.copy_(self.actions)
        self._respawn(done, promote=True, elapsed=self.step_dt)
        # The logger keeps these per step until the iteration ends, so each must be (a view of) a fresh tensor.
        term_means = self.reward_terms.mean(dim=0)
        log = {"/reward/" + name: term_means[i] for i, name in enumerate(rewards.REWARD_TERMS)}
        log.update(self._log_terminations(time_out, done, bad))
        log["/curriculum/terrain_level"] = self.terrain_level.float()
        log["/tracking/lin_vel_error"] = err[0]
        log["/tracking/ang_vel_error"] = err[1]
        log.update(self.solver_load.log())
        extras = {"time_outs": time_out.float(), "log": log}
        if t.stochastic:
            extras["termination_prob"] = self.termination_prob.clone()
            log["/cat/p_max"] = self.p_max.max().clone()
            log["/cat/termination_prob"] = self.termination_prob.mean()
        return extras

    def _respawn(self, envs: torch.Tensor, promote: bool, elapsed: float) -> None:
        """Reset `envs` (moving their terrain levels first when `promote`), advance the command timers
        by `elapsed`, and let an attack clear and inject; the post-reset graph then does the rest."""
        self.reset_mask[: self.num_envs] = envs
        self._update_curriculum(envs if promote else torch.zeros_like(envs))
        self._reset_envs()
        self._resample_commands(elapsed)
        self.episode_step.copy_(self.episode_length_buf)  # what the push and injection kernels count
        if self.attack is not None:
            self.attack.after_reset(envs)

    def _update_termination_probability(self, bad: torch.Tensor) -> None:
        """CaT: delta = max_i p_max_i clip(c_i / c_max_i, 0, 1); the reward is scaled by (1 - delta),
        the survival probability of this step. c_max tracks the batch maximum of each violation."""
        t = self.cfg.terminations
        violation = torch.nan_to_num(self.violation).masked_fill(bad[:, None], 0.0)  # a diverged world's huge
        self.c_max.mul_(t.c_max_decay).add_((1.0 - t.c_max_decay) * violation.amax(dim=0))  # force is no scale
        progress = min(self.common_step_counter / t.p_max_steps, 1.0) if t.p_max_steps > 0 else 1.0
        self.p_max.fill_(t.p_max[0] + (t.p_max[1] - t.p_max[0]) * progress)
        a = self.wp_arrays
        wp.launch(stochastic_termination.termination_probability, self.num_envs,
                  [a["violation"], a["c_max"], a["p_max"]], [a["termination_prob"]], device=self.wp_device)
        self.reward.mul_(1.0 - self.termination_prob)

    def _log_terminations(self, time_out: torch.Tensor, done: torch.Tensor, bad: torch.Tensor) -> dict:
        """Per-step term rates, NaN resets, the termination metric in both forms (see evaluation.metrics.attack_success)
        and its running sum over steps for the plateau stop (tasks/attack.py)."""
        fired = self.terminated_by * ~bad[:, None]
        log = {"/termination/" + n: r for n, r in zip(terminations.TERMINATION_TERMS, fired.float().mean(dim=0))}
        log["/termination/time_out"] = time_out.float().mean()
        log["/env/nan_resets"] = bad.float().sum()
        self.nan_resets += log["/env/nan_resets"]
        d = self._decayed_counts.mul_(0.99).add_(torch.stack([fired.sum(), done.sum()]))  # terminations, episodes
        # Held while the window has under one episode (a resumed chunk's synchronised first episodes, where
        # stochastic terms fire without ending any): a ratio to a vanishing count is no metric.
        metric = torch.where(d[1] >= 1.0, d[0] / d[1].clamp(min=1.0), self.episode_termination_metric)
        log["/termination/episode_metric"] = self.episode_termination_metric.copy_(metric).clone()
        held = hold_termination_counts(self._held_counts, fired, done, time_out)
        log["/termination/count_per_step"], log["/termination/count_per_step_with_time_out"] = held.clone()
        self.metric_sum += held[0]  # Stage II's plateau stop averages Table IV's metric over every step
        self._decayed_count_per_step.mul_(0.99).add_(torch.stack([held[0], torch.ones_like(held[0])]))
        self.metric_steps += 1
        return log

    def _update_curriculum(self, done: torch.Tensor) -> None:
        t = self.cfg.terrain
        if self.cfg.curriculum:
            dist = torch.linalg.norm(self.joint_q[:, :2] - self.spawn_q[:, :2], dim=1)
            asked = torch.linalg.norm(self.commands[:, :2], dim=1) * self.cfg.terminations.episode_s
            up = dist > t.tile_half
            down = (dist < 0.5 * asked) & ~up
            level = self.terrain_level + up.long() - down.long()
            # Robots that solve the hardest level restart at a random one (legged_gym).
            level = torch.where(level >= t.num_levels, torch.randint_like(level, t.num_levels), level.clamp(min=0))
            self.terrain_level = torch.where(done, level, self.terrain_level)
        self.env_tile.copy_(self.terrain_type * t.num_levels + self.terrain_level)

    def _reset_envs(self) -> None:
        """Re-initialise the envs in reset_mask: pose, joint offsets, commands, episode wrench."""
        n, dev, dr = self.num_envs, self.device, self.cfg.randomization
        m = self.reset_mask[:n]
        mc = m[:, None]
        yaw = uniform(n, (-math.pi, math.pi), dev)
        q = torch.zeros(n, 19, device=dev)
        q[:, 2] = self.tile_spawn_z[self.env_tile.long()] + robot.SPAWN_HEIGHT
        q[:, 5], q[:, 6] = torch.sin(yaw / 2), torch.cos(yaw / 2)
        q[:, 7:] = self.default_q + uniform((n, 12), (-dr.joint_pos_offset, dr.joint_pos_offset), dev)
        qd = torch.zeros(n, 18, device=dev)
        qd[:, 6:] = uniform((n, 12), (-dr.joint_vel_offset, dr.joint_vel_offset), dev)
        self.joint_q.copy_(torch.where(mc, q, self.joint_q))
        self.joint_qd.copy_(torch.where(mc, qd, self.joint_qd))
        self.joint_target[:, 7:] = torch.where(mc, self.default_q.expand(n, 12), self.joint_target[:, 7:])
        self.spawn_q.copy_(torch.where(mc, q, self.spawn_q))
        for buf in (self.actions, self.last_actions, self.air_time, self.last_joint_qd):
            buf.copy_(torch.where(mc, torch.zeros_like(buf), buf))
        self.last_contact.copy_(torch.where(mc, torch.zeros_like(self.last_contact), self.last_contact))
        self.force_b.copy_(torch.where(mc, uniform((n, 3), (-dr.force, dr.force), dev), self.force_b))
        self.torque_b.copy_(torch.where(mc, uniform((n, 3), (-dr.torque, dr.torque), dev), self.torque_b))
        self.episode_length_buf.masked_fill_(m, 0)
        self.command_timer.masked_fill_(m, 0.0)

    def _resample_commands(self, elapsed: float) -> None:
        c, n, dev = self.cfg.commands, self.num_envs, self.device
        self.command_timer -= elapsed
        due = ((self.command_timer <= 0.0) & ~(self.commands_held & ~self.reset_mask[:n]))[:, None]
        new = torch.stack([uniform(n, c.lin_vel_x, dev), uniform(n, c.lin_vel_y, dev),
                           uniform(n, c.yaw_rate, dev)], dim=1)
        self.commands.copy_(torch.where(due, new, self.commands))
        self.command_timer.copy_(torch.where(due[:, 0], uniform(n, c.resample_s, dev), self.command_timer))
