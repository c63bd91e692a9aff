"""Shi et al.'s dense auxiliary rewards for the adversary (--shi), beside the sparse fall reward."""

import warp as wp

from .rewards import pd_demand

SHI_TERMS = ("alive", "orientation", "shake", "torque")


@wp.kernel
def shi_rewards(
    gravity_b: wp.array(dtype=wp.vec3),
    ang_vel_b: wp.array(dtype=wp.vec3),
    joint_q: wp.array2d(dtype=float),
    joint_qd: wp.array2d(dtype=float),
    joint_target: wp.array2d(dtype=float),
    kp: wp.array2d(dtype=float),
    kd: wp.array2d(dtype=float),
    torque_limit: wp.array(dtype=float),
    alive: float,
    orientation: float,
    shake: float,
    torque: float,
    payback_cap: float,
    terms: wp.array2d(dtype=float),
):
    """terms[e] (SHI_TERMS order), per adversary step: -alive; orientation * g_z (projected gravity, -1
    upright, +1 on its back); shake * (w_x^2 + w_y^2) (base angular velocity, body frame); and
    torque * sum_j max(|tau_j| / limit_j - 1, 0), where tau is the PD law's demand: the actuators clip
    what they apply to the limit, so only the demand can exceed it. Shaking and torque together pay at most
    payback_cap a step (both scaled down alike), so that no standing state earns more than a fall.

    Rows as in kernels/rewards.py: joints after the base free joint (7 coordinates, 6 dofs)."""
    e = wp.tid()
    g = gravity_b[e]
    w = ang_vel_b[e]
    over = float(0.0)
    for j in range(12):
        tau = pd_demand(kp, kd, joint_target, joint_q, joint_qd, e, j)
        over += wp.max(wp.abs(tau) / torque_limit[j] - 1.0, 0.0)
    terms[e, 0] = -alive
    terms[e, 1] = orientation * g[2]
    shaking = shake * (w[0] * w[0] + w[1] * w[1])
    saturating = torque * over
    scale = float(1.0)
    if shaking + saturating > payback_cap:
        scale = payback_cap / (shaking + saturating)
    terms[e, 2] = scale * shaking
    terms[e, 3] = scale * saturating
