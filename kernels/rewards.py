"""The 14 locomotion reward terms (the paper's Table II), fused in one kernel."""

import warp as wp

from .contact import FEET
from .terrain import terrain_height

REWARD_TERMS = (
    "tracking_lin_vel",
    "tracking_ang_vel",
    "alive",
    "base_flat",
    "feet_air_time",
    "lin_vel_z",
    "ang_vel_xy",
    "joint_acc",
    "joint_vel",
    "torques",
    "base_height",
    "action_rate",
    "feet_stumble",
    "feet_slide",
)


@wp.func
def pd_demand(kp: wp.array2d(dtype=float), kd: wp.array2d(dtype=float), joint_target: wp.array2d(dtype=float),
              joint_q: wp.array2d(dtype=float), joint_qd: wp.array2d(dtype=float), e: int, j: int) -> float:
    """Joint j's PD torque demand in env e, before the actuator clips it (kp, kd and joint_qd per dof, the
    base free joint's 6 first; joint_target and joint_q per coordinate, its 7 first)."""
    return kp[e, 6 + j] * (joint_target[e, 7 + j] - joint_q[e, 7 + j]) - kd[e, 6 + j] * joint_qd[e, 6 + j]


@wp.kernel
def rewards(
    base_pos: wp.array(dtype=wp.vec3),
    lin_vel_b: wp.array(dtype=wp.vec3),
    ang_vel_b: wp.array(dtype=wp.vec3),
    gravity_b: wp.array(dtype=wp.vec3),
    commands: wp.array(dtype=wp.vec3),
    joint_q: wp.array2d(dtype=float),
    joint_qd: wp.array2d(dtype=float),
    last_joint_qd: wp.array2d(dtype=float),
    joint_target: wp.array2d(dtype=float),
    kp: wp.array2d(dtype=float),
    kd: wp.array2d(dtype=float),
    torque_limit: wp.array(dtype=float),
    actions: wp.array2d(dtype=float),
    last_actions: wp.array2d(dtype=float),
    forces: wp.array2d(dtype=wp.vec3),
    first_contact_air: wp.array2d(dtype=float),
    last_contact: wp.array2d(dtype=int),
    body_qd: wp.array(dtype=wp.spatial_vector),
    bodies_per_env: int,
    foot_body: wp.array(dtype=int),
    env_tile: wp.array(dtype=int),
    heights: wp.array3d(dtype=float),
    res: float,
    weights: wp.array(dtype=float),
    tracking_sigma: float,
    base_height_target: float,
    air_time_target: float,
    base_flat_level: int,
    air_time_moving_only: int,
    stumble_ratio: float,
    dt: float,
    only_positive: int,
    terms: wp.array2d(dtype=float),
    total: wp.array(dtype=float),
):
    """terms[e, i] = weights[i] * dt * r_i (the order of REWARD_TERMS); total[e] is their sum,
    clipped at zero when only_positive (legged_gym's only_positive_rewards).

    The forms that differ between warpadv.simulation.config.REWARD_SETS: base flat is (1 - g_z)^2 when base_flat_level,
    else g_x^2 + g_y^2; air time counts only under a moving command (|c_xy| > 0.1) when air_time_moving_only;
    a foot stumbles when |F_xy| > stumble_ratio * |F_z| (the sensor's sign of F depends on the contact's
    shape order, hence |F_z|). Joint velocities and accelerations follow Table II's row labels.

    Joint rows of joint_q/joint_qd/joint_target start after the base free joint (7 coords, 6 dofs);
    kp/kd are per dof (6 + 12). Torques are the PD law clipped to the limits, as the actuators apply it.
    """
    e = wp.tid()
    v = lin_vel_b[e]
    w = ang_vel_b[e]
    g = gravity_b[e]
    c = commands[e]
    r = wp.vector(dtype=float, length=14)

    err_xy = (c[0] - v[0]) * (c[0] - v[0]) + (c[1] - v[1]) * (c[1] - v[1])
    r[0] = wp.exp(-err_xy / tracking_sigma)
    r[1] = wp.exp(-(c[2] - w[2]) * (c[2] - w[2]) / tracking_sigma)
    r[2] = 1.0
    if base_flat_level != 0:
        r[3] = (1.0 - g[2]) * (1.0 - g[2])
    else:
        r[3] = g[0] * g[0] + g[1] * g[1]

    moving = float(c[0] * c[0] + c[1] * c[1] > 0.01 or air_time_moving_only == 0)
    air = float(0.0)
    stumble = float(0.0)
    slide = float(0.0)
    for f in range(4):
        if first_contact_air[e, f] > 0.0:
            air += first_contact_air[e, f] - air_time_target
        F = forces[e, FEET + f]
        if wp.sqrt(F[0] * F[0] + F[1] * F[1]) > stumble_ratio * wp.abs(F[2]):
            stumble = 1.0
        vf = wp.spatial_top(body_qd[e * bodies_per_env + foot_body[f]])
        slide += wp.sqrt(vf[0] * vf[0] + vf[1] * vf[1]) * float(last_contact[e, f])
    r[4] = air * moving
    r[5] = v[2] * v[2]
    r[6] = w[0] * w[0] + w[1] * w[1]

    acc = float(0.0)
    vel = float(0.0)
    tau2 = float(0.0)
    rate = float(0.0)
    for j in range(12):
        qd = joint_qd[e, 6 + j]
        dqd = (qd - last_joint_qd[e, j]) / dt
        acc += dqd * dqd
        vel += qd * qd
        tau = wp.clamp(pd_demand(kp, kd, joint_target, joint_q, joint_qd, e, j), -torque_limit[j], torque_limit[j])
        tau2 += tau * tau
        da = actions[e, j] - last_actions[e, j]
        rate += da * da
    r[7] = acc
    r[8] = vel
    r[9] = tau2
    b = base_pos[e]
    dz = b[2] - terrain_height(heights, env_tile[e], b[0], b[1], res) - base_height_target
    r[10] = dz * dz
    r[11] = rate
    r[12] = stumble
    r[13] = slide

    s = float(0.0)
    for i in range(14):
        t = weights[i] * dt * r[i]
        terms[e, i] = t
        s += t
    if only_positive != 0:
        s = wp.max(s, 0.0)
    total[e] = s
