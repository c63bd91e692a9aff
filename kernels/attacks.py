"""The adversary's action pipeline: bounded, rate-limited attack values, command injection and
observation corruption."""

import warp as wp


@wp.kernel
def rate_limited_attack(
    actions: wp.array2d(dtype=float),
    bound: wp.array(dtype=float),
    rate: float,
    noise_start: int,
    noise_norm: float,
    value: wp.array2d(dtype=float),
):
    """Move the attack state `value` (force, command, noise; updated in place) toward its target
    bound * clip(action, -1, 1).

    Columns before noise_start step independently, by at most rate * bound each. The noise block is
    one vector whose bound is its L2 norm: its target is shrunk onto the ball of radius noise_norm,
    and the block steps toward it by at most rate * noise_norm in L2, so from zero the ball's surface
    takes 1 / rate steps. A state inside the ball stays inside (the ball is convex).
    """
    e = wp.tid()
    n = actions.shape[1]
    for i in range(noise_start):
        b = bound[i]
        step = wp.clamp(b * wp.clamp(actions[e, i], -1.0, 1.0) - value[e, i], -rate * b, rate * b)
        value[e, i] = wp.clamp(value[e, i] + step, -b, b)
    sq = float(0.0)
    for i in range(noise_start, n):
        t = bound[i] * wp.clamp(actions[e, i], -1.0, 1.0)
        sq += t * t
    shrink = float(1.0)
    if wp.sqrt(sq) > noise_norm:
        shrink = noise_norm / wp.sqrt(sq)
    dist_sq = float(0.0)
    for i in range(noise_start, n):
        d = shrink * bound[i] * wp.clamp(actions[e, i], -1.0, 1.0) - value[e, i]
        dist_sq += d * d
    alpha = float(1.0)
    if wp.sqrt(dist_sq) > rate * noise_norm:
        alpha = rate * noise_norm / wp.sqrt(dist_sq)
    for i in range(noise_start, n):
        t = shrink * bound[i] * wp.clamp(actions[e, i], -1.0, 1.0)
        value[e, i] = value[e, i] + alpha * (t - value[e, i])


@wp.kernel
def split_attack(
    value: wp.array2d(dtype=float),
    force_col: int,
    command_col: int,
    force_b: wp.array(dtype=wp.vec3),
    command: wp.array(dtype=wp.vec3),
):
    """Read the base force and the malicious command from their columns of the attack state;
    a column < 0 means that attack space is off and yields zeros."""
    e = wp.tid()
    f = wp.vec3(0.0)
    c = wp.vec3(0.0)
    if force_col >= 0:
        f = wp.vec3(value[e, force_col], value[e, force_col + 1], value[e, force_col + 2])
    if command_col >= 0:
        c = wp.vec3(value[e, command_col], value[e, command_col + 1], value[e, command_col + 2])
    force_b[e] = f
    command[e] = c


@wp.kernel
def inject_commands(
    malicious: wp.array(dtype=wp.vec3),
    episode_step: wp.array(dtype=int),
    interval: int,
    attacked: wp.array(dtype=wp.bool),
    commands: wp.array(dtype=wp.vec3),
):
    """Every `interval` policy steps of an episode the commands of attacked envs become the
    adversary's malicious command. Not at step 0: a freshly reset env keeps its freshly sampled
    command until the adversary, whose attack state restarts from zero, injects at step `interval`."""
    e = wp.tid()
    if attacked[e] and episode_step[e] > 0 and episode_step[e] % interval == 0:
        commands[e] = malicious[e]


@wp.kernel
def corrupt_observation(
    clean: wp.array2d(dtype=float),
    value: wp.array2d(dtype=float),
    noise_col: wp.array(dtype=int),
    out: wp.array2d(dtype=float),
):
    """out[e, k] = clean[e, k] + value[e, noise_col[k]], or clean[e, k] where noise_col[k] < 0."""
    e, k = wp.tid()
    x = clean[e, k]
    c = noise_col[k]
    if c >= 0:
        x += value[e, c]
    out[e, k] = x
